"""Training windows over a dataset folder (DESIGN.md §4, §5).

A window ending at frame ``m`` holds the network inputs — ``M`` IMU steps ``m-M+1..m`` and the
``M-1`` buffered joint states ``m-M+1..m-1`` — and the ``K`` targets ``m..m+K-1`` with what the
physics losses need over the horizon: base pose and twist, link poses and twists. Windows never
cross a sequence boundary. Splits are subject-wise (the manifest assigns each subject to train,
val or test), and normalisation statistics come from the training split only.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import torch

from pinkp.body import IMU_LINKS, PAPER_JOINTS
from pinkp.data import schema

STATISTICS = "normalization.json"
#: Links of the physics losses for whole-body tasks (DESIGN §5): lower legs and forearms.
LOSS_LINKS = ("LeftForeArm", "RightForeArm", "LeftLowerLeg", "RightLowerLeg")


def compute_statistics(folder: Path) -> dict[str, dict[str, float]]:
    """Per-column mean and standard deviation over the training split, saved as
    ``normalization.json`` in the dataset folder (IMU, joint and base columns)."""
    folder = Path(folder)
    manifest = schema.read_manifest(folder)
    files = [folder / r["file"] for r in schema.sequences(manifest, "train")]
    if not files:
        raise ValueError(f"{folder} has no training sequences")
    frame = pl.scan_parquet(files)
    columns = [
        c for c in frame.collect_schema().names() if c.startswith(("imu/", "s/", "sdot/", "base/"))
    ]
    moments = frame.select(
        [pl.col(c).mean().alias(f"m:{c}") for c in columns]
        + [pl.col(c).std().alias(f"s:{c}") for c in columns]
    ).collect()
    row = moments.row(0, named=True)
    stats = {c: {"mean": row[f"m:{c}"], "std": row[f"s:{c}"]} for c in columns}
    (folder / STATISTICS).write_text(json.dumps(stats, indent=1, sort_keys=True) + "\n")
    return stats


def load_statistics(folder: Path) -> dict[str, dict[str, float]]:
    path = Path(folder) / STATISTICS
    return json.loads(path.read_text()) if path.is_file() else compute_statistics(folder)


@dataclass
class Normalization:
    """Mean and standard deviation (floored at 1e-6) of the four network inputs."""

    acc: tuple[np.ndarray, np.ndarray]  # (5, 3)
    ori: tuple[np.ndarray, np.ndarray]  # (5, 9)
    s: tuple[np.ndarray, np.ndarray]  # (n,)
    sdot: tuple[np.ndarray, np.ndarray]  # (n,)

    @staticmethod
    def from_statistics(
        stats: dict, joints: Sequence[str], imu_links: Sequence[str]
    ) -> Normalization:
        def pick(columns, shape):
            mean = np.array([stats[c]["mean"] for c in columns]).reshape(shape)
            std = np.array([max(stats[c]["std"], 1e-6) for c in columns]).reshape(shape)
            return mean, std

        acc = [c for link in imu_links for c in schema.imu_columns(link)["acc"]]
        ori = [c for link in imu_links for c in schema.imu_columns(link)["R"]]
        n = len(joints)
        return Normalization(
            acc=pick(acc, (len(imu_links), 3)),
            ori=pick(ori, (len(imu_links), 9)),
            s=pick(schema.joint_columns(joints, "s"), (n,)),
            sdot=pick(schema.joint_columns(joints, "sdot"), (n,)),
        )

    def as_dict(self) -> dict[str, list]:
        return {k: [v[0].tolist(), v[1].tolist()] for k, v in vars(self).items()}

    @staticmethod
    def from_dict(d: dict) -> Normalization:
        return Normalization(**{k: (np.asarray(v[0]), np.asarray(v[1])) for k, v in d.items()})


class WindowDataset(torch.utils.data.Dataset):
    """Windows of one split of a dataset folder, as dicts of tensors (float32; float64 for
    the base and link keys that the physics losses use).

    ``dataset[i]`` is one window; ``dataset[[i, j, ...]]`` (or a tensor of indices) a batch,
    gathered at once. Keys: ``acc (M,I,3)``, ``ori (M,I,9)``, ``s_buffer``, ``sdot_buffer``
    ``(M-1,n)``, ``s``, ``sdot`` ``(K,n)``, ``base_pose (K,4,4)``, ``base_twist (K,6)``,
    ``link_p (K,L,3)``, ``link_R (K,L,3,3)``, ``link_v (K,L,6)``, ``task`` (index into
    :attr:`tasks`), ``subject`` (index into :attr:`subjects`).
    """

    def __init__(
        self,
        folder: str | Path,
        split: str = "train",
        joints: Sequence[str] = PAPER_JOINTS,
        imu_links: Sequence[str] = IMU_LINKS,
        links: Sequence[str] = LOSS_LINKS,
        window: int = 10,
        horizon: int = 60,
        stride: int = 1,
        tasks: Sequence[str] | None = None,
    ):
        if split not in ("train", "val", "test"):
            raise ValueError(f"split must be train, val or test, got {split!r}")
        if window < 2 or horizon < 1 or stride < 1:
            raise ValueError("need window >= 2, horizon >= 1 and stride >= 1")
        self.folder = Path(folder)
        manifest = schema.read_manifest(self.folder)
        self.joints, self.imu_links, self.links = tuple(joints), tuple(imu_links), tuple(links)
        self.window, self.horizon, self.split = window, horizon, split
        self.tasks = tuple(tasks if tasks is not None else manifest["tasks"])
        records = [r for r in schema.sequences(manifest, split) if r["task"] in self.tasks]
        if not records:
            raise ValueError(f"no {split} sequences for tasks {self.tasks} in {self.folder}")
        self.subjects = tuple(sorted({r["subject"] for r in records}))
        self.statistics = load_statistics(self.folder)
        self.normalization = Normalization.from_statistics(
            self.statistics, self.joints, self.imu_links
        )

        arrays: dict[str, list[np.ndarray]] = {k: [] for k in _ARRAY_KEYS}
        starts, offset, task_of, subject_of = [], 0, [], []
        for r in records:
            frame = pl.read_parquet(self.folder / r["file"])
            for key, value in self._read(frame).items():
                arrays[key].append(value)
            count = len(frame)
            ends = np.arange(window - 1, count - horizon + 1, stride)
            starts.append(offset + ends)
            task_of.append(np.full(len(ends), self.tasks.index(r["task"])))
            subject_of.append(np.full(len(ends), self.subjects.index(r["subject"])))
            offset += count
        # Network inputs and targets in float32; the physics targets stay float64, the precision
        # the kinematics work in, so the losses never convert them.
        self._data = {
            k: torch.from_numpy(
                np.concatenate(v).astype(np.float64 if k in _PHYSICS else np.float32)
            )
            for k, v in arrays.items()
        }
        self._ends = torch.from_numpy(np.concatenate(starts))
        self._task = torch.from_numpy(np.concatenate(task_of))
        self._subject = torch.from_numpy(np.concatenate(subject_of))
        self._past = torch.arange(-window + 1, 1)
        self._future = torch.arange(0, horizon)

    def _read(self, frame: pl.DataFrame) -> dict[str, np.ndarray]:
        imu = [schema.imu_columns(link) for link in self.imu_links]
        link = [schema.link_columns(name) for name in self.links]
        base = schema.base_columns()
        count, n_imu, n_links = len(frame), len(self.imu_links), len(self.links)
        pose = np.tile(np.eye(4), (count, 1, 1))
        pose[:, :3, 3] = schema.read_block(frame, base["p"])
        pose[:, :3, :3] = schema.read_block(frame, base["R"], (3, 3))

        def stacked(columns: list[list[str]], shape):
            return schema.read_block(frame, [c for group in columns for c in group], shape)

        return {
            "acc": stacked([c["acc"] for c in imu], (n_imu, 3)),
            "ori": stacked([c["R"] for c in imu], (n_imu, 9)),
            "s": schema.read_block(frame, schema.joint_columns(self.joints, "s")),
            "sdot": schema.read_block(frame, schema.joint_columns(self.joints, "sdot")),
            "base_pose": pose,
            "base_twist": schema.read_block(frame, base["v"] + base["w"]),
            "link_p": stacked([c["p"] for c in link], (n_links, 3)),
            "link_R": stacked([c["R"] for c in link], (n_links, 3, 3)),
            "link_v": stacked([c["v"] + c["w"] for c in link], (n_links, 6)),
        }

    def __len__(self) -> int:
        return len(self._ends)

    def __getitem__(self, index) -> dict[str, torch.Tensor]:
        ends = self._ends[index]
        past = ends[..., None] + self._past
        future = ends[..., None] + self._future
        d = self._data
        return {
            "acc": d["acc"][past],
            "ori": d["ori"][past],
            "s_buffer": d["s"][past[..., :-1]],
            "sdot_buffer": d["sdot"][past[..., :-1]],
            "s": d["s"][future],
            "sdot": d["sdot"][future],
            "base_pose": d["base_pose"][future],
            "base_twist": d["base_twist"][future],
            "link_p": d["link_p"][future],
            "link_R": d["link_R"][future],
            "link_v": d["link_v"][future],
            "task": self._task[index],
            "subject": self._subject[index],
        }

    def __getitems__(self, indices: list[int]) -> dict[str, torch.Tensor]:
        """Batched fetch for ``torch.utils.data.DataLoader`` (one gather per key)."""
        return self[torch.as_tensor(indices)]


_PHYSICS = ("base_pose", "base_twist", "link_p", "link_R", "link_v")
_ARRAY_KEYS = ("acc", "ori", "s", "sdot", "base_pose", "base_twist", "link_p", "link_R", "link_v")
