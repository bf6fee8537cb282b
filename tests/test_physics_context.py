"""Physics losses on people whose non-predicted joints move (the spine, the neck, the C7
shoulders, elbow and knee rotx, as in real recordings): the context joints come from the
ground truth, so L_FK and L_DK vanish at the true predicted joints; holding them at 0 (the old
loss) does not; the gradient w.r.t. the predicted joints agrees with finite differences."""

from __future__ import annotations

import bisect
import hashlib
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

from pinkp.body import FPS, PAPER_JOINTS
from pinkp.dataset.windows import WindowDataset, compute_statistics, schema
from pinkp.errors import InputError, UnknownNameError
from pinkp.humanmodel import human_urdf
from pinkp.kinematics import KinematicModel
from pinkp.losses import PhysicsLoss
from pinkp.synth.generate import clap_azimuth, synthesize_motion
from pinkp.synth.motion import GaitStyle
from pinkp.synth.sequence import sequence_columns

M, K = 10, 20
TASKS = ("forward_walking_normal", "forward_walking_waving_arms")
#: The non-predicted joints set in motion (spine, neck, shoulder girdle, elbow and knee rotx).
MOVED = (
    "jL5S1_rotx", "jL5S1_rotz", "jL4L3_rotx", "jL4L3_roty", "jL4L3_rotz", "jL1T12_rotx",
    "jL1T12_roty", "jL1T12_rotz", "jT9T8_roty", "jT1C7_rotx", "jT1C7_roty", "jC1Head_rotz",
    "jRightC7Shoulder_rotx", "jLeftC7Shoulder_rotz", "jRightElbow_rotx", "jLeftElbow_rotx",
    "jRightKnee_rotx", "jLeftKnee_rotx",
)  # fmt: skip
NECK = ("jT1C7_rotx", "jT1C7_roty", "jC1Head_rotz")


def moving_context_dataset(folder: Path, moved=MOVED, seconds: float = 2.0) -> Path:
    """One subject, one sequence per task of :data:`TASKS`: the synthesiser's motion with every
    non-predicted joint at 0 except ``moved``, on smooth sinusoids, and every column (IMUs,
    links) computed from it by the synthesiser's own column code."""
    text = human_urdf(1.8, 78.0, dofs=66, name="pinkp_moving")
    (folder / "urdf").mkdir(parents=True)
    (folder / "urdf" / "P1.urdf").write_text(text)
    model = KinematicModel.from_urdf_string(text)
    index = {name: i for i, name in enumerate(model.joint_names)}
    sequences = []
    for j, task in enumerate(TASKS):
        rng = np.random.default_rng([11, j])
        motion = synthesize_motion(model, task, GaitStyle(), seconds / 60, rng, clap_azimuth(model))
        s, sdot, sddot = motion.s.copy(), motion.sdot.copy(), motion.sddot.copy()
        others = [i for name, i in index.items() if name not in PAPER_JOINTS]
        for x in (s, sdot, sddot):
            x[:, others] = 0.0
        for k, name in enumerate(moved):
            a, w, phase = 0.08 + 0.01 * k, 2.0 + 0.3 * k, 0.7 * k + j
            s[:, index[name]] = a * np.sin(w * motion.t + phase)
            sdot[:, index[name]] = a * w * np.cos(w * motion.t + phase)
            sddot[:, index[name]] = -a * w**2 * np.sin(w * motion.t + phase)
        columns = sequence_columns(model, motion.t, s, sdot, sddot, motion.base, rng, None)
        name = f"P1_{task}.parquet"
        metadata = {
            "pinkp.schema_version": schema.SCHEMA_VERSION,
            "task": task,
            "subject": "P1",
            "fps": str(FPS),
            "urdf_sha256": hashlib.sha256(text.encode()).hexdigest(),
            "generator": "tests/test_physics_context.py",
        }
        schema.write_sequence(folder / name, columns, metadata)
        sequences.append(
            {"file": name, "subject": "P1", "task": task, "split": "train", "frames": len(s)}
        )
    subject = {"name": "P1", "urdf": "urdf/P1.urdf", "split": "train"}
    schema.write_manifest(
        folder, {"tasks": list(TASKS), "subjects": [subject], "sequences": sequences}
    )
    compute_statistics(folder)
    return folder


@pytest.fixture(scope="module")
def moving(tmp_path_factory) -> Path:
    return moving_context_dataset(tmp_path_factory.mktemp("moving") / "ds")


@pytest.fixture(scope="module")
def still(tmp_path_factory) -> Path:
    """A person whose non-predicted joints are all 0."""
    return moving_context_dataset(tmp_path_factory.mktemp("still") / "ds", moved=())


def truth(dataset: WindowDataset, windows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The float64 ground truth of the predicted joints over the horizons of ``windows``, read
    from the parquet files. With stride 1, windows are numbered sequence after sequence (in
    folder, then manifest order), and window i of a sequence ends at its frame i + M - 1."""
    s, sdot, first, count = [], [], [], 0
    for folder in dataset.folders:
        for record in schema.sequences(schema.read_manifest(folder), dataset.split):
            if record["task"] in dataset.tasks:
                frame = pl.read_parquet(folder / record["file"])
                s.append(schema.read_block(frame, schema.joint_columns(dataset.joints, "s")))
                sdot.append(schema.read_block(frame, schema.joint_columns(dataset.joints, "sdot")))
                first.append(count)
                count += len(frame) - M - K + 2
    assert count == len(dataset)
    out_s, out_sdot = [], []
    for i in windows.tolist():
        k = bisect.bisect_right(first, i) - 1
        m = i - first[k] + M - 1
        out_s.append(s[k][m : m + K])
        out_sdot.append(sdot[k][m : m + K])
    return torch.tensor(np.stack(out_s)), torch.tensor(np.stack(out_sdot))


def held_at_zero(dataset: WindowDataset) -> PhysicsLoss:
    """The old loss: each subject's model with the predicted joints only."""
    models = {
        i: KinematicModel.from_urdf(u, dataset.joints) for i, u in enumerate(dataset.subject_urdfs)
    }
    return PhysicsLoss(models, dataset.links, dataset.tasks, dataset.joints)


def test_context_joints_are_the_moving_ancestors_of_the_loss_links(moving, still):
    ds = WindowDataset(moving, window=M, horizon=K)
    moved = set(MOVED) - set(NECK)  # the neck moves no loss link
    assert set(ds.context_joints) == moved and not set(ds.context_joints) & set(PAPER_JOINTS)
    assert ds.loss_joints[0][: len(PAPER_JOINTS)] == PAPER_JOINTS
    full = KinematicModel.from_urdf(ds.subject_urdfs[0])
    assert ds.loss_joints[0][len(PAPER_JOINTS) :] == tuple(
        j for j in full.joint_names if j in moved
    )
    w = ds[torch.arange(3)]
    assert w["s_context"].shape == (3, K, len(moved)) and w["s_context"].dtype == torch.float64
    frame = pl.read_parquet(moving / f"P1_{TASKS[0]}.parquet")
    column = ds.context_joints.index("jLeftKnee_rotx")
    np.testing.assert_array_equal(
        w["s_context"][1, :, column].numpy(), frame["s/jLeftKnee_rotx"].to_numpy()[M : M + K]
    )
    with pytest.raises(InputError, match="predicted joints followed by context joints"):
        PhysicsLoss({0: full}, ds.links, ds.tasks, ds.joints, ds.context_joints)
    # Context joints that never move are left out: the loss model holds them at 0.
    calm = WindowDataset(still, window=M, horizon=K)
    assert calm.context_joints == () and calm.loss_joints == (PAPER_JOINTS,)


def test_losses_vanish_at_the_ground_truth_and_would_not_with_context_held_at_zero(moving):
    ds = WindowDataset(moving, window=M, horizon=K, stride=1)
    windows = torch.arange(0, len(ds), 7)
    batch = ds[windows]
    assert set(batch["task"].tolist()) == {0, 1}  # locomotion and whole-body windows
    s, sdot = truth(ds, windows)
    l_fk, l_dk = PhysicsLoss.for_dataset(ds)(batch, s, sdot)
    assert float(l_fk) < 1e-12 and float(l_dk) < 1e-12
    old_fk, old_dk = held_at_zero(ds)(batch, s, sdot)
    assert float(old_fk) > 1e-3 and float(old_dk) > 1e-3


def test_mixed_subjects_and_the_gradient_against_finite_differences(moving, still):
    """Two folders: a moving person (31 + 15 loss-model joints) and a synthetic one (31),
    in one batch: zero at the truth, and a gradient that matches central differences."""
    ds = WindowDataset([moving, still], window=M, horizon=K, stride=1)
    n = len(PAPER_JOINTS)
    assert sorted(len(j) for j in ds.loss_joints) == [n, n + len(set(MOVED) - set(NECK))]
    windows = torch.arange(0, len(ds), max(1, len(ds) // 16))
    batch = ds[windows]
    assert set(batch["subject"].tolist()) == {0, 1}
    loss = PhysicsLoss.for_dataset(ds)
    s_true, sdot_true = truth(ds, windows)
    l_fk, l_dk = loss(batch, s_true, sdot_true)
    assert float(l_fk) < 1e-12 and float(l_dk) < 1e-12
    assert float(held_at_zero(ds)(batch, s_true, sdot_true)[0]) > 1e-4

    gen = torch.Generator().manual_seed(0)
    s = (
        s_true + 0.05 * torch.randn(s_true.shape, generator=gen, dtype=s_true.dtype)
    ).requires_grad_()
    sdot = (
        sdot_true + 0.3 * torch.randn(s_true.shape, generator=gen, dtype=s_true.dtype)
    ).requires_grad_()

    def total(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        l_fk, l_dk = loss(batch, a, b)
        return l_fk + 0.5 * l_dk

    g_s, g_sdot = torch.autograd.grad(total(s, sdot), (s, sdot))
    h = 1e-6
    with torch.no_grad():
        for grad, on_s in ((g_s, True), (g_sdot, False)):
            for flat in torch.randint(0, grad.numel(), (10,), generator=gen).tolist():
                step = torch.zeros(grad.numel(), dtype=grad.dtype)
                step[flat] = h
                step = step.view_as(grad)
                plus = total(s + step, sdot) if on_s else total(s, sdot + step)
                minus = total(s - step, sdot) if on_s else total(s, sdot - step)
                fd = float(plus - minus) / (2 * h)
                assert float(grad.view(-1)[flat]) == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_a_refinement_model_holds_the_other_joints_at_their_posture():
    """KinematicModel.from_urdf(held=...) / refinement_model: the joints left out sit at their
    held positions, so link poses equal the full model's with those joints there (and the
    selected ones anywhere); names the URDF lacks are dropped, a selected or unknown held joint
    is refused."""
    from pinkp.kinematics import refinement_model
    from pinkp.resources import default_urdf

    urdf = default_urdf()
    full = KinematicModel.from_urdf(urdf)
    rng = np.random.default_rng(7)
    others = [j for j in full.joint_names if j not in PAPER_JOINTS]
    held = {j: float(rng.uniform(-0.3, 0.3)) for j in others}
    model = refinement_model(urdf, PAPER_JOINTS, {**held, "jNoSuchJoint": 1.0})
    s = rng.uniform(-0.3, 0.3, size=(5, len(PAPER_JOINTS)))
    q = np.zeros((5, full.dofs))
    index = {j: i for i, j in enumerate(full.joint_names)}
    q[:, [index[j] for j in PAPER_JOINTS]] = s
    for j, value in held.items():
        q[:, index[j]] = value
    links = ["LeftForeArm", "RightForeArm", "LeftLowerLeg", "Head"]
    np.testing.assert_allclose(
        model.forward_kinematics(links, np.eye(4), s),
        full.forward_kinematics(links, np.eye(4), q),
        atol=1e-12,
    )
    zero = KinematicModel.from_urdf(urdf, joints=PAPER_JOINTS)
    moved = np.abs(
        zero.forward_kinematics(links, np.eye(4), s) - model.forward_kinematics(links, np.eye(4), s)
    ).max()
    assert moved > 0.01
    with pytest.raises(InputError, match="held joint"):
        KinematicModel.from_urdf(urdf, joints=PAPER_JOINTS, held={PAPER_JOINTS[0]: 0.1})
    with pytest.raises(UnknownNameError, match="jNoSuchJoint"):
        KinematicModel.from_urdf(urdf, joints=PAPER_JOINTS, held={"jNoSuchJoint": 0.1})
