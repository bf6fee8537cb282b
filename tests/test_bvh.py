"""The BVH reader/writer (pinkp.mocap.bvh) against independent truths: scipy's Euler angles,
the peer reader bvhio on every real recording, hand-computed poses, and round trips."""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import GAMES105 as GAMES105_FOLDER
from conftest import needs_recordings, recorded, recordings
from scipy.spatial.transform import Rotation

from pinkp.errors import InputError, RecordingError, UnknownNameError
from pinkp.mocap.bvh import (
    CHANNEL_NAMES,
    Bvh,
    bvh_string,
    read_bvh,
    read_bvh_string,
    standing_height,
    units,
    up_axis,
    world_poses,
    write_bvh,
)

GAMES105 = sorted(GAMES105_FOLDER.glob("*.bvh"))
BANDAI = recordings("bandai1", every=17)  # 11 of the 174 clips
TEST_MOCAP = pytest.param(
    recorded("mvnx/test_mocap.bvh"), id="test_mocap.bvh", marks=needs_recordings
)
REAL = [*BANDAI, *GAMES105, TEST_MOCAP]


def _bandai() -> list[Path]:
    return sorted(recorded("bandai1").glob("*.bvh"))[::17]


Y_UP = np.array(
    [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
)  # new (x, y, z) = old (z, x, y)


def _chain_text(channels: str, rows: list[str], extra: str = "") -> str:
    """A root with the given CHANNELS line, one child with 3 ZXY rotations, End Sites."""
    return "\n".join(
        [
            "HIERARCHY",
            "ROOT root",
            "{",
            "  OFFSET 0 0 0",
            f"  CHANNELS {channels}",
            "  JOINT child",
            "  {",
            "    OFFSET 1 0 0",
            "    CHANNELS 3 Zrotation Xrotation Yrotation",
            "    End Site",
            "    {",
            "      OFFSET 0 2 0",
            "    }",
            "  }",
            extra,
            "}",
            "MOTION",
            f"Frames: {len(rows)}",
            "Frame Time: 0.04",
            *rows,
        ]
    )


@pytest.mark.parametrize("order", ["".join(p) for p in itertools.permutations("XYZ")])
def test_euler_channel_orders_match_scipy_intrinsic(order):
    rng = np.random.default_rng(7)
    angles = rng.uniform(-180, 180, size=(40, 3))
    text = _chain_text(
        "3 " + " ".join(f"{a}rotation" for a in order),
        [" ".join(f"{v:.17g}" for v in row) + " 0 0 0" for row in angles],
    )
    bvh = read_bvh_string(text)
    truth = Rotation.from_euler(order, angles, degrees=True).as_matrix()  # uppercase: intrinsic
    np.testing.assert_allclose(bvh.local_rotations()[:, 0], truth, atol=1e-13)
    positions, rotations = bvh.global_poses()
    np.testing.assert_allclose(rotations[:, 1], truth, atol=1e-13)  # the child's angles are 0
    np.testing.assert_allclose(positions[:, 1], truth @ [1.0, 0.0, 0.0], atol=1e-13)
    np.testing.assert_allclose(positions[:, 2], truth @ [1.0, 2.0, 0.0], atol=1e-13)


def test_subset_of_rotation_channels_matches_scipy():
    rng = np.random.default_rng(8)
    angles = rng.uniform(-90, 90, size=(10, 2))
    rows = [f"{a:.17g} 0.5 {b:.17g} 10 20 30" for a, b in angles]
    bvh = read_bvh_string(_chain_text("3 Yrotation Xposition Xrotation", rows))
    truth = Rotation.from_euler("YX", angles, degrees=True).as_matrix()
    np.testing.assert_allclose(bvh.local_rotations()[:, 0], truth, atol=1e-13)
    np.testing.assert_allclose(bvh.local_translations()[:, 0], [[0.5, 0, 0]] * 10)
    child = Rotation.from_euler("ZXY", [10, 20, 30], degrees=True).as_matrix()
    np.testing.assert_allclose(bvh.local_rotations()[:, 1], [child] * 10, atol=1e-13)


def test_hand_computed_pose_with_partial_position_channels_and_end_sites():
    text = "\n".join(
        [
            "HIERARCHY",
            "ROOT hips",
            "{",
            "\tOFFSET 9 9 9",
            "\tCHANNELS 4 Xposition Yposition Zposition Zrotation",
            "\tJOINT spine",
            "\t{",
            "\t\tOFFSET 1 7 0",
            "\t\tCHANNELS 2 Yposition Xrotation",
            "\t\tEnd Site",
            "\t\t{",
            "\t\t\tOFFSET 0 0 1",
            "\t\t}",
            "\t\tEnd Site",
            "\t\t{",
            "\t\t\tOFFSET 0 1 0",
            "\t\t}",
            "\t}",
            "}",
            "MOTION",
            "Frames: 1",
            "Frame Time: 0.5",
            "1 2 3 90 5 90",
        ]
    )
    bvh = read_bvh_string(text)
    assert bvh.names == ("hips", "spine", "spine_End", "spine_End2")
    assert bvh.parents.tolist() == [-1, 0, 1, 1]
    assert bvh.is_end.tolist() == [False, False, True, True]
    assert bvh.channels[1] == ("Yposition", "Xrotation") and bvh.channels[2] == ()
    assert bvh.fps == 2.0 and bvh.frames == 1 and bvh.joint_count == 4
    positions, _ = bvh.global_poses()
    # hips at (1,2,3) turned 90 deg about z: x -> y, y -> -x. The spine's Yposition replaces
    # its offset's y: local t = (1, 5, 0) -> (-5, 1, 0). Spine turned 90 deg about its x.
    np.testing.assert_allclose(positions[0, 0], [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(positions[0, 1], [-4, 3, 3], atol=1e-12)
    # End Sites: Rz90 Rx90 (0, 0, 1) = (1, 0, 0) and Rz90 Rx90 (0, 1, 0) = (0, 0, 1)
    np.testing.assert_allclose(positions[0, 2], [-3, 3, 3], atol=1e-12)
    np.testing.assert_allclose(positions[0, 3], [-4, 3, 4], atol=1e-12)
    np.testing.assert_allclose(
        bvh.rest_positions(), [[9, 9, 9], [10, 16, 9], [10, 16, 10], [10, 17, 9]]
    )


@pytest.mark.filterwarnings("ignore:Importing PyGLM:PendingDeprecationWarning")
@pytest.mark.parametrize("path", REAL, ids=lambda p: p.name)
def test_global_positions_match_bvhio(path):
    """bvhio applies position channels like the standard (they replace the OFFSET component,
    on any joint) but keeps no End Site joints, so those are checked in the hand-computed
    test. It computes in float32 (glm vec3/quat): agreement is to float32 rounding accumulated
    along the chains, 2e-6 of the skeleton's extent (measured at most 9.4e-7)."""
    import bvhio

    bvh = read_bvh(path)
    positions, _ = bvh.global_poses()
    peer = bvhio.readAsHierarchy(str(path))
    joints = [joint for joint, _, _ in peer.layout()]
    assert sorted(j.Name for j in joints) == [
        n for n, e in sorted(zip(bvh.names, bvh.is_end, strict=True)) if not e
    ]
    frames = np.linspace(0, bvh.frames - 1, 12).astype(int)
    theirs = np.empty((frames.size, len(joints), 3))
    for k, frame in enumerate(frames):
        peer.loadPose(int(frame))
        theirs[k] = [tuple(joint.PositionWorld) for joint in joints]
    ours = positions[frames][:, [bvh.index(j.Name) for j in joints]]
    np.testing.assert_allclose(theirs, ours, rtol=0, atol=2e-6 * np.abs(ours).max())


@needs_recordings
def test_bandai_position_channels_equal_the_offsets_except_at_the_hips():
    """Why the replace semantics matter only at Bandai's Hips (its OFFSET z is -452 cm)."""
    bvh = read_bvh(_bandai()[0])
    translations = bvh.local_translations()
    others = [j for j, n in enumerate(bvh.names) if n not in ("joint_Root", "Hips")]
    np.testing.assert_allclose(
        translations[:, others],
        np.broadcast_to(bvh.offsets[others], translations[:, others].shape),
        atol=1e-4,
    )
    assert (
        abs(translations[:, bvh.index("Hips"), 2] - bvh.offsets[bvh.index("Hips"), 2]).min() > 100
    )


def _random_bvh(rng: np.random.Generator, frames: int = 7) -> Bvh:
    """A random two-root forest with random channel subsets and orders, End Sites between
    and after child joints (several per joint) and joints without any channel."""
    names, parents, channels, is_end = [], [], [], []

    def end_site(parent: int) -> None:
        count = sum(1 for p, e in zip(parents, is_end, strict=True) if e and p == parent)
        names.append(f"{names[parent]}_End" + (f"{count + 1}" if count else ""))
        parents.append(parent)
        channels.append(())
        is_end.append(True)

    def joint(parent: int, depth: int) -> None:
        j = len(names)
        names.append(f"J{j}")
        parents.append(parent)
        channels.append(tuple(rng.permutation(CHANNEL_NAMES)[: rng.integers(0, 7)]))
        is_end.append(False)
        for _ in range(rng.integers(0, 4) if depth < 4 else 0):
            if rng.random() < 0.25:
                end_site(j)
            else:
                joint(j, depth + 1)
        if rng.random() < 0.3 or len(names) == j + 1:
            end_site(j)

    joint(-1, 0)
    joint(-1, 0)
    count = sum(len(c) for c in channels)
    return Bvh(
        names=tuple(names),
        parents=np.array(parents),
        offsets=rng.normal(scale=10, size=(len(names), 3)),
        channels=tuple(channels),
        is_end=np.array(is_end),
        frame_time=1 / 120,
        motion=rng.uniform(-180, 180, size=(frames, count)) * 10.0 ** rng.integers(-3, 3, count),
    )


@pytest.mark.parametrize("seed", range(5))
def test_write_read_round_trip(tmp_path, seed):
    bvh = _random_bvh(np.random.default_rng(seed))
    path = tmp_path / "random.bvh"
    write_bvh(path, bvh)
    back = read_bvh(path)
    assert back.names == bvh.names and back.channels == bvh.channels
    assert back.parents.tolist() == bvh.parents.tolist()
    assert back.is_end.tolist() == bvh.is_end.tolist() and back.frame_time == bvh.frame_time
    np.testing.assert_allclose(back.motion, bvh.motion, rtol=5e-6, atol=0)  # 6 digits
    np.testing.assert_allclose(back.offsets, bvh.offsets, rtol=5e-6, atol=0)
    assert bvh_string(back) == path.read_text()  # what was read is exactly what was printed
    exact = read_bvh_string(bvh_string(bvh, precision=17))
    assert np.array_equal(exact.motion, bvh.motion) and np.array_equal(exact.offsets, bvh.offsets)
    for ours, theirs in zip(exact.global_poses(), bvh.global_poses(), strict=True):
        assert np.array_equal(ours, theirs)


def test_layout_variants_parse_identically():
    """CRLF, tabs, values wrapped over lines, braces on the JOINT line, lowercase channel
    names, a joint without CHANNELS, blank and trailing lines: all the same file."""
    plain = _chain_text("3 Xposition Yposition Zposition", ["1 2 3 4 5 6", "7 8 9 10 11 12"])
    variants = [
        plain.replace("\n", "\r\n") + "\r\n\r\n",
        plain.replace("  ", "\t"),
        plain.replace("1 2 3 4 5 6\n7 8 9 10 11 12", "1 2 3\n4 5 6 7\n\n8 9 10 11 12\n"),
        plain.replace("JOINT child\n  {", "JOINT child {").replace("Xposition", "xposition"),
    ]
    reference = read_bvh_string(plain)
    for text in variants:
        bvh = read_bvh_string(text)
        assert bvh.names == reference.names and bvh.channels == reference.channels
        assert np.array_equal(bvh.motion, reference.motion)
    bare = read_bvh_string(
        plain.replace("  CHANNELS 3 Xposition Yposition Zposition\n", "").replace(
            "1 2 3 4 5 6\n7 8 9 10 11 12", "4 5 6\n10 11 12"
        )
    )
    assert bare.channels[0] == () and np.array_equal(bare.motion, reference.motion[:, 3:])


def _scaled(bvh: Bvh, factor: float) -> Bvh:
    motion = bvh.motion.copy()
    columns = [c for names in bvh.channels for c in names]
    motion[:, [k for k, c in enumerate(columns) if c.endswith("position")]] *= factor
    return Bvh(
        bvh.names,
        bvh.parents,
        bvh.offsets * factor,
        bvh.channels,
        bvh.is_end,
        bvh.frame_time,
        motion,
    )


def test_units_of_the_real_files_and_of_rescaled_copies():
    assert {units(read_bvh(p)) for p in GAMES105} == {("m", 1.0)}
    metres = read_bvh(GAMES105[0])
    for name, size in [("mm", 0.001), ("in", 0.0254), ("cmu", 0.0254 / 0.45)]:
        assert units(_scaled(metres, 1 / size)) == (name, size)


@needs_recordings
def test_units_of_the_recordings_and_of_a_renamed_copy():
    assert {units(read_bvh(p)) for p in _bandai()} == {("cm", 0.01)}
    mvn = read_bvh(recorded("mvnx/test_mocap.bvh"))  # Xsens MVN: cm (thigh 39.6, height 187)
    assert units(mvn) == ("cm", 0.01)
    renamed = Bvh(
        tuple(f"mixamorig:{n.upper()}" for n in mvn.names),
        mvn.parents,
        mvn.offsets,
        mvn.channels,
        mvn.is_end,
        mvn.frame_time,
        mvn.motion,
    )
    assert standing_height(renamed) == pytest.approx(standing_height(mvn))


def test_standing_height_by_names_and_without_names():
    # Hips -> head 3 + 4 (+ an arm of 10 that must not count), hips -> leg 5 + 6 + end 1
    text = """HIERARCHY
ROOT Place
{ OFFSET 0 0 -400 CHANNELS 0
 JOINT Hips
 { OFFSET 0 90 100 CHANNELS 0
  JOINT Spine
  { OFFSET 0 3 0 CHANNELS 0
   JOINT Head { OFFSET 0 4 0 CHANNELS 0 End Site { OFFSET 0 0 0 } }
   JOINT Arm { OFFSET 10 0 0 CHANNELS 0 End Site { OFFSET 0 0 0 } }
  }
  JOINT Leg { OFFSET 0 -5 0 CHANNELS 0 JOINT Foot { OFFSET 0 -6 0 CHANNELS 0
   End Site { OFFSET 1 0 0 } } }
 }
}
MOTION
Frames: 0
Frame Time: 0.01
"""
    assert standing_height(read_bvh_string(text)) == pytest.approx(19.0)
    anonymous = text.replace("Head", "J1").replace("Foot", "J2")
    assert standing_height(read_bvh_string(anonymous)) == pytest.approx(13 + 12)  # arm + leg
    with pytest.raises(RecordingError, match="pass the scale"):
        units(read_bvh_string(text))  # 19 units is no human height in any unit


def _rotated(bvh: Bvh, rotation: np.ndarray) -> Bvh:
    """The same motion in world axes turned by ``rotation``: the roots' OFFSET, position and
    rotation channels re-expressed (each root must carry 3 position and 3 rotation channels)."""
    motion, offsets = bvh.motion.copy(), bvh.offsets.copy()
    start = np.cumsum([0, *(len(c) for c in bvh.channels)])
    positions, rotations = bvh.local_translations(), bvh.local_rotations()
    for root in np.flatnonzero(bvh.parents < 0):
        names = bvh.channels[root]
        columns = {c: start[root] + k for k, c in enumerate(names)}
        order = "".join(c[0] for c in names if c.endswith("rotation"))
        turned = Rotation.from_matrix(rotation @ rotations[:, root])
        with warnings.catch_warnings():  # gimbal lock: any equivalent angle set will do
            warnings.simplefilter("ignore", UserWarning)
            angles = turned.as_euler(order, degrees=True)
        motion[:, [columns[f"{a}rotation"] for a in order]] = angles
        motion[:, [columns[f"{a}position"] for a in "XYZ"]] = positions[:, root] @ rotation.T
        offsets[root] = rotation @ offsets[root]
    return Bvh(bvh.names, bvh.parents, offsets, bvh.channels, bvh.is_end, bvh.frame_time, motion)


@pytest.mark.parametrize("path", [BANDAI[0], GAMES105[0], TEST_MOCAP], ids=lambda p: p.name)
def test_up_axis_of_y_up_files_and_of_a_z_up_copy(tmp_path, path):
    bvh = read_bvh(path)
    assert np.array_equal(up_axis(bvh), Y_UP) and np.linalg.det(Y_UP) == 1
    positions, rotations = world_poses(bvh)
    z_up = tmp_path / "z_up.bvh"
    write_bvh(z_up, _rotated(bvh, Y_UP), precision=12)
    turned = read_bvh(z_up)
    assert np.array_equal(up_axis(turned), np.eye(3))
    assert units(turned) == units(bvh)
    new_positions, new_rotations = world_poses(turned)
    np.testing.assert_allclose(new_positions, positions, atol=1e-8)
    np.testing.assert_allclose(new_rotations, rotations, atol=1e-8)
    head = next(j for j, n in enumerate(bvh.names) if "head" in n.lower())
    toe = next(j for j, n in enumerate(bvh.names) if "toe" in n.lower())
    assert (positions[:, head, 2] > positions[:, toe, 2] + 0.5).all()  # metres, z up


@pytest.mark.parametrize("axis", range(3))
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_up_axis_finds_any_signed_axis(axis, sign):
    bvh = read_bvh(GAMES105[1])
    up = np.zeros(3)
    up[axis] = sign  # turn file +y to this axis with a proper rotation
    rotation, _ = Rotation.align_vectors([up], [[0.0, 1.0, 0.0]])
    turned = _rotated(bvh, rotation.as_matrix())
    found = up_axis(turned)
    assert np.linalg.det(found) == pytest.approx(1.0) and np.allclose(found @ found.T, np.eye(3))
    np.testing.assert_allclose(found @ up, [0, 0, 1])
    height = world_poses(bvh)[0][..., 2]
    np.testing.assert_allclose(world_poses(turned)[0][..., 2], height, atol=1e-9)


def test_up_axis_fallbacks():
    root_only = _chain_text("3 Xposition Yposition Zposition", ["0 0 0 0 0 0"])
    assert np.array_equal(up_axis(read_bvh_string(root_only)), Y_UP)  # no names: the BVH y
    # a head and no feet: the pelvis-to-head direction (here file -x)
    head_only = root_only.replace("child", "Head").replace("OFFSET 1 0 0", "OFFSET -1 0 0")
    found = up_axis(read_bvh_string(head_only.replace("OFFSET 0 2 0", "OFFSET -2 0 0")))
    np.testing.assert_allclose(found @ [-1.0, 0, 0], [0, 0, 1])


@needs_recordings
def test_world_poses_scale_and_axes():
    bvh = read_bvh(recorded("mvnx/test_mocap.bvh"))
    positions, rotations = bvh.global_poses()
    turn = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    ours_p, ours_r = world_poses(bvh, scale=2.0, axes=turn)
    np.testing.assert_allclose(ours_p, 2.0 * np.einsum("ab,fjb->fja", turn, positions))
    np.testing.assert_allclose(ours_r, np.einsum("ab,fjbc->fjac", turn, rotations))
    default_p, _ = world_poses(bvh)
    np.testing.assert_allclose(default_p, 0.01 * np.einsum("ab,fjb->fja", Y_UP, positions))
    for bad in [
        dict(scale=0.0),
        dict(scale=float("nan")),
        dict(axes=-np.eye(3)),
        dict(axes=np.eye(4)),
        dict(scale="1"),
    ]:
        with pytest.raises(InputError):
            world_poses(bvh, **bad)


GOOD = _chain_text(
    "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ["1 2 3 4 5 6 7 8 9", "1 2 3 4 5 6 7 8 9"],
)
GOOD_LINES = GOOD.splitlines()


def _edit(line: int, old: str, new: str) -> str:
    """GOOD with ``old`` replaced by ``new`` on (1-based) ``line``."""
    lines = list(GOOD_LINES)
    assert old in lines[line - 1]
    lines[line - 1] = lines[line - 1].replace(old, new)
    return "\n".join(lines)


HOSTILE = {
    "missing closing brace": (_edit(16, "}", ""), 16, "missing '}'"),
    "missing opening brace": (_edit(7, "{", ""), 8, "expected '{'"),
    "extra closing brace": (_edit(16, "}", "}}"), 16, "without a matching"),
    "channel count mismatch": (_edit(5, "6 X", "7 X"), 5, "declares 7 channels but lists 6"),
    "unknown channel": (_edit(9, "Zrotation", "Wrotation"), 9, "unknown channel"),
    "duplicate channel": (_edit(9, "Zrotation", "Xrotation"), 9, "twice"),
    "offset not numeric": (_edit(8, "1 0 0", "1 0"), 8, "OFFSET needs 3 numbers"),
    "offset NaN": (_edit(8, "1 0 0", "1 nan 0"), 8, "finite"),
    "duplicate joint": (_edit(6, "child", "root"), 6, "already defined"),
    "junk in hierarchy": (_edit(4, "OFFSET", "OFSET"), 4, "expected 'OFFSET'"),
    "joint outside root": (
        GOOD.replace("MOTION", "JOINT x\n{\nOFFSET 0 0 0\n}\nMOTION"),
        17,
        "JOINT outside ROOT",
    ),
    "no hierarchy keyword": (_edit(1, "HIERARCHY", "HIER"), 1, "expected 'HIERARCHY'"),
    "no MOTION": (GOOD.replace("MOTION", "MOTIONS"), 21, "no MOTION"),
    "frames not a number": (_edit(18, "2", "two"), 18, "whole number"),
    "frames missing": (_edit(18, "Frames: 2", ""), 19, "expected 'Frames:"),
    "frame time zero": (_edit(19, "0.04", "0"), 19, "positive"),
    "frame time junk": (_edit(19, "0.04", "fast"), 19, "positive"),
    "row too short": (_edit(21, "8 9", "8"), 21, "8 values, but the HIERARCHY declares 9"),
    "row not numeric": (_edit(21, "5", "5,5"), 21, "'5,5' is not a number"),
    "row NaN": (_edit(21, "5", "NaN"), 21, "non-finite value 'NaN'"),
    "row inf": (_edit(20, "9", "-inf"), 20, "non-finite"),
    "fewer rows than Frames": (_edit(18, "2", "3"), 21, "ends after 2 of the 3 frames"),
    "more rows than Frames": (_edit(18, "2", "1"), 21, "more values than the 1 frames"),
    "wrapped rows, values missing": (
        GOOD.replace("7 8 9\n1 2 3 4 5 6 7 8 9", "7 8 9\n1 2 3\n4 5 6 7 8"),
        22,
        "17 of 18",
    ),
    "channel count not a number": (_edit(9, "3", "three"), 9, "whole number"),
    "more channels listed than declared": (
        _edit(9, "3", "2"),
        9,
        "declares 2 channels but lists 3",
    ),
}


@pytest.mark.parametrize("case", HOSTILE, ids=str)
def test_malformed_files_raise_recording_error_naming_file_and_line(tmp_path, case):
    text, line, message = HOSTILE[case]
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(RecordingError) as err:
        read_bvh(path)
    assert str(err.value).startswith(f"{path}, line {line}: "), str(err.value)
    assert message in str(err.value)


def test_unreadable_files_raise_recording_error(tmp_path):
    with pytest.raises(RecordingError, match="cannot read"):
        read_bvh(tmp_path / "missing.bvh")
    (tmp_path / "binary.bvh").write_bytes(b"HIERARCHY\n\xff\xfe\x00")
    with pytest.raises(RecordingError, match=r"binary\.bvh: not a text file"):
        read_bvh(tmp_path / "binary.bvh")
    with pytest.raises(RecordingError, match="<bvh>, line 1: no MOTION"):
        read_bvh_string("")
    deep = (
        "HIERARCHY\n"
        + "ROOT a0 { OFFSET 0 0 0\n"
        + "".join(f"JOINT a{k} {{ OFFSET 0 0 0\n" for k in range(1, 5000))
    )
    with pytest.raises(RecordingError, match="missing '}'"):  # no RecursionError
        read_bvh_string(deep + "MOTION\nFrames: 0\nFrame Time: 1\n")


def test_hand_built_bvh_is_validated_and_names_are_looked_up():
    bvh = read_bvh(GAMES105[0])
    assert bvh.names[bvh.index("lKnee")] == "lKnee"
    with pytest.raises(UnknownNameError, match=r"idle\.bvh: no joint named 'knee'"):
        bvh.index("knee")
    fields = dict(
        names=("a", "b"),
        parents=np.array([-1, 0]),
        offsets=np.zeros((2, 3)),
        channels=(("Xrotation",), ()),
        is_end=np.array([False, True]),
        frame_time=0.1,
        motion=np.zeros((3, 1)),
    )
    Bvh(**fields)
    for bad in [
        dict(parents=np.array([0, -1])),
        dict(motion=np.zeros((3, 2))),
        dict(channels=((), ("Xrotation",))),
        dict(names=("a", "a b")),
        dict(channels=(("Xrot",), ())),
        dict(frame_time=0.0),
        dict(offsets=np.full((2, 3), np.nan)),
        dict(motion=[["x"]] * 3),
        dict(frame_time="fast"),
        dict(is_end=np.array([True, False])),
    ]:
        with pytest.raises(InputError):
            Bvh(**{**fields, **bad})
    with pytest.raises(InputError, match="precision"):
        bvh_string(bvh, precision=0)
