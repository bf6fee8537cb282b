"""The lazy WindowDataset (pinkp.dataset.lazy): the same windows, batches, frames and loop
buffers as the in-memory one, bitwise; its cache reused, converted again when its inputs change
or it is damaged; the streaming normalisation statistics equal to the in-memory ones."""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

from pinkp.dataset import lazy
from pinkp.dataset.windows import STATISTICS, WindowDataset, compute_statistics, schema
from pinkp.errors import DatasetError, InputError
from pinkp.humanmodel import human_urdf
from pinkp.synth.generate import generate

M, K = 10, 60


def assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    """The same keys in the same order, each the same dtype, shape and bits."""
    assert list(a) == list(b)
    for key in a:
        assert a[key].dtype == b[key].dtype, key
        assert a[key].shape == b[key].shape, key
        assert torch.equal(a[key], b[key]), key


def assert_same_dataset(eager: WindowDataset, lazy_set: WindowDataset) -> None:
    assert len(eager) == len(lazy_set) > 0
    assert eager.context_joints == lazy_set.context_joints
    assert eager.loss_joints == lazy_set.loss_joints and eager.subjects == lazy_set.subjects
    torch.testing.assert_close(eager._ends, lazy_set._ends, rtol=0, atol=0)
    everything = torch.arange(len(eager))
    for index in everything.split(700):
        assert_same(eager[index], lazy_set[index])
    for index in (
        0,
        len(eager) - 1,
        [3, 1, 3],
        slice(2, 40, 7),
        everything[:0],
        everything[None, :5],
    ):
        assert_same(eager[index], lazy_set[index])


def copy_dataset(source: Path, target: Path) -> Path:
    """A copy of a dataset folder without its window cache."""
    shutil.copytree(source, target, ignore=shutil.ignore_patterns(".cache"))
    return target


def cache_files(folder: Path) -> list[Path]:
    return sorted((folder / ".cache").rglob("*.rows"))


@pytest.fixture(scope="module")
def dataset(clean_dataset, tmp_path_factory) -> Path:
    """A private copy of the clean dataset, so this module's caches start empty."""
    return copy_dataset(clean_dataset, tmp_path_factory.mktemp("lazy") / "ds")


@pytest.fixture(scope="module")
def eager(dataset) -> WindowDataset:
    return WindowDataset(dataset, "train", window=M, horizon=K, stride=2)


@pytest.fixture(scope="module")
def lazy_train(dataset, eager) -> WindowDataset:
    return WindowDataset(dataset, "train", window=M, horizon=K, stride=2, lazy=True)


def test_lazy_windows_equal_the_in_memory_ones_bitwise(dataset, eager, lazy_train):
    assert eager.context_joints  # the synthetic people move their context joints
    assert_same_dataset(eager, lazy_train)
    assert lazy_train._data is None  # no whole-dataset tensor
    for split, stride in (("val", 1), ("test", 7)):
        assert_same_dataset(
            WindowDataset(dataset, split, window=M, horizon=K, stride=stride),
            WindowDataset(dataset, split, window=M, horizon=K, stride=stride, lazy=True),
        )


def test_the_same_batches_for_the_same_shuffled_indices(eager, lazy_train):
    """As the trainer draws them: a permutation from a seeded generator, split in batches."""
    order = torch.randperm(len(eager), generator=torch.Generator().manual_seed(7))
    for index in order.split(256)[:6]:
        assert_same(eager[index], lazy_train[index])
    loader = torch.utils.data.DataLoader(
        lazy_train, batch_size=8, sampler=order[:16].tolist(), collate_fn=lambda b: b
    )
    for index, batch in zip(order[:16].split(8), loader, strict=True):
        assert_same(eager[index], batch)


def test_frames_of_every_array(eager, lazy_train):
    for key in ("acc", "ori", "s", "sdot", "base_pose", "link_R", "s_context", "sdot_context"):
        a, b = eager.frames(key), lazy_train.frames(key)
        assert a.dtype == b.dtype and torch.equal(a, b), key
    with pytest.raises(InputError, match="no array 'nope'"):
        lazy_train.frames("nope")
    # One sequence at a time: the slices of the whole, in the dataset's order.
    first = 0
    for i, (_, _, record) in enumerate(lazy_train.records):
        for key in ("s", "s_context"):
            part = lazy_train.frames(key, i)
            assert torch.equal(part, eager.frames(key, i)), key
            assert torch.equal(part, eager.frames(key)[first : first + record["frames"]]), key
        first += record["frames"]
    with pytest.raises(InputError, match="sequence 99"):
        eager.frames("s", 99)


def test_loop_buffers(dataset, eager):
    lazy_set = WindowDataset(dataset, "train", window=M, horizon=K, stride=2, lazy=True)
    s = eager.frames("s").double() + torch.linspace(0, 1, len(eager.frames("s")))[:, None]
    sdot = -2.0 * eager.frames("sdot")
    index = torch.randperm(len(eager), generator=torch.Generator().manual_seed(1))[:500]
    try:
        for target in (eager, lazy_set):
            target.set_loop_buffers(s, sdot)
        assert "s_buffer_loop" in lazy_set[index]
        assert_same(eager[index], lazy_set[index])
        assert_same(eager[3], lazy_set[3])
        # The lazy dataset keeps them on disk, not the tensors it was given.
        assert isinstance(lazy_set._loop, lazy.LoopBuffers)
        with pytest.raises(InputError, match="loop buffers must be"):
            lazy_set.set_loop_buffers(s[:-1], sdot[:-1])
        with pytest.raises(InputError, match="cannot be sent to another process"):
            pickle.dumps(lazy_set)
        before = lazy_set[index]
        for target in (eager, lazy_set):
            target.set_loop_buffers(s + 1, sdot)  # replaced
        assert_same(eager[index], lazy_set[index])
        assert not torch.equal(before["s_buffer_loop"], lazy_set[index]["s_buffer_loop"])
        for target in (eager, lazy_set):
            target.set_loop_buffers(None, None)
        assert_same(eager[index], lazy_set[index])
        assert "s_buffer_loop" not in lazy_set[index]
    finally:
        eager.set_loop_buffers(None, None)


def test_a_lazy_dataset_travels_to_another_process(eager, lazy_train):
    copy = pickle.loads(pickle.dumps(lazy_train))
    index = torch.arange(0, len(eager), 97)
    assert_same(eager[index], copy[index])


def test_several_folders_and_row_layouts(tmp_path_factory):
    """Two folders (equal subject names), the second's subject with a 48-DoF model: fewer
    context joints, another row layout, its windows' context columns placed among the first's."""
    root = tmp_path_factory.mktemp("multi")
    tasks = ("forward_walking_normal", "side_stepping")
    folders = [
        generate(
            root / name,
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
        for name, seed in (("a", 1), ("b", 2))
    ]
    manifest = schema.read_manifest(folders[1])
    subject = next(s for s in manifest["subjects"] if s["split"] == "train")
    (folders[1] / subject["urdf"]).write_text(
        human_urdf(subject["height"], subject["mass"], dofs=48)
    )
    for split in ("train", "val"):
        eager = WindowDataset(folders, split, window=M, horizon=K, stride=3)
        lazy_set = WindowDataset(folders, split, window=M, horizon=K, stride=3, lazy=True)
        assert_same_dataset(eager, lazy_set)
        if split == "train":
            assert len(lazy_set._layouts) == 2 and len(lazy_set.loss_joints[1]) < len(
                lazy_set.loss_joints[0]
            )
            # a batch mixing both layouts, and one of the second alone
            assert len(np.unique(lazy_set._layout[lazy_set._sequence[:: len(eager) // 5]])) == 2
            second = torch.nonzero(torch.from_numpy(lazy_set._layout)[lazy_set._sequence] == 1)
            assert_same(eager[second[:, 0]], lazy_set[second[:, 0]])
    for folder in folders:
        assert cache_files(folder)  # each folder holds the cache of its own sequences


def test_the_cache_is_reused_and_converted_again_when_its_inputs_change(
    dataset, tmp_path, monkeypatch
):
    folder = copy_dataset(dataset, tmp_path / "ds")
    first = WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
    files = cache_files(folder)
    assert len(files) == len(first.records)
    stamps = {f: (f.stat().st_ino, f.stat().st_mtime_ns) for f in files}

    def no_parquet(*args, **kwargs):
        raise AssertionError("the cache was converted again")

    with monkeypatch.context() as patch:
        patch.setattr(WindowDataset, "_read", no_parquet)
        again = WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
    assert {f: (f.stat().st_ino, f.stat().st_mtime_ns) for f in files} == stamps
    index = torch.arange(len(first))
    assert_same(first[index], again[index])
    # Other joints: another cache, beside the first.
    WindowDataset(folder, "val", joints=first.joints[:5], window=M, horizon=K, lazy=True)
    assert len(cache_files(folder)) == 2 * len(files)
    # A rewritten sequence is converted again; the others are not.
    record = first.records[0][2]
    path = folder / record["file"]
    frame = pl.read_parquet(path)
    column = schema.joint_columns(first.joints[:1], "s")[0]
    frame = frame.with_columns(pl.col(column) + 0.25)
    schema.write_sequence(
        path, {c: frame[c].to_numpy() for c in frame.columns}, schema.read_metadata(path)
    )
    changed = WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
    assert_same_dataset(WindowDataset(folder, "val", window=M, horizon=K), changed)
    rows = (changed._sequence == 0).nonzero()[:, 0]
    assert not torch.equal(changed[rows]["s"], first[rows]["s"])
    assert [f.stat().st_ino == stamps[f][0] for f in files] == [
        f.name != f"{record['file']}.rows" for f in files
    ]


@pytest.mark.parametrize(
    "damage, message",
    [
        ("truncate", "is truncated"),
        ("flip", "is corrupt"),
        ("header", "damaged header|not a pinkp window cache"),
        ("empty", "is truncated: no header"),
    ],
)
def test_a_damaged_cache_file_is_converted_again(dataset, tmp_path, damage, message):
    folder = copy_dataset(dataset, tmp_path / "ds")
    eager = WindowDataset(folder, "val", window=M, horizon=K)
    WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
    path = cache_files(folder)[1]
    data = bytearray(path.read_bytes())
    header = lazy.read_header(path)
    if damage == "truncate":
        data = data[: len(data) - 1000]
    elif damage == "flip":
        data[header["offset"] + 12345] ^= 0x10
    elif damage == "header":
        data[20:30] = b"#" * 10
    else:
        data = bytearray()
    path.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match=message):
        again = WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
    assert_same_dataset(eager, again)
    lazy.check(path, lazy.read_header(path), again._store.dtypes[1].itemsize)


def test_a_cache_file_cut_while_in_use_raises(dataset, tmp_path):
    folder = copy_dataset(dataset, tmp_path / "ds")
    lazy_set = WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
    path = lazy_set._store.paths[0]
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 2)
    last = int((lazy_set._sequence == 0).nonzero()[-1, 0])
    with pytest.raises(DatasetError, match=f"{path.name} is truncated"):
        lazy_set[torch.tensor([0, last])]


def test_a_killed_conversion_leaves_no_cache_file(dataset, tmp_path, monkeypatch):
    """Killed while reading a sequence, or while its file is written: the sequences converted
    before stay, nothing of the killed one; the next construction converts the rest."""
    folder = copy_dataset(dataset, tmp_path / "ds")
    reads = []
    real_read, real_replace = WindowDataset._read, os.replace

    def read(self, path, context):
        reads.append(path)
        if len(reads) == 2:
            raise KeyboardInterrupt  # as a kill between the reads
        return real_read(self, path, context)

    def replace(source, target):
        if str(target).endswith(".rows") and len(cache_files(folder)) == 1:
            raise KeyboardInterrupt  # as a kill with the file written but not in place
        return real_replace(source, target)

    for name, patched in (("_read", read), ("replace", replace)):
        with monkeypatch.context() as patch:
            if name == "_read":
                patch.setattr(WindowDataset, "_read", patched)
            else:
                patch.setattr(os, "replace", patched)
            with pytest.raises(KeyboardInterrupt):
                WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
        files = [p for p in (folder / ".cache").rglob("*") if p.is_file()]
        assert [p.name for p in files] == [f"{reads[0].name}.rows"]
    # A temporary file of a conversion killed harder (no cleanup) is removed once an hour old.
    stale = files[0].parent / "x.parquet.rows.abc.tmp"
    stale.write_bytes(b"partial")
    os.utime(stale, (0, 0))
    lazy_set = WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
    assert not stale.exists()
    assert len(cache_files(folder)) == len(lazy_set.records)
    assert_same_dataset(WindowDataset(folder, "val", window=M, horizon=K), lazy_set)


def test_a_read_only_folder_caches_in_the_user_cache(dataset, tmp_path, monkeypatch):
    folder = copy_dataset(dataset, tmp_path / "ds")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "user"))
    real = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode: False if ".cache" in str(p) else real(p, mode)
    )
    lazy_set = WindowDataset(folder, "val", window=M, horizon=K, lazy=True)
    assert all(tmp_path / "user" / "pinkp" / "windows" in p.parents for p in lazy_set._store.paths)
    assert_same_dataset(WindowDataset(folder, "val", window=M, horizon=K), lazy_set)


def test_streaming_statistics_equal_the_in_memory_ones(dataset, tmp_path):
    folder = copy_dataset(dataset, tmp_path / "ds")
    (folder / STATISTICS).unlink()
    stats = compute_statistics(folder)
    assert json.loads((folder / STATISTICS).read_text()) == stats
    files = [folder / r["file"] for r in schema.sequences(schema.read_manifest(folder), "train")]
    frame = pl.concat([pl.read_parquet(f) for f in files])
    columns = [c for c in frame.columns if c.startswith(("imu/", "s/", "sdot/", "base/"))]
    assert sorted(stats) == sorted(columns)
    for c in columns:
        values = frame[c].to_numpy()
        scale = 1e-12 * max(1.0, float(np.abs(values).max()))
        assert stats[c]["count"] == len(values)
        np.testing.assert_allclose(stats[c]["mean"], values.mean(), rtol=1e-12, atol=scale)
        np.testing.assert_allclose(stats[c]["std"], values.std(ddof=1), rtol=1e-10, atol=scale)


def test_training_with_lazy_data_sees_the_same_batches(dataset, tmp_path):
    """``[data] lazy = true`` end to end: two epochs, the second on closed-loop buffers (the
    rollout, the loop buffers on disk, ``frames`` for its printout), the same losses to the
    last bit as with the in-memory loader."""
    from pinkp.config import Config
    from pinkp.train import Trainer

    histories = {}
    for lazy_data in (False, True):
        toml = tmp_path / f"{lazy_data}.toml"
        toml.write_text(
            f"""
[data]
folder = "{dataset}"
stride = 30
eval_stride = 60
lazy = {str(lazy_data).lower()}
closed_loop_fraction = 0.5
closed_loop_mode = "predicted"
closed_loop_from = 2
[model]
hidden = 32
trunk = 64
[optim]
epochs = 2
batch_size = 32
max_steps_per_epoch = 4
[run]
seed = 5
device = "cpu"
"""
        )
        trainer = Trainer(Config.load(toml), tmp_path / f"out{lazy_data}", progress=False)
        assert (trainer.train_set._data is None) == lazy_data
        trainer.run()
        assert "s_buffer_loop" in trainer.train_set[torch.arange(3)]
        histories[lazy_data] = [
            {k: v for k, v in record.items() if k != "seconds"} for record in trainer.history
        ]
    assert histories[True] == histories[False]
