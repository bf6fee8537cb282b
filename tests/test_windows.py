"""WindowDataset: windows match the stored frames, never cross sequences, subject-wise splits,
normalisation from the training split only, batched fetch."""

from __future__ import annotations

import json
import shutil

import numpy as np
import polars as pl
import pytest
import torch

from pinkp.body import LOSS_LINKS
from pinkp.dataset.windows import STATISTICS, WindowDataset, compute_statistics, schema
from pinkp.errors import DatasetError, DatasetNotFoundError, InputError

M, K = 10, 60


@pytest.fixture(scope="module")
def train(clean_dataset) -> WindowDataset:
    return WindowDataset(clean_dataset, "train", window=M, horizon=K)


def test_window_count_and_boundaries(clean_dataset, train):
    records = list(schema.sequences(schema.read_manifest(clean_dataset), "train"))
    assert len(train) == sum(r["frames"] - M - K + 2 for r in records)
    # Inside a window, consecutive frames are one step apart: from the buffer's end to the
    # current frame the joints move by what their velocities integrate to over 1/60 s
    # (trapezoid rule; a skipped frame would double the step).
    w = train[torch.arange(len(train))]
    step = w["s"][:, 0] - w["s_buffer"][:, -1]
    integral = 0.5 * (w["sdot"][:, 0] + w["sdot_buffer"][:, -1]) / 60
    assert (step - integral).abs().max() < 0.1 * step.abs().max()


def test_windows_match_the_parquet_frames(clean_dataset, train):
    records = list(schema.sequences(schema.read_manifest(clean_dataset), "train"))
    first = 0
    for r in records:
        frame = pl.read_parquet(clean_dataset / r["file"])
        count = r["frames"] - M - K + 2
        for i, m in ((first, M - 1), (first + count - 1, r["frames"] - K)):
            w = train[i]
            assert train.tasks[int(w["task"])] == r["task"]
            s = frame.select(schema.joint_columns(train.joints, "s")).to_numpy()
            np.testing.assert_allclose(w["s"].numpy(), s[m : m + K], atol=1e-6)
            np.testing.assert_allclose(w["s_buffer"].numpy(), s[m - M + 1 : m], atol=1e-6)
            acc = schema.read_block(frame, schema.imu_columns("LeftLowerLeg")["acc"])
            np.testing.assert_allclose(w["acc"][:, 3].numpy(), acc[m - M + 1 : m + 1], atol=1e-4)
            link = schema.read_block(frame, schema.link_columns(LOSS_LINKS[2])["p"])
            np.testing.assert_allclose(w["link_p"][:, 2].numpy(), link[m : m + K], atol=1e-5)
            base = schema.read_block(frame, schema.rotation_columns("base/R"), (3, 3))
            np.testing.assert_allclose(
                w["base_pose"][:, :3, :3].numpy(), base[m : m + K], atol=1e-6
            )
        first += count


def test_shapes_and_batched_fetch(train):
    w = train[5]
    n, imus, links = len(train.joints), len(train.imu_links), len(train.links)
    assert w["acc"].shape == (M, imus, 3) and w["ori"].shape == (M, imus, 9)
    assert w["s_buffer"].shape == (M - 1, n) and w["sdot"].shape == (K, n)
    assert w["base_pose"].shape == (K, 4, 4) and w["base_twist"].shape == (K, 6)
    assert w["link_R"].shape == (K, links, 3, 3) and w["link_v"].shape == (K, links, 6)
    batch = train.__getitems__([5, 9])
    torch.testing.assert_close(batch["ori"][0], w["ori"])
    loader = torch.utils.data.DataLoader(train, batch_size=4, shuffle=True, collate_fn=lambda b: b)
    assert next(iter(loader))["s"].shape == (4, K, n)


def test_subject_wise_splits_and_training_statistics(clean_dataset, train):
    val = WindowDataset(clean_dataset, "val", window=M, horizon=K)
    test = WindowDataset(clean_dataset, "test", window=M, horizon=K)
    assert not set(train.subjects) & set(val.subjects)
    assert not set(train.subjects) & set(test.subjects) and not set(val.subjects) & set(
        test.subjects
    )
    (clean_dataset / STATISTICS).unlink()
    stats = compute_statistics(clean_dataset)
    manifest = schema.read_manifest(clean_dataset)
    files = [clean_dataset / r["file"] for r in schema.sequences(manifest, "train")]
    column = "s/jLeftKnee_roty"
    values = pl.concat([pl.read_parquet(f, columns=[column]) for f in files])[column].to_numpy()
    assert stats[column]["mean"] == pytest.approx(values.mean())
    assert stats[column]["std"] == pytest.approx(values.std(ddof=1))
    everything = pl.concat(
        [
            pl.read_parquet(clean_dataset / r["file"], columns=[column])
            for r in manifest["sequences"]
        ]
    )
    assert stats[column]["mean"] != pytest.approx(everything[column].mean(), rel=1e-9)
    # the validation split is normalised with the training statistics
    np.testing.assert_allclose(val.normalization.s[0], train.normalization.s[0])


def _one_sequence(clean_dataset, out):
    """A dataset folder with one training sequence of ``clean_dataset`` and its subject."""
    manifest = schema.read_manifest(clean_dataset)
    record = next(schema.sequences(manifest, "train"))
    subject = next(s for s in manifest["subjects"] if s["name"] == record["subject"])
    (out / "urdf").mkdir(parents=True)
    shutil.copy(clean_dataset / record["file"], out / record["file"])
    shutil.copy(clean_dataset / subject["urdf"], out / subject["urdf"])
    manifest = {"tasks": [record["task"]], "subjects": [subject], "sequences": [record]}
    schema.write_manifest(out, manifest)
    return manifest


def test_bad_arguments(clean_dataset, tmp_path):
    with pytest.raises(InputError, match="split"):
        WindowDataset(clean_dataset, "everything")
    with pytest.raises(InputError, match="window >= 2"):
        WindowDataset(clean_dataset, window=1)
    with pytest.raises(InputError, match="no dataset folder"):
        WindowDataset([])
    with pytest.raises(InputError, match="named twice"):
        WindowDataset([clean_dataset, clean_dataset / ".." / clean_dataset.name])
    with pytest.raises(DatasetNotFoundError, match="not a pinkp dataset"):
        WindowDataset(tmp_path)
    assert issubclass(DatasetNotFoundError, FileNotFoundError)  # callers' except clauses
    with pytest.raises(DatasetError, match="no train sequences"):
        WindowDataset(clean_dataset, tasks=["juggling"])
    with pytest.raises(InputError, match="columns for an array"):
        schema.block(["a", "b"], np.zeros((4, 3)))
    with pytest.raises(InputError, match="missing metadata keys"):
        schema.write_sequence(tmp_path / "x.parquet", {"t": np.zeros(3)}, {"task": "walk"})
    assert not (tmp_path / "x.parquet").exists()


def test_broken_datasets_raise_dataset_errors_naming_the_file(clean_dataset, tmp_path):
    manifest = _one_sequence(clean_dataset, tmp_path / "ds")
    ds = tmp_path / "ds"
    record = manifest["sequences"][0]
    path = ds / schema.MANIFEST
    WindowDataset(ds, window=M, horizon=K)  # the intact copy loads

    def fails(match):
        with pytest.raises(DatasetError, match=match):
            len(WindowDataset(ds, window=M, horizon=K).normalization.s)

    path.write_text("{ not json")
    fails("not valid JSON")
    path.write_text("[1, 2]")
    fails("must hold a JSON object")
    schema.write_manifest(ds, {k: v for k, v in manifest.items() if k != "tasks"})
    fails("has no 'tasks'")
    schema.write_manifest(ds, manifest | {"locomotion_tasks": "walk"})
    fails("locomotion_tasks")
    schema.write_manifest(ds, manifest | {"sequences": [record | {"subject": "nobody"}]})
    fails("'nobody', which its manifest does not list")
    schema.write_manifest(ds, manifest | {"sequences": [{"file": record["file"]}]})
    fails("lacks")

    schema.write_manifest(ds, manifest)
    frame = pl.read_parquet(ds / record["file"])
    frame.drop("s/jLeftKnee_roty").write_parquet(ds / record["file"])
    fails(f"{record['file']} lacks the columns s/jLeftKnee_roty")
    (ds / record["file"]).write_text("not parquet")
    fails(f"cannot read sequence file .*{record['file']}")
    (ds / record["file"]).unlink()
    fails(f"sequence file .*{record['file']} is missing")

    frame.write_parquet(ds / record["file"])
    (ds / STATISTICS).write_text("{ not json")
    fails("normalization.json is not valid JSON")
    stats = compute_statistics(ds)
    del stats["sdot/jLeftKnee_roty"]
    (ds / STATISTICS).write_text(json.dumps(stats))
    fails("lack the columns .*sdot/jLeftKnee_roty")
    schema.write_manifest(ds, manifest | {"sequences": [record | {"split": "test"}]})
    with pytest.raises(DatasetError, match="no training sequences"):
        compute_statistics(ds)
    assert len(WindowDataset(ds, "test", window=M, horizon=K)) > 0  # evaluable all the same
