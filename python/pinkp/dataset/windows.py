"""Training windows over one or several dataset folders (docs/design.md §4, §5).

A window ending at frame ``m`` holds the network inputs — ``M`` IMU steps ``m-M+1..m`` and the
``M-1`` buffered joint states ``m-M+1..m-1`` — and the ``K`` targets ``m..m+K-1`` with what the
physics losses need over the horizon: base pose and twist, link poses and twists, and the
ground truth of the *context joints*. Windows never cross a sequence boundary. Splits are
subject-wise (the manifest assigns each subject to train, val or test), and normalisation
statistics come from the training split only.

Context joints: the physics losses evaluate each subject's model at ``s = (predicted joints,
context joints)``. The context joints are the joints that are not predicted but move at least
one loss link (its ancestors in the tree: the spine, the C7 shoulders, elbow and knee ``rotx``
of the Xsens model); real people move them, so they come from the recording, not from zero.
One that stays 0 in all of a subject's frames (every one of a synthetic person) is left to
the model, which holds it at 0 at no cost.

Several folders form one dataset: the windows of all, the union of their tasks, and each
subject named ``"<k>:<name>"`` after the folder's position ``k`` (one folder: the manifest's
names), so equal names in different folders stay different people. Statistics are those of the
union of the folders' training splits, pooled from each folder's ``normalization.json``
(computed in one streaming pass over the parquet files).

Lazy (``lazy=True``, ``[data] lazy``): the windows are read from a cache of each sequence's
frames on disk when a batch asks for them, never from whole-dataset tensors, for datasets
larger than memory (:mod:`pinkp.dataset.lazy`); one ``_load`` settles the windows, their
indices and the context joints for both, so the two give the same batches, bitwise.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import polars as pl
import torch

from pinkp.body import IMU_LINKS, LOCOMOTION_TASKS, LOSS_LINKS, PAPER_JOINTS
from pinkp.dataset import lazy, schema
from pinkp.errors import DatasetError, InputError
from pinkp.kinematics import KinematicModel
from pinkp.normalization import Normalization

STATISTICS = "normalization.json"
SPLITS = ("train", "val", "test")

Folders = str | os.PathLike[str] | Sequence[str | os.PathLike[str]]


# -- statistics ---------------------------------------------------------------------------------


def compute_statistics(folder: Path) -> dict[str, dict[str, float]]:
    """Per-column mean, standard deviation (ddof 1) and frame count over the training split,
    saved as ``normalization.json`` in the dataset folder (IMU, joint and base columns). The
    count lets the statistics of several folders be pooled (:func:`combine_statistics`)."""
    folder = Path(folder)
    manifest = schema.read_manifest(folder)
    files = [folder / r["file"] for r in schema.sequences(manifest, "train")]
    if not files:
        raise DatasetError(f"{folder} has no training sequences to compute statistics from")
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise DatasetError(f"sequence file {missing[0]} is missing")
    try:
        frame = pl.scan_parquet(files)
        columns = [
            c
            for c in frame.collect_schema().names()
            if c.startswith(("imu/", "s/", "sdot/", "base/"))
        ]
        moments = frame.select(
            [pl.col(c).mean().alias(f"m:{c}") for c in columns]
            + [pl.col(c).std().alias(f"s:{c}") for c in columns]
            + [pl.col(c).count().alias(f"n:{c}") for c in columns]
        ).collect(engine="streaming")
    except (pl.exceptions.PolarsError, OSError) as e:
        raise DatasetError(f"cannot compute the statistics of {folder}: {e}") from None
    row = moments.row(0, named=True)
    stats = {
        c: {"mean": row[f"m:{c}"], "std": row[f"s:{c}"], "count": row[f"n:{c}"]} for c in columns
    }
    (folder / STATISTICS).write_text(json.dumps(stats, indent=1, sort_keys=True) + "\n")
    return stats


def load_statistics(folder: Path) -> dict[str, dict[str, float]]:
    """The folder's ``normalization.json``; computed (and written) first if it is missing or
    predates the frame counts."""
    path = Path(folder) / STATISTICS
    if not path.is_file():
        return compute_statistics(folder)
    try:
        stats = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(stats, dict) or not all(
        isinstance(v, dict) and {"mean", "std"} <= v.keys() for v in stats.values()
    ):
        raise DatasetError(f"{path} must map column names to their mean and std")
    if not all("count" in v for v in stats.values()):
        return compute_statistics(folder)
    return stats


def combine_statistics(parts: Sequence[Mapping[str, Mapping]]) -> dict[str, dict[str, float]]:
    """The statistics of the union of the frames behind ``parts`` (each as written by
    :func:`compute_statistics`), over the columns that every part has: counts add, means are
    count-weighted, and the sum of squared deviations is pooled exactly (within plus between
    parts), so the result equals the statistics of the concatenated data."""
    if not parts:
        raise InputError("combine_statistics needs at least one set of statistics")
    out = {}
    for column in parts[0]:
        if not all(column in p for p in parts):
            continue
        n = np.array([p[column]["count"] for p in parts], dtype=np.float64)
        mean = np.array([p[column]["mean"] for p in parts], dtype=np.float64)
        std = np.array([p[column]["std"] or 0.0 for p in parts], dtype=np.float64)
        total = n.sum()
        pooled = float((n * mean).sum() / total)
        squares = ((n - 1).clip(0) * std**2 + n * (mean - pooled) ** 2).sum()
        out[column] = {
            "mean": pooled,
            "std": math.sqrt(squares / (total - 1)) if total > 1 else 0.0,
            "count": int(total),
        }
    return out


def training_statistics(folders: Folders) -> dict[str, dict[str, float]]:
    """The statistics of the union of the training splits of ``folders`` (folders without a
    training split contribute nothing)."""
    folders = dataset_folders(folders)
    parts = [
        load_statistics(f)
        for f in folders
        if any(True for _ in schema.sequences(schema.read_manifest(f), "train"))
    ]
    if not parts:
        names = ", ".join(map(str, folders))
        raise DatasetError(f"no training sequences in {names}: no normalisation statistics")
    return parts[0] if len(parts) == 1 else combine_statistics(parts)


#: Floors of the normalisation standard deviations, per input kind, in the inputs' units:
#: acc 0.5 m/s² (a slow walk's pelvis acceleration), ori 0.05 (a rotation-matrix entry: about
#: 3 degrees), s 0.1 rad (6 degrees), ṡ 1 rad/s. A joint or sensor axis that barely moves in
#: the training data would otherwise get a tiny standard deviation, and any real motion of it
#: would enter the network as 10^5 standard deviations (measured on real walking: the old
#: 1e-6 floor made predictions explode).
# -- folders, subjects, tasks -------------------------------------------------------------------


def dataset_folders(folders: Folders) -> tuple[Path, ...]:
    """One folder or a sequence of them, as paths; :class:`~pinkp.errors.InputError` if there
    is none or one is named twice."""
    items = [folders] if isinstance(folders, str | os.PathLike) else list(folders)
    paths = tuple(Path(f) for f in items)
    if not paths:
        raise InputError("no dataset folder given")
    resolved = [p.resolve() for p in paths]
    if len(set(resolved)) < len(resolved):
        raise InputError(f"a dataset folder is named twice: {', '.join(map(str, paths))}")
    return paths


def subject_key(folder_index: int, name: str, folder_count: int) -> str:
    """A subject's name in a dataset of ``folder_count`` folders: the manifest's name with one
    folder, ``"<folder_index>:<name>"`` with several."""
    return name if folder_count == 1 else f"{folder_index}:{name}"


def subject_records(folders: Folders) -> dict[str, tuple[Path, dict]]:
    """Every subject of the folders' manifests, by :func:`subject_key`, with its folder."""
    folders = dataset_folders(folders)
    out = {}
    for k, folder in enumerate(folders):
        manifest = schema.read_manifest(folder)
        subjects = schema.manifest_entry(manifest, "subjects", folder)
        if not isinstance(subjects, list) or not all(
            isinstance(r, dict) and {"name", "urdf"} <= r.keys() for r in subjects
        ):
            raise DatasetError(
                f"subjects of {folder / schema.MANIFEST} must be a list of records with a "
                "name and a urdf"
            )
        for record in subjects:
            out[subject_key(k, record["name"], len(folders))] = (folder, record)
    return out


def urdf_hashes(folders: Folders) -> dict[str, str]:
    """The SHA-256 of each subject's URDF, by subject key (empty where a manifest has none)."""
    return {
        name: record.get("urdf_sha256", "")
        for name, (_, record) in subject_records(folders).items()
    }


def task_names(manifest: Mapping, folder: Path, key: str = "tasks") -> tuple[str, ...]:
    """The manifest's list of task names under ``key`` (``"tasks"``, or
    ``"locomotion_tasks"``, which imported datasets give for their own task names and which
    defaults to :data:`pinkp.synth.motion.LOCOMOTION_TASKS`)."""
    if key == "locomotion_tasks":
        names = manifest.get(key, LOCOMOTION_TASKS)
    else:
        names = schema.manifest_entry(manifest, key, folder)
    if not isinstance(names, list | tuple) or not all(isinstance(t, str) for t in names):
        raise DatasetError(f"{key} of {folder / schema.MANIFEST} must be a list of names")
    return tuple(names)


def context_joints(
    model: KinematicModel, predicted: Sequence[str], links: Sequence[str]
) -> tuple[str, ...]:
    """The joints of ``model`` that are not in ``predicted`` but move at least one of
    ``links`` — the links' ancestors in the tree — in the model's joint order.

    Read off the structure of the Jacobian: the column of joint j for link i is zero at every
    configuration when j is not an ancestor of i, and never zero when it is (its axis: the
    angular part for a revolute joint, the linear part for a prismatic one), so one evaluation
    at the zero configuration decides exactly. Build ``model`` with every joint.
    """
    J = model.jacobian(list(links), np.eye(4), np.zeros(model.dofs))
    moves = np.abs(J[..., 6:]).max(axis=(0, 1)) > 0
    skip = set(predicted)
    return tuple(j for j, m in zip(model.joint_names, moves, strict=True) if m and j not in skip)


def _context_map(names: Sequence[str], columns: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """``(source, target)`` column indices: ``columns[target[i]]`` is ``names[source[i]]``, for
    each of ``columns`` that ``names`` holds."""
    pairs = [(list(names).index(c), i) for i, c in enumerate(columns) if c in names]
    source = np.array([p for p, _ in pairs], dtype=np.intp)
    target = np.array([t for _, t in pairs], dtype=np.intp)
    return source, target


def _place(values: np.ndarray, names: Sequence[str], columns: Sequence[str]) -> np.ndarray:
    """``(T, len(columns))``: the columns of ``values`` (named ``names``) where ``columns``
    names them, 0 elsewhere."""
    out = np.zeros((len(values), len(columns)))
    source, target = _context_map(names, columns)
    out[:, target] = values[:, source]
    return out


def _moving(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """Which context columns of one sequence's arrays are not 0 in some frame."""
    return (arrays["s_context"] != 0).any(0) | (arrays["sdot_context"] != 0).any(0)


def _dtype(key: str) -> type:
    """The dtype a window's array ``key`` is held in: network inputs and targets in float32;
    the physics targets stay float64, the precision the kinematics work in, so the losses
    never convert them."""
    return np.float64 if key in PHYSICS_KEYS else np.float32


def _union(groups: Iterable[Iterable[str]]) -> tuple[str, ...]:
    """The names of all groups, each once, in order of first appearance."""
    return tuple(dict.fromkeys(name for group in groups for name in group))


# -- windows ------------------------------------------------------------------------------------


class WindowDataset(torch.utils.data.Dataset):
    """Windows of one split of one or several dataset folders, as dicts of tensors (float32;
    float64 for the keys that the physics losses use).

    ``dataset[i]`` is one window; ``dataset[[i, j, ...]]`` (or a tensor of indices) a batch,
    gathered at once. Keys: ``acc (M,I,3)``, ``ori (M,I,9)``, ``s_buffer``, ``sdot_buffer``
    ``(M-1,n)``, ``s``, ``sdot`` ``(K,n)``, ``base_pose (K,4,4)``, ``base_twist (K,6)``,
    ``link_p (K,L,3)``, ``link_R (K,L,3,3)``, ``link_v (K,L,6)``, ``s_context``,
    ``sdot_context`` ``(K,c)`` (ground truth of :attr:`context_joints`, the context joints
    that move in some subject's frames; 0 for a joint that is not in the subject's loss
    model), ``task`` (index into :attr:`tasks`), ``subject`` (index
    into :attr:`subjects`).

    ``lazy``: the windows are read from disk when asked for (:mod:`pinkp.dataset.lazy`: each
    sequence's frames converted once into a cache under its dataset folder) instead of from
    whole-dataset tensors in memory, for datasets larger than memory: the same windows,
    indices and batches, bitwise. ``progress`` shows the cache's check and conversion.

    Attributes: :attr:`folders`, :attr:`tasks` (the union of the folders' tasks, or
    ``tasks``), :attr:`locomotion_tasks` (those of :attr:`tasks` that a folder's manifest
    counts as locomotion), :attr:`subjects`, :attr:`subject_urdfs`, :attr:`context_joints` and
    :attr:`loss_joints` (per subject: the joints of its physics-loss model). The normalisation
    statistics (:attr:`statistics`, :attr:`normalization`) are read when first used, so a
    folder with only a test split can be evaluated.
    """

    def __init__(
        self,
        folders: Folders,
        split: str = "train",
        joints: Sequence[str] = PAPER_JOINTS,
        imu_links: Sequence[str] = IMU_LINKS,
        links: Sequence[str] = LOSS_LINKS,
        window: int = 10,
        horizon: int = 60,
        stride: int = 1,
        tasks: Sequence[str] | None = None,
        lazy: bool = False,
        progress: bool = True,
    ):
        if split not in SPLITS:
            raise InputError(f"split must be train, val or test, got {split!r}")
        if window < 2 or horizon < 1 or stride < 1:
            raise InputError(
                f"need window >= 2, horizon >= 1 and stride >= 1, got {window}, {horizon}, {stride}"
            )
        self.folders = dataset_folders(folders)
        manifests = [schema.read_manifest(f) for f in self.folders]
        self.joints, self.imu_links, self.links = tuple(joints), tuple(imu_links), tuple(links)
        self.window, self.horizon, self.split = window, horizon, split
        self.lazy = bool(lazy)
        self.tasks = (
            tuple(tasks)
            if tasks is not None
            else _union(task_names(m, f) for f, m in zip(self.folders, manifests, strict=True))
        )
        locomotion = _union(
            task_names(m, f, "locomotion_tasks")
            for f, m in zip(self.folders, manifests, strict=True)
        )
        self.locomotion_tasks = tuple(t for t in self.tasks if t in locomotion)

        known = subject_records(self.folders)
        records = self._records(manifests, known)
        #: ``(folder, subject key, sequence record)`` per sequence, in window order.
        self.records, self.stride = tuple(records), stride
        self.subjects = tuple(sorted({key for _, key, _ in records}))
        self.subject_urdfs = tuple(known[s][0] / known[s][1]["urdf"] for s in self.subjects)
        self._load(records, stride, progress)

    def _records(
        self, manifests: Sequence[Mapping], known: Mapping[str, tuple[Path, dict]]
    ) -> list[tuple[Path, str, Mapping]]:
        """``(folder, subject key, sequence record)`` of every sequence of the split and tasks."""
        records = []
        for k, (folder, manifest) in enumerate(zip(self.folders, manifests, strict=True)):
            for r in schema.sequences(manifest, self.split):
                if r["task"] not in self.tasks:
                    continue
                key = subject_key(k, r["subject"], len(self.folders))
                if key not in known:
                    raise DatasetError(
                        f"{r['file']} of {folder} names the subject {r['subject']!r}, which "
                        "its manifest does not list"
                    )
                records.append((folder, key, r))
        if not records:
            names = ", ".join(map(str, self.folders))
            raise DatasetError(f"no {self.split} sequences for tasks {self.tasks} in {names}")
        return records

    def _load(
        self, records: Sequence[tuple[Path, str, Mapping]], stride: int, progress: bool
    ) -> None:
        """Reads the sequences (lazy: checks their cache, converting what is missing), settles
        the context joints and indexes the windows."""
        structural = [
            context_joints(KinematicModel.from_urdf(u), self.joints, self.links)
            for u in self.subject_urdfs
        ]
        owner = [self.subjects.index(key) for _, key, _ in records]
        arrays: dict[str, list[np.ndarray]] = {k: [] for k in _ARRAY_KEYS}
        if self.lazy:
            self._store = self._open_store(records, [structural[o] for o in owner], progress)
            lengths, moving_of = self._store.frames.tolist(), self._store.moving
        else:
            lengths, moving_of = [], []
            for (folder, _, r), subject in zip(records, owner, strict=True):
                sequence = self._read(folder / r["file"], structural[subject])
                for name, value in sequence.items():
                    arrays[name].append(value)
                lengths.append(len(sequence["s"]))
                moving_of.append(_moving(sequence))
        offsets = np.cumsum([0, *lengths])
        ends, task_of, subject_of, sequence_of = [], [], [], []
        for i, ((_, _, r), subject, frames) in enumerate(zip(records, owner, lengths, strict=True)):
            local = np.arange(self.window - 1, frames - self.horizon + 1, stride)
            ends.append(offsets[i] + local)
            task_of.append(np.full(len(local), self.tasks.index(r["task"])))
            subject_of.append(np.full(len(local), subject))
            sequence_of.append(np.full(len(local), i, dtype=np.int32))
        # A context joint that stays 0 in all of a subject's frames is left out of its loss
        # model, which then holds it at 0 (folded into a constant transform): the same loss,
        # without its cost. Synthetic people, whose context joints never move, cost nothing.
        moving = [np.zeros(len(c), dtype=bool) for c in structural]
        for subject, flags in zip(owner, moving_of, strict=True):
            moving[subject] |= flags
        own = [
            tuple(j for j, m in zip(c, mv, strict=True) if m)
            for c, mv in zip(structural, moving, strict=True)
        ]
        self.context_joints = _union(own)
        self.loss_joints = tuple(self.joints + c for c in own)
        self._ends = torch.from_numpy(np.concatenate(ends))
        self._task = torch.from_numpy(np.concatenate(task_of))
        self._subject = torch.from_numpy(np.concatenate(subject_of))
        folder_index = [self.folders.index(folder) for folder, _, _ in records]
        #: Each window's dataset: its index in ``folders`` (``[data] folder_weights``).
        self.window_folders = torch.from_numpy(
            np.concatenate(
                [
                    np.full(len(e), f, dtype=np.int64)
                    for e, f in zip(ends, folder_index, strict=True)
                ]
            )
        )
        self._past = torch.arange(-self.window + 1, 1)
        self._future = torch.arange(0, self.horizon)
        self._frame_count = int(offsets[-1])
        self._loop: tuple[torch.Tensor, torch.Tensor] | lazy.LoopBuffers | None = None
        self._data: dict[str, torch.Tensor] | None = None
        self._offsets = offsets  # each sequence's first frame, and the frame count
        if self.lazy:
            self._sequence = torch.from_numpy(np.concatenate(sequence_of))
            # Sequences whose subjects have the same context joints share a row layout and
            # where its context columns go in the windows'.
            layouts: dict[tuple[str, ...], int] = {}
            self._layout = np.array(
                [layouts.setdefault(structural[o], len(layouts)) for o in owner]
            )
            self._layouts = tuple(layouts)
            self._context_maps = [_context_map(c, self.context_joints) for c in self._layouts]
            return
        for key in ("s_context", "sdot_context"):
            arrays[key] = [
                _place(values, structural[subject], self.context_joints)
                for values, subject in zip(arrays[key], owner, strict=True)
            ]
        self._data = {
            k: torch.from_numpy(np.concatenate(v).astype(_dtype(k))) for k, v in arrays.items()
        }

    def _row_fields(self, context: int) -> tuple[tuple[str, str, tuple[int, ...]], ...]:
        """The fields of one frame's row in the lazy cache — one per array that :meth:`_read`
        returns, in the dtype the windows hold it in — for a subject of ``context`` context
        joints."""
        n, imus, links = len(self.joints), len(self.imu_links), len(self.links)
        shapes = {
            "acc": (imus, 3),
            "ori": (imus, 9),
            "s": (n,),
            "sdot": (n,),
            "s_context": (context,),
            "sdot_context": (context,),
            "base_pose": (4, 4),
            "base_twist": (6,),
            "link_p": (links, 3),
            "link_R": (links, 3, 3),
            "link_v": (links, 6),
        }
        return tuple((k, np.dtype(_dtype(k)).str, shapes[k]) for k in _ARRAY_KEYS)

    def _open_store(
        self,
        records: Sequence[tuple[Path, str, Mapping]],
        contexts: Sequence[Sequence[str]],
        progress: bool,
    ) -> lazy.FrameStore:
        """The lazy cache of the sequences ``records`` (``contexts``: each one's subject's
        context joints), converted where it is missing or out of date."""
        key = lazy.cache_key(self.joints, self.imu_links, self.links)
        roots = {folder: lazy.cache_folder(folder, key) for folder in self.folders}
        self._cache_root = roots[self.folders[0]]
        sources = [
            lazy.Source(
                folder / r["file"],
                roots[folder] / f"{r['file']}.rows",
                tuple(context),
                self._row_fields(len(context)),
            )
            for (folder, _, r), context in zip(records, contexts, strict=True)
        ]
        return lazy.FrameStore.open(sources, self._read, _moving, progress)

    def frames(self, key: str, sequence: int | None = None) -> torch.Tensor:
        """All frames of one array (``s``, ``sdot``, ``acc``, ...), the sequences one after
        another in the dataset's order; or only those of ``sequence`` (an index into
        :attr:`records`). Lazy: read from the cache, for the whole dataset one tensor of this
        one array (for ``s``: 4 bytes per joint and frame); by sequence, one at a time."""
        if key not in _ARRAY_KEYS:
            raise InputError(f"no array {key!r}; the arrays: {', '.join(_ARRAY_KEYS)}")
        if sequence is not None and not 0 <= sequence < len(self.records):
            raise InputError(f"sequence {sequence} of {len(self.records)}")
        if self._data is not None:
            if sequence is None:
                return self._data[key]
            return self._data[key][self._offsets[sequence] : self._offsets[sequence + 1]]
        parts = []
        for i in range(len(self.records)) if sequence is None else (sequence,):
            values = self._store.sequence(i)[key]
            if key in ("s_context", "sdot_context"):
                values = _place(values, self._layouts[self._layout[i]], self.context_joints)
            parts.append(values)
        return torch.from_numpy(np.concatenate(parts).astype(_dtype(key), copy=False))

    def set_loop_buffers(self, s: torch.Tensor | None, sdot: torch.Tensor | None) -> None:
        """Second buffers to read windows from, ``(frames, n)`` each, aligned with the
        dataset's frames (what :func:`pinkp.closed_loop.closed_loop_states` returns);
        from then on a window also holds ``s_buffer_loop`` and ``sdot_buffer_loop``. ``None``
        removes them. Lazy: they are written to a temporary file next to the cache and read
        from there with the windows, so the dataset holds no reference to ``s`` and ``sdot``."""
        if s is None or sdot is None:
            self._loop = None
            return
        shape = (self._frame_count, len(self.joints))
        if tuple(s.shape) != shape or tuple(sdot.shape) != shape:
            raise InputError(
                f"loop buffers must be {shape} each (frames x joints), got "
                f"{tuple(s.shape)} and {tuple(sdot.shape)}"
            )
        if self.lazy:
            self._loop = None  # the old file goes before the new one is written
            self._loop = lazy.LoopBuffers(s, sdot, self._cache_root)
        else:
            self._loop = (s.float(), sdot.float())

    @functools.cached_property
    def statistics(self) -> dict[str, dict[str, float]]:
        """Per-column statistics of the union of the folders' training splits."""
        return training_statistics(self.folders)

    @functools.cached_property
    def normalization(self) -> Normalization:
        return Normalization.from_statistics(self.statistics, self.joints, self.imu_links)

    def loss_models(self) -> dict[int, KinematicModel]:
        """Each subject's kinematic model for the physics losses, by subject index: its own
        URDF with :attr:`loss_joints` (the predicted joints, then its context joints)."""
        return {
            i: KinematicModel.from_urdf(urdf, joints)
            for i, (urdf, joints) in enumerate(
                zip(self.subject_urdfs, self.loss_joints, strict=True)
            )
        }

    def _read(self, path: Path, context: Sequence[str]) -> dict[str, np.ndarray]:
        """The arrays of one sequence; ``context`` are the subject's context joints, whose
        columns ``s_context`` and ``sdot_context`` hold in that order."""
        imu = [schema.imu_columns(link) for link in self.imu_links]
        link = [schema.link_columns(name) for name in self.links]
        base = schema.base_columns()
        n_imu, n_links = len(self.imu_links), len(self.links)
        groups = {
            "acc": [c for g in imu for c in g["acc"]],
            "ori": [c for g in imu for c in g["R"]],
            "s": schema.joint_columns(self.joints, "s"),
            "sdot": schema.joint_columns(self.joints, "sdot"),
            "s_context": schema.joint_columns(context, "s"),
            "sdot_context": schema.joint_columns(context, "sdot"),
            "base_p": base["p"],
            "base_R": base["R"],
            "base_twist": base["v"] + base["w"],
            "link_p": [c for g in link for c in g["p"]],
            "link_R": [c for g in link for c in g["R"]],
            "link_v": [c for g in link for c in g["v"] + g["w"]],
        }
        frame = schema.read_sequence(path, _union(groups.values()))
        pose = schema.read_base_pose(frame)
        return {
            "acc": schema.read_block(frame, groups["acc"], (n_imu, 3)),
            "ori": schema.read_block(frame, groups["ori"], (n_imu, 9)),
            "s": schema.read_block(frame, groups["s"]),
            "sdot": schema.read_block(frame, groups["sdot"]),
            "s_context": schema.read_block(frame, groups["s_context"]),
            "sdot_context": schema.read_block(frame, groups["sdot_context"]),
            "base_pose": pose,
            "base_twist": schema.read_block(frame, groups["base_twist"]),
            "link_p": schema.read_block(frame, groups["link_p"], (n_links, 3)),
            "link_R": schema.read_block(frame, groups["link_R"], (n_links, 3, 3)),
            "link_v": schema.read_block(frame, groups["link_v"], (n_links, 6)),
        }

    def __len__(self) -> int:
        return len(self._ends)

    def __getitem__(self, index) -> dict[str, torch.Tensor]:
        if self._data is None:
            return self._read_windows(index)
        ends = self._ends[index]
        past = ends[..., None] + self._past
        future = ends[..., None] + self._future
        d = self._data
        out = {
            "acc": d["acc"][past],
            "ori": d["ori"][past],
            "s_buffer": d["s"][past[..., :-1]],
            "sdot_buffer": d["sdot"][past[..., :-1]],
        }
        if self._loop is not None:
            out["s_buffer_loop"] = self._loop[0][past[..., :-1]]
            out["sdot_buffer_loop"] = self._loop[1][past[..., :-1]]
        out |= {k: d[k][future] for k in _FUTURE_KEYS}
        out["task"], out["subject"] = self._task[index], self._subject[index]
        return out

    def _read_windows(self, index) -> dict[str, torch.Tensor]:
        """The lazy ``__getitem__``: each window one run of ``M + K - 1`` rows of its
        sequence's cache file (one read), the batch's arrays copied out of the rows."""
        ends = self._ends[index]
        lead = tuple(ends.shape)
        first = ends.reshape(-1).numpy() - (self.window - 1)
        sequences = self._sequence[index].reshape(-1).numpy()
        rows = first - self._offsets[sequences]  # in the sequence's own frames
        m, k, b = self.window, self.horizon, len(first)
        spans = {
            "acc": ("acc", slice(0, m)),
            "ori": ("ori", slice(0, m)),
            "s_buffer": ("s", slice(0, m - 1)),
            "sdot_buffer": ("sdot", slice(0, m - 1)),
        } | {key: (key, slice(m - 1, None)) for key in _FUTURE_KEYS}
        shapes = {name: shape for name, _, shape in self._row_fields(len(self.context_joints))}
        out: dict[str, np.ndarray] = {}
        for name, (field, span) in spans.items():
            shape = (b, len(range(m + k - 1)[span]), *shapes[field])
            # Zeros for the context columns: those a subject's model lacks stay 0.
            make = np.zeros if field in ("s_context", "sdot_context") else np.empty
            out[name] = make(shape, _dtype(field))
        layouts = self._layout[sequences]
        for layout in np.unique(layouts).tolist():
            group = np.flatnonzero(layouts == layout)
            source, columns = self._context_maps[layout]
            scratch = np.empty(
                (min(len(group), _CHUNK), m + k - 1), self._store.dtypes[int(sequences[group[0]])]
            )
            # A few windows at a time, so that their rows stay in the processor's caches from
            # the read to the copies (a third faster than reading the whole batch first).
            for start in range(0, len(group), _CHUNK):
                part = group[start : start + _CHUNK]
                block = self._store.read(
                    sequences[part], rows[part], m + k - 1, scratch[: len(part)]
                )
                # windows of one layout: a slice of the batch; of several, their positions
                where = slice(start, start + len(part)) if len(group) == b else part
                for name, (field, span) in spans.items():
                    values, target = block[field][:, span], out[name]
                    if field not in ("s_context", "sdot_context"):
                        target[where] = values
                    elif isinstance(where, slice):
                        target[where][..., columns] = values[..., source]
                    else:
                        placed = np.zeros((len(part), *target.shape[1:]), target.dtype)
                        placed[..., columns] = values[..., source]
                        target[where] = placed
        if self._loop is not None:
            loop = self._loop.read(first, m - 1)
            out = {
                **{name: out[name] for name in NETWORK_INPUTS},
                "s_buffer_loop": np.ascontiguousarray(loop[:, :, 0]),
                "sdot_buffer_loop": np.ascontiguousarray(loop[:, :, 1]),
                **{name: out[name] for name in _FUTURE_KEYS},
            }
        batch = {
            name: torch.from_numpy(value).reshape(*lead, *value.shape[1:])
            for name, value in out.items()
        }
        batch["task"], batch["subject"] = self._task[index], self._subject[index]
        return batch

    def __getitems__(self, indices: list[int]) -> dict[str, torch.Tensor]:
        """Batched fetch for ``torch.utils.data.DataLoader`` (one gather per key)."""
        return self[torch.as_tensor(indices)]


#: The keys of a window that a network reads, in its inputs' order (:class:`pinkp.nets.WindowNet`).
NETWORK_INPUTS = ("acc", "ori", "s_buffer", "sdot_buffer")
#: The keys of a window that the physics losses read (float64), besides ``task`` and
#: ``subject``.
PHYSICS_KEYS = (
    "base_pose",
    "base_twist",
    "link_p",
    "link_R",
    "link_v",
    "s_context",
    "sdot_context",
)
_FUTURE_KEYS = ("s", "sdot", *PHYSICS_KEYS)
#: Windows read and copied out together by the lazy gather (about 3 MB of rows).
_CHUNK = 32
_ARRAY_KEYS = ("acc", "ori", "s", "sdot", *PHYSICS_KEYS)
