"""Readers of the two Xsens text exports: Xsens DOT / Movella DOT CSV files and MT Manager (MTi,
MTw) ``.txt`` files, one file per sensor.

Hand-written because Xsens' own SDKs (XDA, the DOT SDK) are not on PyPI and read the devices,
not the exported files; the formats are plain text, documented only by the files themselves.
Columns are found by name, never by position (the set of columns depends on what the user
ticked in the export dialog):

Xsens DOT (``sep=,`` then ``Key:,value`` header lines, a blank line, then the table):
``PacketCounter`` (32-bit), ``SampleTimeFine`` (µs on the device's 32-bit clock, which wraps
about every 71.6 minutes; synchronised sensors share it), ``Quat_W..Quat_Z`` (w first, sensor ->
the DOT's earth frame, ENU) or ``Euler_X..Euler_Z`` (degrees, roll-pitch-yaw:
``R = R_z(yaw) R_y(pitch) R_x(roll)``), ``FreeAcc_X..Z`` (m/s², gravity removed, in the earth
frame), ``Acc_X..Z`` (m/s², specific force in the sensor frame), ``Gyr_X..Z`` (deg/s),
``Mag_X..Z`` (arbitrary units). The header's ``OutputRate:,60Hz`` gives the rate.

MT Manager (``//`` header lines, ``// Update Rate: 100.0Hz``, then a tab- or comma-separated
table): ``PacketCounter`` (16-bit), ``SampleTimeFine`` (0.1 ms ticks, 32-bit; often left empty,
then the clock is ``PacketCounter`` at the update rate: the Awinda station gives all MTw of a
recording one counter), ``Acc_X..Z`` (m/s², specific force, sensor frame), ``Gyr_X..Z``
(rad/s), ``Mag_X..Z`` (arbitrary units), ``FreeAcc_E/N/U`` or ``FreeAcc_X..Z`` (m/s², gravity
removed, earth frame), ``Quat_q0..q3`` (w first), ``Mat[i][j]`` (the sensor -> earth rotation
matrix, row i, column j; the export writes it column by column, ``Mat[1][1] Mat[2][1]
Mat[3][1]`` first, which the reader does not rely on), ``Roll``, ``Pitch``, ``Yaw`` (degrees, as
for the DOT). The earth frame is ENU. The device id is the last ``_``-separated part of the file
name (``MT_012005D6_009-001_00B421EF.txt`` -> ``00B421EF``).

The ``Mat[i][j]`` convention was verified on the MTw fixtures: on still frames the measured
``Acc`` equals ``Rᵀ (0, 0, g)`` within a few degrees with ``R[i-1, j-1] = Mat[i][j]`` and is far
from it with the transpose; every file is checked this way again when read
(:func:`pinkp.imu.checks.check_gravity_direction`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from pinkp.errors import RecordingError
from pinkp.imu.samples import RawSensor, SensorSamples, Signal, build
from pinkp.imu.text import Table, guess_delimiter, parse_table, read_lines

DOT = "xsens-dot"
MT_MANAGER = "mt-manager"
#: How far into a file the column header is looked for.
HEADER_SEARCH_LINES = 64
_CLOCK_COLUMNS = ("PacketCounter", "SampleTimeFine")
_DEVICE_ID = re.compile(r"_([0-9A-Fa-f]{8})$")
_RATE = re.compile(r"([0-9]+(?:\.[0-9]*)?)\s*Hz", re.IGNORECASE)
_PRODUCT = {DOT: "Xsens DOT", MT_MANAGER: "MT Manager"}


def _header_index(lines: list[str]) -> int | None:
    for i, line in enumerate(lines[:HEADER_SEARCH_LINES]):
        cells = {cell.strip() for cell in line.split(guess_delimiter(line))}
        if cells & set(_CLOCK_COLUMNS) and len(cells) >= 3:
            return i
    return None


def detect(lines: list[str]) -> str | None:
    """``"xsens-dot"``, ``"mt-manager"`` or None (not an Xsens export) from a file's lines."""
    h = _header_index(lines)
    if h is None:
        return None
    before = [line.strip() for line in lines[:h]]
    if any(line.startswith("//") for line in before):
        return MT_MANAGER
    if any(
        line.lower().startswith(("sep=", "devicetag", "device tag", "outputrate"))
        for line in before
    ):
        return DOT
    header = {cell.strip() for cell in lines[h].split(guess_delimiter(lines[h]))}
    if header & {"Quat_q0", "Mat[1][1]", "Roll"}:
        return MT_MANAGER
    if header & {"Quat_W", "Euler_X", "FreeAcc_X"}:
        return DOT
    return None


def read_xsens(path: str | Path, lines: list[str] | None = None) -> SensorSamples:
    """One Xsens DOT CSV or MT Manager ``.txt`` export (module docstring), checked
    (:func:`pinkp.imu.samples.build`). Raises :class:`~pinkp.errors.RecordingError`."""
    return build(read_xsens_raw(path, lines))


def read_xsens_raw(path: str | Path, lines: list[str] | None = None) -> RawSensor:
    """The :class:`~pinkp.imu.samples.RawSensor` of an Xsens export, before any check."""
    source = str(path)
    lines = read_lines(path) if lines is None else lines
    kind = detect(lines)
    if kind is None:
        raise RecordingError(
            f"{source}: not an Xsens DOT or MT Manager export (no PacketCounter or "
            "SampleTimeFine column header in its first lines): read it through a mapping "
            "(docs/imu.md)"
        )
    h = _header_index(lines)
    assert h is not None
    meta = _metadata(lines[:h], kind)
    delimiter = None
    if lines and lines[0].strip().lower().startswith("sep="):
        delimiter = lines[0].strip()[4:] or None
    table = parse_table(source, lines, h, delimiter)
    if len(table) == 0:
        raise RecordingError(f"{source}: the table below line {h + 1} has no rows")
    stem = Path(path).stem
    device = _DEVICE_ID.search(stem)
    report: dict = {"metadata": meta}
    if device:
        report["device_id"] = device.group(1)
    tag = meta.get("devicetag") or meta.get("device tag")
    if tag:
        report["device_tag"] = tag
    if table.truncated_line is not None:
        report["truncated_line_dropped"] = table.truncated_line
    rate = None
    rate_text = meta.get("outputrate") if kind == DOT else meta.get("update rate")
    if rate_text:
        match = _RATE.search(rate_text)
        if match:
            rate = float(match.group(1))
    sensor = device.group(1) if (device and kind == MT_MANAGER) else stem
    raw = RawSensor(
        sensor=sensor,
        source=source,
        format=kind,
        rows=table.lines,
        rate=rate,
        reference="ENU",
        hints=_hints(kind),
        report=report,
    )
    _clock(raw, table, kind)
    _orientation(raw, table, kind)
    _acceleration(raw, table)
    gyro = _vector(table, "Gyr_", "XYZ")
    if gyro is not None:
        raw.gyro = gyro
        raw.gyro_unit = "deg/s" if kind == DOT else "rad/s"
    raw.magnetometer = _vector(table, "Mag_", "XYZ")
    return raw


def _metadata(lines: list[str], kind: str) -> dict[str, str]:
    """``key -> value`` of the header lines (keys lower-case, without ``:``)."""
    meta: dict[str, str] = {}
    for line in lines:
        text = line.strip()
        if kind == MT_MANAGER:
            text = text.lstrip("/").strip()
        if ":" not in text:
            continue
        key, value = text.split(":", 1)
        value = value.strip().lstrip(",").strip()
        meta[key.strip().lower()] = value
    return meta


def _hints(kind: str) -> dict[str, str]:
    product = _PRODUCT[kind]
    mapping = "read the file through a mapping (docs/imu.md)"
    gyro_unit = "deg/s" if kind == DOT else "rad/s"
    return {
        "acceleration.unit=g": (
            f"{product} exports write Acc_* in m/s²: convert the columns, or {mapping} with "
            "[acceleration] unit = 'g'"
        ),
        "acceleration.unit=m/s^2": f"{product} exports write m/s²",
        "acceleration.gravity=removed": (
            f"{product} writes Acc_* with gravity (specific force) and FreeAcc_* without: "
            f"rename the columns, or {mapping} with gravity = 'removed'"
        ),
        "acceleration.gravity=included": (
            f"{product} writes FreeAcc_* with gravity removed: use the Acc_* columns, or "
            f"{mapping} with gravity = 'included'"
        ),
        "acceleration.sign": f"{product} writes +g up when still: negate Acc_*",
        "orientation": (
            "the file's orientation is not the Xsens convention (quaternion w first, Mat[i][j] "
            "= row i, column j of the sensor-to-earth rotation): check the columns, or "
            f"{mapping}"
        ),
        "gyro.unit=deg/s": (
            f"{product} exports write Gyr_* in {gyro_unit}: convert the columns, or {mapping} "
            "with [gyro] unit = 'deg/s'"
        ),
        "gyro.unit=rad/s": (
            f"{product} exports write Gyr_* in {gyro_unit}: convert the columns, or {mapping} "
            "with [gyro] unit = 'rad/s'"
        ),
    }


def _columns(table: Table, names: list[str]) -> Signal | None:
    """The columns ``names`` if the table has all of them, None if none; a partial set raises."""
    have = [n for n in names if table.has(n)]
    if not have:
        return None
    if len(have) != len(names):
        missing = [n for n in names if not table.has(n)]
        raise RecordingError(
            f"{table.source}: the header has {', '.join(have)} but not {', '.join(missing)}"
        )
    return Signal(np.stack([table.numbers(n) for n in names], axis=1), tuple(names))


def _vector(table: Table, prefix: str, axes: str) -> Signal | None:
    return _columns(table, [prefix + a for a in axes])


def _clock(raw: RawSensor, table: Table, kind: str) -> None:
    """SampleTimeFine when it has values, else PacketCounter at the rate."""
    if table.has("SampleTimeFine") and not table.is_empty("SampleTimeFine"):
        raw.ticks = _columns(table, ["SampleTimeFine"])
        raw.tick_seconds = 1e-6 if kind == DOT else 1e-4
        raw.modulus = 2.0**32
    elif table.has("PacketCounter") and not table.is_empty("PacketCounter"):
        if not raw.rate:
            raise RecordingError(
                f"{raw.source}: SampleTimeFine is empty or absent and the header gives no rate "
                "(OutputRate / Update Rate) to time PacketCounter with"
            )
        raw.ticks = _columns(table, ["PacketCounter"])
        raw.tick_seconds = 1.0 / raw.rate
        raw.modulus = 2.0**32 if kind == DOT else 2.0**16
    elif not raw.rate:
        raise RecordingError(f"{raw.source}: no SampleTimeFine, no PacketCounter and no rate")


def _orientation(raw: RawSensor, table: Table, kind: str) -> None:
    for names in (
        ["Quat_W", "Quat_X", "Quat_Y", "Quat_Z"],
        ["Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3"],
    ):
        signal = _columns(table, names)
        if signal is not None:
            raw.orientation, raw.orientation_kind, raw.orientation_order = (
                signal,
                "quaternion",
                "wxyz",
            )
            return
    matrix = [f"Mat[{i}][{j}]" for i in (1, 2, 3) for j in (1, 2, 3)]  # row-major by name
    signal = _columns(table, matrix)
    if signal is not None:
        raw.orientation, raw.orientation_kind, raw.orientation_order = (
            signal,
            "matrix",
            "row-major",
        )
        return
    for names in (["Euler_X", "Euler_Y", "Euler_Z"], ["Roll", "Pitch", "Yaw"]):
        signal = _columns(table, names)
        if signal is not None:
            raw.orientation, raw.orientation_kind, raw.orientation_order = signal, "euler", "xyz"
            raw.degrees = True
            return


def _acceleration(raw: RawSensor, table: Table) -> None:
    """Acc (measured specific force) when present, else FreeAcc; with both, FreeAcc is only
    checked."""
    acc = _vector(table, "Acc_", "XYZ")
    free = _vector(table, "FreeAcc_", "XYZ")
    if free is None:
        free = _vector(table, "FreeAcc_", "ENU")
    if acc is not None:
        raw.acceleration = acc
        raw.free_acceleration = free
    elif free is not None:
        raw.acceleration = free
        raw.gravity, raw.acceleration_frame = "removed", "reference"
