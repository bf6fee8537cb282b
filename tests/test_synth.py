"""The synthetic dataset: signal consistency against finite differences, plausibility of the
motion (joint limits, gait shape, foot skate, arm tasks), schema, determinism."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET

import numpy as np
import polars as pl
import pytest
import torch

from pinkp.body import ARM_TASKS, FPS, LOCOMOTION_TASKS, PAPER_JOINTS, TASKS
from pinkp.dataset import schema
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel
from pinkp.synth import generate as synth
from pinkp.synth.generate import STORED_LINKS, generate
from pinkp.synth.imu import ImuNoise
from pinkp.synth.locomotion import contact_offset
from pinkp.synth.motion import (
    BOW_HIP_SHIFT,
    BOW_PELVIS,
    CURVINESS,
    DEG,
    SPINE,
    STANCE_POSTURE,
    GaitStyle,
    MotionModel,
    Schedule,
    SlowNoise,
)

DT = 1.0 / FPS


def _sequences(folder, split="train"):
    manifest = schema.read_manifest(folder)
    for record in schema.sequences(manifest, split):
        yield record, pl.read_parquet(folder / record["file"])


def _model(folder, subject) -> KinematicModel:
    manifest = schema.read_manifest(folder)
    record = next(s for s in manifest["subjects"] if s["name"] == subject)
    return KinematicModel.from_urdf(folder / record["urdf"])


def _relative_rms(estimate, truth):
    return np.sqrt(np.mean((estimate - truth) ** 2)) / np.sqrt(np.mean(truth**2))


class _Pooled:
    """Relative RMS pooled over many signals: sqrt(Σ error² / Σ truth²)."""

    def __init__(self):
        self.error = self.truth = 0.0

    def add(self, estimate, truth):
        self.error += float(np.sum((estimate - truth) ** 2))
        self.truth += float(np.sum(truth**2))

    @property
    def value(self) -> float:
        return np.sqrt(self.error / self.truth)


def test_velocities_are_derivatives_of_positions(clean_dataset):
    pooled = _Pooled()
    for _, frame in _sequences(clean_dataset):
        s = frame.select(pl.selectors.starts_with("s/")).to_numpy()
        sdot = frame.select(pl.selectors.starts_with("sdot/")).to_numpy()
        pooled.add((s[2:] - s[:-2]) / (2 * DT), sdot[1:-1])
    assert pooled.value < 0.03, pooled.value


def test_imu_signals_are_consistent_with_the_sensor_trajectory(clean_dataset):
    manifest = schema.read_manifest(clean_dataset)
    gyro_err, acc_err, worst = _Pooled(), _Pooled(), {}
    for record, frame in _sequences(clean_dataset):
        imus = [
            s.link
            for s in _model(clean_dataset, record["subject"]).sensors
            if s.type == "gyroscope"
        ]
        assert len(imus) == 17
        for link in imus:
            names = schema.imu_columns(link)
            R = schema.read_block(frame, names["R"], (3, 3))
            gyro = schema.read_block(frame, names["gyro"])
            p = schema.read_block(frame, names["p"])
            acc = schema.read_block(frame, names["acc"])
            # R^T Ṙ = [ω]x in the sensor frame.
            Rdot = (R[2:] - R[:-2]) / (2 * DT)
            W = np.swapaxes(R[1:-1], 1, 2) @ Rdot
            omega = 0.5 * np.stack(
                [W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], 1
            )
            gyro_err.add(omega, gyro[1:-1])
            second = (p[2:] - 2 * p[1:-1] + p[:-2]) / DT**2
            acc_err.add(second, acc[1:-1])
            worst[(record["task"], link)] = _relative_rms(second, acc[1:-1])
    assert manifest["noise"] is None
    assert gyro_err.value < 0.03, gyro_err.value
    # Pooled over the dataset as the bar says; no single signal is far off either.
    assert acc_err.value < 0.05, acc_err.value
    assert max(worst.values()) < 0.08, max(worst.items(), key=lambda kv: kv[1])


def test_schema_metadata_and_tasks(clean_dataset):
    manifest = schema.read_manifest(clean_dataset)
    assert sorted({r["task"] for r in manifest["sequences"]}) == sorted(TASKS)
    assert len(TASKS) == 7 and set(LOCOMOTION_TASKS) | set(ARM_TASKS) == set(TASKS)
    splits = {
        split: {r["subject"] for r in schema.sequences(manifest, split)}
        for split in ("train", "val", "test")
    }
    assert all(splits.values())
    assert not (
        splits["train"] & splits["val"]
        or splits["train"] & splits["test"]
        or splits["val"] & splits["test"]
    )
    record = manifest["sequences"][0]
    path = clean_dataset / record["file"]
    meta = schema.read_metadata(path)
    for key in (*schema.METADATA_KEYS, "seed"):
        assert key in meta
    subject = next(s for s in manifest["subjects"] if s["name"] == record["subject"])
    assert meta["urdf_sha256"] == subject["urdf_sha256"]
    assert meta["fps"] == "60" and meta["task"] == record["task"]
    frame = pl.read_parquet(path)
    model = _model(clean_dataset, record["subject"])
    expected = ["t"]
    expected += schema.joint_columns(model.joint_names, "s") + schema.joint_columns(
        model.joint_names, "sdot"
    )
    expected += [c for group in schema.base_columns().values() for c in group]
    for sensor in model.sensors:
        if sensor.type == "accelerometer":
            expected += [c for group in schema.imu_columns(sensor.link).values() for c in group]
    for link in STORED_LINKS:
        expected += [c for group in schema.link_columns(link).values() for c in group]
    assert frame.columns == expected
    assert all(dtype == pl.Float64 for dtype in frame.dtypes)
    assert len(frame) == record["frames"]
    np.testing.assert_allclose(np.diff(frame["t"].to_numpy()), DT)


def _limits(urdf_path):
    limits = {}
    for joint in ET.parse(urdf_path).getroot().iter("joint"):
        limit = joint.find("limit")
        if joint.get("type") == "revolute" and limit is not None:
            limits[joint.get("name")] = (float(limit.get("lower")), float(limit.get("upper")))
    return limits


def test_joint_angles_stay_within_the_models_anatomical_limits(clean_dataset):
    manifest = schema.read_manifest(clean_dataset)
    for record, frame in _sequences(clean_dataset):
        subject = next(s for s in manifest["subjects"] if s["name"] == record["subject"])
        for joint, (lo, hi) in _limits(clean_dataset / subject["urdf"]).items():
            s = frame[f"s/{joint}"].to_numpy()
            assert lo - 1e-9 <= s.min() and s.max() <= hi + 1e-9, (
                record["task"],
                joint,
                s.min(),
                s.max(),
            )


#: Pelvis speed (m/s) above which nobody walks: the runs of forward_walking_fast.
RUNNING_SPEED = 2.2


def _walking(frame, fraction=0.5):
    """Frames walking at more than ``fraction`` of the sequence's brisk walking speed (the 95th
    percentile below :data:`RUNNING_SPEED`), and the pelvis speed ``(T,)``."""
    speed = np.linalg.norm(schema.read_block(frame, schema.vector_columns("base/v"))[:, :2], axis=1)
    walk = speed < RUNNING_SPEED
    return walk & (speed > fraction * np.percentile(speed[walk], 95)), speed


def test_gait_shape_and_speed(clean_dataset):
    for record, frame in _sequences(clean_dataset):
        walking, speed = _walking(frame)
        if record["task"] == "forward_walking_normal":
            knee = np.degrees(frame["s/jLeftKnee_roty"].to_numpy())[walking]
            assert 50 < np.percentile(knee, 99.5) < 75
            assert 0.9 < np.median(speed[walking]) < 1.7
        # Stops and starts: standing for at least a second, and walking, in every sequence.
        # Standing, the pelvis still moves at up to about 0.1 m/s: it keeps the centre of mass
        # over the feet while the arms clap or wave.
        standing = speed < 0.12
        runs = np.diff(np.flatnonzero(np.diff(np.r_[0, standing.astype(int), 0])))[::2]
        assert runs.max() >= FPS and walking.mean() > 0.2, record["task"]


def test_walks_go_straight_on_or_curve():
    """Real walks do both (the Bandai recordings turn at a median 1.5 deg/s, the GAMES-105
    walk at 36): over many schedules, more than 15 % of the walks are nearly straight (an RMS
    turning rate under 3 deg/s; 23 % here) and more than 10 % keep curving (over 10 deg/s;
    35 %). The heading is a sum of sinusoids of the walked distance (∫e, the gait envelope's
    integral), so its RMS rate at a steady 1.2 m/s is 1.2 sqrt(Σ (2π f a)² / 2)."""
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(300):
        heading = Schedule.random(rng, 60.0, 1.2).heading
        terms = zip(heading.amplitudes, heading.frequencies, strict=True)
        rates.append(1.2 * np.degrees(np.sqrt(sum((2 * np.pi * f * a) ** 2 / 2 for a, f in terms))))
    rates = np.array(rates)
    assert (rates < 3.0).mean() > 0.15 and (rates > 10.0).mean() > 0.1, np.percentile(
        rates, [5, 50, 95]
    )


def _point_motion(frame, foot, offset):
    """Height ``(T,)`` and speed ``(T,)`` of the point at ``offset`` (Foot frame) of ``foot``."""
    names = schema.link_columns(foot)
    p = schema.read_block(frame, names["p"])
    R = schema.read_block(frame, names["R"], (3, 3))
    v, w = schema.read_block(frame, names["v"]), schema.read_block(frame, names["w"])
    r = R @ offset
    return p[:, 2] + r[:, 2], np.linalg.norm(v + np.cross(w, r), axis=1)


def _ball(model) -> np.ndarray:
    """The ball of the foot (the toe joint) in the Foot frame."""
    T = model.forward_kinematics(["LeftFoot", "LeftToe"], np.eye(4), np.zeros(model.dofs))
    return np.linalg.solve(T[0], T[1])[:3, 3]


def _sole_height(frame, model, foot):
    """Lowest height ``(T,)`` of heel, mid-foot and ball of ``foot``."""
    ball = _ball(model)
    heel = np.array([0.0, 0.0, ball[2]])
    return np.min(
        [_point_motion(frame, foot, o)[0] for o in (heel, contact_offset(model), ball)], 0
    )


def _sole_motion(frame, model):
    """Lowest height ``(T,)`` of heel, mid-foot and ball of both feet, and the speed ``(T,)``
    of the slowest of the two ankles and two balls."""
    feet = ("LeftFoot", "RightFoot")
    ball = _ball(model)
    speeds = [_point_motion(frame, f, o)[1] for f in feet for o in (np.zeros(3), ball)]
    return np.min([_sole_height(frame, model, f) for f in feet], 0), np.min(speeds, 0)


def test_stance_foot_does_not_slide(clean_dataset):
    """The stance foot is still: per walking frame of the locomotion tasks, the slowest of the
    two ankles and two balls of the feet (a real foot rolls over heel and ball, so one of them
    is at rest) moves at a median below 2 cm/s (imported real walking: about 3). No sole point
    goes through the floor."""
    slowest, per_task = [], {}
    for record, frame in _sequences(clean_dataset):
        if record["task"] not in LOCOMOTION_TASKS:
            continue
        heights, speeds = _sole_motion(frame, _model(clean_dataset, record["subject"]))
        walking, _ = _walking(frame)
        slow = speeds[walking]
        slowest.append(slow)
        per_task[record["task"]] = float(np.median(slow))
        assert heights.min() > -0.02, record["task"]
    assert np.median(np.concatenate(slowest)) < 0.02, per_task
    assert max(per_task.values()) < 0.04, per_task


def test_a_moving_foot_is_off_the_floor(clean_dataset):
    """Per locomotion task, the share of the feet's horizontal travel (of the contact point)
    in walking frames that happens with the sole within 1 cm of the floor: under a quarter
    in forward walking (a real foot rolls over heel and toe, the rest is swing), and under
    0.9 in side stepping (here about 0.8; with its lift a narrow bump in mid-swing, 0.9–1:
    the foot slides sideways along the floor; still the task that slides most)."""
    low = {}
    for record, frame in _sequences(clean_dataset):
        if record["task"] not in LOCOMOTION_TASKS:
            continue
        model = _model(clean_dataset, record["subject"])
        contact = contact_offset(model)
        walking = _walking(frame)[0][1:]
        for foot in ("LeftFoot", "RightFoot"):
            height = _sole_height(frame, model, foot)
            names = schema.link_columns(foot)
            R = schema.read_block(frame, names["R"], (3, 3))
            point = schema.read_block(frame, names["p"]) + R @ contact
            travel = np.linalg.norm(np.diff(point[:, :2], axis=0), axis=1) * walking
            low.setdefault(record["task"], []).append(
                travel[height[1:] < 0.01].sum() / travel.sum()
            )
    assert max(low["forward_walking_normal"]) < 0.25, low
    assert max(low["side_stepping"]) < 0.9, low


def test_every_predicted_joint_moves_in_every_sequence(clean_dataset):
    """Real clips leave at most a couple of the 31 predicted joints still; here none is
    (standard deviation above 0.5 deg in every task, side stepping included)."""
    for record, frame in _sequences(clean_dataset):
        s = np.degrees(frame.select([f"s/{j}" for j in PAPER_JOINTS]).to_numpy())
        still = [j for j, sd in zip(PAPER_JOINTS, s.std(0), strict=True) if sd < 0.5]
        assert not still, (record["task"], still)


def test_posture_varies_between_sequences(clean_dataset):
    """People hold their arms, shoulder girdles, trunks and legs differently (retargeted real
    walking: 20–35 deg shoulder abduction, elbows bent 25–50 deg, the girdle elevated by up to
    15 deg, the thorax twisted by ±20 deg at T9T8, the hips rotated by −22–15 deg): over one
    subject's locomotion sequences, the typical value of each spans well over the few
    degrees of a single posture."""
    medians: dict[str, list[float]] = {}

    def median(frame, joint):
        return float(np.median(np.degrees(frame[f"s/{joint}"].to_numpy())))

    for record, frame in _sequences(clean_dataset):
        if record["task"] not in LOCOMOTION_TASKS:
            continue
        twist = sum(median(frame, f"{joint}_rotz") for joint, _ in SPINE)
        medians.setdefault("trunk twist", []).append(twist)
        for side, mirror in (("Right", 1.0), ("Left", -1.0)):
            angles = {
                "abduction": 90 - mirror * median(frame, f"j{side}Shoulder_rotx"),
                "elbow": mirror * median(frame, f"j{side}Elbow_rotz"),
                "girdle elevation": -mirror * median(frame, f"j{side}C7Shoulder_rotx"),
                "hip rotation": mirror * median(frame, f"j{side}Hip_rotz"),
            }
            for name, angle in angles.items():
                medians.setdefault(name, []).append(angle)
    for key, values in medians.items():
        assert len(values) == (1 if key == "trunk twist" else 2) * len(LOCOMOTION_TASKS)
        assert max(values) - min(values) > 10, (key, values)


def test_knee_rotation_is_smooth_and_anatomical(clean_dataset):
    """The knee's axial rotation, which the leg IK solves, stays within the ±20 deg a flexed
    knee allows and moves no faster than about 4 rad/s (no jumps where the knee straightens or
    a foot turns); running, within ±35 deg and at most twice as fast (imported real running:
    up to 33 deg, and a median of 150 and up to 530 deg/s)."""
    for record, frame in _sequences(clean_dataset):
        _, speed = _walking(frame)
        running = speed > RUNNING_SPEED
        for side in ("Left", "Right"):
            rotation = np.degrees(frame[f"s/j{side}Knee_rotz"].to_numpy())
            rate = np.abs(np.degrees(frame[f"sdot/j{side}Knee_rotz"].to_numpy()))
            walking = np.abs(rotation[~running]).max()
            assert walking < 20 and np.abs(rotation).max() < 35, (record["task"], side, walking)
            assert rate[~running].max() < 250, (record["task"], side, rate[~running].max())
            assert rate.max() < 500, (record["task"], side, rate.max())


def _heading_frame(frame, vectors):
    """World ``vectors (T, 3)`` in the pelvis's heading frame (forward, left, up)."""
    R = schema.read_block(frame, schema.rotation_columns("base/R"), (3, 3))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = vectors[:, 0], vectors[:, 1]
    return np.stack([c * x + s * y, -s * x + c * y, vectors[:, 2]], 1), R


def test_pelvis_moves_like_a_walking_person(clean_dataset):
    """Steady walking (normal and fast, up to 1.5 m/s): the pelvis IMU's free acceleration
    has an RMS of at most 4 m/s² per axis (real walking: 1.3–3.5 horizontal, 1.7–3.7
    vertical) and, forward and vertically, no less than the calmest real walking, the pelvis
    bounces a few cm, and its tilt and list vary by 2–6 deg (std)."""
    for record, frame in _sequences(clean_dataset):
        acc, R = _heading_frame(
            frame, schema.read_block(frame, schema.imu_columns("Pelvis")["acc"])
        )
        walking, speed = _walking(frame)
        # While walking: standing pauses (up to 15 s) hold the pelvis nearly level.
        tilt = np.degrees(np.arcsin(-R[walking, 2, 0]))
        obliquity = np.degrees(np.arctan2(R[walking, 2, 1], R[walking, 2, 2]))
        assert 1.5 < tilt.std() < 6 and 2 < obliquity.std() < 6, (record["task"], tilt.std())
        if record["task"] not in ("forward_walking_normal", "forward_walking_fast"):
            continue
        steady = walking & (speed < 1.5)
        rms = np.sqrt(np.mean(acc[steady] ** 2, axis=0))
        assert np.all(rms < 4.0) and np.all(rms[[0, 2]] > 1.2), (record["task"], rms)
        height = schema.read_block(frame, schema.vector_columns("base/p"))[steady, 2]
        assert 0.02 < np.ptp(height) < 0.12, record["task"]


def _high_pass(x: np.ndarray) -> np.ndarray:
    """``x`` without its slow drift (1 s mean), the first and last second dropped."""
    kernel = np.ones(FPS) / FPS
    return (x - np.convolve(x, kernel, mode="same"))[FPS:-FPS]


def test_pelvis_leads_with_the_swinging_leg_and_the_thorax_counter_rotates(clean_dataset):
    """Forward walking: the pelvis turns its swinging leg's side forward (the left hip leads
    at the left heel strike, Kadaba et al. 1990), so its yaw moves with the left hip's
    flexion angle (``Hip_roty`` is negative in flexion, as a negative yaw turns the left hip
    forward), and the thorax counter-rotates (Stokes et al. 1989): T9T8's twist moves
    against it. Imported Bandai walking: correlations +0.6 and -0.87 (medians over 29 clips);
    GAMES-105: T9T8 -0.74. Both with the stride's slow drift (1 s mean) taken out."""
    for record, frame in _sequences(clean_dataset):
        if record["task"] != "forward_walking_normal":
            continue
        yaw = _high_pass(np.cumsum(frame["base/w/z"].to_numpy()) / FPS)
        hip = _high_pass(frame["s/jLeftHip_roty"].to_numpy())
        twist = _high_pass(frame["s/jT9T8_rotz"].to_numpy())
        assert np.corrcoef(yaw, hip)[0, 1] > 0.3, record["subject"]
        assert np.corrcoef(twist, hip)[0, 1] < -0.3, record["subject"]


def test_the_swinging_arm_abducts_as_it_swings_forward(clean_dataset):
    """Imported real walking (Bandai, GAMES-105) abducts each hanging arm as it flexes: the
    shoulder's ``rotx`` (90 deg less the abduction on the right, its negative on the left)
    moves against its ``rotz`` (flexion on the right, its negative on the left) on both
    sides, the stride harmonics in antiphase (within 25 deg in all four arms), not a quarter
    of a stride apart."""
    for record, frame in _sequences(clean_dataset):
        if record["task"] != "forward_walking_normal":
            continue
        for side in ("Left", "Right"):
            rotx = _high_pass(frame[f"s/j{side}Shoulder_rotx"].to_numpy())
            rotz = _high_pass(frame[f"s/j{side}Shoulder_rotz"].to_numpy())
            assert np.corrcoef(rotx, rotz)[0, 1] < -0.5, (record["subject"], side)


def test_arm_tasks_look_like_the_activity(clean_dataset):
    for record, frame in _sequences(clean_dataset):
        if record["task"] not in ARM_TASKS:
            continue
        model = _model(clean_dataset, record["subject"])
        s = frame.select(schema.joint_columns(model.joint_names, "s")).to_numpy()
        H = np.tile(np.eye(4), (len(frame), 1, 1))
        H[:, :3, 3] = schema.read_block(frame, schema.vector_columns("base/p"))
        H[:, :3, :3] = schema.read_block(frame, schema.rotation_columns("base/R"), (3, 3))
        T = model.forward_kinematics(["RightHandCOM", "LeftHandCOM", "Head"], H, s)
        right, left, head = T[:, 0, 2, 3], T[:, 1, 2, 3], T[:, 2, 2, 3]
        if record["task"] == "forward_walking_clapping_hands":
            gap = np.linalg.norm(T[:, 0, :3, 3] - T[:, 1, :3, 3], axis=1)
            assert gap.min() < 0.05 and np.ptp(gap) > 0.2
        elif record["task"] == "forward_walking_lifting_arms":
            assert (right - head).max() > 0.1 and (left - head).max() > 0.1
        else:  # waving: one hand up while the other hangs
            up = (right - head > 0.1) & (left - head < -0.2)
            assert (up | (left - head > 0.1) & (right - head < -0.2)).any()


def test_motion_is_c2_smooth(clean_dataset):
    """No jumps in acceleration, through starts, stops and task transitions. A jump J in s̈
    makes the second difference of ṡ over step h read J / h: twice what it reads over 2h,
    while for a C2 signal both estimate the same (bounded) jerk."""
    for record, frame in _sequences(clean_dataset):
        sdot = frame.select(pl.selectors.starts_with("sdot/")).to_numpy()
        fine = np.abs(sdot[2:] - 2 * sdot[1:-1] + sdot[:-2]).max(0) / DT**2
        coarse = np.abs(sdot[4:] - 2 * sdot[2:-2] + sdot[:-4]).max(0) / (2 * DT) ** 2
        assert np.all(fine <= 1.25 * coarse + 1e-6), (
            record["task"],
            (fine / (coarse + 1e-9)).max(),
        )


def test_same_seed_same_bytes_and_noise_model(tmp_path):
    kwargs = dict(
        train_subjects=1,
        minutes_per_task=0.1,
        val_subjects=0,
        test_subjects=0,
        tasks=("forward_walking_normal", "side_stepping"),
        progress=False,
    )
    a = generate(tmp_path / "a", seed=7, **kwargs)
    b = generate(tmp_path / "b", seed=7, **kwargs)
    c = generate(tmp_path / "c", seed=7, noise=None, **kwargs)
    for record in schema.read_manifest(a)["sequences"]:
        name = record["file"]
        assert (a / name).read_bytes() == (b / name).read_bytes()
        noisy, clean = pl.read_parquet(a / name), pl.read_parquet(c / name)
        joints = [col for col in clean.columns if col.startswith(("s/", "base/", "link/"))]
        assert noisy.select(joints).equals(clean.select(joints))  # noise touches the IMUs only
        names = schema.imu_columns("LeftLowerLeg")
        d_acc = schema.read_block(noisy, names["acc"]) - schema.read_block(clean, names["acc"])
        d_gyro = schema.read_block(noisy, names["gyro"]) - schema.read_block(clean, names["gyro"])
        noise = ImuNoise()
        # At least the white noise, less the std estimate's sampling error (about 2 % over
        # these 1000 values): the biases may happen to be small.
        assert 0.9 * noise.acc_white < d_acc.std() < 4 * (noise.acc_white + noise.acc_bias)
        assert 0.9 * noise.gyro_white < d_gyro.std() < 4 * (noise.gyro_white + noise.gyro_bias)
    assert (a / "urdf").is_dir() and schema.read_manifest(a)["subjects"][0]["urdf"].startswith(
        "urdf/"
    )


def test_default_dataset_is_regenerated_when_stale(tmp_path, monkeypatch):
    import pinkp.synth.generate as synth

    calls = []

    def fake_generate(folder, progress=True):
        calls.append(folder)
        folder.mkdir(parents=True, exist_ok=True)
        schema.write_manifest(
            folder, {"generator_version": synth.GENERATOR_VERSION, "sequences": []}
        )

    monkeypatch.setenv("PINKP_DATA", str(tmp_path / "default"))
    monkeypatch.setattr(synth, "generate", fake_generate)
    assert synth.ensure_default_dataset() == tmp_path / "default" and len(calls) == 1
    synth.ensure_default_dataset()
    assert len(calls) == 1  # current: reused
    schema.write_manifest(tmp_path / "default", {"generator_version": 0, "sequences": []})
    synth.ensure_default_dataset()
    assert len(calls) == 2  # stale: regenerated


#: An arm bout that never comes (a schedule's arms hanging throughout).
NO_ARM_BOUT = (1000.0, 2.0, 1.0, 1.0, 0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0)


def _standing_schedule(rng, duration: float, **fields) -> Schedule:
    """A random schedule of ``duration`` s in which the person stands throughout (the one
    walking ramp comes after the end), without bows or arm bouts, but for ``fields``."""
    return dataclasses.replace(
        Schedule.random(rng, duration, 1.0),
        **{
            "ramp_starts": (1000.0,), "ramp_durations": (1.0,), "ramp_steps": (1.0,),
            "side_sign": (1.0,), "run_steps": (0.0,), "bows": (), "arm_bouts": (NO_ARM_BOUT,),
        } | fields,
    )  # fmt: skip


def _scheduled_person(monkeypatch, tmp_path, urdf_text: str, schedule) -> KinematicModel:
    """The model of ``urdf_text``, with every sequence synthesised on ``schedule``."""
    monkeypatch.setattr(synth.Schedule, "random", staticmethod(lambda *_, **__: schedule))
    path = tmp_path / "person.urdf"
    path.write_text(urdf_text)
    return KinematicModel.from_urdf(path)


@pytest.mark.parametrize(("posture", "low"), [(0.0, 0.0), (1.0, 0.0), (0.5, 1.0)])
def test_the_shoulder_rocks_with_the_wave(urdf_66_text, tmp_path, monkeypatch, posture, low):
    """Real waves move the whole arm (Bandai ``bye``, ``byebye``, all 15 styles): the
    humerus abducts and flexes as the elbow flexes, so the right shoulder's ``rotx`` (90 deg
    less the abduction) moves against the elbow's flexion and its ``rotz`` (the flexion) with
    it. A person standing still waves with the right hand (1.5 Hz, from 2 to 6 s), high in
    front, sideways or low, with the shoulder, not only the elbow and the wrist."""
    rng = np.random.default_rng(5)
    waving = _standing_schedule(
        rng, 8.0, arm_bouts=((2.0, 4.0, 0.15, 1.0, posture, 1.5, 0.5, 0.5, 1.0, low, 0.0, 0.0),)
    )
    model = _scheduled_person(monkeypatch, tmp_path, urdf_66_text, waving)
    motion = synth.synthesize_motion(
        model, "forward_walking_waving_arms", GaitStyle(), 8 / 60, rng, clap=0.0
    )
    held = slice(3 * FPS, 5 * FPS)  # the bout's easing in and out left out
    angles = {
        joint: motion.s[held, model.joint_names.index(f"jRight{joint}")]
        for joint in ("Elbow_rotz", "Shoulder_rotx", "Shoulder_rotz")
    }
    assert np.ptp(angles["Elbow_rotz"]) > 20 * DEG
    assert np.corrcoef(angles["Elbow_rotz"], angles["Shoulder_rotx"])[0, 1] < -0.9
    assert np.corrcoef(angles["Elbow_rotz"], angles["Shoulder_rotz"])[0, 1] > 0.9


def test_a_standing_bow_flexes_the_hips_and_moves_them_back_over_planted_feet(
    urdf_66_text, tmp_path, monkeypatch
):
    """A person standing still bows by 40 deg (3 s from 3 s on, held from 4 to 5 s): at the
    hold the pelvis pitches forward by its share of the bow and the spine flexes by the rest;
    the hips move back by about BOW_HIP_SHIFT sin(40 deg), so the legs lean back: the hips
    flex by the pelvis's pitch and the thighs' lean, and the ankles plantar-flex; the feet
    stay where they are (within 1 cm)."""
    depth = 40 * DEG
    rng = np.random.default_rng(3)
    standing = _standing_schedule(rng, 10.0, bows=((3.0, 3.0, depth),))
    model = _scheduled_person(monkeypatch, tmp_path, urdf_66_text, standing)
    motion = synth.synthesize_motion(
        model, "forward_walking_normal", GaitStyle(), 10 / 60, rng, clap=0.0
    )
    index = {name: i for i, name in enumerate(model.joint_names)}
    before, bowed = int(1.5 * FPS), int(4.5 * FPS)

    def change(joint):
        return motion.s[bowed, index[joint]] - motion.s[before, index[joint]]

    pose = motion.base.pose
    pitch = -np.arcsin(pose[:, 2, 0])  # forward pitch of the pelvis's x axis
    assert pitch[bowed] - pitch[before] == pytest.approx(BOW_PELVIS * depth, abs=3 * DEG)
    for side in ("Left", "Right"):
        lean = -change(f"j{side}Hip_roty") - BOW_PELVIS * depth
        assert 2 * DEG < lean < 12 * DEG
        assert change(f"j{side}Ankle_roty") > 3 * DEG  # plantar flexion: the shanks lean back
    spine = sum(change(f"{joint}_roty") for joint, _ in SPINE)
    assert spine == pytest.approx((1 - BOW_PELVIS) * depth, abs=3 * DEG)
    forward = pose[before, :3, 0]
    back = -(pose[bowed, :3, 3] - pose[before, :3, 3]) @ forward
    assert back == pytest.approx(BOW_HIP_SHIFT * np.sin(depth), abs=0.04)
    feet = model.forward_kinematics(["LeftFoot", "RightFoot"], pose, motion.s)[..., :3, 3]
    assert np.abs(feet - feet[0]).max() < 0.01


def _standing(urdf_66_text, tmp_path, monkeypatch, **stance):
    """Joint angles and base poses of a person standing still for 8 s in ``stance`` (deg,
    :data:`STANCE_POSTURE`'s keys, the rest 0; no drift), and the model."""
    rng = np.random.default_rng(3)
    still = SlowNoise((0.0,), (0.1,), (0.0,))
    schedule = _standing_schedule(
        rng, 8.0, stance=tuple((stance.get(key, 0.0) * DEG, still) for key in STANCE_POSTURE)
    )
    model = _scheduled_person(monkeypatch, tmp_path, urdf_66_text, schedule)
    motion = synth.synthesize_motion(
        model, "forward_walking_normal", GaitStyle(), 8 / 60, rng, clap=0.0
    )
    return model, motion


def test_people_stand_wide_or_narrow_over_either_leg_on_bent_or_straight_knees(
    urdf_66_text, tmp_path, monkeypatch
):
    """Real people stand in many ways (retargeted Bandai standing: hips abducted by −6–15
    deg, shifted over one leg by up to 18, knees bent 3–32 deg), so the synthetic person does
    not stand with the hips within ±0.5 deg of neutral. Against standing neutrally, by
    the forward kinematics: a 6 deg ``width`` puts the feet 2 L sin 6° further apart (L: the
    hip-to-ankle length); an 8 deg ``shift`` moves the pelvis L sin 8° over the right foot;
    15 deg of ``knee`` bends both knees by about that; a 4 deg ``list`` raises the left hip
    and bends the right knee more than the left. The feet stay put and flat throughout."""
    hold = slice(2 * FPS, 7 * FPS)
    links = ["LeftUpperLeg", "RightUpperLeg", "LeftFoot", "RightFoot"]

    def stand(**stance):
        model, motion = _standing(urdf_66_text, tmp_path, monkeypatch, **stance)
        frames = model.forward_kinematics(links, motion.base.pose, motion.s)[hold]
        knees = [model.joint_names.index(f"j{side}Knee_roty") for side in ("Left", "Right")]
        return frames, motion.s[hold][:, knees]

    neutral, knees = stand()
    hips, feet = neutral[:, :2, :3, 3], neutral[:, 2:, :3, 3]
    length = float(np.linalg.norm(hips - feet, axis=-1).mean())
    left = neutral[:, 0, :3, 3] - neutral[:, 1, :3, 3]  # from the right hip to the left one
    left = left / np.linalg.norm(left, axis=-1, keepdims=True)

    def feet_apart(frames):
        return float(np.linalg.norm(frames[:, 2, :2, 3] - frames[:, 3, :2, 3], axis=-1).mean())

    def pelvis_left_of_feet(frames):
        centre = frames[:, :2, :3, 3].mean(1) - frames[:, 2:, :3, 3].mean(1)
        return float(np.einsum("ti,ti->t", centre, left).mean())

    for frames, _ in (stand(), stand(width=6.0), stand(shift=8.0), stand(list=4.0)):
        for foot in (2, 3):
            assert np.ptp(frames[:, foot, :3, 3], axis=0).max() < 0.005  # planted
            assert abs(frames[:, foot, 2, 2].mean() - 1) < 1e-2  # flat (cos 8 deg)

    wide, _ = stand(width=6.0)
    assert feet_apart(wide) - feet_apart(neutral) == pytest.approx(
        2 * length * np.sin(6 * DEG), rel=0.3
    )
    shifted, _ = stand(shift=8.0)
    moved = pelvis_left_of_feet(shifted) - pelvis_left_of_feet(neutral)
    assert moved == pytest.approx(-length * np.sin(8 * DEG), rel=0.3)
    _, bent = stand(knee=15.0)
    assert np.degrees(bent - knees).mean(0) == pytest.approx([15.0, 15.0], abs=4.0)
    listed, listed_knees = stand(list=4.0)
    rise = (listed[:, 0, 2, 3] - listed[:, 1, 2, 3]).mean() - (hips[:, 0, 2] - hips[:, 1, 2]).mean()
    hip_width = float(np.linalg.norm(hips[:, 0] - hips[:, 1], axis=-1).mean())
    assert rise == pytest.approx(hip_width * np.sin(4 * DEG), rel=0.3)
    left_minus_right = np.degrees(listed_knees[:, 0] - listed_knees[:, 1]).mean()
    assert left_minus_right < -2.0


def test_a_run_has_flight_phases_and_a_bouncing_pelvis(urdf_66_text, tmp_path, monkeypatch):
    """A fast walker breaks into a run (from 4 s, at 1.35 times the walking level) and keeps
    running: in the steady run (8–14 s) both feet are off the floor in flight phases, where the
    pelvis falls freely (its acceleration about -g); the pelvis bounces by 4–12 cm; the
    slowest point of the feet moves no faster than in real running (imported Bandai runs and
    dashes: a median of 40 and 70 cm/s over all frames, flights included), and slower on the
    floor; the cadence and speed are a run's (1.3–1.8 strides/s,
    2.2–4.5 m/s) and so are the knees (30–55 deg at mid-stance, 90–130 deg in swing:
    Novacheck 1998)."""
    rng = np.random.default_rng(5)
    level = synth.PROFILES["forward_walking_fast"].speed
    running = dataclasses.replace(
        Schedule.random(rng, 14.0, level),
        ramp_starts=(1.0, 4.0), ramp_durations=(1.0, 1.5), ramp_steps=(level, 0.35 * level),
        side_sign=(1.0, 1.0), run_steps=(0.0, 1.0),
    )  # fmt: skip
    model = _scheduled_person(monkeypatch, tmp_path, urdf_66_text, running)
    columns = synth.synthesize(
        model, "forward_walking_fast", GaitStyle(), 14 / 60, rng, noise=None, clap=0.0
    )
    frame = pl.DataFrame(columns)[8 * FPS :]
    lowest, slowest = _sole_motion(frame, model)
    flight = lowest > 0.01
    assert 0.1 < flight.mean() < 0.45, flight.mean()
    acc = schema.read_block(frame, schema.imu_columns("Pelvis")["acc"])[:, 2]
    assert -12 < np.mean(acc[flight]) < -6, np.mean(acc[flight])
    height = schema.read_block(frame, schema.vector_columns("base/p"))[:, 2]
    assert 0.04 < np.ptp(height) < 0.12, np.ptp(height)
    assert np.median(slowest) < 0.5 and np.median(slowest[lowest < 0.005]) < 0.3
    speed = np.linalg.norm(schema.read_block(frame, schema.vector_columns("base/v"))[:, :2], axis=1)
    assert 2.2 < np.median(speed) < 4.5, np.median(speed)
    knee = np.degrees(frame["s/jLeftKnee_roty"].to_numpy())
    swings = np.flatnonzero((knee[1:-1] > knee[:-2]) & (knee[1:-1] >= knee[2:]) & (knee[1:-1] > 70))
    assert 1.3 < FPS / np.median(np.diff(swings)) < 1.8
    assert 90 < np.median(knee[swings + 1]) < 130
    left_down = _point_motion(frame, "LeftFoot", _ball(model))[0] < 0.005
    assert 30 < np.median(knee[left_down]) < 55, np.median(knee[left_down])


def test_side_steppers_keep_facing_the_same_way(urdf_66_text, tmp_path, monkeypatch):
    """People step sideways to keep facing something and reorient between bouts: on one
    schedule whose walk curves as much as any (every heading term at the top of
    :data:`CURVINESS`), the forward walker turns by more than 30 deg over 3–18 s and the side
    stepper by under a fifth of that (here 258 and 25 deg); under the side stepper's planted
    feet the legs' IK adds less than 2.5 deg std of hip axial rotation to the nominal gait
    (1.9 here; turning as the walker does: 10.6)."""
    rng = np.random.default_rng(7)
    curving = _standing_schedule(  # but walking from 1 s on
        rng, 20.0, ramp_starts=(1.0,),
        heading=SlowNoise.random(rng, (1.4, 1.4), (1 / 40, 1 / 12)).scaled(CURVINESS[1]),
    )  # fmt: skip
    model = _scheduled_person(monkeypatch, tmp_path, urdf_66_text, curving)
    turned, added = {}, {}
    for task in ("forward_walking_normal", "side_stepping"):
        motion = synth.synthesize_motion(model, task, GaitStyle(), 20 / 60, rng, clap=0.0)
        steady = (motion.t > 3.0) & (motion.t < 18.0)
        R = motion.base.pose[steady, :3, :3]
        turned[task] = np.degrees(np.ptp(np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))))
        nominal = MotionModel(model.joint_names, task, GaitStyle(), curving).trajectories(
            torch.as_tensor(motion.t[steady])
        )[0]
        hip = model.joint_names.index("jLeftHip_rotz")
        added[task] = np.degrees(np.std(motion.s[steady, hip] - nominal[:, hip].numpy()))
    assert turned["forward_walking_normal"] > 30, turned
    assert turned["side_stepping"] < turned["forward_walking_normal"] / 5, turned
    assert added["side_stepping"] < 2.5, added


def test_bad_synthesis_arguments_are_input_errors(tmp_path):
    schedule = Schedule.random(np.random.default_rng(0), 2.0, 1.0)
    with pytest.raises(InputError, match="unknown task 'juggling'"):
        MotionModel(("jLeftKnee_roty",), "juggling", GaitStyle(), schedule)
    with pytest.raises(InputError, match="unknown tasks"):
        generate(tmp_path / "x", tasks=("juggling",), progress=False)
    with pytest.raises(InputError, match="training subject"):
        generate(tmp_path / "x", train_subjects=0, progress=False)
    assert not any(tmp_path.iterdir())  # nothing written
