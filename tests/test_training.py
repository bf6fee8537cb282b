"""The network, the losses (the fused Rust physics loss against the composite built on the
differentiable ops), training with checkpoints and exact resume after SIGKILL, evaluation."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from conftest import ROOT, fit_one_batch

from pinkp.body import LOSS_LINKS, PAPER_JOINTS, body_part
from pinkp.checkpoint import load_checkpoint
from pinkp.closed_loop import closed_loop_predictions
from pinkp.config import Config
from pinkp.dataset.windows import NETWORK_INPUTS, WindowDataset
from pinkp.errors import InputError
from pinkp.evaluate import BUFFERS, evaluate
from pinkp.kinematics import KinematicModel, link_poses, link_twists, physics_loss
from pinkp.losses import RELATIVE_FLOOR, LossWeights, PhysicsLoss, data_losses, link_mask
from pinkp.nets import PINKP
from pinkp.train import Trainer


@pytest.fixture(scope="module")
def train_set(clean_dataset):
    return WindowDataset(clean_dataset, "train", stride=25)


def test_network_shapes_body_split_and_buffer_switch(train_set):
    w = train_set[torch.arange(4)]
    net = PINKP(PAPER_JOINTS, train_set.normalization)
    s, sdot = net(w["acc"], w["ori"], w["s_buffer"], w["sdot_buffer"])
    assert s.shape == sdot.shape == (4, 60, 31)
    assert len(net.upper_index) == 12 and len(net.lower_index) == 19
    assert all(body_part(PAPER_JOINTS[i]) == "upper" for i in net.upper_index)
    # Without the buffer the prediction ignores it.
    blind = PINKP(PAPER_JOINTS, train_set.normalization, use_buffer=False)
    a = blind(w["acc"], w["ori"], w["s_buffer"], w["sdot_buffer"])[0]
    b = blind(
        w["acc"], w["ori"], torch.randn_like(w["s_buffer"]), torch.randn_like(w["sdot_buffer"])
    )[0]
    torch.testing.assert_close(a, b)
    # Any joint set: the split follows the body-part map.
    joints = ["jLeftKnee_roty", "jRightElbow_rotz", "jL5S1_roty"]
    subset = WindowDataset(train_set.folders, "train", joints=joints, stride=200)
    net = PINKP(joints, subset.normalization)
    assert net.upper_index.tolist() == [1] and net.lower_index.tolist() == [0, 2]
    v = subset[torch.arange(2)]
    assert net(v["acc"], v["ori"], v["s_buffer"], v["sdot_buffer"])[0].shape == (2, 60, 3)


def test_data_losses_match_their_formula():
    rng = torch.Generator().manual_seed(0)
    a, b, c, d = (torch.randn(3, 60, 31, generator=rng) for _ in range(4))
    l_pos, l_vel = data_losses(a, b, c, d)
    assert float(l_pos) == pytest.approx(float(((a - c) ** 2).sum((1, 2)).mean() / 120))
    assert float(l_vel) == pytest.approx(float(((b - d) ** 2).sum((1, 2)).mean() / 120))
    l_pos, l_vel = data_losses(a, b, c, d, "absolute")
    assert float(l_pos) == pytest.approx(float((a - c).abs().sum((1, 2)).mean() / 120))
    assert float(l_vel) == pytest.approx(float((b - d).abs().sum((1, 2)).mean() / 120))


def test_relative_data_loss_weighs_each_window_by_its_movement():
    """Two windows, one whose truth moves 0.3 rad from the last buffered state and one that
    stays, with errors of 0.01 and 0.02 rad: the relative loss weighs them (0.3 + floor)^-1 :
    floor^-1, normalised to mean 1 (so equal errors give the absolute loss); without the
    buffered state it is refused."""
    s_last = torch.zeros(2, 31)
    truth = torch.zeros(2, 60, 31)
    truth[0] = 0.3
    error = torch.ones(2, 60, 31) * torch.tensor([0.01, 0.02])[:, None, None]
    weights = torch.tensor([1 / (0.3 + RELATIVE_FLOOR), 1 / RELATIVE_FLOOR])
    weights = weights / weights.mean()
    l_pos, l_vel = data_losses(truth + error, truth + error, truth, truth, "relative", s_last)
    expected = float((weights * torch.tensor([0.01, 0.02])).mean() * 60 * 31 / 120)
    assert float(l_pos) == pytest.approx(expected) and float(l_vel) == pytest.approx(expected)
    absolute = float(data_losses(truth + error, truth, truth, truth, "absolute")[0])
    assert expected > 1.2 * absolute  # the still window's larger error counts more
    same = truth + 0.01
    assert float(data_losses(same, same, truth, truth, "relative", s_last)[0]) == pytest.approx(
        float(data_losses(same, same, truth, truth, "absolute")[0])
    )
    with pytest.raises(InputError, match="last buffered state"):
        data_losses(truth, truth, truth, truth, "relative")


def test_absolute_data_loss_fits_the_median_of_the_futures():
    # One input, futures that are 0 in 8 of 10 windows and 1 in 2: the squared loss is
    # minimised by their mean (0.2), the absolute one by their median (0).
    futures = torch.tensor([0.0] * 8 + [1.0] * 2)[:, None, None]
    for norm, expected in (("squared", 0.2), ("absolute", 0.0)):
        guess = torch.zeros(1, requires_grad=True)
        optimizer = torch.optim.SGD([guess], lr=0.01)
        for _ in range(400):
            optimizer.zero_grad()
            prediction = guess.expand_as(futures)
            sum(data_losses(prediction, prediction, futures, futures, norm)).backward()
            optimizer.step()
        assert float(guess.detach()) == pytest.approx(expected, abs=0.03)


def test_an_unknown_data_norm_or_physics_weighting_is_refused():
    with pytest.raises(InputError, match="loss data"):
        LossWeights(data="cubic")
    with pytest.raises(InputError, match="physics_weighting"):
        LossWeights(physics_weighting="by task")


def test_fused_physics_loss_equals_the_composite_and_its_gradient(train_set):
    """Uniform and per-window weighted (``window``, as ``physics_weighting = "relative"``
    passes it), against the loss written from its definition with link_poses / link_twists."""
    models = train_set.loss_models()
    loss = PhysicsLoss.for_dataset(train_set)
    batch = train_set[torch.arange(0, len(train_set), max(1, len(train_set) // 24))]
    s = (batch["s"].double() + 0.05 * torch.randn_like(batch["s"].double())).requires_grad_()
    sdot = (
        batch["sdot"].double() + 0.2 * torch.randn_like(batch["sdot"].double())
    ).requires_grad_()
    mask = link_mask(train_set.tasks, batch["task"], LOSS_LINKS).double()
    weight = mask / mask.sum(-1, keepdim=True)
    B, K = s.shape[:2]
    # The loss models hold the predicted joints, then the recorded context joints.
    s_full = torch.cat([s, batch["s_context"]], -1)
    sdot_full = torch.cat([sdot, batch["sdot_context"]], -1)
    per_fk, per_dk = [], []
    for i in range(B):
        model = models[int(batch["subject"][i])]
        p, R = link_poses(model, LOSS_LINKS, batch["base_pose"][i], s_full[i])
        v = link_twists(
            model,
            LOSS_LINKS,
            batch["base_pose"][i],
            batch["base_twist"][i],
            s_full[i],
            sdot_full[i],
        )
        e = (p - batch["link_p"][i]).square().sum(-1) + (R - batch["link_R"][i]).square().sum(
            (-1, -2)
        )
        per_fk.append((e * weight[i]).sum() / (K * B))
        per_dk.append(((v - batch["link_v"][i]).square().sum(-1) * weight[i]).sum() / (K * B))
    per_fk, per_dk = torch.stack(per_fk), torch.stack(per_dk)
    window = torch.rand(B, dtype=torch.float64) + 0.5
    for w, factor in ((None, torch.ones(B, dtype=torch.float64)), (window, window)):
        l_fk, l_dk = loss(batch, s, sdot, window=w)
        ref_fk, ref_dk = (factor * per_fk).sum(), (factor * per_dk).sum()
        assert float(l_fk.detach()) == pytest.approx(float(ref_fk.detach()), rel=1e-10)
        assert float(l_dk.detach()) == pytest.approx(float(ref_dk.detach()), rel=1e-10)
        torch.testing.assert_close(
            torch.autograd.grad(l_fk, (s,), retain_graph=True)[0],
            torch.autograd.grad(ref_fk, (s,), retain_graph=True)[0],
        )
        pairs = zip(
            torch.autograd.grad(l_dk, (s, sdot), retain_graph=True),
            torch.autograd.grad(ref_dk, (s, sdot), retain_graph=True),
            strict=True,
        )
        for a, b in pairs:
            torch.testing.assert_close(a, b)


def test_physics_loss_gradcheck(train_set):
    model = train_set.loss_models()[0]
    w = train_set[torch.arange(2)]
    H, vb = w["base_pose"][:, :3], w["base_twist"][:, :3]
    s = w["s"][:, :3].double().requires_grad_()
    sdot = w["sdot"][:, :3].double().requires_grad_()
    weight = torch.rand(2, 3, len(LOSS_LINKS), dtype=torch.float64)

    def fn(q, qd):
        targets = w["link_p"][:, :3], w["link_R"][:, :3], w["link_v"][:, :3]
        q = torch.cat([q, w["s_context"][:, :3]], -1)  # the context joints, as recorded
        qd = torch.cat([qd, w["sdot_context"][:, :3]], -1)
        return physics_loss(model, LOSS_LINKS, H, vb, q, qd, *targets, weight, weight)

    assert torch.autograd.gradcheck(fn, (s, sdot))


def _tiny_config(folder, out_toml, epochs=3, ema=0.0):
    out_toml.write_text(
        f"""
[data]
folder = "{folder}"
stride = 30
eval_stride = 60
[optim]
epochs = {epochs}
batch_size = 32
max_steps_per_epoch = 6
step_size = 1
ema = {ema}
[run]
seed = 3
device = "cpu"
"""
    )
    return out_toml


def _train(config, out, resume=False):
    cmd = [
        sys.executable,
        "-m",
        "pinkp.train",
        "--config",
        str(config),
        "--out",
        str(out),
        "--no-progress",
    ]
    return subprocess.Popen(
        cmd + (["--resume"] if resume else []), cwd=ROOT, stderr=subprocess.PIPE, text=True
    )


def _history(out):
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("ema", [0.0, 0.9])
def test_training_run_outputs_and_exact_resume_after_sigkill(clean_dataset, tmp_path, ema):
    config = _tiny_config(clean_dataset, tmp_path / "tiny.toml", epochs=4, ema=ema)
    reference = _train(config, tmp_path / "a")
    assert reference.wait(timeout=300) == 0, reference.stderr.read()
    a = tmp_path / "a"
    for name in ("best.pt", "last.pt", "metrics.jsonl", "loss_curve.png"):
        assert (a / name).is_file(), name
    state = torch.load(a / "last.pt", weights_only=True)
    assert state["joints"] == list(PAPER_JOINTS) and state["links"] == list(LOSS_LINKS)
    assert set(state["urdf_sha256"]) and state["config"]["optim"]["epochs"] == 4
    history = _history(a)
    assert [r["epoch"] for r in history] == [1, 2, 3, 4]
    assert {"pos", "vel", "fk", "dk", "total"} <= set(history[0]["train"])

    # Kill a second run with SIGKILL during its third epoch, then resume it.
    b = tmp_path / "b"
    run = _train(config, b)
    deadline = time.time() + 300
    while time.time() < deadline and not (
        (b / "metrics.jsonl").is_file() and len(_history(b)) >= 2
    ):
        time.sleep(0.05)
    os.kill(run.pid, signal.SIGKILL)
    run.wait()
    assert 2 <= len(_history(b)) < 4
    resumed = _train(config, b, resume=True)
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read()
    for x, y in zip(history, _history(b), strict=True):
        assert x["train"] == y["train"] and x["val"] == y["val"]


def test_evaluation_json_and_baselines(clean_dataset, tmp_path):
    config = _tiny_config(clean_dataset, tmp_path / "tiny.toml", epochs=1)
    run = _train(config, tmp_path / "run")
    assert run.wait(timeout=300) == 0, run.stderr.read()
    out = tmp_path / "eval.json"
    cmd = [
        sys.executable,
        "-m",
        "pinkp.evaluate",
        "--checkpoint",
        str(tmp_path / "run" / "best.pt"),
    ]
    done = subprocess.run(
        [*cmd, "--json", str(out), "--plots", str(tmp_path / "plots")],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert "constant_velocity" in done.stdout and "pMAE@30" in done.stdout
    result = json.loads(out.read_text())
    assert set(result["tasks"]) == set(train_set_tasks(clean_dataset))
    for methods in result["tasks"].values():
        assert set(methods) == {"pinkp", "hold", "constant_velocity"}
        for m in methods.values():
            assert set(m["pMAE"]) == set(m["vMAE"]) == {"1", "30", "60"}
    assert list((tmp_path / "plots").glob("*.png"))
    # hold at t = 1 is the mean one-step change of the lower-body joints, from the raw windows
    net, _state = load_checkpoint(tmp_path / "run" / "best.pt")
    test = WindowDataset(clean_dataset, "test", stride=60, tasks=["side_stepping"])
    w = test[torch.arange(len(test))]
    lower = [i for i, j in enumerate(test.joints) if body_part(j) == "lower"]
    expected = np.degrees((w["s"][:, 0, lower] - w["s_buffer"][:, -1, lower]).abs().mean().item())
    full = evaluate(net, test, torch.device("cpu"), BUFFERS)
    side = full["tasks"]["side_stepping"]
    assert side["hold"]["pMAE"]["1"] == pytest.approx(expected, rel=1e-6)
    # hold means hold: its velocity error is the true velocity itself.
    speed = np.degrees(w["sdot"][:, 29, lower].abs().mean().item())
    assert side["hold"]["vMAE"]["30"] == pytest.approx(speed, rel=1e-5)
    assert {"pinkp_predicted", "pinkp_refined", "pinkp_refined_paper", "pinkp_clik"} <= set(side)
    assert set(full["fallbacks"]) == {"refined", "refined_paper", "clik"}
    assert all(count == 0 for count in full["fallbacks"].values())
    # The loop's own estimate, held: its current state is the loop's, its velocity zero (so
    # its velocity error is the true speed), and its error 30 steps on is that of the loop's
    # first step against the truth there, from the loop's predictions.
    own = side["pinkp_refined_own_hold"]
    assert own["pMAE"]["1"] == pytest.approx(side["pinkp_refined"]["pMAE"]["1"], rel=1e-6)
    assert own["vMAE"]["30"] == pytest.approx(speed, rel=1e-5)
    loop_s, _, _ = closed_loop_predictions(net, test, "refined", (1, 30, 60))
    held = np.degrees((loop_s[:, 0, lower] - w["s"][:, 29, lower]).abs().mean().item())
    assert own["pMAE"]["30"] == pytest.approx(held, rel=1e-5)
    # From the rest state: the loop's error is that of its predictions from zeros, which differ.
    rest = evaluate(net, test, torch.device("cpu"), ("refined",), start="rest")
    rest_s, _, _ = closed_loop_predictions(net, test, "refined", (1, 30, 60), start="rest")
    from_rest = np.degrees((rest_s[:, 1, lower] - w["s"][:, 29, lower]).abs().mean().item())
    got = rest["tasks"]["side_stepping"]["pinkp_refined"]["pMAE"]["30"]
    assert got == pytest.approx(from_rest, rel=1e-5)
    assert float((rest_s - loop_s).abs().max()) > 1e-3
    args = ["--stride", "60", "--buffer", "refined", "--start", "rest", "--json", str(out)]
    done = subprocess.run([*cmd, *args], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    cli = json.loads(out.read_text())
    assert cli["start"] == "rest"
    cli_side = cli["tasks"]["side_stepping"]["pinkp_refined"]["pMAE"]["30"]
    assert cli_side == pytest.approx(got, rel=1e-5)
    with pytest.raises(InputError, match="use_buffer = false"):
        evaluate(net, test, torch.device("cpu"), no_buffer=net)
    # The no-buffer reference: its own predictions on the same windows, through the still gate
    # as every network's (none without it).
    from pinkp.runtime.still import held_joints, hold_still, still_gate

    blind = PINKP(test.joints, test.normalization, use_buffer=False).eval()
    with torch.no_grad():
        s_blind, sdot_blind = blind(*(w[k] for k in NETWORK_INPUTS))
    gate = still_gate(test.imu_links, test.joints)
    held = held_joints(w["acc"], w["ori"], gate, len(test.joints))
    assert held.any()  # side stepping stands between its steps
    s_gated, _ = hold_still(s_blind, sdot_blind, held)
    for still, s_ref in ((True, s_gated), (False, s_blind)):
        result = evaluate(net, test, torch.device("cpu"), no_buffer=blind, still=still)
        expected = np.degrees((s_ref[:, 29, lower] - w["s"][:, 29, lower]).abs().mean().item())
        got = result["tasks"]["side_stepping"]["no_buffer"]["pMAE"]["30"]
        assert got == pytest.approx(expected, rel=1e-5), still
    assert all(math.isfinite(v) for m in side.values() for v in m["pMAE"].values())
    # The guards: hold's worst window is the largest per-window change, from the raw windows.
    steps = [0, 29, 59]
    change = (w["s"][:, steps][..., lower] - w["s_buffer"][:, -1:, lower]).abs().mean(-1)
    worst = np.degrees(change.max().item())
    assert side["hold"]["worst_window_pMAE"] == pytest.approx(worst, rel=1e-6)
    assert all(m["nonfinite_windows"] == 0 for m in side.values())

    class Broken(torch.nn.Module):  # a network that returns NaN for every other window
        def forward(self, acc, ori, s_buffer, sdot_buffer):
            s, sdot = net(acc, ori, s_buffer, sdot_buffer)
            s[::2] = float("nan")
            return s, sdot

        def ood_score(self, *inputs):
            return net.ood_score(*inputs)

    broken = evaluate(Broken(), test, torch.device("cpu"))["tasks"]["side_stepping"]["pinkp"]
    assert broken["nonfinite_windows"] == (len(test) + 1) // 2


def train_set_tasks(folder):
    from pinkp.dataset import schema

    return {r["task"] for r in schema.read_manifest(folder)["sequences"]}


def test_bad_configs(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[optim]\nepochz = 3\n")
    with pytest.raises(InputError, match="epochz"):
        Config.load(bad)
    bad.write_text("[optim]\nepochs = 'many'\n")
    with pytest.raises(InputError, match="epochs must be int"):
        Config.load(bad)
    assert Config.load("paper").optim.epochs == 30 and Config.load(None).optim.batch_size == 256
    assert Config.load("quick") == Config()  # the dataclass defaults are the quick config
    done = subprocess.run(
        [sys.executable, "-m", "pinkp.train", "--config", str(bad)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "error:" in done.stderr
    with pytest.raises(InputError, match="no checkpoint"):
        load_checkpoint(tmp_path / "none.pt")


def test_trainer_step_reduces_the_loss(clean_dataset, tmp_path):
    config = Config.load(_tiny_config(clean_dataset, tmp_path / "t.toml"))
    trainer = Trainer(config, tmp_path / "out", progress=False)
    first, last = fit_one_batch(trainer, 30)
    assert last < 0.5 * first


def test_weight_average_follows_its_recursion_and_is_what_is_validated(clean_dataset, tmp_path):
    """``[optim] ema = d``: after step k (from 0) the averaged weights are ``c * average + (1
    - c) * trained`` with ``c = min(d, k / (k + 1))``; validation, the closed loop and the
    checkpoint's weights use the average."""
    config = Config.load(_tiny_config(clean_dataset, tmp_path / "t.toml", ema=0.75))
    trainer = Trainer(config, tmp_path / "out", progress=False)
    assert trainer.average is not trainer.net
    batch = trainer.train_set[torch.arange(32)]
    expected = [p.detach().clone() for p in trainer.average.parameters()]
    for step in range(6):
        trainer.step(batch)
        decay = min(0.75, step / (step + 1))  # the running mean until it spans 4 steps
        expected = [
            decay * e + (1 - decay) * p.detach()
            for e, p in zip(expected, trainer.net.parameters(), strict=True)
        ]
        if step == 0:  # the first step's weights replace the random initial ones
            for e, p in zip(expected, trainer.net.parameters(), strict=True):
                assert torch.equal(e, p.detach())
    for e, a in zip(expected, trainer.average.parameters(), strict=True):
        torch.testing.assert_close(a.detach(), e)
    assert any(
        not torch.equal(a, p)
        for a, p in zip(trainer.average.parameters(), trainer.net.parameters(), strict=True)
    )
    state = trainer.checkpoint()
    for name, value in trainer.average.state_dict().items():
        assert torch.equal(state["weights"][name], value)
    for name, value in trainer.net.state_dict().items():
        assert torch.equal(state["trained_weights"][name], value)
    plain = Trainer(Config.load(_tiny_config(clean_dataset, tmp_path / "p.toml")), tmp_path / "p")
    plain.net.load_state_dict(state["weights"])
    assert plain.validate()["pMAE30_deg"] == pytest.approx(trainer.validate()["pMAE30_deg"])
    for bad in (-0.1, 1.0):
        with pytest.raises(InputError, match="ema"):
            Trainer(
                Config.load(_tiny_config(clean_dataset, tmp_path / "b.toml", ema=bad)), tmp_path
            )


def test_perturbed_buffers():
    """Only the buffers of about the configured share of windows move, by offsets of the
    configured size growing towards the newest state; targets stay; same generator, same
    perturbation."""
    from pinkp.augment import perturb_buffers
    from pinkp.config import DataConfig

    b, m, n = 4000, 9, 31
    batch = {
        "s_buffer": torch.zeros(b, m, n),
        "sdot_buffer": torch.zeros(b, m, n),
        "s": torch.ones(b, 60, n),
    }
    data = DataConfig(buffer_noise=0.1, buffer_noise_sdot=0.5, buffer_noise_fraction=0.25)
    out = perturb_buffers(batch, data, torch.Generator().manual_seed(1))
    again = perturb_buffers(batch, data, torch.Generator().manual_seed(1))
    assert torch.equal(out["s_buffer"], again["s_buffer"])
    assert out["s"] is batch["s"]
    moved = (out["s_buffer"] != 0).any(-1).any(-1)
    assert abs(float(moved.float().mean()) - 0.25) < 0.03
    assert torch.equal(out["buffer_loop"] == 1, moved)  # the perturbed ones count as the loop
    # A window already from the closed loop stays flagged.
    looped = perturb_buffers(batch | {"buffer_loop": torch.ones(b)}, data, torch.Generator())
    assert bool((looped["buffer_loop"] == 1).all())
    newest, oldest = out["s_buffer"][moved, -1], out["s_buffer"][moved, 0]
    # newest = 0.1 (offset + drift): std 0.1·√2; oldest = 0.1 (offset + drift / m).
    assert float(newest.std()) == pytest.approx(0.1 * 2**0.5, rel=0.05)
    assert float(oldest.std()) == pytest.approx(0.1 * (1 + 1 / m**2) ** 0.5, rel=0.05)
    assert float(out["sdot_buffer"][moved].std()) == pytest.approx(0.5, rel=0.05)


def test_mix_loop_buffers():
    """About the configured share of windows read the loop's buffers, the others the truth,
    and exactly those are flagged as the loop; the loop buffers do not reach the network."""
    from pinkp.augment import mix_loop_buffers

    b, m, n = 4000, 9, 31
    batch = {
        "s_buffer": torch.zeros(b, m, n),
        "sdot_buffer": torch.zeros(b, m, n),
        "s_buffer_loop": torch.ones(b, m, n),
        "sdot_buffer_loop": 2 * torch.ones(b, m, n),
        "s": torch.ones(b, 60, n),
    }
    out = mix_loop_buffers(batch, 0.3, torch.Generator().manual_seed(2))
    assert not any(k.endswith("_buffer_loop") for k in out)
    picked = out["s_buffer"][:, 0, 0] == 1
    assert torch.equal(out["buffer_loop"] == 1, picked)
    assert abs(float(picked.float().mean()) - 0.3) < 0.03
    assert torch.equal(out["sdot_buffer"][:, 0, 0] == 2, picked)  # s and ṡ from the same loop
    assert bool((out["s_buffer"] == picked[:, None, None].float()).all())


def test_frozen_windows_are_a_person_at_rest(train_set):
    """About the configured share of windows shows the current frame's posture held, past
    and future, with every rate and free acceleration zero and the buffer counted as ground
    truth; the others are untouched; and a frozen window is still a consistent recording:
    the physics losses vanish at its (held) ground truth."""
    from pinkp.augment import freeze_windows

    batch = train_set[torch.arange(0, len(train_set), max(1, len(train_set) // 400))]
    b = len(batch["s"])
    out = freeze_windows(
        batch | {"buffer_loop": torch.ones(b)}, 0.5, torch.Generator().manual_seed(3)
    )
    frozen = (out["sdot"] == 0).all(-1).all(-1)
    assert abs(float(frozen.float().mean()) - 0.5) < 0.1
    for key in ("acc", "sdot_buffer", "sdot", "base_twist", "link_v", "sdot_context"):
        assert float(out[key][frozen].abs().max()) == 0.0
    current = {k: batch[k][:, 0] for k in ("s", "base_pose", "link_p", "link_R", "s_context")}
    current |= {"s_buffer": batch["s"][:, 0], "ori": batch["ori"][:, -1]}
    for key, value in current.items():
        held = value[frozen].unsqueeze(1).expand_as(out[key][frozen])
        assert torch.equal(out[key][frozen], held), key
    for key in batch:
        assert torch.equal(out[key][~frozen], batch[key][~frozen]), key
    assert torch.equal(out["buffer_loop"], (~frozen).float())
    l_fk, l_dk = PhysicsLoss.for_dataset(train_set)(
        {k: v[frozen] for k, v in out.items()},
        out["s"][frozen].double(),
        out["sdot"][frozen].double(),
    )
    assert float(l_fk) < 1e-10 and float(l_dk) < 1e-10
    assert freeze_windows(batch, 0.0, torch.Generator()) is batch


def test_frozen_windows_stand_still_in_postures_near_their_own(train_set, clean_dataset):
    """With ``StillPostures``, a frozen window's person holds a posture near the recorded
    one: each predicted joint moved by about the spread times its training std (within the
    joint limits), the buffer and every future step in it; the IMU orientations those of
    the new posture, by the forward kinematics of the subject's full 66-DoF URDF (the clean
    dataset's IMUs have no noise, so they equal their sensor frames); the physics losses
    still vanish at the window's ground truth (the link poses moved with it)."""
    from pinkp.augment import StillPostures, freeze_windows
    from pinkp.body import sensor_frame
    from pinkp.dataset import schema

    batch = train_set[torch.arange(0, len(train_set), max(1, len(train_set) // 400))]
    spread = 0.5
    out = freeze_windows(
        batch, 0.5, torch.Generator().manual_seed(3), StillPostures(train_set, spread)
    )
    frozen = (out["sdot"] == 0).all(-1).all(-1)
    assert frozen.any()
    moved = (out["s"][frozen, 0] - batch["s"][frozen, 0]).double()
    std = torch.as_tensor(train_set.normalization.s[1])
    ratio = float((moved / std).std())
    assert 0.35 < ratio < 0.55, ratio  # a little under 0.5: the joint limits clip some draws
    for key in ("s", "s_buffer"):
        held = out[key][frozen][:, :1].expand_as(out[key][frozen])
        assert torch.equal(out[key][frozen], held), key
    assert torch.equal(out["s_buffer"][frozen, 0], out["s"][frozen, 0])
    manifest = schema.read_manifest(clean_dataset)
    urdf = clean_dataset / manifest["subjects"][0]["urdf"]
    full = KinematicModel.from_urdf(urdf)
    assert set(out["subject"].tolist()) == {0}
    rows = frozen.nonzero().squeeze(1)
    q = np.zeros((len(rows), full.dofs))
    names = list(full.joint_names)
    for i, joint in enumerate(train_set.joints):
        q[:, names.index(joint)] = out["s"][rows, 0, i].double().numpy()
    for i, joint in enumerate(train_set.context_joints):
        if joint in names:
            q[:, names.index(joint)] = out["s_context"][rows, 0, i].numpy()
    frames = [sensor_frame(full, link) for link in train_set.imu_links]
    R = full.forward_kinematics(frames, out["base_pose"][rows, 0].numpy(), q)[..., :3, :3]
    ori = out["ori"][rows].double().unflatten(-1, (3, 3)).numpy()  # (R, W, I, 3, 3)
    assert np.abs(ori - R[:, None]).max() < 1e-5
    l_fk, l_dk = PhysicsLoss.for_dataset(train_set)(
        {k: v[frozen] for k, v in out.items()},
        out["s"][frozen].double(),
        out["sdot"][frozen].double(),
    )
    assert float(l_fk) < 1e-10 and float(l_dk) < 1e-10
    for key in batch:
        assert torch.equal(out[key][~frozen], batch[key][~frozen]), key


def test_training_on_closed_loop_buffers(clean_dataset, tmp_path):
    """With closed_loop_fraction, the epochs from closed_loop_from on run the training
    sequences in closed loop first, and the windows then carry that loop's buffers: ground
    truth for a sequence's first M-1 frames, the loop's first steps after that."""
    from pinkp.closed_loop import closed_loop_predictions, closed_loop_states

    toml = _tiny_config(clean_dataset, tmp_path / "t.toml", epochs=2)
    text = toml.read_text().replace(
        "stride = 30\n",
        'stride = 30\nclosed_loop_fraction = 0.5\nclosed_loop_mode = "predicted"\n'
        "closed_loop_from = 2\n",
    )
    toml.write_text(text)
    config = Config.load(toml)
    trainer = Trainer(config, tmp_path / "out", progress=False)
    trainer.roll_out()  # before epoch 1: nothing yet
    assert "s_buffer_loop" not in trainer.train_set[torch.arange(2)]
    trainer.run()
    w = trainer.train_set[torch.arange(len(trainer.train_set))]
    assert "s_buffer_loop" in w
    # The loop as closed_loop_states gives it, and as closed_loop_predictions sees it.
    trainer.net.eval()
    ds = trainer.train_set
    s, sdot = closed_loop_states(trainer.net, ds, "predicted")
    truth = ds.frames("s")
    first = 0
    for _, _, record in ds.records:
        np.testing.assert_array_equal(s[first : first + 9].numpy(), truth[first : first + 9])
        first += record["frames"]
    assert first == len(s) and float((s - truth).abs().max()) > 0
    step1, _, _ = closed_loop_predictions(trainer.net, ds, "predicted", (1,))
    ends = ds._ends
    torch.testing.assert_close(s[ends], step1[:, 0], rtol=0, atol=1e-6)
    with pytest.raises(InputError, match="loop buffers must be"):
        ds.set_loop_buffers(s[:-1], sdot)
    bad = tmp_path / "bad.toml"
    for line, message in (
        ("closed_loop_fraction = 1.5", "closed_loop_fraction"),
        ("still_fraction = -0.1", "still_fraction must be in"),
        ("still_posture_spread = -0.1", "still_posture_spread must be >= 0"),
        ("buffer_noise_fraction = 2.0", "buffer_noise_fraction must be in"),
        ('closed_loop_mode = "truth"', "closed_loop_mode"),
        ("closed_loop_from = 0", "closed_loop_from"),
        ("closed_loop_period = 0", "closed_loop_period must be an integer >= 1"),
        ("closed_loop_period = 1.5", "closed_loop_period must be int"),
    ):
        bad.write_text(f"[data]\n{line}\n")
        with pytest.raises(InputError, match=message):
            Config.load(bad)


def test_closed_loop_period_rolls_the_sequences_out_in_turn(clean_dataset, tmp_path):
    """``closed_loop_period = 2``: the first rollout covers every training sequence; then
    before each epoch the sequences of that epoch's turn (every other one) are rolled out again
    with the current network, exactly as a full rollout would give them, and the others keep
    their buffers of the rollout before."""
    from pinkp.closed_loop import closed_loop_buffers, concatenate_buffers

    toml = _tiny_config(clean_dataset, tmp_path / "t.toml", epochs=3)
    toml.write_text(
        toml.read_text().replace(
            "stride = 30\n",
            'stride = 30\nclosed_loop_fraction = 0.5\nclosed_loop_mode = "predicted"\n'
            "closed_loop_from = 2\nclosed_loop_period = 2\n",
        )
    )
    trainer = Trainer(Config.load(toml), tmp_path / "out", progress=False)
    ds, count = trainer.train_set, len(trainer.train_set.records)
    assert count >= 4

    def run_epoch():  # one epoch as Trainer.run does it: roll out, then train
        trainer.roll_out()
        trainer.train_epoch()
        trainer.epoch += 1

    run_epoch()  # epoch 1: before closed_loop_from, no rollout
    assert not trainer._loop_runs
    run_epoch()  # epoch 2: the first rollout, every sequence
    before = dict(trainer._loop_runs)
    assert sorted(before) == list(range(count))
    full = closed_loop_buffers(trainer.average, ds, "predicted")  # all, with today's network
    trainer.roll_out()  # epoch 3: turn 1, the odd sequences again
    after = trainer._loop_runs
    for i in range(count):
        if i % 2:  # rolled out again with the network after epoch 2's training
            np.testing.assert_array_equal(after[i][0], full[i][0])
            assert not np.array_equal(after[i][0], before[i][0])
        else:
            assert after[i] is before[i]
    s, _ = concatenate_buffers([after[i] for i in range(count)])
    assert torch.equal(ds._loop[0], s)  # what the windows read their loop buffers from
