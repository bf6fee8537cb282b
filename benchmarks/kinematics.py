"""Side-by-side kinematics benchmark: pinkp vs pinocchio, pytorch_kinematics and adam-robotics.

Run from the project root::

    .venv/bin/python benchmarks/kinematics.py            # full run, about 1 min on 2 idle cores
    .venv/bin/python benchmarks/kinematics.py --quick    # smaller batches, about 20 s

Model: the 66-DoF Xsens-style fixture with the paper's 31 joints (DESIGN §6) as degrees of
freedom; every other joint is held at 0 (pinocchio: ``pin.buildReducedModel`` locks them at 0;
pytorch_kinematics: zeros in its 66-joint configuration; adam: they are not in its joint list,
hence fixed at 0). Floating base = Pelvis with random rigid poses; ``s`` uniform in [-1, 1].

Tasks:
 (a) FK of the 5 IMU links, batched over N states.
 (b) FK + MIXED Jacobians (DESIGN §2: rows [linear; angular], columns [base lin, base ang, s])
     of the 5 IMU links over N states.
 (c) forward + backward of the physics loss L_FK + L_DK (DESIGN §5) over B x K states and the
     4 limb links, differentiable in s and ṡ, with random targets.

Every peer's numbers are checked against pinkp before it is timed (assertions), so the timings
compare the same computation. Times are the best of a few repetitions after a warm-up, reported
as microseconds per state; the ratio column is peer time / pinkp time for the same task. A peer
that cannot be imported is skipped with a note.

Peak memory of (c) is measured in a fresh subprocess per library: the Linux peak-RSS counter
(VmHWM in /proc/self/status) is reset by writing "5" to /proc/self/clear_refs after the inputs are
built, then one forward + backward runs and the growth of VmHWM over the RSS before it is the peak
beyond the inputs (tracemalloc cannot see torch's or Rust's allocations). Where clear_refs cannot
be written, the fallback is the ru_maxrss growth of the fresh subprocess, which is a lower bound.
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
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from pinkp.kinematics import KinematicModel, link_poses, link_twists

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_URDF = ROOT / ".." / "shared" / "fixtures" / "urdf" / "humanSubject01_66dof.urdf"

# DESIGN §6, paper order: upper body 12 | lower body 19.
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


def pinkp_reps(args) -> int:
    """pinkp's calls take milliseconds: more repetitions cost little and steady the best."""
    return max(args.reps, 10 if args.quick else 15)


def best_time(fn: Callable[[], object], reps: int, warmup: int = 1) -> float:
    """Best wall time (s) of ``reps`` calls after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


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
# The physics loss (DESIGN §5), shared by every library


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

    ``scale = 1 / (D K B)``: DESIGN §5's 1/(DK) Σ_i Σ_t, averaged over the batch. The sum over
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

    def fk(self, qs: np.ndarray) -> np.ndarray:
        pin, model, data, frames = self.pin, self.model, self.data, self.frames
        out = np.empty((len(qs), len(frames), 4, 4))
        for k, q in enumerate(qs):
            pin.forwardKinematics(model, data, q)
            for j, f in enumerate(frames):
                out[k, j] = pin.updateFramePlacement(model, data, f).homogeneous
        return out

    def fk_jacobians(self, qs: np.ndarray, literal: bool) -> tuple[np.ndarray, np.ndarray]:
        """Per-state loop. ``literal``: forwardKinematics + computeJointJacobians +
        updateFramePlacements (all frames) + getFrameJacobian, the sequence a user typically
        writes; otherwise the lean one (computeJointJacobians already runs the FK pass, and only
        the 5 frames are placed)."""
        pin, model, data, frames = self.pin, self.model, self.data, self.frames
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        T = np.empty((len(qs), len(frames), 4, 4))
        J = np.empty((len(qs), len(frames), 6, model.nv))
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
    "pinkp": "pinkp: (a) KinematicModel.forward_kinematics, (b) forward_kinematics + jacobian, "
    "(c) link_poses + link_twists + loss + backward; batched, Rust on all cores (rayon).",
    "pin": "pinocchio: a Python loop over states; q = (p, quaternion, s) built untimed. 'as "
    "written' = forwardKinematics + computeJointJacobians + updateFramePlacements + "
    "getFrameJacobian(LOCAL_WORLD_ALIGNED); 'lean' = computeJointJacobians (it runs the FK "
    "pass) + updateFramePlacement of the 5 frames + getFrameJacobian. Results go into "
    "preallocated arrays; mapping them to pinkp's columns (base columns times R^T, joint "
    "columns reordered) is done for the check only, untimed.",
    "pk": "pytorch_kinematics: batched torch float64, no floating base. FK = the fixed-base "
    "tree's forward_kinematics_tensor (it computes all 69 frames) composed with the base pose "
    "in torch; Jacobian = one SerialChain(Pelvis -> link).jacobian_tensor per link (each runs "
    "its own FK pass), rotated to the world and completed with the floating-base columns "
    "[I, -[p_i - p_B]x; 0, I] in torch (timed). (c): its analytical FK backward, twists "
    "v_i = J_i ν through autograd. Its URDF origins are parsed in float32, hence ~1e-8 "
    "agreement.",
    "adam": "adam (per state): adam.pytorch.KinDynComputations, float64, MIXED, one call per "
    "state and link (forward_kinematics, jacobian; (c) v_i = J_i ν), on the first states.",
    "adam_batch": "adam (KinDynComputationsBatch): the same computations batched over the "
    "first states; its jacobian() fails for the root link (adam 0.5), whose constant MIXED "
    "Jacobian is filled in by hand.",
}


def load_peer(factory: Callable[[], object], label: str, notes: list[str]):
    try:
        return factory()
    except ImportError as e:
        notes.append(f"{label} skipped: not importable ({e})")
        print(f"  note: {notes[-1]}")
        return None


# ------------------------------------------------------------------------------------------
# Results table


@dataclass
class Row:
    task: str
    library: str
    us_per_state: float
    states: int
    note: str = ""
    reference: bool = False  # the pinkp row the task's ratios refer to


@dataclass
class Results:
    rows: list[Row] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    extra: list[str] = field(default_factory=list)
    pinkp_mem: float | None = None  # (c) peak RSS growth, MB

    def add(self, task, library, seconds, states, note="", reference=False):
        row = Row(task, library, seconds / states * 1e6, states, note, reference)
        self.rows.append(row)
        print(f"  {library:<34s} {row.us_per_state:12.2f} us/state  ({states} states) {note}")
        return row

    def reference(self, task: str) -> float | None:
        refs = [r.us_per_state for r in self.rows if r.task == task and r.reference]
        return refs[0] if refs else None

    def table(self) -> str:
        header = f"    {'library':<40s} {'us/state':>12s} {'peer/pinkp':>11s} {'states':>7s}  note"
        lines = [header, "-" * 100]
        tasks = list(dict.fromkeys(r.task for r in self.rows))
        for task in tasks:
            lines.append(task)
            ref = self.reference(task)
            for r in (r for r in self.rows if r.task == task):
                ratio = "-" if ref is None or r.reference else f"{r.us_per_state / ref:.1f}x"
                lines.append(
                    f"    {r.library:<40s} {r.us_per_state:12.2f} {ratio:>11s} {r.states:7d}  "
                    + r.note
                )
        return "\n".join(line.rstrip() for line in lines)


# ------------------------------------------------------------------------------------------
# The tasks


def task_a(args, model: KinematicModel, st: States, peers: dict, res: Results) -> None:
    task = f"(a) FK, 5 IMU links, {len(st)} states"
    print(task)
    n = len(st)
    T_ref = model.forward_kinematics(IMU_LINKS, st.base_pose, st.s)
    t = best_time(lambda: model.forward_kinematics(IMU_LINKS, st.base_pose, st.s), pinkp_reps(args))
    res.add(task, "pinkp (numpy, rayon)", t, n, reference=True)

    if pin := peers.get("pin"):
        qs = pin.configurations(st)
        check("(a) pinocchio FK", pin.fk(qs[:256]), T_ref[:256], TOL_F64)
        t = best_time(lambda: pin.fk(qs), args.reps)
        res.add(
            task, "pinocchio (Python loop)", t, n, note="forwardKinematics+updateFramePlacement"
        )
    if pk := peers.get("pk"):
        H, s = torch.from_numpy(st.base_pose), torch.from_numpy(st.s)
        check("(a) pytorch_kinematics FK", pk.fk(H, s), T_ref, TOL_PK)
        t = best_time(lambda: pk.fk(H, s), args.reps)
        res.add(task, "pytorch_kinematics (batched, f64)", t, n, note="FK of all 69 frames")
    for key, label, k in (
        ("adam", "adam (per state)", args.adam_states),
        ("adam_batch", "adam (KinDynComputationsBatch)", args.adam_batch_states),
    ):
        if adam := peers.get(key):
            sub = st.head(k)
            H, s = torch.from_numpy(sub.base_pose), torch.from_numpy(sub.s)
            T, _ = adam.fk_jacobians(H, s, IMU_LINKS, jac=False)
            check(f"(a) {label} FK", T, T_ref[:k], TOL_F64)
            t = best_time(lambda a=adam, H=H, s=s: a.fk_jacobians(H, s, IMU_LINKS, False), 2, 0)
            res.add(task, label, t, k, note="subsample")


def task_b(args, model: KinematicModel, st: States, peers: dict, res: Results) -> None:
    task = f"(b) FK + MIXED Jacobians, 5 IMU links, {len(st)} states"
    print(task)
    n = len(st)
    T_ref = model.forward_kinematics(IMU_LINKS, st.base_pose, st.s)
    J_ref = model.jacobian(IMU_LINKS, st.base_pose, st.s)

    def pinkp():
        return (
            model.forward_kinematics(IMU_LINKS, st.base_pose, st.s),
            model.jacobian(IMU_LINKS, st.base_pose, st.s),
        )

    reps = pinkp_reps(args)
    res.add(task, "pinkp (numpy, rayon)", best_time(pinkp, reps), n, reference=True)
    # The Jacobian output is 6 x 37 doubles per link and state; see how much of the time is the
    # memory of one big output array (fresh pages each call) by calling on chunks of 512 states.
    chunk = 512
    if n > chunk:

        def chunked():
            for i in range(0, n, chunk):
                model.forward_kinematics(
                    IMU_LINKS, st.base_pose[i : i + chunk], st.s[i : i + chunk]
                )
                model.jacobian(IMU_LINKS, st.base_pose[i : i + chunk], st.s[i : i + chunk])

        res.add(task, f"  pinkp, in calls of {chunk} states", best_time(chunked, reps), n)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    J = model.jacobian(IMU_LINKS, st.base_pose, st.s)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
    res.extra.append(
        f"(b) one pinkp jacobian call on {n} states: output {J.nbytes / 2**20:.1f} MB, "
        f"{faults} minor page faults"
    )

    if pin := peers.get("pin"):
        qs = pin.configurations(st)
        for literal in (True, False):
            T, J = pin.fk_jacobians(qs[:256], literal)
            check("(b) pinocchio FK", T, T_ref[:256], TOL_F64)
            check(
                "(b) pinocchio Jacobian", pin.to_mixed(st.base_pose[:256], J), J_ref[:256], TOL_F64
            )
        t = best_time(lambda: pin.fk_jacobians(qs, literal=True), args.reps)
        res.add(task, "pinocchio (Python loop, as written)", t, n, note="fK+cJJ+uFPs+gFJ")
        t = best_time(lambda: pin.fk_jacobians(qs, literal=False), args.reps)
        res.add(task, "pinocchio (Python loop, lean)", t, n, note="cJJ+uFP+gFJ")
    if pk := peers.get("pk"):
        H, s = torch.from_numpy(st.base_pose), torch.from_numpy(st.s)
        T, J = pk.fk_jacobians(H, s)
        check("(b) pytorch_kinematics FK", T, T_ref, TOL_PK)
        check("(b) pytorch_kinematics Jacobian", J, J_ref, TOL_PK)
        t = best_time(lambda: pk.fk_jacobians(H, s), args.reps)
        res.add(task, "pytorch_kinematics (batched, f64)", t, n, note="SerialChain.jacobian_tensor")
    subsamples = (
        ("adam", "adam (per state)", args.adam_states),
        ("adam_batch", "adam (KinDynComputationsBatch)", args.adam_batch_states),
    )
    for key, label, k in subsamples:
        if adam := peers.get(key):
            H, s = torch.from_numpy(st.base_pose[:k]), torch.from_numpy(st.s[:k])
            T, J = adam.fk_jacobians(H, s, IMU_LINKS, jac=True)
            check(f"(b) {label} FK", T, T_ref[:k], TOL_F64)
            check(f"(b) {label} Jacobian", J, J_ref[:k], TOL_F64)
            t = best_time(lambda a=adam, H=H, s=s: a.fk_jacobians(H, s, IMU_LINKS, True), 2, 0)
            res.add(task, label, t, k, note="subsample")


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
    parts["torch: loss arithmetic + its autograd (measured alone)"] = best_time(torch_only, reps)
    parts["rest: autograd Function glue, slicing, clones"] = total - sum(parts.values())
    return total, parts


def task_c(args, model: KinematicModel, peers: dict, res: Results) -> None:
    prob = LossProblem.make(args, model.dofs)
    n = args.loss_batch * args.horizon
    task = f"(c) L_FK+L_DK fwd+bwd, 4 links, {args.loss_batch}x{args.horizon} states"
    print(task)
    step = pinkp_loss_step(model, prob.inputs, prob.targets, prob.scale)
    _, gs_ref, gsd_ref = step()
    t_pinkp = best_time(step, pinkp_reps(args))
    res.add(task, "pinkp (torch f64)", t_pinkp, n, reference=True)
    res.extra.append(
        f"(c) pinkp whole batch ({args.loss_batch}x{args.horizon}x{len(LOSS_LINKS)}): "
        f"{t_pinkp * 1e3:.1f} ms forward+backward (float64, best of {pinkp_reps(args)})"
    )

    inp32 = LossInputs(
        *(getattr(prob.inputs, f).float() for f in ("base_pose", "base_twist", "s", "sdot"))
    )
    tgt32 = prob.targets.to(torch.float32)
    step32 = pinkp_loss_step(model, inp32, tgt32, prob.scale)
    _, gs32, gsd32 = step32()
    rel = max(max_abs(gs32.double(), gs_ref), max_abs(gsd32.double(), gsd_ref)) / float(
        max(gs_ref.abs().max(), gsd_ref.abs().max())
    )
    assert rel < 1e-4, f"pinkp float32 gradients: relative difference {rel:.1e}"
    t = best_time(step32, pinkp_reps(args))
    res.add(task, "  pinkp (torch f32 tensors)", t, n, note=f"grads rel. diff {rel:.0e} vs f64")
    res.extra.append(f"(c) pinkp whole batch with float32 tensors: {t * 1e3:.1f} ms")

    for label, (p_inp, p_tgt) in {
        "float64": (prob.inputs, prob.targets),
        "float32": (inp32, tgt32),
    }.items():
        total, parts = pinkp_profile(model, p_inp, p_tgt, prob.scale, args.reps)
        res.extra.append(
            f"(c) pinkp {label} profile, whole batch ({n} states x {len(LOSS_LINKS)} links), "
            f"instrumented run {total * 1e3:.1f} ms:"
        )
        for k, v in parts.items():
            res.extra.append(f"      {k:<56s} {v * 1e3:8.2f} ms  {100 * v / total:5.1f} %")

    if pk := peers.get("pk"):
        k = args.pk_loss_states
        inp, tgt = prob.head(k)
        step_pk = pk.loss_step(inp, tgt, prob.scale)
        loss, gs, gsd = step_pk()
        sub_ref = pinkp_loss_step(model, inp, tgt, prob.scale)()
        check("(c) pytorch_kinematics loss", loss, sub_ref[0], TOL_PK)
        check("(c) pytorch_kinematics dL/ds", gs, gs_ref.reshape(-1, model.dofs)[:k], TOL_PK)
        check("(c) pytorch_kinematics dL/dsdot", gsd, gsd_ref.reshape(-1, model.dofs)[:k], TOL_PK)
        t = best_time(step_pk, max(1, args.reps - 1))
        res.add(task, "pytorch_kinematics (batched, f64)", t, k, note="FK all frames + serial J")
    subsamples = (
        ("adam", "adam (per state)", args.adam_loss_states),
        ("adam_batch", "adam (KinDynComputationsBatch)", args.adam_batch_states),
    )
    for key, label, k in subsamples:
        if adam := peers.get(key):
            inp, tgt = prob.head(k)
            step_adam = adam.loss_step(inp, tgt, prob.scale)
            loss, gs, gsd = step_adam()
            sub_ref = pinkp_loss_step(model, inp, tgt, prob.scale)()
            check(f"(c) {label} loss", loss, sub_ref[0], TOL_F64)
            check(f"(c) {label} dL/ds", gs, gs_ref.reshape(-1, model.dofs)[:k], TOL_F64)
            check(f"(c) {label} dL/dsdot", gsd, gsd_ref.reshape(-1, model.dofs)[:k], TOL_F64)
            t = best_time(step_adam, 1, 0)
            res.add(task, label, t, k, note="subsample")


# ------------------------------------------------------------------------------------------
# Subprocess children: peak memory of (c), and pinkp on one thread


def _child(args, *flags: str, env: dict | None = None) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), *flags, "--urdf", str(args.urdf)]
    cmd += ["--states", str(args.states), "--loss-batch", str(args.loss_batch)]
    cmd += ["--horizon", str(args.horizon), "--reps", str(args.reps), "--seed", str(args.seed)]
    cmd += ["--pk-loss-states", str(args.pk_loss_states)] + (["--quick"] if args.quick else [])
    proc = subprocess.run(
        cmd, capture_output=True, text=True, env={**os.environ, **(env or {})}, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"child {flags} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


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


def single_thread_child(args) -> dict:
    """pinkp's (a), (b), (c) times with one rayon thread and one torch thread."""
    torch.set_num_threads(1)
    model = KinematicModel.from_urdf(args.urdf, PAPER_JOINTS)
    st = States.random(np.random.default_rng(args.seed), args.states, model.dofs)
    fk = lambda: model.forward_kinematics(IMU_LINKS, st.base_pose, st.s)  # noqa: E731
    jac = lambda: model.jacobian(IMU_LINKS, st.base_pose, st.s)  # noqa: E731
    prob = LossProblem.make(args, model.dofs)
    step = pinkp_loss_step(model, prob.inputs, prob.targets, prob.scale)
    return {
        "a": best_time(fk, pinkp_reps(args)),
        "b": best_time(lambda: (fk(), jac()), pinkp_reps(args)),
        "c": best_time(step, pinkp_reps(args)),
    }


# ------------------------------------------------------------------------------------------


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--urdf", type=Path, default=DEFAULT_URDF, help="URDF file (66-DoF fixture)")
    p.add_argument("--quick", action="store_true", help="smaller batches and subsamples")
    p.add_argument("--states", type=int, help="states of (a), (b) [4096; quick 512]")
    p.add_argument("--loss-batch", type=int, help="B of (c) [256; quick 32]")
    p.add_argument("--horizon", type=int, default=60, help="K of (c) [60]")
    p.add_argument("--reps", type=int, help="timed repetitions, best kept [5; quick 3]")
    p.add_argument("--adam-states", type=int, help="adam per-state subsample of (a), (b) [16]")
    p.add_argument("--adam-loss-states", type=int, help="adam per-state subsample of (c) [32]")
    p.add_argument("--adam-batch-states", type=int, help="adam batched subsample [256]")
    p.add_argument("--pk-loss-states", type=int, help="pytorch_kinematics states of (c) [all]")
    p.add_argument(
        "--peers",
        default="pinocchio,pytorch_kinematics,adam,adam_batch",
        help="comma-separated peers to run (default: all)",
    )
    p.add_argument("--no-children", action="store_true", help="skip memory / 1-thread runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--memory-child", choices=["pinkp", "pinkp32", "pytorch_kinematics"])
    p.add_argument("--memory-cold", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--single-thread-child", action="store_true")
    args = p.parse_args(argv)
    q = args.quick
    defaults = {
        "states": 512 if q else 4096,
        "loss_batch": 32 if q else 256,
        "reps": 3 if q else 5,
        "adam_states": 4 if q else 16,
        "adam_loss_states": 4 if q else 32,
        "adam_batch_states": 64 if q else 256,
    }
    for k, v in defaults.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.pk_loss_states is None:
        args.pk_loss_states = args.loss_batch * args.horizon
    args.urdf = args.urdf.resolve()
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.memory_child:
        print(json.dumps(memory_child(args)))
        return
    if args.single_thread_child:
        print(json.dumps(single_thread_child(args)))
        return
    t_start = time.perf_counter()
    import importlib.metadata as md

    def version(dist: str) -> str:
        try:
            return md.version(dist)
        except md.PackageNotFoundError:
            return "not installed"

    versions = ", ".join(
        f"{d} {version(d)}" for d in ("pinkp", "pin", "pytorch_kinematics", "adam-robotics")
    )
    print(f"URDF: {args.urdf}")
    print(
        f"{versions}; torch {torch.__version__} ({torch.get_num_threads()} threads), "
        f"numpy {np.__version__}; {os.cpu_count()} CPUs; rayon threads: "
        f"{os.environ.get('RAYON_NUM_THREADS', 'default (= CPUs)')}"
    )
    model = KinematicModel.from_urdf(args.urdf, PAPER_JOINTS)
    print(f"model: {model}")
    watch = CpuWatch()
    time.sleep(1.0)
    others, wall = watch.others()
    print(f"other processes' CPU use before the run: {others / wall:.2f} of {os.cpu_count()} CPUs")
    watch = CpuWatch()

    res = Results()
    wanted = set(args.peers.split(","))
    factories = {
        "pin": ("pinocchio", lambda: Pinocchio(args.urdf, PAPER_JOINTS, IMU_LINKS)),
        "pk": ("pytorch_kinematics", lambda: PytorchKinematics(args.urdf, PAPER_JOINTS, IMU_LINKS)),
        "adam": ("adam", lambda: Adam(args.urdf, PAPER_JOINTS, model.root_link)),
        "adam_batch": (
            "adam_batch",
            lambda: Adam(args.urdf, PAPER_JOINTS, model.root_link, batched=True),
        ),
    }
    peers = {}
    for key, (label, factory) in factories.items():
        if label in wanted:
            peers[key] = load_peer(factory, label, res.notes)
    # pytorch_kinematics needs its serial chains for the 4 loss links in (c): same chain order
    # as IMU_LINKS minus Pelvis, so the IMU-link instance is reused with Pelvis dropped.
    loss_peers = dict(peers)
    if peers.get("pk"):
        pk_loss = PytorchKinematics(args.urdf, PAPER_JOINTS, LOSS_LINKS)
        loss_peers["pk"] = pk_loss

    st = States.random(np.random.default_rng(args.seed), args.states, model.dofs)
    task_a(args, model, st, peers, res)
    task_b(args, model, st, peers, res)
    task_c(args, model, loss_peers, res)

    if not args.no_children:
        print("subprocesses: pinkp on 1 thread; peak memory of (c)")
        one = _child(args, "--single-thread-child", env={"RAYON_NUM_THREADS": "1"})
        for key, n in (
            ("a", args.states),
            ("b", args.states),
            ("c", args.loss_batch * args.horizon),
        ):
            task = next(r.task for r in res.rows if r.task.startswith(f"({key})"))
            row = res.add(task, "  pinkp (1 rayon + 1 torch thread)", one[key], n)
            res.rows.remove(row)  # place it after the task's pinkp rows
            last = max(i for i, r in enumerate(res.rows) if r.task == task and "pinkp" in r.library)
            res.rows.insert(last + 1, row)
        libs = [("pinkp", "pinkp f64"), ("pinkp32", "pinkp f32")]
        if peers.get("pk"):
            libs.append(("pytorch_kinematics", "pytorch_kinematics f64"))
        for lib, label in libs:
            warm = _child(args, "--memory-child", lib)
            cold = _child(args, "--memory-child", lib, "--memory-cold")
            res.extra.append(
                f"(c) peak RSS growth beyond inputs, {label}, {warm['states']} states "
                f"(inputs {warm['inputs_mb']:.0f} MB): {warm['peak']:.1f} MB after a small "
                f"warm-up, {cold['peak']:.1f} MB cold (incl. one-time init) [{warm['method']}]"
            )
            if lib == "pinkp":
                res.pinkp_mem = warm["peak"]

    print()
    print(res.table())
    print()
    for line in res.extra:
        print(line)
    for line in res.notes:
        print(f"note: {line}")
    print("\nWhat each row measures:")
    for key, line in MEASURED.items():
        if peers.get(key) or key == "pinkp":
            print(textwrap.fill(line, 100, initial_indent="  ", subsequent_indent="    "))
    agreement = "; ".join(f"{k} {v:.0e}" for k, v in CHECKS.items()) or "none (no peer ran)"
    print("\nAgreement with pinkp, all asserted (max |difference|):")
    print(textwrap.fill(agreement, 100, initial_indent="  ", subsequent_indent="  "))
    print()
    print(bars(args, res))
    others, wall = watch.others()
    print(
        f"\ntotal benchmark time {time.perf_counter() - t_start:.0f} s; other processes used "
        f"{others:.1f} CPU-s of the {wall * os.cpu_count():.0f} available meanwhile"
        + (
            " -- a busy machine: rerun when it is idle"
            if others > 0.05 * wall * os.cpu_count()
            else ""
        )
    )


def bars(args, res: Results) -> str:
    """The project's performance bars, each MET / NOT MET as measured."""
    by = {(r.task[:3], r.library): r.us_per_state for r in res.rows}
    full = args.loss_batch == 256 and args.horizon == 60

    def ratio(task: str, lib: str) -> float | None:
        ref = next(r.us_per_state for r in res.rows if r.task[:3] == task and r.reference)
        return by[(task, lib)] / ref if (task, lib) in by else None

    def verdict(ok: bool, needs_full: bool = False) -> str:
        if needs_full and not full:
            return "n/a (not the 256x60 batch)"
        return "MET" if ok else "NOT MET"

    lines = ["Bars:"]
    for lib in ("pinocchio (Python loop, as written)", "pinocchio (Python loop, lean)"):
        if (r := ratio("(b)", lib)) is not None:
            lines.append(f"  (b) pinkp vs {lib}: {r:.1f}x per state (bar >= 3x): {verdict(r >= 3)}")
    if (r := ratio("(c)", "adam (per state)")) is not None:
        lines.append(
            f"  (c) pinkp vs adam per state: {r:.0f}x (bar >= 1000x): {verdict(r >= 1000)}"
        )
    ref = next(r.us_per_state for r in res.rows if r.task[:3] == "(c)" and r.reference)
    total = ref * args.loss_batch * args.horizon / 1e3
    lines.append(
        f"  (c) pinkp whole batch {total:.1f} ms (bar < 60 ms): {verdict(total < 60, True)}"
    )
    if res.pinkp_mem is not None:
        mem = res.pinkp_mem
        lines.append(
            f"  (c) pinkp peak memory beyond inputs {mem:.1f} MB (bar < 200 MB): "
            + verdict(mem < 200, True)
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
