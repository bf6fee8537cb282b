"""Checks that the units and frames an IMU file declares are the ones its numbers are in.

Nothing about a recording's units is taken on trust: gravity fixes the scale of an
accelerometer, the orientation fixes the scale of a gyroscope, and both fix the frames. Every
check works on the *still* frames of the sensor (found here, :func:`still_mask`) where it can and
on all frames otherwise (a recording's mean acceleration is near zero and its mean specific force
near ``+g`` whatever the motion), and raises :class:`~pinkp.errors.RecordingError` with a message
that names the file, the sensor and the columns and says what the numbers look like instead.

The thresholds are module constants, documented in docs/imu.md:

- specific force (gravity included): the median norm on still frames is within
  :data:`GRAVITY_TOLERANCE` of ``g``; about 1 means g, about 96 means m/s² declared as g, about 0
  means gravity was removed;
- free acceleration (gravity removed): the mean on still frames is below
  :data:`FREE_STILL_MEAN` (:data:`FREE_MEAN` on all frames); about ``g`` on one axis means
  gravity was not removed;
- orientation against specific force: on still frames ``R f`` points up, within
  :data:`GRAVITY_DIRECTION_TOLERANCE` (a transposed matrix, a swapped quaternion order or a wrong
  reference frame tilts it; a sign flip points it down);
- gyroscope against orientation: the rotation rate of the orientation and the gyro agree in
  scale (:data:`GYRO_SCALE_RANGE`; 57.3 means deg/s declared as rad/s); without an orientation,
  ``|ω|`` above :data:`MAX_SUSTAINED_RATE` for :data:`SUSTAINED_FOR` only makes sense in deg/s.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from pinkp.errors import RecordingError

#: Standard gravity (m/s²), the norm of :data:`pinkp.body.GRAVITY`.
G = 9.80665
#: Still-frame detection: the window (s) ...
STILL_WINDOW = 0.25
#: ... over which every acceleration component's standard deviation stays below this (m/s²) ...
STILL_ACC_STD = 0.1
#: ... and the orientation turns less than this (rad) from the window's start to its end.
STILL_ANGLE = math.radians(1.0)
#: Fewer still frames than this (seconds' worth) and the checks use all frames.
MIN_STILL = 0.5
#: A still specific force's norm must be within this fraction of g.
GRAVITY_TOLERANCE = 0.15
#: Largest norm (m/s²) of a free acceleration's mean over still frames ...
FREE_STILL_MEAN = 0.5
#: ... and over all frames (no still frames found).
FREE_MEAN = 1.5
#: Largest angle between ``R f`` on still frames and the reference frame's up axis.
GRAVITY_DIRECTION_TOLERANCE = math.radians(10.0)
#: Gyroscope scale against the orientation's rotation rate: accepted range.
GYRO_SCALE_RANGE = (0.5, 2.0)
#: Only orientation steps turning faster than this (rad/s) enter the gyroscope scale ...
GYRO_CHECK_RATE = 0.5
#: ... and at least this many of them.
GYRO_CHECK_STEPS = 10
#: A gyroscope norm above this (rad/s, about 2000 deg/s, the range of most MEMS gyroscopes) ...
MAX_SUSTAINED_RATE = 35.0
#: ... for this long (s) is taken for deg/s.
SUSTAINED_FOR = 0.1

DEG = math.degrees(1.0)


def still_mask(
    t: np.ndarray,
    acceleration: np.ndarray | None,
    orientation: np.ndarray | None = None,
    window: float = STILL_WINDOW,
) -> np.ndarray:
    """``(T,)`` whether each frame is still: over the window centred on it (``window`` seconds,
    at least 3 samples) every component of ``acceleration`` ``(T, 3)`` (specific force or free
    acceleration, m/s²) varies by less than :data:`STILL_ACC_STD` (standard deviation) and
    ``orientation`` ``(T, 3, 3)`` turns by less than :data:`STILL_ANGLE`. Either may be None
    (not both)."""
    t = np.asarray(t, dtype=float)
    if acceleration is None and orientation is None:
        raise ValueError("still_mask needs an acceleration or an orientation")
    lo = np.searchsorted(t, t - window / 2, side="left")
    hi = np.searchsorted(t, t + window / 2, side="right")
    count = hi - lo
    still = count >= 3
    if acceleration is not None:
        a = np.asarray(acceleration, dtype=float)
        a = a - np.nanmean(a, axis=0) if len(a) else a
        s1 = np.concatenate([np.zeros((1, 3)), np.cumsum(a, axis=0)])
        s2 = np.concatenate([np.zeros((1, 3)), np.cumsum(a * a, axis=0)])
        n = np.maximum(count, 1)[:, None]
        mean = (s1[hi] - s1[lo]) / n
        var = (s2[hi] - s2[lo]) / n - mean**2
        still &= (var < STILL_ACC_STD**2).all(axis=1)
    if orientation is not None:
        r = np.asarray(orientation, dtype=float)
        first, last = r[lo], r[np.maximum(hi - 1, 0)]
        chord = np.linalg.norm(last - first, axis=(-2, -1)) / (2 * math.sqrt(2))
        still &= 2 * np.arcsin(np.clip(chord, 0.0, 1.0)) < STILL_ANGLE
    return still


def spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: the runs of True in a boolean ``(T,)`` array (stop exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _frames(still: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, str, bool]:
    """The frames a check uses (the still ones when there are enough), how to say so, and
    whether they are the still ones."""
    period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    if still.sum() * period >= MIN_STILL:
        return still, f"on {int(still.sum())} still frames", True
    return np.ones_like(still), f"over all {len(still)} frames (no still span found)", False


def check_specific_force(
    where: str,
    f: np.ndarray,
    t: np.ndarray,
    still: np.ndarray,
    unit: str,
    hint_g: str,
    hint_ms2: str,
    hint_removed: str,
) -> float:
    """The median norm of a specific force (m/s² after the declared ``unit``, gravity
    included) on still frames; raises unless it is g within :data:`GRAVITY_TOLERANCE`.
    ``hint_*``: how to fix a file whose numbers are in g, in m/s² declared g, or have gravity
    removed."""
    use, on, _ = _frames(still, t)
    norm = float(np.median(np.linalg.norm(f[use], axis=1)))
    if abs(norm / G - 1) <= GRAVITY_TOLERANCE:
        return norm
    if unit != "g" and abs(norm - 1) <= GRAVITY_TOLERANCE:
        raise RecordingError(
            f"{where}: the specific force has norm {norm:.3g} m/s² {on}, about 1: "
            f"this looks like g: {hint_g}"
        )
    if unit == "g" and abs(norm / (G * G) - 1) <= GRAVITY_TOLERANCE:
        raise RecordingError(
            f"{where}: the specific force has norm {norm:.3g} m/s² {on}, g times too large: "
            f"the values look like m/s², not g: {hint_ms2}"
        )
    if norm < 0.3 * G:
        raise RecordingError(
            f"{where}: the specific force has norm {norm:.3g} m/s² {on}, far below g "
            f"({G} m/s²): gravity looks removed (a free acceleration): {hint_removed}"
        )
    raise RecordingError(
        f"{where}: the specific force has norm {norm:.3g} m/s² {on}; a still accelerometer "
        f"reads g = {G} m/s² (neither m/s² nor g fits: check the unit and scale)"
    )


def check_free_acceleration(
    where: str, a: np.ndarray, t: np.ndarray, still: np.ndarray, hint_included: str
) -> np.ndarray:
    """The mean of a free acceleration (m/s², gravity removed) on still frames; raises when it is
    far from zero (gravity was not removed, or not in these units)."""
    use, on, is_still = _frames(still, t)
    mean = a[use].mean(axis=0)
    limit = FREE_STILL_MEAN if is_still else FREE_MEAN
    norm = float(np.linalg.norm(mean))
    if norm <= limit:
        return mean
    axis = int(np.argmax(np.abs(mean)))
    others = float(np.linalg.norm(np.delete(mean, axis)))
    shown = "(" + ", ".join(f"{v:.3g}" for v in mean) + ")"
    if abs(abs(mean[axis]) / G - 1) <= GRAVITY_TOLERANCE and others < 0.3 * G:
        raise RecordingError(
            f"{where}: a free acceleration should be about 0 when still, but its mean {on} is "
            f"{shown} m/s², about g ({G}) on axis {'xyz'[axis]}: gravity was not removed: "
            f"{hint_included}"
        )
    if abs(abs(mean[axis]) - 1) <= GRAVITY_TOLERANCE and others < 0.3:
        raise RecordingError(
            f"{where}: a free acceleration should be about 0 when still, but its mean {on} is "
            f"{shown}, about 1 on axis {'xyz'[axis]}: gravity was not removed and the unit "
            f"looks like g: {hint_included}"
        )
    raise RecordingError(
        f"{where}: a free acceleration should be about 0 when still, but its mean {on} is "
        f"{shown} m/s² (norm {norm:.3g}, at most {limit:g}): is gravity in it, or the unit wrong?"
    )


def check_gravity_direction(
    where: str,
    orientation: np.ndarray,
    f: np.ndarray,
    t: np.ndarray,
    still: np.ndarray,
    hint_convention: str,
    hint_sign: str,
) -> float:
    """The angle (rad) between ``R f`` averaged over still frames and the reference frame's up
    axis: a still accelerometer's specific force points up (``f = Rᵀ (0, 0, g)``). Raises beyond
    :data:`GRAVITY_DIRECTION_TOLERANCE`."""
    use, on, _ = _frames(still, t)
    up = np.einsum("tij,tj->ti", orientation[use], f[use]).mean(axis=0)
    norm = np.linalg.norm(up)
    angle = float(np.arccos(np.clip(up[2] / norm, -1.0, 1.0))) if norm > 0 else math.pi / 2
    if angle <= GRAVITY_DIRECTION_TOLERANCE:
        return angle
    if angle >= math.radians(150.0):
        raise RecordingError(
            f"{where}: the orientation turns the measured specific force {on} to point down "
            f"({math.degrees(angle):.0f} deg from up): either the accelerometer reports gravity "
            f"rather than the specific force (its sign is flipped: {hint_sign}), or the "
            f"orientation is not in the declared convention ({hint_convention})"
        )
    raise RecordingError(
        f"{where}: the orientation and the accelerometer disagree about gravity {on}: R f is "
        f"{math.degrees(angle):.0f} deg from up (at most "
        f"{math.degrees(GRAVITY_DIRECTION_TOLERANCE):.0f}): {hint_convention}"
    )


def gyro_scale(
    t: np.ndarray, gyro: np.ndarray, orientation: np.ndarray, period: float
) -> float | None:
    """The least-squares scale ``s`` with ``gyro ≈ s ω``, ``ω`` the body rotation rate of the
    orientation between consecutive samples (``R_kᵀ R_{k+1} = exp(ω dt)``), over the steps that
    turn faster than :data:`GYRO_CHECK_RATE` and are not across a gap; None with fewer than
    :data:`GYRO_CHECK_STEPS` such steps (too little rotation to tell)."""
    dt = np.diff(t)
    if len(dt) == 0:
        return None
    step = np.swapaxes(orientation[:-1], -1, -2) @ orientation[1:]
    omega = Rotation.from_matrix(step).as_rotvec() / dt[:, None]
    measured = 0.5 * (gyro[:-1] + gyro[1:])
    use = (np.linalg.norm(omega, axis=1) > GYRO_CHECK_RATE) & (dt <= 1.5 * period)
    if use.sum() < GYRO_CHECK_STEPS:
        return None
    w, g = omega[use], measured[use]
    return float((g * w).sum() / (w * w).sum())


def check_gyro(
    where: str,
    t: np.ndarray,
    gyro: np.ndarray,
    orientation: np.ndarray | None,
    period: float,
    unit: str,
    orientation_label: str,
    hint_deg: str,
    hint_rad: str,
) -> float | None:
    """Raises when the gyroscope (rad/s after the declared ``unit``) is not in the declared
    unit: against the orientation's rotation rate when there is one (:func:`gyro_scale`), else
    from sustained magnitudes above :data:`MAX_SUSTAINED_RATE`. Returns the scale (or None)."""
    if orientation is not None:
        scale = gyro_scale(t, gyro, orientation, period)
        if scale is None or GYRO_SCALE_RANGE[0] <= scale <= GYRO_SCALE_RANGE[1]:
            return scale
        if unit == "rad/s" and 0.6 * DEG <= scale <= 1.5 * DEG:
            raise RecordingError(
                f"{where}: the gyro reads {scale:.3g} times the rotation rate of the orientation "
                f"({orientation_label}), about 180/pi = 57.3: the values are deg/s, not rad/s: "
                f"{hint_deg}"
            )
        if unit == "deg/s" and 0.6 / DEG <= scale <= 1.5 / DEG:
            raise RecordingError(
                f"{where}: the gyro reads {scale:.3g} times the rotation rate of the orientation "
                f"({orientation_label}), about pi/180: the values are rad/s, not deg/s: "
                f"{hint_rad}"
            )
        raise RecordingError(
            f"{where}: the gyro's integral disagrees with the orientation ({orientation_label}):"
            f" it reads {scale:.3g} times its rotation rate (expected 1): check the gyro's unit "
            "and frame (it must be in the sensor frame) and the orientation's convention "
            "(quaternion order, row- or column-major matrix, Euler sequence)"
        )
    fast = np.linalg.norm(gyro, axis=1) > MAX_SUSTAINED_RATE
    for start, stop in spans(fast):
        if t[stop - 1] - t[start] >= SUSTAINED_FOR and stop - start >= 3:
            text = (
                f"{where}: |ω| stays above {MAX_SUSTAINED_RATE:g} rad/s "
                f"({MAX_SUSTAINED_RATE * DEG:.0f} deg/s) for {t[stop - 1] - t[start]:.2f} s from "
                f"t = {t[start]:.3f} s: no body segment turns that fast"
            )
            if unit == "rad/s":
                raise RecordingError(f"{text}, so this looks like deg/s: {hint_deg}")
            raise RecordingError(f"{text} (check the unit and scale)")
    return None
