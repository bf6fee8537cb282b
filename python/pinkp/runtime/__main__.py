"""The run time from the command line (docs/runtime.md): ``python -m pinkp.runtime COMMAND``.

- ``replay``: a dataset sequence (parquet) through the stream, errors against its ground truth.
- ``calibrate``: IMU files + a sensor map + the spans of the heading reference and of the known
  pose -> a calibration JSON; prints each sensor's heading, mounting and spread.
- ``run``: checkpoint + IMU files + calibration -> a parquet file of every frame's prediction,
  with the latency, status and out-of-distribution summary (``--view`` for a 3-D recording).
- ``live``: IMU frames from a zenoh key -> predictions on another key, frame by frame.
- ``publish``: IMU files replayed on a zenoh key in real time (the sensors' side, for trying
  ``live`` without sensors).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from pinkp.body import IMU_LINKS
from pinkp.errors import PinkpError
from pinkp.nets import OOD_WINDOW
from pinkp.runtime.stream import STARTS, Stream

STEPS = (1, 30, 60)


def replay_report(stream: Stream, path: Path, start: str = "truth") -> dict:
    """Latency percentiles (µs), errors at :data:`STEPS` and status counts of one replay
    (``start``: as :meth:`Stream.replay`)."""
    from pinkp.runtime.replay import read_replay

    preds = list(stream.replay(path, start))
    truth = read_replay(path, stream.imu_links, stream.joint_names)
    m = stream.window
    latency = np.array([p.latency_s for p in preds]) * 1e6
    report = {
        "steps": len(preds),
        "latency_us": {q: float(np.percentile(latency, int(q[1:]))) for q in ("p50", "p90", "p99")},
        "pMAE": {},
        "vMAE": {},
        "status": dict(Counter(p.status.headline for p in preds)),
        "ood_windows": float(np.mean([p.ood > OOD_WINDOW for p in preds])) if preds else 0.0,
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


# -- arguments ----------------------------------------------------------------------------------


def _span(text: str) -> tuple[float, float]:
    start, sep, stop = text.partition(":")
    try:
        span = (float(start), float(stop))
    except ValueError:
        span = None
    if not sep or span is None or not span[0] < span[1]:
        raise argparse.ArgumentTypeError(f"a span is START:STOP in seconds, got {text!r}")
    return span


def _horizons(text: str):
    if text == "all":
        return "all"
    try:
        return tuple(int(h) for h in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"horizons are 'all' or steps like 1,30,60: {text!r}"
        ) from None


def _recording_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", nargs="+", type=Path, help="IMU files or folders of them")
    p.add_argument(
        "--sensor-map", required=True, type=Path,
        help="TOML: sensor (file name or device id) -> link (docs/imu.md)",
    )  # fmt: skip
    p.add_argument("--mapping", type=Path, help="TOML describing a generic CSV/parquet layout")


def _stream_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--urdf", type=Path, default=None, help="the person's model")
    p.add_argument("--refine", choices=("clarabel", "none"), default="clarabel")
    p.add_argument(
        "--horizons", type=_horizons, default=STEPS,
        help="steps ahead to write: 'all' or a list like 1,30,60 (default)",
    )  # fmt: skip
    p.add_argument("--view", help="a 3-D view: FILE.rrd (a rerun recording), spawn or a URL")


def _endpoint_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=[], help="zenoh endpoint to listen on")
    p.add_argument("--connect", action="append", default=[], help="zenoh endpoint to connect")
    p.add_argument(
        "--no-scout", action="store_true", help="talk only to the endpoints named, no scouting"
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m pinkp.runtime",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True)

    p = commands.add_parser("replay", help="a dataset sequence through the stream")
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--data", required=True, type=Path, help="a docs/design.md §4 parquet file")
    p.add_argument("--refine", choices=("clarabel", "none"), default="clarabel")
    p.add_argument("--urdf", type=Path, default=None, help="the person's model")
    p.add_argument(
        "--start", choices=STARTS, default="truth",
        help="the buffer starts from the recording's first true states (default) or from the "
        "rest state (zeros), as a stream without motion capture",
    )  # fmt: skip
    p.add_argument("--json", type=Path, default=None, help="write the report as JSON")

    p = commands.add_parser("calibrate", help="IMU files -> a calibration JSON")
    _recording_arguments(p)
    p.add_argument("--heading", required=True, type=_span, help="START:STOP s, sensors held")
    p.add_argument("--pose", required=True, type=_span, help="START:STOP s, the known pose")
    p.add_argument(
        "--pose-kind", default="tpose",
        help="tpose, npose, or a JSON file of joint angles {joint: radians}",
    )  # fmt: skip
    p.add_argument("--urdf", type=Path, default=None, help="the person's model")
    p.add_argument("--shared-reference", action="store_true", help="the sensors share I'")
    p.add_argument("--max-spread", type=float, default=5.0, help="deg a still sensor may move")
    p.add_argument("--out", required=True, type=Path, help="the calibration JSON to write")

    p = commands.add_parser("run", help="IMU files through the stream -> predictions.parquet")
    _recording_arguments(p)
    _stream_arguments(p)
    p.add_argument("--calibration", required=True, type=Path)
    p.add_argument("--span", type=_span, help="START:STOP s of the recording to run")
    p.add_argument("--out", required=True, type=Path, help="the predictions parquet to write")
    p.add_argument("--json", type=Path, help="write the summary as JSON")
    p.add_argument("--no-progress", action="store_true")

    p = commands.add_parser("live", help="zenoh IMU frames -> zenoh predictions")
    _stream_arguments(p)
    _endpoint_arguments(p)
    p.add_argument("--calibration", required=True, type=Path)
    p.add_argument("--input-key", default="pinkp/imu")
    p.add_argument("--output-key", default="pinkp/prediction")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--idle-timeout", type=float, default=None, help="stop after s without frames")

    p = commands.add_parser("publish", help="IMU files replayed on a zenoh key in real time")
    _recording_arguments(p)
    _endpoint_arguments(p)
    p.add_argument("--links", default=",".join(IMU_LINKS), help="links to publish, in order")
    p.add_argument("--key", default="pinkp/imu")
    p.add_argument("--speed", type=float, default=1.0, help="1: real time, 0: as fast as it can")
    p.add_argument("--span", type=_span, help="START:STOP s of the recording to publish")
    p.add_argument("--wait", type=float, default=1.0, help="s to wait for subscribers first")
    return parser


# -- commands -----------------------------------------------------------------------------------


def _read(args, links):
    from pinkp.imu import read_recording, read_sensor_map

    return read_recording(
        args.recording, read_sensor_map(args.sensor_map), links, mapping=args.mapping
    )


def _calibrate(args) -> int:
    from scipy.spatial.transform import Rotation

    from pinkp.imu import read_sensor_map
    from pinkp.kinematics import KinematicModel
    from pinkp.resources import default_urdf
    from pinkp.runtime.calibration import calibrate, still_spread

    sensor_map = read_sensor_map(args.sensor_map)
    mapped = set(sensor_map.values())
    links = [*(link for link in IMU_LINKS if link in mapped), *sorted(mapped - set(IMU_LINKS))]
    recording = _read(args, links)
    model = KinematicModel.from_urdf(args.urdf or default_urdf())
    pose = args.pose_kind
    if pose not in ("tpose", "npose"):
        angles = json.loads(Path(pose).read_text())
        pose = np.array([float(angles.get(j, 0.0)) for j in model.joint_names])
    heading_frames = recording.orientation[recording.span(*args.heading)]
    pose_frames = recording.orientation[recording.span(*args.pose)]
    calibration = calibrate(
        model, links, heading_frames, pose_frames, pose=pose,
        shared_reference=args.shared_reference, max_spread=math.radians(args.max_spread),
    )  # fmt: skip
    _, heading_spread = still_spread(heading_frames)
    _, pose_spread = still_spread(pose_frames)
    print(f"{'link':<16} {'sensor':<24} {'heading':>8} {'mounting (rotation vector)':>30} spread")
    for k, link in enumerate(links):
        yaw = math.degrees(math.atan2(calibration.heading[k, 1, 0], calibration.heading[k, 0, 0]))
        angle = Rotation.from_matrix(calibration.mounting[k]).as_rotvec(degrees=True)
        print(
            f"{link:<16} {recording.sensors[k]:<24} {yaw:7.1f}° "
            f"{np.array2string(angle, precision=1, suppress_small=True):>30} "
            f"{math.degrees(heading_spread[k]):.2f}° / {math.degrees(pose_spread[k]):.2f}°"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".partial")
    tmp.write_text(json.dumps(calibration.as_dict(), indent=1) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out}")
    return 0


def _stream(args) -> Stream:
    refine = None if args.refine == "none" else args.refine
    return Stream.from_checkpoint(args.checkpoint, urdf=args.urdf, refine=refine)


def _calibration(path: Path):
    from pinkp.errors import InputError
    from pinkp.runtime.calibration import ImuCalibration

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read the calibration {path}: {e}") from None
    return ImuCalibration.from_dict(data)


def _view(args, stream: Stream):
    if not args.view:
        return None
    from pinkp.resources import default_urdf
    from pinkp.view import RerunView

    urdf = args.urdf or default_urdf()
    return RerunView(urdf, stream.joint_names, args.view, imu_links=stream.imu_links)


def _base_poses(view, calibration, orientation: np.ndarray) -> np.ndarray:
    """``(T, 4, 4)`` base poses to draw the bodies at: the pelvis's orientation from its IMU
    (the network predicts joints, not the base), standing at the model's standing height."""
    from pinkp.runtime.calibration import pelvis_orientation

    rest = view.skeleton.points(np.eye(4), np.zeros(len(view.skeleton.joints)))
    poses = np.broadcast_to(np.eye(4), (len(orientation), 4, 4)).copy()
    poses[:, 2, 3] = -rest[..., 2].min()
    rotation = pelvis_orientation(calibration, orientation)
    if rotation is not None:
        poses[:, :3, :3] = rotation
    return poses


def _run(args) -> int:
    from pinkp.runtime.run import CalibratedStream, run_recording, write_predictions

    calibration = _calibration(args.calibration)
    stream = _stream(args)
    recording = _read(args, calibration.links)
    frames = recording.span(*args.span) if args.span else slice(None)
    t, orientation = recording.t[frames], recording.orientation[frames]
    force = recording.specific_force[frames]
    gyro = None if recording.gyro is None else recording.gyro[frames]
    view = _view(args, stream)
    on_prediction = None
    if view is not None:
        calibrated = calibration.apply(force, orientation, gyro)
        rows = [calibration.links.index(link) for link in stream.imu_links]
        poses = _base_poses(view, calibration, orientation)

        def on_prediction(k, pred):
            view.log(
                frame=k, t=float(t[k]), base_pose=poses[k], s_now=pred.s[0], predictions=pred,
                acc=calibrated.acc[k, rows],
                gyro=None if calibrated.gyro is None else calibrated.gyro[k, rows],
            )  # fmt: skip

    try:
        result = run_recording(
            CalibratedStream(stream, calibration), t, orientation, force, gyro,
            horizons=args.horizons, progress=not args.no_progress, on_prediction=on_prediction,
        )  # fmt: skip
    finally:
        if view is not None:
            view.close()
    write_predictions(args.out, result)
    summary = result.summary()
    _print_summary(summary)
    print(f"wrote {args.out}" + (f" and {args.view}" if view is not None else ""))
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1) + "\n")
    return 0


def _print_summary(summary: dict) -> None:
    lat = summary["latency_us"]
    print(
        f"{summary['frames']} frames: latency p50 {lat['p50']:.0f} µs, p90 {lat['p90']:.0f} µs, "
        f"p99 {lat['p99']:.0f} µs; out of distribution {summary['ood_share']:.1%}; "
        f"{summary['bridged_frames']} frames bridged"
    )
    print("status:", ", ".join(f"{k} {v}" for k, v in summary["status"].items()))


def _live(args) -> int:
    from pinkp.runtime.live import LiveLoop, open_session
    from pinkp.runtime.run import CalibratedStream

    calibration = _calibration(args.calibration)
    stream = _stream(args)
    view = _view(args, stream)
    on_prediction = None
    if view is not None:

        def on_prediction(frame, pred):
            pose = _base_poses(view, calibration, frame.orientation[None])[0]
            view.log(frame=frame.seq, t=frame.t, base_pose=pose, s_now=pred.s[0], predictions=pred)

    session = open_session(args.listen, args.connect, scout=not args.no_scout)
    try:
        loop = LiveLoop(
            CalibratedStream(stream, calibration), session, args.input_key, args.output_key,
            horizons=args.horizons, on_prediction=on_prediction,
        )  # fmt: skip
        try:
            print(f"live: {args.input_key} -> {args.output_key} (Ctrl-C stops)", file=sys.stderr)
            report = loop.run(args.max_frames, args.idle_timeout)
        except KeyboardInterrupt:  # Ctrl-C as soon as it was announced, before the loop ran
            report = loop.report
    finally:
        session.close()
        if view is not None:
            view.close()
    print("live:", ", ".join(f"{k} {v}" for k, v in report.as_dict().items()))
    return 0


def _publish(args) -> int:
    import time

    from pinkp.runtime.live import open_session, publish_frames, recording_frames

    recording = _read(args, [link for link in args.links.split(",") if link])
    frames = recording_frames(recording)
    if args.span:
        start, stop = args.span
        frames = (f for f in frames if start <= f.t < stop)
    session = open_session(args.listen, args.connect, scout=not args.no_scout)
    try:
        time.sleep(args.wait)  # let subscribers find this peer before the first frame
        count = publish_frames(session, frames, args.key, speed=args.speed)
    except KeyboardInterrupt:
        count = None
    finally:
        session.close()
    print(f"published {count if count is not None else 'until Ctrl-C'} frames on {args.key}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "replay":
            refine = None if args.refine == "none" else args.refine
            stream = Stream.from_checkpoint(args.checkpoint, urdf=args.urdf, refine=refine)
            report = replay_report(stream, args.data, args.start)
        else:
            command = {
                "calibrate": _calibrate, "run": _run, "live": _live, "publish": _publish,
            }[args.command]  # fmt: skip
            return command(args)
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
