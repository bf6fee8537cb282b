"""WindowDataset: windows match the stored frames, never cross sequences, subject-wise splits,
normalisation from the training split only, batched fetch."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
import torch

from pinkp.data import LOSS_LINKS, WindowDataset, schema
from pinkp.data.windows import STATISTICS, compute_statistics

M, K = 10, 60


@pytest.fixture(scope="module")
def train(clean_dataset) -> WindowDataset:
    return WindowDataset(clean_dataset, "train", window=M, horizon=K)


def test_window_count_and_boundaries(clean_dataset, train):
    records = list(schema.sequences(schema.read_manifest(clean_dataset), "train"))
    assert len(train) == sum(r["frames"] - M - K + 2 for r in records)
    # Inside a window, consecutive frames are one step apart: buffer end -> current frame.
    w = train[torch.arange(len(train))]
    step = (w["s"][:, 0] - w["s_buffer"][:, -1]).abs().max()
    assert step < 0.2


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


def test_bad_arguments(clean_dataset, tmp_path):
    with pytest.raises(ValueError, match="split"):
        WindowDataset(clean_dataset, "everything")
    with pytest.raises(FileNotFoundError, match="manifest"):
        WindowDataset(tmp_path)
    with pytest.raises(ValueError, match="no train sequences"):
        WindowDataset(clean_dataset, tasks=["juggling"])
