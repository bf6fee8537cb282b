"""The statistics of ``benchmarks/real_motion.py --statistics`` on signals of known shape."""

from __future__ import annotations

import sys

import numpy as np
import polars as pl
import pytest
from conftest import GAMES105, ROOT

from pinkp.dataset import schema
from pinkp.mocap.importer import import_recordings

sys.path.insert(0, str(ROOT / "benchmarks"))
import real_motion


def _rotations_z(name: str, yaw: np.ndarray) -> dict[str, np.ndarray]:
    """The columns ``name/R/ij`` of rotations about z by ``yaw (T,)``."""
    c, s, z, o = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    R = np.stack([c, -s, z, s, c, z, z, z, o], -1)
    return {f"{name}/R/{i}{j}": R[:, 3 * i + j] for i in range(3) for j in range(3)}


def test_stride_harmonics_recover_known_amplitudes_and_phases():
    """Hip flexion at 0.9 strides/s; every joint a first harmonic of 3 deg peaking 40 deg of
    stride after it and a second of 1 deg peaking at -60 deg of its own cycle, plus a slow
    drift the band-pass removes; the pelvis turning by 5 deg peaking at -150 deg on a curve,
    the left foot 2 deg at +20 against it: the fit recovers them all to a few per cent and
    degrees, and the left leg's three axial rotations add up to 9 deg at 40."""
    fps, f = 60.0, 0.9
    t = np.arange(int(30 * fps)) / fps
    phase = 2 * np.pi * f * t
    joint = np.radians(
        3 * np.cos(phase - np.radians(40)) + np.cos(2 * phase + np.radians(60)) + 5 * t / 30
    )
    pelvis = np.radians(5 * np.cos(phase + np.radians(150)) + 90 * t / 30)
    foot = pelvis + np.radians(2 * np.cos(phase - np.radians(20)))
    columns = {f"s/{j}": joint for j in real_motion.HARMONIC_JOINTS}
    columns["s/jLeftHip_roty"] = -np.radians(25) * np.cos(phase)
    columns |= _rotations_z("base", pelvis) | _rotations_z("link/LeftFoot", foot)
    first, second = real_motion.sequence_harmonics(pl.DataFrame(columns), fps)
    joints = len(real_motion.HARMONIC_JOINTS)
    amplitude, peak = np.degrees(np.abs(first)), np.degrees(np.angle(first))
    assert amplitude[:joints] == pytest.approx(3.0, rel=0.05)
    assert peak[:joints] == pytest.approx(40.0, abs=3.0)
    assert np.degrees(np.abs(second[:joints])) == pytest.approx(1.0, rel=0.05)
    assert np.degrees(np.angle(second[:joints])) == pytest.approx(-60.0, abs=3.0)
    assert amplitude[joints:] == pytest.approx([5.0, 2.0, 9.0], rel=0.05)
    assert np.all(np.abs((peak[joints:] - [-150.0, 20.0, 40.0] + 180) % 360 - 180) < 3.0)


def test_statistics_of_real_people_leave_mirror_images_out(tmp_path):
    """An import with ``--mirror`` holds the walk twice, once as its mirror image, whose
    weight shift and pelvic list are the recording's reversed (left and right swapped); the
    statistics of real people read the recording alone, so they are those of the import
    without mirror images."""
    walk = GAMES105 / "walk_forward.bvh"
    folders = {
        mirror: import_recordings(
            "bvh", [walk], tmp_path / str(mirror), mirror=mirror, progress=False, workers=1
        )[0]
        for mirror in (False, True)
    }
    records = schema.read_manifest(folders[True])["sequences"]
    task = real_motion.WALKING
    assert [r["file"] for r in real_motion.recorded({"sequences": records}, task)] == [
        records[0]["file"]
    ]
    recording, image = (pl.read_parquet(folders[True] / r["file"]) for r in records)
    every = np.ones(len(recording), bool)
    stance, reversed_stance = (
        real_motion._stance(recording, every),
        real_motion._stance(image, every),
    )
    assert abs(stance["shift"]) > 1.0  # a shift to reverse
    for key in ("shift", "list"):
        assert reversed_stance[key] == pytest.approx(-stance[key], abs=1e-9)
    for statistics in (
        real_motion.walking_statistics,
        real_motion.standing_statistics,
        real_motion.stride_harmonics,
    ):
        assert statistics(folders[True], task) == statistics(folders[False], task)
