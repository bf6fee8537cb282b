"""IMU calibration (pinkp.runtime.calibration) on raw signals made from the synthetic pipeline.

One continuous recording per case: sensors held in a box (heading reference), the subject in a
known pose, then a walking sequence of :func:`pinkp.synth.generate.synthesize`. Each physical sensor
sits on its URDF sensor frame with a random (large) rotation, reports its orientation in its own
gravity-aligned frame of random heading, its specific force and gyro in its own frame, with the
project's noise model (:class:`pinkp.synth.imu.ImuNoise`) on top. The truth is the clean
synthetic ``imu/<Link>/R``, ``acc`` and ``gyro``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest
from conftest import ROOT, random_rotation

from pinkp.body import FPS, GRAVITY, IMU_LINKS, sensor_frame
from pinkp.errors import InputError, UnknownNameError
from pinkp.kinematics import KinematicModel
from pinkp.rotations import exp_so3
from pinkp.runtime.calibration import (
    ImuCalibration,
    calibrate,
    calibration_pose,
)
from pinkp.synth.generate import synthesize
from pinkp.synth.imu import ImuNoise, ImuSignals
from pinkp.synth.motion import GaitStyle

DT = 1.0 / FPS
LINKS = list(IMU_LINKS)
N = len(LINKS)
BOX, POSE = 120, 120  # 2 s of heading reference, 2 s of known pose
WALK_SECONDS = 6.0
#: The project's noise model (accelerometer and gyro as generated datasets) with the orientation
#: error of a converged filter: 0.09 deg per axis at the start (yaw 0.26), random walk 0.017
#: deg/sqrt(s) (yaw 3x). Calibration absorbs the yaw error at calibration time; a tilt error
#: cannot be absorbed and shows in ``ori`` up to twice once the segment has turned: the expected
#: worst case is about 0.6 deg, under the 1 deg required.
NOISE = ImuNoise(ori_error=0.0015, ori_walk=0.0003)
#: With one reference frame for all sensors, each sensor's own heading error is not absorbed
#: either: the shared-reference tests keep it at the tilt level.
SHARED_NOISE = ImuNoise(ori_error=0.0015, ori_walk=0.0003, ori_yaw_factor=1.0)
#: The box is not level: a 2 deg tilt the heading projection must remove.
BOX_TILT = exp_so3(np.array([0.03, -0.02, 0.0]))
BOX_REFERENCE = exp_so3(np.array([0.0, 0.0, 0.4]))  # the box's known orientation in I


def _rz(psi: np.ndarray) -> np.ndarray:
    return exp_so3(np.stack([np.zeros_like(psi), np.zeros_like(psi), psi], -1))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


@pytest.fixture(scope="module")
def model() -> KinematicModel:
    return KinematicModel.from_urdf(ROOT / "urdf" / "human_66dof.urdf")


@pytest.fixture(scope="module")
def walk(model):
    """Clean URDF-sensor signals (T, N, ...) of 6 s of forward walking."""
    rng = np.random.default_rng(11)
    columns = synthesize(
        model, "forward_walking_normal", GaitStyle(), WALK_SECONDS / 60, rng, None, 0.0
    )

    def stack(link: str, key: str, shape: tuple[int, ...]) -> np.ndarray:
        names = [c for c in columns if c.startswith(f"imu/{link}/{key}/")]
        return np.stack([columns[c] for c in names], -1).reshape(-1, *shape)

    return {
        key: np.stack([stack(link, key, shape) for link in LINKS], 1)
        for key, shape in (("R", (3, 3)), ("acc", (3,)), ("gyro", (3,)))
    }


@dataclass
class Recording:
    """Raw signals of one session and the truth they were made from."""

    orientation: np.ndarray  # (T, N, 3, 3) R_{I'_k S_k}
    force: np.ndarray  # (T, N, 3) specific force in S_k
    gyro: np.ndarray  # (T, N, 3) in S_k
    heading: np.ndarray  # (N, 3, 3) true R_{I I'_k}
    mount: np.ndarray  # (N, 3, 3) true R_{U_k S_k}: the physical sensor on the URDF one

    def stage(self, name: str) -> slice:
        return {
            "box": slice(0, BOX),
            "pose": slice(BOX, BOX + POSE),
            "walk": slice(BOX + POSE, None),
        }[name]


def record(model, walk, pose_angles, seed=0, shared=False, noise=NOISE) -> Recording:
    """A box stage, a still pose stage and the walk, as live sensors would report them."""
    rng = np.random.default_rng(seed)
    mount = np.stack([random_rotation(rng) for _ in LINKS])
    psi = np.full(N, rng.uniform(-np.pi, np.pi)) if shared else rng.uniform(-np.pi, np.pi, N)
    heading = _rz(psi)
    frames = [sensor_frame(model, link) for link in LINKS]
    posed = model.forward_kinematics(frames, np.eye(4), pose_angles)[:, :3, :3]
    # In the box the physical sensor S_k is at BOX_TILT @ BOX_REFERENCE; its URDF frame U_k is
    # then at that times mountᵀ (S = U mount).
    boxed = BOX_TILT @ BOX_REFERENCE @ np.swapaxes(mount, -1, -2)
    R = np.concatenate(
        [np.broadcast_to(boxed, (BOX, N, 3, 3)), np.broadcast_to(posed, (POSE, N, 3, 3)), walk["R"]]
    )
    still = np.zeros((BOX + POSE, N, 3))
    acc = np.concatenate([still, walk["acc"]])
    gyro = np.concatenate([still, walk["gyro"]])
    orientation, force, omega = np.empty_like(R), np.empty_like(acc), np.empty_like(gyro)
    for k in range(N):
        clean = ImuSignals(R=R[:, k], acc=acc[:, k], gyro=gyro[:, k], p=np.zeros_like(acc[:, k]))
        measured = noise.apply(rng, clean, DT) if noise else clean
        # measured.acc = a + R_U n, so R_Uᵀ (measured.acc - g) = f_U + n.
        f_urdf = np.einsum("tji,tj->ti", R[:, k], measured.acc - GRAVITY)
        orientation[:, k] = heading[k].T @ measured.R @ mount[k]
        force[:, k] = f_urdf @ mount[k]
        omega[:, k] = measured.gyro @ mount[k]
    return Recording(orientation, force, omega, heading, mount)


def run_calibration(model, rec: Recording, pose="tpose", **kwargs) -> ImuCalibration:
    return calibrate(
        model,
        LINKS,
        rec.orientation[rec.stage("box")],
        rec.orientation[rec.stage("pose")],
        pose=pose,
        reference=BOX_REFERENCE,
        **kwargs,
    )


def walk_errors(calibration: ImuCalibration, rec: Recording, walk) -> dict[str, np.ndarray]:
    s = rec.stage("walk")
    out = calibration.apply(rec.force[s], rec.orientation[s], rec.gyro[s])
    return {
        "ori_deg": _angle_deg(out.ori, walk["R"]),  # (T, N)
        "acc": out.acc - walk["acc"],  # (T, N, 3)
        "gyro": out.gyro - walk["gyro"],
    }


def true_calibration(model, rec: Recording) -> ImuCalibration:
    """The calibration built from the truth of :func:`record`."""
    frames = [sensor_frame(model, link) for link in LINKS]
    T = model.forward_kinematics([*LINKS, *frames], np.eye(4), np.zeros(model.dofs))
    offset = np.swapaxes(T[:N, :3, :3], -1, -2) @ T[N:, :3, :3]  # R_{B U}
    return ImuCalibration(tuple(LINKS), rec.heading, offset @ rec.mount, offset)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def test_exact_calibration_recovers_clean_signals(model, walk):
    """The frame algebra alone: noise-free signals, the true calibration."""
    rec = record(model, walk, np.zeros(model.dofs), noise=None)
    err = walk_errors(true_calibration(model, rec), rec, walk)
    assert err["ori_deg"].max() < 1e-5
    assert np.abs(err["acc"]).max() < 1e-9
    assert np.abs(err["gyro"]).max() < 1e-9


@pytest.mark.parametrize("pose", ["tpose", "npose"])
def test_calibration_recovers_orientation_and_acceleration(model, walk, pose):
    rec = record(model, walk, calibration_pose(model, pose), seed=1)
    calibration = run_calibration(model, rec, pose=pose)
    truth = true_calibration(model, rec)
    # The estimates absorb the filters' error at calibration time (yaw sigma 0.26 deg).
    assert _angle_deg(calibration.heading, truth.heading).max() < 1.0
    assert _angle_deg(calibration.mounting, truth.mounting).max() < 1.0
    err = walk_errors(calibration, rec, walk)
    assert err["ori_deg"].max() < 1.0, err["ori_deg"].max(axis=0)
    # The noise floor: the same noisy signals through the exact calibration. Its acc error
    # is the accelerometer noise (white 0.03 + bias about 0.02 m/s² per axis) plus the
    # orientation filter's error times |f| (about 0.3 deg x 10 m/s² = 0.05 m/s²).
    floor = walk_errors(truth, rec, walk)
    acc_rms, floor_rms = rms(err["acc"]), rms(floor["acc"])
    assert floor_rms < 0.1
    assert acc_rms < 1.2 * floor_rms + 0.02, (acc_rms, floor_rms)
    assert rms(err["gyro"]) < 1.2 * rms(floor["gyro"]) + 0.002


def test_explicit_pose_angles(model, walk):
    """A pose given as joint angles (elbows bent, a knee flexed) works like the named ones."""
    rng = np.random.default_rng(5)
    angles = rng.uniform(-0.4, 0.4, model.dofs)
    rec = record(model, walk, angles, seed=2)
    err = walk_errors(run_calibration(model, rec, pose=angles), rec, walk)
    assert err["ori_deg"].max() < 1.0


def test_npose_hangs_the_arms_down(model):
    angles = calibration_pose(model, "npose")
    names = ["LeftUpperArm", "LeftHand", "RightUpperArm", "RightHand"]
    p = model.forward_kinematics(names, np.eye(4), angles)[:, :3, 3]
    for shoulder, hand in ((p[0], p[1]), (p[2], p[3])):
        arm = hand - shoulder
        assert arm[2] < -0.45 and np.hypot(arm[0], arm[1]) < 0.01 * np.linalg.norm(arm)
    assert np.count_nonzero(angles) == 2


def test_shared_reference_one_sensor_held(model, walk):
    """TransPose: one reference frame for all sensors; only the pelvis sensor was in the box."""
    rec = record(model, walk, np.zeros(model.dofs), seed=3, shared=True, noise=SHARED_NOISE)
    calibration = calibrate(
        model,
        LINKS,
        rec.orientation[rec.stage("box"), 0],
        rec.orientation[rec.stage("pose")],
        reference=BOX_REFERENCE,
        shared_reference=True,
    )
    assert np.allclose(calibration.heading, calibration.heading[0])
    err = walk_errors(calibration, rec, walk)
    assert err["ori_deg"].max() < 1.0
    # All five held: their common heading is used.
    all_held = run_calibration(model, rec, shared_reference=True)
    assert walk_errors(all_held, rec, walk)["ori_deg"].max() < 1.0


def test_shared_reference_refuses_different_headings(model, walk):
    rec = record(model, walk, np.zeros(model.dofs), seed=4, noise=None)
    with pytest.raises(InputError, match=r"reference_orientation.*share"):
        run_calibration(model, rec, shared_reference=True)


def test_glitched_frames_do_not_move_the_median(model, walk):
    rec = record(model, walk, np.zeros(model.dofs), seed=6)
    glitch = exp_so3(np.array([0.0, 0.5, 0.0]))  # 29 deg for 3 of 120 frames
    rec.orientation[BOX + 10 : BOX + 13, 1] = glitch @ rec.orientation[BOX + 10 : BOX + 13, 1]
    err = walk_errors(run_calibration(model, rec), rec, walk)
    assert err["ori_deg"].max() < 1.0


@pytest.mark.parametrize(
    "stage, argument", [("box", "reference_orientation"), ("pose", "pose_orientation")]
)
def test_moving_during_calibration_is_refused(model, walk, stage, argument):
    rec = record(model, walk, np.zeros(model.dofs), seed=7)
    s = rec.stage(stage)
    ramp = exp_so3(np.linspace(0, 1, BOX)[:, None] * np.array([0.0, 0.0, np.radians(20)]))
    rec.orientation[s, 2] = ramp @ rec.orientation[s, 2]
    with pytest.raises(InputError, match=f"{argument}: sensor 'RightForeArm' moved"):
        run_calibration(model, rec)
    # A looser threshold accepts the same recording.
    run_calibration(model, rec, max_spread=np.radians(15))


def test_calibration_roundtrips_through_json(model, walk):
    rec = record(model, walk, np.zeros(model.dofs), seed=8)
    calibration = run_calibration(model, rec)
    again = ImuCalibration.from_dict(json.loads(json.dumps(calibration.as_dict())))
    assert again.links == calibration.links
    s = rec.stage("walk")
    a = calibration.apply(rec.force[s], rec.orientation[s])
    b = again.apply(rec.force[s], rec.orientation[s])
    assert np.array_equal(a.ori, b.ori) and np.array_equal(a.acc, b.acc) and b.gyro is None
    with pytest.raises(InputError, match="mounting"):
        ImuCalibration.from_dict(
            {k: v for k, v in calibration.as_dict().items() if k != "mounting"}
        )


def test_apply_is_shape_polymorphic(model, walk):
    rec = record(model, walk, np.zeros(model.dofs), seed=9)
    calibration = run_calibration(model, rec)
    f, R, w = rec.force[-4:], rec.orientation[-4:], rec.gyro[-4:]
    batch = calibration.apply(
        f.reshape(2, 2, N, 3), R.reshape(2, 2, N, 3, 3), w.reshape(2, 2, N, 3)
    )
    single = calibration.apply(f[3], R[3], w[3])
    assert batch.ori.shape == (2, 2, N, 3, 3) and batch.acc.shape == (2, 2, N, 3)
    assert np.allclose(batch.ori[1, 1], single.ori) and np.allclose(batch.gyro[1, 1], single.gyro)
    assert np.allclose(batch.acc[1, 1], single.acc)


def test_bad_inputs_raise_input_error(model, walk):
    rec = record(model, walk, np.zeros(model.dofs), seed=10, noise=None)
    box, pose = rec.orientation[rec.stage("box")], rec.orientation[rec.stage("pose")]
    with pytest.raises(InputError, match="pose_orientation must have shape"):
        calibrate(model, LINKS, box, pose[:, :4], reference=BOX_REFERENCE)
    bad = box.copy()
    bad[3, 1, 0, 0] = np.nan
    with pytest.raises(InputError, match="reference_orientation has non-finite"):
        calibrate(model, LINKS, bad, pose, reference=BOX_REFERENCE)
    with pytest.raises(InputError, match=r"pose_orientation\[5, 2\] is not a rotation"):
        scaled = pose.copy()
        scaled[5, 2] *= 1.01
        calibrate(model, LINKS, box, scaled, reference=BOX_REFERENCE)
    with pytest.raises(InputError, match="reference is not a rotation"):
        calibrate(model, LINKS, box, pose, reference=-BOX_REFERENCE)  # a reflection
    with pytest.raises(InputError, match="tilted"):  # the box was upside down
        calibrate(model, LINKS, box, pose, reference=exp_so3(np.array([np.pi, 0, 0])))
    with pytest.raises(InputError, match="pose must be"):
        calibrate(model, LINKS, box, pose, pose="sitting", reference=BOX_REFERENCE)
    with pytest.raises(InputError, match="pose must have shape"):
        calibrate(model, LINKS, box, pose, pose=np.zeros(3), reference=BOX_REFERENCE)
    with pytest.raises(UnknownNameError):
        calibrate(model, ["Pelvis", "Tail"], box[:, :2], pose[:, :2])
    calibration = calibrate(model, LINKS, box, pose, reference=BOX_REFERENCE)
    f, R = rec.force[-1], rec.orientation[-1]
    with pytest.raises(InputError, match="specific_force must have shape"):
        calibration.apply(f[:3], R)
    with pytest.raises(InputError, match=r"orientation.* is not a rotation"):
        calibration.apply(f, 2 * R)
    with pytest.raises(InputError, match="leading dimensions"):
        calibration.apply(np.stack([f, f, f]), np.stack([R, R]))
