"""The data contract of DESIGN.md §4: column names, one parquet file per sequence (polars),
key-value metadata, and the dataset manifest."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import polars as pl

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
        raise ValueError(f"{len(columns)} columns for an array of shape {values.shape}")
    return {c: flat[:, i] for i, c in enumerate(columns)}


def read_block(
    frame: pl.DataFrame, columns: Sequence[str], shape: tuple[int, ...] = ()
) -> np.ndarray:
    """The inverse of :func:`block`: ``(T, *shape)`` float64."""
    values = frame.select(columns).to_numpy().astype(np.float64, copy=False)
    return values.reshape(len(frame), *shape) if shape else values


def write_sequence(
    path: Path, columns: Mapping[str, np.ndarray], metadata: Mapping[str, str]
) -> None:
    """Writes one sequence; ``metadata`` must hold every key of :data:`METADATA_KEYS`."""
    missing = [k for k in METADATA_KEYS if k not in metadata]
    if missing:
        raise ValueError(f"missing metadata keys: {missing}")
    frame = pl.DataFrame({k: np.ascontiguousarray(v, dtype=np.float64) for k, v in columns.items()})
    tmp = path.with_suffix(".parquet.tmp")
    frame.write_parquet(tmp, compression="zstd", statistics=False, metadata=dict(metadata))
    tmp.replace(path)


def read_metadata(path: Path) -> dict[str, str]:
    return pl.read_parquet_metadata(path)


def write_manifest(folder: Path, manifest: Mapping) -> None:
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def read_manifest(folder: Path) -> dict:
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no {MANIFEST} in {folder}: not a pinkp dataset")
    return json.loads(path.read_text())


def sequences(manifest: Mapping, split: str | None = None) -> Iterable[Mapping]:
    """The manifest's sequence records, optionally of one split (train / val / test)."""
    for record in manifest["sequences"]:
        if split is None or record["split"] == split:
            yield record
