"""From sensor files to predictions, as a user runs it: a synthetic test sequence written as
Xsens DOT exports (random mounting and heading per sensor, gravity in the specific force or a
free acceleration, a heading reference and a T-pose first, noise; :mod:`pinkp.synth.dot_files`),
then ``python -m pinkp.runtime calibrate`` and ``run`` from the command line. The truth is the
sequence's own clean inputs: the calibrated signals must be them (to the noise written), and the
predictions' pMAE at t = 30 within 10 % of the stream's on the clean inputs, both IMU-only closed
loops (refined where the files carry the gyro, unrefined where they do not)."""

from __future__ import annotations

import json
import math

import numpy as np
import polars as pl
import pytest
from conftest import IMU_LINKS, PAPER_JOINTS, tiny_checkpoint

from pinkp.kinematics import KinematicModel
from pinkp.resources import sample_dataset
from pinkp.rotations import rotation_angle
from pinkp.runtime import Stream
from pinkp.runtime.__main__ import main
from pinkp.runtime.calibration import ImuCalibration
from pinkp.runtime.replay import read_replay
from pinkp.synth.dot_files import write_dot_session

SAMPLE = "S02_forward_walking_normal.parquet"
AHEAD = 30


@pytest.fixture(scope="module")
def sequence():
    folder = sample_dataset()
    frames = read_replay(folder / SAMPLE, IMU_LINKS, PAPER_JOINTS)
    model = KinematicModel.from_urdf(folder / "urdf" / "S02.urdf")
    return frames, model, folder / "urdf" / "S02.urdf"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("checkpoint") / "net.pt")


def _pmae(s: np.ndarray, truth: np.ndarray, ahead: int = AHEAD) -> float:
    """pMAE (deg) of predictions ``s (T, n)`` made ``ahead`` steps before ``truth``'s rows."""
    count = len(truth) - (ahead - 1)
    return math.degrees(float(np.abs(s[:count] - truth[ahead - 1 :]).mean()))


@pytest.mark.parametrize("layout", ["acc_gyro", "free_acc"])
def test_calibrate_and_run_from_dot_files(tmp_path, sequence, checkpoint, layout, capsys):
    frames, model, urdf = sequence
    session = write_dot_session(
        tmp_path / "dot", model, IMU_LINKS, frames["ori"], frames["acc"], frames["gyro"],
        layout=layout, seed=3,
    )  # fmt: skip
    sensor_map = tmp_path / "sensors.toml"
    session.write_sensor_map(sensor_map)
    calibration = tmp_path / "calibration.json"
    span = lambda a, b: f"{a}:{b}"  # noqa: E731
    assert main([
        "calibrate", str(tmp_path / "dot"), "--sensor-map", str(sensor_map),
        "--heading", span(*session.heading), "--pose", span(*session.pose),
        "--urdf", str(urdf), "--out", str(calibration),
    ]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert all(link in printed for link in IMU_LINKS)
    out = tmp_path / "predictions.parquet"
    refine = "clarabel" if layout == "acc_gyro" else "none"
    assert main([
        "run", str(tmp_path / "dot"), "--sensor-map", str(sensor_map), "--checkpoint",
        str(checkpoint), "--calibration", str(calibration), "--urdf", str(urdf),
        "--span", span(*session.motion), "--horizons", f"1,{AHEAD}", "--refine", refine,
        "--out", str(out), "--no-progress",
        *(["--view", str(tmp_path / "run.rrd")] if layout == "acc_gyro" else []),
    ]) == 0  # fmt: skip
    table = pl.read_parquet(out)
    assert len(table) == len(frames["t"])
    kinds = set(table["status_kind"])
    assert kinds == ({"solved"} if layout == "acc_gyro" else {"skipped"})
    if layout == "acc_gyro":  # the 3-D view's recording: every frame, read back
        from test_view import _chunks, _rows

        batches, _ = _chunks(tmp_path / "run.rrd")
        for entity in ("/world/body/estimate", "/world/body/ahead_30", "/imu/gyro"):
            assert _rows(batches[entity]) == list(range(len(frames["t"]))), entity

    # The calibrated signals are the clean inputs, to the noise the files were written with.
    from pinkp.imu import read_recording

    recording = read_recording(sorted((tmp_path / "dot").glob("*.csv")), session.sensor_map)
    x = ImuCalibration.from_dict(json.loads(calibration.read_text())).apply(
        recording.specific_force, recording.orientation, recording.gyro
    )
    motion = recording.span(*session.motion)
    angle = np.degrees(rotation_angle(np.swapaxes(x.ori[motion], -1, -2) @ frames["ori"]))
    assert np.median(angle) < 1.0 and angle.max() < 3.0, angle.max()  # 0.3 deg noise per axis
    acc_error = np.linalg.norm(x.acc[motion] - frames["acc"], axis=-1)
    assert np.median(acc_error) < 0.25, np.median(acc_error)
    if layout == "acc_gyro":
        gyro_error = np.linalg.norm(x.gyro[motion] - frames["gyro"], axis=-1)
        assert np.median(gyro_error) < 0.05, np.median(gyro_error)
    else:
        assert recording.gyro is None and x.gyro is None

    # Predictions within 10 % of the stream's on the clean inputs (both from the rest state).
    stream = Stream.from_checkpoint(
        checkpoint, urdf=urdf, refine=None if refine == "none" else refine
    )
    clean = [
        stream.step(frames["acc"][k], frames["ori"][k], frames["gyro"][k] if refine != "none"
                    else None, t=float(frames["t"][k]))
        for k in range(len(frames["t"]))
    ]  # fmt: skip
    clean_pmae = _pmae(np.array([p.s[AHEAD - 1] for p in clean]), frames["s"])
    joints = [f"s+{AHEAD}/{j}" for j in PAPER_JOINTS]
    files_pmae = _pmae(table.select(joints).to_numpy(), frames["s"])
    assert files_pmae == pytest.approx(clean_pmae, rel=0.10), (files_pmae, clean_pmae)


def test_calibrate_refuses_the_real_dot_sensors_where_they_moved(tmp_path, capsys):
    """The real Xsens DOT export (tests/fixtures/imu/xsens/dot: thighs, shanks and pelvis, no
    forearms; still for its first 1.6 s, then moving, and never held in a box): a stage over
    the motion is refused, naming a sensor that moved, and a still stage whose sensors are not
    in the reference orientation too; nothing is written."""
    from conftest import FIXTURES

    sensors = tmp_path / "sensors.toml"
    sensors.write_text(
        '[sensors]\nPelvis = "Pelvis"\nLTibia = "LeftLowerLeg"\nRTibia = "RightLowerLeg"\n'
        'LFemur = "LeftUpperLeg"\nRFemur = "RightUpperLeg"\n'
    )
    out = tmp_path / "calibration.json"
    dot = str(FIXTURES / "imu" / "xsens" / "dot")
    common = ["calibrate", dot, "--sensor-map", str(sensors), "--out", str(out)]
    assert main([*common, "--heading", "2:4", "--pose", "0:1"]) == 2
    error = capsys.readouterr().err
    assert "reference_orientation: sensor" in error and "moved during the calibration" in error
    assert main([*common, "--heading", "0:1", "--pose", "0.5:1.5"]) == 2
    assert "'Pelvis' is tilted" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob("*.partial"))
