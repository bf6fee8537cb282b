"""``pinkp.runtime.Stream``: the online predict -> refine -> buffer loop (docs/design.md §5,
"Inference").

Each :meth:`Stream.step` takes one frame of the 5 IMUs, predicts the next ``K`` joint states
from the IMU window and the joint-state buffer, refines the first predicted step against the
measured link velocities (a cone program solved by Clarabel, :mod:`pinkp_kin::refine`) and
pushes it into the buffer that feeds the next step. Window, buffer, network (packed weights,
:mod:`pinkp.runtime.network`) and refinement live in Rust (``pinkp._pinkp_kin.StreamCore``) and
run with the GIL released; with ``backend="torch"`` (e.g. ``device="cuda"``, and the default
for the baselines of :mod:`pinkp.nets.sequence`, which the Rust network does not pack) the
network runs in torch and the rest stays the same.

Inputs are checked before anything changes (:mod:`pinkp.runtime.validate`): any real array
converts (any layout, float32, lists); a bad frame raises :class:`pinkp.errors.InputError`
naming the argument and leaves the stream as it was. Rotations must be orthonormal to
:data:`~pinkp.runtime.validate.ROTATION_TOLERANCE` (max. entry of ``RᵀR - I``) with determinant
+1. Timestamps ``t`` must increase; a gap of more than one frame period is bridged with the
stream's own predictions (it has ``K`` steps ahead; ``pred.status`` says so) for up to
``K - 1`` missing frames, and beyond that the stream asks for a :meth:`Stream.reset`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pinkp import _pinkp_kin
from pinkp.body import FPS, LOSS_LINKS
from pinkp.checkpoint import load_checkpoint
from pinkp.errors import InputError, StreamGapError
from pinkp.kinematics import KinematicModel, context_prior, refinement_model
from pinkp.nets import OOD_K, OOD_WINDOW, WindowNet
from pinkp.resources import default_urdf
from pinkp.runtime.measure import Measurer
from pinkp.runtime.network import DEFAULT_PRECISION, default_backend, pack
from pinkp.runtime.refine import (
    DEFAULT_ROTATION_EPSILON,
    RefineKind,
    RefineStatus,
    refine_options,
    refine_status,
)
from pinkp.runtime.still import still_gate
from pinkp.runtime.validate import real_array, rigid_transform, rotations

#: Default ``ε`` of every refinement link: squared norm of the twist residual allowed,
#: (rad/s)² — 0.1 rad/s, a few times the gyro noise and orientation error of an Xsens-class IMU
#: (pinkp.synth.imu.ImuNoise) at walking angular rates.
DEFAULT_EPSILON = 0.01
REFINERS = ("clarabel", None)
#: Where a replayed or evaluated loop starts: the recording's first ``M-1`` true states, or the
#: rest state (zeros), where :meth:`Stream.reset` starts without a state.
STARTS = ("truth", "rest")


def start_states(start: str, s: np.ndarray, sdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The buffer a loop over a recording starts from (``start``, one of :data:`STARTS`): the
    recording's first true states ``s``, ``sdot`` ``(M-1, n)``, or zeros of their shape."""
    if start not in STARTS:
        raise InputError(f"start must be one of {STARTS}, got {start!r}")
    return (s, sdot) if start == "truth" else (np.zeros_like(s), np.zeros_like(sdot))


@dataclass(frozen=True)
class Prediction:
    """One step's result: the ``K``-step prediction (first step refined), ``(K, n)`` each."""

    s: np.ndarray
    sdot: np.ndarray
    #: Whether the refinement changed the first step (``status.kind`` is ``SOLVED``).
    refined: bool
    #: What the refinement did, why, and notes (bridged frames, out of distribution);
    #: ``str(status)`` is the text for logs and files.
    status: RefineStatus
    #: Fraction of this window's network inputs beyond ``pinkp.nets.OOD_K`` training std.
    ood: float
    #: Wall time of the step, seconds.
    latency_s: float
    #: Missing frames bridged with the stream's own predictions before this step.
    bridged: int = 0


class Stream:
    """The run-time loop for one person; see the module documentation.

    ``model`` is the person's refinement model (:func:`pinkp.kinematics.refinement_model`):
    the network's joints first, in order; any joints after them are context joints, solved by
    each refinement from the network's ``held_joints`` posture and dropped
    (:meth:`from_checkpoint` builds it as the checkpoint's ``[data] refine_context`` says).

    Example::

        stream = Stream.from_checkpoint("runs/quick/best.pt")
        stream.reset()
        pred = stream.step(acc, ori, gyro, t=0.0)   # acc (5, 3), ori (5, 3, 3), gyro (5, 3)
        pred.s, pred.sdot                           # (K, n)
    """

    def __init__(
        self,
        net: WindowNet,
        imu_links: Sequence[str],
        model: KinematicModel,
        refine: str | None = "clarabel",
        refine_links: Sequence[str] = LOSS_LINKS,
        epsilon: float | Sequence[float] = DEFAULT_EPSILON,
        relinearizations: int = 0,
        orientation: bool = True,
        rotation_epsilon: float | Sequence[float] = DEFAULT_ROTATION_EPSILON,
        still: bool = True,
        backend: str | None = None,
        device: str | torch.device = "cpu",
        fps: float = FPS,
        precision: str = DEFAULT_PRECISION,
    ):
        if refine not in REFINERS:
            raise InputError(f"refine must be one of {REFINERS}, got {refine!r}")
        if backend is None:
            backend = default_backend(net)
        if backend not in ("rust", "torch"):
            raise InputError(f"backend must be 'rust' or 'torch', got {backend!r}")
        self.joint_names: tuple[str, ...] = tuple(net.joints)
        n = len(self.joint_names)
        if tuple(model.joint_names[:n]) != self.joint_names:
            raise InputError(
                "the model's first joints must be the network's, in order (build it with "
                "pinkp.kinematics.refinement_model(path, stream.joint_names, held))"
            )
        self.imu_links: tuple[str, ...] = tuple(imu_links)
        self.horizon, self.window, self.fps = net.horizon, net.window, float(fps)
        self.model, self.refine, self.backend = model, refine, backend
        self.refine_links = tuple(refine_links) if refine else ()
        self._measure = Measurer(model, self.imu_links, self.refine_links, orientation)
        self._net = net.to(device).eval()
        self._device = torch.device(device)
        spec = refine_options(
            self.refine_links,
            epsilon,
            rotation_epsilon,
            relinearizations=relinearizations,
            context_prior=context_prior(model, self.joint_names, net.held_joints),
        )
        gate = still_gate(self.imu_links, self.joint_names, fps=self.fps) if still else None
        self._core = _pinkp_kin.StreamCore(
            model._rust, pack(net, precision) if backend == "rust" else None,
            self.window, len(self.imu_links), n, self.horizon, spec if refine else None,
            None, gate,
        )  # fmt: skip
        self.reset()

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        urdf: str | Path | None = None,
        refine: str | None = "clarabel",
        device: str = "cpu",
        context: bool | None = None,
        **options,
    ) -> Stream:
        """The stream of a checkpoint written by ``python -m pinkp.train``; ``urdf`` is the
        person's model (default: the project's ``urdf/human_66dof.urdf``; ``python -m
        pinkp.humanmodel`` makes one for a height and mass). ``context``: the refinement solves
        the context joints too (True) or holds them (False); None: as the checkpoint's ``[data]
        refine_context``. ``options`` go to the constructor (``refine_links``, ``epsilon``,
        ``relinearizations``, ``backend``, ``precision`` of the packed weights: ``"float16"``,
        ``"float32"`` or ``"int8"``)."""
        net, state = load_checkpoint(path, device)
        if context is not None:
            net.refine_context = bool(context)
        links = options.get("refine_links", LOSS_LINKS) if net.refine_context else ()
        model = refinement_model(
            urdf or default_urdf(), state["joints"], state.get("held_joints", {}), links
        )
        return cls(net, state["imu_links"], model, refine=refine, device=device, **options)

    # -- state -----------------------------------------------------------------------------

    def reset(
        self,
        s: np.ndarray | None = None,
        sdot: np.ndarray | None = None,
        acc: np.ndarray | None = None,
        ori: np.ndarray | None = None,
    ) -> None:
        """Empties the IMU window and fills the joint buffer with ``s``, ``sdot``: one state
        ``(n,)`` (default: the rest state, zeros) for every slot, or a history ``(M-1, n)``,
        oldest first. ``acc (M-1, I, 3)`` and ``ori (M-1, I, 3, 3)`` optionally give the IMU
        frames of that history (else the first step's frame stands for it)."""
        n, m, i = len(self.joint_names), self.window, len(self.imu_links)
        arrays = []
        for name, value in (("s", s), ("sdot", sdot)):
            value = np.zeros(n) if value is None else np.asarray(value, dtype=np.float64)
            shape = (n,) if value.ndim == 1 else (m - 1, n)
            arrays.append(real_array(name, value, shape))
        history = None
        if (acc is None) != (ori is None):
            raise InputError("acc and ori of the history go together")
        if acc is not None:
            history = (real_array("acc", acc, (m - 1, i, 3)), rotations("ori", ori, (m - 1, i)))
        self._core.reset(arrays[0].ravel(), arrays[1].ravel())
        if history is not None:
            for a, r in zip(*history, strict=True):
                self._core.push_imu(a.ravel(), r.ravel())
        self._t: float | None = None
        self._steps = 0

    # -- one step --------------------------------------------------------------------------

    def step(
        self,
        acc,
        ori,
        gyro=None,
        base_pose=None,
        base_twist=None,
        link_velocity=None,
        t: float | None = None,
    ) -> Prediction:
        """One frame: ``acc (I, 3)`` world free acceleration, ``ori (I, 3, 3)``, ``gyro (I, 3)``
        body-frame angular velocity, ``base_pose (4, 4)``, ``base_twist (6,)`` MIXED,
        ``link_velocity (D, 6)`` MIXED twists of :attr:`refine_links` (needs the base state),
        ``t`` seconds. Without ``gyro`` and ``link_velocity`` nothing is measured and the
        refinement is skipped."""
        start = time.perf_counter()
        i, d = len(self.imu_links), len(self.refine_links)
        acc = real_array("acc", acc, (i, 3))
        ori = rotations("ori", ori, (i,))
        gyro = None if gyro is None else real_array("gyro", gyro, (i, 3))
        if base_pose is not None:
            base_pose = rigid_transform("base_pose", base_pose)
        if base_twist is not None:
            base_twist = real_array("base_twist", base_twist, (6,))
        if link_velocity is not None:
            if base_pose is None or base_twist is None:
                raise InputError("link_velocity needs base_pose and base_twist")
            link_velocity = real_array("link_velocity", link_velocity, (d, 6))
        missing = self._missing_frames(t)
        notes = []
        if missing:
            self._core.bridge(missing)
            notes.append(f"bridged {missing} missing frame{'s' if missing > 1 else ''}")
        measured = self.refine and (gyro is not None or link_velocity is not None)
        kwargs = {}
        if measured:
            if gyro is None:
                gyro = np.zeros((i, 3))  # unused: link_velocity gives every component
            m = self._measure(ori, gyro, base_pose, base_twist, link_velocity)
            kwargs = dict(
                base_pose=m.base_pose.ravel(), base_twist=m.base_twist,
                link_velocity=m.link_velocity.ravel(), mask=m.mask.ravel(),
                **m.rotation_arrays(),
            )  # fmt: skip
        imu = (acc.ravel(), ori.ravel())
        if self.backend == "torch":
            self._core.push_imu(*imu)
            kwargs["prediction"], ood = self._torch_prediction()
        else:
            kwargs["imu"] = imu
        s, sdot, core_status, rust_ood = self._core.advance(**kwargs)
        ood = rust_ood if self.backend == "rust" else ood
        if t is not None:
            self._t = float(t)
        self._steps += 1
        if ood > OOD_WINDOW:
            notes.append(f"out of distribution ({ood:.0%} of inputs beyond {OOD_K:g} std)")
        if not self.refine:
            status = RefineStatus(RefineKind.SKIPPED, "refine=None", tuple(notes))
        elif not measured:
            reason = "nothing measured (no gyro or link_velocity)"
            status = RefineStatus(RefineKind.SKIPPED, reason, tuple(notes))
        else:
            status = refine_status(core_status, notes)
        k, n = self.horizon, len(self.joint_names)
        return Prediction(
            s=s.reshape(k, n), sdot=sdot.reshape(k, n),
            refined=status.kind is RefineKind.SOLVED, status=status, ood=float(ood),
            latency_s=time.perf_counter() - start, bridged=missing,
        )  # fmt: skip

    def _missing_frames(self, t: float | None) -> int:
        """Frames missing between the last step and ``t`` (0 without timestamps); raises on a
        timestamp that does not advance or a gap too long to bridge. Changes nothing."""
        if t is None or self._t is None:
            if t is not None and not math.isfinite(t):
                raise InputError(f"t must be finite, got {t}")
            return 0
        if not math.isfinite(t) or t <= self._t:
            raise InputError(f"t must increase: got {t} after {self._t} (out of order or repeated)")
        frames = round((t - self._t) * self.fps)
        if frames < 1:
            raise InputError(
                f"t = {t} is less than half a frame period after {self._t} (repeated frame?)"
            )
        missing = frames - 1
        if missing >= self.horizon:
            raise StreamGapError(
                f"{missing} frames are missing before t = {t}: more than the stream can bridge "
                f"({self.horizon - 1}); call reset()"
            )
        return missing

    @torch.no_grad()
    def _torch_prediction(self) -> tuple[tuple[np.ndarray, np.ndarray], float]:
        m, i, n = self.window, len(self.imu_links), len(self.joint_names)
        acc, ori, s_buffer, sdot_buffer = self._core.window()
        shapes = ((m, i, 3), (m, i, 9), (m - 1, n), (m - 1, n))
        inputs = [
            torch.as_tensor(a.reshape(shape), dtype=torch.float32, device=self._device)[None]
            for a, shape in zip((acc, ori, s_buffer, sdot_buffer), shapes, strict=True)
        ]
        s, sdot = self._net(*inputs, loop=True)
        ood = float(self._net.ood_score(*inputs)[0])
        as_flat = [x[0].double().cpu().numpy().ravel() for x in (s, sdot)]
        return (as_flat[0], as_flat[1]), ood

    # -- recordings ------------------------------------------------------------------------

    def replay(self, parquet_path: str | Path, start: str = "truth") -> Iterator[Prediction]:
        """Predictions over a recorded sequence (docs/design.md §4 parquet), as the loop would make
        them live: the buffer starts from the recording's first ``M-1`` states (``start="truth"``)
        or from the rest state (``"rest"``, zeros: where a stream starts without a motion-capture
        system), with their IMU frames; then every later frame is one :meth:`step` on its IMUs
        (acc, ori, gyro) and timestamp; the recording's joint states are never read again."""
        from pinkp.runtime.replay import read_replay  # polars: loaded only to read files

        frames = read_replay(Path(parquet_path), self.imu_links, self.joint_names)
        m = self.window
        states = start_states(start, frames["s"][: m - 1], frames["sdot"][: m - 1])
        self.reset(*states, frames["acc"][: m - 1], frames["ori"][: m - 1])
        for k in range(m - 1, len(frames["t"])):
            yield self.step(
                frames["acc"][k], frames["ori"][k], frames["gyro"][k], t=float(frames["t"][k])
            )
