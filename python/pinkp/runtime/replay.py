"""Reading a recorded sequence (a dataset's parquet file, docs/design.md §4) for a replay
through the stream: the IMU signals, timestamps and joint states, as arrays.

Apart from :mod:`pinkp.runtime.stream` so that importing the run time loads no polars."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pinkp.dataset import schema


def read_replay(
    path: Path, imu_links: Sequence[str], joints: Sequence[str]
) -> dict[str, np.ndarray]:
    """The columns a replay reads: ``t (T,)``, ``acc (T, I, 3)``, ``ori (T, I, 3, 3)``, ``gyro
    (T, I, 3)``, ``s`` and ``sdot (T, n)``."""
    columns = {
        k: [c for link in imu_links for c in schema.imu_columns(link)[k]]
        for k in ("acc", "R", "gyro")
    }
    s_cols, sdot_cols = schema.joint_columns(joints, "s"), schema.joint_columns(joints, "sdot")
    frame = schema.read_sequence(
        path, ["t", *columns["acc"], *columns["R"], *columns["gyro"], *s_cols, *sdot_cols]
    )
    i = len(imu_links)
    return {
        "t": frame["t"].to_numpy(),
        "acc": schema.read_block(frame, columns["acc"], (i, 3)),
        "ori": schema.read_block(frame, columns["R"], (i, 3, 3)),
        "gyro": schema.read_block(frame, columns["gyro"], (i, 3)),
        "s": schema.read_block(frame, s_cols),
        "sdot": schema.read_block(frame, sdot_cols),
    }
