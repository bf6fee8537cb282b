"""Replay a recording through the run-time loop: ``python -m pinkp.runtime --checkpoint PATH
--data FILE.parquet [--refine clarabel|none] [--urdf URDF] [--json OUT]``.

Runs :meth:`pinkp.runtime.Stream.replay` (the buffer fed with the stream's own first steps,
refined or not, from the recording's first ``M-1`` states on) and prints the per-step latency
percentiles and pMAE (deg) / vMAE (deg/s) at t = 1, 30, 60 against the recording's ground truth
(all predicted joints), with the status counts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from pinkp.errors import PinkpError
from pinkp.runtime.replay import read_replay
from pinkp.runtime.stream import Stream

STEPS = (1, 30, 60)


def replay_report(stream: Stream, path: Path) -> dict:
    """Latency percentiles (µs), errors at :data:`STEPS` and status counts of one replay."""
    preds = list(stream.replay(path))
    truth = read_replay(path, stream.imu_links, stream.joint_names)
    m = stream.window
    latency = np.array([p.latency_s for p in preds]) * 1e6
    report = {
        "steps": len(preds),
        "latency_us": {q: float(np.percentile(latency, int(q[1:]))) for q in ("p50", "p90", "p99")},
        "pMAE": {},
        "vMAE": {},
        "status": dict(Counter(p.status.headline for p in preds)),
        "ood_windows": float(np.mean([p.ood > 0.05 for p in preds])) if preds else 0.0,
    }
    for step in STEPS:
        k = min(step, stream.horizon) - 1
        count = len(truth["s"]) - (m - 1) - k  # windows whose step k has ground truth
        if count <= 0:
            continue
        s = np.array([p.s[k] for p in preds[:count]])
        v = np.array([p.sdot[k] for p in preds[:count]])
        rows = slice(m - 1 + k, m - 1 + k + count)
        report["pMAE"][str(step)] = math.degrees(float(np.abs(s - truth["s"][rows]).mean()))
        report["vMAE"][str(step)] = math.degrees(float(np.abs(v - truth["sdot"][rows]).mean()))
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pinkp.runtime",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--checkpoint", required=True, type=Path)
    parser.add_argument("--data", required=True, type=Path, help="a docs/design.md §4 parquet file")
    parser.add_argument("--refine", choices=("clarabel", "none"), default="clarabel")
    parser.add_argument("--urdf", type=Path, default=None, help="the person's model")
    parser.add_argument("--json", type=Path, default=None, help="write the report as JSON")
    args = parser.parse_args(argv)
    try:
        refine = None if args.refine == "none" else args.refine
        stream = Stream.from_checkpoint(args.checkpoint, urdf=args.urdf, refine=refine)
        report = replay_report(stream, args.data)
    except (PinkpError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    lat = report["latency_us"]
    print(f"{report['steps']} steps, latency p50 {lat['p50']:.0f} µs, p99 {lat['p99']:.0f} µs")
    for step in report["pMAE"]:
        print(
            f"t={step:>2}: pMAE {report['pMAE'][step]:7.2f} deg, "
            f"vMAE {report['vMAE'][step]:7.2f} deg/s"
        )
    print("status:", ", ".join(f"{k} {v}" for k, v in report["status"].items()))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
