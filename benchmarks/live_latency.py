"""End-to-end latency of the live loop: ``python benchmarks/live_latency.py [--checkpoint PATH]
[--frames 600] [--json OUT] [--markdown docs/benchmarks.md]``.

``python -m pinkp.runtime live`` runs in its own process, a zenoh peer listening on a loopback
port (no router, no scouting). This process publishes the shipped sample recording's IMU frames
on ``pinkp/imu`` at 60 Hz in real time, as a sensor would, and subscribes to
``pinkp/prediction``; each prediction echoes its frame's wall-clock stamp, so the time from
publishing a frame to receiving its prediction is measured on one clock. Printed: p50 / p90 /
p99 of that end-to-end time next to the stream's own step time (``latency_s`` in each message),
which is the part of it the network and the refinement take; the rest is zenoh, JSON and the
two processes' scheduling.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pinkp.body import GRAVITY, IMU_LINKS
from pinkp.checkpoint import read_checkpoint
from pinkp.markdown import publish
from pinkp.resources import sample_dataset
from pinkp.runtime.calibration import ImuCalibration
from pinkp.runtime.live import open_session, publish_frames
from pinkp.runtime.messages import ImuFrame, PredictionMessage
from pinkp.runtime.replay import read_replay

ROOT = Path(__file__).resolve().parents[1]


def _frames(joints: list[str], count: int) -> list[ImuFrame]:
    """The sample's frames as sensors whose frames are the world's and the URDF sensor frames
    (an identity calibration), repeated to ``count`` with the time running on."""
    f = read_replay(sample_dataset() / "S02_forward_walking_normal.parquet", IMU_LINKS, joints)
    force = np.einsum("tnji,tnj->tni", f["ori"], f["acc"] - GRAVITY)
    length = len(f["t"])
    return [
        ImuFrame(seq=k, t=k / 60.0, sent=0.0, links=tuple(IMU_LINKS),
                 orientation=f["ori"][k % length], specific_force=force[k % length],
                 gyro=f["gyro"][k % length])
        for k in range(count)
    ]  # fmt: skip


def percentiles(values_us: np.ndarray) -> dict[str, float]:
    return {f"p{q}": float(np.percentile(values_us, q)) for q in (50, 90, 99)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "runs" / "quick" / "best.pt")
    parser.add_argument("--frames", type=int, default=600, help="frames published (60 Hz)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args(argv)
    joints = read_checkpoint(args.checkpoint)["joints"]
    frames = _frames(joints, args.frames)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    eye = np.broadcast_to(np.eye(3), (len(IMU_LINKS), 3, 3))
    calibration = ImuCalibration(IMU_LINKS, heading=eye, mounting=eye, sensor_offset=eye)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "calibration.json"
        path.write_text(json.dumps(calibration.as_dict()))
        command = [
            sys.executable, "-m", "pinkp.runtime", "live", "--checkpoint", str(args.checkpoint),
            "--calibration", str(path), "--listen", endpoint, "--no-scout",
            "--max-frames", str(len(frames)), "--idle-timeout", "20",
        ]  # fmt: skip
        live = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
        session = open_session(connect=[endpoint], scout=False)
        arrivals: list[tuple[float, PredictionMessage]] = []
        subscriber = session.declare_subscriber(
            "pinkp/prediction",
            lambda sample: arrivals.append(
                (time.time(), PredictionMessage.decode(sample.payload.to_bytes()))
            ),
        )
        # The live process says when it listens (checkpoint loaded, subscriber declared): a
        # fixed wait loses the first frames when it starts slowly on a busy machine.
        started, deadline = "", time.time() + 120
        while "Ctrl-C stops" not in started and live.poll() is None and time.time() < deadline:
            started += live.stderr.readline()
        time.sleep(1.0)  # the peers connect and learn each other's declarations
        publish_frames(session, frames, speed=1.0)
        deadline = time.time() + 10
        while len(arrivals) < len(frames) and time.time() < deadline:
            time.sleep(0.05)
        subscriber.undeclare()
        session.close()
        live.wait(timeout=30)
    if not arrivals:
        print(f"error: no prediction arrived\n{live.stderr.read()}", file=sys.stderr)
        return 1
    warm = arrivals[60:]  # the first second: the live process warms its caches
    end_to_end = np.array([(at - m.sent) * 1e6 for at, m in warm])
    step = np.array([m.latency_s * 1e6 for _, m in warm])
    result = {
        "frames": len(frames),
        "received": len(arrivals),
        "end_to_end_us": percentiles(end_to_end),
        "stream_step_us": percentiles(step),
    }
    e, s = result["end_to_end_us"], result["stream_step_us"]
    text = "\n".join([
        f"Live loop over zenoh on one machine (loopback, two processes, 60 Hz, {len(warm)} "
        f"frames after a 1 s warm-up; {len(arrivals)} of {len(frames)} answered), written by "
        "`benchmarks/live_latency.py --markdown docs/benchmarks.md`:",
        "",
        "| µs | p50 | p90 | p99 |",
        "|---|---|---|---|",
        f"| publish -> prediction received | {e['p50']:.0f} | {e['p90']:.0f} | {e['p99']:.0f} |",
        f"| of which `Stream.step` | {s['p50']:.0f} | {s['p90']:.0f} | {s['p99']:.0f} |",
    ])  # fmt: skip
    publish(text, result, "live", args.json, args.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
