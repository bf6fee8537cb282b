"""The learned baselines (issue 10): same inputs and outputs as PINKP, sizes within 2x of its
parameter count, causal over the window, trainable by the same trainer, saved and loaded by
the same checkpoint code, runnable in the stream (torch backend)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import PAPER_JOINTS, ROOT, fit_one_batch

from pinkp.checkpoint import load_checkpoint
from pinkp.config import Config
from pinkp.dataset.windows import NETWORK_INPUTS, WindowDataset
from pinkp.errors import InputError
from pinkp.nets import KINDS, SequenceNet, build_network, parameter_count
from pinkp.resources import default_urdf
from pinkp.runtime import Stream
from pinkp.runtime.network import pack
from pinkp.train import Trainer

BASELINES = [k for k in KINDS if k != "pinkp"]


@pytest.fixture(scope="module")
def windows(clean_dataset):
    ds = WindowDataset(clean_dataset, "train", stride=20)
    return ds, ds[torch.arange(8)]


def _net(kind: str, ds: WindowDataset, **model):
    config = Config()
    config.model.kind = kind
    for key, value in model.items():
        setattr(config.model, key, value)
    return build_network(config, PAPER_JOINTS, ds.normalization, len(ds.imu_links))


def _inputs(w):
    return [w[k] for k in NETWORK_INPUTS]


@pytest.mark.parametrize("kind", BASELINES)
def test_shapes_and_size_within_2x_of_pinkp(windows, kind):
    ds, w = windows
    net = _net(kind, ds)
    s, sdot = net(*_inputs(w))
    assert s.shape == sdot.shape == (8, ds.horizon, len(PAPER_JOINTS))
    ratio = parameter_count(net) / parameter_count(_net("pinkp", ds))
    assert 0.5 <= ratio <= 2.0, ratio


@pytest.mark.parametrize("kind", BASELINES)
def test_causal_over_the_window(windows, kind):
    """Perturbing frame j's inputs changes no token feature before j, and does change j's."""
    ds, w = windows
    torch.manual_seed(0)
    net = _net(kind, ds).eval()
    assert isinstance(net, SequenceNet)
    inputs = _inputs(w)
    with torch.no_grad():
        base = net.features(net.standard_scores(*inputs))
        for j in (3, ds.window - 2):
            moved = [x.clone() for x in inputs]
            moved[0][:, j] += 5.0  # acc of frame j
            moved[2][:, j] += 0.5  # the buffered state of frame j
            out = net.features(net.standard_scores(*moved))
            torch.testing.assert_close(out[:, :j], base[:, :j], rtol=0, atol=1e-6)
            assert (out[:, j] - base[:, j]).abs().max() > 1e-3


def test_without_buffer_the_buffer_is_ignored(windows):
    ds, w = windows
    net = _net("tcn", ds, use_buffer=False).eval()
    a = net(*_inputs(w))[0]
    inputs = _inputs(w)
    inputs[2], inputs[3] = torch.randn_like(inputs[2]), torch.randn_like(inputs[3])
    torch.testing.assert_close(net(*inputs)[0], a)


def test_unknown_kind_is_an_input_error(windows):
    with pytest.raises(InputError, match="kind must be one of"):
        _net("gru", windows[0])


@pytest.mark.parametrize("kind", BASELINES)
def test_trainer_reduces_the_loss_and_the_checkpoint_round_trips(clean_dataset, tmp_path, kind):
    config = Config()
    config.model.kind = kind
    config.data.folder = str(clean_dataset)
    config.data.stride, config.data.eval_stride = 30, 60
    config.optim.epochs, config.optim.batch_size, config.optim.max_steps_per_epoch = 1, 32, 2
    config.loss.fk = config.loss.dk = 0.0
    config.run.device = "cpu"
    trainer = Trainer(config, tmp_path / kind, progress=False)
    first, last = fit_one_batch(trainer, 25)
    assert last < 0.5 * first
    trainer.run()
    net, state = load_checkpoint(tmp_path / kind / "best.pt")
    assert type(net) is type(trainer.net) and state["config"]["model"]["kind"] == kind
    trainer.average.eval()  # the saved network: the weights' moving average ([optim] ema)
    w = trainer.val_set[torch.arange(4)]
    with torch.no_grad():
        torch.testing.assert_close(net(*_inputs(w))[0], trainer.average(*_inputs(w))[0])
    if kind == "tcn":  # the evaluation CLI names the methods by the kind
        out = tmp_path / "eval.json"
        cmd = [sys.executable, "-m", "pinkp.evaluate", "--checkpoint", tmp_path / kind / "best.pt",
               "--stride", "60", "--buffer", "predicted", "--json", out]  # fmt: skip
        done = subprocess.run(list(map(str, cmd)), cwd=ROOT, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        methods = next(iter(json.loads(out.read_text())["tasks"].values()))
        assert set(methods) == {
            "tcn_predicted",
            "tcn_predicted_own_hold",
            "hold",
            "constant_velocity",
        }


def test_a_baseline_streams_through_the_torch_backend(windows, tmp_path):
    """Stream picks the torch backend for a baseline; the first step's prediction is the
    network's own on the stream's window (rest buffer, the first frame standing for the
    history)."""
    ds, w = windows
    torch.manual_seed(1)
    net = _net("lstm", ds).eval()
    with pytest.raises(InputError, match="packs PINKP only"):
        pack(net)
    from pinkp.kinematics import KinematicModel

    model = KinematicModel.from_urdf(default_urdf(), joints=PAPER_JOINTS)
    # One frame stands for the whole window, a window without motion: no still gate here.
    stream = Stream(net, ds.imu_links, model, refine=None, still=False)
    assert stream.backend == "torch"
    acc = w["acc"][0, -1].double().numpy()
    ori = w["ori"][0, -1].double().numpy().reshape(-1, 3, 3)
    pred = stream.step(acc, ori, t=0.0)
    m, n = ds.window, len(PAPER_JOINTS)
    with torch.no_grad():
        s, _ = net(
            torch.from_numpy(np.repeat(acc[None], m, 0)).float()[None],
            torch.from_numpy(np.repeat(ori.reshape(-1, 9)[None], m, 0)).float()[None],
            torch.zeros(1, m - 1, n),
            torch.zeros(1, m - 1, n),
        )
    np.testing.assert_allclose(pred.s, s[0].numpy(), atol=1e-5)
