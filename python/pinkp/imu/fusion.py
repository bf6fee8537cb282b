"""Orientation from a raw accelerometer and gyroscope (and magnetometer) through ``imufusion``.

A sensor whose file gives no orientation (a bare IMU, a phone, a mapping without an
``[orientation]`` table) gets one from the x-io Fusion AHRS (the ``imufusion`` package on PyPI,
Madgwick's revised complementary filter), rather than from a filter written here: it is
maintained, fast (C), and handles start-up, acceleration rejection and gyroscope bias, which a
hand-written filter would have to get right again.

``imufusion`` wants the gyroscope in deg/s and the accelerometer in g, and returns the
quaternion ``w x y z`` that maps sensor coordinates to its earth frame (NWU here: z up), so the
result is ``R_{I'S}`` as :class:`~pinkp.imu.SensorSamples` defines it. Without a magnetometer
the heading starts at 0 and drifts with the gyroscope's bias: the run-time calibration estimates
each sensor's heading anyway (:mod:`pinkp.runtime.calibration`). The filter's start-up (its gain
ramps down over :data:`STARTUP` seconds) needs the sensor still or slow: recordings begin with a
still calibration pose, so this holds.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pinkp.imu.checks import DEG, G

#: The filter's gain (imufusion's default).
GAIN = 0.5
#: Seconds over which imufusion's start-up ramps its gain down (fixed by the library).
STARTUP = 3.0
#: Acceleration and magnetic rejection thresholds (deg) and the rejection timeout (s).
ACCELERATION_REJECTION = 10.0
MAGNETIC_REJECTION = 10.0
REJECTION_TIMEOUT = 5.0


def fuse(
    t: np.ndarray,
    specific_force: np.ndarray,
    gyro: np.ndarray,
    magnetometer: np.ndarray | None = None,
    rate: float | None = None,
) -> np.ndarray:
    """``(T, 3, 3)`` orientations ``R_{I'S}`` (z-up reference) from ``specific_force`` ``(T, 3)``
    (m/s², gravity included, sensor frame), ``gyro`` ``(T, 3)`` (rad/s, sensor frame) and
    optionally ``magnetometer`` ``(T, 3)`` (any unit, sensor frame) sampled at ``t`` ``(T,)``
    seconds. ``rate``: the nominal sample rate (Hz); default from the median step. Each update
    uses the actual step to the previous sample, so dropped samples are integrated over."""
    import imufusion  # an optional dependency of the readers: only sensors without orientation

    t = np.asarray(t, dtype=float)
    dt = np.diff(t)
    if rate is None:
        rate = 1.0 / float(np.median(dt)) if len(dt) else 100.0
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(
        imufusion.AhrsSettings(
            sample_rate=float(rate),
            convention=imufusion.CONVENTION_NWU,
            gain=GAIN,
            gyroscope_range=0.0,
            acceleration_rejection=ACCELERATION_REJECTION,
            magnetic_rejection=MAGNETIC_REJECTION if magnetometer is not None else 0.0,
            rejection_timeout=round(REJECTION_TIMEOUT * rate),
        )
    )
    bias = imufusion.Bias()
    bias.set_settings(imufusion.BiasSettings(sample_rate=float(rate)))
    gyr = np.ascontiguousarray(gyro, dtype=float) * DEG
    acc = np.ascontiguousarray(specific_force, dtype=float) / G
    mag = None if magnetometer is None else np.ascontiguousarray(magnetometer, dtype=float)
    steps = np.concatenate([[1.0 / rate], dt])
    quaternions = np.empty((len(t), 4))
    for k in range(len(t)):
        ahrs.set_sample_period(float(steps[k]))
        corrected = bias.update(gyr[k])
        if mag is None:
            ahrs.update_no_magnetometer(corrected, acc[k])
        else:
            ahrs.update(corrected, acc[k], mag[k])
        quaternions[k] = ahrs.get_quaternion()
    return Rotation.from_quat(quaternions[:, [1, 2, 3, 0]]).as_matrix()
