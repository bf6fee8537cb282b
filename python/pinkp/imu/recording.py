"""Several sensors joined on common time and resampled: :func:`read_recording`.

The sensors of one recording each keep their own clock, start and stop at different times and
drop samples on their own. :func:`join` maps them to links (:class:`~pinkp.imu.SensorMap`), aligns
wrapped 32-bit clocks, keeps the span every sensor covers (the overlap), refuses a gap longer
than :data:`MAX_GAP` inside it, and resamples every sensor onto one grid at ``fps``: orientations
by spherical linear interpolation (scipy's :class:`~scipy.spatial.transform.Slerp`), vectors
linearly, so samples lost in shorter gaps are interpolated across (and counted).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pinkp.body import IMU_LINKS
from pinkp.errors import InputError, RecordingError
from pinkp.imu import checks
from pinkp.imu.samples import GAP_PERIODS, SensorSamples
from pinkp.imu.sensormap import SensorMap

#: The longest gap (s) between two samples of a sensor that :func:`join` interpolates across;
#: a longer one inside the common span is refused (at 60 Hz, 30 samples: more than a step of
#: walking, which a straight line cannot stand in for).
MAX_GAP = 0.5
#: File suffixes read from a folder (other files, a README or a LICENSE, are skipped).
DATA_SUFFIXES = (".csv", ".txt", ".tsv", ".parquet")


@dataclass(frozen=True, eq=False)
class ImuRecording:
    """Several sensors joined on common time and resampled to ``fps``. Arrays are read-only."""

    links: tuple[str, ...]
    """The link of each sensor, in the order asked for (e.g. :data:`pinkp.body.IMU_LINKS`)."""
    sensors: tuple[str, ...]
    """The sensor id of each link."""
    t: np.ndarray
    """``(T,)`` seconds at ``fps``, 0 at the first common sample."""
    fps: float
    orientation: np.ndarray
    """``(T, N, 3, 3)`` ``R_{I'_k S_k}`` (slerp-resampled)."""
    specific_force: np.ndarray
    """``(T, N, 3)`` ``f_S``, m/s² (linear resampling)."""
    gyro: np.ndarray | None
    """``(T, N, 3)`` rad/s, or None when any sensor lacks a gyro."""
    reports: dict[str, dict]
    """Per sensor id: its :attr:`SensorSamples.report` plus the resampling (``link``,
    ``overlap_s``, ``trimmed_start_s``, ``trimmed_end_s``, ``frames``, ``gaps_in_overlap``,
    ``longest_gap_in_overlap_s``, ``interpolated_frames``, ``clock_shift_s``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "links", tuple(self.links))
        object.__setattr__(self, "sensors", tuple(self.sensors))
        n, frames = len(self.links), len(self.t)
        shapes = {
            "t": (frames,),
            "orientation": (frames, n, 3, 3),
            "specific_force": (frames, n, 3),
            "gyro": (frames, n, 3),
        }
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value is None:
                continue
            value = np.array(value, dtype=np.float64)
            if value.shape != shape:
                raise InputError(f"ImuRecording.{name} has shape {value.shape}, expected {shape}")
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        if len(self.sensors) != n:
            raise InputError(f"ImuRecording: {len(self.sensors)} sensors for {n} links")

    @property
    def frames(self) -> int:
        """The number of frames ``T``."""
        return len(self.t)

    def span(self, start: float, stop: float) -> slice:
        """The frames with ``start <= t < stop`` (seconds)."""
        lo = int(np.searchsorted(self.t, start - 1e-9 / self.fps, side="left"))
        hi = int(np.searchsorted(self.t, stop - 1e-9 / self.fps, side="left"))
        return slice(lo, max(lo, hi))

    def still(self) -> np.ndarray:
        """``(T, N)`` whether each sensor is still at each frame
        (:func:`pinkp.imu.checks.still_mask`: low specific-force variance and no turning over a
        short window)."""
        return np.stack(
            [
                checks.still_mask(self.t, self.specific_force[:, k], self.orientation[:, k])
                for k in range(len(self.links))
            ],
            axis=1,
        )

    def still_spans(self, min_duration: float = 1.0) -> list[tuple[float, float]]:
        """``[(start, stop), ...]`` seconds during which every sensor is still, each at least
        ``min_duration`` long: candidates for the calibration stages of
        :func:`pinkp.runtime.calibration.calibrate` (``orientation[recording.span(a, b)]``)."""
        out = []
        for a, b in checks.spans(self.still().all(axis=1)):
            start, stop = float(self.t[a]), float(self.t[b - 1]) + 1.0 / self.fps
            if stop - start >= min_duration - 1e-9:
                out.append((start, stop))
        return out


def data_files(paths: Sequence[str | Path] | str | Path) -> list[Path]:
    """The files of ``paths``: files as given, folders expanded to their files with a data
    suffix (:data:`DATA_SUFFIXES`; hidden files skipped), sorted by name."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(
                sorted(
                    f
                    for f in p.iterdir()
                    if f.is_file()
                    and not f.name.startswith(".")
                    and f.suffix.lower() in DATA_SUFFIXES
                )
            )
        elif p.is_file():
            out.append(p)
        else:
            raise RecordingError(f"{p}: no such file or folder")
    if not out:
        shown = ", ".join(str(p) for p in paths)
        raise RecordingError(f"{shown}: no IMU files (suffixes {', '.join(DATA_SUFFIXES)})")
    return out


def read_sensors(
    paths: Sequence[str | Path] | str | Path, mapping: str | Path | None = None
) -> list[SensorSamples]:
    """Every sensor of ``paths`` (files or folders), read and checked: Xsens DOT CSV and MT
    Manager ``.txt`` files are detected; with ``mapping`` (a TOML, docs/imu.md) the files are
    read as it describes."""
    if mapping is not None:
        from pinkp.imu.mapping import read_mapped

        return read_mapped(paths, mapping)
    from pinkp.imu.text import read_lines
    from pinkp.imu.xsens import read_xsens

    out = []
    for path in data_files(paths):
        if path.suffix.lower() == ".parquet":
            raise RecordingError(
                f"{path}: a parquet file needs a mapping that says what its columns are "
                "(docs/imu.md)"
            )
        out.append(read_xsens(path, read_lines(path)))
    return out


def read_recording(
    paths: Sequence[Path] | Path,
    sensor_map: SensorMap | Mapping[str, str] | None,
    links: Sequence[str] = IMU_LINKS,
    fps: float = 60.0,
    mapping: Path | None = None,
) -> ImuRecording:
    """Read the sensors of ``paths`` (:func:`read_sensors`) and :func:`join` them.

    ``paths``: files or folders (a folder: every data file in it); the format is detected
    (Xsens DOT CSV, MT Manager ``.txt``) unless ``mapping`` (a TOML, docs/imu.md) describes a
    generic CSV / parquet layout. ``sensor_map``: sensor -> link (:class:`SensorMap`, a dict,
    or None for sensors named by their links). Raises :class:`~pinkp.errors.RecordingError`
    (the files) or :class:`~pinkp.errors.InputError` (the arguments, a malformed mapping),
    naming the file, sensor and column; nothing is returned half-built.
    """
    return join(read_sensors(paths, mapping), sensor_map, links, fps)


def join(
    samples: Sequence[SensorSamples],
    sensor_map: SensorMap | Mapping[str, str] | None,
    links: Sequence[str] = IMU_LINKS,
    fps: float = 60.0,
) -> ImuRecording:
    """Sensors on common time (module docstring): map them to ``links``, keep the overlap,
    resample to ``fps``. Raises :class:`~pinkp.errors.RecordingError` for unmapped sensors,
    links without a sensor or with two, a sensor without orientation or accelerometer, no
    overlap, or a gap longer than :data:`MAX_GAP` in the overlap."""
    links = tuple(links)
    if not links or len(set(links)) != len(links) or not all(isinstance(x, str) for x in links):
        raise InputError(f"links must be distinct link names, got {links!r}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be a positive number, got {fps!r}")
    smap = SensorMap.identity(links) if sensor_map is None else SensorMap.of(sensor_map)
    chosen = _assign(samples, smap, links)
    for link, s in zip(links, chosen, strict=True):
        missing = [n for n in ("orientation", "specific_force") if getattr(s, n) is None]
        if missing:
            raise RecordingError(
                f"{s.source}: sensor {s.sensor!r} (link {link}) has no "
                f"{' and no '.join(m.replace('_', ' ') for m in missing)}"
            )
    times, shifts = _align_clocks(chosen)
    start = max(float(t[0]) for t in times)
    stop = min(float(t[-1]) for t in times)
    if stop - start < 1.0 / fps:
        spans = "; ".join(
            f"{s.sensor!r} {t[0]:.3f}..{t[-1]:.3f} s" for s, t in zip(chosen, times, strict=True)
        )
        raise RecordingError(
            f"the sensors' times do not overlap (each sensor's span on its clock: {spans})"
        )
    # a thousandth of a frame of slack: clocks tick in whole µs or 0.1 ms, not in 1/fps
    frames = math.floor((stop - start) * fps + 1e-3) + 1
    grid = start + np.arange(frames) / fps
    grid[-1] = min(grid[-1], stop)
    orientation = np.empty((frames, len(links), 3, 3))
    force = np.empty((frames, len(links), 3))
    have_gyro = all(s.gyro is not None for s in chosen)
    gyro = np.empty((frames, len(links), 3)) if have_gyro else None
    reports: dict[str, dict] = {}
    for k, (link, s, t, shift) in enumerate(zip(links, chosen, times, shifts, strict=True)):
        report = dict(s.report)
        report.update(_gaps(s, t, start, stop, grid))
        report.update(
            link=link,
            overlap_s=[start, stop],
            trimmed_start_s=start - float(t[0]),
            trimmed_end_s=float(t[-1]) - stop,
            frames=frames,
            clock_shift_s=shift,
        )
        reports[s.sensor] = report
        orientation[:, k] = Slerp(t, Rotation.from_matrix(s.orientation))(grid).as_matrix()
        force[:, k] = _interp(grid, t, s.specific_force)
        if gyro is not None:
            gyro[:, k] = _interp(grid, t, s.gyro)
    return ImuRecording(
        links=links,
        sensors=tuple(s.sensor for s in chosen),
        t=grid - start,
        fps=float(fps),
        orientation=orientation,
        specific_force=force,
        gyro=gyro,
        reports=reports,
    )


def _assign(
    samples: Sequence[SensorSamples], smap: SensorMap, links: tuple[str, ...]
) -> list[SensorSamples]:
    """The sensor of each link; errors list every unmapped sensor and missing link at once."""
    if not samples:
        raise RecordingError("no sensors were read")
    unmapped = []
    by_link: dict[str, list[SensorSamples]] = {}
    for s in samples:
        found = smap.match(s)
        if found is None:
            unmapped.append(s)
        else:
            by_link.setdefault(found[1], []).append(s)
    origin = f" ({smap.source})" if smap.source else ""
    if unmapped:
        names = "; ".join(f"{s.sensor!r} ({s.source})" for s in unmapped)
        keys = ", ".join(repr(k) for k in smap.entries) or "none"
        raise RecordingError(
            f"{len(unmapped)} sensor(s) not in the sensor map{origin}: {names}. The map's keys: "
            f"{keys}; add each sensor (its device id, file stem or file-name prefix) with its "
            "link (a link not asked for leaves the sensor out)"
        )
    twice = {link: group for link, group in by_link.items() if link in links and len(group) > 1}
    if twice:
        text = "; ".join(
            f"{link}: " + ", ".join(f"{s.sensor!r} ({s.source})" for s in group)
            for link, group in twice.items()
        )
        raise RecordingError(f"several sensors map to one link{origin}: {text}")
    missing = [link for link in links if link not in by_link]
    if missing:
        mapped = ", ".join(
            f"{s.sensor!r} -> {link}" for link, group in by_link.items() for s in group
        )
        raise RecordingError(
            f"no sensor for the link(s) {', '.join(missing)}{origin}; the sensors map to: "
            f"{mapped or 'nothing'}"
        )
    return [by_link[link][0] for link in links]


def _align_clocks(chosen: list[SensorSamples]) -> tuple[list[np.ndarray], list[float]]:
    """The sensors' times with wrapped clocks (a known modulus) shifted by whole moduli to the
    first such sensor's: a sensor that started after its 32-bit clock wrapped reads small
    times while the others read large ones."""
    times, shifts = [], []
    reference = None
    for s in chosen:
        t = np.asarray(s.t)
        modulus = s.report.get("clock_modulus_s")
        shift = 0.0
        if modulus:
            if reference is None:
                reference = float(t[0])
            else:
                shift = round((reference - float(t[0])) / modulus) * modulus
        times.append(t + shift if shift else t)
        shifts.append(float(shift))
    return times, shifts


def _gaps(s: SensorSamples, t: np.ndarray, start: float, stop: float, grid: np.ndarray) -> dict:
    """Gaps of a sensor inside the overlap; refuses one longer than :data:`MAX_GAP`."""
    period = s.period
    dt = np.diff(t)
    inside = (t[1:] > start) & (t[:-1] < stop)
    gap = (dt > GAP_PERIODS * period) & inside
    long = np.flatnonzero((dt > MAX_GAP) & inside)
    if len(long):
        k = int(long[np.argmax(dt[long])])
        raise RecordingError(
            f"{s.source}: sensor {s.sensor!r}, column {s.report.get('clock', 'time')}: no sample "
            f"for {dt[k]:.3f} s from t = {t[k] - start:.3f} s of the recording "
            f"({t[k]:.6f} s on the sensor's clock), longer than the {MAX_GAP:g} s that are "
            "interpolated across"
        )
    index = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 2)
    # a frame stands in for a lost sample when it is more than half a period from both ends
    # of a gap (frames next to a kept sample are that sample, give or take clock drift)
    margin = 0.5 * period
    within = (
        (grid > t[index] + margin)
        & (grid < t[index + 1] - margin)
        & (dt[index] > GAP_PERIODS * period)
    )
    return {
        "gaps_in_overlap": int(gap.sum()),
        "longest_gap_in_overlap_s": float(dt[gap].max()) if gap.any() else 0.0,
        "interpolated_frames": int(within.sum()),
    }


def _interp(grid: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(grid, t, values[:, i]) for i in range(values.shape[1])], axis=1)
