"""Several dataset folders in one run: windows of all, subjects kept apart per folder, each
with its own URDF, statistics pooled over the union of the training splits (checked against
numpy on the concatenated data), the manifests' own locomotion tasks, and a tiny training run
on two folders that the evaluation then covers, or a folder it never saw (test split only)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch
from conftest import ROOT

from pinkp.body import LOSS_LINKS
from pinkp.config import Config
from pinkp.dataset.windows import (
    STATISTICS,
    WindowDataset,
    combine_statistics,
    schema,
    training_statistics,
)
from pinkp.errors import InputError
from pinkp.evaluate import evaluation_joints
from pinkp.losses import link_mask
from pinkp.synth.generate import generate
from pinkp.train import epoch_order

A_TASKS = ("forward_walking_normal", "forward_walking_waving_arms")
B_TASKS = ("side_stepping", "forward_walking_waving_arms")
SIDEWAYS = "walk-sideways"  # folder b's own name for side stepping, a locomotion task


def tiny(folder: Path, seed: int, tasks: tuple[str, ...]) -> Path:
    return generate(
        folder,
        train_subjects=1,
        minutes_per_task=0.05,
        seed=seed,
        noise=None,
        val_subjects=1,
        test_subjects=1,
        eval_minutes_per_task=0.05,
        tasks=tasks,
        progress=False,
    )


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> tuple[Path, Path]:
    """Two tiny datasets whose subjects share names (S01, S02, S03); the second names its
    tasks itself, with its own locomotion list, like an imported dataset."""
    root = tmp_path_factory.mktemp("multi")
    a, b = tiny(root / "a", 1, A_TASKS), tiny(root / "b", 2, B_TASKS)
    manifest = schema.read_manifest(b)
    rename = {"side_stepping": SIDEWAYS}
    manifest["tasks"] = [rename.get(t, t) for t in manifest["tasks"]]
    manifest["locomotion_tasks"] = [SIDEWAYS]
    for record in manifest["sequences"]:
        record["task"] = rename.get(record["task"], record["task"])
    schema.write_manifest(b, manifest)
    return a, b


def _train_columns(folder: Path, column: str) -> np.ndarray:
    manifest = schema.read_manifest(folder)
    files = [folder / r["file"] for r in schema.sequences(manifest, "train")]
    return np.concatenate([pl.read_parquet(f, columns=[column])[column].to_numpy() for f in files])


def test_pooled_statistics_equal_those_of_the_concatenated_data(folders):
    stats = training_statistics(folders)
    for column in ("s/jLeftKnee_roty", "sdot/jRightHip_roty", "imu/Pelvis/acc/z", "base/p/x"):
        values = np.concatenate([_train_columns(f, column) for f in folders])
        assert stats[column]["count"] == len(values)
        assert stats[column]["mean"] == pytest.approx(values.mean(), rel=1e-10, abs=1e-12)
        assert stats[column]["std"] == pytest.approx(values.std(ddof=1), rel=1e-10)
    # each folder's normalization.json records its training frame count
    for f in folders:
        frames = sum(r["frames"] for r in schema.sequences(schema.read_manifest(f), "train"))
        assert json.loads((f / STATISTICS).read_text())["s/jLeftKnee_roty"]["count"] == frames
    # pooling is exact for uneven parts too: three slices of one array
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, 1000)
    parts = [data[:7], data[7:400], data[400:]]
    pooled = combine_statistics(
        [{"x": {"mean": p.mean(), "std": p.std(ddof=1), "count": len(p)}} for p in parts]
    )["x"]
    assert pooled["mean"] == pytest.approx(data.mean(), rel=1e-12)
    assert pooled["std"] == pytest.approx(data.std(ddof=1), rel=1e-12)


def test_windows_subjects_and_tasks_of_several_folders(folders):
    a, b = folders
    both = WindowDataset(folders, "train", stride=7)
    only_a, only_b = WindowDataset(a, stride=7), WindowDataset(b, stride=7)
    assert len(both) == len(only_a) + len(only_b)
    assert both.subjects == ("0:S01", "1:S01") and only_a.subjects == ("S01",)
    assert both.subject_urdfs == (a / "urdf" / "S01.urdf", b / "urdf" / "S01.urdf")
    assert both.tasks == (*A_TASKS, SIDEWAYS)
    assert set(both.locomotion_tasks) == {"forward_walking_normal", SIDEWAYS}
    # the windows of the second folder follow those of the first, unchanged
    i = torch.arange(len(only_b))
    w, ref = both[len(only_a) + i], only_b[i]
    torch.testing.assert_close(w["s"], ref["s"])
    torch.testing.assert_close(w["link_p"], ref["link_p"])
    assert [both.subjects[k] for k in w["subject"].tolist()] == ["1:S01"] * len(i)
    assert [both.tasks[k] for k in w["task"]] == [only_b.tasks[k] for k in ref["task"]]
    # the manifest's locomotion tasks: lower legs only in the losses, lower body in the metrics
    mask = link_mask(both.tasks, w["task"], LOSS_LINKS, both.locomotion_tasks)
    sideways = w["task"] == both.tasks.index(SIDEWAYS)
    assert sideways.any() and (~sideways).any()
    assert mask[sideways].tolist() == [[0.0, 0.0, 1.0, 1.0]] * int(sideways.sum())
    assert mask[~sideways].eq(1).all()
    assert len(evaluation_joints(both, SIDEWAYS)) == 19
    assert len(evaluation_joints(both, "forward_walking_waving_arms")) == 31
    # the subjects' models come from their own folders' URDFs (different people)
    models = both.loss_models()
    rest = np.eye(4), np.zeros(models[0].dofs)
    heights = [m.forward_kinematics(["Head"], *rest)[0, 2, 3] for m in models.values()]
    assert heights[0] != pytest.approx(heights[1])


def test_config_folders(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[data]\nfolders = ["x", "y"]\n')
    assert Config.load(path).data.folders == ["x", "y"]
    path.write_text('[data]\nfolder = "x"\nfolders = ["y"]\n')
    with pytest.raises(InputError, match="mutually exclusive"):
        Config.load(path)
    path.write_text("[data]\nfolders = [1]\n")
    with pytest.raises(InputError, match="list of strings"):
        Config.load(path)


def test_config_folder_weights(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[data]\nfolders = ["x", "y"]\nfolder_weights = [1, 2.5]\n')
    assert Config.load(path).data.folder_weights == [1.0, 2.5]
    path.write_text('[data]\nfolder = "x"\nfolder_weights = [3]\n')
    assert Config.load(path).data.folder_weights == [3.0]
    for weights, message in (
        ("[1.0]", "one weight per dataset \\(2\\)"),
        ("[1.0, 0.0]", "finite and > 0"),
        ("[1.0, -2]", "finite and > 0"),
        ("[1.0, nan]", "finite and > 0"),
        ('[1.0, "2"]', "list of numbers"),
        ("[1.0, true]", "list of numbers"),
    ):
        path.write_text(f'[data]\nfolders = ["x", "y"]\nfolder_weights = {weights}\n')
        with pytest.raises(InputError, match=message):
            Config.load(path)


def test_folder_weights_draw_each_dataset_in_proportion(folders, monkeypatch):
    """Unweighted, an epoch is a permutation of the windows; weighted, as many draws, each
    dataset's share of them its weight times its windows over the sum (a binomial: checked
    to 5 standard deviations), every draw a window of the dataset."""
    both = WindowDataset(folders, "train", stride=1)
    assert both.window_folders.tolist() == sorted(both.window_folders.tolist())
    counts = torch.bincount(both.window_folders, minlength=2).double()
    only = [len(WindowDataset(f, "train", stride=1)) for f in folders]
    assert counts.tolist() == only
    generator = torch.Generator().manual_seed(3)
    order = epoch_order(both, [], generator)
    assert sorted(order.tolist()) == list(range(len(both)))
    draws = torch.cat(
        [epoch_order(both, [1.0, 4.0], torch.Generator().manual_seed(k)) for k in range(20)]
    )
    assert len(draws) == 20 * len(both)
    share = float((both.window_folders[draws] == 1).double().mean())
    expected = float(4 * counts[1] / (counts[0] + 4 * counts[1]))
    sigma = (expected * (1 - expected) / len(draws)) ** 0.5
    assert abs(share - expected) < 5 * sigma, (share, expected)
    assert abs(expected - float(counts[1] / counts.sum())) > 20 * sigma  # it did reweigh
    # the same seed, the same epoch: a resumed run sees the same batches
    again = epoch_order(both, [1.0, 4.0], torch.Generator().manual_seed(0))
    assert torch.equal(again, draws[: len(both)])
    # more windows than torch.multinomial draws from: a clear error, not torch's
    monkeypatch.setattr("pinkp.train.MAX_WEIGHTED_WINDOWS", len(both) - 1)
    with pytest.raises(InputError, match="raise \\[data\\] stride"):
        epoch_order(both, [1.0, 4.0], generator)
    assert len(epoch_order(both, [], generator)) == len(both)


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def test_train_on_two_folders_then_evaluate_them_and_an_unseen_one(folders, tmp_path):
    a, b = folders
    root = a.parent
    config = tmp_path / "two.toml"
    config.write_text(
        """
[data]
folders = ["a", "b"]   # relative: from the working directory
folder_weights = [1, 3]
stride = 30
eval_stride = 60
[optim]
epochs = 1
batch_size = 16
max_steps_per_epoch = 3
[run]
device = "cpu"
"""
    )
    run = tmp_path / "run"
    done = _run(["pinkp.train", "--config", str(config), "--out", str(run), "--no-progress"], root)
    assert done.returncode == 0, done.stderr
    state = torch.load(run / "best.pt", weights_only=True)
    assert state["datasets"] == [str(a.resolve()), str(b.resolve())]
    assert set(state["urdf_sha256"]) == {f"{k}:S0{i}" for k in (0, 1) for i in (1, 2, 3)}
    history = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert {"fk", "dk"} <= set(history[0]["train"])

    out = tmp_path / "eval.json"
    done = _run(["pinkp.evaluate", "--checkpoint", str(run / "best.pt"), "--json", str(out)], ROOT)
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    assert set(result["tasks"]) == {*A_TASKS, SIDEWAYS}
    assert result["subjects"] == ["0:S03", "1:S03"] and len(result["datasets"]) == 2

    # a dataset the model never saw, with only a test split and no statistics
    unseen = tmp_path / "unseen"
    shutil.copytree(b, unseen)
    manifest = schema.read_manifest(unseen)
    manifest["sequences"] = [r for r in manifest["sequences"] if r["split"] == "test"]
    schema.write_manifest(unseen, manifest)
    (unseen / STATISTICS).unlink()
    out = tmp_path / "unseen.json"
    cmd = ["pinkp.evaluate", "--checkpoint", str(run / "best.pt"), "--data", str(unseen)]
    done = _run([*cmd, "--json", str(out)], ROOT)
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    assert set(result["tasks"]) == {SIDEWAYS, "forward_walking_waving_arms"}
    assert result["subjects"] == ["S03"] and not (unseen / STATISTICS).exists()
