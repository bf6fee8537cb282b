"""The MVNX reader on the two real Xsens files of the recordings folder (``mvnx/``, GPL-3.0 and
LGPL-2.1, so not carried by the project: conftest.RECORDINGS): values against an
independent parse of the same text (regex, xml.dom.minidom), quaternions against scipy, physical
consistency of the recorded signals, the subject's height against the BVH export of the same
take, and hostile files."""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path
from xml.dom import minidom

import numpy as np
import pytest
from conftest import needs_recordings, recorded
from scipy.spatial.transform import Rotation

from pinkp.body import IMU_LINKS
from pinkp.errors import RecordingError, UnknownNameError
from pinkp.mocap.mvnx import Mvnx, quaternion_to_matrix, read_mvnx

pytestmark = needs_recordings
MVNX = recorded("mvnx")
TEST_MOCAP = MVNX / "test_mocap.mvnx"
MERI = MVNX / "Meri-020.mvnx"
XSENS_17 = (
    "Pelvis", "T8", "Head", "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand", "RightUpperLeg", "RightLowerLeg",
    "RightFoot", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot",
)  # fmt: skip


@pytest.fixture(scope="module")
def mocap() -> Mvnx:
    return read_mvnx(TEST_MOCAP)


@pytest.fixture(scope="module")
def meri() -> Mvnx:
    return read_mvnx(MERI)


def _normal_frame(text: str, index: int) -> str:
    """The body of the recorded frame ``index``, found by regex in the raw file text."""
    match = re.search(rf'<frame [^>]*index="{index}"[^>]*type="normal">(.*?)</frame>', text, re.S)
    assert match is not None
    return match.group(1)


def _numbers(body: str, tag: str) -> np.ndarray:
    match = re.search(rf"<{tag}>([^<]*)</{tag}>", body)
    assert match is not None
    return np.array([float(x) for x in match.group(1).split()])


def _rotation_angle_deg(r: np.ndarray) -> np.ndarray:
    return np.degrees(Rotation.from_matrix(r.reshape(-1, 3, 3)).magnitude()).reshape(r.shape[:-2])


def test_header_of_both_layouts(mocap: Mvnx, meri: Mvnx) -> None:
    assert (mocap.version, mocap.frame_rate, mocap.frames) == ("4", 60.0, 112)
    assert (meri.version, meri.frame_rate, meri.frames) == ("3", 240.0, 4)
    for m in (mocap, meri):
        assert len(m.segments) == 23
        assert (m.segments[0], m.segments[-1]) == ("Pelvis", "LeftToe")
        assert len(m.joints) == 22
    # The upper-body configuration has 11 sensors (frames sensorCount="11"), Meri-020 all 17.
    assert mocap.sensors == XSENS_17[:11]
    assert meri.sensors == XSENS_17
    assert mocap.joints[0] == ("jL5S1", "Pelvis/jL5S1", "L5/jL5S1")
    assert meri.joints[6] == (
        "jRightC7Shoulder",
        "T8/jRightC7Shoulder",
        "RightShoulder/jRightC7Shoulder",
    )
    # version 4 points are <pos_b>, version 3 <pos_s>
    np.testing.assert_array_equal(
        mocap.segment_points["Head"]["pTopOfHead"], [-0.000176, 0, 0.171505]
    )
    np.testing.assert_array_equal(meri.segment_points["Pelvis"]["jL5S1"], [-0.000075, 0, 0.096810])
    assert sorted(mocap.calibration) == ["identity", "tpose", "tpose-isb"]
    assert sorted(meri.calibration) == ["npose", "tpose"]
    assert mocap.sensor_angular_velocity is None and mocap.sensor_acceleration is None
    assert meri.sensor_free_acceleration is None


def test_missing_model_imus(mocap: Mvnx, meri: Mvnx) -> None:
    assert mocap.missing_sensors(IMU_LINKS) == ["LeftLowerLeg", "RightLowerLeg"]
    assert meri.missing_sensors(IMU_LINKS) == []
    assert meri.missing_sensors(XSENS_17) == []
    assert mocap.sensor_index("LeftForeArm") == 9
    assert meri.segment_index("LeftToe") == 22
    with pytest.raises(UnknownNameError, match=r"test_mocap\.mvnx has no sensor 'LeftLowerLeg'"):
        mocap.sensor_index("LeftLowerLeg")
    with pytest.raises(UnknownNameError, match="no segment 'Hips'"):
        mocap.segment_index("Hips")


@pytest.mark.parametrize("index", [0, 57, 111])
def test_values_equal_the_file_text(mocap: Mvnx, index: int) -> None:
    body = _normal_frame(TEST_MOCAP.read_text(), index)
    f = int(np.flatnonzero(np.isclose(mocap.time * 60, index))[0])
    for tag, field in [
        ("position", "segment_position"),
        ("velocity", "segment_velocity"),
        ("angularVelocity", "segment_angular_velocity"),
        ("acceleration", "segment_acceleration"),
        ("sensorFreeAcceleration", "sensor_free_acceleration"),
    ]:
        np.testing.assert_array_equal(getattr(mocap, field)[f].ravel(), _numbers(body, tag))
    for tag, field in [
        ("orientation", "segment_orientation"),
        ("sensorOrientation", "sensor_orientation"),
    ]:
        q = _numbers(body, tag).reshape(-1, 4)
        expected = Rotation.from_quat(q, scalar_first=True).as_matrix()
        np.testing.assert_allclose(getattr(mocap, field)[f], expected, atol=1e-12)


def test_version3_values_against_minidom(meri: Mvnx) -> None:
    dom = minidom.parse(str(MERI))
    frames = [f for f in dom.getElementsByTagName("frame") if f.getAttribute("type") == "normal"]
    assert len(frames) == meri.frames

    def values(frame: minidom.Element, tag: str) -> np.ndarray:
        (node,) = frame.getElementsByTagName(tag)
        return np.array(node.firstChild.data.split(), dtype=float)

    for f, frame in enumerate(frames):
        np.testing.assert_array_equal(
            meri.sensor_acceleration[f].ravel(), values(frame, "sensorAcceleration")
        )
        np.testing.assert_array_equal(
            meri.sensor_angular_velocity[f].ravel(), values(frame, "sensorAngularVelocity")
        )
        np.testing.assert_array_equal(meri.segment_position[f].ravel(), values(frame, "position"))
        q = values(frame, "sensorOrientation").reshape(-1, 4)
        np.testing.assert_allclose(
            meri.sensor_orientation[f],
            Rotation.from_quat(q, scalar_first=True).as_matrix(),
            atol=1e-12,
        )
    (tpose,) = [f for f in dom.getElementsByTagName("frame") if f.getAttribute("type") == "tpose"]
    np.testing.assert_array_equal(
        meri.calibration["tpose"]["position"].ravel(), values(tpose, "position")
    )


def test_quaternion_to_matrix_matches_scipy() -> None:
    q = np.random.default_rng(3).normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)  # both signs of w
    expected = Rotation.from_quat(q, scalar_first=True).as_matrix()
    np.testing.assert_allclose(quaternion_to_matrix(q), expected, atol=1e-14)
    np.testing.assert_allclose(
        quaternion_to_matrix(q.reshape(10, 20, 4)), expected.reshape(10, 20, 3, 3), atol=1e-14
    )


@pytest.mark.parametrize("name", ["mocap", "meri"])
def test_orientations_are_rotations(name: str, request: pytest.FixtureRequest) -> None:
    m: Mvnx = request.getfixturevalue(name)
    rotations = [m.segment_orientation, m.sensor_orientation]
    rotations += [c["orientation"] for c in m.calibration.values()]
    for r in rotations:
        np.testing.assert_allclose(
            r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
        )
        np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    if "identity" in m.calibration:  # version 4: every segment at identity (up to rounding)
        identity = m.calibration["identity"]["orientation"]
        np.testing.assert_allclose(identity, np.broadcast_to(np.eye(3), identity.shape), atol=1e-6)


@pytest.mark.parametrize("path", [TEST_MOCAP, MERI])
def test_time_starts_at_zero_and_matches_the_time_attribute(path: Path) -> None:
    m = read_mvnx(path)
    assert m.time[0] == 0.0
    np.testing.assert_allclose(np.diff(m.time), 1 / m.frame_rate, rtol=1e-12)
    stamps = [
        float(t) for t in re.findall(r'<frame time="(\d+)"[^>]*type="normal"', path.read_text())
    ]
    # The time attribute is in whole milliseconds, with up to 1 ms of clock jitter.
    np.testing.assert_allclose(m.time * 1000, np.array(stamps) - stamps[0], atol=1 + 1e-9)


def test_segment_velocity_is_the_derivative_of_position(mocap: Mvnx) -> None:
    """Central differences of the recorded positions against the recorded velocities, on the
    segments that carry sensors (the upper-body configuration does not track the legs). The
    subject barely moves but for the left arm, so the match is judged by relative RMS and
    correlation; the moving left hand must match closely."""
    idx = [mocap.segment_index(s) for s in mocap.sensors]
    p, v = mocap.segment_position[:, idx], mocap.segment_velocity[1:-1, idx]
    fd = (p[2:] - p[:-2]) * (mocap.frame_rate / 2)
    relative = np.sqrt(((fd - v) ** 2).mean() / (v**2).mean())
    assert relative < 0.35, relative  # measured 0.25
    assert np.corrcoef(fd.ravel(), v.ravel())[0, 1] > 0.95  # measured 0.967
    hand = mocap.sensors.index("LeftHand")
    assert (
        np.sqrt(((fd[:, hand] - v[:, hand]) ** 2).mean() / (v[:, hand] ** 2).mean()) < 0.15
    )  # 0.10


def test_angular_velocity_is_global(mocap: Mvnx) -> None:
    """ω from central differences of the orientations, R(t+dt) R(t-dt)ᵀ = exp(2 dt [ω]) in the
    global frame, agrees with angularVelocity; the body-frame reading does not."""
    idx = [mocap.segment_index(s) for s in mocap.sensors]
    r, w = mocap.segment_orientation[:, idx], mocap.segment_angular_velocity[1:-1, idx]
    scale = mocap.frame_rate / 2

    def rotvec(d: np.ndarray) -> np.ndarray:
        return Rotation.from_matrix(d.reshape(-1, 3, 3)).as_rotvec().reshape(w.shape) * scale

    global_fd = rotvec(r[2:] @ np.swapaxes(r[:-2], -1, -2))
    body_fd = rotvec(np.swapaxes(r[:-2], -1, -2) @ r[2:])
    error = [np.sqrt(((x - w) ** 2).mean() / (w**2).mean()) for x in (global_fd, body_fd)]
    assert error[0] < 0.2 and error[1] > 1.0, error  # measured 0.12 and 1.56


def test_sensor_orientation_rides_its_segment(mocap: Mvnx) -> None:
    """A strapped sensor keeps a fixed offset R_segᵀ R_sensor from its segment, while the
    segments rotate by up to 56 deg: the sensor quaternions map sensor to global coordinates
    like the segment ones (the transposed reading drifts by up to 111 deg)."""
    idx = [mocap.segment_index(s) for s in mocap.sensors]
    r_seg, r_sen = mocap.segment_orientation[:, idx], mocap.sensor_orientation
    offset = np.swapaxes(r_seg, -1, -2) @ r_sen
    drift = _rotation_angle_deg(offset @ np.swapaxes(offset[:1], -1, -2))
    motion = _rotation_angle_deg(np.swapaxes(r_seg[:1], -1, -2) @ r_seg)
    assert motion.max() > 40
    assert drift.max() < 5, drift.max(axis=0)  # measured 3.2 deg


def test_version3_accelerometer_reads_gravity(meri: Mvnx) -> None:
    """A near-still subject: each sensor's specific force rotated to the global frame is
    (0, 0, +g), which fixes both the w-first order and the sensor-to-global direction."""
    up = np.einsum("fnij,fnj->fni", meri.sensor_orientation, meri.sensor_acceleration)
    np.testing.assert_allclose(up, np.broadcast_to([0, 0, 9.81], up.shape), atol=0.35)


def _bvh_rest_height(path: Path) -> float:
    """Vertical extent of a BVH rest pose (offsets only, y up, centimetres), head end site over
    toe end site: an independent measure of the same subject."""
    heights, stack = [], [0.0]  # stack: the height of each open joint, innermost last
    for line in path.read_text().split("MOTION")[0].splitlines():
        words = line.split()
        if words[:1] == ["{"]:
            stack.append(stack[-1])
        elif words[:1] == ["}"]:
            stack.pop()
        elif words[:1] == ["OFFSET"]:
            stack[-1] = stack[-2] + float(words[2])
            heights.append(stack[-1])
    return (max(heights) - min(heights)) / 100


def test_estimated_height(mocap: Mvnx, meri: Mvnx) -> None:
    bvh = _bvh_rest_height(MVNX / "test_mocap.bvh")
    assert abs(mocap.estimated_height() - bvh) < 0.01, (
        mocap.estimated_height(),
        bvh,
    )  # 1.641 vs 1.636
    assert 1.4 < meri.estimated_height() < 2.1  # 1.682


def test_without_namespace_reads_the_same(tmp_path: Path, meri: Mvnx) -> None:
    plain = tmp_path / "plain.mvnx"
    plain.write_text(MERI.read_text().replace(' xmlns="http://www.xsens.com/mvn/mvnx"', ""))
    m = read_mvnx(plain)
    assert m.segments == meri.segments and m.sensors == meri.sensors
    np.testing.assert_array_equal(m.segment_orientation, meri.segment_orientation)
    np.testing.assert_array_equal(m.sensor_acceleration, meri.sensor_acceleration)


def test_parse_time(mocap: Mvnx) -> None:
    start = time.perf_counter()
    m = read_mvnx(TEST_MOCAP)
    per_frame = (time.perf_counter() - start) / m.frames
    print(f"MVNX parse: {per_frame * 1e3:.3f} ms per frame ({m.frames} frames, 23 segments)")
    assert per_frame < 0.01  # measured 0.19 ms on the 2-core machine


_BOMB = '<!DOCTYPE mvnx [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>'
_XML_DECL = '<?xml version="1.0" encoding="UTF-8"?>'


def _drop_normal_frames(text: str) -> str:
    return re.sub(r'<frame [^>]*type="normal">.*?</frame>', "", text, flags=re.S)


def _drop_last_velocity(text: str) -> str:
    head, tail = text.rsplit("<velocity>", 1)
    return head + tail.split("</velocity>", 1)[1]


def _sub(old: str, new: str) -> Callable[[str], str]:
    return lambda text: text.replace(old, new)


HOSTILE: dict[str, tuple[Callable[[str], str], str]] = {
    "truncated": (lambda t: t[: len(t) // 2], r"not well-formed XML at line \d+"),
    "doctype": (_sub(_XML_DECL, _XML_DECL + "\n" + _BOMB), "<!DOCTYPE"),
    "doctype-first": (lambda t: _BOMB + t.split("?>", 1)[1], "<!DOCTYPE"),
    "not-mvnx": (lambda t: '<robot name="r"><link name="a"/></robot>', "not an MVNX file"),
    "bad-number": (
        _sub("<position>0.212895", "<position>abc"),
        r"frame 0 <position>.*'abc' is not a number",
    ),
    "nan": (_sub("<position>0.212895", "<position>nan"), r"frame 0 <position>.*non-finite"),
    "short-list": (
        _sub("<sensorOrientation>0.031675 ", "<sensorOrientation>"),
        r"frame 0 <sensorOrientation> \(17 sensors x 4\): 67 numbers, expected 68",
    ),
    "segment-count": (_sub('segmentCount="23" sensor', 'segmentCount="22" sensor'), "Count='22'"),
    "no-normal-frames": (_drop_normal_frames, "no recorded frames"),
    "missing-signal": (_drop_last_velocity, r"frame 3: <velocity> is present in some"),
    "not-unit": (
        _sub("<orientation>0.997286 0.000878", "<orientation>0.5 0.000878"),
        r"frame 0 <orientation>: the quaternion of 'Pelvis' has norm 0\.505",
    ),
    "index-order": (_sub('index="2"', 'index="1"'), r"frame 1 follows frame 1"),
    "frame-rate": (_sub('frameRate="240"', 'frameRate="fast"'), "frameRate 'fast'"),
    "no-pose": (
        lambda t: re.sub(r"<position>[^<]*</position>", "", t, count=1),
        "npose frame has no <position>",
    ),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_files_raise_recording_error(tmp_path: Path, case: str) -> None:
    mutate, message = HOSTILE[case]
    path = tmp_path / f"{case}.mvnx"
    text = MERI.read_text()
    mutated = mutate(text)
    assert mutated != text
    path.write_text(mutated)
    with pytest.raises(RecordingError, match=message) as info:
        read_mvnx(path)
    assert str(path) in str(info.value)


def test_unreadable_and_utf16_files(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"missing\.mvnx: cannot read"):
        read_mvnx(tmp_path / "missing.mvnx")
    utf16 = tmp_path / "utf16.mvnx"
    utf16.write_text(_BOMB + "<mvnx/>", encoding="utf-16")
    with pytest.raises(RecordingError, match="not UTF-8"):
        read_mvnx(utf16)
