"""The data contract of docs/design.md §4 on disk: one parquet file per sequence (polars),
key-value metadata, and the dataset manifest; the column names are :mod:`pinkp.columns`.

Errors: a wrong argument raises :class:`~pinkp.errors.InputError`; a folder without a manifest
:class:`~pinkp.errors.DatasetNotFoundError`; a manifest or sequence file that is unreadable or
lacks what the contract promises :class:`~pinkp.errors.DatasetError`, naming the file."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import polars as pl

from pinkp.columns import (
    MANIFEST,
    METADATA_KEYS,
    ROT,
    SCHEMA_VERSION,
    XYZ,
    base_columns,
    imu_columns,
    joint_columns,
    link_columns,
    rotation_columns,
    vector_columns,
)
from pinkp.errors import DatasetError, DatasetNotFoundError, InputError

# The contract's column names (pinkp.columns) are part of this module's interface, next to the
# I/O that uses them: callers that read or write files name columns through ``schema`` alone.
__all__ = [
    "MANIFEST",
    "METADATA_KEYS",
    "ROT",
    "SCHEMA_VERSION",
    "XYZ",
    "base_columns",
    "block",
    "imu_columns",
    "joint_columns",
    "link_columns",
    "manifest_entry",
    "read_base_pose",
    "read_block",
    "read_manifest",
    "read_metadata",
    "read_sequence",
    "rotation_columns",
    "sequences",
    "vector_columns",
    "write_manifest",
    "write_sequence",
]


def block(columns: Sequence[str], values: np.ndarray) -> dict[str, np.ndarray]:
    """Names the columns of a ``(T, ...)`` array, flattened row-major per frame."""
    flat = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    if flat.shape[1] != len(columns):
        raise InputError(f"{len(columns)} columns for an array of shape {values.shape}")
    return {c: flat[:, i] for i, c in enumerate(columns)}


def read_block(
    frame: pl.DataFrame, columns: Sequence[str], shape: tuple[int, ...] = ()
) -> np.ndarray:
    """The inverse of :func:`block`: ``(T, *shape)`` float64 (``(T, 0)`` for no columns)."""
    if not columns:
        return np.zeros((len(frame), 0))
    values = frame.select(columns).to_numpy().astype(np.float64, copy=False)
    return values.reshape(len(frame), *shape) if shape else values


def read_base_pose(frame: pl.DataFrame) -> np.ndarray:
    """The base poses ``(T, 4, 4)`` of a sequence, from its ``base/p`` and ``base/R`` columns."""
    base = base_columns()
    pose = np.tile(np.eye(4), (len(frame), 1, 1))
    pose[:, :3, 3] = read_block(frame, base["p"])
    pose[:, :3, :3] = read_block(frame, base["R"], (3, 3))
    return pose


def write_sequence(
    path: Path, columns: Mapping[str, np.ndarray], metadata: Mapping[str, str]
) -> None:
    """Writes one sequence; ``metadata`` must hold every key of :data:`METADATA_KEYS`."""
    missing = [k for k in METADATA_KEYS if k not in metadata]
    if missing:
        raise InputError(f"{path}: missing metadata keys: {missing}")
    frame = pl.DataFrame({k: np.ascontiguousarray(v, dtype=np.float64) for k, v in columns.items()})
    tmp = path.with_suffix(".parquet.tmp")
    frame.write_parquet(tmp, compression="zstd", statistics=False, metadata=dict(metadata))
    tmp.replace(path)


def read_sequence(path: Path, columns: Sequence[str] | None = None) -> pl.DataFrame:
    """One sequence file, or only its ``columns``; :class:`~pinkp.errors.DatasetError` naming
    the file (and the columns) if it is missing, unreadable or lacks some."""
    if not path.is_file():
        raise DatasetError(f"sequence file {path} is missing")
    try:
        if columns is not None:
            present = set(pl.read_parquet_schema(path))
            missing = [c for c in columns if c not in present]
            if missing:
                more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
                raise DatasetError(f"{path} lacks the columns {', '.join(missing[:5])}{more}")
            columns = list(columns)
        return pl.read_parquet(path, columns=columns)
    except (pl.exceptions.PolarsError, OSError) as e:
        raise DatasetError(f"cannot read sequence file {path}: {e}") from None


def read_metadata(path: Path) -> dict[str, str]:
    try:
        return pl.read_parquet_metadata(path)
    except (pl.exceptions.PolarsError, OSError) as e:
        raise DatasetError(f"cannot read the metadata of {path}: {e}") from None


def write_manifest(folder: Path, manifest: Mapping) -> None:
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def read_manifest(folder: Path) -> dict:
    """The manifest of a dataset folder. Raises :class:`~pinkp.errors.DatasetNotFoundError`
    without one and :class:`~pinkp.errors.DatasetError` if it is not a JSON object."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise DatasetNotFoundError(f"no {MANIFEST} in {folder}: not a pinkp dataset")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(manifest, dict):
        raise DatasetError(f"{path} must hold a JSON object")
    return manifest


def manifest_entry(manifest: Mapping, key: str, folder: Path):
    """``manifest[key]``, or :class:`~pinkp.errors.DatasetError` naming the folder."""
    if key not in manifest:
        raise DatasetError(f"the {MANIFEST} of {folder} has no {key!r}")
    return manifest[key]


def sequences(manifest: Mapping, split: str | None = None) -> Iterable[Mapping]:
    """The manifest's sequence records, optionally of one split (train / val / test)."""
    for record in manifest.get("sequences", ()):
        missing = [k for k in ("file", "subject", "task", "split") if k not in record]
        if missing:
            raise DatasetError(f"a sequence record of {MANIFEST} lacks {missing}: {record}")
        if split is None or record["split"] == split:
            yield record
