"""``[model] buffer_reader = "gru"``: PINKP reading its joint-state buffer with a GRU over the
buffered steps instead of the paper's time-flattened dense blocks (issue 29). Built from the
config, trained by the same trainer with the closed-loop rollouts, saved and loaded, run in the
stream and the closed loop through the torch backend (the Rust network packs the dense reader
only), and reading the buffer as an ordered trajectory."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import PAPER_JOINTS, fit_one_batch

from pinkp.body import task_links
from pinkp.checkpoint import load_checkpoint
from pinkp.closed_loop import closed_loop_predictions
from pinkp.config import Config
from pinkp.dataset.windows import NETWORK_INPUTS, WindowDataset
from pinkp.errors import InputError
from pinkp.kinematics import refinement_model
from pinkp.nets import PINKP, build_network, parameter_count
from pinkp.runtime import Stream
from pinkp.runtime.network import default_backend, pack, packable
from pinkp.train import Trainer


@pytest.fixture(scope="module")
def windows(clean_dataset):
    ds = WindowDataset(clean_dataset, "train", stride=20)
    return ds, ds[torch.arange(8)]


def _net(ds: WindowDataset, **model) -> PINKP:
    config = Config()
    for key, value in model.items():
        setattr(config.model, key, value)
    return build_network(config, PAPER_JOINTS, ds.normalization, len(ds.imu_links))


def _inputs(w):
    return [w[k] for k in NETWORK_INPUTS]


def test_gru_reader_shapes_size_and_backend(windows):
    ds, w = windows
    gru, dense = _net(ds, buffer_reader="gru"), _net(ds)
    assert gru.buffer_reader == "gru" and not hasattr(gru, "s_in")
    s, sdot = gru.eval()(*_inputs(w), loop=True)
    assert s.shape == sdot.shape == (8, ds.horizon, len(PAPER_JOINTS))
    assert torch.isfinite(s).all() and torch.isfinite(sdot).all()
    # A smaller network than the dense reader's (one GRU in place of two wide dense blocks).
    assert 0.5 < parameter_count(gru) / parameter_count(dense) < 1.0
    assert packable(dense) and not packable(gru)
    assert default_backend(dense) == "rust" and default_backend(gru) == "torch"
    with pytest.raises(InputError, match="dense buffer reader only"):
        pack(gru)


def test_unknown_reader_is_an_input_error(windows):
    with pytest.raises(InputError, match="buffer_reader must be one of"):
        _net(windows[0], buffer_reader="lstm")


def test_the_gru_reads_the_buffer_in_time_order(windows):
    """Its feature is a function of the buffered steps in order: the same steps reversed give
    another feature, and changing the newest step moves the feature more than changing the
    oldest by as much (an untrained GRU's state forgets: each step scales the past by its
    update gate)."""
    ds, w = windows
    torch.manual_seed(0)
    net = _net(ds, buffer_reader="gru", buffer_source=False).eval()
    scores = [x.clamp(-8, 8) for x in net.standard_scores(*_inputs(w))]
    with torch.no_grad():
        base = net._read_buffer(*scores[2:])[0]
        flipped = net._read_buffer(scores[2].flip(1), scores[3].flip(1))[0]
        assert (flipped - base).abs().max() > 1e-3
        moved = {}
        for step in (0, -1):
            s = scores[2].clone()
            s[:, step] += 1.0
            moved[step] = (net._read_buffer(s, scores[3])[0] - base).norm(dim=-1)
    assert (moved[-1] > moved[0]).float().mean() > 0.9


def test_a_measured_buffer_anchors_the_gru_network_too(windows):
    """With ``buffer_source`` and a measured buffer (``loop=False``), the first predicted step
    is the buffer's last step moved on by its last difference, as for the dense reader."""
    ds, w = windows
    net = _net(ds, buffer_reader="gru").eval()
    with torch.no_grad():
        s, _ = net(*_inputs(w), loop=False)
        looped, _ = net(*_inputs(w), loop=True)
    buffer = w["s_buffer"]
    torch.testing.assert_close(s[:, 0], 2 * buffer[:, -1] - buffer[:, -2], atol=1e-5, rtol=0)
    assert (looped[:, 0] - s[:, 0]).abs().max() > 1e-4  # the flag is read
    # In training, a network predicting from the mean learns its own first step everywhere:
    # unanchored, and the anchor is that output shifted by its first step's difference.
    with torch.no_grad():
        raw, _ = net.train()(*_inputs(w), loop=False)
    assert (raw[:, 0] - s[:, 0]).abs().max() > 1e-4
    shift = raw[:, :1] - (2 * buffer[:, -1:] - buffer[:, -2:-1])
    torch.testing.assert_close(raw - shift, s, atol=1e-5, rtol=0)


def test_gradients_reach_the_gru_in_float64(windows):
    ds, w = windows
    net = _net(ds, buffer_reader="gru").double()
    inputs = [x.double() for x in _inputs(w)][:4]
    inputs[2] = inputs[2][:2].requires_grad_()
    inputs = [inputs[0][:2], inputs[1][:2], inputs[2], inputs[3][:2]]

    def f(s_buffer):
        return net(inputs[0], inputs[1], s_buffer, inputs[3], loop=True)[0][:, :3, :4]

    assert torch.autograd.gradcheck(f, (inputs[2],), eps=1e-6, atol=1e-5)
    f(inputs[2]).sum().backward()
    assert all(p.grad is not None for p in net.buffer_in.parameters())


def test_trained_saved_loaded_streamed_and_run_in_closed_loop(clean_dataset, tmp_path):
    """The trainer trains the GRU network, the checkpoint rebuilds it, ``Stream`` runs it in
    torch, and a closed-loop rollout (the torch loop the training's rollouts use) starts from
    the true start and buffers the stream's own refined first steps."""
    config = Config()
    config.model.buffer_reader = "gru"
    config.data.folder = str(clean_dataset)
    config.data.stride, config.data.eval_stride = 30, 60
    config.data.closed_loop_fraction = 0.0  # the rollout is tested below, on one sequence
    config.optim.epochs, config.optim.batch_size, config.optim.max_steps_per_epoch = 1, 32, 3
    config.run.device = "cpu"
    trainer = Trainer(config, tmp_path / "gru", progress=False)
    first, last = fit_one_batch(trainer, 20)
    assert last < 0.7 * first
    trainer.run()
    net, state = load_checkpoint(tmp_path / "gru" / "best.pt")
    assert isinstance(net, PINKP) and net.buffer_reader == "gru"
    assert state["config"]["model"]["buffer_reader"] == "gru"

    # One test sequence in closed loop (the torch loop the training's rollouts use) and
    # through a stream: the same predictions, the same refinement (the same Rust core).
    task = "forward_walking_normal"
    ds = WindowDataset(clean_dataset, "test", stride=1, tasks=[task])
    s, sdot, fallbacks = closed_loop_predictions(net, ds, "refined", (1, 30))
    links = task_links(task, ds.locomotion_tasks)
    model = refinement_model(ds.subject_urdfs[0], ds.joints, net.held_joints)
    stream = Stream(net, ds.imu_links, model, refine_links=links)
    assert stream.backend == "torch"
    folder, _, record = ds.records[0]
    preds = list(stream.replay(folder / record["file"]))
    assert len(s) == len(ds) == len(preds) - ds.horizon + 1 and fallbacks == 0
    for w in (0, len(ds) // 2, len(ds) - 1):
        for j, step in enumerate((1, 30)):
            np.testing.assert_allclose(preds[w].s[step - 1], s[w, j].numpy(), atol=1e-5)
            np.testing.assert_allclose(preds[w].sdot[step - 1], sdot[w, j].numpy(), atol=1e-4)
    assert all(p.refined for p in preds)
