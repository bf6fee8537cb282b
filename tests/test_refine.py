"""The run-time refinement (pinkp.runtime.refine, Rust + Clarabel) against independent solves
of the same cone program (numpy/scipy + clarabel-python, CasADi + IPOPT) and against the
properties its solution must have."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import IMU_LINKS, PAPER_JOINTS, URDF_66, random_base_pose

from pinkp.body import LOSS_LINKS
from pinkp.errors import InputError, UnknownNameError
from pinkp.kinematics import KinematicModel
from pinkp.runtime.peers import linearize, solve_clarabel_python
from pinkp.runtime.refine import RefineKind, Refiner, RefineStatus, refine_states

ANGULAR = np.tile([0.0, 0, 0, 1, 1, 1], (len(LOSS_LINKS), 1))


@pytest.fixture(scope="module")
def model():
    return KinematicModel.from_urdf(URDF_66, joints=PAPER_JOINTS)


def random_problem(model, rng, spread=0.5):
    """A prediction inside the limits, a base state and measured twists near the predicted."""
    lo, hi = model.joint_limits.T
    s = lo + (hi - lo) * rng.uniform(0.05, 0.95, model.dofs)
    sdot = rng.normal(size=model.dofs)
    bp = random_base_pose(rng)
    bt = rng.normal(size=6)
    predicted = model.link_twist(LOSS_LINKS, bp, bt, s, sdot)
    measured = predicted + spread * rng.normal(size=predicted.shape)
    return bp, bt, s, sdot, measured


@pytest.mark.parametrize("full", [False, True])
def test_matches_clarabel_python(model, full):
    rng = np.random.default_rng(3)
    mask = np.ones((4, 6)) if full else ANGULAR
    eps = [0.01, 0.02, 0.01, 0.05]
    refiner = Refiner(model, LOSS_LINKS, eps, tolerance=1e-10)
    compared = 0
    for _ in range(8):
        # Linear components: smaller errors, as motion capture would give.
        bp, bt, s, sdot, measured = random_problem(model, rng, spread=0.1 if full else 0.5)
        rs, rv, status = refiner.refine(bp, bt, s, sdot, measured, mask)
        x, peer = solve_clarabel_python(
            linearize(model, LOSS_LINKS, bp, bt, s, sdot), eps, measured, mask, tolerance=1e-9
        )
        assert status.kind is RefineKind.SOLVED
        # "AlmostSolved" means Clarabel's reduced tolerances (5e-5): not a reference. Two
        # interior-point solves of the same program agree to a few 1e-7..1e-6 (measured: the
        # Rust solve's own step from tolerance 1e-10 to 1e-12 is up to 1.7e-6).
        if peer == "Solved":
            np.testing.assert_allclose(np.r_[rs - s, rv - sdot], x, atol=5e-6)
            compared += 1
    assert compared >= 3


def test_predictions_on_their_limits_match_clarabel_python(model):
    """Predictions with joints on their limits (a limit-projected network's), angular
    components only: the refiner leaves out the positions no angular velocity depends on
    (the last joint of each chain), which the full program keeps; the same optimum, and limits
    active at it."""
    rng = np.random.default_rng(9)
    lo, hi = model.joint_limits.T
    eps = [0.01] * 4
    refiner = Refiner(model, LOSS_LINKS, eps)
    active = 0
    for _ in range(8):
        bp, bt, s, sdot, measured = random_problem(model, rng, spread=0.3)
        on = rng.uniform(size=model.dofs)
        s = np.where(on < 0.25, lo, np.where(on < 0.5, hi, s))
        measured = model.link_twist(LOSS_LINKS, bp, bt, s, sdot) + 0.3 * rng.normal(size=(4, 6))
        rs, rv, status = refiner.refine(bp, bt, s, sdot, measured, ANGULAR)
        assert status.kind is RefineKind.SOLVED and refiner.iterations > 0
        lin = linearize(model, LOSS_LINKS, bp, bt, s, sdot)
        x, _ = solve_clarabel_python(lin, eps, measured, ANGULAR, tolerance=1e-10)
        np.testing.assert_allclose(np.r_[rs - s, rv - sdot], x, atol=5e-6)
        active += int(((rs - lo < 1e-7) & (x[: model.dofs] + s - lo < 1e-7)).sum())
    assert active >= 8


def test_solution_satisfies_the_cones_and_limits(model):
    rng = np.random.default_rng(4)
    eps = 0.01
    refiner = Refiner(model, LOSS_LINKS, eps)
    lo, hi = model.joint_limits.T
    for _ in range(5):
        bp, bt, s, sdot, measured = random_problem(model, rng, spread=2.0)
        rs, rv, status = refiner.refine(bp, bt, s, sdot, measured, ANGULAR)
        assert status.kind is RefineKind.SOLVED
        lin = linearize(model, LOSS_LINKS, bp, bt, s, sdot)
        linear = lin.g + lin.A @ np.r_[rs - s, rv - sdot]
        residual = (ANGULAR * (linear - measured)) ** 2
        assert (residual.sum(-1) <= eps * (1 + 1e-5) + 1e-9).all()
        # The measurement is far (2 rad/s per axis): the cone is active, not slack.
        assert residual.sum(-1).max() > 0.5 * eps
        assert (rs >= lo - 1e-9).all() and (rs <= hi + 1e-9).all()


def test_relinearizing_makes_the_true_twist_feasible(model):
    """With re-linearisations the nonlinear twist of the refined state meets the cone (to
    the solver's tolerance), not only its linearisation at the prediction (angular
    components, 1 rad/s off per axis: a large correction)."""
    rng = np.random.default_rng(5)
    eps = 0.01
    mask = ANGULAR
    once, thrice = (
        Refiner(model, LOSS_LINKS, eps),
        Refiner(model, LOSS_LINKS, eps, relinearizations=3),
    )
    bp, bt, s, sdot, measured = random_problem(model, rng, spread=1.0)
    errors = []
    for refiner in (once, thrice):
        rs, rv, status = refiner.refine(bp, bt, s, sdot, measured, mask)
        assert status.kind is RefineKind.SOLVED
        true = model.link_twist(LOSS_LINKS, bp, bt, rs, rv)
        errors.append((mask * (true - measured) ** 2).sum(-1).max())
    assert errors[1] <= eps * (1 + 1e-3)
    assert errors[1] < errors[0]


def test_loose_tolerance_returns_the_prediction(model):
    rng = np.random.default_rng(6)
    refiner = Refiner(model, LOSS_LINKS, 1e6)
    bp, bt, s, sdot, measured = random_problem(model, rng)
    rs, rv, status = refiner.refine(bp, bt, s, sdot, measured, ANGULAR)
    assert status.kind is RefineKind.SOLVED
    np.testing.assert_allclose(rs, s, atol=1e-7)
    np.testing.assert_allclose(rv, sdot, atol=1e-7)


ARM = """<robot name="arm">
  <link name="base"/><link name="upper"/><link name="lower"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit lower="{lo}" upper="{hi}" effort="1" velocity="1"/></joint>
  <joint name="j2" type="fixed"><parent link="upper"/><child link="lower"/>
    <origin xyz="1 0 0"/></joint>
</robot>"""


@pytest.mark.parametrize(
    "lo, hi, expected",
    [
        (-0.5, 0.5, RefineStatus(RefineKind.FALLBACK, "PrimalInfeasible")),
        (-2.0, 2.0, RefineStatus(RefineKind.SOLVED)),
        # The upper limit is the nearer one, the lower one is what stops the correction.
        (-0.5, 0.1, RefineStatus(RefineKind.FALLBACK, "PrimalInfeasible")),
        (-2.0, 0.1, RefineStatus(RefineKind.SOLVED)),
    ],
)
def test_joint_limits_against_a_far_measurement(lo, hi, expected):
    """`lower` sits 1 m out on a joint about z at s = 0 turning at 1 rad/s: its velocity is
    (0, 1, 0). Measuring (1, 0, 0) needs the joint turned by -1 rad (linearised: v_x = -Δs),
    out of reach above -0.5 rad, within reach above -2, whichever limit is the nearer."""
    model = KinematicModel.from_urdf_string(ARM.format(lo=lo, hi=hi))
    refiner = Refiner(model, ["lower"], 0.01)
    mask = np.array([[1.0, 0, 0, 0, 0, 0]])
    measured = np.array([[1.0, 0, 0, 0, 0, 0]])
    s, sdot = np.zeros(1), np.ones(1)
    rs, rv, status = refiner.refine(np.eye(4), np.zeros(6), s, sdot, measured, mask)
    assert status == expected
    assert str(status) == (
        "solved" if expected.kind is RefineKind.SOLVED else "fallback: PrimalInfeasible"
    )
    if expected.kind is RefineKind.SOLVED:
        assert rs[0] == pytest.approx(-0.9, abs=1e-3)  # |−Δs − 1|² = ε at the optimum
    else:
        assert rs[0] == 0.0 and rv[0] == 1.0


def test_batch_equals_one_by_one(model):
    rng = np.random.default_rng(7)
    problems = [random_problem(model, rng) for _ in range(40)]
    bp, bt, s, sdot, measured = (np.stack(a) for a in zip(*problems, strict=True))
    mask = np.broadcast_to(ANGULAR, measured.shape)
    bs, bv, statuses = refine_states(model, LOSS_LINKS, 0.01, bp, bt, s, sdot, measured, mask)
    refiner = Refiner(model, LOSS_LINKS, 0.01)
    for i in range(len(problems)):
        rs, rv, status = refiner.refine(bp[i], bt[i], s[i], sdot[i], measured[i], mask[i])
        assert status == statuses[i] == RefineStatus(RefineKind.SOLVED)
        np.testing.assert_allclose(bs[i], rs, atol=1e-12)
        np.testing.assert_allclose(bv[i], rv, atol=1e-12)


def test_bad_inputs(model):
    rng = np.random.default_rng(8)
    bp, bt, s, sdot, measured = random_problem(model, rng)
    refiner = Refiner(model, LOSS_LINKS, 0.01)
    with pytest.raises(InputError, match="s"):
        refiner.refine(bp, bt, s[:-1], sdot, measured, ANGULAR)
    with pytest.raises(InputError, match="non-finite"):
        refiner.refine(bp, bt, s, sdot * np.nan, measured, ANGULAR)
    with pytest.raises(InputError, match="mask"):
        refiner.refine(bp, bt, s, sdot, measured, -ANGULAR)
    with pytest.raises(InputError, match="base_pose"):
        refiner.refine(bp * 2, bt, s, sdot, measured, ANGULAR)
    with pytest.raises(InputError, match="epsilon"):
        Refiner(model, LOSS_LINKS, -1.0)
    with pytest.raises(InputError, match="relinearizations"):
        Refiner(model, LOSS_LINKS, 0.01, relinearizations=4)
    with pytest.raises(UnknownNameError):
        Refiner(model, ["NoSuchLink"], 0.01)
    with pytest.raises(InputError):
        refine_states(
            model, LOSS_LINKS, 0.01, bp[None], bt[None], s[None], sdot[None], measured[:2], ANGULAR
        )
    # A valid call after the errors gives what a fresh refiner gives.
    fresh = Refiner(model, LOSS_LINKS, 0.01)
    a = refiner.refine(bp, bt, s, sdot, measured, ANGULAR)
    b = fresh.refine(bp, bt, s, sdot, measured, ANGULAR)
    np.testing.assert_array_equal(a[0], b[0])
    assert IMU_LINKS[0] == model.root_link


@pytest.mark.parametrize("full", [False, True])
def test_measured_rotations_match_clarabel_python(model, full):
    """Link rotations measured off the predicted ones (up to 15 deg per axis) beside the
    twists: the same step as clarabel-python's solve of the program with rotation cones whose
    residuals come from scipy and Jacobians from central differences of the forward
    kinematics (pinkp.runtime.peers.rotation_terms), to 1e-6."""
    from pinkp.rotations import exp_so3
    from pinkp.runtime.peers import rotation_terms

    rng = np.random.default_rng(21)
    mask = np.ones((4, 6)) if full else ANGULAR
    eps, eps_rot = [0.01, 0.02, 0.01, 0.05], [0.002, 0.003, 0.002, 0.004]
    # At the default tolerance (1e-10) the two solves differ by up to 1.5e-6 (their gaps'
    # square roots); at 1e-12 by at most 8.5e-7 over these problems.
    refiner = Refiner(model, LOSS_LINKS, eps, rotation_epsilon=eps_rot, tolerance=1e-12)
    compared, moved = 0, 0
    for _ in range(8):
        bp, bt, s, sdot, measured = random_problem(model, rng, spread=0.1 if full else 0.5)
        rot = model.forward_kinematics(LOSS_LINKS, bp, s)[:, :3, :3]
        turn = exp_so3(rng.uniform(-0.25, 0.25, size=(4, 3)))
        measured_rot = turn @ rot
        rs, rv, status = refiner.refine(
            bp, bt, s, sdot, measured, mask, link_rotation=measured_rot, rotation_mask=np.ones(4)
        )
        assert status.kind is RefineKind.SOLVED
        lin = linearize(model, LOSS_LINKS, bp, bt, s, sdot)
        terms = rotation_terms(model, LOSS_LINKS, bp, s, measured_rot)
        x, peer = solve_clarabel_python(
            lin, eps, measured, mask, tolerance=1e-10, rotation=terms, rotation_epsilon=eps_rot
        )
        if peer == "Solved":
            np.testing.assert_allclose(np.r_[rs - s, rv - sdot], x, atol=1e-6)
            compared += 1
        # The rotation cones are active: the positions moved.
        moved += np.abs(rs - s).max() > 0.01
    assert compared >= 3 and moved == 8


def test_rotation_inputs_are_checked(model):
    rng = np.random.default_rng(22)
    refiner = Refiner(model, LOSS_LINKS, 0.01)
    bp, bt, s, sdot, measured = random_problem(model, rng)
    rot = model.forward_kinematics(LOSS_LINKS, bp, s)[:, :3, :3]
    with pytest.raises(InputError, match="go together"):
        refiner.refine(bp, bt, s, sdot, measured, ANGULAR, link_rotation=rot)
    with pytest.raises(InputError, match="orthonormal"):
        refiner.refine(
            bp, bt, s, sdot, measured, ANGULAR, link_rotation=2 * rot, rotation_mask=np.ones(4)
        )
    with pytest.raises(InputError, match="rotation_mask"):
        refiner.refine(
            bp, bt, s, sdot, measured, ANGULAR, link_rotation=rot, rotation_mask=np.ones(3)
        )


def test_context_joints_match_clarabel_python_on_the_whole_model():
    """A refinement model with context joints (pinkp.kinematics.refinement_model's
    context_links): the caller's joints refined, with the context joints started at their
    prior at rest, are the first n of clarabel-python's solve of the whole model's program
    from there, rotations measured too; and the context joints are the spine, shoulder
    girdles and the elbows' and knees' third axes, never a joint that moves no refined link."""
    from pinkp.kinematics import context_prior, refinement_model
    from pinkp.rotations import exp_so3
    from pinkp.runtime.peers import rotation_terms

    held = {"jT9T8_roty": 0.1, "jLeftC7Shoulder_rotx": -0.05, "jRightWrist_rotz": 0.3}
    model = refinement_model(URDF_66, PAPER_JOINTS, held, LOSS_LINKS)
    n = len(PAPER_JOINTS)
    context = model.joint_names[n:]
    assert {"jL5S1_rotx", "jT9T8_roty", "jLeftC7Shoulder_rotx", "jRightElbow_rotx"} <= set(context)
    assert "jLeftKnee_rotx" in context and len(context) == 19
    # The neck (the shoulder girdles hang from T8), the wrists and feet move no refined link.
    assert not {"jT1C7_roty", "jRightWrist_rotz", "jC1Head_rotx", "jLeftBallFoot_rotx"} & set(
        context
    )
    prior = context_prior(model, PAPER_JOINTS, held)
    assert prior[context.index("jT9T8_roty")] == 0.1
    rng = np.random.default_rng(23)
    eps, eps_rot = [0.01, 0.02, 0.01, 0.05], [0.002, 0.003, 0.002, 0.004]
    refiner = Refiner(
        model, LOSS_LINKS, eps, rotation_epsilon=eps_rot, tolerance=1e-12, context_prior=prior
    )
    compared = 0
    for _ in range(6):
        bp, bt, s_all, sdot_all, measured = random_problem(model, rng)
        s_all[n:], sdot_all[n:] = prior, 0.0
        s, sdot = s_all[:n].copy(), sdot_all[:n].copy()
        rot = model.forward_kinematics(LOSS_LINKS, bp, s_all)[:, :3, :3]
        measured_rot = exp_so3(rng.uniform(-0.25, 0.25, size=(4, 3))) @ rot
        rs, rv, status = refiner.refine(
            bp, bt, s, sdot, measured, ANGULAR, link_rotation=measured_rot,
            rotation_mask=np.ones(4),
        )  # fmt: skip
        assert status.kind is RefineKind.SOLVED and rs.shape == (n,)
        lin = linearize(model, LOSS_LINKS, bp, bt, s_all, sdot_all)
        terms = rotation_terms(model, LOSS_LINKS, bp, s_all, measured_rot)
        # Both at 1e-12: at the peer's 1e-10 the 50-joint program's solves differ by 1.3e-6.
        x, peer = solve_clarabel_python(
            lin, eps, measured, ANGULAR, tolerance=1e-12, rotation=terms,
            rotation_epsilon=eps_rot,
        )  # fmt: skip
        if peer == "Solved":
            dofs = model.dofs
            np.testing.assert_allclose(np.r_[rs - s, rv - sdot], np.r_[x[:n], x[dofs:dofs + n]],
                                       atol=1e-6)  # fmt: skip
            assert np.abs(x[n:dofs]).max() > 1e-3  # the context joints moved
            compared += 1
    assert compared >= 3
    with pytest.raises(InputError, match="s"):
        refiner.refine(bp, bt, s_all, sdot_all, measured, ANGULAR)
    with pytest.raises(InputError, match="first joints"):
        context_prior(model, PAPER_JOINTS[1:], held)
