"""Link-space metrics of pinkp.evaluate (pRMSE, oRMSE, vRMSE_lin, vRMSE_ang) against independent
truths: the ground truth as prediction, a single joint perturbed by a known angle or velocity
(closed forms and FK / DK of a separately built full-joint model), and the JSON of evaluate()."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from conftest import IMU_LINKS, PAPER_JOINTS

from pinkp.dataset.windows import WindowDataset
from pinkp.evaluate import (
    BUFFERS,
    LINK_METRICS,
    STEPS,
    evaluate,
    format_table,
    link_metrics,
    step_indices,
)
from pinkp.kinematics import KinematicModel
from pinkp.nets import PINKP
from pinkp.resources import sample_dataset

LOCOMOTION, WHOLE_BODY = "forward_walking_normal", "forward_walking_waving_arms"
#: SI value (m, rad, m/s, rad/s) of a metric reported in the units of LINK_METRICS.
TO_SI = {"pRMSE": 1.0, "oRMSE": math.radians(1), "vRMSE_lin": 1.0, "vRMSE_ang": math.radians(1)}


@pytest.fixture(scope="module")
def dataset():
    """The sample's test subject: one locomotion and one whole-body task, 18 windows each."""
    ds = WindowDataset(sample_dataset(), "test", PAPER_JOINTS, IMU_LINKS, stride=10)
    assert set(ds.tasks) == {LOCOMOTION, WHOLE_BODY} and ds.locomotion_tasks == (LOCOMOTION,)
    assert len(ds.subjects) == 1
    return ds


@pytest.fixture(scope="module")
def truth(dataset):
    return dataset[torch.arange(len(dataset))]


@pytest.fixture(scope="module")
def future(dataset, truth):
    """The true joint states at STEPS, ``(windows, steps, n)``."""
    keep = step_indices(dataset.horizon)
    return truth["s"][:, keep].double(), truth["sdot"][:, keep].double()


def _full_model_state(dataset, truth, s, sdot):
    """An independent route to the link poses and twists: the subject's URDF with all of its
    joints (not the dataset's loss model), the state assembled by joint name from the
    predicted joints and the recorded context joints (every other joint 0)."""
    model = KinematicModel.from_urdf(dataset.subject_urdfs[0])
    keep = step_indices(dataset.horizon)
    q = np.zeros((*s.shape[:2], model.dofs))
    qd = np.zeros_like(q)
    for names, values, rates in (
        (dataset.joints, s.numpy(), sdot.numpy()),
        (
            dataset.context_joints,
            truth["s_context"][:, keep].numpy(),
            truth["sdot_context"][:, keep].numpy(),
        ),
    ):
        for i, name in enumerate(names):
            j = model.joint_names.index(name)
            q[..., j], qd[..., j] = values[..., i], rates[..., i]
    return model, q, qd, truth["base_pose"][:, keep].numpy(), truth["base_twist"][:, keep].numpy()


def _rows(dataset, truth, task):
    return (truth["task"] == dataset.tasks.index(task)).numpy()


def test_truth_as_prediction_has_no_link_error(dataset, truth, future):
    """The dataset stores the link poses and twists of its own joint states: the ground truth
    as prediction gives zero error (to the float32 storage of the joints, ~1e-6 in SI)."""
    result = link_metrics(dataset, *future)
    assert set(result) == {LOCOMOTION, WHOLE_BODY}
    for task, metrics in result.items():
        assert set(metrics) == set(LINK_METRICS)
        for name, values in metrics.items():
            assert set(values) == {str(t) for t in STEPS}
            for value in values.values():
                assert 0 <= value * TO_SI[name] < 1e-6, (task, name, value)


def _one_leg_changed(dataset, truth, result, angle, norm):
    """Checks a change of the left lower leg alone, on the locomotion task (2 links) and the
    whole-body task (4 links): ``angle = (metric, a)``, the same angle ``a`` (rad or rad/s)
    on every window, is RMS ``a/√links`` in degrees; ``norm = (metric, values)`` per window
    and step (SI) is RMS over the task's windows and links. Yields (metrics, step key)
    for further checks."""
    (angle_metric, a), (norm_metric, values) = angle, norm
    for task, n_links in ((LOCOMOTION, 2), (WHOLE_BODY, 4)):
        rows = _rows(dataset, truth, task)
        metrics = result[task]
        for i, step in enumerate(STEPS):
            key = str(step)
            expected = math.degrees(a) / math.sqrt(n_links)
            assert metrics[angle_metric][key] == pytest.approx(expected, rel=1e-5)
            expected = math.sqrt(np.square(values[rows, i]).sum() / (rows.sum() * n_links))
            assert metrics[norm_metric][key] == pytest.approx(expected, rel=1e-5)
            yield metrics, key


def test_joint_angle_perturbation(dataset, truth, future):
    """jLeftHip_roty off by δ: the left lower leg (below it) turns by exactly |δ| and nothing
    else moves, so oRMSE = |δ|/√2 over the 2 links of the locomotion task and |δ|/2 over the
    4 of the whole-body task; pRMSE from FK of a separately built full-joint model."""
    delta = 0.1
    s, sdot = future
    s_pred = s.clone()
    s_pred[..., dataset.joints.index("jLeftHip_roty")] += delta
    result = link_metrics(dataset, s_pred, sdot)
    model, q, _, base_pose, _ = _full_model_state(dataset, truth, s, sdot)
    _, q_pred, _, _, _ = _full_model_state(dataset, truth, s_pred, sdot)
    moved = np.linalg.norm(
        model.forward_kinematics("LeftLowerLeg", base_pose, q_pred)[..., 0, :3, 3]
        - model.forward_kinematics("LeftLowerLeg", base_pose, q)[..., 0, :3, 3],
        axis=-1,
    )  # (windows, steps), metres
    assert moved.min() > 0.03  # the knee sits ~0.4 m below the hip: a real displacement
    for metrics, key in _one_leg_changed(
        dataset, truth, result, ("oRMSE", delta), ("pRMSE", moved)
    ):
        # the leg's twist changes with its pose, but only through this one joint
        assert metrics["vRMSE_lin"][key] > 0 and metrics["vRMSE_ang"][key] > 0


def test_joint_velocity_perturbation(dataset, truth, future):
    """jLeftHip_roty's velocity off by ω: the left lower leg's angular velocity changes by
    ω times the joint's unit axis, so vRMSE_ang = |ω|/√2 (locomotion) and |ω|/2 (whole body);
    vRMSE_lin from DK of a separately built full-joint model; the poses stay exact."""
    omega = 0.5
    s, sdot = future
    sdot_pred = sdot.clone()
    sdot_pred[..., dataset.joints.index("jLeftHip_roty")] += omega
    result = link_metrics(dataset, s, sdot_pred)
    model, q, qd, base_pose, base_twist = _full_model_state(dataset, truth, s, sdot)
    _, _, qd_pred, _, _ = _full_model_state(dataset, truth, s, sdot_pred)
    change = (
        model.link_twist("LeftLowerLeg", base_pose, base_twist, q, qd_pred)
        - model.link_twist("LeftLowerLeg", base_pose, base_twist, q, qd)
    )[..., 0, :]  # (windows, steps, 6)
    np.testing.assert_allclose(np.linalg.norm(change[..., 3:], axis=-1), omega, rtol=1e-12)
    linear = np.linalg.norm(change[..., :3], axis=-1)
    assert linear.min() > 0.03  # ω × (knee - hip axis): the knee swings
    for metrics, key in _one_leg_changed(
        dataset, truth, result, ("vRMSE_ang", omega), ("vRMSE_lin", linear)
    ):
        assert metrics["pRMSE"][key] * TO_SI["pRMSE"] < 1e-6
        assert metrics["oRMSE"][key] * TO_SI["oRMSE"] < 1e-6


def test_evaluate_json_has_link_metrics_for_every_method(dataset):
    """evaluate() gives the four link metrics at every step beside pMAE/vMAE, for the network
    (under its ``name``, open and closed loop) and the baselines; the table shows them."""
    torch.manual_seed(0)
    net = PINKP(PAPER_JOINTS, dataset.normalization, hidden=32, trunk=64).eval()
    result = evaluate(net, dataset, torch.device("cpu"), BUFFERS, name="net")
    loops = {f"net_{mode}" for mode in BUFFERS[1:]}
    methods = {"net", *loops, *(f"{m}_own_hold" for m in loops), "hold", "constant_velocity"}
    assert set(result["tasks"]) == {LOCOMOTION, WHOLE_BODY}
    for task in result["tasks"].values():
        assert set(task) == methods
        for metrics in task.values():
            per_step = {"pMAE", "vMAE", *LINK_METRICS}
            assert set(metrics) == per_step | {"worst_window_pMAE", "nonfinite_windows"}
            for key in per_step:
                assert set(metrics[key]) == {str(t) for t in STEPS}
                assert all(math.isfinite(v) and v >= 0 for v in metrics[key].values())
            assert metrics["worst_window_pMAE"] >= max(metrics["pMAE"].values())
            assert metrics["nonfinite_windows"] == 0
    json.loads(json.dumps(result))  # plain JSON
    # hold at t = 1 is close to the truth in joint space, and so in link space
    hold = result["tasks"][LOCOMOTION]["hold"]
    assert hold["pRMSE"]["1"] < hold["pRMSE"]["30"]
    table = format_table(result)
    for label in ("pMAE@30", "pRMSE@1", "oRMSE@60", "vLin@30", "vAng@60", "net_refined"):
        assert label in table
    assert max(map(len, table.splitlines()[:-1])) <= 120
