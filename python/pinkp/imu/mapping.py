"""Any CSV or parquet IMU recording through a small TOML mapping that says what the columns are.

Hand-written (a schema checked key by key) rather than a generic config loader, so a typo in a
key or a unit is an error naming the mapping file and the key, not a silently ignored setting.
docs/imu.md has the full reference and examples; in short::

    rate = 100.0                        # Hz (optional with a time column)
    [time]
    column = "timestamp"
    unit = "ms"                         # s | ms | us | ns
    [orientation]                       # optional: without it, imufusion estimates one
    kind = "quaternion"                 # quaternion | matrix | euler
    order = "wxyz"                      # wxyz | xyzw; row-major | column-major; "xyz", "ZYX", ...
    columns = ["qw", "qx", "qy", "qz"]
    frame = "ENU"                       # ENU | NED | NWU | z-up
    [acceleration]
    columns = ["ax", "ay", "az"]
    unit = "m/s^2"                      # m/s^2 | g
    gravity = "included"                # included | removed
    frame = "sensor"                    # sensor | reference
    [gyro]
    columns = ["gx", "gy", "gz"]
    unit = "rad/s"                      # rad/s | deg/s

Layouts: one file per sensor (the default: every data file is a sensor named by its stem), one
file with a ``sensor_column`` telling the sensors' rows apart, or ``[sensors.<name>]`` tables
giving each sensor its ``file``, ``id`` and any section overrides (column names may hold
``{sensor}``, replaced by the sensor's name).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pinkp.config import read_toml
from pinkp.errors import InputError, RecordingError
from pinkp.imu.samples import REFERENCE_FRAMES, RawSensor, SensorSamples, Signal, build
from pinkp.imu.text import parse_table, read_lines

#: Seconds per unit of a time column; "samples": a sample counter at the mapping's ``rate``.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "samples": None}
ACCELERATION_UNIT_NAMES = {"m/s^2": "m/s^2", "m/s2": "m/s^2", "m/s²": "m/s^2", "g": "g"}
GYRO_UNIT_NAMES = {"rad/s": "rad/s", "deg/s": "deg/s"}
QUATERNION_ORDERS = ("wxyz", "xyzw")
MATRIX_ORDERS = ("row-major", "column-major")
_EULER = re.compile(r"^([xyz]{3}|[XYZ]{3})$")

_TOP_KEYS = {
    "format", "delimiter", "comment", "skip_rows", "rate", "file", "sensor_column", "time",
    "orientation", "acceleration", "gyro", "magnetometer", "sensors",
}  # fmt: skip
_SECTION_KEYS = {
    "time": {"column", "unit", "modulus"},
    "orientation": {"kind", "order", "columns", "degrees", "frame"},
    "acceleration": {"columns", "unit", "gravity", "frame", "sign"},
    "gyro": {"columns", "unit"},
    "magnetometer": {"columns", "unit"},
}
_SENSOR_KEYS = {"file", "id", "rate", *_SECTION_KEYS}


@dataclass(frozen=True)
class SensorSpec:
    """One ``[sensors.<name>]`` table."""

    name: str
    file: str | None
    id: str | None
    rate: float | None
    sections: dict[str, dict[str, Any]]


@dataclass(frozen=True)
class ImuMapping:
    """A parsed, validated mapping (module docstring)."""

    source: str
    format: str | None
    delimiter: str | None
    comment: str | None
    skip_rows: int
    rate: float | None
    file: str | None
    sensor_column: str | None
    sections: dict[str, dict[str, Any]]
    sensors: tuple[SensorSpec, ...]

    def sections_of(self, spec: SensorSpec | None, name: str) -> dict[str, dict[str, Any]]:
        """The sections for sensor ``name``: the top-level ones with the sensor's overrides,
        ``{sensor}`` replaced in column names, validated."""
        merged = {k: dict(v) for k, v in self.sections.items()}
        if spec is not None:
            for key, table in spec.sections.items():
                merged.setdefault(key, {}).update(table)
        for table in merged.values():
            if "columns" in table:
                table["columns"] = [c.replace("{sensor}", name) for c in table["columns"]]
            if "column" in table:
                table["column"] = table["column"].replace("{sensor}", name)
        where = f"{self.source}" + (f", [sensors.{spec.name}]" if spec is not None else "")
        for key, table in merged.items():
            _check_section(where, key, table)
        if "acceleration" not in merged and "orientation" not in merged:
            raise InputError(f"{where}: the mapping has neither [acceleration] nor [orientation]")
        return merged


def load_mapping(path: str | Path) -> ImuMapping:
    """Read and validate a mapping TOML. Raises :class:`~pinkp.errors.InputError` naming the
    file and the key."""
    source = str(path)
    data = read_toml(path, "IMU mapping")
    _unknown(source, "the mapping", data, _TOP_KEYS)
    fmt = _optional(source, data, "format", str)
    if fmt is not None and fmt not in ("csv", "parquet"):
        raise InputError(f"{source}: format = {fmt!r}: expected 'csv' or 'parquet'")
    skip = _optional(source, data, "skip_rows", int) or 0
    if skip < 0:
        raise InputError(f"{source}: skip_rows must be >= 0, got {skip}")
    rate = _rate(source, data.get("rate"))
    sections = {}
    for key in _SECTION_KEYS:
        if key in data:
            table = data[key]
            if not isinstance(table, dict):
                raise InputError(f"{source}: {key} must be a table ([{key}])")
            _unknown(source, f"[{key}]", table, _SECTION_KEYS[key])
            sections[key] = dict(table)
    specs = []
    sensors = data.get("sensors", {})
    if not isinstance(sensors, dict):
        raise InputError(f"{source}: sensors must be a table of [sensors.<name>] tables")
    for name, table in sensors.items():
        if not isinstance(table, dict):
            raise InputError(f"{source}: [sensors.{name}] must be a table, got {table!r}")
        _unknown(source, f"[sensors.{name}]", table, _SENSOR_KEYS)
        own = {}
        for key in _SECTION_KEYS:
            if key in table:
                if not isinstance(table[key], dict):
                    raise InputError(f"{source}: [sensors.{name}.{key}] must be a table")
                _unknown(source, f"[sensors.{name}.{key}]", table[key], _SECTION_KEYS[key])
                own[key] = dict(table[key])
        ident = table.get("id")
        if ident is not None and not isinstance(ident, (str, int)):
            raise InputError(f"{source}: [sensors.{name}] id must be a string or an integer")
        specs.append(
            SensorSpec(
                name=name,
                file=_optional(source, table, "file", str),
                id=None if ident is None else str(ident),
                rate=_rate(source, table.get("rate")),
                sections=own,
            )
        )
    mapping = ImuMapping(
        source=source,
        format=fmt,
        delimiter=_optional(source, data, "delimiter", str),
        comment=_optional(source, data, "comment", str),
        skip_rows=skip,
        rate=rate,
        file=_optional(source, data, "file", str),
        sensor_column=_optional(source, data, "sensor_column", str),
        sections=sections,
        sensors=tuple(specs),
    )
    for spec in mapping.sensors or (None,):
        merged = mapping.sections_of(spec, spec.name if spec else "sensor")
        has_rate = bool((spec and spec.rate) or rate)
        if "time" not in merged and not has_rate:
            raise InputError(f"{source}: no [time] table and no rate: one of them makes the clock")
        if "time" in merged and merged["time"]["unit"] == "samples" and not has_rate:
            raise InputError(f"{source}: [time] unit = 'samples' needs rate (Hz)")
    return mapping


def _unknown(source: str, where: str, table: dict, allowed: set[str]) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise InputError(
            f"{source}: {where} has unknown key(s) {', '.join(extra)} "
            f"(allowed: {', '.join(sorted(allowed))})"
        )


def _optional(source: str, table: dict, key: str, kind: type):
    value = table.get(key)
    if value is not None and (not isinstance(value, kind) or isinstance(value, bool)):
        raise InputError(f"{source}: {key} must be a {kind.__name__}, got {value!r}")
    return value


def _rate(source: str, value) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise InputError(f"{source}: rate must be a positive number (Hz), got {value!r}")
    return float(value)


def _choice(where: str, section: str, table: dict, key: str, choices) -> str:
    if key not in table:
        raise InputError(
            f"{where}: [{section}] needs {key} (one of {', '.join(map(repr, choices))})"
        )
    value = table[key]
    if value not in choices:
        raise InputError(
            f"{where}: [{section}] {key} = {value!r}: expected one of "
            f"{', '.join(map(repr, choices))}"
        )
    return value


def _check_section(where: str, key: str, table: dict) -> None:
    """Validate one merged section (raises :class:`~pinkp.errors.InputError`)."""
    if key == "time":
        if not isinstance(table.get("column"), str):
            raise InputError(f"{where}: [time] needs column (the time column's name)")
        _choice(where, key, table, "unit", tuple(TIME_UNITS))
        modulus = table.get("modulus")
        if modulus is not None and (isinstance(modulus, bool) or not modulus > 0):
            raise InputError(f"{where}: [time] modulus must be a positive number")
        return
    want = {"orientation": None, "acceleration": 3, "gyro": 3, "magnetometer": 3}[key]
    columns = table.get("columns")
    if not isinstance(columns, list) or not all(isinstance(c, str) and c for c in columns):
        raise InputError(f"{where}: [{key}] needs columns (a list of column names)")
    if key == "orientation":
        kind = _choice(where, key, table, "kind", ("quaternion", "matrix", "euler"))
        want = {"quaternion": 4, "matrix": 9, "euler": 3}[kind]
        if kind == "quaternion":
            _choice(where, key, table, "order", QUATERNION_ORDERS)
        elif kind == "matrix":
            _choice(where, key, table, "order", MATRIX_ORDERS)
        else:
            order = table.get("order")
            if not isinstance(order, str) or not _EULER.match(order):
                raise InputError(
                    f"{where}: [orientation] order = {order!r}: an Euler sequence is three "
                    "axes, lower-case for extrinsic ('xyz') or upper-case for intrinsic ('ZYX')"
                )
            if not isinstance(table.get("degrees"), bool):
                raise InputError(f"{where}: [orientation] needs degrees = true or false (Euler)")
        _choice(where, key, table, "frame", tuple(REFERENCE_FRAMES))
    if len(columns) != want:
        raise InputError(f"{where}: [{key}] columns has {len(columns)} names, expected {want}")
    if key == "acceleration":
        _choice(where, key, table, "unit", tuple(ACCELERATION_UNIT_NAMES))
        _choice(where, key, table, "gravity", ("included", "removed"))
        _choice(where, key, table, "frame", ("sensor", "reference"))
        if table.get("sign", 1) not in (1, -1):
            raise InputError(f"{where}: [acceleration] sign must be 1 or -1")
    if key == "gyro":
        _choice(where, key, table, "unit", tuple(GYRO_UNIT_NAMES))


class _Data:
    """One data file's columns (CSV through :mod:`pinkp.imu.text`, parquet through polars)."""

    def __init__(self, path: Path, mapping: ImuMapping) -> None:
        self.source = str(path)
        self._numbers: dict[str, np.ndarray] = {}
        fmt = mapping.format or ("parquet" if path.suffix.lower() == ".parquet" else "csv")
        if fmt == "parquet":
            import polars as pl

            try:
                self._frame = pl.read_parquet(path)
            except Exception as exc:  # polars raises several unrelated types for bad files
                raise RecordingError(f"{path}: cannot read the parquet file ({exc})") from exc
            self.columns = set(self._frame.columns)
            self.rows = np.arange(1, self._frame.height + 1)
            self.row_word = "row"
            self._table = None
        else:
            lines = read_lines(path)
            i = mapping.skip_rows
            comment = mapping.comment
            while i < len(lines) and (
                not lines[i].strip() or (comment and lines[i].lstrip().startswith(comment))
            ):
                i += 1
            if i >= len(lines):
                raise RecordingError(f"{path}: no header line after line {mapping.skip_rows}")
            self._table = parse_table(self.source, lines, i, mapping.delimiter, comment)
            self.columns = set(self._table.header)
            self.rows = self._table.lines
            self.row_word = "line"

    def require(self, names: list[str], where: str, mapping: str) -> None:
        missing = [n for n in names if n not in self.columns]
        if missing:
            shown = ", ".join(sorted(self.columns))
            raise RecordingError(
                f"{where}: the mapping {mapping} names column(s) {', '.join(missing)}, which "
                f"the file does not have (it has: {shown})"
            )

    def numbers(self, name: str) -> np.ndarray:
        if name not in self._numbers:
            self._numbers[name] = self._read_numbers(name)
        return self._numbers[name]

    def _read_numbers(self, name: str) -> np.ndarray:
        if self._table is not None:
            return self._table.numbers(name)
        import polars as pl

        column = self._frame[name]
        if column.dtype.is_temporal():
            if column.dtype == pl.Duration:
                return column.dt.total_nanoseconds().cast(pl.Float64).to_numpy() * 1e-9
            return column.dt.epoch("ns").cast(pl.Float64).to_numpy() * 1e-9
        try:
            return column.cast(pl.Float64, strict=True).to_numpy().astype(float)
        except Exception:  # polars' InvalidOperationError and friends
            raise RecordingError(
                f"{self.source}: column {name!r} ({column.dtype}) is not numeric"
            ) from None

    def text(self, name: str) -> np.ndarray:
        if self._table is not None:
            return np.asarray(self._table.text(name), dtype=object)
        import polars as pl

        return np.asarray(self._frame[name].cast(pl.Utf8).to_list(), dtype=object)

    def is_temporal(self, name: str) -> bool:
        return self._table is None and self._frame[name].dtype.is_temporal()


def read_mapped(paths, mapping: str | Path | ImuMapping) -> list[SensorSamples]:
    """Every sensor of ``paths`` (files or folders) as ``mapping`` describes (module
    docstring), read and checked."""
    from pinkp.imu.recording import data_files

    m = mapping if isinstance(mapping, ImuMapping) else load_mapping(mapping)
    given = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    cache: dict[Path, _Data] = {}

    def data(path: Path) -> _Data:
        key = path.resolve()
        if key not in cache:
            cache[key] = _Data(path, m)
        return cache[key]

    jobs: list[tuple[str, Path, str | None, SensorSpec | None]] = []
    if m.sensors:
        files = None
        for spec in m.sensors:
            name = spec.file or m.file
            if name is not None:
                path = _resolve(name.replace("{sensor}", spec.name), given, m)
            else:
                files = files if files is not None else data_files(given)
                if len(files) != 1:
                    raise InputError(
                        f"{m.source}: [sensors.{spec.name}] has no file and {len(files)} data "
                        'files were given: set file = "..." for it (or at the top)'
                    )
                path = files[0]
            ident = spec.id if spec.id is not None else (spec.name if m.sensor_column else None)
            jobs.append((spec.name, path, ident, spec))
    else:
        files = [_resolve(m.file, given, m)] if m.file else data_files(given)
        for path in files:
            if m.sensor_column is None:
                jobs.append((path.stem, path, None, None))
                continue
            d = data(path)
            d.require([m.sensor_column], d.source, m.source)
            seen: dict[str, None] = {}
            for value in d.text(m.sensor_column):
                seen.setdefault(str(value), None)
            jobs.extend((value, path, value, None) for value in seen)
    return [build(_raw(m, name, data(path), ident, spec)) for name, path, ident, spec in jobs]


def _resolve(name: str, given: list[Path], m: ImuMapping) -> Path:
    """A mapping's file name: as given if absolute, else in a given folder, a given file of
    that name, or next to the mapping."""
    p = Path(name)
    candidates = [p] if p.is_absolute() else []
    for g in given:
        if g.is_dir():
            candidates.append(g / p)
        elif g.name == p.name or g == p:
            candidates.append(g)
    candidates.append(Path(m.source).parent / p)
    for c in candidates:
        if c.is_file():
            return c
    raise RecordingError(
        f"{m.source}: file {name!r} is not in {', '.join(map(str, given)) or 'the given paths'} "
        "nor next to the mapping"
    )


def _hints(source: str) -> dict[str, str]:
    def set_(section: str, text: str) -> str:
        return f"set {text} in [{section}] of the mapping {source}"

    return {
        "acceleration.unit=g": set_("acceleration", "unit = 'g'"),
        "acceleration.unit=m/s^2": set_("acceleration", "unit = 'm/s^2'"),
        "acceleration.gravity=removed": set_("acceleration", "gravity = 'removed'"),
        "acceleration.gravity=included": set_("acceleration", "gravity = 'included'"),
        "acceleration.sign": (
            f"a z-down reference frame reads like this too: check frame in [orientation] of "
            f"{source} (NED?); else {set_('acceleration', 'sign = -1')}"
        ),
        "orientation": (
            f"check order (wxyz or xyzw; row-major or column-major; the Euler sequence) and "
            f"frame in [orientation] of the mapping {source}"
        ),
        "gyro.unit=deg/s": set_("gyro", "unit = 'deg/s'"),
        "gyro.unit=rad/s": set_("gyro", "unit = 'rad/s'"),
    }


def _raw(
    m: ImuMapping, name: str, d: _Data, ident: str | None, spec: SensorSpec | None
) -> RawSensor:
    sections = m.sections_of(spec, name)
    where = f"{d.source}: sensor {name!r}"
    if ident is not None:
        d.require([m.sensor_column], where, m.source)
        index = np.flatnonzero(d.text(m.sensor_column) == ident)
        if len(index) == 0:
            raise RecordingError(
                f"{where}: no row has {m.sensor_column} = {ident!r} (the mapping {m.source})"
            )
    else:
        index = np.arange(len(d.rows))
    wanted = [c for table in sections.values() for c in table.get("columns", [])]
    if "time" in sections:
        wanted.append(sections["time"]["column"])
    d.require(wanted, where, m.source)

    def signal(key: str) -> Signal | None:
        table = sections.get(key)
        if table is None:
            return None
        columns = table["columns"]
        return Signal(np.stack([d.numbers(c)[index] for c in columns], axis=1), tuple(columns))

    report: dict = {"mapping": m.source}
    if ident is not None:
        report["id"] = ident
    raw = RawSensor(
        sensor=name,
        source=d.source,
        format="mapping",
        rows=d.rows[index],
        row_word=d.row_word,
        rate=(spec.rate if spec is not None and spec.rate else None) or m.rate,
        hints=_hints(m.source),
        report=report,
    )
    if "time" in sections:
        column, unit = sections["time"]["column"], sections["time"]["unit"]
        raw.ticks = Signal(d.numbers(column)[index][:, None], (column,))
        if d.is_temporal(column):
            raw.tick_seconds = 1.0
        elif unit == "samples":
            raw.tick_seconds = 1.0 / raw.rate
        else:
            raw.tick_seconds = TIME_UNITS[unit]
        raw.modulus = sections["time"].get("modulus")
        report["units"] = {"time": unit}
    if "orientation" in sections:
        table = sections["orientation"]
        raw.orientation = signal("orientation")
        raw.orientation_kind, raw.orientation_order = table["kind"], table["order"]
        raw.degrees = bool(table.get("degrees", False))
        raw.reference = table["frame"]
    if "acceleration" in sections:
        table = sections["acceleration"]
        raw.acceleration = signal("acceleration")
        raw.acceleration_unit = ACCELERATION_UNIT_NAMES[table["unit"]]
        raw.gravity, raw.acceleration_frame = table["gravity"], table["frame"]
        raw.acceleration_sign = float(table.get("sign", 1))
    if "gyro" in sections:
        raw.gyro = signal("gyro")
        raw.gyro_unit = GYRO_UNIT_NAMES[sections["gyro"]["unit"]]
    raw.magnetometer = signal("magnetometer")
    return raw
