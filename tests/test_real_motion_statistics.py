"""The statistics of ``benchmarks/real_motion.py --statistics`` on signals of known shape."""

from __future__ import annotations

import sys

import numpy as np
import polars as pl
import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import real_motion


def test_stride_harmonics_recover_known_amplitudes_and_phases():
    """Hip flexion at 0.9 strides/s; every joint a first harmonic of 3 deg peaking 40 deg of
    stride after it and a second of 1 deg peaking at -60 deg of its own cycle, plus a slow
    drift the band-pass removes: the fit recovers both to a few per cent and degrees."""
    fps, f = 60.0, 0.9
    t = np.arange(int(30 * fps)) / fps
    phase = 2 * np.pi * f * t
    joint = np.radians(
        3 * np.cos(phase - np.radians(40)) + np.cos(2 * phase + np.radians(60)) + 5 * t / 30
    )
    columns = {f"s/{j}": joint for j in real_motion.HARMONIC_JOINTS}
    columns["s/jLeftHip_roty"] = -np.radians(25) * np.cos(phase)
    first, second = real_motion.sequence_harmonics(pl.DataFrame(columns), fps)
    assert np.degrees(np.abs(first)) == pytest.approx(3.0, rel=0.05)
    assert np.degrees(np.angle(first)) == pytest.approx(40.0, abs=3.0)
    assert np.degrees(np.abs(second)) == pytest.approx(1.0, rel=0.05)
    assert np.degrees(np.angle(second)) == pytest.approx(-60.0, abs=3.0)
