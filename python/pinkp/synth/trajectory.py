"""Sampled joint and base trajectories (a recording, retargeted) -> smooth trajectories at the
dataset rate with consistent first and second time derivatives.

Recorded motion is noisy at the frame rate, and the IMU simulation differentiates twice, so
the samples are low-pass filtered first: a zero-phase 4th-order Butterworth filter at
``cutoff`` Hz. The default, :data:`DEFAULT_CUTOFF` = 10 Hz, sits above the 6 Hz that Winter
recommends for gait marker data (Biomechanics and Motor Control of Human Movement, 4th ed.,
2009, §3.4) because here it filters joint angles after IK, and at 6 Hz the stance foot of
imported Bandai walking slid 1.2–1.5x faster than at 10 Hz (its heel strikes are smoothed
away), while the pelvis acceleration RMS changed by under 10 %. Then a cubic spline through the
filtered samples gives values and exact first and second derivatives at any time, so ``ṡ``
and ``s̈`` are the derivatives of the stored ``s`` (C2). The base orientation goes the same
way through its unit quaternion (sign made continuous, filtered, renormalised) and scipy's
``RotationSpline``, whose body-frame rate and acceleration are rotated into the world
(MIXED, docs/design.md §2).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, filtfilt
from scipy.spatial.transform import Rotation, RotationSpline

from pinkp.errors import InputError
from pinkp.synth.locomotion import BaseMotion

#: Low-pass cutoff of :func:`resample` (Hz): see the module docstring.
DEFAULT_CUTOFF = 10.0
#: Filter order of :func:`lowpass` (applied forwards and backwards: zero phase).
FILTER_ORDER = 4


def lowpass(x: np.ndarray, fps: float, cutoff: float) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``x (T, ...)`` along time; unchanged when the cutoff
    is at or above the Nyquist frequency or the clip is too short to filter."""
    nyquist = 0.5 * fps
    if cutoff >= 0.95 * nyquist or len(x) < 4 * (FILTER_ORDER + 1):
        return np.asarray(x, dtype=np.float64)
    b, a = butter(FILTER_ORDER, cutoff / nyquist)
    return filtfilt(b, a, x, axis=0, padtype="odd", padlen=min(len(x) - 1, 3 * len(b)))


def _continuous_quaternions(R: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(R).as_quat()
    flips = np.cumprod(np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    return q


def resample(
    times: np.ndarray,
    s: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
    fps: float,
    cutoff: float = DEFAULT_CUTOFF,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray], BaseMotion]:
    """``(t, (s, ṡ, s̈), base)`` at ``fps`` over ``[times[0], times[-1]]``, from samples
    ``s (T, n)``, ``base_position (T, 3)``, ``base_rotation (T, 3, 3)`` at ``times (T,)``
    (seconds, increasing, roughly uniform: the filter assumes their mean rate)."""
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or len(times) < 2 or np.any(np.diff(times) <= 0):
        raise InputError("times must be at least two increasing sample times")
    if fps <= 0 or cutoff <= 0:
        raise InputError(f"fps and cutoff must be positive, got {fps} and {cutoff}")
    rate = (len(times) - 1) / (times[-1] - times[0])
    count = int(np.floor((times[-1] - times[0]) * fps + 1e-9)) + 1
    t = times[0] + np.arange(count) / fps

    joints = CubicSpline(times, lowpass(s, rate, cutoff), axis=0)
    position = CubicSpline(times, lowpass(base_position, rate, cutoff), axis=0)
    q = lowpass(_continuous_quaternions(base_rotation), rate, cutoff)
    rotation = RotationSpline(times, Rotation.from_quat(q / np.linalg.norm(q, axis=-1)[:, None]))

    R = rotation(t).as_matrix()
    pose = np.tile(np.eye(4), (count, 1, 1))
    pose[:, :3, :3] = R
    pose[:, :3, 3] = position(t)
    omega = np.einsum("tij,tj->ti", R, rotation(t, 1))
    omega_dot = np.einsum("tij,tj->ti", R, rotation(t, 2))
    base = BaseMotion(
        pose=pose,
        twist=np.concatenate([position(t, 1), omega], axis=-1),
        acceleration=np.concatenate([position(t, 2), omega_dot], axis=-1),
    )
    return t - times[0], (joints(t), joints(t, 1), joints(t, 2)), base
