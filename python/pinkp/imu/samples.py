"""One sensor's samples as read, and the one pipeline every reader feeds: clock, units, frames,
checks, orientation.

A reader (:mod:`pinkp.imu.xsens`, :mod:`pinkp.imu.mapping`) only finds the columns and says what
they are (a :class:`RawSensor`: the numbers as written, their declared units, conventions and
reference frame). :func:`build` then does the rest the same way for every format:

1. missing values: a NaN (an empty cell) in any signal column is refused, naming the line;
2. clock: the time column in seconds; a counter that wraps at its modulus is unwrapped, a time
   that goes backwards otherwise is refused, duplicated timestamps are dropped (first kept), and
   the gaps of more than 1.5 periods are counted (the dropped samples);
3. orientation: unit quaternions (norm within :data:`QUATERNION_TOLERANCE` of 1) or rotation
   matrices (orthonormal within :data:`MATRIX_TOLERANCE`) or Euler angles, turned into
   ``R_{I'S}`` with a z-up reference ``I'`` (NED is turned about x by 180 degrees);
4. units: the accelerometer to m/s², the gyroscope to rad/s;
5. checks (:mod:`pinkp.imu.checks`) on the still frames;
6. specific force ``f_S``: as measured, or ``Rᵀ (a - g)`` from a free acceleration;
7. orientation from ``imufusion`` (:mod:`pinkp.imu.fusion`) when the file gives none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np
from scipy.spatial.transform import Rotation

from pinkp.body import GRAVITY
from pinkp.errors import RecordingError
from pinkp.imu import checks
from pinkp.imu.checks import DEG, G

#: How far a quaternion's norm may be from 1: files round to about 6 decimals (1e-6), float32
#: to 1e-7; 1e-3 catches a scaled or garbled quaternion.
QUATERNION_TOLERANCE = 1e-3
#: How far ``RᵀR`` may be from the identity (largest entry), as for quaternions.
MATRIX_TOLERANCE = 1e-3
#: A step longer than this many periods is a gap (dropped samples).
GAP_PERIODS = 1.5

#: Rotation from each supported reference frame's coordinates to a z-up frame's.
REFERENCE_FRAMES: dict[str, np.ndarray] = {
    "ENU": np.eye(3),
    "NWU": np.eye(3),
    "z-up": np.eye(3),
    "NED": np.diag([1.0, -1.0, -1.0]),
}
ACCELERATION_UNITS = {"m/s^2": 1.0, "g": G}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": 1.0 / DEG}


@dataclass(frozen=True, eq=False)
class SensorSamples:
    """One sensor at its own clock, as read: units converted to the project's (docs/design.md
    §2) and checked. Arrays are read-only float64."""

    sensor: str
    """The device id, or the file stem when the file names no device."""
    source: str
    """The file it came from."""
    t: np.ndarray
    """``(T,)`` seconds on the sensor's clock, strictly increasing (counter wraps unwrapped,
    duplicated timestamps dropped)."""
    orientation: np.ndarray | None
    """``(T, 3, 3)`` ``R_{I'S}``: sensor case frame S -> the sensor's own gravity-aligned, z-up
    reference frame I' (ENU, NED, NWU converted)."""
    specific_force: np.ndarray | None
    """``(T, 3)`` m/s², sensor frame, gravity included (``f_S = Rᵀ (p̈ - g)``); derived as
    ``Rᵀ (a_free - g)`` when the file gives a free acceleration."""
    gyro: np.ndarray | None
    """``(T, 3)`` rad/s, sensor frame."""
    magnetometer: np.ndarray | None
    """``(T, 3)`` as recorded (sensor frame)."""
    report: dict
    """What was found and handled (docs/imu.md lists the keys): ``format``, ``clock``,
    ``samples``, ``duplicates``, ``counter_wraps``, ``dropped_samples``, ``gaps``,
    ``longest_gap_s``, ``orientation`` ("file" or "imufusion"), ``units``, ``checks``, ..."""

    def __post_init__(self) -> None:
        for name in ("t", "orientation", "specific_force", "gyro", "magnetometer"):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.array(value, dtype=np.float64)
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        n = len(self.t)
        for name, tail in (
            ("orientation", (3, 3)),
            ("specific_force", (3,)),
            ("gyro", (3,)),
            ("magnetometer", (3,)),
        ):
            value = getattr(self, name)
            if value is not None and value.shape != (n, *tail):
                raise RecordingError(
                    f"{self.source}: sensor {self.sensor!r}: {name} has shape {value.shape}, "
                    f"expected {(n, *tail)}"
                )

    @property
    def period(self) -> float:
        """The nominal sample period (s): from the file's rate, else the median step."""
        value = self.report.get("period_s")
        if value:
            return float(value)
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else math.inf


@dataclass(frozen=True, eq=False)
class Signal:
    """Some columns of a file, as written."""

    values: np.ndarray
    """``(T, k)`` float64, NaN where a cell was empty."""
    columns: tuple[str, ...]

    @property
    def label(self) -> str:
        """``"column X"`` or ``"columns X, Y, Z"``."""
        if len(self.columns) == 1:
            return f"column {self.columns[0]}"
        return "columns " + ", ".join(self.columns)


@dataclass(eq=False)
class RawSensor:
    """What a reader found for one sensor: the numbers as written and what they are declared to
    be. :func:`build` turns it into :class:`SensorSamples`."""

    sensor: str
    source: str
    format: str
    """``"xsens-dot"``, ``"mt-manager"`` or ``"mapping"``."""
    rows: np.ndarray
    """``(T,)`` where each sample is in the file: its line (text) or row (parquet), 1-based."""
    row_word: str = "line"
    ticks: Signal | None = None
    """The clock as written (one column); None: the sample index at :attr:`rate`."""
    tick_seconds: float = 1.0
    modulus: float | None = None
    """The clock wraps after this many ticks (a 32-bit counter: 2**32)."""
    rate: float | None = None
    """The nominal sample rate (Hz), from the file's header or the mapping."""
    orientation: Signal | None = None
    orientation_kind: str = "quaternion"
    """``"quaternion"``, ``"matrix"`` or ``"euler"``."""
    orientation_order: str = "wxyz"
    """quaternion: ``"wxyz"`` or ``"xyzw"``; matrix: ``"row-major"`` or ``"column-major"``;
    euler: a scipy sequence (``"xyz"`` extrinsic, ``"XYZ"`` intrinsic, ...)."""
    degrees: bool = False
    reference: str = "z-up"
    acceleration: Signal | None = None
    acceleration_unit: str = "m/s^2"
    gravity: str = "included"
    """``"included"`` (specific force) or ``"removed"`` (free acceleration)."""
    acceleration_frame: str = "sensor"
    """``"sensor"`` or ``"reference"``: the frame the acceleration is expressed in."""
    acceleration_sign: float = 1.0
    free_acceleration: Signal | None = None
    """A free acceleration in the reference frame given besides a measured specific force: only
    checked (the measured one is used)."""
    gyro: Signal | None = None
    gyro_unit: str = "rad/s"
    magnetometer: Signal | None = None
    hints: dict[str, str] = field(default_factory=dict)
    """How the user fixes a wrong declaration, per key: ``acceleration.unit=g``,
    ``acceleration.unit=m/s^2``, ``acceleration.gravity=removed``,
    ``acceleration.gravity=included``, ``acceleration.sign``, ``orientation``,
    ``gyro.unit=deg/s``, ``gyro.unit=rad/s``."""
    report: dict = field(default_factory=dict)

    def where(self, signal: Signal | None = None) -> str:
        """The start of an error message: file, sensor and columns."""
        text = f"{self.source}: sensor {self.sensor!r}"
        return f"{text}, {signal.label}" if signal is not None else text

    def hint(self, key: str) -> str:
        return self.hints.get(key, "fix the file or its declaration")


def build(raw: RawSensor, fuse_missing_orientation: bool = True) -> SensorSamples:
    """The checked :class:`SensorSamples` of a reader's :class:`RawSensor` (module docstring).

    Raises :class:`~pinkp.errors.RecordingError` naming the file, the sensor and the column."""
    signals = [
        s
        for s in (
            raw.orientation,
            raw.acceleration,
            raw.free_acceleration,
            raw.gyro,
            raw.magnetometer,
        )
        if s is not None
    ]
    if raw.acceleration is None and raw.orientation is None:
        raise RecordingError(
            f"{raw.where()}: the file has neither an accelerometer nor an orientation"
        )
    n = len(raw.rows)
    if n < 2:
        raise RecordingError(f"{raw.where()}: {n} sample(s); at least 2 are needed")
    for signal in signals:
        _refuse_missing(raw, signal)
    report = {"format": raw.format, "file": raw.source, **raw.report}
    keep, t = _clock(raw, report)
    report["samples"] = len(t)

    def take(signal: Signal | None) -> np.ndarray | None:
        return None if signal is None else signal.values[keep]

    rows = raw.rows[keep]
    orientation = None
    if raw.orientation is not None:
        orientation = _orientation(raw, take(raw.orientation), rows)
        report["orientation"] = "file"
        report["orientation_columns"] = list(raw.orientation.columns)
        report["reference_frame"] = raw.reference
    units: dict[str, str] = dict(raw.report.get("units", {}))
    gyro = None
    if raw.gyro is not None:
        gyro = take(raw.gyro) * GYRO_UNITS[raw.gyro_unit]
        units["gyro"] = raw.gyro_unit
    acceleration = None
    if raw.acceleration is not None:
        scale = ACCELERATION_UNITS[raw.acceleration_unit] * raw.acceleration_sign
        acceleration = take(raw.acceleration) * scale
        units["acceleration"] = raw.acceleration_unit
    mag = take(raw.magnetometer)
    report["units"] = units
    period = report["period_s"]
    still = checks.still_mask(t, acceleration, orientation)
    report["still_frames"] = int(still.sum())
    found: dict[str, float | list[float]] = {}
    specific_force = None
    if acceleration is not None:
        where = raw.where(raw.acceleration)
        reference = REFERENCE_FRAMES[raw.reference]
        if raw.gravity == "included":
            found["still_specific_force_norm"] = checks.check_specific_force(
                where,
                acceleration,
                t,
                still,
                raw.acceleration_unit,
                raw.hint("acceleration.unit=g"),
                raw.hint("acceleration.unit=m/s^2"),
                raw.hint("acceleration.gravity=removed"),
            )
            if raw.acceleration_frame == "sensor":
                specific_force = acceleration
            else:
                specific_force = _in_sensor(raw, orientation, acceleration @ reference.T, where)
            if orientation is not None:
                angle = checks.check_gravity_direction(
                    f"{raw.where()}, {raw.acceleration.label} and {raw.orientation.label}",
                    orientation,
                    specific_force,
                    t,
                    still,
                    raw.hint("orientation"),
                    raw.hint("acceleration.sign"),
                )
                found["gravity_direction_error_deg"] = math.degrees(angle)
            report["specific_force"] = "measured"
        else:
            mean = checks.check_free_acceleration(
                where, acceleration, t, still, raw.hint("acceleration.gravity=included")
            )
            found["still_free_acceleration_mean"] = [float(v) for v in mean]
            if raw.acceleration_frame == "reference":
                free = acceleration @ reference.T
                specific_force = _in_sensor(raw, orientation, free - GRAVITY, where)
            else:
                if orientation is None:
                    _needs_orientation(raw, where)
                specific_force = acceleration - np.einsum("tji,j->ti", orientation, GRAVITY)
            report["specific_force"] = "derived from the free acceleration"
        report["acceleration_columns"] = list(raw.acceleration.columns)
    if raw.free_acceleration is not None:
        free = take(raw.free_acceleration)
        checks.check_free_acceleration(
            raw.where(raw.free_acceleration),
            free,
            t,
            still,
            raw.hint("acceleration.gravity=included"),
        )
    if gyro is not None:
        scale = checks.check_gyro(
            raw.where(raw.gyro),
            t,
            gyro,
            orientation,
            period,
            raw.gyro_unit,
            raw.orientation.label if raw.orientation is not None else "",
            raw.hint("gyro.unit=deg/s"),
            raw.hint("gyro.unit=rad/s"),
        )
        if scale is not None:
            found["gyro_to_orientation_scale"] = scale
    report["checks"] = found
    if orientation is None and fuse_missing_orientation:
        if specific_force is None or gyro is None:
            missing = "gyroscope" if gyro is None else "accelerometer"
            raise RecordingError(
                f"{raw.where()}: the file gives no orientation and no {missing} to estimate "
                "one from (imufusion needs an accelerometer and a gyroscope)"
            )
        from pinkp.imu.fusion import fuse

        orientation = fuse(t, specific_force, gyro, mag, raw.rate)
        report["orientation"] = "imufusion"
        report["orientation_magnetometer"] = mag is not None
    return SensorSamples(
        sensor=raw.sensor,
        source=raw.source,
        t=t,
        orientation=orientation,
        specific_force=specific_force,
        gyro=gyro,
        magnetometer=mag,
        report=report,
    )


def _needs_orientation(raw: RawSensor, where: str) -> NoReturn:
    raise RecordingError(
        f"{where}: the acceleration is not a specific force in the sensor frame, and turning "
        "it into one needs the sensor's orientation, which the file does not give"
    )


def _in_sensor(
    raw: RawSensor, orientation: np.ndarray | None, vector: np.ndarray, where: str
) -> np.ndarray:
    """``Rᵀ v``: a z-up reference-frame vector in the sensor frame."""
    if orientation is None:
        _needs_orientation(raw, where)
    return np.einsum("tji,tj->ti", orientation, vector)


def _refuse_missing(raw: RawSensor, signal: Signal) -> None:
    bad = ~np.isfinite(signal.values)
    if not bad.any():
        return
    rows = bad.any(axis=1)
    start = int(np.argmax(rows))
    stop = start
    while stop < len(rows) and rows[stop]:
        stop += 1
    column = signal.columns[int(np.argmax(bad[start]))]
    total = int(rows.sum())
    raise RecordingError(
        f"{raw.source}: sensor {raw.sensor!r}, column {column}: {stop - start} sample(s) "
        f"missing (empty or NaN) from {raw.row_word} {int(raw.rows[start])} "
        f"({total} in all in {signal.label}); remove those rows to have them treated as "
        "dropped samples"
    )


def _clock(raw: RawSensor, report: dict) -> tuple[np.ndarray, np.ndarray]:
    """The rows kept and their times (s); fills the clock part of ``report``."""
    n = len(raw.rows)
    if raw.ticks is None:
        if not raw.rate:
            raise RecordingError(
                f"{raw.where()}: no time column and no sample rate to make a clock from"
            )
        ticks = np.arange(n, dtype=float)
        seconds, modulus = 1.0 / raw.rate, None
        report["clock"] = f"sample index at {raw.rate:g} Hz"
    else:
        ticks = raw.ticks.values[:, 0].astype(float)
        bad = ~np.isfinite(ticks)
        if bad.any():
            k = int(np.argmax(bad))
            raise RecordingError(
                f"{raw.where(raw.ticks)}: the time is missing (empty or NaN) at "
                f"{raw.row_word} {int(raw.rows[k])}"
            )
        seconds, modulus = raw.tick_seconds, raw.modulus
        report["clock"] = raw.ticks.columns[0]
    step = np.diff(ticks)
    wraps = 0
    if modulus:
        wrapped = step < -modulus / 2
        wraps = int(wrapped.sum())
        step = np.where(wrapped, step + modulus, step)
    back = step < 0
    if back.any():
        k = int(np.argmax(back))
        column = raw.ticks.label if raw.ticks is not None else "the clock"
        raise RecordingError(
            f"{raw.where()}, {column}: the time goes backwards at {raw.row_word} "
            f"{int(raw.rows[k + 1])}: {ticks[k + 1]:.10g} after {ticks[k]:.10g} "
            f"({step[k] * seconds:+.6g} s)"
        )
    unwrapped = ticks[0] + np.concatenate([[0.0], np.cumsum(step)])
    keep = np.concatenate([[True], step > 0])
    t = unwrapped[keep] * seconds
    if len(t) < 2:
        raise RecordingError(f"{raw.where()}: every sample has the same time")
    report["counter_wraps"] = wraps
    report["clock_modulus_s"] = modulus * seconds if modulus else None
    report["duplicates"] = int(n - keep.sum())
    report["rate_hz"] = raw.rate
    period = 1.0 / raw.rate if raw.rate else float(np.median(np.diff(t)))
    report["period_s"] = period
    dt = np.diff(t)
    gaps = dt > GAP_PERIODS * period
    report["gaps"] = int(gaps.sum())
    report["dropped_samples"] = int(np.maximum(np.round(dt[gaps] / period) - 1, 1).sum())
    report["longest_gap_s"] = float(dt.max()) if gaps.any() else 0.0
    report["start_s"], report["stop_s"] = float(t[0]), float(t[-1])
    return np.flatnonzero(keep), t


def _orientation(raw: RawSensor, values: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``R_{I'S}`` ``(T, 3, 3)`` with a z-up reference; refuses non-unit quaternions and
    non-rotation matrices, naming the first bad line."""
    signal = raw.orientation
    assert signal is not None
    kind, order = raw.orientation_kind, raw.orientation_order
    if kind == "quaternion":
        norm = np.linalg.norm(values, axis=1)
        bad = np.abs(norm - 1) > QUATERNION_TOLERANCE
        if bad.any():
            k = int(np.argmax(bad))
            raise RecordingError(
                f"{raw.where(signal)}: not a unit quaternion at {raw.row_word} {int(rows[k])} "
                f"(norm {norm[k]:.6g}; {int(bad.sum())} of {len(norm)} samples off by more "
                f"than {QUATERNION_TOLERANCE:g})"
            )
        xyzw = values[:, [1, 2, 3, 0]] if order == "wxyz" else values
        rotation = Rotation.from_quat(xyzw).as_matrix()
    elif kind == "matrix":
        m = values.reshape(-1, 3, 3)
        if order == "column-major":
            m = np.swapaxes(m, -1, -2)
        error = np.abs(np.swapaxes(m, -1, -2) @ m - np.eye(3)).max(axis=(-2, -1))
        det = np.linalg.det(m)
        bad = (error > MATRIX_TOLERANCE) | (det <= 0)
        if bad.any():
            k = int(np.argmax(bad))
            raise RecordingError(
                f"{raw.where(signal)}: not a rotation matrix at {raw.row_word} {int(rows[k])} "
                f"(max |RᵀR - I| = {error[k]:.3g}, det = {det[k]:.4g}; tolerance "
                f"{MATRIX_TOLERANCE:g})"
            )
        u, _, vt = np.linalg.svd(m)
        rotation = u @ vt
    else:
        rotation = Rotation.from_euler(order, values, degrees=raw.degrees).as_matrix()
    return REFERENCE_FRAMES[raw.reference] @ rotation
