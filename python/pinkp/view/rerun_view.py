"""The run time in 3-D: :class:`RerunView` logs each frame of a stream to a rerun recording.

Per frame, on the timelines ``frame`` (the frame index) and ``time`` (seconds):

- ``world/body/estimate``: the body at the current estimate (the refined first step);
- ``world/body/ahead_<h>``: the predicted body at prediction step ``h`` (``h = 30, 60`` by
  default: about 0.5 s and 1 s ahead), a fainter ghost of the same colour. The network does not
  predict the base, so the ghosts stand at the current base pose;
- ``world/body/truth``: the ground truth, when the caller has one;
- ``imu/acc`` and ``imu/gyro``: the IMU signals, a series per link and axis (``"<Link> x"``);
- ``status/refine`` (0 solved, 1 skipped, 2 fallback), ``status/log`` (``str(status)``, a text
  log), ``status/ood`` (the share of the window's inputs out of distribution) and
  ``status/latency_ms``.

Bodies are line strips from each link to its parent (:class:`pinkp.view.skeleton.Skeleton`)
in the world frame, z up; one FK call draws all of a frame's bodies. The target is a file
(``.rrd``, which ``rerun FILE`` opens), a viewer spawned on this machine (``"spawn"``) or a
running viewer's URL (``rerun+http://host:9876/proxy``; without a viewer there, the first
frames wait for it a few seconds and :meth:`RerunView.close` reports the loss).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pinkp.body import IMU_LINKS
from pinkp.errors import InputError
from pinkp.runtime.refine import RefineKind, RefineStatus
from pinkp.runtime.stream import Prediction
from pinkp.runtime.validate import real_array, rigid_transform
from pinkp.view.skeleton import Model, Skeleton

#: The URL schemes of a running rerun viewer.
URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
#: ``status/refine``'s value per refinement outcome.
STATUS_CODES = {RefineKind.SOLVED: 0, RefineKind.SKIPPED: 1, RefineKind.FALLBACK: 2}
_LEVELS = {RefineKind.SOLVED: "INFO", RefineKind.SKIPPED: "DEBUG", RefineKind.FALLBACK: "WARN"}
#: RGBA of the bodies: the estimate, the ghosts (alpha falls with the step), the truth.
ESTIMATE_COLOR = (31, 119, 180, 255)
TRUTH_COLOR = (44, 160, 44, 230)
_GHOST_ALPHA = (120, 60)
#: Line radius of the bodies (m).
RADIUS = 0.012


def _rerun():
    try:
        import rerun
    except ImportError:  # pragma: no cover - rerun-sdk is in the test extra
        raise InputError(
            "the 3-D view needs rerun-sdk: pip install 'pinkp[view]' (or rerun-sdk)"
        ) from None
    return rerun


def _scalar(name: str, value) -> float:
    """``value`` as a finite float, else :class:`~pinkp.errors.InputError`."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a real number, got {value!r}") from None
    if not np.isfinite(x):
        raise InputError(f"{name} must be finite, got {x}")
    return x


def check_target(target: str | os.PathLike[str]) -> str | Path:
    """``target`` as a :class:`Path` (a ``.rrd`` file), ``"spawn"`` or a viewer URL; else
    :class:`~pinkp.errors.InputError`."""
    if isinstance(target, os.PathLike):
        target = os.fspath(target)
    if not isinstance(target, str):
        raise InputError(f"target must be a path or a string, got {type(target).__name__}")
    if target == "spawn" or target.startswith(URL_SCHEMES):
        return target
    if target.endswith(".rrd") and Path(target).name != ".rrd":
        return Path(target)
    raise InputError(
        f"target must be a file ending in .rrd, 'spawn' or a rerun viewer URL "
        f"({', '.join(s + '...' for s in URL_SCHEMES)}), got {target!r}"
    )


class RerunView:
    """Logs a stream's frames to rerun; see the module documentation.

    ``model``: the person's URDF path or :class:`~pinkp.kinematics.KinematicModel` (with
    ``urdf``, :class:`~pinkp.view.skeleton.Skeleton`); ``joints``: the joints of the states
    given to :meth:`log` (a stream's ``joint_names``); ``target``: ``"path.rrd"``, ``"spawn"``
    or a viewer URL; ``horizons``: the prediction steps drawn as ghosts (1-based, step 1 is the
    current frame: ``Prediction.s[h - 1]``); ``imu_links``: the links of ``acc`` and ``gyro``.

    Example::

        with RerunView(urdf, stream.joint_names, "run.rrd") as view:
            for k, frame in enumerate(frames):
                pred = stream.step(frame.acc, frame.ori, frame.gyro, t=frame.t)
                view.log(k, frame.t, base_pose, pred.s[0], pred, acc=frame.acc, gyro=frame.gyro)
    """

    def __init__(
        self,
        model: Model,
        joints: Sequence[str],
        target: str | os.PathLike[str],
        horizons: Sequence[int] = (30, 60),
        application_id: str = "pinkp",
        imu_links: Sequence[str] = IMU_LINKS,
        urdf: str | os.PathLike[str] | None = None,
    ):
        target = check_target(target)
        horizons = tuple(horizons)
        if not horizons or not all(
            isinstance(h, int | np.integer) and not isinstance(h, bool) and h >= 1 for h in horizons
        ):
            raise InputError(f"horizons must be prediction steps >= 1, got {horizons}")
        if len(horizons) > len(_GHOST_ALPHA):
            raise InputError(f"at most {len(_GHOST_ALPHA)} horizons, got {horizons}")
        self.skeleton = Skeleton(model, joints, urdf)
        self.joints, self.horizons = self.skeleton.joints, tuple(int(h) for h in horizons)
        self.imu_links, self.target = tuple(imu_links), target
        self.frames = 0
        rr = self._rr = _rerun()
        self._rec = rr.RecordingStream(application_id)
        blueprint = self._blueprint()
        try:
            if isinstance(target, Path):
                target.parent.mkdir(parents=True, exist_ok=True)
                self._rec.save(target, default_blueprint=blueprint)
            elif target == "spawn":
                self._rec.spawn(default_blueprint=blueprint)
            else:
                self._rec.connect_grpc(target, default_blueprint=blueprint)
        except (RuntimeError, OSError, ValueError) as e:
            raise InputError(f"cannot open the rerun target {str(target)!r}: {e}") from None
        self._bodies = ["estimate", *(f"ahead_{h}" for h in self.horizons), "truth"]
        ghosts = [(*ESTIMATE_COLOR[:3], alpha) for alpha in _GHOST_ALPHA[: len(self.horizons)]]
        colors = [ESTIMATE_COLOR, *ghosts, TRUTH_COLOR]
        self._colors = dict(zip(self._bodies, colors, strict=True))
        self._truth_shown = False
        self._log_static()

    # -- set-up ------------------------------------------------------------------------------

    def _blueprint(self):
        rrb = self._rr.blueprint
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="body"),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="imu/acc", name="free acceleration (m/s²)"),
                    rrb.TimeSeriesView(origin="imu/gyro", name="angular velocity (rad/s)"),
                    rrb.TimeSeriesView(origin="status", contents="$origin/*", name="status"),
                    rrb.TextLogView(origin="status/log", name="refinement"),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )

    def _log_static(self) -> None:
        rr, rec = self._rr, self._rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # Colours and widths once, for all time: a frame then logs only the strips.
        for name, color in self._colors.items():
            style = rr.LineStrips3D.from_fields(colors=color, radii=RADIUS)
            rec.log(f"world/body/{name}", style, static=True)
        for signal, unit in (("acc", "m/s²"), ("gyro", "rad/s")):
            names = [f"{link} {axis} ({unit})" for link in self.imu_links for axis in "xyz"]
            rec.log(f"imu/{signal}", rr.SeriesLines(names=names), static=True)
        series = {
            "refine": "refinement (0 solved, 1 skipped, 2 fallback)",
            "ood": "out-of-distribution share",
            "latency_ms": "step latency (ms)",
        }
        for name, label in series.items():
            rec.log(f"status/{name}", rr.SeriesLines(names=label), static=True)

    # -- frames ------------------------------------------------------------------------------

    def log(
        self,
        frame: int,
        t: float,
        base_pose,
        s_now,
        predictions: Prediction | np.ndarray,
        truth_s=None,
        truth_base_pose=None,
        acc=None,
        gyro=None,
        status: RefineStatus | None = None,
        ood: float | None = None,
    ) -> None:
        """One frame: index ``frame``, ``t`` seconds; the base pose ``(4, 4)``, the current
        estimate ``s_now (n,)`` (``None``: the prediction's first step), the prediction (a
        :class:`~pinkp.runtime.stream.Prediction`, or its ``s`` ``(K, n)`` with ``K`` at
        least the largest horizon), the truth ``truth_s (n,)`` at ``truth_base_pose`` (default:
        ``base_pose``), the IMUs' ``acc`` and ``gyro`` ``(I, 3)``, the refinement ``status``
        and ``ood`` share (default: the prediction's). Checks everything before logging
        anything: :class:`~pinkp.errors.InputError` for a bad shape or value."""
        if self._rec is None:
            raise InputError("the view is closed")
        n = len(self.joints)
        if isinstance(frame, bool) or not isinstance(frame, int | np.integer):
            raise InputError(f"frame must be an integer, got {frame!r}")
        t = _scalar("t", t)
        base_pose = rigid_transform("base_pose", base_pose)
        latency = None
        if isinstance(predictions, Prediction):
            status = predictions.status if status is None else status
            ood = predictions.ood if ood is None else ood
            latency = predictions.latency_s
            predictions = predictions.s
        ahead = real_array("predictions", predictions, (n,), batch=True)
        if ahead.ndim != 2 or len(ahead) < max(self.horizons):
            raise InputError(
                f"predictions must have shape (K, {n}) with K >= {max(self.horizons)} (the "
                f"largest horizon), got {ahead.shape}"
            )
        s_now = ahead[0] if s_now is None else real_array("s_now", s_now, (n,))
        states = [s_now, *(ahead[h - 1] for h in self.horizons)]
        poses = [base_pose] * len(states)
        if truth_s is not None:
            states.append(real_array("truth_s", truth_s, (n,)))
            poses.append(
                base_pose
                if truth_base_pose is None
                else rigid_transform("truth_base_pose", truth_base_pose)
            )
        elif truth_base_pose is not None:
            raise InputError("truth_base_pose needs truth_s")
        imus = len(self.imu_links)
        acc = None if acc is None else real_array("acc", acc, (imus, 3))
        gyro = None if gyro is None else real_array("gyro", gyro, (imus, 3))
        if status is not None and not isinstance(status, RefineStatus):
            raise InputError(f"status must be a RefineStatus, got {type(status).__name__}")
        if ood is not None:
            ood = _scalar("ood", ood)
        points = self.skeleton.points(np.stack(poses), np.stack(states))  # (bodies, P, 3)

        rr, rec = self._rr, self._rec
        rec.set_time("frame", sequence=int(frame))
        rec.set_time("time", duration=t)
        for name, body in zip(self._bodies[: len(points)], points, strict=True):
            rec.log(f"world/body/{name}", rr.LineStrips3D(self.skeleton.strips(body)))
        if truth_s is None and self._truth_shown:
            rec.log("world/body/truth", rr.LineStrips3D([]))  # no truth this frame
        self._truth_shown = truth_s is not None
        for signal, values in (("acc", acc), ("gyro", gyro)):
            if values is not None:
                rec.log(f"imu/{signal}", rr.Scalars(values.ravel()))
        if status is not None:
            rec.log("status/refine", rr.Scalars(STATUS_CODES[status.kind]))
            rec.log("status/log", rr.TextLog(str(status), level=_LEVELS[status.kind]))
        if ood is not None:
            rec.log("status/ood", rr.Scalars(ood))
        if latency is not None:
            rec.log("status/latency_ms", rr.Scalars(1e3 * latency))
        self.frames += 1

    # -- end ---------------------------------------------------------------------------------

    def close(self) -> None:
        """Flushes and ends the recording (a file is complete, footer included);
        :class:`~pinkp.errors.InputError` if it could not be delivered (no viewer at the
        URL)."""
        if self._rec is None:
            return
        rec, self._rec = self._rec, None
        try:
            rec.flush()
            rec.disconnect()
        except RuntimeError as e:  # e.g. no viewer at the URL
            raise InputError(f"the recording did not reach {str(self.target)!r}: {e}") from None

    def __enter__(self) -> RerunView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RerunView(target={str(self.target)!r}, frames={self.frames})"


__all__ = ["RerunView", "check_target"]
