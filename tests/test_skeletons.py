"""Skeleton maps beyond the built-in families: zero-length and coincident joints merged into
their parent's place, joint maps (``--joint-map FILE.toml``) that override or complete a
family, and the refusal of a skeleton that cannot be mapped, which names the segments it could
not place and the option that places them. The BVH files are hand-written here, their motion
known, so no recordings are needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from conftest import FIXTURES

from pinkp.errors import InputError, RecordingError
from pinkp.mocap.bvh import Bvh, bvh_string, read_bvh_string
from pinkp.mocap.importer import bvh_motion, import_recordings, main
from pinkp.mocap.retarget import placement
from pinkp.mocap.skeletons import (
    choose,
    detect,
    family,
    read_joint_map,
    with_joint_map,
)

JOINT_MAPS = FIXTURES / "mocap" / "joint_maps"
UNREAL_MAP = JOINT_MAPS / "unreal_mannequin.toml"
FPS = 60.0

# A small skeleton in the naming of the CMU database's "3dsMax-friendly" conversion, in
# centimetres, y up, facing +z (x to the left), as that conversion writes it: zero-length
# LHipJoint/RHipJoint and lowerback at the Hips, lowerneck and both collars at Chest2, the hands
# (lhand, rhand) at the wrists, the arms hanging in the rest pose.
CMU_LIKE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT LHipJoint
  {
    OFFSET 0 0 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT LeftHip
    {
      OFFSET 8 -7 2
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT LeftKnee
      {
        OFFSET 0 -42 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT LeftAnkle
        {
          OFFSET 0 -41 0
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT LeftToe
          {
            OFFSET 0 -6 13
            CHANNELS 3 Zrotation Yrotation Xrotation
            End Site
            {
              OFFSET 0 0 5
            }
          }
        }
      }
    }
  }
  JOINT RHipJoint
  {
    OFFSET 0 0 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT RightHip
    {
      OFFSET -8 -7 2
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT RightKnee
      {
        OFFSET 0 -42 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT RightAnkle
        {
          OFFSET 0 -41 0
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT RightToe
          {
            OFFSET 0 -6 13
            CHANNELS 3 Zrotation Yrotation Xrotation
            End Site
            {
              OFFSET 0 0 5
            }
          }
        }
      }
    }
  }
  JOINT lowerback
  {
    OFFSET 0 0 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT Chest
    {
      OFFSET 0 12 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT Chest2
      {
        OFFSET 0 12 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT lowerneck
        {
          OFFSET 0 0 0
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT Neck
          {
            OFFSET 0 10 1
            CHANNELS 3 Zrotation Yrotation Xrotation
            JOINT Head
            {
              OFFSET 0 9 0
              CHANNELS 3 Zrotation Yrotation Xrotation
              End Site
              {
                OFFSET 0 10 0
              }
            }
          }
        }
        JOINT LeftCollar
        {
          OFFSET 0 0 0
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT LeftShoulder
          {
            OFFSET 16 7 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT LeftElbow
            {
              OFFSET 0 -27 0
              CHANNELS 3 Zrotation Xrotation Yrotation
              JOINT LeftWrist
              {
                OFFSET 0 -25 0
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT lhand
                {
                  OFFSET 0 0 0
                  CHANNELS 3 Zrotation Xrotation Yrotation
                  End Site
                  {
                    OFFSET 0 -8 0
                  }
                }
              }
            }
          }
        }
        JOINT RightCollar
        {
          OFFSET 0 0 0
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT RightShoulder
          {
            OFFSET -16 7 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT RightElbow
            {
              OFFSET 0 -27 0
              CHANNELS 3 Zrotation Xrotation Yrotation
              JOINT RightWrist
              {
                OFFSET 0 -25 0
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT rhand
                {
                  OFFSET 0 0 0
                  CHANNELS 3 Zrotation Xrotation Yrotation
                  End Site
                  {
                    OFFSET 0 -8 0
                  }
                }
              }
            }
          }
        }
      }
    }
  }
}
"""

# The Unreal Engine mannequin's naming, which no family knows: a root joint on the floor, the
# pelvis above it, three spine joints, T-pose arms; centimetres, y up, facing +z.
UNREAL_LIKE = """HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT pelvis
  {
    OFFSET 0 97 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT spine_01
    {
      OFFSET 0 10 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT spine_02
      {
        OFFSET 0 12 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT spine_03
        {
          OFFSET 0 12 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT neck_01
          {
            OFFSET 0 16 1
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT head
            {
              OFFSET 0 9 0
              CHANNELS 3 Zrotation Xrotation Yrotation
              End Site
              {
                OFFSET 0 18 0
              }
            }
          }
          JOINT clavicle_l
          {
            OFFSET 3 11 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT upperarm_l
            {
              OFFSET 14 0 0
              CHANNELS 3 Zrotation Xrotation Yrotation
              JOINT lowerarm_l
              {
                OFFSET 28 0 0
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT hand_l
                {
                  OFFSET 25 0 0
                  CHANNELS 3 Zrotation Xrotation Yrotation
                  End Site
                  {
                    OFFSET 9 0 0
                  }
                }
              }
            }
          }
          JOINT clavicle_r
          {
            OFFSET -3 11 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT upperarm_r
            {
              OFFSET -14 0 0
              CHANNELS 3 Zrotation Xrotation Yrotation
              JOINT lowerarm_r
              {
                OFFSET -28 0 0
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT hand_r
                {
                  OFFSET -25 0 0
                  CHANNELS 3 Zrotation Xrotation Yrotation
                  End Site
                  {
                    OFFSET -9 0 0
                  }
                }
              }
            }
          }
        }
      }
    }
    JOINT thigh_l
    {
      OFFSET 9 -5 1
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT calf_l
      {
        OFFSET 0 -43 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT foot_l
        {
          OFFSET 0 -41 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT ball_l
          {
            OFFSET 0 -6 14
            CHANNELS 3 Zrotation Xrotation Yrotation
            End Site
            {
              OFFSET 0 0 5
            }
          }
        }
      }
    }
    JOINT thigh_r
    {
      OFFSET -9 -5 1
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT calf_r
      {
        OFFSET 0 -43 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT foot_r
        {
          OFFSET 0 -41 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT ball_r
          {
            OFFSET 0 -6 14
            CHANNELS 3 Zrotation Xrotation Yrotation
            End Site
            {
              OFFSET 0 0 5
            }
          }
        }
      }
    }
  }
}
"""

#: Each side's (hip, knee) joint names in the two skeletons.
CMU_LEGS = {side: (f"{side}Hip", f"{side}Knee") for side in ("Left", "Right")}
UNREAL_LEGS = {"Left": ("thigh_l", "calf_l"), "Right": ("thigh_r", "calf_r")}


def _known_legs(seconds: float = 2.0) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, ...]]]:
    """Times and, per side, a stepping motion's hip and knee flexion (degrees): the thigh
    swinging forward by 5-35 degrees, the knee bending by 5-65, each side its own phase."""
    t = np.arange(round(seconds * FPS)) / FPS
    legs = {}
    for side, phase in (("Left", 0.0), ("Right", np.pi)):
        wave = np.sin(2 * np.pi * 0.9 * t + phase)
        legs[side] = (20 + 15 * wave, 35 + 30 * np.sin(2 * np.pi * 0.9 * t + phase - 1.0))
    return t, legs


def _written(
    hierarchy: str,
    root: str,
    height_cm: float,
    legs: dict[str, tuple[str, str]],
    extra: dict[tuple[str, str], np.ndarray] | None = None,
) -> tuple[str, dict[str, tuple[np.ndarray, ...]]]:
    """The BVH text of ``hierarchy`` with the known leg motion: ``root`` walks forward (+z)
    at 0.8 m/s at ``height_cm``; each hip flexes (thigh forward: a negative rotation about
    the file's x, which points left) and each knee bends (positive about x) by
    :func:`_known_legs`; ``extra`` sets other ``(joint, channel)`` columns (degrees)."""
    empty = read_bvh_string(hierarchy + "MOTION\nFrames: 0\nFrame Time: 1\n")
    t, flexion = _known_legs()
    columns = [(name, c) for name, cs in zip(empty.names, empty.channels, strict=True) for c in cs]
    motion = np.zeros((len(t), len(columns)))
    values = {(root, "Yposition"): np.full_like(t, height_cm), (root, "Zposition"): 80.0 * t}
    for side, (hip, knee) in legs.items():
        values[(hip, "Xrotation")] = -flexion[side][0]
        values[(knee, "Xrotation")] = flexion[side][1]
    values |= extra or {}
    for key, value in values.items():
        motion[:, columns.index(key)] = value
    bvh = Bvh(
        empty.names,
        empty.parents,
        empty.offsets,
        empty.channels,
        empty.is_end,
        1 / FPS,
        motion,
    )
    return bvh_string(bvh), flexion


#: The 3dsMax-friendly names of CMU_LIKE -> those of the other common CMU conversion
#: (MotionBuilder-friendly: ``LeftUpLeg``, ...), whose zero-length joints are its ``Neck`` and
#: its collars (``LeftShoulder``), both at ``Spine1``.
MOTIONBUILDER_NAMES = {
    "lowerback": "LowerBack",
    "Chest": "Spine",
    "Chest2": "Spine1",
    "lowerneck": "Neck",
    "Neck": "Neck1",
    "lhand": "LeftFingerBase",
    "rhand": "RightFingerBase",
} | {
    f"{side}{old}": f"{side}{new}"
    for side in ("Left", "Right")
    for old, new in (
        ("Collar", "Shoulder"),
        ("Shoulder", "Arm"),
        ("Elbow", "ForeArm"),
        ("Wrist", "Hand"),
        ("Hip", "UpLeg"),
        ("Knee", "Leg"),
        ("Ankle", "Foot"),
        ("Toe", "ToeBase"),
    )
}


def _cmu_like(
    tmp_path: Path, names: dict[str, str] | None = None
) -> tuple[Path, dict[str, tuple[np.ndarray, ...]]]:
    """The CMU-like skeleton (its joints renamed by ``names``) with the known legs, the
    zero-length joints turning too (the lumbar bending, the collars shrugging up by 0-8
    degrees, within the model's limits), so their frames matter."""
    names = names or {}
    t = np.arange(round(2.0 * FPS)) / FPS
    shrug = 4 + 4 * np.sin(2 * np.pi * 0.7 * t)
    extra = {
        ("lowerback", "Xrotation"): 6 * np.sin(2 * np.pi * 0.5 * t),
        ("LeftCollar", "Zrotation"): shrug,
        ("RightCollar", "Zrotation"): -shrug,
        ("LeftShoulder", "Zrotation"): 15 + 10 * np.sin(2 * np.pi * 0.9 * t),
        ("RightShoulder", "Zrotation"): -15 - 10 * np.sin(2 * np.pi * 0.9 * t),
    }
    lines = [
        " ".join(names.get(word, word) if k == 1 else word for k, word in enumerate(line.split()))
        for line in CMU_LIKE.splitlines()
    ]
    extra = {(names.get(joint, joint), channel): v for (joint, channel), v in extra.items()}
    legs = {side: tuple(names.get(j, j) for j in joints) for side, joints in CMU_LEGS.items()}
    text, flexion = _written("\n".join(lines) + "\n", "Hips", 97.0, legs, extra)
    path = tmp_path / "cmu_like.bvh"
    path.write_text(text)
    return path, flexion


def _unreal_like(tmp_path: Path) -> tuple[Path, dict[str, tuple[np.ndarray, ...]]]:
    text, flexion = _written(UNREAL_LIKE, "root", 0.0, UNREAL_LEGS)
    path = tmp_path / "unreal_like.bvh"
    path.write_text(text)
    return path, flexion


def _leg_errors(folder: Path, flexion: dict[str, tuple[np.ndarray, ...]]) -> dict[str, float]:
    """``{"Left hip": RMS degrees, ...}`` of the imported hip and knee flexion (the
    ``s/j<Side>Hip_roty`` and ``s/j<Side>Knee_roty`` columns; hip flexion is -roty) against
    the written ones, away from the ends, where the zero-phase filter reflects the motion."""
    frame = pl.read_parquet(next(folder.glob("*.parquet")))
    inner = slice(15, -15)
    errors = {}
    for side, (hip, knee) in flexion.items():
        ours = {
            "hip": -np.degrees(frame[f"s/j{side}Hip_roty"].to_numpy()),
            "knee": np.degrees(frame[f"s/j{side}Knee_roty"].to_numpy()),
        }
        for name, truth in (("hip", hip), ("knee", knee)):
            error = ours[name][inner] - truth[inner]
            errors[f"{side} {name}"] = float(np.sqrt(np.mean(error**2)))
    return errors


@pytest.mark.parametrize(
    ("names", "family_name", "merged"),
    [
        (None, "cmu_3dsmax", {"L5", "LeftShoulder", "RightShoulder"}),
        (MOTIONBUILDER_NAMES, "cmu", {"Neck", "LeftShoulder", "RightShoulder"}),
    ],
    ids=["3dsmax", "motionbuilder"],
)
def test_coincident_joints_are_merged_into_their_parents_place(
    tmp_path, names, family_name, merged
):
    """A skeleton with zero-length bones (CMU's layouts: the collars at the top of the
    thorax, the lumbar joint at the Hips or the neck joint at the thorax) imports: those
    segments keep their frames but no place of their own, and the legs' written hip and knee
    flexion return within 0.5 degrees RMS (measured 0.06-0.17; the skeleton's trunk and
    shoulders are not the model's, so the IK compromises by 0.3 cm on average)."""
    path, flexion = _cmu_like(tmp_path, names)
    motion, name = bvh_motion(path)
    assert name == family_name
    places = placement(motion)
    assert places.merged == merged
    assert places.parent["LeftUpperArm"] == "T8" and places.parent["L3"] == "Pelvis"
    out, reports = import_recordings(
        "bvh", [path], tmp_path / "ds", noise=None, progress=False, task="step"
    )
    assert [(r.status, r.skeleton) for r in reports] == [("ok", family_name)]
    assert np.isfinite(reports[0].position_cm).all() and reports[0].position_cm[0] < 1.0
    errors = _leg_errors(out, flexion)
    assert max(errors.values()) < 0.5, errors


def test_a_required_segment_at_its_parents_place_is_refused_with_the_remedy(tmp_path):
    """A hip joint at the pelvis's place cannot give the thigh a direction: the file is
    refused, naming the segment, both joints and the --joint-map option."""
    path, _ = _cmu_like(tmp_path)
    with pytest.raises(RecordingError) as err:
        bvh_motion(path, joint_map={"LeftUpperLeg": "LHipJoint"})
    message = str(err.value)
    assert "cannot place the model segments LeftUpperLeg" in message
    assert "LeftUpperLeg (LHipJoint) is at the place of Pelvis (Hips)" in message
    assert "--joint-map" in message and str(path) in message


def test_an_unknown_skeleton_names_its_unplaced_segments_and_a_joint_map_places_them(
    tmp_path, capsys
):
    """The Unreal mannequin's naming fits no family: the import fails naming the required
    segments it could not place and the --joint-map option; with the joint map of
    tests/fixtures/mocap/joint_maps/ it imports, and its legs return as written (within 0.5
    degrees RMS, measured 0.05-0.09). Its arm names are Bandai's (in lower case), so the
    closest family, Bandai's, lacks only the pelvis and the legs."""
    path, flexion = _unreal_like(tmp_path)
    with pytest.raises(RecordingError) as err:
        bvh_motion(path)
    message = str(err.value)
    unplaced = "Pelvis, LeftUpperLeg, LeftLowerLeg, RightUpperLeg, RightLowerLeg"
    assert "closest is 'bandai'" in message
    assert f"cannot place the model segments {unplaced};" in message
    assert "--joint-map FILE.toml" in message and str(path) in message
    assert main(["bvh", str(path), "--out", str(tmp_path / "refused")]) == 2
    printed = capsys.readouterr().err
    assert "LeftUpperLeg" in printed and "--joint-map" in printed
    assert not (tmp_path / "refused").exists()

    out = tmp_path / "ds"
    assert main(["bvh", str(path), "--out", str(out), "--joint-map", str(UNREAL_MAP)]) == 0
    assert "1 of 1 files imported" in capsys.readouterr().out
    errors = _leg_errors(out, flexion)
    assert max(errors.values()) < 0.5, errors


def test_a_joint_map_overrides_and_extends_the_detected_family():
    names = [line.split()[1] for line in CMU_LIKE.splitlines() if line.split()[:1] == ["JOINT"]]
    names = ["Hips", *names]
    detected = choose(names, "cmu_like.bvh")
    assert detected is family("cmu_3dsmax")
    chosen = choose(names, "cmu_like.bvh", joint_map={"Neck": "lowerneck", "L5": ""})
    assert chosen.name == "cmu_3dsmax+map"
    assert chosen.joints["Neck"] == "lowerneck" and "L5" not in chosen.joints
    assert chosen.joints["LeftUpperLeg"] == "LeftHip"  # the rest from the family
    # No family fits: the map completes the closest one, needing only what that one lacks.
    renamed = [{"LeftKnee": "knee_l", "RightKnee": "knee_r"}.get(n, n) for n in names]
    with pytest.raises(RecordingError, match="cannot place the model segments LeftLowerLeg"):
        detect(renamed, "renamed.bvh")
    completed = choose(
        renamed, "renamed.bvh", joint_map={"LeftLowerLeg": "knee_l", "RightLowerLeg": "knee_r"}
    )
    assert completed.name == "cmu_3dsmax+map"
    assert with_joint_map(None, {"Pelvis": "a"}).name == "joint-map"
    with pytest.raises(RecordingError, match="leaves the model segments LeftHand, RightHand"):
        choose(names, "cmu_like.bvh", joint_map={"LeftHand": "", "RightHand": ""})


def test_joint_map_files_are_checked(tmp_path):
    assert read_joint_map(UNREAL_MAP)["LeftUpperLeg"] == "thigh_l"
    cases = {
        "Pelvis = 'Hips'\nLeftThigh = 'x'\n": "'LeftThigh' is no model segment",
        "Pelvis = 3\n": "must name a recorded joint as a string",
        "Pelvis = 'Hips'\npelvis = 'root'\n": "Pelvis is mapped twice",
        "Pelvis = \n": "not valid TOML",
        "[joints]\nPelvis = 'Hips'\n": "'joints' is no model segment",
    }
    for k, (text, message) in enumerate(cases.items()):
        path = tmp_path / f"bad{k}.toml"
        path.write_text(text)
        with pytest.raises(InputError, match=message) as err:
            read_joint_map(path)
        assert str(path) in str(err.value)
    with pytest.raises(InputError, match="no such file"):
        read_joint_map(tmp_path / "missing.toml")
    with pytest.raises(InputError, match="applies to BVH files"):
        import_recordings("mvnx", ["x.mvnx"], tmp_path / "ds", joint_map=UNREAL_MAP)


def test_a_joint_map_naming_a_joint_the_file_lacks_is_refused(tmp_path):
    path, _ = _cmu_like(tmp_path)
    with pytest.raises(RecordingError, match="names 'LeftThigh' for LeftUpperLeg"):
        bvh_motion(path, joint_map={"LeftUpperLeg": "LeftThigh"})
