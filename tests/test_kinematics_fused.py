"""The one-pass, in-place path: ``KinematicModel.forward_kinematics_and_jacobian`` and the
``out=`` arrays of ``forward_kinematics`` / ``jacobian`` give the numbers of the allocating
calls and of pinocchio (the independent truth), and refuse unfit ``out`` arrays with
:class:`~pinkp.errors.InputError`."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import IMU_LINKS, PAPER_JOINTS, URDF_66, PinocchioMirror, random_base_pose

from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel

TOL = 1e-9
STATES = 150  # several blocks of the Rust batch driver


@pytest.fixture(scope="module")
def model() -> KinematicModel:
    return KinematicModel.from_urdf(URDF_66, PAPER_JOINTS)


@pytest.fixture(scope="module")
def states(model):
    rng = np.random.default_rng(11)
    return random_base_pose(rng, (STATES,)), rng.uniform(-1.5, 1.5, (STATES, model.dofs))


def test_fused_and_out_equal_the_separate_calls(model, states):
    H, s = states
    T, J = model.forward_kinematics(IMU_LINKS, H, s), model.jacobian(IMU_LINKS, H, s)
    assert T.shape == (STATES, 5, 4, 4) and J.shape == (STATES, 5, 6, 6 + model.dofs)

    Tf, Jf = model.forward_kinematics_and_jacobian(IMU_LINKS, H, s)
    np.testing.assert_array_equal(Tf, T)
    np.testing.assert_array_equal(Jf, J)

    out = (np.full_like(T, np.nan), np.full_like(J, np.nan))  # every number must be written
    got = model.forward_kinematics_and_jacobian(IMU_LINKS, H, s, out=out)
    assert got[0] is out[0] and got[1] is out[1]
    np.testing.assert_array_equal(out[0], T)
    np.testing.assert_array_equal(out[1], J)

    T_out, J_out = np.full_like(T, np.nan), np.full_like(J, np.nan)
    assert model.forward_kinematics(IMU_LINKS, H, s, out=T_out) is T_out
    assert model.jacobian(IMU_LINKS, H, s, out=J_out) is J_out
    np.testing.assert_array_equal(T_out, T)
    np.testing.assert_array_equal(J_out, J)

    only_J = model.forward_kinematics_and_jacobian(IMU_LINKS, H, s, out=(None, J_out))[1]
    assert only_J is J_out


def test_fused_agrees_with_pinocchio(model, states):
    H, s = states
    T, J = model.forward_kinematics_and_jacobian(IMU_LINKS, H, s)
    mirror = PinocchioMirror(URDF_66.read_text(), list(model.joint_names))
    pm, pd = mirror.model, mirror.data
    frames = [pm.getFrameId(link) for link in IMU_LINKS]
    for b in range(0, STATES, 37):
        q, _ = mirror.configuration(H[b], s[b])
        pin.computeJointJacobians(pm, pd, q)
        for i, fid in enumerate(frames):
            np.testing.assert_allclose(
                T[b, i], pin.updateFramePlacement(pm, pd, fid).homogeneous, atol=TOL
            )
            Jp = pin.getFrameJacobian(pm, pd, fid, pin.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(J[b, i], mirror.to_pinkp_columns(Jp, H[b, :3, :3]), atol=TOL)


def test_unbatched_and_broadcast_shapes(model, states):
    H, s = states
    T, J = model.forward_kinematics_and_jacobian("Head", H[0], s[0])
    assert T.shape == (1, 4, 4) and J.shape == (1, 6, 6 + model.dofs)
    out = np.empty((2, 3, 1, 4, 4))
    model.forward_kinematics("Head", H[0], s[:6].reshape(2, 3, -1), out=out)
    np.testing.assert_array_equal(out[1, 2, 0], model.forward_kinematics("Head", H[0], s[5])[0])


def _read_only(shape: tuple[int, ...]) -> np.ndarray:
    a = np.empty(shape)
    a.flags.writeable = False
    return a


# Each makes something unfit as ``out`` for a result of ``shape``.
BAD_OUTS = {
    "list": lambda shape: np.empty(shape).tolist(),
    "float32": lambda shape: np.empty(shape, np.float32),
    "int64": lambda shape: np.empty(shape, np.int64),
    "big-endian": lambda shape: np.empty(shape, ">f8"),
    "shape": lambda shape: np.empty((*shape[:-1], shape[-1] - 1)),
    "no batch dim": lambda shape: np.empty(shape[1:]),
    "strided": lambda shape: np.empty((*shape[:-1], 2 * shape[-1]))[..., ::2],
    "fortran": lambda shape: np.asfortranarray(np.empty(shape)),
    "read-only": _read_only,
}


@pytest.mark.parametrize("case", list(BAD_OUTS))
def test_unfit_out_is_an_input_error(model, states, case):
    H, s = states
    bad = BAD_OUTS[case]((STATES, 5, 6, 6 + model.dofs))
    with pytest.raises(InputError, match="out jacobians"):
        model.jacobian(IMU_LINKS, H, s, out=bad)
    with pytest.raises(InputError, match="out jacobians"):
        model.forward_kinematics_and_jacobian(IMU_LINKS, H, s, out=(None, bad))


def test_out_sharing_memory_is_an_input_error(model, states):
    H, s = states
    poses, jacobians = STATES * 5 * 16, STATES * 5 * 6 * (6 + model.dofs)
    buffer = np.empty(2 * poses + jacobians)
    T = buffer[:poses].reshape(STATES, 5, 4, 4)
    J = buffer[poses // 2 : poses // 2 + jacobians].reshape(STATES, 5, 6, -1)  # overlaps T
    with pytest.raises(InputError, match="out jacobians shares memory"):
        model.forward_kinematics_and_jacobian(IMU_LINKS, H, s, out=(T, J))
    base = H.copy()
    with pytest.raises(InputError, match="shares memory"):
        model.forward_kinematics("Head", base, s, out=base[:, None])
    # Disjoint parts of one buffer are fine.
    T2 = buffer[-poses:].reshape(STATES, 5, 4, 4)
    model.forward_kinematics(IMU_LINKS, H, s, out=T)
    model.forward_kinematics(IMU_LINKS, H, s, out=T2)
    np.testing.assert_array_equal(T, T2)


@pytest.mark.parametrize("out", [np.empty(3), (None,), [None, None]], ids=str)
def test_out_must_be_a_pair(model, states, out):
    H, s = states
    with pytest.raises(InputError, match="pair"):
        model.forward_kinematics_and_jacobian(IMU_LINKS, H, s, out=out)


def test_bad_states_with_out_are_input_errors(model, states):
    H, s = states
    s = s.copy()
    s[120, 4] = np.nan
    out = (np.empty((STATES, 5, 4, 4)), np.empty((STATES, 5, 6, 6 + model.dofs)))
    with pytest.raises(InputError, match="state 120"):
        model.forward_kinematics_and_jacobian(IMU_LINKS, H, s, out=out)
    with pytest.raises(InputError):
        model.forward_kinematics_and_jacobian(IMU_LINKS, H[:, :3], s, out=out)
