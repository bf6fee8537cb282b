"""A sensor's own signals through the stream: :class:`CalibratedStream` (one frame at a time,
shared by ``run`` and ``live``) and :func:`run_recording` (a recorded file, every frame), with
the per-frame table ``run`` writes and the summary it prints.

The table (:func:`write_predictions`, parquet): one row per frame, ``frame``, ``t`` (s),
``status`` (``str`` of the :class:`~pinkp.runtime.refine.RefineStatus`), ``status_kind``,
``refined``, ``bridged``, ``ood``, ``latency_s``, and per horizon ``h`` and joint ``j`` the
columns ``s+h/j`` (rad) and ``sdot+h/j`` (rad/s): the prediction ``h`` steps ahead made at that
frame (``h = 1`` is the refined current estimate).
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pinkp.errors import InputError
from pinkp.nets import OOD_WINDOW
from pinkp.runtime.calibration import ImuCalibration
from pinkp.runtime.refine import RefineStatus
from pinkp.runtime.stream import Prediction, Stream

#: The horizons ``run`` writes by default: the current estimate, 0.5 s and 1 s ahead.
DEFAULT_HORIZONS = (1, 30, 60)


class CalibratedStream:
    """A :class:`Stream` fed with raw IMU signals through an :class:`ImuCalibration`: per
    frame ``orientation (N, 3, 3)`` ``R_{I'S}``, ``specific_force (N, 3)`` and optionally
    ``gyro (N, 3)``, in each sensor's own frames, for the calibration's links (any order that
    covers the stream's IMU links)."""

    def __init__(self, stream: Stream, calibration: ImuCalibration):
        missing = [link for link in stream.imu_links if link not in calibration.links]
        if missing:
            raise InputError(
                f"the calibration has no sensors on the links {missing} that the network reads "
                f"(it calibrates {list(calibration.links)})"
            )
        self.stream, self.calibration = stream, calibration
        self._rows = [calibration.links.index(link) for link in stream.imu_links]

    def step(self, orientation, specific_force, gyro=None, t: float | None = None) -> Prediction:
        """One frame; see :meth:`Stream.step` for the gap rules of ``t``."""
        x = self.calibration.apply(specific_force, orientation, gyro)
        rows = self._rows
        gyro = None if x.gyro is None else x.gyro[rows]
        return self.stream.step(x.acc[rows], x.ori[rows], gyro, t=t)


@dataclass(frozen=True, eq=False)
class RunResult:
    """Every frame's prediction at ``horizons``: ``s``, ``sdot`` ``(T, H, n)``."""

    joints: tuple[str, ...]
    horizons: tuple[int, ...]
    t: np.ndarray
    s: np.ndarray
    sdot: np.ndarray
    status: tuple[RefineStatus, ...]
    refined: np.ndarray
    bridged: np.ndarray
    ood: np.ndarray
    latency_s: np.ndarray

    def summary(self) -> dict:
        """Latency percentiles (µs), status counts and the share of out-of-distribution
        frames (more than :data:`~pinkp.nets.OOD_WINDOW` of the inputs beyond the training
        range)."""
        latency = self.latency_s * 1e6
        return {
            "frames": len(self.t),
            "latency_us": {
                f"p{q}": float(np.percentile(latency, q)) if len(latency) else 0.0
                for q in (50, 90, 99)
            },
            "status": dict(Counter(s.headline for s in self.status)),
            "ood_share": float(np.mean(self.ood > OOD_WINDOW)) if len(self.ood) else 0.0,
            "bridged_frames": int(self.bridged.sum()),
        }


def horizons_of(stream: Stream, horizons: Sequence[int] | str) -> tuple[int, ...]:
    """``"all"`` (1 .. K) or the given steps ahead, each in 1 .. K."""
    if horizons == "all":
        return tuple(range(1, stream.horizon + 1))
    chosen = tuple(int(h) for h in horizons)
    bad = [h for h in chosen if not 1 <= h <= stream.horizon]
    if not chosen or bad:
        raise InputError(f"horizons must be steps in 1..{stream.horizon}, got {list(chosen)}")
    return chosen


def run_recording(
    stream: CalibratedStream,
    t: np.ndarray,
    orientation: np.ndarray,
    specific_force: np.ndarray,
    gyro: np.ndarray | None,
    horizons: Sequence[int] | str = DEFAULT_HORIZONS,
    progress: bool = True,
    on_prediction: Callable[[int, Prediction], None] | None = None,
) -> RunResult:
    """Every frame ``k`` of a recording (``t (T,)``, ``orientation (T, N, 3, 3)``,
    ``specific_force (T, N, 3)``, ``gyro (T, N, 3)`` or None) through ``stream`` from its
    current state, as the live loop would see it; ``on_prediction(k, prediction)`` sees each
    frame's whole prediction (e.g. a 3-D view)."""
    chosen = horizons_of(stream.stream, horizons)
    index = np.array(chosen) - 1
    rows = []
    frames = tqdm(range(len(t)), desc="run", unit="frame", disable=not progress, leave=False)
    for k in frames:
        g = None if gyro is None else gyro[k]
        rows.append(stream.step(orientation[k], specific_force[k], g, t=float(t[k])))
        if on_prediction is not None:
            on_prediction(k, rows[-1])
    n = len(stream.stream.joint_names)
    shape = (len(rows), len(chosen), n)
    return RunResult(
        joints=stream.stream.joint_names,
        horizons=chosen,
        t=np.asarray(t, dtype=np.float64),
        s=np.array([p.s[index] for p in rows]).reshape(shape),
        sdot=np.array([p.sdot[index] for p in rows]).reshape(shape),
        status=tuple(p.status for p in rows),
        refined=np.array([p.refined for p in rows], dtype=bool),
        bridged=np.array([p.bridged for p in rows], dtype=np.int64),
        ood=np.array([p.ood for p in rows], dtype=np.float64),
        latency_s=np.array([p.latency_s for p in rows], dtype=np.float64),
    )


def write_predictions(path: str | Path, result: RunResult) -> Path:
    """Writes the module docstring's table to ``path`` atomically (a temporary file renamed
    over it: a kill never leaves half a file)."""
    import polars as pl  # the file's writer; importing the run time does not load it

    path = Path(path)
    columns: dict[str, object] = {
        "frame": np.arange(len(result.t)),
        "t": result.t,
        "status": [str(s) for s in result.status],
        "status_kind": [s.kind.value for s in result.status],
        "refined": result.refined,
        "bridged": result.bridged,
        "ood": result.ood,
        "latency_s": result.latency_s,
    }
    for i, h in enumerate(result.horizons):
        for j, joint in enumerate(result.joints):
            columns[f"s+{h}/{joint}"] = result.s[:, i, j]
            columns[f"sdot+{h}/{joint}"] = result.sdot[:, i, j]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    pl.DataFrame(columns).write_parquet(tmp)
    os.replace(tmp, path)
    return path
