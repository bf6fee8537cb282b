"""The Xsens readers of pinkp.imu on real exports (tests/fixtures/imu/xsens: 5 Xsens DOT sensors at
60 Hz, one of which lost about half its samples, and 8 MTw sensors exported by MT Manager at
100 Hz): values against an independent parse (the csv module, by column name), units and frames
from gravity, the joined and resampled recording against a hand slerp, clocks (32-bit and 16-bit
wraps, also between the sensors' starts, duplicates), and the refusals, each on an edited copy
of a real file, each naming the file, the sensor and the column."""

from __future__ import annotations

import csv
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES
from scipy.spatial.transform import Rotation

from pinkp.body import GRAVITY, IMU_LINKS
from pinkp.errors import RecordingError
from pinkp.imu import SensorMap, SensorSamples, read_recording, read_sensor_map, read_sensors
from pinkp.imu.checks import still_mask
from pinkp.runtime.calibration import ImuCalibration

XSENS = FIXTURES / "imu" / "xsens"
DOT = XSENS / "dot"
MTW = XSENS / "mtw"
DOT_FILES = sorted(DOT.glob("*.csv"))
MTW_FILES = sorted(MTW.glob("*.txt"))
G = 9.80665
#: The DOT sensors by file-name prefix, on the thighs and shanks they were on.
DOT_MAP = {
    "Pelvis": "Pelvis",
    "LFemur": "LeftUpperLeg",
    "RFemur": "RightUpperLeg",
    "LTibia": "LeftLowerLeg",
    "RTibia": "RightLowerLeg",
}
DOT_LINKS = ("Pelvis", "LeftUpperLeg", "RightUpperLeg", "LeftLowerLeg", "RightLowerLeg")
MTW_IDS = [p.stem.rsplit("_", 1)[1] for p in MTW_FILES]
#: The 8 MTw onto the 5 IMU links plus three links a recording of IMU_LINKS leaves out.
MTW_MAP = dict(zip(MTW_IDS, [*IMU_LINKS, "LeftUpperLeg", "RightUpperLeg", "T8"], strict=True))


def _table(path: Path) -> tuple[list[str], list[dict[str, str]], list[str]]:
    """An independent parse: the lines above the header, and the rows as dicts by name."""
    lines = path.read_text(encoding="utf-8").splitlines()
    h = next(i for i, line in enumerate(lines) if "PacketCounter" in line)
    delimiter = "\t" if "\t" in lines[h] else ","
    rows = list(csv.DictReader(lines[h:], delimiter=delimiter))
    return lines[:h], rows, lines


def _column(rows: list[dict[str, str]], *names: str) -> np.ndarray:
    return np.array([[float(row[n]) for n in names] for row in rows])


def _edited(
    src: Path, folder: Path, edit: Callable[[list[str], list[list[str]]], None], name=None
) -> Path:
    """A copy of an Xsens export whose table ``edit(header, rows)`` changed in place (cells by
    column name), header lines kept."""
    lines = src.read_text(encoding="utf-8").splitlines()
    h = next(i for i, line in enumerate(lines) if "PacketCounter" in line)
    delimiter = "\t" if "\t" in lines[h] else ","
    header = lines[h].split(delimiter)
    rows = [line.split(delimiter) for line in lines[h + 1 :] if line.strip()]
    edit(header, rows)
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / (name or src.name)
    out.write_text(
        "\n".join([*lines[:h], delimiter.join(header), *(delimiter.join(r) for r in rows)]) + "\n",
        encoding="utf-8",
    )
    return out


def _set(header: list[str], rows: list[list[str]], name: str, f: Callable[[float], float], where):
    i = header.index(name)
    for k in where:
        rows[k][i] = f"{f(float(rows[k][i])):.6f}"


def _dot_folder(tmp_path: Path, edits: dict[str, Callable] | None = None) -> Path:
    """The DOT folder copied, with some files (by prefix) edited."""
    folder = tmp_path / "dot"
    folder.mkdir()
    for src in DOT_FILES:
        prefix = src.name.split("_")[0]
        if edits and prefix in edits:
            _edited(src, folder, edits[prefix])
        else:
            shutil.copy(src, folder / src.name)
    return folder


@pytest.fixture(scope="module")
def dot() -> dict[str, SensorSamples]:
    return {s.sensor.split("_")[0]: s for s in read_sensors(DOT)}


@pytest.fixture(scope="module")
def mtw() -> dict[str, SensorSamples]:
    return {s.sensor: s for s in read_sensors(MTW)}


@pytest.fixture(scope="module")
def dot_recording():
    return read_recording(DOT, DOT_MAP, links=DOT_LINKS)


def test_dot_values_by_column_name(dot):
    """Each DOT file against the csv module: time = SampleTimeFine µs, orientation = the
    quaternion (w first) as a matrix, f = Rᵀ (FreeAcc - g); the header's rate and tag."""
    assert sorted(dot) == ["LFemur", "LTibia", "Pelvis", "RFemur", "RTibia"]
    for path in DOT_FILES:
        s = dot[path.name.split("_")[0]]
        before, rows, _ = _table(path)
        assert s.sensor == path.stem and s.source == str(path)
        assert s.report["format"] == "xsens-dot" and s.report["rate_hz"] == 60.0
        tag = next(line.split(",")[1] for line in before if line.startswith("DeviceTag"))
        assert s.report["device_tag"] == tag
        assert s.report["clock"] == "SampleTimeFine" and s.report["orientation"] == "file"
        assert s.gyro is None and s.magnetometer is None
        np.testing.assert_allclose(s.t, _column(rows, "SampleTimeFine")[:, 0] * 1e-6, atol=1e-9)
        q = _column(rows, "Quat_W", "Quat_X", "Quat_Y", "Quat_Z")
        expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
        np.testing.assert_allclose(s.orientation, expected, atol=1e-9)
        free = _column(rows, "FreeAcc_X", "FreeAcc_Y", "FreeAcc_Z")
        f = np.einsum("tji,tj->ti", expected, free - GRAVITY)
        np.testing.assert_allclose(s.specific_force, f, atol=1e-9)
        assert not s.t.flags.writeable and not s.orientation.flags.writeable


def test_dot_units_when_still(dot):
    """Still frames exist at the start; FreeAcc is about 0 there, |f| about g."""
    for name, s in dot.items():
        still = still_mask(s.t, s.specific_force, s.orientation)
        assert still[: int(0.5 * 60)].all() or name == "LFemur", name
        assert still.sum() >= 60 or (name == "LFemur" and still.sum() >= 30)
        free = np.einsum("tij,tj->ti", s.orientation, s.specific_force) + GRAVITY
        assert np.linalg.norm(free[still].mean(axis=0)) < 0.15
        norm = np.linalg.norm(s.specific_force[still], axis=1)
        assert abs(np.median(norm) - G) < 0.15
        mean = s.report["checks"]["still_free_acceleration_mean"]
        assert np.linalg.norm(mean) < 0.15


def test_dot_columns_found_by_name_not_position(tmp_path, dot):
    """A copy with its columns in another order reads the same."""
    order = [
        "FreeAcc_Z",
        "Quat_Y",
        "Status",
        "SampleTimeFine",
        "Quat_W",
        "FreeAcc_X",
        "PacketCounter",
        "Quat_Z",
        "FreeAcc_Y",
        "Quat_X",
    ]

    def shuffle(header, rows):
        index = [header.index(n) for n in order]
        rows[:] = [[row[i] for i in index] for row in rows]
        header[:] = order

    path = _edited(DOT_FILES[2], tmp_path, shuffle)
    s = read_sensors(path)[0]
    original = dot["Pelvis"]
    np.testing.assert_array_equal(s.t, original.t)
    np.testing.assert_array_equal(s.orientation, original.orientation)
    np.testing.assert_array_equal(s.specific_force, original.specific_force)


def test_dot_lost_samples_are_reported_and_joined(dot, dot_recording):
    """LFemur: 195 rows over 352 periods (138 gaps of 2 to 5 periods, 157 samples lost); the
    join keeps the overlap of all five, interpolates across the gaps and says so."""
    lf = dot["LFemur"].report
    counter = _column(_table(DOT_FILES[0])[1], "PacketCounter")[:, 0]
    steps = np.diff(counter).astype(int)
    assert lf["samples"] == 195 == len(counter)
    assert lf["gaps"] == int((steps > 1).sum()) == 138
    assert lf["dropped_samples"] == int((steps - 1).sum()) == 157
    assert lf["longest_gap_s"] == pytest.approx(5 * 16667e-6, abs=2e-6)
    for name in ("Pelvis", "RFemur", "LTibia", "RTibia"):
        assert dot[name].report["gaps"] == dot[name].report["dropped_samples"] == 0
    rec = dot_recording
    start = max(s.t[0] for s in dot.values())
    stop = min(s.t[-1] for s in dot.values())
    assert stop == dot["LFemur"].t[-1]  # LFemur stops first
    assert rec.links == DOT_LINKS and rec.fps == 60.0 and rec.gyro is None
    assert rec.frames == math.floor((stop - start) * 60 + 1e-3) + 1 == 352
    assert rec.t[0] == 0.0 and rec.t[1] == pytest.approx(1 / 60)
    assert rec.orientation.shape == (352, 5, 3, 3) and rec.specific_force.shape == (352, 5, 3)
    report = rec.reports[rec.sensors[1]]
    assert report["link"] == "LeftUpperLeg" and report["gaps_in_overlap"] == 138
    assert 150 <= report["interpolated_frames"] <= 157
    assert report["overlap_s"] == [pytest.approx(start), pytest.approx(stop)]
    pelvis = rec.reports[rec.sensors[0]]
    assert pelvis["interpolated_frames"] == 0
    assert pelvis["trimmed_start_s"] == pytest.approx(start - dot["Pelvis"].t[0])
    assert pelvis["trimmed_end_s"] == pytest.approx(dot["Pelvis"].t[-1] - stop)
    assert pelvis["trimmed_end_s"] > 0.4
    # a frame inside a gap of LFemur lies between the samples around it
    assert np.isfinite(rec.specific_force).all()
    assert np.allclose(np.swapaxes(rec.orientation, -1, -2) @ rec.orientation, np.eye(3))


def _hand_slerp(r0: np.ndarray, r1: np.ndarray, a: float) -> np.ndarray:
    """Quaternion slerp written out: sin((1-a)θ)/sin θ q0 + sin(aθ)/sin θ q1, shorter arc."""
    q0, q1 = Rotation.from_matrix([r0, r1]).as_quat()
    if q0 @ q1 < 0:
        q1 = -q1
    theta = math.acos(min(1.0, q0 @ q1))
    if theta < 1e-12:
        return r0
    q = (math.sin((1 - a) * theta) * q0 + math.sin(a * theta) * q1) / math.sin(theta)
    return Rotation.from_quat(q).as_matrix()


def test_mtw_resampled_to_60hz_is_a_hand_slerp(mtw):
    """100 Hz MTw on a 60 Hz grid: a frame's orientation is the slerp, and its specific force the
    linear interpolation, of the two samples around it; sensors of links not asked for are left
    out."""
    rec = read_recording(MTW, MTW_MAP)
    assert rec.links == IMU_LINKS and rec.sensors == tuple(MTW_IDS[:5])
    assert set(rec.reports) == set(MTW_IDS[:5])
    start = max(s.t[0] for s in mtw.values())
    stop = min(s.t[-1] for s in mtw.values())
    assert rec.frames == math.floor((stop - start) * 60 + 1e-3) + 1
    for k in (1, 7, 200, 431):
        for n, sensor in enumerate(rec.sensors):
            s = mtw[sensor]
            when = start + k / 60
            i = int(np.searchsorted(s.t, when, side="right")) - 1
            a = (when - s.t[i]) / (s.t[i + 1] - s.t[i])
            assert 0 < a < 1
            expected = _hand_slerp(s.orientation[i], s.orientation[i + 1], a)
            np.testing.assert_allclose(rec.orientation[k, n], expected, atol=1e-9)
            f = (1 - a) * s.specific_force[i] + a * s.specific_force[i + 1]
            np.testing.assert_allclose(rec.specific_force[k, n], f, atol=1e-9)


def test_mtw_units_and_matrix_convention(mtw):
    """MTw: the clock is PacketCounter at 100 Hz (SampleTimeFine is empty); |Acc| is g when
    still; R[i-1, j-1] = Mat[i][j] (the file stores it column by column) is the convention that
    makes Rᵀ (0, 0, g) the measured Acc on still frames, and the transpose is not."""
    assert sorted(mtw) == MTW_IDS
    far = 0
    for path in MTW_FILES:
        before, rows, _ = _table(path)
        assert "// Update Rate: 100.0Hz" in before and rows[0]["SampleTimeFine"] == ""
        s = mtw[path.stem.rsplit("_", 1)[1]]
        assert s.report["format"] == "mt-manager" and s.report["clock"] == "PacketCounter"
        assert s.report["device_id"] == s.sensor and s.report["rate_hz"] == 100.0
        np.testing.assert_allclose(s.t, _column(rows, "PacketCounter")[:, 0] / 100.0)
        acc = _column(rows, "Acc_X", "Acc_Y", "Acc_Z")
        np.testing.assert_array_equal(s.specific_force, acc)
        mat = np.array(
            [[[float(row[f"Mat[{i}][{j}]"]) for j in (1, 2, 3)] for i in (1, 2, 3)] for row in rows]
        )
        np.testing.assert_allclose(s.orientation, mat, atol=1e-5)  # re-orthonormalised
        acc_std = np.array([acc[max(0, k - 12) : k + 13].std(axis=0).max() for k in range(300)])
        still = np.flatnonzero(acc_std < 0.1)
        assert len(still) > 100  # the trial starts still
        assert abs(np.median(np.linalg.norm(acc[still], axis=1)) - G) < 0.15
        predicted = np.einsum("tji,j->ti", mat[still], [0, 0, G])
        angle = np.degrees(
            np.arccos(
                np.clip(
                    (predicted * acc[still]).sum(1)
                    / np.linalg.norm(predicted, axis=1)
                    / np.linalg.norm(acc[still], axis=1),
                    -1,
                    1,
                )
            )
        )
        assert angle.max() < 2.5
        transposed = np.einsum("tij,j->ti", mat[still], [0, 0, G])
        cos = (transposed * acc[still]).sum(1) / np.linalg.norm(transposed, axis=1) / G
        far += np.degrees(np.arccos(np.clip(np.median(cos), -1, 1))) > 10
        assert s.report["checks"]["gravity_direction_error_deg"] < 2.0
    assert far >= 6  # a sensor turned mainly about the vertical cannot tell


def test_recording_feeds_the_calibration(dot, dot_recording):
    """ImuCalibration.apply takes the recording as it is; with identity headings and mountings
    its acc is the DOT's own free acceleration, resampled."""
    rec = dot_recording
    identity = np.broadcast_to(np.eye(3), (5, 3, 3))
    cal = ImuCalibration(
        links=rec.links, heading=identity, mounting=identity, sensor_offset=identity
    )
    out = cal.apply(rec.specific_force, rec.orientation, rec.gyro)
    assert out.acc.shape == (rec.frames, 5, 3) and out.gyro is None
    pelvis = dot["Pelvis"]
    free = np.einsum("tij,tj->ti", pelvis.orientation, pelvis.specific_force) + GRAVITY
    start = rec.reports[rec.sensors[0]]["overlap_s"][0]
    expected = np.stack([np.interp(rec.t + start, pelvis.t, free[:, i]) for i in range(3)], 1)
    assert np.abs(out.acc[:, 0] - expected).mean() < 0.02
    spans = rec.still_spans(min_duration=1.0)
    assert spans and spans[0][0] == 0.0 and spans[0][1] >= 1.0
    window = rec.span(*spans[0])
    assert window.start == 0 and window.stop >= 60
    assert rec.span(0.0, 1.0) == slice(0, 60)


def _shift_clock(offset: int) -> Callable:
    def edit(header, rows):
        i = header.index("SampleTimeFine")
        for row in rows:
            row[i] = str((int(row[i]) + offset) % 2**32)

    return edit


def test_dot_clock_wraps(tmp_path, dot_recording):
    """SampleTimeFine moved so that the 32-bit clock wraps 3 s into the recording: the same
    recording, one wrap reported per sensor."""
    first = min(int(_table(p)[1][0]["SampleTimeFine"]) for p in DOT_FILES)
    offset = 2**32 - 3_000_000 - first
    folder = _dot_folder(tmp_path, {p: _shift_clock(offset) for p in DOT_MAP})
    rec = read_recording(folder, DOT_MAP, links=DOT_LINKS)
    for sensor in rec.sensors:
        assert rec.reports[sensor]["counter_wraps"] == 1
        assert rec.reports[sensor]["clock_shift_s"] == 0.0
    np.testing.assert_allclose(rec.t, dot_recording.t, atol=1e-9)
    np.testing.assert_allclose(rec.orientation, dot_recording.orientation, atol=1e-6)
    np.testing.assert_allclose(rec.specific_force, dot_recording.specific_force, atol=1e-5)


def test_dot_clock_wraps_between_the_sensors_starts(tmp_path, dot_recording):
    """The wrap between the sensors' first samples: RTibia, Pelvis and LTibia wrap inside their
    files, the femur sensors start after it and read small times; the join shifts them by one
    clock period and gives the same recording."""
    firsts = {p.name.split("_")[0]: int(_table(p)[1][0]["SampleTimeFine"]) for p in DOT_FILES}
    assert firsts["RTibia"] < firsts["Pelvis"] == firsts["LTibia"] < firsts["LFemur"]
    offset = 2**32 - firsts["LFemur"] + 5  # LFemur and RFemur start just after the wrap
    folder = _dot_folder(tmp_path, {p: _shift_clock(offset) for p in DOT_MAP})
    samples = {s.sensor.split("_")[0]: s for s in read_sensors(folder)}
    assert samples["Pelvis"].report["counter_wraps"] == 1
    assert samples["LFemur"].report["counter_wraps"] == 0
    assert samples["LFemur"].t[0] < 1.0 < 4000 < samples["Pelvis"].t[0]
    rec = read_recording(folder, DOT_MAP, links=DOT_LINKS)
    shifts = [rec.reports[s]["clock_shift_s"] for s in rec.sensors]
    assert shifts == [0.0, pytest.approx(2**32 * 1e-6), pytest.approx(2**32 * 1e-6), 0.0, 0.0]
    np.testing.assert_allclose(rec.orientation, dot_recording.orientation, atol=1e-6)
    np.testing.assert_allclose(rec.specific_force, dot_recording.specific_force, atol=1e-5)


def test_mtw_packet_counter_wraps(tmp_path, mtw):
    """MTw without SampleTimeFine: the 16-bit PacketCounter at the update rate, unwrapped."""

    def near_wrap(header, rows):
        i = header.index("PacketCounter")
        for row in rows:
            row[i] = f"{(int(row[i]) + 65536 - 472 - 300) % 65536:05d}"

    path = _edited(MTW_FILES[0], tmp_path, near_wrap)
    s = read_sensors(path)[0]
    original = mtw[MTW_IDS[0]]
    assert s.report["counter_wraps"] == 1 and s.report["clock_modulus_s"] == 655.36
    np.testing.assert_allclose(np.diff(s.t), np.diff(original.t), atol=1e-9)
    np.testing.assert_array_equal(s.specific_force, original.specific_force)


def test_duplicated_timestamps_are_dropped(tmp_path, dot):
    def duplicate(header, rows):
        rows.insert(11, list(rows[10]))
        rows.insert(40, list(rows[39]))

    s = read_sensors(_edited(DOT_FILES[2], tmp_path, duplicate))[0]
    assert s.report["duplicates"] == 2 and s.report["gaps"] == 0
    np.testing.assert_array_equal(s.t, dot["Pelvis"].t)
    np.testing.assert_array_equal(s.orientation, dot["Pelvis"].orientation)


def _raises(path_or_call, *needles: str):
    """The RecordingError of reading a file (or of a call), its message holding ``needles``."""
    with pytest.raises(RecordingError) as info:
        path_or_call() if callable(path_or_call) else read_sensors(path_or_call)
    message = str(info.value)
    for needle in needles:
        assert needle in message, f"{needle!r} not in: {message}"
    return message


def test_refuses_acc_in_g(tmp_path):
    """An MTw copy with Acc in g: 'this looks like g', naming file, sensor and columns."""

    def to_g(header, rows):
        for axis in "XYZ":
            _set(header, rows, f"Acc_{axis}", lambda v: v / G, range(len(rows)))

    path = _edited(MTW_FILES[3], tmp_path, to_g)
    message = _raises(path, str(path), MTW_IDS[3], "Acc_X", "looks like g")
    assert "unit = 'g'" in message


def test_refuses_free_acceleration_with_gravity(tmp_path):
    """A DOT copy with gravity added back to FreeAcc_Z: 'gravity was not removed'."""
    path = _edited(
        DOT_FILES[2], tmp_path, lambda h, r: _set(h, r, "FreeAcc_Z", lambda v: v + G, range(len(r)))
    )
    _raises(path, str(path), path.stem, "FreeAcc_Z", "gravity was not removed", "axis z")


def _with_gyro(unit_scale: float) -> Callable:
    """MTw edit: Gyr_X..Z columns, the body rate of the file's own orientation (central
    differences of R_kᵀ R_{k+1}), times ``unit_scale``."""

    def edit(header, rows):
        m = np.array(
            [
                [float(row[header.index(f"Mat[{i}][{j}]")]) for j in (1, 2, 3)]
                for row in rows
                for i in (1, 2, 3)
            ]
        ).reshape(-1, 3, 3)
        step = Rotation.from_matrix(np.swapaxes(m[:-1], 1, 2) @ m[1:]).as_rotvec() / 0.01
        rate = np.vstack([step[:1], 0.5 * (step[:-1] + step[1:]), step[-1:]]) * unit_scale
        header.extend(["Gyr_X", "Gyr_Y", "Gyr_Z"])
        for row, w in zip(rows, rate, strict=True):
            row.extend(f"{v:.6f}" for v in w)

    return edit


def test_refuses_gyro_in_deg_per_s_declared_rad_per_s(tmp_path):
    """MT Manager writes Gyr in rad/s: a copy with deg/s is 57 times the orientation's rotation
    rate; the rad/s copy passes with a scale of about 1."""
    good = read_sensors(_edited(MTW_FILES[5], tmp_path / "rad", _with_gyro(1.0)))[0]
    assert good.report["units"]["gyro"] == "rad/s"
    assert good.report["checks"]["gyro_to_orientation_scale"] == pytest.approx(1.0, abs=0.05)
    path = _edited(MTW_FILES[5], tmp_path / "deg", _with_gyro(math.degrees(1.0)))
    _raises(path, str(path), MTW_IDS[5], "Gyr_X", "deg/s", "57.3", "Mat[1][1]")


def test_refuses_a_non_unit_quaternion(tmp_path):
    def scale(header, rows):
        for name in ("Quat_W", "Quat_X", "Quat_Y", "Quat_Z"):
            _set(header, rows, name, lambda v: 1.05 * v, [100])

    path = _edited(DOT_FILES[3], tmp_path, scale)
    line = 12 + 100 + 1  # 12 lines up to the header
    _raises(path, str(path), path.stem, "Quat_W", "not a unit quaternion", f"line {line}")


def test_refuses_a_nan_run(tmp_path):
    def blank(header, rows):
        for k in range(50, 55):
            rows[k][header.index("FreeAcc_Y")] = ""
        rows[60][header.index("FreeAcc_Y")] = "nan"

    path = _edited(DOT_FILES[4], tmp_path, blank)
    _raises(path, str(path), path.stem, "FreeAcc_Y", "5 sample(s) missing", "line 63", "6 in all")


def test_refuses_time_going_backwards(tmp_path):
    path = _edited(
        DOT_FILES[1],
        tmp_path,
        lambda h, r: _set(h, r, "SampleTimeFine", lambda v: v - 1_000_000, [200]),
    )
    _raises(path, str(path), path.stem, "SampleTimeFine", "goes backwards", "line 213")


def test_refuses_a_gap_longer_than_half_a_second(tmp_path):
    folder = _dot_folder(tmp_path, {"RFemur": lambda h, r: r.__delitem__(slice(100, 140))})
    _raises(
        lambda: read_recording(folder, DOT_MAP, links=DOT_LINKS),
        "RFemur_20210820_202113_840",
        "SampleTimeFine",
        "no sample for 0.683 s",
        "longer than the 0.5 s",
    )


def test_refuses_unmapped_sensors_and_missing_links(tmp_path):
    partial = {k: v for k, v in DOT_MAP.items() if k != "LFemur"}
    _raises(
        lambda: read_recording(DOT, partial, links=DOT_LINKS),
        "1 sensor(s) not in the sensor map",
        "LFemur_20210820_202113_831",
        str(DOT_FILES[0]),
        "'Pelvis'",
    )
    _raises(
        lambda: read_recording(DOT, DOT_MAP),  # IMU_LINKS: no forearms on these
        "no sensor for the link(s) LeftForeArm, RightForeArm",
        "-> LeftUpperLeg",
    )
    _raises(
        lambda: read_recording(DOT, {**DOT_MAP, "LTibia": "Pelvis"}, links=DOT_LINKS),
        "several sensors map to one link",
        "Pelvis: 'LTibia_20210820_202113_811'",
        "'Pelvis_20210820_202113_836'",
    )


def test_sensor_map_names(tmp_path, dot):
    """A key names a sensor by file stem, device tag or file-name prefix; the TOML form reads
    the same; keys of different links for one sensor are refused."""
    pelvis = dot["Pelvis"]
    assert SensorMap({"Pelvis": "A"}).match(pelvis) == ("Pelvis", "A")
    assert SensorMap({pelvis.sensor: "B", "Pelvis": "A"}).match(pelvis) == (pelvis.sensor, "B")
    assert SensorMap({"Yao": "C"}).match(pelvis) == ("Yao", "C")  # its DeviceTag
    assert SensorMap({"Pelv": "D"}).match(pelvis) is None  # not ended by a separator
    with pytest.raises(RecordingError, match="several keys"):
        SensorMap({"Yao": "A", pelvis.sensor: "B"}).match(pelvis)
    toml = tmp_path / "map.toml"
    toml.write_text("[sensors]\n" + "".join(f'{k} = "{v}"\n' for k, v in DOT_MAP.items()))
    smap = read_sensor_map(toml)
    assert dict(smap.entries) == DOT_MAP and smap.source == str(toml)
    rec = read_recording([*DOT_FILES], smap, links=DOT_LINKS[::-1])
    assert rec.links == DOT_LINKS[::-1]
    assert [s.split("_")[0] for s in rec.sensors] == [
        "RTibia",
        "LTibia",
        "RFemur",
        "LFemur",
        "Pelvis",
    ]


def _spinning(rate: float, seconds: float = 10.0):
    """A known motion for the column sets the fixtures lack: still 3 s, then turning (body
    rate up to about 2 rad/s) and accelerating; R (sensor -> ENU), body rate, specific force."""
    t = np.arange(int(seconds * rate)) / rate
    ramp = np.clip(t - 3.0, 0.0, 1.0)[:, None]
    w = ramp * np.stack([1.2 * np.sin(1.1 * t), 0.8 * np.cos(0.6 * t), 1.5 * np.sin(0.4 * t)], 1)
    r = np.empty((len(t), 3, 3))
    r[0] = Rotation.from_euler("xyz", [10, -20, 70], degrees=True).as_matrix()
    for k in range(1, len(t)):
        r[k] = r[k - 1] @ Rotation.from_rotvec(0.5 * (w[k - 1] + w[k]) / rate).as_matrix()
    free = ramp * np.stack([np.sin(2 * t), np.cos(3 * t), 0.5 * np.sin(4 * t)], 1)
    f = np.einsum("tji,tj->ti", r, free - GRAVITY)
    return t, r, w, free, f


def _cells(*columns: np.ndarray) -> list[list[str]]:
    return [[f"{v:.9g}" for v in row] for row in np.column_stack(columns)]


def _dot_raw_file(path: Path, gyro_scale: float) -> tuple:
    """An Xsens DOT export with the other column set: Euler angles (degrees), Acc, Gyr (deg/s
    times ``gyro_scale``), FreeAcc and Mag; SampleTimeFine from an arbitrary start."""
    t, r, w, free, f = _spinning(60.0)
    euler = Rotation.from_matrix(r).as_euler("xyz", degrees=True)  # roll, pitch, yaw
    mag = np.einsum("tji,j->ti", r, [0.0, 0.45, -0.8])
    header = [
        "PacketCounter",
        "SampleTimeFine",
        "Euler_X",
        "Euler_Y",
        "Euler_Z",
        "Acc_X",
        "Acc_Y",
        "Acc_Z",
        "Gyr_X",
        "Gyr_Y",
        "Gyr_Z",
        "FreeAcc_X",
        "FreeAcc_Y",
        "FreeAcc_Z",
        "Mag_X",
        "Mag_Y",
        "Mag_Z",
        "Status",
    ]
    ticks = 123_456_789 + np.round(t * 1e6)
    rows = _cells(
        np.arange(len(t)) + 1,
        ticks,
        euler,
        f,
        w * math.degrees(1) * gyro_scale,
        free,
        mag,
        np.zeros(len(t)),
    )
    head = [
        "sep=,",
        "DeviceTag:,left wrist",
        "OutputRate:,60Hz",
        "Measurement Mode:,Sensor fusion Mode - Extended(Euler)",
        "StartTime: ,today",
        "",
    ]
    path.write_text("\n".join([*head, ",".join(header), *map(",".join, rows)]) + "\n")
    return ticks * 1e-6, r, w, f, mag


def test_dot_euler_acc_gyro_export(tmp_path):
    """A DOT export with Euler angles, Acc (used) and FreeAcc (checked), Gyr in deg/s, Mag:
    read back to the motion that made it; Gyr declared deg/s but holding rad/s is refused."""
    path = tmp_path / "LeftForeArm_20240101_120000_000.csv"
    t, r, w, f, mag = _dot_raw_file(path, 1.0)
    s = read_sensors(path)[0]
    assert s.report["format"] == "xsens-dot" and s.report["device_tag"] == "left wrist"
    assert s.report["units"] == {"acceleration": "m/s^2", "gyro": "deg/s"}
    assert s.report["specific_force"] == "measured"
    np.testing.assert_allclose(s.t, t, atol=1e-9)
    np.testing.assert_allclose(s.orientation, r, atol=1e-7)
    np.testing.assert_allclose(s.specific_force, f, atol=1e-7)
    np.testing.assert_allclose(s.gyro, w, atol=1e-7)
    np.testing.assert_allclose(s.magnetometer, mag, atol=1e-8)
    assert s.report["checks"]["gyro_to_orientation_scale"] == pytest.approx(1.0, abs=0.02)
    assert s.report["checks"]["gravity_direction_error_deg"] < 0.01
    rad = tmp_path / "rad" / path.name
    rad.parent.mkdir()
    _dot_raw_file(rad, 1 / math.degrees(1))
    _raises(rad, str(rad), rad.stem, "Gyr_X", "rad/s, not deg/s", "Xsens DOT exports write Gyr_*")


def test_mt_manager_quaternion_export(tmp_path):
    """An MT Manager export with the other column set (comma-separated, SampleTimeFine in 0.1 ms
    ticks, Quat_q0..q3, Gyr in rad/s, FreeAcc_E/N/U): read back to the motion."""
    t, r, w, free, f = _spinning(100.0)
    q = Rotation.from_matrix(r).as_quat()[:, [3, 0, 1, 2]]
    header = [
        "PacketCounter",
        "SampleTimeFine",
        "Quat_q0",
        "Quat_q1",
        "Quat_q2",
        "Quat_q3",
        "Acc_X",
        "Acc_Y",
        "Acc_Z",
        "FreeAcc_E",
        "FreeAcc_N",
        "FreeAcc_U",
        "Gyr_X",
        "Gyr_Y",
        "Gyr_Z",
    ]
    ticks = 4_000_000 + np.round(t * 1e4)
    rows = _cells(np.arange(len(t)) % 65536, ticks, q, f, free, w)
    path = tmp_path / "MT_0123_00B4ABCD.txt"
    head = ["// Start Time: Unknown", "// Update Rate: 100.0Hz", "// Filter Profile: human"]
    path.write_text("\r\n".join([*head, ",".join(header), *map(",".join, rows)]) + "\r\n")
    s = read_sensors(path)[0]
    assert s.sensor == "00B4ABCD" and s.report["clock"] == "SampleTimeFine"
    assert s.report["clock_modulus_s"] == pytest.approx(2**32 * 1e-4)
    np.testing.assert_allclose(s.t, ticks * 1e-4, atol=1e-9)
    np.testing.assert_allclose(s.orientation, r, atol=1e-7)
    np.testing.assert_allclose(s.specific_force, f, atol=1e-7)
    np.testing.assert_allclose(s.gyro, w, atol=1e-7)
    assert s.report["checks"]["gyro_to_orientation_scale"] == pytest.approx(1.0, abs=0.02)
