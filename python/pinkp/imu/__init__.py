"""Raw IMU recordings, read and checked: Xsens DOT CSV, MT Manager ``.txt`` and any CSV or
parquet through a TOML mapping (docs/imu.md).

Every reader gives :class:`SensorSamples` (one sensor at its own clock, in m/s², rad/s and
``R_{I'S}``, its units and frames checked against gravity and its own orientation);
:func:`read_recording` reads several files, maps sensors to links (:class:`SensorMap`) and joins
them on common time, resampled, into an :class:`ImuRecording`, which is what
:func:`pinkp.runtime.calibration.calibrate` and :meth:`ImuCalibration.apply
<pinkp.runtime.calibration.ImuCalibration.apply>` take (``recording.orientation``,
``recording.specific_force``, ``recording.gyro``).

::

    from pinkp.imu import read_recording
    rec = read_recording("session/", {"Pelvis": "Pelvis", "LTibia": "LeftLowerLeg", ...})
    rec.orientation, rec.specific_force, rec.gyro, rec.reports
"""

from __future__ import annotations

from pinkp.imu.recording import (
    MAX_GAP,
    ImuRecording,
    data_files,
    join,
    read_recording,
    read_sensors,
)
from pinkp.imu.samples import SensorSamples
from pinkp.imu.sensormap import SensorMap, read_sensor_map

__all__ = [
    "MAX_GAP",
    "ImuRecording",
    "SensorMap",
    "SensorSamples",
    "data_files",
    "join",
    "read_recording",
    "read_sensor_map",
    "read_sensors",
]
