"""The data contract of DESIGN.md §4: column names, one parquet file per sequence (polars),
key-value metadata, and the dataset manifest.

Errors: a wrong argument raises :class:`~pinkp.errors.InputError`; a folder without a manifest
:class:`~pinkp.errors.DatasetNotFoundError`; a manifest or sequence file that is unreadable or
lacks what the contract promises :class:`~pinkp.errors.DatasetError`, naming the file."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import polars as pl

from pinkp.errors import DatasetError, DatasetNotFoundError, InputError

SCHEMA_VERSION = "1"
XYZ = ("x", "y", "z")
ROT = tuple(f"{i}{j}" for i in range(3) for j in range(3))
METADATA_KEYS = ("pinkp.schema_version", "task", "subject", "fps", "urdf_sha256", "generator")
MANIFEST = "manifest.json"


def joint_columns(joints: Sequence[str], prefix: str) -> list[str]:
    """``s/<joint>`` or ``sdot/<joint>`` columns."""
    return [f"{prefix}/{j}" for j in joints]


def vector_columns(prefix: str) -> list[str]:
    return [f"{prefix}/{a}" for a in XYZ]


def rotation_columns(prefix: str) -> list[str]:
    return [f"{prefix}/{ij}" for ij in ROT]


def base_columns() -> dict[str, list[str]]:
    return {
        "p": vector_columns("base/p"),
        "R": rotation_columns("base/R"),
        "v": vector_columns("base/v"),
        "w": vector_columns("base/w"),
    }


def imu_columns(link: str) -> dict[str, list[str]]:
    return {
        "acc": vector_columns(f"imu/{link}/acc"),
        "R": rotation_columns(f"imu/{link}/R"),
        "gyro": vector_columns(f"imu/{link}/gyro"),
        "p": vector_columns(f"imu/{link}/p"),
    }


def link_columns(link: str) -> dict[str, list[str]]:
    return {
        "p": vector_columns(f"link/{link}/p"),
        "R": rotation_columns(f"link/{link}/R"),
        "v": vector_columns(f"link/{link}/v"),
        "w": vector_columns(f"link/{link}/w"),
    }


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
