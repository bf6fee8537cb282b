"""Side-by-side kinematics benchmark: pinkp vs pinocchio, pytorch_kinematics and adam-robotics.

Run from the project root::

    .venv/bin/python benchmarks/kinematics.py            # full run, about 4 min on 2 idle cores
    .venv/bin/python benchmarks/kinematics.py --quick    # smaller batches, about 1 min
    .venv/bin/python benchmarks/kinematics.py --markdown docs/benchmarks.md   # and its table

Model: the 66-DoF Xsens-style fixture with the paper's 31 joints (docs/design.md §6) as degrees of
freedom; every other joint is held at 0 (pinocchio: ``pin.buildReducedModel`` locks them at 0;
pytorch_kinematics: zeros in its 66-joint configuration; adam: they are not in its joint list,
hence fixed at 0). Floating base = Pelvis with random rigid poses; ``s`` uniform in [-1, 1].

Tasks:
 (a) FK of the 5 IMU links, batched over N states.
 (b) FK + MIXED Jacobians (docs/design.md §2: rows [linear; angular], columns [base lin, base ang,
 s])
     of the 5 IMU links over N states.
 (c) forward + backward of the physics loss L_FK + L_DK (docs/design.md §5) over B x K states and
 the
     4 limb links, differentiable in s and ṡ, with random targets. Besides the reference row
     (link_poses + link_twists, then the loss in torch), pinkp's fused op
     (pinkp.kinematics.physics_loss, the one training uses) and the torch-native path
     (pinkp.kinematics_torch.physics_loss) on the CPU and, where there is one, on CUDA (timed
     with torch.cuda.synchronize after the backward).

The same protocol for every library and row: the same states and batch sizes; one untimed
first call (the warm-up), whose numbers are asserted to agree with pinkp's, so that the
timings compare the same computation; then ``--reps`` timed calls, of which the best is kept,
reported as microseconds per state. Where a library is given arrays to write into (pinkp's
``out=``, the preallocated arrays of pinocchio's loop), they are allocated once, outside the
timing, for both. The exceptions, flagged in the note column: adam per state (one Python call
per state and link, 15-130 ms a state) runs on the first ``--adam-states`` states, which a loop
makes no difference to; batched adam's (c) runs on the first ``--adam-batch-loss-states``
states (its per-state time is flat from about 1000 states up, and the whole batch would need
minutes and gigabytes); and pytorch_kinematics' (c) on ``--pk-loss-states`` if given.

Threads: each thread count of ``--threads`` (default 1 and 2) is measured in a fresh
subprocess that runs every library with that many threads: RAYON_NUM_THREADS (rayon fixes its
pool at first use, so it must be set before the process starts), OMP_NUM_THREADS,
OPENBLAS_NUM_THREADS and MKL_NUM_THREADS in its environment, and ``torch.set_num_threads``.
pinocchio's Python loop is single-threaded either way. The ratio columns are peer time / pinkp
time for the same task at the same thread count. A peer that cannot be imported is skipped with
a note.

Peak memory of (c) is measured in a fresh subprocess per library: the Linux peak-RSS counter
(VmHWM in /proc/self/status) is reset by writing "5" to /proc/self/clear_refs after the inputs are
built, then one forward + backward runs and the growth of VmHWM over the RSS before it is the peak
beyond the inputs (tracemalloc cannot see torch's or Rust's allocations). Where clear_refs cannot
be written, the fallback is the ru_maxrss growth of the fresh subprocess, which is a lower bound.

``--markdown FILE`` writes the table between FILE's ``<!-- kinematics:start -->`` and
``<!-- kinematics:end -->`` markers (:func:`pinkp.markdown.write_block`); ``--json FILE`` keeps
every number.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import gc
import io
import json
import os
import resource
import shlex
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from pinkp import kinematics_torch
from pinkp.kinematics import KinematicModel, link_poses, link_twists
from pinkp.kinematics import physics_loss as fused_physics_loss
from pinkp.markdown import write_block

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_URDF = ROOT / "tests" / "fixtures" / "urdf" / "humanSubject01_66dof.urdf"

# docs/design.md §6, paper order: upper body 12 | lower body 19.
PAPER_JOINTS = [
    "jT9T8_rotx",
    "jT9T8_rotz",
    "jRightShoulder_rotx",
    "jRightShoulder_roty",
    "jRightShoulder_rotz",
    "jRightElbow_roty",
    "jRightElbow_rotz",
    "jLeftShoulder_rotx",
    "jLeftShoulder_roty",
    "jLeftShoulder_rotz",
    "jLeftElbow_roty",
    "jLeftElbow_rotz",
    "jLeftHip_rotx",
    "jLeftHip_roty",
    "jLeftHip_rotz",
    "jLeftKnee_roty",
    "jLeftKnee_rotz",
    "jLeftAnkle_rotx",
    "jLeftAnkle_roty",
    "jLeftAnkle_rotz",
    "jLeftBallFoot_roty",
    "jRightHip_rotx",
    "jRightHip_roty",
    "jRightHip_rotz",
    "jRightKnee_roty",
    "jRightKnee_rotz",
    "jRightAnkle_rotx",
    "jRightAnkle_roty",
    "jRightAnkle_rotz",
    "jRightBallFoot_roty",
    "jL5S1_roty",
]
IMU_LINKS = ["Pelvis", "LeftForeArm", "RightForeArm", "LeftLowerLeg", "RightLowerLeg"]
LOSS_LINKS = ["LeftForeArm", "RightForeArm", "LeftLowerLeg", "RightLowerLeg"]

TOL_F64 = 1e-9  # peers computing in float64 throughout (pinocchio, adam)
# pytorch_kinematics parses URDF origins in float32 (urdf.py: torch.tensor(rpy, float32)) before
# any .to(float64), so its geometry carries ~1e-8 errors even in float64.
TOL_PK = 1e-6


# ------------------------------------------------------------------------------------------
# States, timing, memory


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniformly distributed rotation matrices (n, 3, 3) from normalised Gaussian quaternions."""
    q = rng.normal(size=(n, 4))
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


@dataclass
class States:
    """N states: base pose (N,4,4), base twist (N,6), s and ṡ (N,n), all float64 numpy."""

    base_pose: np.ndarray
    base_twist: np.ndarray
    s: np.ndarray
    sdot: np.ndarray

    @classmethod
    def random(cls, rng: np.random.Generator, n: int, dofs: int) -> States:
        base_pose = np.tile(np.eye(4), (n, 1, 1))
        base_pose[:, :3, :3] = random_rotations(rng, n)
        base_pose[:, :3, 3] = rng.uniform(-1.0, 1.0, (n, 3))
        return cls(
            base_pose=base_pose,
            base_twist=rng.normal(size=(n, 6)),
            s=rng.uniform(-1.0, 1.0, (n, dofs)),
            sdot=rng.normal(size=(n, dofs)),
        )

    def __len__(self) -> int:
        return len(self.s)

    def head(self, k: int) -> States:
        return States(self.base_pose[:k], self.base_twist[:k], self.s[:k], self.sdot[:k])


def measure(fn: Callable[[], object], reps: int) -> tuple[object, float]:
    """The result of a first, untimed call (the warm-up, whose numbers the caller checks) and
    the best wall time (s) of ``reps`` more calls."""
    result = fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return result, min(times)


class CpuWatch:
    """CPU time the rest of the machine used while this benchmark ran: other processes on the
    same cores distort every timing here (torch's OpenMP barriers most of all)."""

    def __init__(self):
        self.start = self._now()

    @staticmethod
    def _now() -> tuple[float, float, float]:
        with open("/proc/stat") as f:
            ticks = [int(x) for x in f.readline().split()[1:9]]
        busy = (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")
        t = os.times()
        return busy, t.user + t.system + t.children_user + t.children_system, time.monotonic()

    def others(self) -> tuple[float, float]:
        """(CPU-seconds used by other processes, wall seconds) since the start."""
        busy, own, wall = (b - a for a, b in zip(self.start, self._now(), strict=True))
        return max(0.0, busy - own), wall


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise KeyError(key)


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return False
    return True


def peak_growth_mb(fn: Callable[[], object]) -> tuple[float, str]:
    """Peak RSS growth (MB) while ``fn`` runs, and how it was measured."""
    gc.collect()
    if _reset_peak_rss():
        before = _status_kb("VmRSS")
        fn()
        return (_status_kb("VmHWM") - before) / 1024, "VmHWM after clear_refs reset"
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    fn()
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return (after - before) / 1024, "ru_maxrss growth (lower bound)"


def max_abs(a, b) -> float:
    a = a.detach().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)
    b = b.detach().numpy() if isinstance(b, torch.Tensor) else np.asarray(b)
    return float(np.max(np.abs(a - b)))


CHECKS: dict[str, float] = {}  # the largest difference of every passed agreement check


def check(what: str, a, b, tol: float) -> float:
    """Asserts that a peer's numbers agree with pinkp's to ``tol`` (max absolute difference)."""
    err = max_abs(a, b)
    assert err <= tol, f"{what}: max |difference| {err:.3e} > {tol:.0e}"
    CHECKS[what] = max(err, CHECKS.get(what, 0.0))
    return err


# ------------------------------------------------------------------------------------------
# The physics loss (docs/design.md §5), shared by every library


@dataclass
class LossTargets:
    p: torch.Tensor  # (..., D, 3)
    R: torch.Tensor  # (..., D, 3, 3)
    v: torch.Tensor  # (..., D, 6)

    @classmethod
    def random(cls, rng: np.random.Generator, batch: tuple[int, ...], links: int) -> LossTargets:
        n = int(np.prod(batch)) * links
        R = random_rotations(rng, n).reshape(*batch, links, 3, 3)
        return cls(
            p=torch.from_numpy(rng.normal(size=(*batch, links, 3))),
            R=torch.from_numpy(R),
            v=torch.from_numpy(rng.normal(size=(*batch, links, 6))),
        )

    def flat(self) -> LossTargets:
        d = self.p.shape[-2]
        return LossTargets(
            self.p.reshape(-1, d, 3), self.R.reshape(-1, d, 3, 3), self.v.reshape(-1, d, 6)
        )

    def to(self, dtype: torch.dtype) -> LossTargets:
        return LossTargets(self.p.to(dtype), self.R.to(dtype), self.v.to(dtype))


def physics_loss(p, R, v, tgt: LossTargets, scale: float) -> torch.Tensor:
    """L_FK + L_DK = scale * Σ_states Σ_i (||p - p*||² + ||R - R*||²_F + ||v - v*||²).

    ``scale = 1 / (D K B)``: docs/design.md §5's 1/(DK) Σ_i Σ_t, averaged over the batch. The sum
    over
    states is separable, so a subsample's gradients equal the full batch's rows.
    """
    l_fk = ((p - tgt.p) ** 2).sum() + ((R - tgt.R) ** 2).sum()
    l_dk = ((v - tgt.v) ** 2).sum()
    return (l_fk + l_dk) * scale


@dataclass
class LossInputs:
    """Torch tensors of task (c); leading dims (B, K) or flattened (N,)."""

    base_pose: torch.Tensor
    base_twist: torch.Tensor
    s: torch.Tensor
    sdot: torch.Tensor

    @classmethod
    def of(cls, st: States, batch: tuple[int, ...], dtype=torch.float64) -> LossInputs:
        def t(a: np.ndarray, trailing: tuple[int, ...]) -> torch.Tensor:
            return torch.from_numpy(a).reshape(*batch, *trailing).to(dtype)

        n = st.s.shape[-1]
        return cls(t(st.base_pose, (4, 4)), t(st.base_twist, (6,)), t(st.s, (n,)), t(st.sdot, (n,)))

    def flat(self) -> LossInputs:
        n = self.s.shape[-1]
        return LossInputs(
            self.base_pose.reshape(-1, 4, 4),
            self.base_twist.reshape(-1, 6),
            self.s.reshape(-1, n),
            self.sdot.reshape(-1, n),
        )

    def leaves(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.s.detach().clone().requires_grad_(), self.sdot.detach().clone().requires_grad_()


LossStep = Callable[[], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


def pinkp_loss_step(
    model: KinematicModel, inp: LossInputs, tgt: LossTargets, scale: float
) -> LossStep:
    def step():
        s, sdot = inp.leaves()
        p, R = link_poses(model, LOSS_LINKS, inp.base_pose, s)
        v = link_twists(model, LOSS_LINKS, inp.base_pose, inp.base_twist, s, sdot)
        loss = physics_loss(p, R, v, tgt, scale)
        loss.backward()
        return loss.detach(), s.grad, sdot.grad

    return step


#: The rows of (c) that the bars read.
FUSED = "pinkp fused physics_loss (Rust, f64)"
NATIVE_CPU = "pinkp torch-native physics_loss (CPU, f64)"
NATIVE_CUDA = "pinkp torch-native physics_loss (CUDA, f64)"
ADAM_BATCH = "adam (KinDynComputationsBatch)"


def fused_loss_step(
    loss_op: Callable, model: KinematicModel, inp: LossInputs, tgt: LossTargets, scale: float
) -> LossStep:
    """Task (c) through a fused physics-loss op with :func:`pinkp.kinematics.physics_loss`'s
    signature: its pose and twist weights are ``scale``, so that ``L_FK + L_DK`` is the same
    number as :func:`physics_loss`'s. The weights are built once, outside the timing, like the
    other inputs; on a GPU the step waits for the device (``torch.cuda.synchronize``)."""
    weight = torch.full(tgt.p.shape[:-1], scale, dtype=tgt.p.dtype, device=tgt.p.device)
    sync = torch.cuda.synchronize if tgt.p.device.type == "cuda" else (lambda: None)

    def step():
        s, sdot = inp.leaves()
        fk, dk = loss_op(
            model, LOSS_LINKS, inp.base_pose, inp.base_twist, s, sdot, tgt.p, tgt.R, tgt.v,
            weight, weight,
        )  # fmt: skip
        loss = fk + dk
        loss.backward()
        sync()
        return loss.detach(), s.grad, sdot.grad

    return step


# ------------------------------------------------------------------------------------------
# Peers


class Pinocchio:
    """pinocchio with a free flyer, the 35 other joints locked at 0 by buildReducedModel."""

    name = "pinocchio"

    def __init__(self, urdf: Path, joints: list[str], links: list[str]):
        import pinocchio as pin

        self.pin = pin
        full = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
        keep = set(joints)
        # names[0] is "universe", names[1] the free flyer "root_joint".
        lock = [full.getJointId(j) for j in full.names[2:] if j not in keep]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        ids = [self.model.getJointId(j) for j in joints]
        self.q_index = np.array([self.model.joints[i].idx_q for i in ids])
        self.v_index = np.array([self.model.joints[i].idx_v for i in ids])
        self.frames = [self.model.getFrameId(link, pin.BODY) for link in links]

    def configurations(self, st: States) -> np.ndarray:
        """q = (p_B, quaternion xyzw, s in pinocchio's joint order); not timed."""
        pin = self.pin
        q = np.zeros((len(st), self.model.nq))
        for k, H in enumerate(st.base_pose):
            q[k, :7] = pin.SE3ToXYZQUAT(pin.SE3(H))
        q[:, self.q_index] = st.s
        return q

    def fk(self, qs: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Per-state loop writing the frame poses into the preallocated ``T`` (N, L, 4, 4)."""
        pin, model, data, frames = self.pin, self.model, self.data, self.frames
        for k, q in enumerate(qs):
            pin.forwardKinematics(model, data, q)
            for j, f in enumerate(frames):
                T[k, j] = pin.updateFramePlacement(model, data, f).homogeneous
        return T

    def outputs(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Arrays for :meth:`fk_jacobians`: poses (n, L, 4, 4), Jacobians (n, L, 6, nv)."""
        frames = len(self.frames)
        return np.empty((n, frames, 4, 4)), np.empty((n, frames, 6, self.model.nv))

    def fk_jacobians(
        self, qs: np.ndarray, literal: bool, out: tuple[np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-state loop writing into the preallocated ``out`` (:meth:`outputs`). ``literal``:
        forwardKinematics + computeJointJacobians + updateFramePlacements (all frames) +
        getFrameJacobian, the sequence a user typically writes; otherwise the lean one
        (computeJointJacobians already runs the FK pass, and only the 5 frames are placed)."""
        pin, model, data, frames = self.pin, self.model, self.data, self.frames
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        T, J = out
        for k, q in enumerate(qs):
            if literal:
                pin.forwardKinematics(model, data, q)
                pin.computeJointJacobians(model, data, q)
                pin.updateFramePlacements(model, data)
                for j, f in enumerate(frames):
                    T[k, j] = data.oMf[f].homogeneous
                    J[k, j] = pin.getFrameJacobian(model, data, f, lwa)
            else:
                pin.computeJointJacobians(model, data, q)
                for j, f in enumerate(frames):
                    T[k, j] = pin.updateFramePlacement(model, data, f).homogeneous
                    J[k, j] = pin.getFrameJacobian(model, data, f, lwa)
        return T, J

    def to_mixed(self, base_pose: np.ndarray, J: np.ndarray) -> np.ndarray:
        """pinocchio's free-flyer velocity is (Rᵀṗ_B, Rᵀω_B); pinkp's is (ṗ_B, ω_B): the base
        columns are right-multiplied by Rᵀ. Joint columns are reordered to pinkp's s order."""
        Rt = np.swapaxes(base_pose[:, None, :3, :3], -1, -2)
        out = np.empty((*J.shape[:-1], 6 + len(self.v_index)))
        out[..., 0:3] = J[..., 0:3] @ Rt
        out[..., 3:6] = J[..., 3:6] @ Rt
        out[..., 6:] = J[..., self.v_index]
        return out


def _skew(r: torch.Tensor) -> torch.Tensor:
    x, y, z = r.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack(
        [torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)],
        -2,
    )


class PytorchKinematics:
    """pytorch_kinematics: a fixed-base tree rooted at Pelvis (it has no floating base), so the
    base pose is composed by hand, and a SerialChain per link (Pelvis -> link) gives the joint
    columns of the Jacobian in the Pelvis frame; rotated to the world and completed with the
    floating-base columns [I, -[p_i - p_B]x; 0, I] that is the MIXED Jacobian of pinkp."""

    name = "pytorch_kinematics"

    def __init__(self, urdf: Path, joints: list[str], links: list[str], dtype=torch.float64):
        import pytorch_kinematics as pk

        with contextlib.redirect_stderr(io.StringIO()):  # "Unknown tag sensor" noise
            chain = pk.build_chain_from_urdf(urdf.read_text()).to(dtype=dtype)
        self.chain, self.dtype = chain, dtype
        names = chain.get_joint_parameter_names()
        self.n_all = len(names)
        self.cols = torch.tensor([names.index(j) for j in joints])
        self.frames = chain.get_frame_indices(*links)
        root = chain._root.name
        self.serial = []
        for link in links:
            if link == root:
                self.serial.append(None)
                continue
            sc = pk.SerialChain(chain, link, root, dtype=dtype)
            sc_names = sc.get_joint_parameter_names()
            selected = [i for i, j in enumerate(sc_names) if j in joints]
            self.serial.append(
                (
                    sc,
                    torch.tensor([names.index(j) for j in sc_names]),  # into the 66
                    torch.tensor(selected),  # columns of the serial Jacobian kept
                    torch.tensor([joints.index(sc_names[i]) for i in selected]),  # into s
                )
            )

    def full(self, s: torch.Tensor) -> torch.Tensor:
        """The 66-joint configuration, 0 where not selected; differentiable in s."""
        return s.new_zeros(s.shape[0], self.n_all).index_copy(1, self.cols, s)

    def world_poses(self, H: torch.Tensor, th: torch.Tensor) -> torch.Tensor:
        T_root = self.chain.forward_kinematics_tensor(th)[self.frames].transpose(0, 1)
        return H[:, None] @ T_root

    def fk(self, H: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.world_poses(H, self.full(s))

    def fk_jacobians(self, H: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            th = self.full(s)
            T = self.world_poses(H, th)
            n, n_links = s.shape
            J = H.new_zeros(n, len(self.frames), 6, 6 + n_links)
            eye = torch.eye(3, dtype=H.dtype)
            J[:, :, :3, :3] = eye
            J[:, :, 3:, 3:6] = eye
            J[:, :, :3, 3:6] = -_skew(T[:, :, :3, 3] - H[:, None, :3, 3])
            R_B = H[:, :3, :3]
            for j, serial in enumerate(self.serial):
                if serial is None:
                    continue
                sc, sc_cols, keep, into_s = serial
                Jr = sc.jacobian_tensor(th[:, sc_cols])[:, :, keep]
                J[:, j, :3, 6 + into_s] = R_B @ Jr[:, :3]
                J[:, j, 3:, 6 + into_s] = R_B @ Jr[:, 3:]
            return T, J

    def loss_step(self, inp: LossInputs, tgt: LossTargets, scale: float) -> LossStep:
        """Task (c): FK of the whole tree with pk's analytical backward, twists v_i = J_i ν."""
        H, vB = inp.base_pose, inp.base_twist
        R_B, p_B = H[:, :3, :3], H[:, :3, 3]

        def step():
            s, sdot = inp.leaves()
            th, thd = self.full(s), self.full(sdot)
            T = self.world_poses(H, th)
            p, R = T[:, :, :3, 3], T[:, :, :3, :3]
            twists = []
            for j, serial in enumerate(self.serial):
                lin = vB[:, :3] + torch.cross(vB[:, 3:], p[:, j] - p_B, dim=-1)
                ang = vB[:, 3:]
                if serial is not None:
                    sc, sc_cols, _, _ = serial
                    Jr = sc.jacobian_tensor(th[:, sc_cols])
                    w = Jr @ thd[:, sc_cols, None]  # (N, 6, 1) in the Pelvis frame
                    lin = lin + (R_B @ w[:, :3])[..., 0]
                    ang = ang + (R_B @ w[:, 3:])[..., 0]
                twists.append(torch.cat([lin, ang], -1))
            v = torch.stack(twists, 1)
            loss = physics_loss(p, R, v, tgt, scale)
            loss.backward()
            return loss.detach(), s.grad, sdot.grad

        return step


class Adam:
    """adam-robotics' torch backend, MIXED representation, float64."""

    name = "adam"

    def __init__(self, urdf: Path, joints: list[str], root: str, batched: bool = False):
        from adam import Representations
        from adam.pytorch import KinDynComputations, KinDynComputationsBatch

        cls = KinDynComputationsBatch if batched else KinDynComputations
        self.kd = cls(str(urdf), list(joints), device=torch.device("cpu"), dtype=torch.float64)
        self.kd.set_frame_velocity_representation(Representations.MIXED_REPRESENTATION)
        self.batched, self.root, self.dofs = batched, root, len(joints)

    def _batch_jacobian(self, link: str, H: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """adam 0.5's KinDynComputationsBatch.jacobian raises for the root link (it concatenates
        an unbatched base block with the batched joint block); the root's MIXED Jacobian is the
        constant [I 0 | 0; 0 I | 0], filled in here."""
        if link != self.root:
            return self.kd.jacobian(link, H, s)
        J = H.new_zeros(len(H), 6, 6 + self.dofs)
        J[:, :6, :6] = torch.eye(6, dtype=H.dtype)
        return J

    def fk_jacobians(self, H: torch.Tensor, s: torch.Tensor, links: list[str], jac: bool):
        kd = self.kd
        with torch.no_grad():
            if self.batched:
                T = torch.stack([kd.forward_kinematics(link, H, s) for link in links], 1)
                if not jac:
                    return T, None
                return T, torch.stack([self._batch_jacobian(lk, H, s) for lk in links], 1)
            Ts, Js = [], []
            for k in range(len(s)):
                Ts.append(torch.stack([kd.forward_kinematics(lk, H[k], s[k]) for lk in links]))
                if jac:
                    Js.append(torch.stack([kd.jacobian(lk, H[k], s[k]) for lk in links]))
            return torch.stack(Ts), (torch.stack(Js) if jac else None)

    def loss_step(self, inp: LossInputs, tgt: LossTargets, scale: float) -> LossStep:
        """Task (c) with adam's FK and Jacobian (v_i = J_i ν); per state unless batched."""
        kd, H, vB = self.kd, inp.base_pose, inp.base_twist

        def parts(Hk, vBk, sk, sdk):
            T = torch.stack([kd.forward_kinematics(link, Hk, sk) for link in LOSS_LINKS], -3)
            J = torch.stack([kd.jacobian(link, Hk, sk) for link in LOSS_LINKS], -3)
            nu = torch.cat([vBk, sdk], -1)
            return T[..., :3, 3], T[..., :3, :3], (J @ nu[..., None, :, None])[..., 0]

        def step():
            s, sdot = inp.leaves()
            if self.batched:
                p, R, v = parts(H, vB, s, sdot)
            else:
                ps, Rs, vs = zip(
                    *(parts(H[k], vB[k], s[k], sdot[k]) for k in range(len(s))), strict=True
                )
                p, R, v = torch.stack(ps), torch.stack(Rs), torch.stack(vs)
            loss = physics_loss(p, R, v, tgt, scale)
            loss.backward()
            return loss.detach(), s.grad, sdot.grad

        return step


MEASURED = {
    "pinkp": "pinkp: (a) KinematicModel.forward_kinematics(out=), (b) "
    "forward_kinematics_and_jacobian(out=): one Rust pass per state writing into arrays "
    "allocated once; the indented rows are the same calls into new arrays each time and, for "
    "(b), separate forward_kinematics + jacobian calls (two FK passes, new arrays). (c) "
    "link_poses + link_twists + loss + backward; 'fused physics_loss' = "
    "pinkp.kinematics.physics_loss, the op training uses: value and gradients in one Rust pass "
    "per state; 'torch-native' = pinkp.kinematics_torch.physics_loss, the same loss in torch "
    "operations (autograd backward), on the CPU and on CUDA where available. Batched in Rust: "
    "rayon with several threads, the calling thread alone with 1.",
    "pin": "pinocchio: a Python loop over states; q = (p, quaternion, s) built untimed. 'as "
    "written' = forwardKinematics + computeJointJacobians + updateFramePlacements + "
    "getFrameJacobian(LOCAL_WORLD_ALIGNED); 'lean' = computeJointJacobians (it runs the FK "
    "pass) + updateFramePlacement of the 5 frames + getFrameJacobian. Results go into arrays "
    "allocated once, like pinkp's out=; mapping them to pinkp's columns (base columns times "
    "R^T, joint columns reordered) is done for the check only, untimed.",
    "pk": "pytorch_kinematics: batched torch float64, no floating base. FK = the fixed-base "
    "tree's forward_kinematics_tensor (it computes all 69 frames) composed with the base pose "
    "in torch; Jacobian = one SerialChain(Pelvis -> link).jacobian_tensor per link (each runs "
    "its own FK pass), rotated to the world and completed with the floating-base columns "
    "[I, -[p_i - p_B]x; 0, I] in torch (timed). (c): its analytical FK backward, twists "
    "v_i = J_i ν through autograd. Its URDF origins are parsed in float32, hence ~1e-8 "
    "agreement.",
    "adam_batch": "adam (KinDynComputationsBatch): adam.pytorch's batched computations, "
    "float64, MIXED, over all states of (a) and (b) and the first states of (c); its jacobian() "
    "fails for the root link (adam 0.5), whose constant MIXED Jacobian is filled in by hand.",
    "adam": "adam (per state): adam.pytorch.KinDynComputations, float64, MIXED, one call per "
    "state and link (forward_kinematics, jacobian; (c) v_i = J_i ν), on the first states.",
}


def load_peers(args, model: KinematicModel, notes: list[str]) -> tuple[dict, dict]:
    """The peers of ``--peers`` that import, for (a)/(b) and for (c); a skipped one is noted."""
    factories = {
        "pin": ("pinocchio", lambda: Pinocchio(args.urdf, PAPER_JOINTS, IMU_LINKS)),
        "pk": ("pytorch_kinematics", lambda: PytorchKinematics(args.urdf, PAPER_JOINTS, IMU_LINKS)),
        "adam": ("adam", lambda: Adam(args.urdf, PAPER_JOINTS, model.root_link)),
        "adam_batch": (
            "adam_batch",
            lambda: Adam(args.urdf, PAPER_JOINTS, model.root_link, batched=True),
        ),
    }
    wanted = set(args.peers.split(","))
    peers = {}
    for key, (label, factory) in factories.items():
        if label not in wanted:
            continue
        try:
            peers[key] = factory()
        except ImportError as e:
            notes.append(f"{label} skipped: not importable ({e})")
            print(f"  note: {notes[-1]}", file=sys.stderr)
    # pytorch_kinematics needs its serial chains for the 4 loss links of (c).
    loss_peers = dict(peers)
    if "pk" in peers:
        loss_peers["pk"] = PytorchKinematics(args.urdf, PAPER_JOINTS, LOSS_LINKS)
    return peers, loss_peers


# ------------------------------------------------------------------------------------------
# Results


@dataclass
class Row:
    task: str  # "(a)", "(b)" or "(c)"
    library: str
    us_per_state: float
    states: int
    note: str = ""
    reference: bool = False  # the pinkp row the task's ratios refer to


@dataclass
class Suite:
    """What one subprocess measured with ``threads`` threads."""

    threads: int
    rows: list[Row] = field(default_factory=list)
    peers: list[str] = field(default_factory=list)  # the peer keys that ran
    notes: list[str] = field(default_factory=list)
    extra: list[str] = field(default_factory=list)
    checks: dict[str, float] = field(default_factory=dict)

    @classmethod
    def from_json(cls, d: dict) -> Suite:
        return cls(**{**d, "rows": [Row(**r) for r in d["rows"]]})

    @property
    def label(self) -> str:
        return f"{self.threads} thread" + ("s" if self.threads > 1 else "")

    def add(self, task, library, seconds, states, note="", reference=False) -> None:
        row = Row(task, library, seconds / states * 1e6, states, note, reference)
        self.rows.append(row)
        print(
            f"  [{self.label}] {library:<46s} {row.us_per_state:12.2f} us/state "
            f"({states} states) {note}",
            file=sys.stderr,
        )

    def row(self, task: str, library: str) -> Row | None:
        return next((r for r in self.rows if (r.task, r.library) == (task, library)), None)

    def ratio(self, task: str, library: str) -> float | None:
        """Peer time / pinkp time per state, for the same task and thread count."""
        ref = next(r for r in self.rows if r.task == task and r.reference)
        row = self.row(task, library)
        return None if row is None else row.us_per_state / ref.us_per_state


def subsample_note(k: int, n: int, note: str = "") -> str:
    return "; ".join(x for x in (note, f"first {k} of {n} states" if k < n else "") if x)


def adam_rows(args, n: int, loss: bool = False) -> list[tuple[str, str, int]]:
    """(peer key, label, states) of the adam rows of a task over ``n`` states: batched on all
    of them ((c): the first ``--adam-batch-loss-states``), per state on the first
    ``--adam-states``."""
    batched = min(n, args.adam_batch_loss_states) if loss else n
    return [
        ("adam_batch", ADAM_BATCH, batched),
        ("adam", "adam (per state)", min(n, args.adam_states)),
    ]


# ------------------------------------------------------------------------------------------
# The tasks


def task_a(args, model: KinematicModel, st: States, peers: dict, suite: Suite) -> None:
    n, reps = len(st), args.reps
    out = np.empty((n, len(IMU_LINKS), 4, 4))

    def pinkp(into: np.ndarray | None = None) -> np.ndarray:
        return model.forward_kinematics(IMU_LINKS, st.base_pose, st.s, out=into)

    T_ref, t = measure(lambda: pinkp(out), reps)
    suite.add("(a)", "pinkp forward_kinematics(out=)", t, n, reference=True)
    _, t = measure(pinkp, reps)
    suite.add("(a)", "  pinkp, new output array", t, n)

    if pin := peers.get("pin"):
        qs, T_pin = pin.configurations(st), np.empty_like(out)
        T, t = measure(lambda: pin.fk(qs, T_pin), reps)
        check("(a) pinocchio FK", T, T_ref, TOL_F64)
        note = "forwardKinematics + updateFramePlacement"
        suite.add("(a)", "pinocchio (Python loop)", t, n, note=note)
    if pk := peers.get("pk"):
        H, s = torch.from_numpy(st.base_pose), torch.from_numpy(st.s)
        T, t = measure(lambda: pk.fk(H, s), reps)
        check("(a) pytorch_kinematics FK", T, T_ref, TOL_PK)
        suite.add("(a)", "pytorch_kinematics (batched, f64)", t, n, note="FK of all 69 frames")
    for key, label, k in adam_rows(args, n):
        if adam := peers.get(key):
            H, s = torch.from_numpy(st.base_pose[:k]), torch.from_numpy(st.s[:k])
            (T, _), t = measure(
                lambda a=adam, H=H, s=s: a.fk_jacobians(H, s, IMU_LINKS, False), reps
            )
            check(f"(a) {label} FK", T, T_ref[:k], TOL_F64)
            suite.add("(a)", label, t, k, note=subsample_note(k, n))


def task_b(args, model: KinematicModel, st: States, peers: dict, suite: Suite) -> None:
    n, reps = len(st), args.reps
    links = len(IMU_LINKS)
    out = (np.empty((n, links, 4, 4)), np.empty((n, links, 6, 6 + model.dofs)))

    def pinkp(into: tuple[np.ndarray, np.ndarray] | None = None):
        return model.forward_kinematics_and_jacobian(IMU_LINKS, st.base_pose, st.s, out=into)

    def separate():
        return (
            model.forward_kinematics(IMU_LINKS, st.base_pose, st.s),
            model.jacobian(IMU_LINKS, st.base_pose, st.s),
        )

    (T_ref, J_ref), t = measure(lambda: pinkp(out), reps)
    suite.add("(b)", "pinkp forward_kinematics_and_jacobian(out=)", t, n, reference=True)
    _, t = measure(pinkp, reps)
    suite.add("(b)", "  pinkp, new output arrays", t, n)
    _, t = measure(separate, reps)
    suite.add("(b)", "  pinkp forward_kinematics + jacobian", t, n, note="two FK passes")

    if pin := peers.get("pin"):
        qs, pin_out = pin.configurations(st), pin.outputs(n)
        for literal, label, note in (
            (True, "as written", "fK + cJJ + uFPs + gFJ"),
            (False, "lean", "cJJ + uFP + gFJ"),
        ):
            (T, J), t = measure(lambda lit=literal: pin.fk_jacobians(qs, lit, pin_out), reps)
            check("(b) pinocchio FK", T, T_ref, TOL_F64)
            check("(b) pinocchio Jacobian", pin.to_mixed(st.base_pose, J), J_ref, TOL_F64)
            suite.add("(b)", f"pinocchio (Python loop, {label})", t, n, note=note)
    if pk := peers.get("pk"):
        H, s = torch.from_numpy(st.base_pose), torch.from_numpy(st.s)
        (T, J), t = measure(lambda: pk.fk_jacobians(H, s), reps)
        check("(b) pytorch_kinematics FK", T, T_ref, TOL_PK)
        check("(b) pytorch_kinematics Jacobian", J, J_ref, TOL_PK)
        note = "SerialChain.jacobian_tensor"
        suite.add("(b)", "pytorch_kinematics (batched, f64)", t, n, note=note)
    for key, label, k in adam_rows(args, n):
        if adam := peers.get(key):
            H, s = torch.from_numpy(st.base_pose[:k]), torch.from_numpy(st.s[:k])
            (T, J), t = measure(
                lambda a=adam, H=H, s=s: a.fk_jacobians(H, s, IMU_LINKS, True), reps
            )
            check(f"(b) {label} FK", T, T_ref[:k], TOL_F64)
            check(f"(b) {label} Jacobian", J, J_ref[:k], TOL_F64)
            suite.add("(b)", label, t, k, note=subsample_note(k, n))


@dataclass
class LossProblem:
    inputs: LossInputs  # (B, K, ...)
    targets: LossTargets  # (B, K, D, ...)
    scale: float

    @classmethod
    def make(cls, args, dofs: int) -> LossProblem:
        rng = np.random.default_rng(args.seed + 1)
        batch = (args.loss_batch, args.horizon)
        st = States.random(rng, args.loss_batch * args.horizon, dofs)
        targets = LossTargets.random(rng, batch, len(LOSS_LINKS))
        scale = 1.0 / (len(LOSS_LINKS) * args.horizon * args.loss_batch)
        return cls(LossInputs.of(st, batch), targets, scale)

    def head(self, k: int) -> tuple[LossInputs, LossTargets]:
        """The first k states, flattened (the loss is a sum over states: same scale applies)."""
        i, t = self.inputs.flat(), self.targets.flat()
        sub = LossInputs(i.base_pose[:k], i.base_twist[:k], i.s[:k], i.sdot[:k])
        return sub, LossTargets(t.p[:k], t.R[:k], t.v[:k])


class _Timed:
    """Wraps callables and accumulates their wall time under a label (profiling only)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    def wrap(self, label: str, fn: Callable) -> Callable:
        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.seconds[label] = self.seconds.get(label, 0.0) + time.perf_counter() - t0

        return timed


class _TimedRust:
    """Stands in for ``KinematicModel._rust`` and times every call into the extension."""

    def __init__(self, rust, timer: _Timed):
        self._rust, self._timer = rust, timer

    def __getattr__(self, name: str):
        attr = getattr(self._rust, name)
        return self._timer.wrap(f"Rust {name}", attr) if callable(attr) else attr


def pinkp_profile(
    model: KinematicModel, inp: LossInputs, tgt: LossTargets, scale: float, reps: int
) -> tuple[float, dict[str, float]]:
    """Where one pinkp forward + backward of (c) spends its time: the Rust calls, the numpy/torch
    conversions of pinkp.kinematics (``_batched``, ``_to_numpy``, ``_like``), the torch loss
    itself, and the rest (autograd glue, output slicing). Best of ``reps`` instrumented runs."""
    import pinkp.kinematics as pk_mod

    profiled = copy.copy(model)
    saved = {name: getattr(pk_mod, name) for name in ("_batched", "_to_numpy", "_like")}
    step = pinkp_loss_step(profiled, inp, tgt, scale)
    best: tuple[float, dict[str, float]] | None = None
    try:
        for _ in range(reps + 1):
            timer = _Timed()
            profiled._rust = _TimedRust(model._rust, timer)
            for name, fn in saved.items():
                setattr(pk_mod, name, timer.wrap(f"wrapper {name}", fn))
            t0 = time.perf_counter()
            step()
            total = time.perf_counter() - t0
            if best is None or total < best[0]:
                best = (total, timer.seconds)
    finally:
        for name, fn in saved.items():
            setattr(pk_mod, name, fn)

    def torch_only():
        p, R, v = (x.detach().clone().requires_grad_() for x in (tgt.p, tgt.R, tgt.v))
        physics_loss(p + 0.1, R + 0.1, v + 0.1, tgt, scale).backward()

    total, parts = best
    parts = dict(sorted(parts.items()))
    parts["torch: loss arithmetic + its autograd (measured alone)"] = measure(torch_only, reps)[1]
    parts["rest: autograd Function glue, slicing, clones"] = total - sum(parts.values())
    return total, parts


def task_c(args, model: KinematicModel, peers: dict, suite: Suite) -> None:
    prob = LossProblem.make(args, model.dofs)
    n, reps = args.loss_batch * args.horizon, args.reps
    step = pinkp_loss_step(model, prob.inputs, prob.targets, prob.scale)
    (loss_ref, gs_ref, gsd_ref), t = measure(step, reps)
    suite.add("(c)", "pinkp link_poses + link_twists (torch f64)", t, n, reference=True)
    batch = f"{args.loss_batch}x{args.horizon}x{len(LOSS_LINKS)}"
    suite.extra.append(f"(c) pinkp whole batch ({batch}): {t * 1e3:.1f} ms forward+backward")

    fields = ("base_pose", "base_twist", "s", "sdot")
    inp32 = LossInputs(*(getattr(prob.inputs, f).float() for f in fields))
    tgt32 = prob.targets.to(torch.float32)
    step32 = pinkp_loss_step(model, inp32, tgt32, prob.scale)
    (_, gs32, gsd32), t = measure(step32, reps)
    rel = max(max_abs(gs32.double(), gs_ref), max_abs(gsd32.double(), gsd_ref)) / float(
        max(gs_ref.abs().max(), gsd_ref.abs().max())
    )
    assert rel < 1e-4, f"pinkp float32 gradients: relative difference {rel:.1e}"
    note = f"grads rel. diff {rel:.0e} vs f64"
    suite.add("(c)", "  pinkp (torch f32 tensors)", t, n, note=note)

    fused_rows = [
        (FUSED, fused_physics_loss, "cpu", "the op training uses"),
        (NATIVE_CPU, kinematics_torch.physics_loss, "cpu", "columns walk"),
    ]
    if torch.cuda.is_available():
        name = torch.cuda.get_device_name()
        fused_rows.append(
            (NATIVE_CUDA, kinematics_torch.physics_loss, "cuda", f"{name}, matrices walk")
        )
    for label, loss_op, device, note in fused_rows:
        inp = LossInputs(*(getattr(prob.inputs, f).to(device) for f in fields))
        tgt = LossTargets(*(getattr(prob.targets, f).to(device) for f in ("p", "R", "v")))
        (loss, gs, gsd), t = measure(fused_loss_step(loss_op, model, inp, tgt, prob.scale), reps)
        check(f"(c) {label} loss", loss.cpu(), loss_ref, TOL_F64)
        check(f"(c) {label} dL/ds", gs.cpu(), gs_ref, TOL_F64)
        check(f"(c) {label} dL/dsdot", gsd.cpu(), gsd_ref, TOL_F64)
        suite.add("(c)", f"  {label}", t, n, note=note)
        suite.extra.append(f"(c) {label} whole batch ({batch}): {t * 1e3:.1f} ms")

    for label, (p_inp, p_tgt) in {
        "float64": (prob.inputs, prob.targets),
        "float32": (inp32, tgt32),
    }.items():
        total, parts = pinkp_profile(model, p_inp, p_tgt, prob.scale, reps)
        suite.extra.append(
            f"(c) pinkp {label} profile, whole batch ({n} states x {len(LOSS_LINKS)} links), "
            f"instrumented run {total * 1e3:.1f} ms:"
        )
        for k, v in parts.items():
            suite.extra.append(f"      {k:<56s} {v * 1e3:8.2f} ms  {100 * v / total:5.1f} %")

    subsets = [("pk", "pytorch_kinematics (batched, f64)", min(n, args.pk_loss_states), TOL_PK)]
    subsets += [(key, label, k, TOL_F64) for key, label, k in adam_rows(args, n, loss=True)]
    for key, label, k, tol in subsets:
        if peer := peers.get(key):
            inp, tgt = prob.head(k)
            sub_ref = pinkp_loss_step(model, inp, tgt, prob.scale)()
            (loss, gs, gsd), t = measure(peer.loss_step(inp, tgt, prob.scale), reps)
            check(f"(c) {label} loss", loss, sub_ref[0], tol)
            check(f"(c) {label} dL/ds", gs, gs_ref.reshape(-1, model.dofs)[:k], tol)
            check(f"(c) {label} dL/dsdot", gsd, gsd_ref.reshape(-1, model.dofs)[:k], tol)
            note = "FK all frames + serial J" if key == "pk" else ""
            suite.add("(c)", label, t, k, note=subsample_note(k, n, note))


# ------------------------------------------------------------------------------------------
# Subprocesses: one per thread count, and the peak memory of (c)

FORWARDED = (
    "urdf",
    "states",
    "loss_batch",
    "horizon",
    "reps",
    "seed",
    "adam_states",
    "adam_batch_loss_states",
    "pk_loss_states",
    "peers",
)


def _child(args, *flags: str, env: dict | None = None) -> dict:
    """Runs this script with ``flags`` and the parent's sizes in a fresh process. Its stderr
    (progress, errors) passes through; the last line of its stdout is the JSON it returns."""
    cmd = [sys.executable, str(Path(__file__).resolve()), *flags]
    for name in FORWARDED:
        cmd += [f"--{name.replace('_', '-')}", str(getattr(args, name))]
    proc = subprocess.run(
        cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, **(env or {})}, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"child {flags} failed with exit code {proc.returncode} (see above)")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def thread_env(threads: int) -> dict[str, str]:
    """The environment that holds rayon, OpenMP and the BLAS libraries to ``threads``."""
    names = ("RAYON_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    return dict.fromkeys(names, str(threads))


def suite_child(args) -> dict:
    """Every task and library with ``args.suite_child`` threads (the parent set this process's
    environment for it; torch's intra-op pool is set here)."""
    torch.set_num_threads(args.suite_child)
    suite = Suite(args.suite_child)
    model = KinematicModel.from_urdf(args.urdf, PAPER_JOINTS)
    peers, loss_peers = load_peers(args, model, suite.notes)
    suite.peers = list(peers)
    st = States.random(np.random.default_rng(args.seed), args.states, model.dofs)
    task_a(args, model, st, peers, suite)
    task_b(args, model, st, peers, suite)
    task_c(args, model, loss_peers, suite)
    suite.checks = CHECKS
    return asdict(suite)


def memory_child(args) -> dict:
    """Peak RSS growth of one (c) forward + backward beyond its inputs, in this fresh process.

    Unless ``--memory-cold``, the same step first runs on a 2 x K batch, so that one-time costs
    (torch's autograd engine and thread pool, lazily loaded code) are not counted."""

    def make_step(loss_batch: int):
        a = copy.copy(args)
        a.loss_batch = loss_batch
        prob = LossProblem.make(a, model.dofs)
        if args.memory_child == "pinkp":
            return pinkp_loss_step(model, prob.inputs, prob.targets, prob.scale), prob
        if args.memory_child == "pinkp32":
            fields = ("base_pose", "base_twist", "s", "sdot")
            inp = LossInputs(*(getattr(prob.inputs, f).float() for f in fields))
            tgt = prob.targets.to(torch.float32)
            return pinkp_loss_step(model, inp, tgt, prob.scale), prob
        n = min(args.pk_loss_states, loss_batch * args.horizon)
        return pk.loss_step(*prob.head(n), prob.scale), prob

    model = KinematicModel.from_urdf(args.urdf, PAPER_JOINTS)
    if args.memory_child == "pytorch_kinematics":
        pk = PytorchKinematics(args.urdf, PAPER_JOINTS, LOSS_LINKS)
    if not args.memory_cold:
        warm, _ = make_step(2)
        warm()
        del warm
    step, prob = make_step(args.loss_batch)
    peak, method = peak_growth_mb(step)
    inputs_mb = (
        sum(
            t.numel() * t.element_size()
            for t in (*vars(prob.inputs).values(), *vars(prob.targets).values())
        )
        / 2**20
    )
    n = args.loss_batch * args.horizon
    if args.memory_child == "pytorch_kinematics":
        n = min(n, args.pk_loss_states)
    return {"peak": peak, "method": method, "states": n, "inputs_mb": inputs_mb}


# ------------------------------------------------------------------------------------------
# Tables


def task_titles(args) -> dict[str, str]:
    return {
        "(a)": f"(a) FK, 5 IMU links, {args.states} states",
        "(b)": f"(b) FK + MIXED Jacobians, 5 IMU links, {args.states} states",
        "(c)": f"(c) L_FK + L_DK forward + backward, 4 links, {args.loss_batch} x {args.horizon} "
        "states",
    }


def table_rows(suites: list[Suite]) -> list[tuple[str, Row, list[tuple[str, str]]]]:
    """(task, row of the first suite, [(us/state, ratio) per suite]) in measuring order."""
    out = []
    for first in suites[0].rows:
        cells = []
        for suite in suites:
            row = suite.row(first.task, first.library)
            if row is None:
                cells.append(("-", "-"))
                continue
            ratio = suite.ratio(first.task, first.library)
            cells.append((_number(row.us_per_state), "-" if row.reference else _times(ratio)))
        out.append((first.task, first, cells))
    return out


def _number(v: float) -> str:
    return f"{v:,.2f}" if v < 100 else f"{v:,.0f}"


def _times(r: float) -> str:
    return f"{r:.1f}x" if r < 100 else f"{r:,.0f}x"


def text_table(args, suites: list[Suite]) -> str:
    titles = task_titles(args)
    cols = "".join(f" {s.label + ' us/state':>20s} {'peer/pinkp':>10s}" for s in suites)
    lines = [f"    {'library':<46s}{cols} {'states':>7s}  note", "-" * (70 + 32 * len(suites))]
    task = None
    for t, row, cells in table_rows(suites):
        if t != task:
            task = t
            lines.append(titles[t])
        numbers = "".join(f" {us:>20s} {ratio:>10s}" for us, ratio in cells)
        lines.append(f"    {row.library:<46s}{numbers} {row.states:7d}  {row.note}")
    return "\n".join(line.rstrip() for line in lines)


def markdown_table(args, suites: list[Suite]) -> str:
    titles = task_titles(args)
    head = "".join(f" {s.label} (µs/state) | ratio |" for s in suites)
    lines = [
        f"| task | library |{head} states | note |",
        "|---|---|" + "---:|---:|" * len(suites) + "---:|---|",
    ]
    task = None
    for t, row, cells in table_rows(suites):
        title = titles[t] if t != task else ""
        task = t
        numbers = "".join(f" {us} | {ratio} |" for us, ratio in cells)
        lines.append(f"| {title} | {row.library.strip()} |{numbers} {row.states} | {row.note} |")
    return "\n".join(lines)


def loss_bars(args, suite: Suite, verdict: Callable[..., str]) -> list[str]:
    """The bars of (c)'s fused Rust op and torch-native path, and their ratios to adam's
    batched torch computations, per state, for one thread count."""

    def row(library: str) -> Row | None:
        return suite.row("(c)", f"  {library}")

    def batch_ms(r: Row) -> float:
        return r.us_per_state * args.loss_batch * args.horizon / 1e3

    size, lines = f"{args.loss_batch}x{args.horizon}", []
    if fused := row(FUSED):
        ms = batch_ms(fused)
        lines.append(
            f"(c) {suite.label}: pinkp fused physics_loss: {ms:.1f} ms per {size} batch "
            f"(bar < 60 ms): " + verdict(ms < 60, True)
        )
    if native := row(NATIVE_CUDA):
        ms = batch_ms(native)
        lines.append(
            f"(c) {suite.label}: pinkp torch-native physics_loss on CUDA ({native.note}): "
            f"{ms:.2f} ms per {size} batch (bar < 5 ms): " + verdict(ms < 5, True)
        )
    else:
        lines.append(
            f"(c) {suite.label}: pinkp torch-native physics_loss on CUDA: not measured, no GPU "
            "here (torch.cuda.is_available() is False)"
        )
    adam = suite.row("(c)", ADAM_BATCH)
    ours = [(x, r) for x in (FUSED, NATIVE_CPU, NATIVE_CUDA) if (r := row(x))]
    if adam and ours:
        ratios = "; ".join(f"{adam.us_per_state / r.us_per_state:.1f}x {x}" for x, r in ours)
        lines.append(
            f"(c) {suite.label}: {ADAM_BATCH}, {adam.us_per_state:.1f} us/state, over pinkp "
            f"per state: {ratios}"
        )
    return lines


def bars(args, suites: list[Suite], pinkp_mem: float | None) -> list[str]:
    """The project's performance bars, each MET / NOT MET as measured."""
    full = args.loss_batch == 256 and args.horizon == 60

    def verdict(ok: bool, needs_full: bool = False) -> str:
        if needs_full and not full:
            return "n/a (not the 256x60 batch)"
        return "MET" if ok else "NOT MET"

    lines = []
    for suite in suites:
        for lib in ("pinocchio (Python loop, as written)", "pinocchio (Python loop, lean)"):
            if (r := suite.ratio("(b)", lib)) is not None:
                lines.append(
                    f"(b) {suite.label}: pinkp vs {lib}: {r:.1f}x per state (bar >= 3x): "
                    + verdict(r >= 3)
                )
        if (r := suite.ratio("(c)", "adam (per state)")) is not None:
            lines.append(
                f"(c) {suite.label}: pinkp vs adam per state: {r:,.0f}x (bar >= 1000x): "
                + verdict(r >= 1000)
            )
        ref = next(r for r in suite.rows if r.task == "(c)" and r.reference)
        total = ref.us_per_state * ref.states / 1e3
        lines.append(
            f"(c) {suite.label}: pinkp whole batch {total:.1f} ms (bar < 60 ms): "
            + verdict(total < 60, True)
        )
        lines += loss_bars(args, suite, verdict)
    if pinkp_mem is not None:
        lines.append(
            f"(c) pinkp peak memory beyond inputs {pinkp_mem:.1f} MB (bar < 200 MB): "
            + verdict(pinkp_mem < 200, True)
        )
    return lines


# ------------------------------------------------------------------------------------------


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--urdf", type=Path, default=DEFAULT_URDF, help="URDF file (66-DoF fixture)")
    p.add_argument("--quick", action="store_true", help="smaller batches and subsamples")
    p.add_argument("--states", type=int, help="states of (a), (b) [4096; quick 512]")
    p.add_argument("--loss-batch", type=int, help="B of (c) [256; quick 32]")
    p.add_argument("--horizon", type=int, default=60, help="K of (c) [60]")
    p.add_argument("--reps", type=int, help="timed calls after the warm-up, best kept [5; quick 3]")
    p.add_argument(
        "--threads",
        type=lambda text: [int(t) for t in text.split(",")],
        default=[1, 2],
        help="comma-separated thread counts, each measured in its own process [1,2]",
    )
    p.add_argument("--adam-states", type=int, help="adam per-state subsample [8; quick 2]")
    p.add_argument(
        "--adam-batch-loss-states", type=int, default=4096, help="batched adam's (c) states [4096]"
    )
    p.add_argument("--pk-loss-states", type=int, help="pytorch_kinematics states of (c) [all]")
    p.add_argument(
        "--peers",
        default="pinocchio,pytorch_kinematics,adam,adam_batch",
        help="comma-separated peers to run (default: all)",
    )
    p.add_argument("--no-memory", action="store_true", help="skip the peak-memory subprocesses")
    p.add_argument("--markdown", type=Path, help="write the table into this file's block")
    p.add_argument("--json", type=Path, help="write every number as JSON")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--memory-child", choices=["pinkp", "pinkp32", "pytorch_kinematics"])
    p.add_argument("--memory-cold", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--suite-child", type=int, metavar="THREADS", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    q = args.quick
    defaults = {
        "states": 512 if q else 4096,
        "loss_batch": 32 if q else 256,
        "reps": 3 if q else 5,
        "adam_states": 2 if q else 8,
    }
    for k, v in defaults.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.pk_loss_states is None:
        args.pk_loss_states = args.loss_batch * args.horizon
    args.urdf = args.urdf.resolve()
    return args


def memory_lines(args, peers: list[str]) -> tuple[list[str], float | None]:
    """Peak RSS growth of (c) per library, each in fresh subprocesses, and pinkp's (MB)."""
    libs = [("pinkp", "pinkp f64"), ("pinkp32", "pinkp f32")]
    if "pk" in peers:
        libs.append(("pytorch_kinematics", "pytorch_kinematics f64"))
    lines, pinkp_mem = [], None
    for lib, label in libs:
        warm = _child(args, "--memory-child", lib)
        cold = _child(args, "--memory-child", lib, "--memory-cold")
        lines.append(
            f"(c) peak RSS growth beyond inputs, {label}, {warm['states']} states "
            f"(inputs {warm['inputs_mb']:.0f} MB): {warm['peak']:.1f} MB after a small "
            f"warm-up, {cold['peak']:.1f} MB cold (incl. one-time init) [{warm['method']}]"
        )
        if lib == "pinkp":
            pinkp_mem = warm["peak"]
    return lines, pinkp_mem


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    if args.memory_child:
        print(json.dumps(memory_child(args)))
        return
    if args.suite_child:
        print(json.dumps(suite_child(args)))
        return
    t_start = time.perf_counter()
    import importlib.metadata as md

    def version(dist: str) -> str:
        try:
            return md.version(dist)
        except md.PackageNotFoundError:
            return "not installed"

    dists = ("pinkp", "pin", "pytorch_kinematics", "adam-robotics", "torch", "numpy")
    versions = ", ".join(f"{d} {version(d)}" for d in dists)
    print(f"URDF: {args.urdf}")
    print(f"{versions}; {os.cpu_count()} CPUs")
    print(f"model: {KinematicModel.from_urdf(args.urdf, PAPER_JOINTS)}")
    watch = CpuWatch()
    time.sleep(1.0)
    others, wall = watch.others()
    print(f"other processes' CPU use before the run: {others / wall:.2f} of {os.cpu_count()} CPUs")
    watch = CpuWatch()

    suites = []
    for threads in args.threads:
        print(f"{threads} thread(s), in a fresh process:", flush=True)
        suites.append(
            Suite.from_json(_child(args, "--suite-child", str(threads), env=thread_env(threads)))
        )
    memory, pinkp_mem = [], None
    if not args.no_memory:
        print("peak memory of (c), in fresh processes", flush=True)
        memory, pinkp_mem = memory_lines(args, suites[0].peers)

    table = text_table(args, suites)
    bar_lines = bars(args, suites, pinkp_mem)
    checks: dict[str, float] = {}
    for suite in suites:
        for what, err in suite.checks.items():
            checks[what] = max(err, checks.get(what, 0.0))
    others, wall = watch.others()
    load = (
        f"other processes used {others:.1f} CPU-s of the {wall * os.cpu_count():.0f} available "
        "meanwhile"
    )
    busy = others > 0.05 * wall * os.cpu_count()
    print()
    print(table)
    print()
    for suite in suites:
        for line in suite.extra:
            print(f"[{suite.label}] {line}")
    for line in memory:
        print(line)
    for line in dict.fromkeys(n for s in suites for n in s.notes):
        print(f"note: {line}")
    print("\nWhat each row measures:")
    for key, line in MEASURED.items():
        if key in suites[0].peers or key == "pinkp":
            print(textwrap.fill(line, 100, initial_indent="  ", subsequent_indent="    "))
    agreement = "; ".join(f"{k} {v:.0e}" for k, v in checks.items()) or "none (no peer ran)"
    print("\nAgreement with pinkp, all asserted (max |difference|):")
    print(textwrap.fill(agreement, 100, initial_indent="  ", subsequent_indent="  "))
    print("\nBars:")
    for line in bar_lines:
        print(f"  {line}")
    print(
        f"\ntotal benchmark time {time.perf_counter() - t_start:.0f} s; {load}"
        + (" -- a busy machine: rerun when it is idle" if busy else "")
    )

    if args.json:
        record = {
            "versions": versions,
            "cpus": os.cpu_count(),
            "args": {k: str(v) for k, v in vars(args).items()},
            "suites": [asdict(s) for s in suites],
            "memory": memory,
            "bars": bar_lines,
            "others_cpu_s": others,
            "wall_s": wall,
        }
        args.json.write_text(json.dumps(record, indent=1) + "\n")
    if args.markdown:
        summary = [
            f"`{shlex.join(['python', 'benchmarks/kinematics.py', *argv])}`: {versions}; "
            f"{os.cpu_count()} CPUs; {load}. Microseconds per state, the best of {args.reps} "
            "calls after a warm-up call whose numbers are checked against pinkp's; ratio = peer "
            "time / pinkp time at the same thread count; each thread count in its own process "
            "(RAYON_NUM_THREADS, OMP_NUM_THREADS, torch.set_num_threads).",
            "",
            markdown_table(args, suites),
            "",
            *(f"- {line}" for line in [*memory, *bar_lines]),
        ]
        write_block(args.markdown, "kinematics", "\n".join(summary))


if __name__ == "__main__":
    main()
