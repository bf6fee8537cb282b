"""Fault injection into the run-time stream: ``python benchmarks/stream_faults.py [--checkpoint
PATH] [--steps 100000] [--bad 0.01] [--json OUT] [--markdown docs/results.md]``.

Replays the shipped sample recording (cycled, timestamps at 60 Hz) through
``pinkp.runtime.Stream`` for ``--steps`` steps; a ``--bad`` fraction of the frames is replaced
by a fault drawn uniformly from: NaN or infinity in acc, ori or gyro, a wrong shape, an
orientation that is not a rotation (scaled) or a reflection, a non-rigid base pose, a repeated
or out-of-order timestamp, and a gap too long to bridge. Counts: faults, faults reported
(``pinkp.InputError``), anything else raised (a crash), and bridged gaps; the resident set
size (VmRSS) after the first 1 % of the steps and at the end.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pinkp.errors import InputError
from pinkp.markdown import publish
from pinkp.resources import sample_dataset
from pinkp.runtime import Stream
from pinkp.runtime.replay import read_replay

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = "S02_forward_walking_normal.parquet"
FAULTS = (
    "nan_acc", "inf_gyro", "nan_ori", "shape", "scaled_ori", "reflection", "base_pose",
    "repeated_t", "old_t", "long_gap",
)  # fmt: skip


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def faulty(kind: str, acc, ori, gyro, t: float, fps: float) -> dict:
    args = dict(acc=acc.copy(), ori=ori.copy(), gyro=gyro.copy(), t=t)
    if kind == "nan_acc":
        args["acc"][1, 2] = np.nan
    elif kind == "inf_gyro":
        args["gyro"][3, 0] = np.inf
    elif kind == "nan_ori":
        args["ori"][0, 1, 1] = np.nan
    elif kind == "shape":
        args["acc"] = acc[:4]
    elif kind == "scaled_ori":
        args["ori"][2] *= 1.05
    elif kind == "reflection":
        args["ori"][4] = -ori[4]
    elif kind == "base_pose":
        args["base_pose"] = np.diag([1.0, 1.0, 2.0, 1.0])
    elif kind == "repeated_t":
        args["t"] = t - 1 / fps
    elif kind == "old_t":
        args["t"] = t - 5 / fps
    elif kind == "long_gap":
        args["t"] = t + 100 / fps
    return args


def run(checkpoint: Path, steps: int, bad: float, seed: int = 0) -> dict:
    stream = Stream.from_checkpoint(checkpoint)
    frames = read_replay(sample_dataset() / SAMPLE, stream.imu_links, stream.joint_names)
    rng = np.random.default_rng(seed)
    count = len(frames["t"])
    faults = reported = crashes = bridged = 0
    crash_messages: list[str] = []
    rss_start = None
    t = 0.0
    for k in tqdm(range(steps), desc="steps", mininterval=2):
        i = k % count
        acc, ori, gyro = frames["acc"][i], frames["ori"][i], frames["gyro"][i]
        if k == steps // 100:
            rss_start = rss_mb()
        if k > 0 and rng.random() < bad:
            faults += 1
            kind = FAULTS[rng.integers(len(FAULTS))]
            try:
                stream.step(**faulty(kind, acc, ori, gyro, t, stream.fps))
            except InputError:
                reported += 1
            except Exception as e:  # anything else is a crash: counted, it is the result
                crashes += 1
                crash_messages.append(f"{kind}: {type(e).__name__}: {e}")
            continue
        # Every 500 frames one is skipped: a short gap the stream bridges.
        t += (2 if k % 500 == 499 else 1) / stream.fps
        pred = stream.step(acc, ori, gyro, t=t)
        bridged += pred.bridged > 0
        if not (np.isfinite(pred.s).all() and np.isfinite(pred.sdot).all()):
            crashes += 1
            crash_messages.append(f"step {k}: non-finite prediction")
    rss_end = rss_mb()
    return {
        "steps": steps,
        "faults": faults,
        "reported": reported,
        "crashes": crashes,
        "crash_messages": crash_messages[:10],
        "bridged_gaps": bridged,
        "rss_mb": {"start": rss_start, "end": rss_end, "growth": rss_end - rss_start},
    }


def markdown(r: dict) -> str:
    return (
        f"{r['steps']:,} steps, {r['faults']:,} faulty frames ({', '.join(FAULTS)}): "
        f"{r['reported']:,} reported as `InputError`, {r['crashes']} crashes; "
        f"{r['bridged_gaps']} short gaps bridged; resident memory {r['rss_mb']['start']:.0f} -> "
        f"{r['rss_mb']['end']:.0f} MB ({r['rss_mb']['growth']:+.1f} MB). Written by "
        "`benchmarks/stream_faults.py --markdown docs/results.md`."
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "runs" / "quick" / "best.pt")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--bad", type=float, default=0.01)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args(argv)
    if not args.checkpoint.is_file():
        print(f"no checkpoint {args.checkpoint}: run bash scripts/main.sh first", file=sys.stderr)
        return 2
    result = run(args.checkpoint, args.steps, args.bad)
    publish(markdown(result), result, "faults", args.json, args.markdown)
    return 0 if result["crashes"] == 0 and result["reported"] == result["faults"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
