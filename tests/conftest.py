"""Shared test helpers: fixture paths, the recordings folder, random rigid transforms, random
URDF trees, and the mapping between pinkp's and pinocchio's configuration and velocity
conventions.

Test data: what its licence lets the project carry is under ``tests/fixtures`` (the paper's
subject URDFs and the GAMES-105 clips, BSD-3-Clause, each with its LICENSE and source). The
recordings it may not carry (Bandai Namco Research Motion Dataset 1, CC BY-NC 4.0; the Xsens
MVNX samples, GPL-3.0 / LGPL-2.1; CMU, no resale) are read from the folder named by
``PINKP_TEST_RECORDINGS`` (docs/data.md, "Test data"): without it the tests that need them are
skipped, with a reason naming the variable; with it set to a folder that lacks a file, they
fail."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from pinkp import body

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures"
URDF_66 = FIXTURES / "urdf" / "humanSubject01_66dof.urdf"
URDF_48 = [
    FIXTURES / "urdf" / "humanSubject03_48dof.urdf",
    FIXTURES / "urdf" / "humanSubject08_48dof.urdf",
]
GAMES105 = FIXTURES / "mocap" / "games105"

#: The environment variable naming the folder of the recordings the project may not carry.
RECORDINGS_VARIABLE = "PINKP_TEST_RECORDINGS"
_recordings = os.environ.get(RECORDINGS_VARIABLE)
#: That folder (``bandai1/``, ``mvnx/``, ``cmu/``), or None when the variable is not set.
RECORDINGS: Path | None = Path(_recordings).resolve() if _recordings else None
if RECORDINGS is not None and not RECORDINGS.is_dir():
    raise RuntimeError(f"{RECORDINGS_VARIABLE}={_recordings} is not a folder")
RECORDINGS_REASON = (
    f"needs the recordings the project may not redistribute (Bandai Namco Research Motion "
    f"Dataset 1, Xsens MVNX samples, CMU): set {RECORDINGS_VARIABLE} to their folder "
    "(docs/data.md, 'Test data')"
)
#: Marks a test that reads :func:`recorded` files.
needs_recordings = pytest.mark.skipif(RECORDINGS is None, reason=RECORDINGS_REASON)


def recorded(relative: str) -> Path:
    """The file or folder ``relative`` in the recordings folder (a path that does not exist
    when :data:`RECORDINGS` is unset: mark the test :data:`needs_recordings`)."""
    return (RECORDINGS or Path(f"<{RECORDINGS_VARIABLE} not set>")) / relative


def recordings(folder: str, pattern: str = "*.bvh", every: int = 1) -> list:
    """``pytest.param`` of every ``every``-th file matching ``pattern`` in the recordings'
    ``folder``, named by file; one skipped parameter when the recordings are not there."""
    if RECORDINGS is None:
        return [pytest.param(None, id=f"{folder}-unavailable", marks=needs_recordings)]
    paths = sorted((RECORDINGS / folder).glob(pattern))[::every]
    if not paths:
        raise RuntimeError(f"{RECORDINGS / folder} has no {pattern} files")
    return [pytest.param(p, id=p.name) for p in paths]


PAPER_JOINTS = list(body.PAPER_JOINTS)
IMU_LINKS = list(body.IMU_LINKS)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def random_base_pose(rng: np.random.Generator, batch: tuple[int, ...] = ()) -> np.ndarray:
    out = np.zeros((*batch, 4, 4))
    for idx in np.ndindex(*batch):
        out[idx][:3, :3] = random_rotation(rng)
        out[idx][:3, 3] = rng.normal(size=3)
        out[idx][3, 3] = 1.0
    return out


def _axis(rng: np.random.Generator) -> np.ndarray:
    if rng.random() < 0.4:
        return np.eye(3)[rng.integers(3)] * rng.choice([-1.0, 1.0])
    return rng.normal(size=3)


def random_urdf(rng: np.random.Generator, n_links: int = 14) -> str:
    """A random tree of revolute, continuous, prismatic and fixed joints with arbitrary axes
    and origins."""
    links = [f"L{i}" for i in range(n_links)]
    parts = ['<robot name="random">']
    parts += [
        f'<link name="{name}"><inertial><mass value="1"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        for name in links
    ]
    for i in range(1, n_links):
        kind = rng.choice(["revolute", "continuous", "prismatic", "fixed"], p=[0.4, 0.2, 0.2, 0.2])
        parent = links[rng.integers(i)]
        xyz = " ".join(f"{v:.6f}" for v in rng.normal(scale=0.3, size=3))
        rpy = " ".join(f"{v:.6f}" for v in rng.uniform(-np.pi, np.pi, size=3))
        axis = " ".join(f"{v:.6f}" for v in _axis(rng))
        limit = '<limit lower="-3" upper="3" effort="1" velocity="1"/>'
        parts.append(
            f'<joint name="j{i}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{links[i]}"/><origin xyz="{xyz}" rpy="{rpy}"/>'
            f'<axis xyz="{axis}"/>{limit if kind != "continuous" else ""}</joint>'
        )
    parts.append("</robot>")
    return "\n".join(parts)


class PinocchioMirror:
    """A pinocchio model of the same URDF, with pinkp's joint selection (others locked at 0),
    and the conversions from pinkp's state (H_B, s, world base twist) to pinocchio's (q, v)."""

    def __init__(self, urdf_text: str, joint_names: list[str]):
        import pinocchio as pin

        self.pin = pin
        full = pin.buildModelFromXML(urdf_text, pin.JointModelFreeFlyer())
        keep = set(joint_names)
        lock = [
            full.getJointId(name)
            for name in full.names[2:]  # 0 = universe, 1 = the free flyer
            if name not in keep
        ]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        self.data = self.model.createData()
        self.joints = [self.model.joints[self.model.getJointId(n)] for n in joint_names]

    def configuration(self, base_pose, s, base_twist=None, sdot=None):
        pin, m = self.pin, self.model
        R, p = base_pose[:3, :3], base_pose[:3, 3]
        q = pin.neutral(m)
        q[:3], q[3:7] = p, pin.Quaternion(R).coeffs()
        v = np.zeros(m.nv)
        if base_twist is not None:
            v[:3], v[3:6] = R.T @ base_twist[:3], R.T @ base_twist[3:]
        for j, joint in enumerate(self.joints):
            if joint.nq == 2:  # continuous joints are (cos, sin) in pinocchio
                q[joint.idx_q : joint.idx_q + 2] = np.cos(s[j]), np.sin(s[j])
            else:
                q[joint.idx_q] = s[j]
            if sdot is not None:
                v[joint.idx_v] = sdot[j]
        return q, v

    def to_pinkp_columns(self, J_pin: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian (in its local base velocity) as a
        pinkp MIXED Jacobian (world base twist, pinkp joint order)."""
        out = np.zeros((6, 6 + len(self.joints)))
        out[:, :3], out[:, 3:6] = J_pin[:, :3] @ R.T, J_pin[:, 3:6] @ R.T
        for j, joint in enumerate(self.joints):
            out[:, 6 + j] = J_pin[:, joint.idx_v]
        return out


@pytest.fixture(scope="session")
def urdf_66_text() -> str:
    return URDF_66.read_text()


@pytest.fixture(scope="session")
def clean_dataset(tmp_path_factory):
    """A small noise-free synthetic dataset: 1 training subject x 7 tasks x 45 s, plus one
    validation and one test subject x 12 s per task."""
    from pinkp.synth.generate import generate

    return generate(
        tmp_path_factory.mktemp("clean") / "ds",
        train_subjects=1,
        minutes_per_task=0.75,
        seed=3,
        noise=None,
        val_subjects=1,
        test_subjects=1,
        eval_minutes_per_task=0.2,
        progress=False,
    )


def tiny_checkpoint(path: Path) -> Path:
    """A checkpoint of a small PINKP (hidden 32, trunk 64) normalised with the shipped sample's
    statistics, its weights untrained (seeded): for tests of the paths from inputs to
    predictions, where what matters is that two paths give the network the same inputs."""
    import json

    import torch

    from pinkp.checkpoint import FORMAT, save_checkpoint
    from pinkp.config import Config
    from pinkp.nets import build_network
    from pinkp.normalization import Normalization
    from pinkp.resources import sample_dataset

    config = Config.load("quick")
    config.model.hidden, config.model.trunk = 32, 64
    stats = json.loads((sample_dataset() / "normalization.json").read_text())
    normalization = Normalization.from_statistics(stats, PAPER_JOINTS, IMU_LINKS)
    torch.manual_seed(0)
    net = build_network(config, PAPER_JOINTS, normalization, len(IMU_LINKS))
    save_checkpoint(path, {
        "format": FORMAT, "config": config.as_dict(), "joints": list(PAPER_JOINTS),
        "imu_links": list(IMU_LINKS), "links": [], "weights": net.state_dict(),
        "normalization": normalization.as_dict(), "urdf_sha256": {}, "datasets": [],
    })  # fmt: skip
    return path


def fit_one_batch(trainer, steps: int, size: int = 32) -> tuple[float, float]:
    """The total loss of ``trainer`` on its first ``size`` training windows before and after
    ``steps`` more optimiser steps on them: a network that can learn drives it down."""
    import torch

    batch = trainer.train_set[torch.arange(size)]
    first = trainer.step(batch)["total"]
    for _ in range(steps):
        last = trainer.step(batch)["total"]
    return first, last
