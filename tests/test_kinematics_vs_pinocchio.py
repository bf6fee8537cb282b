"""pinkp's FK, MIXED Jacobians, twists and classical accelerations against pinocchio (the
independent truth), on the real fixtures and on random trees, to 1e-9."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import PAPER_JOINTS, URDF_48, URDF_66, PinocchioMirror, random_base_pose, random_urdf

from pinkp.kinematics import KinematicModel

TOL = 1e-9


def _cases():
    text66 = URDF_66.read_text()
    yield "66dof-paper31", text66, PAPER_JOINTS
    yield "48dof-all", URDF_48[0].read_text(), None
    for seed in range(6):
        rng = np.random.default_rng(seed)
        text = random_urdf(rng, n_links=int(rng.integers(6, 20)))
        names = [f"j{i}" for i in range(1, 40) if f'name="j{i}" type="fixed"' not in text]
        names = [n for n in names if f'name="{n}"' in text]
        chosen = list(rng.permutation(names)[: max(1, len(names) - 2)])
        yield f"random{seed}", text, chosen


CASES = list(_cases())


@pytest.mark.parametrize("name,text,joints", CASES, ids=[c[0] for c in CASES])
def test_agrees_with_pinocchio(name, text, joints):
    model = KinematicModel.from_urdf_string(text, joints)
    mirror = PinocchioMirror(text, list(model.joint_names))
    pm, pd = mirror.model, mirror.data
    links = list(model.link_names)
    rng = np.random.default_rng(42)
    n, count = model.dofs, 4
    H = random_base_pose(rng, (count,))
    s = rng.uniform(-1.5, 1.5, (count, n))
    sdot, sddot = rng.normal(size=(count, n)), rng.normal(size=(count, n))
    vb, ab = rng.normal(size=(count, 6)), rng.normal(size=(count, 6))

    T = model.forward_kinematics(links, H, s)
    J = model.jacobian(links, H, s)
    V = model.link_twist(links, H, vb, s, sdot)
    A = model.classical_acceleration(links, H, vb, ab, s, sdot, sddot)
    for b in range(count):
        q, v = mirror.configuration(H[b], s[b], vb[b], sdot[b])
        R = H[b, :3, :3]
        # Pinocchio's free-flyer acceleration is the derivative of its local base velocity.
        a = np.zeros(pm.nv)
        w_local = R.T @ vb[b, 3:]
        a[:3] = R.T @ ab[b, :3] - np.cross(w_local, v[:3])
        a[3:6] = R.T @ ab[b, 3:]
        for j, joint in enumerate(mirror.joints):
            a[joint.idx_v] = sddot[b, j]
        pin.forwardKinematics(pm, pd, q, v, a)
        pin.updateFramePlacements(pm, pd)
        pin.computeJointJacobians(pm, pd, q)
        for i, link in enumerate(links):
            fid = pm.getFrameId(link)
            np.testing.assert_allclose(T[b, i], pd.oMf[fid].homogeneous, atol=TOL)
            Jp = pin.getFrameJacobian(pm, pd, fid, pin.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(J[b, i], mirror.to_pinkp_columns(Jp, R), atol=TOL)
            vp = pin.getFrameVelocity(pm, pd, fid, pin.LOCAL_WORLD_ALIGNED).vector
            np.testing.assert_allclose(V[b, i], vp, atol=TOL)
            ap = pin.getFrameClassicalAcceleration(pm, pd, fid, pin.LOCAL_WORLD_ALIGNED).vector
            np.testing.assert_allclose(A[b, i], ap, atol=TOL)


def test_twist_is_jacobian_times_velocity():
    model = KinematicModel.from_urdf(URDF_66, PAPER_JOINTS)
    rng = np.random.default_rng(1)
    H, s = random_base_pose(rng, (3,)), rng.normal(size=(3, model.dofs))
    vb, sdot = rng.normal(size=(3, 6)), rng.normal(size=(3, model.dofs))
    J = model.jacobian(model.link_names, H, s)
    nu = np.concatenate([vb, sdot], axis=-1)
    np.testing.assert_allclose(
        model.link_twist(model.link_names, H, vb, s, sdot),
        np.einsum("blij,bj->bli", J, nu),
        atol=1e-12,
    )


def test_sensor_frames_compose_link_and_origin():
    model = KinematicModel.from_urdf(URDF_66)
    rng = np.random.default_rng(2)
    H, s = random_base_pose(rng), rng.normal(size=model.dofs)
    for sensor in model.sensors[::5]:
        T_link, T_sensor = model.forward_kinematics([sensor.link, sensor.name], H, s)
        np.testing.assert_allclose(T_sensor, T_link @ sensor.pose, atol=1e-12)


def test_batch_shapes_broadcast_and_float32():
    model = KinematicModel.from_urdf(URDF_66, PAPER_JOINTS)
    rng = np.random.default_rng(3)
    s = rng.normal(size=(2, 3, model.dofs))
    H = random_base_pose(rng)
    T = model.forward_kinematics(["LeftLowerLeg", "Head"], H, s)
    assert T.shape == (2, 3, 2, 4, 4) and T.dtype == np.float64
    single = model.forward_kinematics("LeftLowerLeg", H, s[1, 2])
    np.testing.assert_allclose(single[0], T[1, 2, 0], atol=1e-15)
    T32 = model.forward_kinematics(
        ["LeftLowerLeg", "Head"], H.astype(np.float32), s.astype(np.float32)
    )
    np.testing.assert_allclose(T32, T, atol=1e-5)
    assert model.jacobian(["Head"], H, s).shape == (2, 3, 1, 6, 6 + model.dofs)
    dp, dR = model.pose_derivatives(["Head"], H, s)
    assert dp.shape == (2, 3, 1, 3, model.dofs) and dR.shape == (2, 3, 1, 3, 3, model.dofs)


def test_selection_order_is_the_callers():
    model = KinematicModel.from_urdf(URDF_66, PAPER_JOINTS)
    reordered = KinematicModel.from_urdf(URDF_66, PAPER_JOINTS[::-1])
    assert model.joint_names == tuple(PAPER_JOINTS)
    rng = np.random.default_rng(4)
    H, s = random_base_pose(rng), rng.normal(size=model.dofs)
    np.testing.assert_allclose(
        model.forward_kinematics(model.link_names, H, s),
        reordered.forward_kinematics(model.link_names, H, s[::-1]),
        atol=1e-14,
    )
    J, Jr = model.jacobian("LeftToe", H, s), reordered.jacobian("LeftToe", H, s[::-1])
    np.testing.assert_allclose(J[..., 6:], Jr[..., 6:][..., ::-1], atol=1e-14)
