"""link_poses / link_twists as torch autograd ops: values match the numpy model, float64
gradcheck passes, any leading batch dims, float32, broadcasting, CUDA through host memory."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import PAPER_JOINTS, URDF_66, random_base_pose

from pinkp.kinematics import KinematicModel, link_poses, link_twists

LINKS = ["LeftForeArm", "RightLowerLeg", "LeftToe"]


@pytest.fixture(scope="module")
def model() -> KinematicModel:
    return KinematicModel.from_urdf(URDF_66, PAPER_JOINTS)


def _state(model, batch, dtype=torch.float64, seed=0):
    rng = np.random.default_rng(seed)
    n = model.dofs
    H = torch.tensor(random_base_pose(rng, batch), dtype=dtype)
    vb = torch.tensor(rng.normal(size=(*batch, 6)), dtype=dtype)
    s = torch.tensor(rng.uniform(-1, 1, (*batch, n)), dtype=dtype, requires_grad=True)
    sdot = torch.tensor(rng.normal(size=(*batch, n)), dtype=dtype, requires_grad=True)
    return H, vb, s, sdot


def test_values_match_numpy(model):
    H, vb, s, sdot = _state(model, (2, 3))
    p, R = link_poses(model, LINKS, H, s)
    T = model.forward_kinematics(LINKS, H.numpy(), s.detach().numpy())
    assert p.shape == (2, 3, 3, 3) and R.shape == (2, 3, 3, 3, 3)
    np.testing.assert_allclose(p.detach().numpy(), T[..., :3, 3], atol=1e-15)
    np.testing.assert_allclose(R.detach().numpy(), T[..., :3, :3], atol=1e-15)
    v = link_twists(model, LINKS, H, vb, s, sdot)
    ref = model.link_twist(LINKS, H.numpy(), vb.numpy(), s.detach().numpy(), sdot.detach().numpy())
    np.testing.assert_allclose(v.detach().numpy(), ref, atol=1e-15)


def test_gradcheck_link_poses(model):
    H, _, s, _ = _state(model, (2,), seed=1)
    assert torch.autograd.gradcheck(lambda q: link_poses(model, LINKS, H, q), (s,), atol=1e-7)


def test_gradcheck_link_twists(model):
    H, vb, s, sdot = _state(model, (2,), seed=2)
    fn = lambda q, qd: link_twists(model, LINKS, H, vb, q, qd)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (s, sdot), atol=1e-7)


def test_unbatched_and_broadcast_base(model):
    H, vb, s, sdot = _state(model, (4,), seed=3)
    p, _ = link_poses(model, LINKS, H[0], s)  # one base pose for 4 joint states
    p0, _ = link_poses(model, LINKS, H[0], s[0])  # fully unbatched
    assert p.shape == (4, 3, 3) and p0.shape == (3, 3)
    torch.testing.assert_close(p[0], p0)
    # gradients through the broadcast base are summed by autograd, not mis-shaped
    loss = link_twists(model, LINKS, H[0], vb[0], s, sdot).square().sum()
    gs, gsd = torch.autograd.grad(loss, (s, sdot))
    assert gs.shape == s.shape and gsd.shape == sdot.shape


def test_float32_outputs_and_grads(model):
    H, _vb, s, _sdot = _state(model, (3,), dtype=torch.float32, seed=4)
    p, R = link_poses(model, LINKS, H, s)
    assert p.dtype == torch.float32 and R.dtype == torch.float32
    (p.sum() + R.sum()).backward()
    assert s.grad.dtype == torch.float32
    H64, _, s64, _ = _state(model, (3,), seed=4)
    p64, R64 = link_poses(model, LINKS, H64, s64)
    (p64.sum() + R64.sum()).backward()
    torch.testing.assert_close(s.grad, s64.grad.float(), atol=1e-5, rtol=1e-5)


def test_gradient_of_a_physics_loss_matches_finite_differences(model):
    """The L_FK + L_DK shape of loss (docs/design.md §5) through both ops against central
    differences."""
    H, vb, s, sdot = _state(model, (5,), seed=5)
    rng = np.random.default_rng(6)
    p_t, v_t = torch.tensor(rng.normal(size=(5, 3, 3))), torch.tensor(rng.normal(size=(5, 3, 6)))
    R_t = torch.tensor(random_base_pose(rng, (5, 3))[..., :3, :3])

    def loss(q, qd):
        p, R = link_poses(model, LINKS, H, q)
        v = link_twists(model, LINKS, H, vb, q, qd)
        return ((p - p_t) ** 2).sum() + ((R - R_t) ** 2).sum() + ((v - v_t) ** 2).sum()

    gs, gsd = torch.autograd.grad(loss(s, sdot), (s, sdot))
    h, d = 1e-6, torch.zeros_like(s)
    for k in [0, 7, 20, 30]:
        d.zero_()
        d[2, k] = h
        with torch.no_grad():
            fd_s = (loss(s + d, sdot) - loss(s - d, sdot)) / (2 * h)
            fd_sd = (loss(s, sdot + d) - loss(s, sdot - d)) / (2 * h)
        assert abs(fd_s - gs[2, k]) < 1e-5 * max(1, abs(fd_s))
        assert abs(fd_sd - gsd[2, k]) < 1e-5 * max(1, abs(fd_sd))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_tensors(model):
    H, vb, s, sdot = _state(model, (2,), seed=7)
    Hc, vbc = H.cuda(), vb.cuda()
    sc = s.detach().cuda().requires_grad_()
    sdc = sdot.detach().cuda().requires_grad_()
    v = link_twists(model, LINKS, Hc, vbc, sc, sdc)
    assert v.device.type == "cuda"
    v.sum().backward()
    assert sc.grad.device.type == "cuda"
    torch.testing.assert_close(v.cpu(), link_twists(model, LINKS, H, vb, s, sdot))
