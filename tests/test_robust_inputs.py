"""Robust network inputs: standard deviations floored at physical scales, inputs clipped, and
the out-of-distribution score that evaluate reports."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import GAMES105

from pinkp.body import IMU_LINKS, PAPER_JOINTS
from pinkp.dataset import schema
from pinkp.dataset.windows import NETWORK_INPUTS, WindowDataset
from pinkp.evaluate import evaluate
from pinkp.mocap.importer import import_recordings
from pinkp.nets import INPUT_CLIP, OOD_K, OOD_WINDOW, PINKP
from pinkp.normalization import STD_FLOORS, Normalization


def _statistics(std: float) -> dict:
    columns = [
        c for link in IMU_LINKS for key in ("acc", "R") for c in schema.imu_columns(link)[key]
    ]
    columns += schema.joint_columns(PAPER_JOINTS, "s") + schema.joint_columns(PAPER_JOINTS, "sdot")
    return {c: {"mean": 0.0, "std": std} for c in columns}


def test_constant_training_inputs_get_the_physical_floors():
    norm = Normalization.from_statistics(_statistics(0.0), PAPER_JOINTS, IMU_LINKS)
    for kind in ("acc", "ori", "s", "sdot"):
        assert np.all(getattr(norm, kind)[1] == STD_FLOORS[kind]), kind
    wide = Normalization.from_statistics(_statistics(3.0), PAPER_JOINTS, IMU_LINKS)
    assert np.all(wide.s[1] == 3.0)  # a real spread is kept


def _window(batch: int = 4, scale: float = 0.0, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    n = len(PAPER_JOINTS)
    shapes = ((10, 5, 3), (10, 5, 9), (9, n), (9, n))
    return [scale * torch.randn(batch, *shape, generator=g) for shape in shapes]


def test_far_inputs_are_clipped_and_scored_out_of_distribution():
    torch.manual_seed(0)
    norm = Normalization.from_statistics(_statistics(1.0), PAPER_JOINTS, IMU_LINKS)
    net = PINKP(PAPER_JOINTS, norm, horizon=5).eval()
    acc, ori, s, sdot = _window()
    far = acc.clone()
    far[:, :, 0, 0] = 1e6  # one axis of one IMU, a million training standard deviations away
    at_clip = acc.clone()
    at_clip[:, :, 0, 0] = INPUT_CLIP
    with torch.no_grad():
        clipped = net(far, ori, s, sdot)
        reference = net(at_clip, ori, s, sdot)
    for a, b in zip(clipped, reference, strict=True):
        assert torch.isfinite(a).all()
        torch.testing.assert_close(a, b)
    features = 10 * 5 * 3 + 10 * 5 * 9 + 2 * 9 * len(PAPER_JOINTS)
    assert torch.all(net.ood_score(acc, ori, s, sdot) == 0)
    expected = 10 / features  # the 10 time steps of that one axis
    torch.testing.assert_close(net.ood_score(far, ori, s, sdot), torch.full((4,), expected))
    beyond = [x + 2 * OOD_K for x in (acc, ori, s, sdot)]
    assert torch.all(net.ood_score(*beyond) == 1)


@pytest.fixture(scope="module")
def real_walks(tmp_path_factory):
    out, _ = import_recordings(
        "bvh",
        sorted(GAMES105.glob("walk*.bvh")),
        tmp_path_factory.mktemp("real") / "ds",
        split="test",
        task="walk",
        progress=False,
    )
    return out


def test_evaluate_reports_the_out_of_distribution_windows(clean_dataset, real_walks):
    """A network normalised with synthetic statistics sees no window of its own test subjects
    as out of distribution; on a real recording, evaluate reports the share of features and
    windows that the network's own score gives, and a recording pushed far from the training
    data (accelerations x 6) is reported as such."""
    train = WindowDataset(clean_dataset, "train", stride=30)
    net = PINKP(train.joints, train.normalization).eval()
    own = evaluate(net, WindowDataset(clean_dataset, "test", stride=30), torch.device("cpu"))
    windows = WindowDataset(real_walks, "test", stride=10)
    real = evaluate(net, windows, torch.device("cpu"))
    assert set(own["ood"]) == set(own["tasks"]) and set(real["ood"]) == {"walk"}
    assert all(o["windows"] == 0 for o in own["ood"].values())
    w = windows[torch.arange(len(windows))]
    inputs = [w[k] for k in NETWORK_INPUTS]
    score = net.ood_score(*inputs)
    assert real["ood"]["walk"]["features"] == pytest.approx(float(score.mean()), rel=1e-6)
    assert real["ood"]["walk"]["windows"] == pytest.approx(
        float((score > OOD_WINDOW).float().mean())
    )
    far = net.ood_score(6 * inputs[0], *inputs[1:])
    assert float(far.mean()) > 10 * float(score.mean()) and bool((far > OOD_WINDOW).any())
