"""The figure of the synthetic data in README.md and docs/data.md: ``python -m pinkp.synth.figures
[--data DIR] [-o PNG]``.

Left: hip flexion, knee flexion and ankle dorsiflexion over the gait cycle (mean ± sd over the
cycles of steady walking in a forward-walking sequence, cut at left hip-flexion maxima). Right:
the left lower-leg IMU's free acceleration and gyro over a few seconds of the same sequence.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import polars as pl

from pinkp.dataset import schema
from pinkp.synth.generate import default_dataset_dir


def gait_cycles(hip_flexion: np.ndarray, moving: np.ndarray, samples: int = 101) -> np.ndarray:
    """Indices of cycle starts (local maxima of hip flexion while moving), resampled cycles."""
    peaks = (
        np.flatnonzero(
            (hip_flexion[1:-1] > hip_flexion[:-2]) & (hip_flexion[1:-1] >= hip_flexion[2:])
        )
        + 1
    )
    peaks = peaks[moving[peaks] & (hip_flexion[peaks] > np.percentile(hip_flexion[moving], 80))]
    return np.array([(a, b) for a, b in itertools.pairwise(peaks) if 30 < b - a < 120])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--data", type=Path, default=None, help="dataset folder (default: the default dataset)"
    )
    parser.add_argument("-o", "--out", type=Path, default=Path("docs/synthetic_gait.png"))
    parser.add_argument("--subject", default=None)
    args = parser.parse_args(argv)
    folder = args.data or default_dataset_dir()
    manifest = schema.read_manifest(folder)
    record = next(
        r
        for r in manifest["sequences"]
        if r["task"] == "forward_walking_normal" and args.subject in (None, r["subject"])
    )
    frame = pl.read_parquet(folder / record["file"])
    deg = np.degrees
    hip = -deg(frame["s/jLeftHip_roty"].to_numpy())
    knee = deg(frame["s/jLeftKnee_roty"].to_numpy())
    ankle = -deg(frame["s/jLeftAnkle_roty"].to_numpy())
    speed = np.linalg.norm(schema.read_block(frame, schema.vector_columns("base/v"))[:, :2], axis=1)
    speed = np.convolve(speed, np.ones(60) / 60, mode="same")  # over one second: per stride
    moving = speed > 0.8 * np.percentile(speed, 90)
    cycles = gait_cycles(hip, moving)
    grid = np.linspace(0, 1, 101)

    fig, axes = plt.subplots(3, 2, figsize=(11, 8), constrained_layout=True)
    for ax, (name, angle) in zip(
        axes[:, 0],
        [("hip flexion", hip), ("knee flexion", knee), ("ankle dorsiflexion", ankle)],
        strict=True,
    ):
        curves = np.array(
            [np.interp(grid, np.linspace(0, 1, b - a + 1), angle[a : b + 1]) for a, b in cycles]
        )
        mean, sd = curves.mean(0), curves.std(0)
        ax.fill_between(grid * 100, mean - sd, mean + sd, alpha=0.3)
        ax.plot(grid * 100, mean)
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(
        f"left leg, {len(cycles)} gait cycles of {record['subject']} (hip-flexion peak to peak)"
    )
    axes[-1, 0].set_xlabel("gait cycle (%)")

    t = frame["t"].to_numpy()
    start = np.flatnonzero(moving)[0] if moving.any() else 0
    window = slice(start, start + 240)
    imu = schema.imu_columns("LeftLowerLeg")
    acc = schema.read_block(frame, imu["acc"])
    gyro = schema.read_block(frame, imu["gyro"])
    for i, axis in enumerate("xyz"):
        axes[0, 1].plot(t[window], acc[window, i], label=f"acc {axis}")
        axes[1, 1].plot(t[window], gyro[window, i], label=f"gyro {axis}")
    axes[2, 1].plot(t[window], knee[window], label="knee flexion")
    axes[0, 1].set_title("LeftLowerLeg IMU")
    axes[0, 1].set_ylabel("free acceleration in I (m/s²)")
    axes[1, 1].set_ylabel("gyro, sensor frame (rad/s)")
    axes[2, 1].set_ylabel("deg")
    axes[2, 1].set_xlabel("time (s)")
    for ax in axes[:, 1]:
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
