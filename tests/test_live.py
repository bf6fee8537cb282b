"""The live loop over a real zenoh session on localhost (two peers, no router, no scouting): its
predictions equal ``run``'s on the same frames and, from published DOT files, those of the
``run`` command on the same files; a lost frame is bridged and reported, and malformed or late
frames are dropped and reported without stopping the loop."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
import torch
from conftest import IMU_LINKS, PAPER_JOINTS

from pinkp.body import GRAVITY
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel
from pinkp.nets import PINKP
from pinkp.normalization import Normalization
from pinkp.resources import default_urdf, sample_dataset
from pinkp.runtime import RefineKind, Stream
from pinkp.runtime.calibration import ImuCalibration
from pinkp.runtime.messages import ImuFrame, PredictionMessage
from pinkp.runtime.replay import read_replay
from pinkp.runtime.run import CalibratedStream, run_recording

zenoh = pytest.importorskip("zenoh", reason="the live loop needs eclipse-zenoh (pinkp[live])")
from pinkp.runtime.live import LiveLoop, open_session, publish_frames  # noqa: E402

SAMPLE = "S02_forward_walking_normal.parquet"
FRAMES = 90
LOST = 40  # the seq the publisher leaves out


@pytest.fixture(scope="module")
def net():
    n, i = len(PAPER_JOINTS), len(IMU_LINKS)
    rng = np.random.default_rng(0)
    stats = Normalization(
        acc=(rng.normal(size=(i, 3)), rng.uniform(0.5, 2, (i, 3))),
        ori=(rng.normal(size=(i, 9)) * 0.1, rng.uniform(0.1, 1, (i, 9))),
        s=(rng.normal(size=n) * 0.1, rng.uniform(0.1, 1, n)),
        sdot=(rng.normal(size=n), rng.uniform(1, 3, n)),
    )
    torch.manual_seed(0)
    return PINKP(PAPER_JOINTS, stats, hidden=32, trunk=64).eval()


@pytest.fixture(scope="module")
def frames():
    """The sample's frames as a sensor would send them, with a calibration that is the
    identity (each sensor's frames are the world's and the URDF sensor frame's)."""
    f = read_replay(sample_dataset() / SAMPLE, IMU_LINKS, PAPER_JOINTS)
    ori = f["ori"][:FRAMES]
    force = np.einsum("tnji,tnj->tni", ori, f["acc"][:FRAMES] - GRAVITY)
    return [
        ImuFrame(seq=k, t=float(f["t"][k]), sent=0.0, links=tuple(IMU_LINKS),
                 orientation=ori[k], specific_force=force[k], gyro=f["gyro"][k])
        for k in range(FRAMES)
    ]  # fmt: skip


@pytest.fixture(scope="module")
def calibration():
    eye = np.broadcast_to(np.eye(3), (len(IMU_LINKS), 3, 3))
    return ImuCalibration(links=tuple(IMU_LINKS), heading=eye, mounting=eye, sensor_offset=eye)


def _stream(net, calibration) -> CalibratedStream:
    model = KinematicModel.from_urdf(default_urdf(), joints=PAPER_JOINTS)
    return CalibratedStream(Stream(net, IMU_LINKS, model), calibration)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_messages_round_trip_and_refuse_what_they_cannot_read(frames):
    frame = frames[3]
    back = ImuFrame.decode(frame.encode(), IMU_LINKS)
    np.testing.assert_array_equal(back.orientation, frame.orientation)
    np.testing.assert_array_equal(back.specific_force, frame.specific_force)
    np.testing.assert_array_equal(back.gyro, frame.gyro)
    assert (back.seq, back.t) == (frame.seq, frame.t)
    with pytest.raises(InputError, match="not UTF-8 JSON"):
        ImuFrame.decode(b"\xff{", IMU_LINKS)
    with pytest.raises(InputError, match="layout version 2"):
        ImuFrame.decode(frame.encode().replace(b'"version": 1', b'"version": 2'), IMU_LINKS)
    with pytest.raises(InputError, match="lacks the sensors"):
        ImuFrame.decode(frame.encode(), [*IMU_LINKS, "Head"])
    bent = frame.encode().replace(b'"orientation": [', b'"orientation": [2.0, ', 1)
    with pytest.raises(InputError):
        ImuFrame.decode(bent, IMU_LINKS)


def test_live_predictions_equal_run_and_report_lost_frames(net, calibration, frames):
    sent = [f for f in frames if f.seq != LOST]
    expected = run_recording(
        _stream(net, calibration),
        np.array([f.t for f in sent]),
        np.array([f.orientation for f in sent]),
        np.array([f.specific_force for f in sent]),
        np.array([f.gyro for f in sent]),
        progress=False,
    )
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    server = open_session(listen=[endpoint], scout=False)
    client = open_session(connect=[endpoint], scout=False)
    lines: list[str] = []
    received: list[PredictionMessage] = []
    try:
        loop = LiveLoop(_stream(net, calibration), server, log=lines.append)
        answers = client.declare_subscriber(
            "pinkp/prediction",
            lambda sample: received.append(PredictionMessage.decode(sample.payload.to_bytes())),
        )
        worker = threading.Thread(target=loop.run, kwargs={"max_frames": len(sent) + 2})
        worker.start()
        time.sleep(1.0)  # the peers connect and learn each other's declarations
        raw = client.declare_publisher("pinkp/imu")
        raw.put(b"not a frame")  # malformed: dropped and reported
        assert publish_frames(client, frames, speed=0, drop=[LOST]) == len(sent)
        raw.put(frames[10].encode())  # late (t goes backwards): dropped and reported
        worker.join(timeout=60)
        assert not worker.is_alive()
        deadline = time.time() + 10
        while len(received) < len(sent) and time.time() < deadline:
            time.sleep(0.05)
        answers.undeclare()
        raw.undeclare()
    finally:
        client.close()
        server.close()
    report = loop.report
    assert report.received == len(sent) + 2 and report.published == len(sent)
    assert report.bridged == 1 and len(report.dropped) == 2
    assert any("malformed" in line for line in lines)
    assert any("frame 10 " in line and "dropped" in line for line in lines)
    assert any(f"frame {LOST + 1}: 1 missing frame(s) bridged" in line for line in lines)
    assert [m.seq for m in received] == [f.seq for f in sent]
    for k, message in enumerate(received):
        np.testing.assert_allclose(message.s, expected.s[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(message.sdot, expected.sdot[k], rtol=0, atol=1e-12)
        assert message.status == expected.status[k]
        assert message.bridged == (1 if message.seq == LOST + 1 else 0)
    assert received[0].status.kind is RefineKind.SOLVED
    assert received[LOST].status.notes[0] == "bridged 1 missing frame"


def test_live_on_published_dot_files_equals_run_on_the_same_files(tmp_path, capsys):
    """The user's path: DOT files calibrated and run from the command line, and the same files
    published frame by frame (``publish``'s code) into ``live``'s loop: the same predictions."""
    import json

    import polars as pl
    from conftest import tiny_checkpoint

    from pinkp.imu import read_recording
    from pinkp.runtime.__main__ import main
    from pinkp.runtime.live import recording_frames
    from pinkp.synth.dot_files import write_dot_session

    folder = sample_dataset()
    urdf = folder / "urdf" / "S02.urdf"
    f = read_replay(folder / SAMPLE, IMU_LINKS, PAPER_JOINTS)
    model = KinematicModel.from_urdf(urdf)
    session = write_dot_session(tmp_path / "dot", model, IMU_LINKS, f["ori"], f["acc"], f["gyro"])
    sensors = tmp_path / "sensors.toml"
    session.write_sensor_map(sensors)
    checkpoint = tiny_checkpoint(tmp_path / "net.pt")
    calibration, table = tmp_path / "calibration.json", tmp_path / "run.parquet"
    files = [str(tmp_path / "dot"), "--sensor-map", str(sensors)]
    span = "{}:{}".format(*session.motion)
    assert main([
        "calibrate", *files, "--urdf", str(urdf), "--out", str(calibration),
        "--heading", "{}:{}".format(*session.heading), "--pose", "{}:{}".format(*session.pose),
    ]) == 0  # fmt: skip
    assert main([
        "run", *files, "--calibration", str(calibration), "--checkpoint", str(checkpoint),
        "--urdf", str(urdf), "--span", span, "--out", str(table), "--no-progress",
    ]) == 0  # fmt: skip
    capsys.readouterr()
    ran = pl.read_parquet(table)

    calib = ImuCalibration.from_dict(json.loads(calibration.read_text()))
    recording = read_recording(tmp_path / "dot", session.sensor_map, calib.links)
    start, stop = session.motion
    frames = [fr for fr in recording_frames(recording) if start <= fr.t < stop]
    assert len(frames) == len(ran)
    stream = CalibratedStream(Stream.from_checkpoint(checkpoint, urdf=urdf), calib)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    server = open_session(listen=[endpoint], scout=False)
    client = open_session(connect=[endpoint], scout=False)
    received: list[PredictionMessage] = []
    try:
        loop = LiveLoop(stream, server, log=lambda line: None)
        answers = client.declare_subscriber(
            "pinkp/prediction",
            lambda sample: received.append(PredictionMessage.decode(sample.payload.to_bytes())),
        )
        worker = threading.Thread(target=loop.run, kwargs={"max_frames": len(frames)})
        worker.start()
        time.sleep(1.0)
        publish_frames(client, frames, speed=0)
        worker.join(timeout=60)
        deadline = time.time() + 10
        while len(received) < len(frames) and time.time() < deadline:
            time.sleep(0.05)
        answers.undeclare()
    finally:
        client.close()
        server.close()
    assert len(received) == len(frames) and loop.report.dropped == []
    for h_index, h in enumerate(received[0].horizons):
        columns = [f"s+{h}/{j}" for j in PAPER_JOINTS]
        expected = ran.select(columns).to_numpy()
        live = np.array([m.s[h_index] for m in received])
        np.testing.assert_allclose(live, expected, rtol=0, atol=1e-12)
    assert [str(m.status) for m in received] == ran["status"].to_list()


def test_live_stops_cleanly_on_ctrl_c(tmp_path, calibration):
    """``python -m pinkp.runtime live`` under SIGINT: exit status 0 and its summary, no
    traceback."""
    import json
    import signal
    import subprocess
    import sys

    from conftest import tiny_checkpoint

    checkpoint = tiny_checkpoint(tmp_path / "net.pt")
    (tmp_path / "calibration.json").write_text(json.dumps(calibration.as_dict()))
    command = [
        sys.executable, "-m", "pinkp.runtime", "live", "--checkpoint", str(checkpoint),
        "--calibration", str(tmp_path / "calibration.json"), "--no-scout",
        "--listen", f"tcp/127.0.0.1:{_free_port()}",
    ]  # fmt: skip
    live = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    started = ""
    while "Ctrl-C stops" not in started and time.time() < deadline:
        started += live.stderr.readline()
    live.send_signal(signal.SIGINT)
    out, err = live.communicate(timeout=30)
    assert live.returncode == 0, err
    assert "live: received 0, published 0" in out and "Traceback" not in err
