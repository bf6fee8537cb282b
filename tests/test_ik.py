"""KinematicModel.inverse_kinematics on the project's 66-DoF human: targets made by forward
kinematics of a known state are solved back to it (paper joints and all joints, from a nearby
start and along trajectories), limits hold, residuals match an independent recomputation,
shapes batch, and bad input raises the documented errors. Also KinematicModel.joint_limits."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import PAPER_JOINTS, ROOT, random_base_pose, random_urdf
from scipy.spatial.transform import Rotation

import pinkp
from pinkp.kinematics import IkResult, KinematicModel

HUMAN = ROOT / "urdf" / "human_66dof.urdf"
TOL = 1e-6


@pytest.fixture(scope="module", params=["paper31", "all"])
def model(request) -> KinematicModel:
    return KinematicModel.from_urdf(HUMAN, PAPER_JOINTS if request.param == "paper31" else None)


@pytest.fixture(scope="module")
def human() -> KinematicModel:
    return KinematicModel.from_urdf(HUMAN)


def _inside(model: KinematicModel, rng: np.random.Generator, batch=(), scale=1.0) -> np.ndarray:
    """Joint positions strictly inside the limits (and within ±scale)."""
    lo, hi = (
        np.maximum(model.joint_limits[:, 0], -scale),
        np.minimum(model.joint_limits[:, 1], scale),
    )
    return lo + (hi - lo) * rng.uniform(0.1, 0.9, size=(*batch, model.dofs))


def _nearby_base(rng: np.random.Generator, base: np.ndarray, scale: float) -> np.ndarray:
    out = base.copy()
    turn = Rotation.from_rotvec(rng.uniform(-scale, scale, size=(*base.shape[:-2], 3)))
    out[..., :3, :3] = turn.as_matrix().reshape(*base.shape[:-2], 3, 3) @ base[..., :3, :3]
    out[..., :3, 3] += rng.uniform(-scale, scale, size=(*base.shape[:-2], 3))
    return out


def _targets(model, frames, base, s):
    T = model.forward_kinematics(frames, base, s)
    return T[..., :3, 3], T[..., :3, :3]


def test_joint_limits_are_the_urdfs_in_the_models_order(human):
    root = ET.parse(HUMAN).getroot()
    limits = {
        j.get("name"): (float(j.find("limit").get("lower")), float(j.find("limit").get("upper")))
        for j in root.iter("joint")
        if j.get("type") == "revolute"
    }
    for model in (human, KinematicModel.from_urdf(HUMAN, PAPER_JOINTS[::-1])):
        assert model.joint_limits.shape == (model.dofs, 2)
        assert model.joint_limits.dtype == np.float64
        np.testing.assert_array_equal(
            model.joint_limits, [limits[name] for name in model.joint_names]
        )
    text = random_urdf(np.random.default_rng(5), n_links=16)
    tree = KinematicModel.from_urdf_string(text)
    kinds = {j.get("name"): j.get("type") for j in ET.fromstring(text).iter("joint")}
    for name, (lo, hi) in zip(tree.joint_names, tree.joint_limits, strict=True):
        want = (-np.inf, np.inf) if kinds[name] == "continuous" else (-3.0, 3.0)
        assert (lo, hi) == want, name


@pytest.mark.parametrize("solve_base", [True, False])
def test_recovers_a_state_from_a_nearby_start(model, solve_base):
    rng = np.random.default_rng(1)
    links = list(model.link_names)
    base, s = random_base_pose(rng), _inside(model, rng)
    p, R = _targets(model, links, base, s)
    start = np.clip(s + rng.uniform(-0.1, 0.1, size=s.shape), *model.joint_limits.T)
    kwargs = (
        {"initial_base_pose": _nearby_base(rng, base, 0.1)}
        if solve_base
        else {"base_pose": base[None]}
    )
    r = model.inverse_kinematics(links, p[None], R[None], initial_s=start, **kwargs)
    assert np.abs(r.s[0] - s).max() < TOL
    assert np.abs(r.base_pose[0] - base).max() < TOL
    assert r.converged.all()


def test_tracks_smooth_trajectories_in_a_batch(human):
    rng = np.random.default_rng(2)
    n, steps = human.dofs, 10
    t = np.arange(steps)[:, None] / 60.0
    centre = _inside(human, rng, (2, 1), scale=0.5)
    lo, hi = human.joint_limits.T
    amplitude = 0.9 * np.minimum(0.2, np.minimum(centre - lo, hi - centre))
    freq, phase = rng.uniform(0.3, 1.5, (2, 1, n)), rng.uniform(0, 6, (2, 1, n))
    s = centre + amplitude * np.sin(2 * np.pi * freq * t + phase)
    base = np.tile(random_base_pose(rng, (2, 1)), (1, steps, 1, 1))
    base[..., 0, 3] += 1.2 * t[..., 0]  # walking forward at 1.2 m/s
    frames = [*human.link_names, *(x.name for x in human.sensors)]
    p, R = _targets(human, frames, base, s)
    start = np.clip(s[:, 0] + rng.uniform(-0.05, 0.05, (2, n)), *human.joint_limits.T)
    r = human.inverse_kinematics(
        frames,
        positions=p,
        orientations=R,
        initial_s=start,
        initial_base_pose=_nearby_base(rng, base[:, 0], 0.05),
        regularization=1e-9,  # the default's lag (about μ/σ² of the motion) is ~1e-5 rad
    )
    assert r.s.shape == (2, steps, n) and r.base_pose.shape == (2, steps, 4, 4)
    assert np.abs(r.s - s).max() < TOL
    assert np.abs(r.base_pose - base).max() < TOL
    assert r.converged.all()


def test_residuals_are_the_unweighted_errors_of_the_solution(human):
    rng = np.random.default_rng(3)
    frames = ["Pelvis", "T8", "Head", "LeftForeArm", "RightLowerLeg_accelerometer", "LeftFoot"]
    steps, n_frames = 4, len(frames)
    s = _inside(human, rng, scale=0.4) + rng.uniform(-0.02, 0.02, (steps, human.dofs))
    s = np.clip(s, *human.joint_limits.T)
    base = random_base_pose(rng)
    p, R = _targets(human, frames, base, s)
    p = p + rng.normal(scale=0.01, size=p.shape)
    R = (
        Rotation.from_rotvec(rng.normal(scale=0.05, size=(steps * n_frames, 3)))
        .as_matrix()
        .reshape(R.shape)
        @ R
    )
    wp = rng.uniform(0.5, 2.0, size=(steps, n_frames))
    wo = np.ones((steps, n_frames))
    wp[1, 2], wo[2, 3] = 0.0, 0.0  # missing targets
    p[1, 2], R[2, 3] = np.nan, np.nan
    r = human.inverse_kinematics(frames, p, R, position_weights=wp, orientation_weights=wo)
    T = human.forward_kinematics(frames, r.base_pose, r.s)
    want_p = np.linalg.norm(p - T[..., :3, 3], axis=-1)
    finite = np.isfinite(R).all(axis=(-1, -2))
    E = R[finite] @ np.swapaxes(T[..., :3, :3][finite], -1, -2)
    want_o = np.full((steps, n_frames), np.nan)
    want_o[finite] = Rotation.from_matrix(E).magnitude()
    np.testing.assert_allclose(r.position_residual, want_p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.orientation_residual, want_o, rtol=0, atol=1e-9)
    assert np.isnan(r.position_residual[1, 2]) and np.isnan(r.orientation_residual[2, 3])
    assert (r.position_residual[np.isfinite(want_p)] > 0).all()  # inconsistent targets
    assert r.converged.all()


def test_joint_limits_hold_for_targets_out_of_reach(human):
    rng = np.random.default_rng(4)
    frames = list(human.link_names)
    s = _inside(human, rng, scale=0.3)
    j = human.joint_names.index("jRightKnee_roty")
    hi = human.joint_limits[j, 1]
    s[j] = hi + 0.5  # bent further than the knee can
    p, R = _targets(human, frames, np.eye(4), s)
    r = human.inverse_kinematics(frames, p[None], R[None], base_pose=np.eye(4)[None])
    lim = human.joint_limits
    assert ((r.s >= lim[:, 0]) & (r.s <= lim[:, 1])).all()
    assert r.s[0, j] == hi
    lower_leg = frames.index("RightLowerLeg")
    assert r.orientation_residual[0, lower_leg] > 0.1
    assert r.converged.all()


def test_shapes_broadcast_and_unbatched_calls_work(human):
    rng = np.random.default_rng(5)
    frames = ["Pelvis", "LeftHand", "RightFoot"]
    n, steps, L = human.dofs, 3, len(frames)
    s = _inside(human, rng, (2, 3, steps), scale=0.2)
    p, R = _targets(human, frames, np.eye(4), s)
    r = human.inverse_kinematics(frames, positions=p, orientations=R)
    assert isinstance(r, IkResult)
    assert r.s.shape == (2, 3, steps, n)
    assert r.base_pose.shape == (2, 3, steps, 4, 4)
    assert r.position_residual.shape == r.orientation_residual.shape == (2, 3, steps, L)
    assert r.iterations.shape == r.converged.shape == (2, 3, steps)
    assert r.iterations.dtype == np.int64 and r.converged.dtype == np.bool_

    one = human.inverse_kinematics(frames, positions=p[1, 2], position_weights=[1.0, 0.5, 2.0])
    assert one.s.shape == (steps, n) and one.iterations.shape == (steps,)
    assert np.isnan(one.orientation_residual).all()
    # Weights (T, 1) broadcast over frames; a known base (T, 4, 4) broadcasts over sequences.
    base = np.tile(np.eye(4), (steps, 1, 1))
    known = human.inverse_kinematics(
        frames, orientations=R[0], orientation_weights=np.ones((steps, 1)), base_pose=base
    )
    assert known.s.shape == (3, steps, n)
    np.testing.assert_array_equal(known.base_pose, np.broadcast_to(base, (3, steps, 4, 4)))
    # float32 targets are accepted.
    human.inverse_kinematics(frames, positions=p[0, 0].astype(np.float32))


def test_bad_inputs_raise_the_documented_errors(human):
    frames = ["Pelvis", "LeftHand"]
    p, R = _targets(human, frames, np.eye(4), np.zeros(human.dofs))
    p, R = p[None], R[None]
    ik = human.inverse_kinematics
    with pytest.raises(pinkp.UnknownNameError, match="Nose"):
        ik(["Pelvis", "Nose"], p, R)
    cases = {
        "positions, orientations or both": dict(),
        "positions must have shape": dict(positions=p[..., :2]),
        "time axis": dict(positions=p[0]),
        "does not broadcast": dict(positions=p, position_weights=[1.0, 1.0, 1.0]),
        "sequence 0, step 0, frame 'LeftHand'": dict(positions=p, position_weights=[1.0, -1.0]),
        "give it weight 0": dict(positions=np.where(p == p[0, 1, 0], np.nan, p)),
        "not a rotation": dict(orientations=2.0 * R),
        "reflection": dict(orientations=-R),
        "rigid": dict(positions=p, base_pose=np.ones((1, 4, 4))),
        "initial_s": dict(positions=p, initial_s=np.zeros(human.dofs + 1)),
        "not solved": dict(positions=p, base_pose=np.eye(4)[None], initial_base_pose=np.eye(4)),
        "real numeric": dict(positions=p.astype(str)),
        "regularization": dict(positions=p, regularization=-1.0),
        "max_iterations": dict(positions=p, max_iterations=2.5),
        "tolerance must be a number": dict(positions=p, tolerance="small"),
    }
    for message, kwargs in cases.items():
        with pytest.raises(pinkp.InputError, match=message):
            ik(frames, **kwargs)
    # A NaN target is fine where its weight is 0.
    missing = p.copy()
    missing[0, 1] = np.nan
    r = ik(frames, positions=missing, position_weights=[1.0, 0.0])
    assert np.isnan(r.position_residual[0, 1]) and r.position_residual[0, 0] < TOL
