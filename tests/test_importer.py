"""BVH / MVNX import: skeleton detection, a BVH round trip through IK, every real recording,
the real IMU columns of MVNX, and the dataset folder the importer writes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from conftest import GAMES105, RECORDINGS, RECORDINGS_REASON, needs_recordings, recorded
from scipy.spatial.transform import Rotation

from pinkp.body import PAPER_JOINTS
from pinkp.dataset import schema
from pinkp.dataset.windows import WindowDataset
from pinkp.errors import OutputFolderError, RecordingError
from pinkp.humanmodel import human_urdf
from pinkp.kinematics import KinematicModel
from pinkp.mocap.bvh import Bvh, read_bvh, write_bvh
from pinkp.mocap.importer import bvh_motion, import_recordings, main
from pinkp.mocap.mvnx import read_mvnx
from pinkp.mocap.retarget import SourceMotion, flat_foot_offsets
from pinkp.mocap.skeletons import FAMILIES, MODEL_PARENT, detect
from pinkp.synth.legs import stance_speed

BANDAI = recorded("bandai1")
DEG = np.pi / 180


def _joint_names(path: Path) -> list[str]:
    bvh = read_bvh(path)
    return [n for n, end in zip(bvh.names, bvh.is_end, strict=True) if not end]


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        pytest.param(BANDAI / "dataset-1_walk_normal_001.bvh", "bandai", marks=needs_recordings),
        (GAMES105 / "walk_forward.bvh", "games105"),
        pytest.param(recorded("mvnx/test_mocap.bvh"), "xsens", marks=needs_recordings),
    ],
)
def test_detects_the_real_skeletons(path, expected):
    assert detect(_joint_names(path)).name == expected


# The CMU naming of the common BVH conversions, and Mixamo's (prefixed) naming.
CMU = [
    "Hips",
    "LHipJoint",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToeBase",
    "RHipJoint",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToeBase",
    "LowerBack",
    "Spine",
    "Spine1",
    "Neck",
    "Neck1",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "LeftFingerBase",
    "LeftHandIndex1",
    "LThumb",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "RightFingerBase",
    "RightHandIndex1",
    "RThumb",
]
MIXAMO = [
    f"mixamorig:{n}"
    for n in [
        "Hips",
        "Spine",
        "Spine1",
        "Spine2",
        "Neck",
        "Head",
        "LeftShoulder",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
        "RightShoulder",
        "RightArm",
        "RightForeArm",
        "RightHand",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "LeftToeBase",
        "RightUpLeg",
        "RightLeg",
        "RightFoot",
        "RightToeBase",
    ]
]


def test_detects_cmu_and_mixamo_naming():
    assert detect(CMU).name == "cmu"
    assert detect(MIXAMO).name == "mixamo"
    # Without the prefix Mixamo is still told apart from CMU by its third spine joint.
    assert detect([n.split(":")[1] for n in MIXAMO]).name == "mixamo"
    assert detect([*MODEL_PARENT, "Pelvis"]).name == "xsens_segments"


def test_unknown_skeleton_names_what_is_missing():
    with pytest.raises(RecordingError, match="lacks"):
        detect(["Hips", "Spine", "Head", "LeftArm"])


def test_every_family_maps_required_links_to_distinct_joints():
    for skeleton in FAMILIES:
        names = list(skeleton.joints.values())
        assert len(set(names)) == len(names), skeleton.name
        assert set(skeleton.joints) <= set(MODEL_PARENT) | {"Pelvis"}


# ---------------------------------------------------------------------------------------------
# Round trip: a known motion of the model, written as a BVH (y up, centimetres, ZXY channels,
# T-pose rest), imported onto the same model, gives back its joint angles.

Y_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # file axes -> world
XSENS = next(s for s in FAMILIES if s.name == "xsens")


#: The joints of hips, knees, shoulders and elbows: every family's map determines them.
LIMB_JOINTS = tuple(
    j for j in PAPER_JOINTS if any(k in j for k in ("Hip", "Knee", "Shoulder_", "Elbow"))
)


def _known_motion(
    model: KinematicModel, joints=PAPER_JOINTS, seconds: float = 4.0, fps: float = 60.0
):
    t = np.arange(round(seconds * fps)) / fps
    rng = np.random.default_rng(3)
    s = np.zeros((len(t), model.dofs))
    limits = model.joint_limits
    for name in joints:
        j = model.joint_names.index(name)
        lo, hi = limits[j]
        centre = np.clip(0.0, lo + 0.35, hi - 0.35)
        amplitude = min(0.3, centre - lo - 0.05, hi - centre - 0.05)
        freq, phase = rng.uniform(0.4, 1.0), rng.uniform(0, 2 * np.pi)
        s[:, j] = centre + amplitude * np.sin(2 * np.pi * freq * t + phase)
    pose = np.tile(np.eye(4), (len(t), 1, 1))
    yaw = 0.3 * np.sin(0.5 * t)
    pose[:, :3, :3] = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    pose[:, :3, 3] = np.stack([0.8 * t, 0.1 * np.sin(t), 0.95 + 0.02 * np.sin(4 * t)], -1)
    return t, s, pose


def _depth_first(links: tuple[str, ...]) -> list[str]:
    """The links in BVH file order: each joint followed by its subtree."""
    order: list[str] = []

    def visit(link: str) -> None:
        order.append(link)
        for child in links:
            if child != "Pelvis" and _mapped(child, links) == link:
                visit(child)

    visit("Pelvis")
    return order


def _as_bvh(
    model: KinematicModel,
    s,
    pose,
    fps: float,
    skeleton=XSENS,
    rest_s: np.ndarray | None = None,
    toe_dip_deg: float = 0.0,
) -> Bvh:
    """The motion as a BVH of ``skeleton``'s joint names whose rest pose is the model at
    ``rest_s`` (default: the T-pose): global joint frames are the links' rotations relative to
    that rest, in the file's axes. The skeleton's toe joints sit ``toe_dip_deg`` further down
    the foot than the model's (a skeleton convention, as Bandai's)."""
    links = _depth_first(skeleton.links())
    T = model.forward_kinematics(list(links), pose, s)
    rest_s = np.zeros(model.dofs) if rest_s is None else rest_s
    rest = model.forward_kinematics(list(links), np.eye(4), rest_s)
    parents = [-1] + [links.index(_mapped(link, links)) for link in links[1:]]
    relative = T[..., :3, :3] @ np.swapaxes(rest[:, :3, :3], -1, -2)
    R_file = Y_UP.T @ relative @ Y_UP
    local = R_file.copy()
    for i, p in enumerate(parents):
        if p >= 0:
            local[:, i] = np.swapaxes(R_file[:, p], -1, -2) @ R_file[:, i]
    euler = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler("ZXY", degrees=True)
    euler = euler.reshape(len(s), len(links), 3)
    root = 100 * T[:, 0, :3, 3] @ Y_UP  # world -> file axes, centimetres
    motion = np.concatenate([root, euler.reshape(len(s), -1)], axis=1)
    offsets = np.zeros((len(links), 3))
    dip = Rotation.from_euler("y", toe_dip_deg, degrees=True).as_matrix()
    for i, p in enumerate(parents):
        if p >= 0:
            bone = rest[i, :3, 3] - rest[p, :3, 3]
            offsets[i] = 100 * (dip @ bone if links[i].endswith("Toe") else bone) @ Y_UP
    rotations = ("Zrotation", "Xrotation", "Yrotation")
    channels = [("Xposition", "Yposition", "Zposition", *rotations)] + [rotations] * (
        len(links) - 1
    )
    return Bvh(
        names=tuple(skeleton.joints[link] for link in links),
        parents=np.array(parents),
        offsets=offsets,
        channels=tuple(channels),
        is_end=np.zeros(len(links), dtype=bool),
        frame_time=1 / fps,
        motion=motion,
    )


def _mapped(link: str, links) -> str:
    parent = MODEL_PARENT[link]
    while parent not in links:
        parent = MODEL_PARENT[parent]
    return parent


@pytest.fixture(scope="module")
def subject(tmp_path_factory):
    folder = tmp_path_factory.mktemp("subject")
    text = human_urdf(1.72, 68.0, name="roundtrip")
    (folder / "subject.urdf").write_text(text)
    return folder / "subject.urdf", KinematicModel.from_urdf_string(text)


def _round_trip(tmp_path, urdf, model, joints, **bvh):
    t, s, pose = _known_motion(model, joints)
    path = tmp_path / "known.bvh"
    write_bvh(path, _as_bvh(model, s, pose, fps=60.0, **bvh))
    out, reports = import_recordings(
        "bvh", [path], tmp_path / "ds", urdf=urdf, noise=None, progress=False, task="known"
    )
    assert reports[0].status == "ok"
    frame = pl.read_parquet(next(out.glob("*.parquet")))
    # Away from the ends, where the zero-phase filter's padding reflects the motion.
    inner = slice(30, -30)
    recovered = schema.read_block(frame, schema.joint_columns(joints, "s"))[inner]
    truth = s[inner][:, [model.joint_names.index(j) for j in joints]]
    return reports[0], frame, t, pose, recovered, truth


def test_bvh_round_trip_recovers_joint_angles(tmp_path, subject):
    """Xsens naming maps every segment: all 31 joints, the base and the velocities return."""
    report, frame, t, pose, recovered, truth = _round_trip(tmp_path, *subject, PAPER_JOINTS)
    assert report.skeleton == "xsens"
    error = np.abs(recovered - truth)
    assert error.max() < 1.0 * DEG, (np.degrees(error.max(0)), PAPER_JOINTS)
    base = schema.read_block(frame, schema.base_columns()["p"])[30:-30]
    assert np.abs(base - pose[30:-30, :3, 3]).max() < 0.005
    sdot = schema.read_block(frame, schema.joint_columns(PAPER_JOINTS, "sdot"))[30:-30]
    central = np.gradient(truth, t[30:-30], axis=0)[1:-1]  # one-sided at the window's ends
    assert np.abs(sdot[1:-1] - central).max() < 3 * DEG


@pytest.mark.parametrize("name", ["bandai", "games105", "cmu", "mixamo", "xsens_segments"])
@pytest.mark.parametrize("rest", ["tpose", "apose"])
def test_round_trip_of_every_family_and_rest_pose(tmp_path, subject, name, rest):
    """Fewer spine joints and an A-pose rest (arm frames then found from the motion): hip,
    knee, shoulder and elbow angles still return."""
    urdf, model = subject
    rest_s = np.zeros(model.dofs)
    if rest == "apose":
        for side, sign in (("Right", 1.0), ("Left", -1.0)):
            rest_s[model.joint_names.index(f"j{side}Shoulder_rotx")] = sign * 45 * DEG
    skeleton = next(s for s in FAMILIES if s.name == name)
    report, _, _, _, recovered, truth = _round_trip(
        tmp_path, urdf, model, LIMB_JOINTS, skeleton=skeleton, rest_s=rest_s
    )
    assert report.skeleton == name
    error = np.degrees(np.abs(recovered - truth).max(0))
    legs = [i for i, j in enumerate(LIMB_JOINTS) if "Hip" in j or "Knee" in j]
    assert error[legs].max() < 1.0, dict(zip(LIMB_JOINTS, error.round(2), strict=True))
    assert error.max() < 5.0, dict(zip(LIMB_JOINTS, error.round(2), strict=True))


def test_a_skeleton_whose_toes_sit_lower_stands_on_flat_feet(tmp_path, subject):
    """A standing person (feet flat and still, arms waving) in a skeleton whose ankle-to-toe
    line dips 20 degrees more than the model's: the importer raises the toes by those 20
    degrees and the legs return as they were, the ankles not plantar-flexed by 20."""
    urdf, model = subject
    t = np.arange(180) / 60.0
    s = np.zeros((len(t), model.dofs))
    # Bent knees over flat feet: each ankle undoes its hip's and knee's pitch.
    truth = {}
    for side, hip, knee in (("Left", -10.0, 16.0), ("Right", -4.0, 7.0)):
        pitches = {"Hip": hip, "Knee": knee, "Ankle": -hip - knee}
        truth |= {f"j{side}{joint}_roty": deg * DEG for joint, deg in pitches.items()}
    for name, value in truth.items():
        s[:, model.joint_names.index(name)] = value
    feet = model.forward_kinematics(["LeftFoot", "RightFoot"], np.eye(4), s[0])
    np.testing.assert_allclose(feet[:, :3, 2], [[0, 0, 1], [0, 0, 1]], atol=1e-12)
    for name in ("jLeftShoulder_rotx", "jRightElbow_rotz"):
        s[:, model.joint_names.index(name)] = 0.4 * np.sin(2 * np.pi * t)
    pose = np.tile(np.eye(4), (len(t), 1, 1))
    pose[:, 2, 3] = 0.95
    path = tmp_path / "standing.bvh"
    write_bvh(path, _as_bvh(model, s, pose, fps=60.0, toe_dip_deg=20.0))
    out, reports = import_recordings(
        "bvh", [path], tmp_path / "ds", urdf=urdf, noise=None, progress=False, task="stand"
    )
    assert reports[0].status == "ok"
    raised = schema.read_manifest(out)["subjects"][0]["toe_raise_deg"]
    assert raised == pytest.approx({"Left": 20.0, "Right": 20.0}, abs=0.1)
    frame = pl.read_parquet(next(out.glob("*.parquet")))
    for name, value in truth.items():
        ankle = frame[f"s/{name}"].to_numpy()[30:-30]
        assert np.abs(ankle - value).max() < 0.5 * DEG, (name, np.degrees(ankle).round(2))


# ---------------------------------------------------------------------------------------------
# The real recordings.

GAMES105_BVH = sorted(GAMES105.glob("*.bvh"))
BANDAI_SAMPLE = [
    BANDAI / f"dataset-1_{c}_normal_001.bvh"
    for c in ("walk", "walk-back", "walk-left", "bye", "run", "bow")
]


@pytest.fixture(scope="module")
def bandai_dataset(tmp_path_factory):
    if RECORDINGS is None:
        pytest.skip(RECORDINGS_REASON)
    out = tmp_path_factory.mktemp("bandai") / "ds"
    folder, reports = import_recordings(
        "bvh",
        BANDAI_SAMPLE,
        out,
        task_from_name=r"dataset-1_(?P<task>[a-z-]+)_",
        subject="bandai-normal",
        progress=False,
    )
    return folder, reports


def test_bandai_imports_with_small_residuals(bandai_dataset):
    folder, reports = bandai_dataset
    assert [r.status for r in reports] == ["ok"] * len(BANDAI_SAMPLE)
    for r in reports:
        assert r.skeleton == "bandai"
        assert 1.4 < r.height < 2.0
        assert r.position_cm[0] < 3.0, r  # mean residual of the final IK pass
    manifest = schema.read_manifest(folder)
    assert set(manifest["tasks"]) == {"walk", "walk-back", "walk-left", "bye", "run", "bow"}
    assert set(manifest["locomotion_tasks"]) == {"walk", "walk-back", "walk-left", "run"}


def _walk_frame(folder: Path) -> pl.DataFrame:
    manifest = schema.read_manifest(folder)
    record = next(r for r in manifest["sequences"] if r["task"] == "walk")
    return pl.read_parquet(folder / record["file"])


def test_bandai_walking_is_gait(bandai_dataset):
    """Knee flexion peaks of 50-75 degrees and a stance foot that stays put (< 10 cm/s)."""
    folder, _ = bandai_dataset
    frame = _walk_frame(folder)
    for side in ("Left", "Right"):
        knee = frame[f"s/j{side}Knee_roty"].to_numpy()
        assert 50 * DEG < knee.max() < 75 * DEG, np.degrees(knee.max())
    v = np.stack(
        [
            np.linalg.norm(schema.read_block(frame, schema.link_columns(f)["v"]), axis=-1)
            for f in ("LeftFoot", "RightFoot")
        ]
    )
    stance = v.min(axis=0)  # the slower foot of each frame is the one on the ground
    assert np.median(stance) < 0.10, np.median(stance)


def test_imported_feet_stand_flat_wherever_they_stand_still(bandai_dataset):
    """A foot on the ground is level: in every clip, standing or walking or running, the
    imported foot's roll over the frames where it moves slower than 5 cm/s is within 5 deg
    of level (median). A foot frame offset from a positions-only IK cannot see the roll:
    with one, this style's walks stand on the edge of the left foot by 23-30 deg and its run
    by 29."""
    folder, _ = bandai_dataset
    manifest = schema.read_manifest(folder)
    for record in manifest["sequences"]:
        frame = pl.read_parquet(folder / record["file"])
        for side in ("Left", "Right"):
            columns = schema.link_columns(f"{side}Foot")
            R = schema.read_block(frame, columns["R"], (3, 3))
            speed = np.linalg.norm(schema.read_block(frame, columns["v"]), axis=-1)
            still = speed < 0.05
            if still.sum() < 10:
                continue
            roll = np.degrees(np.arcsin(R[still, 2, 1]))  # the foot's y axis out of level
            assert abs(np.median(roll)) < 5.0, (record["task"], side, np.median(roll))


def test_flat_foot_offsets_recover_a_skeletons_foot_frames():
    """A recording whose foot and toe segment frames differ from the model's by known
    rotations (as every skeleton's do): where the foot stands still, turned to any heading,
    the offsets come back exactly; frames where the foot moves, rolled at random, do not
    count; half a second of standing is needed."""
    rng = np.random.default_rng(4)
    offsets = {
        link: Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        for link in ("LeftFoot", "LeftToe")
    }
    T = 120
    heading = np.r_[np.linspace(-0.3, 0.2, 60), np.zeros(60)]
    model = Rotation.from_euler("z", heading[:, None]).as_matrix()
    # Still for the first second (turning in place, the toe at 7.5 cm/s), then sliding and
    # rolling.
    model[60:] = Rotation.from_rotvec(rng.normal(scale=0.5, size=(60, 3))).as_matrix()
    ankle = np.zeros((T, 3))
    ankle[60:, 0] = np.linspace(0.0, 1.0, 60)
    toe = ankle + model @ np.array([0.14, 0.0, -0.05])
    motion = SourceMotion(
        links=("Pelvis", "LeftFoot", "LeftToe"),
        positions=np.stack([ankle + np.array([0.0, 0.0, 0.9]), ankle, toe], axis=1),
        orientations=np.stack(
            [np.tile(np.eye(3), (T, 1, 1))] + [model @ offsets[k].T for k in offsets], axis=1
        ),
        fps=60.0,
    )
    found = flat_foot_offsets([motion])
    assert set(found) == set(offsets)
    for link, offset in offsets.items():
        np.testing.assert_allclose(found[link], offset, atol=1e-6)
    short = dataclasses.replace(
        motion, positions=motion.positions[32:], orientations=motion.orientations[32:]
    )  # 27 still frames (the last before the slide moves): under half a second
    assert flat_foot_offsets([short]) == {}
    assert set(flat_foot_offsets([short, short])) == set(offsets)  # pooled: 54 frames


def test_imported_dataset_feeds_windows(bandai_dataset):
    folder, _ = bandai_dataset
    data = WindowDataset(folder, "train", window=10, horizon=60)
    batch = data[[0, len(data) - 1]]
    assert batch["acc"].shape == (2, 10, 5, 3) and batch["s"].shape == (2, 60, 31)
    assert all(np.isfinite(v.numpy()).all() for v in batch.values())
    stats = json.loads((folder / "normalization.json").read_text())
    assert "imu/Pelvis/acc/x" in stats


def test_every_games105_bvh_imports(tmp_path):
    _out, reports = import_recordings("bvh", GAMES105_BVH, tmp_path / "ds", progress=False)
    assert [r.status for r in reports] == ["ok"] * len(GAMES105_BVH), [r.status for r in reports]
    assert {r.skeleton for r in reports} == {"games105"}


@needs_recordings
def test_the_xsens_bvh_export_imports(tmp_path):
    path = recorded("mvnx/test_mocap.bvh")
    _out, reports = import_recordings("bvh", [path], tmp_path / "ds", progress=False)
    assert [(r.status, r.skeleton) for r in reports] == [("ok", "xsens")]


def _file_flexion(path: Path, side: str) -> tuple[np.ndarray, np.ndarray]:
    """A CMU 3dsMax-friendly file's own hip and knee flexion (degrees) at its frames, in the
    model's conventions. Hip: the thigh's direction in the file's own pelvis frame (the
    ``Hips`` joint's, which stands upright facing +z in the rest pose: the toes point
    there), as the model's hip reads it (its ``rotx`` turns before ``roty``, so flexion,
    ``-roty``, is the arcsine of the unit thigh's forward component). Knee: the file's knee
    ``Xrotation`` channel (its knee bends about that axis alone)."""
    bvh = read_bvh(path)
    positions, rotations = bvh.global_poses()
    thigh = positions[:, bvh.index(f"{side}Knee")] - positions[:, bvh.index(f"{side}Hip")]
    in_pelvis = np.einsum("fji,fj->fi", rotations[:, bvh.index("Hips")], thigh)
    forward = in_pelvis[:, 2] / np.linalg.norm(in_pelvis, axis=-1)
    knee = bvh.index(f"{side}Knee")
    column = sum(len(c) for c in bvh.channels[:knee]) + bvh.channels[knee].index("Xrotation")
    return np.degrees(np.arcsin(forward)), bvh.motion[:, column]


@needs_recordings
def test_the_cmu_3dsmax_conversion_imports_and_its_legs_follow_the_file(tmp_path):
    """CMU 131_03 ("Start Hop Stop", 9 s at 120 fps), whose skeleton has zero-length
    LHipJoint/RHipJoint, lowerback, lowerneck and collars, imports as ``cmu_3dsmax``, and
    the imported hip and knee flexion (``s/j<Side>Hip_roty``, ``s/j<Side>Knee_roty``) follow
    the file's own (:func:`_file_flexion`): correlation >= 0.99 (measured 0.9955-0.9991),
    RMS <= 3 degrees (measured 1.4-1.6, over knees swinging through 130 degrees and hips
    through 50-70) and standard deviations within 10 % of the file's (measured 0.96-1.03).
    Retargeting that hangs the model's hips from CMU's pelvis joint, 10 cm above them, gives
    4.2-5.1 degrees RMS (hips and knees 4-5 degrees too straight): the RMS bar tells the two
    apart."""
    path = recorded("cmu/131_03.bvh")
    out, reports = import_recordings("bvh", [path], tmp_path / "ds", noise=None, progress=False)
    assert [(r.status, r.skeleton) for r in reports] == [("ok", "cmu_3dsmax")]
    assert reports[0].position_cm[0] < 1.0, reports[0]  # measured 0.4
    frame = pl.read_parquet(next(out.glob("*.parquet")))
    t = frame["t"].to_numpy()
    motion, _ = bvh_motion(path)
    times = np.arange(len(motion.positions)) / motion.fps
    inside = times <= t[-1]
    for side in ("Left", "Right"):
        ours = {
            "hip": -np.degrees(np.interp(times, t, frame[f"s/j{side}Hip_roty"].to_numpy())),
            "knee": np.degrees(np.interp(times, t, frame[f"s/j{side}Knee_roty"].to_numpy())),
        }
        for name, theirs in zip(("hip", "knee"), _file_flexion(path, side), strict=True):
            a, b = ours[name][inside], theirs[inside]
            r, rms = np.corrcoef(a, b)[0, 1], np.sqrt(np.mean((a - b) ** 2))
            spread = a.std() / b.std()
            assert r >= 0.99 and rms <= 3.0 and 0.9 <= spread <= 1.1, (side, name, r, rms, spread)


@needs_recordings
def test_mvnx_without_the_lower_leg_imus_fails_with_its_reason(tmp_path):
    path = recorded("mvnx/test_mocap.mvnx")
    missing = read_mvnx(path).missing_sensors(["LeftLowerLeg", "RightLowerLeg"])
    assert missing  # an upper-body configuration
    with pytest.raises(RecordingError, match="cannot be used for training"):
        import_recordings("mvnx", [path], tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()


@needs_recordings
def test_mvnx_real_imu_columns_are_the_recorded_signals(tmp_path):
    path = recorded("mvnx/Meri-020.mvnx")
    recording = read_mvnx(path)
    out, reports = import_recordings(
        "mvnx", [path], tmp_path / "ds", fps=recording.frame_rate, progress=False
    )
    assert reports[0].status == "ok"
    frame = pl.read_parquet(next(out.glob("*.parquet")))
    assert len(frame) == recording.frames
    for link in ("Pelvis", "LeftForeArm", "RightForeArm", "LeftLowerLeg", "RightLowerLeg"):
        i = recording.sensor_index(link)
        columns = schema.imu_columns(link)
        acc = schema.read_block(frame, columns["acc"])
        # MVNX 3 stores the specific force in the sensor frame: rotated, gravity removed.
        free = recording.sensor_orientation[:, i] @ recording.sensor_acceleration[:, i, :, None]
        np.testing.assert_allclose(acc, free[..., 0] - [0, 0, 9.80665], atol=1e-12)
        stored = schema.read_block(frame, columns["R"], (3, 3))
        # One constant mounting rotation M: stored = recorded @ M.
        M = np.swapaxes(recording.sensor_orientation[:, i], -1, -2) @ stored
        np.testing.assert_allclose(M, np.broadcast_to(M[0], M.shape), atol=1e-12)
        np.testing.assert_allclose(M[0] @ M[0].T, np.eye(3), atol=1e-12)
    assert schema.read_metadata(next(out.glob("*.parquet")))["imu"] == "recorded"


def test_refuses_a_foreign_output_folder(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    with pytest.raises(OutputFolderError):
        import_recordings("bvh", GAMES105_BVH[:1], out, progress=False)
    assert (out / "thesis.tex").read_text() == "precious"


def test_cli_prints_the_summary_and_splits_by_subject(tmp_path, capsys):
    files = [str(p) for p in GAMES105_BVH]
    code = main(["bvh", *files, "--out", str(tmp_path / "ds"), "--split-by", "subject"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "6 of 6 files imported" in printed and "games105" in printed
    manifest = schema.read_manifest(tmp_path / "ds")
    splits = {r["subject"]: r["split"] for r in manifest["sequences"]}
    assert len(splits) == 6 and "test" in splits.values() and "train" in splits.values()
    assert main(["bvh", str(tmp_path / "nothing.bvh"), "--out", str(tmp_path / "x")]) == 2
    assert main(["bvh", files[0], "--out", str(tmp_path / "y"), "--urdf", "missing.urdf"]) == 2
    assert "--urdf missing.urdf: no such file" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_physics_losses_vanish_at_the_ground_truth_of_a_real_recording(bandai_dataset):
    """Real motion moves the spine, shoulders and knee rotx: with those taken from the
    recording (context joints), L_FK and L_DK are zero at the recorded joint states."""
    import torch

    from pinkp.losses import PhysicsLoss

    folder, _ = bandai_dataset
    M, K = 10, 30
    data = WindowDataset(folder, "train", window=M, horizon=K, tasks=["bye"])
    assert len(data.context_joints) > 5  # real spine and shoulder motion
    record = next(r for r in schema.read_manifest(folder)["sequences"] if r["task"] == "bye")
    frame = pl.read_parquet(folder / record["file"])
    s = schema.read_block(frame, schema.joint_columns(PAPER_JOINTS, "s"))
    sdot = schema.read_block(frame, schema.joint_columns(PAPER_JOINTS, "sdot"))
    windows = torch.arange(0, len(data), 25)
    horizon = (windows[:, None] + M - 1 + torch.arange(K)).numpy()
    batch = data[windows]
    l_fk, l_dk = PhysicsLoss.for_dataset(data)(
        batch, torch.from_numpy(s[horizon]), torch.from_numpy(sdot[horizon])
    )
    assert float(l_fk) < 1e-12 and float(l_dk) < 1e-12


def _stance_speed(folder: Path, record: dict) -> np.ndarray:
    """:func:`pinkp.synth.legs.stance_speed` of one imported sequence."""
    manifest = schema.read_manifest(folder)
    subject = next(s for s in manifest["subjects"] if s["name"] == record["subject"])
    model = KinematicModel.from_urdf(folder / subject["urdf"])
    return stance_speed(model, pl.read_parquet(folder / record["file"]))


def _geometric_flexion(path: Path, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An independent retargeting of hip and knee flexion (degrees) at the recording's frames,
    from its joint centres alone: the knee angle between thigh and shank, the hip angle of the
    thigh in the pelvis's sagittal plane (pelvis axes from the hips and the trunk)."""
    motion, _ = bvh_motion(path)
    P = {link: motion.positions[:, i] for i, link in enumerate(motion.links)}
    y = P["LeftUpperLeg"] - P["RightUpperLeg"]
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    z = P["T8"] - P["Pelvis"]
    z -= y * np.sum(z * y, -1, keepdims=True)
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    thigh = P[f"{side}LowerLeg"] - P[f"{side}UpperLeg"]
    shank = P[f"{side}Foot"] - P[f"{side}LowerLeg"]
    hip = np.degrees(np.arctan2(np.sum(thigh * np.cross(y, z), -1), -np.sum(thigh * z, -1)))
    cos = (
        np.sum(thigh * shank, -1) / np.linalg.norm(thigh, axis=-1) / np.linalg.norm(shank, axis=-1)
    )
    times = np.arange(len(hip)) / motion.fps
    return times, hip, np.degrees(np.arccos(np.clip(cos, -1, 1)))


def _agrees_with_geometry(folder: Path, record: dict, path: Path) -> None:
    """Hip and knee flexion of an imported clip against :func:`_geometric_flexion`:
    correlation >= 0.9 and RMS <= 6 degrees (the issue's bar for held-out recordings)."""
    frame = pl.read_parquet(folder / record["file"])
    t = frame["t"].to_numpy()
    for side in ("Left", "Right"):
        times, hip, knee = _geometric_flexion(path, side)
        inside = times <= t[-1]
        ours = {
            "hip": -np.degrees(np.interp(times, t, frame[f"s/j{side}Hip_roty"].to_numpy())),
            "knee": np.degrees(np.interp(times, t, frame[f"s/j{side}Knee_roty"].to_numpy())),
        }
        for name, geometric in (("hip", hip), ("knee", knee)):
            a, b = ours[name][inside], geometric[inside]
            rms = np.sqrt(np.mean((a - b) ** 2))
            assert np.corrcoef(a, b)[0, 1] >= 0.9 and rms <= 6.0, (path.name, side, name, rms)


def test_games105_walks_agree_with_geometry(tmp_path):
    walks = [GAMES105 / "walkF.bvh", GAMES105 / "walk_and_turn_left.bvh"]
    out, _ = import_recordings("bvh", walks, tmp_path / "ds", progress=False, noise=None)
    for record in schema.read_manifest(out)["sequences"]:
        _agrees_with_geometry(out, record, GAMES105 / record["source"])


@needs_recordings
def test_all_of_bandai1_imports_and_walks_like_people(tmp_path):
    """Every clip of Bandai Namco's dataset 1 imports (about a minute). Every walking clip's
    hip and knee flexion agree with the independent geometric retargeting, and its knee
    peaks with the recording's own; normal walking peaks at 50-75 degrees (some styles lift
    the knee further in the recording itself); the stance foot is slower than 10 cm/s (median
    over clips: the bouncy "happy" style has no still foot in the recording either)."""
    files = sorted(BANDAI.glob("*.bvh"))
    assert len(files) == 174
    out, reports = import_recordings(
        "bvh",
        files,
        tmp_path / "ds",
        task_from_name=r"dataset-1_(?P<task>[a-z-]+)_",
        progress=False,
        noise=None,
    )
    assert [r.status for r in reports] == ["ok"] * len(files)
    manifest = schema.read_manifest(out)
    walks = [r for r in manifest["sequences"] if r["task"] == "walk"]
    assert len(walks) == 30
    stance = {}
    for record in walks:
        _agrees_with_geometry(out, record, BANDAI / record["source"])
        frame = pl.read_parquet(out / record["file"])
        for side in ("Left", "Right"):
            peak = np.degrees(frame[f"s/j{side}Knee_roty"].to_numpy().max())
            recorded = _geometric_flexion(BANDAI / record["source"], side)[2].max()
            assert abs(peak - recorded) < 6.0, (record["source"], side, peak, recorded)
            if "_normal_" in record["source"]:
                assert 50 < peak < 75, (record["source"], side, peak)
        stance[record["source"]] = float(np.median(_stance_speed(out, record)))
    assert np.median(list(stance.values())) < 0.10, stance
    assert max(v for k, v in stance.items() if "happy" not in k) < 0.15, stance


@needs_recordings
def test_mvnx4_free_acceleration_is_stored_as_recorded(tmp_path):
    """MVNX 4 records sensorFreeAcceleration: with the 5-IMU requirement lifted, the upper-body
    session imports and its IMU columns are the file's values (orientation up to the one
    constant mounting rotation)."""
    path = recorded("mvnx/test_mocap.mvnx")
    recording = read_mvnx(path)
    out, reports = import_recordings(
        "mvnx", [path], tmp_path / "ds", require_imus=(), progress=False
    )
    assert reports[0].status == "ok"
    frame = pl.read_parquet(next(out.glob("*.parquet")))
    assert len(frame) == recording.frames  # 60 Hz in, 60 Hz out
    for link in ("Pelvis", "T8", "LeftForeArm", "RightHand"):
        i = recording.sensor_index(link)
        columns = schema.imu_columns(link)
        np.testing.assert_array_equal(
            schema.read_block(frame, columns["acc"]), recording.sensor_free_acceleration[:, i]
        )
        stored = schema.read_block(frame, columns["R"], (3, 3))
        M = np.swapaxes(recording.sensor_orientation[:, i], -1, -2) @ stored
        np.testing.assert_allclose(M, np.broadcast_to(M[0], M.shape), atol=1e-12)
