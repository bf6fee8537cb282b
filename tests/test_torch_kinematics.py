"""The torch-native kinematics (pinkp.kinematics_torch) against the Rust core (pinkp.kinematics),
an independent implementation: link poses, MIXED Jacobians, twists and the physics loss with
its gradients, on the human fixtures (the paper's 31 joints, more joints, held joints, sensor
frames), on random trees (prismatic joints, unaligned axes, rotated origins), with several
models per batch; autograd's gradcheck; PhysicsLoss(kinematics="torch") against "rust" on
dataset batches. The same checks run on CUDA where there is one."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import PAPER_JOINTS, URDF_48, URDF_66, random_base_pose, random_urdf
from test_physics_context import K, M, moving_context_dataset

from pinkp.body import LOSS_LINKS
from pinkp.dataset.windows import WindowDataset, context_joints
from pinkp.errors import InputError, UnknownNameError
from pinkp.kinematics import KinematicModel, physics_loss
from pinkp.kinematics_torch import TorchKinematics, torch_kinematics
from pinkp.kinematics_torch import physics_loss as torch_physics_loss
from pinkp.losses import PhysicsLoss

TOL = 1e-10
HUMAN_LINKS = [
    *LOSS_LINKS,
    "Pelvis",
    "Head",
    "RightHand",
    "LeftToe",
    "LeftForeArm_accelerometer",
    "RightLowerLeg_gyro",
    "Pelvis_accelerometer",
]
CUDA = pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device (torch.cuda.is_available())"
)


def _human(kind: str) -> KinematicModel:
    if kind == "paper66":
        return KinematicModel.from_urdf(URDF_66, PAPER_JOINTS)
    if kind == "paper48":
        return KinematicModel.from_urdf(URDF_48[0], PAPER_JOINTS)
    if kind == "context66":  # the paper's joints and the spine, shoulders, elbow and knee rotx
        full = KinematicModel.from_urdf(URDF_66)
        return KinematicModel.from_urdf(
            URDF_66, PAPER_JOINTS + list(context_joints(full, PAPER_JOINTS, LOSS_LINKS))
        )
    if kind == "all66":
        return KinematicModel.from_urdf(URDF_66)
    if kind == "held66":  # the other joints at random postures, not 0
        others = set(KinematicModel.from_urdf(URDF_66).joint_names) - set(PAPER_JOINTS)
        rng = np.random.default_rng(5)
        held = {j: float(rng.uniform(-0.6, 0.6)) for j in sorted(others)}
        return KinematicModel.from_urdf(URDF_66, PAPER_JOINTS, held=held)
    raise ValueError(kind)


def _random_tree(seed: int) -> tuple[KinematicModel, list[str]]:
    """A random tree (revolute, continuous, prismatic, fixed joints; arbitrary axes, origins),
    its movable joints in a shuffled order, and every link."""
    text = random_urdf(np.random.default_rng(seed), 16)
    full = KinematicModel.from_urdf_string(text)
    joints = [str(j) for j in np.random.default_rng(seed + 1).permutation(full.joint_names)]
    return KinematicModel.from_urdf_string(text, joints), list(full.link_names)


MODELS = ["paper66", "paper48", "context66", "all66", "held66", "random0", "random1"]


@pytest.fixture(scope="module", params=MODELS)
def case(request) -> tuple[KinematicModel, list[str]]:
    if request.param.startswith("random"):
        return _random_tree(int(request.param[-1]))
    return _human(request.param), HUMAN_LINKS


def _states(model: KinematicModel, batch: tuple[int, ...], seed: int = 0, device="cpu"):
    """Random float64 states: base pose, base twist, s, sdot."""
    rng = np.random.default_rng(seed)
    n = model.dofs
    arrays = (
        random_base_pose(rng, batch),
        rng.normal(size=(*batch, 6)),
        rng.uniform(-1.2, 1.2, (*batch, n)),
        rng.normal(size=(*batch, n)),
    )
    return [torch.tensor(a, device=device) for a in arrays]


def _rust(model, links, H, vB, s, sdot):
    """Poses, Jacobians and twists from the Rust core, as float64 numpy."""
    H, vB, s, sdot = (x.detach().cpu().numpy() for x in (H, vB, s, sdot))
    T, J = model.forward_kinematics_and_jacobian(links, H, s)
    return T[..., :3, 3], T[..., :3, :3], J, model.link_twist(links, H, vB, s, sdot)


def _max_error(a: torch.Tensor, b: np.ndarray) -> float:
    return float(np.max(np.abs(a.detach().cpu().numpy() - b))) if b.size else 0.0


def _check_kinematics(model, links, device="cpu", strategy="auto") -> dict[str, float]:
    tk = TorchKinematics(model, strategy)
    H, vB, s, sdot = _states(model, (3, 5), device=device)
    p_ref, R_ref, J_ref, v_ref = _rust(model, links, H, vB, s, sdot)
    p, R = tk.link_poses(links, H, s)
    errors = {
        "position": _max_error(p, p_ref),
        "rotation": _max_error(R, R_ref),
        "jacobian": _max_error(tk.jacobians(links, H, s), J_ref),
        "twist": _max_error(tk.link_twists(links, H, vB, s, sdot), v_ref),
    }
    assert p.shape == (3, 5, len(links), 3) and R.shape == (3, 5, len(links), 3, 3)
    assert p.device.type == torch.device(device).type and p.dtype == torch.float64
    for what, err in errors.items():
        assert err < TOL, f"{what}: max |torch - Rust| = {err:.2e}"
    return errors


def test_the_exported_structure_is_the_tree_the_model_walks():
    model = _human("held66")
    st = model.structure()
    k = len(st.node_parent)
    assert k == model.dofs and sorted(st.node_dof.tolist()) == list(range(model.dofs))
    assert all(parent < i for i, parent in enumerate(st.node_parent))  # parents first
    assert len(st.frame_node) == len(model.link_names) + len(model.sensors)
    assert st.node_placement.shape == (k, 4, 4) and st.frame_offset.shape[1:] == (4, 4)
    np.testing.assert_allclose(np.linalg.norm(st.node_axis, axis=-1), 1.0)
    assert model.structure() is st and not st.node_axis.flags.writeable
    # A sensor frame is its link's frame times the sensor's pose in it.
    sensor = model.sensors[0]
    link, frame = model.frame_indices([sensor.link, sensor.name])
    assert st.frame_node[frame] == st.frame_node[link]
    np.testing.assert_allclose(st.frame_offset[frame], st.frame_offset[link] @ sensor.pose)


STRATEGIES = pytest.mark.parametrize("strategy", ["columns", "matrices"])


@STRATEGIES
def test_poses_jacobians_and_twists_agree_with_rust(case, strategy):
    model, links = case
    _check_kinematics(model, links, strategy=strategy)


def test_unbatched_broadcast_and_float32(case):
    model, links = case
    tk = torch_kinematics(model)
    H, vB, s, sdot = _states(model, (4,), seed=1)
    # Unbatched states.
    p, R = tk.link_poses(links, H[0], s[0])
    T = model.forward_kinematics(links, H[0].numpy(), s[0].numpy())
    assert p.shape == (len(links), 3) and _max_error(p, T[..., :3, 3]) < TOL
    assert R.shape == (len(links), 3, 3) and _max_error(R, T[..., :3, :3]) < TOL
    # One base pose for every state broadcasts.
    v = tk.link_twists(links, H[0], vB, s, sdot)
    ref = model.link_twist(links, H[0].numpy(), vB.numpy(), s.numpy(), sdot.numpy())
    assert v.shape == (4, len(links), 6) and _max_error(v, ref) < TOL
    # float32 in, float32 out, to float32's precision.
    p32, R32 = tk.link_poses(links, H.float(), s.float())
    assert p32.dtype == torch.float32
    T = model.forward_kinematics(links, H.numpy(), s.numpy())
    assert _max_error(p32, T[..., :3, 3]) < 1e-4 and _max_error(R32, T[..., :3, :3]) < 1e-5
    v32 = tk.link_twists(links, H.float(), vB.float(), s.float(), sdot.float())
    ref = model.link_twist(links, H.numpy(), vB.numpy(), s.numpy(), sdot.numpy())
    assert _max_error(v32, ref) < 1e-4


def _loss_inputs(model, links, batch, seed=2, device="cpu"):
    """States and targets of the physics loss; some weights 0, a NaN target under each."""
    H, vB, s, sdot = _states(model, batch, seed=seed, device=device)
    rng = np.random.default_rng(seed + 10)
    n_links = len(links)

    def t(a):
        return torch.tensor(a, device=device)

    target_pos = rng.normal(size=(*batch, n_links, 3))
    target_rot = random_base_pose(rng, (*batch, n_links))[..., :3, :3]
    target_twist = rng.normal(size=(*batch, n_links, 6))
    pose_weight = rng.uniform(0.1, 2.0, (*batch, n_links))
    twist_weight = rng.uniform(0.1, 2.0, (*batch, n_links))
    pose_weight.reshape(-1)[::7] = 0.0
    twist_weight.reshape(-1)[::5] = 0.0
    target_pos[pose_weight == 0] = np.nan  # switched off: must count for nothing
    target_twist[twist_weight == 0] = np.nan
    targets = [t(x) for x in (target_pos, target_rot, target_twist, pose_weight, twist_weight)]
    return [H, vB, s, sdot], targets


def _loss_and_grads(fn, models, links, states, targets, model_index=None, twists=True):
    H, vB, s, sdot = states
    s, sdot = s.clone().requires_grad_(), sdot.clone().requires_grad_()
    tp, tr, tv, w, u = targets
    if not twists:
        tv = u = None
    fk, dk = fn(models, links, H, vB, s, sdot, tp, tr, tv, w, u, model_index=model_index)
    grads = torch.autograd.grad(fk + 0.7 * dk, (s, sdot), allow_unused=True)
    grads = [torch.zeros_like(s) if g is None else g for g in grads]
    return [fk.detach(), dk.detach(), *grads]


def _torch_loss(strategy: str):
    """:func:`pinkp.kinematics_torch.physics_loss`, walking the chains by ``strategy``."""
    if strategy == "auto":
        return torch_physics_loss

    def loss(models, links, *args, model_index=None):
        return TorchKinematics(models, strategy).physics_loss(links, *args, model_index)

    return loss


def _check_loss(
    models, links, states, targets, model_index=None, twists=True, strategy="auto"
) -> float:
    ref = _loss_and_grads(physics_loss, models, links, states, targets, model_index, twists)
    fn = _torch_loss(strategy)
    out = _loss_and_grads(fn, models, links, states, targets, model_index, twists)
    assert out[0].device == states[2].device
    worst = 0.0
    for what, a, b in zip(["L_fk", "L_dk", "dL/ds", "dL/dsdot"], out, ref, strict=True):
        err = float((a.cpu() - b.cpu()).abs().max())
        scale = max(1.0, float(b.abs().max()))
        assert err < TOL * scale, f"{what}: max |torch - Rust| = {err:.2e}"
        worst = max(worst, err / scale)
    assert torch.isfinite(out[0]) and torch.isfinite(out[2]).all()
    return worst


@STRATEGIES
@pytest.mark.parametrize("twists", [True, False], ids=["fk+dk", "fk only"])
def test_physics_loss_and_gradients_agree_with_rust(case, twists, strategy):
    model, links = case
    states, targets = _loss_inputs(model, links, (4, 6))
    _check_loss(model, links, states, targets, twists=twists, strategy=strategy)


@STRATEGIES
def test_several_models_in_one_batch(strategy):
    """Three subjects with the paper's joints (two 48-DoF people, one 66-DoF one: different
    lengths and held joints), each state with its own, as the Rust op with model_index."""
    models = [KinematicModel.from_urdf(u, PAPER_JOINTS) for u in (*URDF_48, URDF_66)]
    links = [*LOSS_LINKS, "RightForeArm_accelerometer"]
    states, targets = _loss_inputs(models[0], links, (6, 5), seed=4)
    index = torch.tensor([0, 2, 1, 1, 0, 2])[:, None].expand(6, 5)
    _check_loss(models, links, states, targets, model_index=index, strategy=strategy)
    tk = TorchKinematics(models, strategy)
    H, vB, s, sdot = states
    p, R = tk.link_poses(links, H, s, model_index=index)
    v = tk.link_twists(links, H, vB, s, sdot, model_index=index)
    J = tk.jacobians(links, H, s, model_index=index)
    for k, model in enumerate(models):
        rows = index[:, 0] == k
        p_ref, R_ref, J_ref, v_ref = _rust(model, links, H[rows], vB[rows], s[rows], sdot[rows])
        assert _max_error(p[rows], p_ref) < TOL and _max_error(R[rows], R_ref) < TOL
        assert _max_error(v[rows], v_ref) < TOL and _max_error(J[rows], J_ref) < TOL


@STRATEGIES
def test_random_trees_of_the_same_joints_as_several_models(strategy):
    """Two models of one random tree with other joints held at different positions, and a
    third built from another joint subset's complement: different constants, one batch."""
    text = random_urdf(np.random.default_rng(7), 16)
    full = KinematicModel.from_urdf_string(text)
    joints = list(full.joint_names[: len(full.joint_names) // 2 + 1])
    others = [j for j in full.joint_names if j not in joints]
    models = [
        KinematicModel.from_urdf_string(text, joints, held={j: 0.3 * (i + 1) for j in others})
        for i in range(2)
    ] + [KinematicModel.from_urdf_string(text, joints)]
    links = list(full.link_names)
    states, targets = _loss_inputs(models[0], links, (9,), seed=8)
    index = torch.tensor([2, 0, 1, 1, 2, 0, 0, 1, 2])
    _check_loss(models, links, states, targets, model_index=index, strategy=strategy)


@STRATEGIES
def test_gradcheck(strategy):
    model = _human("paper66")
    tk = TorchKinematics(model, strategy)
    links = ["LeftForeArm", "RightLowerLeg", "LeftForeArm_accelerometer"]
    (H, vB, s, sdot), (tp, tr, tv, w, u) = _loss_inputs(model, links, (2,), seed=3)
    tp, tv = torch.nan_to_num(tp), torch.nan_to_num(tv)
    s, sdot = s.clone().requires_grad_(), sdot.clone().requires_grad_()

    def loss(s, sdot):
        fk, dk = tk.physics_loss(links, H, vB, s, sdot, tp, tr, tv, w, u)
        return fk, dk

    assert torch.autograd.gradcheck(loss, (s, sdot))
    assert torch.autograd.gradcheck(
        lambda s, sdot: tk.link_twists(links, H, vB, s, sdot), (s, sdot)
    )
    assert torch.autograd.gradcheck(lambda s: tk.jacobians(links, H, s), (s,))
    tree, tree_links = _random_tree(2)
    (H, vB, s, sdot), _ = _loss_inputs(tree, tree_links, (2,), seed=4)
    s, sdot = s.requires_grad_(), sdot.requires_grad_()
    twists = TorchKinematics(tree, strategy).link_twists
    assert torch.autograd.gradcheck(lambda s, sdot: twists(tree_links, H, vB, s, sdot), (s, sdot))


def test_bad_inputs_are_input_errors():
    model = _human("paper66")
    tk = TorchKinematics(model)
    H, vB, s, sdot = _states(model, (3,))
    with pytest.raises(UnknownNameError, match="Nowhere"):
        tk.link_poses(["LeftForeArm", "Nowhere"], H, s)
    with pytest.raises(InputError, match=r"s must have shape \(\.\.\., 31\)"):
        tk.link_poses(LOSS_LINKS, H, s[..., :30])
    with pytest.raises(InputError, match="base_pose must have shape"):
        tk.link_poses(LOSS_LINKS, H[..., :3, :], s)
    with pytest.raises(InputError, match="do not broadcast"):
        tk.link_poses(LOSS_LINKS, H[:2], s)
    with pytest.raises(InputError, match=r"torch\.Tensor"):
        tk.link_poses(LOSS_LINKS, H.numpy(), s)
    (_, _, _, _), (tp, tr, tv, w, u) = _loss_inputs(model, LOSS_LINKS, (3,))
    with pytest.raises(InputError, match="target_rot must be a tensor of shape"):
        tk.physics_loss(LOSS_LINKS, H, vB, s, sdot, tp, tr[..., :2], tv, w, u)
    with pytest.raises(InputError, match="target_twist needs twist_weight"):
        tk.physics_loss(LOSS_LINKS, H, vB, s, sdot, tp, tr, tv, w, None)
    two = TorchKinematics([model, _human("paper48")])
    with pytest.raises(InputError, match="model_index is needed"):
        two.link_poses(LOSS_LINKS, H, s)
    with pytest.raises(InputError, match=r"model_index must lie in \[0, 1\]"):
        two.link_poses(LOSS_LINKS, H, s, model_index=torch.tensor([0, 1, 2]))
    with pytest.raises(InputError, match="integer"):
        two.link_poses(LOSS_LINKS, H, s, model_index=torch.zeros(3))
    with pytest.raises(InputError, match="same joints"):
        TorchKinematics([model, _human("all66")])
    with pytest.raises(InputError, match="strategy"):
        TorchKinematics(model, "quaternions")
    with pytest.raises(InputError, match="kinematics"):
        PhysicsLoss({0: model}, LOSS_LINKS, ["t"], PAPER_JOINTS, kinematics="jax")


# ------------------------------------------------------------------------------------------
# PhysicsLoss on dataset batches


def _physics_terms(loss: PhysicsLoss, batch, s, sdot, window=None, **flags):
    s, sdot = s.clone().requires_grad_(), sdot.clone().requires_grad_()
    l_fk, l_dk = loss(batch, s, sdot, window=window, **flags)
    grads = torch.autograd.grad(l_fk + 0.5 * l_dk, (s, sdot), allow_unused=True)
    grads = [torch.zeros_like(s) if g is None else g for g in grads]
    return [l_fk.detach(), l_dk.detach(), *grads]


def _perturbed(batch, seed=0):
    gen = torch.Generator().manual_seed(seed)
    s = batch["s"].double() + 0.05 * torch.randn(batch["s"].shape, generator=gen).double()
    sdot = batch["sdot"].double() + 0.3 * torch.randn(batch["s"].shape, generator=gen).double()
    return s, sdot


def _check_physics_loss(dataset, batch, device="cpu"):
    s, sdot = _perturbed(batch)
    window = torch.rand(len(s), generator=torch.Generator().manual_seed(1)) + 0.5
    rust, torch_loss = (PhysicsLoss.for_dataset(dataset, kinematics=k) for k in ("rust", "torch"))
    on = {k: v.to(device) for k, v in batch.items()}
    for flags in ({}, {"dk": False}, {"fk": False}):
        ref = _physics_terms(rust, batch, s, sdot, window, **flags)
        out = _physics_terms(
            torch_loss, on, s.to(device), sdot.to(device), window.to(device), **flags
        )
        assert out[0].device.type == torch.device(device).type
        for what, a, b in zip(["L_FK", "L_DK", "dL/ds", "dL/dsdot"], out, ref, strict=True):
            err = float((a.cpu() - b).abs().max())
            assert err < TOL * max(1.0, float(b.abs().max())), f"{what} {flags}: {err:.2e}"
        assert float(ref[0]) > 0 or flags.get("fk") is False


@pytest.fixture(scope="module")
def mixed(tmp_path_factory) -> WindowDataset:
    """Two people: one whose spine, shoulders, elbow and knee rotx move (its loss model has
    context joints), one at 0 there (the paper's joints only): two groups of loss models."""
    root = tmp_path_factory.mktemp("torch_physics")
    moving = moving_context_dataset(root / "moving")
    still = moving_context_dataset(root / "still", moved=())
    return WindowDataset([moving, still], window=M, horizon=K, stride=1)


def test_physics_loss_torch_equals_rust_on_a_synthetic_dataset(clean_dataset):
    ds = WindowDataset(clean_dataset, "train", window=10, horizon=60, stride=40)
    batch = ds[torch.arange(0, len(ds), max(1, len(ds) // 24))]
    assert len(set(batch["task"].tolist())) > 1  # locomotion and whole-body windows
    _check_physics_loss(ds, batch)


def test_physics_loss_torch_equals_rust_with_context_joints_and_two_groups(mixed):
    batch = mixed[torch.arange(0, len(mixed), max(1, len(mixed) // 16))]
    assert set(batch["subject"].tolist()) == {0, 1}
    _check_physics_loss(mixed, batch)
    # A subject without a model is refused, as on the Rust path.
    loss = PhysicsLoss.for_dataset(mixed, kinematics="torch")
    s, sdot = _perturbed(batch)
    with pytest.raises(InputError, match="no model"):
        loss(batch | {"subject": batch["subject"] + 5}, s, sdot)


def _subjects_batch():
    """A PhysicsLoss over four subjects, three with the paper's joints (one group of three
    models: two 48-DoF people and a 66-DoF one) and one with context joints too (a second
    group), and a random batch of theirs."""
    models = {
        k: KinematicModel.from_urdf(u, PAPER_JOINTS) for k, u in enumerate((*URDF_48, URDF_66))
    }
    full = KinematicModel.from_urdf(URDF_66)
    context = context_joints(full, PAPER_JOINTS, LOSS_LINKS)
    models[3] = KinematicModel.from_urdf(URDF_66, PAPER_JOINTS + list(context))
    tasks = ("forward_walking_normal", "forward_walking_waving_arms")
    batch_size, horizon = 8, 7
    (H, vB, _, _), (tp, tr, tv, _, _) = _loss_inputs(models[0], LOSS_LINKS, (batch_size, horizon))
    gen = torch.Generator().manual_seed(2)
    batch = {
        "base_pose": H,
        "base_twist": vB,
        "link_p": torch.nan_to_num(tp),
        "link_R": tr,
        "link_v": torch.nan_to_num(tv),
        "s_context": torch.randn(batch_size, horizon, len(context), generator=gen).double(),
        "sdot_context": torch.randn(batch_size, horizon, len(context), generator=gen).double(),
        "task": torch.tensor([0, 1, 1, 0, 1, 0, 0, 1]),
        "subject": torch.tensor([0, 3, 1, 2, 2, 3, 0, 1]),
        "s": torch.randn(batch_size, horizon, len(PAPER_JOINTS), generator=gen).float(),
        "sdot": torch.randn(batch_size, horizon, len(PAPER_JOINTS), generator=gen).float(),
    }
    return models, tasks, context, batch


def _check_several_subjects(device="cpu"):
    models, tasks, context, batch = _subjects_batch()
    losses = {
        k: PhysicsLoss(models, LOSS_LINKS, tasks, PAPER_JOINTS, context, kinematics=k)
        for k in ("rust", "torch")
    }
    window = torch.rand(8, generator=torch.Generator().manual_seed(3)) + 0.5
    ref = _physics_terms(losses["rust"], batch, batch["s"], batch["sdot"], window)
    on = {k: v.to(device) for k, v in batch.items()}
    out = _physics_terms(losses["torch"], on, on["s"], on["sdot"], window.to(device))
    for what, a, b in zip(["L_FK", "L_DK", "dL/ds", "dL/dsdot"], out, ref, strict=True):
        err = float((a.cpu() - b).abs().max())
        assert err < TOL * max(1.0, float(b.abs().max())), f"{what}: {err:.2e}"
    assert out[2].dtype == torch.float32 and float(ref[0]) > 0 and float(ref[1]) > 0


def test_physics_loss_torch_equals_rust_with_a_group_of_several_models():
    _check_several_subjects()


@CUDA
class TestCuda:
    """The same agreement on the GPU: inputs on cuda, results there, equal to the Rust op's."""

    @pytest.mark.parametrize("strategy", ["auto", "columns"])
    @pytest.mark.parametrize("kind", ["paper66", "context66", "held66", "random0"])
    def test_kinematics(self, kind, strategy):
        model, links = _random_tree(0) if kind == "random0" else (_human(kind), HUMAN_LINKS)
        _check_kinematics(model, links, device="cuda", strategy=strategy)

    @pytest.mark.parametrize("strategy", ["auto", "columns"])
    def test_physics_loss_and_several_models(self, strategy):
        models = [KinematicModel.from_urdf(u, PAPER_JOINTS) for u in (*URDF_48, URDF_66)]
        states, targets = _loss_inputs(models[0], LOSS_LINKS, (6, 5), seed=4, device="cuda")
        index = torch.tensor([0, 2, 1, 1, 0, 2], device="cuda")[:, None].expand(6, 5)
        _check_loss(models, LOSS_LINKS, states, targets, model_index=index, strategy=strategy)
        _check_loss(models[2], LOSS_LINKS, states, targets, twists=False, strategy=strategy)

    def test_physics_loss_module_several_models(self):
        _check_several_subjects("cuda")

    def test_physics_loss_module(self, mixed, clean_dataset):
        batch = mixed[torch.arange(0, len(mixed), max(1, len(mixed) // 16))]
        _check_physics_loss(mixed, batch, device="cuda")
        ds = WindowDataset(clean_dataset, "train", window=10, horizon=60, stride=40)
        _check_physics_loss(ds, ds[torch.arange(0, len(ds), max(1, len(ds) // 24))], "cuda")
