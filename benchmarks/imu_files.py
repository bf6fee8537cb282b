"""From sensor files to predictions with a trained checkpoint: ``python benchmarks/imu_files.py
[--checkpoint runs/quick/best.pt] [--seconds 20] [--json OUT] [--markdown docs/results.md]``.

For one test sequence per task of the default synthetic dataset (its first ``--seconds``), the
sequence is written as Xsens DOT exports the way a user records them (``pinkp.synth.dot_files``:
random mounting and heading per sensor, a heading reference and a T-pose first, sensor noise),
in both DOT layouts: quaternion + specific force + gyro (deg/s), and quaternion + free
acceleration without gyro. ``python -m pinkp.runtime calibrate`` and ``run`` turn them into
predictions, and their pMAE at t = 30 (deg) is set beside the stream's on the sequence's clean
inputs, both IMU-only closed loops from the rest state: refined with the gyro, unrefined without.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import polars as pl

from pinkp.body import IMU_LINKS
from pinkp.dataset import schema
from pinkp.kinematics import KinematicModel
from pinkp.markdown import publish
from pinkp.runtime import Stream
from pinkp.runtime.__main__ import main as runtime
from pinkp.runtime.replay import read_replay
from pinkp.synth.dot_files import write_dot_session
from pinkp.synth.generate import ensure_default_dataset

ROOT = Path(__file__).resolve().parents[1]
AHEAD = 30


def _pmae(s: np.ndarray, truth: np.ndarray) -> float:
    count = len(truth) - (AHEAD - 1)
    return math.degrees(float(np.abs(s[:count] - truth[AHEAD - 1 :]).mean()))


def compare(
    checkpoint: Path, folder: Path, record: dict, urdf: Path, seconds: float, tmp: Path
) -> dict:
    """pMAE at t = 30 of the clean stream and of the files, refined and not, on one sequence."""
    stream = Stream.from_checkpoint(checkpoint)
    frames = read_replay(folder / record["file"], stream.imu_links, stream.joint_names)
    count = min(len(frames["t"]), round(seconds * 60))
    frames = {k: v[:count] for k, v in frames.items()}
    model = KinematicModel.from_urdf(urdf)
    out = {}
    for layout, refine in (("acc_gyro", "clarabel"), ("free_acc", "none")):
        clean = Stream.from_checkpoint(
            checkpoint, urdf=urdf, refine=None if refine == "none" else refine
        )
        gyro = frames["gyro"] if refine != "none" else [None] * count
        preds = [
            clean.step(frames["acc"][k], frames["ori"][k], gyro[k], t=float(frames["t"][k]))
            for k in range(count)
        ]
        clean_pmae = _pmae(np.array([p.s[AHEAD - 1] for p in preds]), frames["s"])
        files = tmp / layout
        session = write_dot_session(
            files, model, IMU_LINKS, frames["ori"], frames["acc"], frames["gyro"], layout=layout
        )
        sensors = tmp / f"{layout}.toml"
        session.write_sensor_map(sensors)
        calibration, table = tmp / f"{layout}.json", tmp / f"{layout}.parquet"
        code = runtime([
            "calibrate", str(files), "--sensor-map", str(sensors), "--urdf", str(urdf),
            "--heading", "{}:{}".format(*session.heading), "--pose", "{}:{}".format(*session.pose),
            "--out", str(calibration),
        ])  # fmt: skip
        code = code or runtime([
            "run", str(files), "--sensor-map", str(sensors), "--calibration", str(calibration),
            "--checkpoint", str(checkpoint), "--urdf", str(urdf), "--refine", refine,
            "--span", "{}:{}".format(*session.motion), "--horizons", f"1,{AHEAD}",
            "--out", str(table), "--no-progress",
        ])  # fmt: skip
        if code:
            raise SystemExit(f"error: the runtime command failed on {record['file']} ({layout})")
        predicted = pl.read_parquet(table).select([f"s+{AHEAD}/{j}" for j in stream.joint_names])
        out[layout] = {"clean": clean_pmae, "files": _pmae(predicted.to_numpy(), frames["s"])}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "runs" / "quick" / "best.pt")
    parser.add_argument("--seconds", type=float, default=20.0, help="of each test sequence")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args(argv)
    folder = ensure_default_dataset()
    manifest = schema.read_manifest(folder)
    urdfs = {subject["name"]: folder / subject["urdf"] for subject in manifest["subjects"]}
    records, seen = [], set()
    for record in schema.sequences(manifest, "test"):
        if record["task"] not in seen:
            seen.add(record["task"])
            records.append(record)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for record in records:
            print(f"{record['task']} ...", file=sys.stderr)
            work = Path(tmp) / record["task"]
            work.mkdir()
            urdf = urdfs[record["subject"]]
            results[record["task"]] = compare(
                args.checkpoint, folder, record, urdf, args.seconds, work
            )
    rows = [
        f"Sensor files against clean inputs, pMAE (deg) at t = {AHEAD} on the first "
        f"{args.seconds:g} s of one synthetic test sequence per task, IMU-only closed loop from "
        "the rest state; written by `benchmarks/imu_files.py --markdown docs/results.md`:",
        "",
        "| task | clean, refined | DOT acc + gyro, refined | ratio | clean, unrefined | "
        "DOT free acc, unrefined | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, r in results.items():
        a, b = r["acc_gyro"], r["free_acc"]
        rows.append(
            f"| {task.replace('_', ' ')} | {a['clean']:.2f} | {a['files']:.2f} | "
            f"{a['files'] / a['clean']:.3f} | {b['clean']:.2f} | {b['files']:.2f} | "
            f"{b['files'] / b['clean']:.3f} |"
        )
    publish("\n".join(rows), results, "imu_files", args.json, args.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
