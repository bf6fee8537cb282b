"""The dataset's column names (docs/design.md §4): joint, base, IMU and link columns of a
sequence, and the schema's version and metadata keys.

Pure names, no I/O: the networks, the checkpoint and the run time name columns through this
module without loading the dataset layer (:mod:`pinkp.dataset.schema` reads and writes the
files, with polars)."""

from __future__ import annotations

from collections.abc import Sequence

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
