"""pinkp.imu's TOML mapping for any CSV or parquet file, and orientation from imufusion.

The mapping reads an MT Manager fixture exactly as the MT reader does, and synthetic recordings
of a known motion in every layout and convention it offers (one file per sensor, a sensor
column, ``{sensor}`` column templates; quaternions wxyz / xyzw, matrices, Euler angles; ENU and
NED; specific force or free acceleration, in m/s² or g): each read back to the motion that made
it. Sensors without an orientation get one from imufusion, checked against the known rotation.
Wrong declarations are refused with the key to change."""

from __future__ import annotations

import csv
import math
import re
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from conftest import FIXTURES
from scipy.spatial.transform import Rotation

from pinkp.body import GRAVITY
from pinkp.errors import InputError, RecordingError
from pinkp.imu import read_recording, read_sensors
from pinkp.rotations import rotation_angle

MTW = FIXTURES / "imu" / "xsens" / "mtw"
G = 9.80665
NED = np.diag([1.0, -1.0, -1.0])  # NED coordinates -> NWU (z up)

MTW_MAPPING = """
comment = "//"
rate = 100.0
[time]
column = "PacketCounter"
unit = "samples"
modulus = 65536
[orientation]
kind = "matrix"
order = "{order}"
columns = ["Mat[1][1]", "Mat[2][1]", "Mat[3][1]", "Mat[1][2]", "Mat[2][2]", "Mat[3][2]",
           "Mat[1][3]", "Mat[2][3]", "Mat[3][3]"]
frame = "ENU"
[acceleration]
columns = ["Acc_X", "Acc_Y", "Acc_Z"]
unit = "m/s^2"
gravity = "included"
frame = "sensor"
"""


def _motion(seconds: float = 14.0, rate: float = 100.0, seed: int = 0, moving: bool = True):
    """A known motion: still for 4 s, then turning about changing axes (up to about 2.5 rad/s)
    and, with ``moving``, accelerating. Returns t, R (sensor -> z-up), body rate (rad/s), free
    acceleration (z-up frame) and specific force (sensor frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    phase = rng.uniform(0, 2 * np.pi, 3)
    ramp = np.clip(t - 4.0, 0.0, 1.0)[:, None]
    w = ramp * np.stack(
        [1.5 * np.sin(1.3 * t + phase[0]), np.sin(0.7 * t + phase[1]), 2 * np.cos(0.5 * t)], 1
    )
    r = np.empty((len(t), 3, 3))
    r[0] = Rotation.from_euler("xyz", rng.uniform(-40, 40, 3), degrees=True).as_matrix()
    for k in range(1, len(t)):
        r[k] = r[k - 1] @ Rotation.from_rotvec(0.5 * (w[k - 1] + w[k]) / rate).as_matrix()
    free = np.zeros((len(t), 3))
    if moving:
        free = ramp * np.stack([2 * np.sin(3 * t), 1.5 * np.cos(2 * t), np.sin(5 * t)], 1)
    f = np.einsum("tji,tj->ti", r, free - GRAVITY)
    return t, r, w, free, f


def _write_csv(path: Path, columns: dict[str, np.ndarray], delimiter: str = ",") -> Path:
    names = list(columns)
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream, delimiter=delimiter)
        writer.writerow(names)
        for row in zip(*(columns[n] for n in names), strict=True):
            writer.writerow(f"{v:.9g}" if isinstance(v, float) else v for v in row)
    return path


def _xyz(prefix: str, values: np.ndarray) -> dict[str, np.ndarray]:
    return {f"{prefix}{a}": values[:, i].astype(float) for i, a in enumerate("xyz")}


def _toml(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def mtw_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("mtw")
    for src in sorted(MTW.glob("*.txt"))[:3]:
        shutil.copy(src, folder / src.name)
    return folder


def test_mapping_reads_mt_manager_like_the_mt_reader(tmp_path, mtw_folder):
    """A mapping of the MTw export (comment lines, tab-separated, PacketCounter as a sample
    counter that wraps at 2**16, Mat column-major) gives what the MT Manager reader gives."""
    mapping = _toml(tmp_path / "mtw.toml", MTW_MAPPING.replace("{order}", "column-major"))
    native = read_sensors(mtw_folder)
    mapped = read_sensors(mtw_folder, mapping=mapping)
    assert [s.sensor for s in mapped] == [Path(s.source).stem for s in native]
    for a, b in zip(native, mapped, strict=True):
        assert b.report["format"] == "mapping" and b.report["mapping"] == str(mapping)
        assert b.report["clock_modulus_s"] == pytest.approx(655.36)
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.orientation, b.orientation)
        np.testing.assert_array_equal(a.specific_force, b.specific_force)


def test_mapping_refuses_the_transposed_matrix(tmp_path, mtw_folder):
    """The same columns declared row-major: gravity no longer agrees with the accelerometer."""
    mapping = _toml(tmp_path / "mtw.toml", MTW_MAPPING.replace("{order}", "row-major"))
    with pytest.raises(RecordingError) as info:
        read_sensors(mtw_folder, mapping=mapping)
    message = str(info.value)
    for needle in (
        "MT_012005D6_009-001_00B421E",
        "Acc_X",
        "Mat[1][1]",
        "deg from up",
        "order",
        str(mapping),
    ):
        assert needle in message, message


SYNTHETIC = """
rate = 100.0
[time]
column = "time"
unit = "ms"
[acceleration]
columns = ["ax", "ay", "az"]
unit = "{unit}"
gravity = "included"
frame = "sensor"
[gyro]
columns = ["gx", "gy", "gz"]
unit = "{gyro}"
"""
ORIENTATION_WXYZ = """
[orientation]
kind = "quaternion"
order = "wxyz"
columns = ["qw", "qx", "qy", "qz"]
frame = "ENU"
"""


def _synthetic_folder(folder: Path, acc_scale=1.0, gyro_scale=1.0, orientation=True) -> Path:
    """Two sensors, one CSV each (the default layout: a sensor per file, named by its stem)."""
    folder.mkdir(parents=True, exist_ok=True)
    for seed, name in enumerate(("pelvis", "shank")):
        t, r, w, _, f = _motion(seed=seed, moving=False)
        columns = {"time": t * 1000.0, **_xyz("a", f * acc_scale), **_xyz("g", w * gyro_scale)}
        if orientation:
            q = Rotation.from_matrix(r).as_quat()
            columns.update(qw=q[:, 3], qx=q[:, 0], qy=q[:, 1], qz=q[:, 2])
        _write_csv(folder / f"{name}.csv", columns)
    return folder


def test_mapping_acceleration_in_g(tmp_path):
    """An accelerometer in g: declared m/s² it is refused ('this looks like g: set unit = 'g''),
    declared g it reads back to the known specific force in m/s²."""
    folder = _synthetic_folder(tmp_path / "data", acc_scale=1 / G)
    wrong = _toml(
        tmp_path / "wrong.toml", SYNTHETIC.format(unit="m/s^2", gyro="rad/s") + ORIENTATION_WXYZ
    )
    with pytest.raises(RecordingError) as info:
        read_sensors(folder, mapping=wrong)
    message = str(info.value)
    for needle in (
        "pelvis.csv",
        "'pelvis'",
        "columns ax, ay, az",
        "this looks like g",
        "set unit = 'g' in [acceleration]",
    ):
        assert needle in message, message
    right = _toml(tmp_path / "g.toml", SYNTHETIC.format(unit="g", gyro="rad/s") + ORIENTATION_WXYZ)
    pelvis = read_sensors(folder / "pelvis.csv", mapping=right)[0]
    t, r, w, _, f = _motion(seed=0, moving=False)
    np.testing.assert_allclose(pelvis.t, t, atol=1e-9)
    np.testing.assert_allclose(pelvis.specific_force, f, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(pelvis.orientation, r, atol=1e-7)
    np.testing.assert_allclose(pelvis.gyro, w, atol=1e-7)
    assert pelvis.report["units"] == {"time": "ms", "acceleration": "g", "gyro": "rad/s"}
    assert pelvis.report["checks"]["gyro_to_orientation_scale"] == pytest.approx(1.0, abs=0.01)


def test_mapping_accelerometer_sign(tmp_path):
    """An accelerometer that reports gravity (-f) is refused as pointing down; sign = -1 reads
    it."""
    folder = _synthetic_folder(tmp_path / "data", acc_scale=-1.0)
    text = SYNTHETIC.format(unit="m/s^2", gyro="rad/s") + ORIENTATION_WXYZ
    with pytest.raises(RecordingError, match=r"point down .* sign = -1"):
        read_sensors(folder, mapping=_toml(tmp_path / "a.toml", text))
    text = text.replace('frame = "sensor"', 'frame = "sensor"\nsign = -1')
    samples = read_sensors(folder, mapping=_toml(tmp_path / "b.toml", text))
    np.testing.assert_allclose(
        samples[0].specific_force, _motion(seed=0, moving=False)[4], atol=1e-6
    )


TRANSPOSE = """
sensor_column = "imu"
[time]
column = "t_ms"
unit = "ms"
[orientation]
kind = "quaternion"
order = "xyzw"
columns = ["qx", "qy", "qz", "qw"]
frame = "{frame}"
[acceleration]
columns = ["ax", "ay", "az"]
unit = "m/s^2"
gravity = "removed"
frame = "reference"
"""


def _transpose_parquet(path: Path) -> list[tuple]:
    """TransPose-style data: already in a global frame (NED here), gravity removed, quaternions
    x y z w; two sensors' rows interleaved in one parquet file, told apart by a column."""
    frames, truth = [], []
    for ident in (3, 7):
        t, r, _, free, f = _motion(seed=ident, rate=60.0)
        q = Rotation.from_matrix(NED @ r).as_quat()  # sensor -> NED
        a = free @ NED.T
        frames.append(
            pl.DataFrame(
                {
                    "t_ms": t * 1000,
                    "imu": [ident] * len(t),
                    **dict(zip(["qx", "qy", "qz", "qw"], q.T, strict=True)),
                    **_xyz("a", a),
                }
            )
        )
        truth.append((str(ident), t, r, f))
    pl.concat(frames).sort("t_ms").write_parquet(path)
    return truth


def test_mapping_transpose_style_parquet(tmp_path):
    """Free acceleration in the reference frame (NED), quaternion xyzw, a sensor column: back to
    R_{I'S} with z up and f_S = Rᵀ (a - g); read_recording maps the ids to links."""
    truth = _transpose_parquet(tmp_path / "take.parquet")
    mapping = _toml(tmp_path / "transpose.toml", TRANSPOSE.format(frame="NED"))
    samples = read_sensors(tmp_path / "take.parquet", mapping=mapping)
    assert [s.sensor for s in samples] == ["3", "7"]
    for s, (ident, t, r, f) in zip(samples, truth, strict=True):
        assert s.report["id"] == ident and s.report["specific_force"].startswith("derived")
        np.testing.assert_allclose(s.t, t, atol=1e-9)
        np.testing.assert_allclose(s.orientation, r, atol=1e-9)
        np.testing.assert_allclose(s.specific_force, f, atol=1e-9)
        assert s.gyro is None
    rec = read_recording(
        tmp_path,
        {"3": "Pelvis", "7": "LeftLowerLeg"},
        links=["LeftLowerLeg", "Pelvis"],
        mapping=mapping,
    )
    assert rec.sensors == ("7", "3") and rec.frames == len(truth[0][1])
    np.testing.assert_allclose(rec.orientation[:, 1], truth[0][2], atol=1e-7)
    np.testing.assert_allclose(rec.specific_force[:, 0], truth[1][3], atol=1e-6)
    # gravity added back to the free acceleration is caught (the frame itself cannot be: with
    # gravity removed nothing in such a file measures which way is up)
    frame = pl.read_parquet(tmp_path / "take.parquet")
    frame.with_columns(pl.col("az") + G).write_parquet(tmp_path / "gravity.parquet")
    with pytest.raises(
        RecordingError, match=re.escape("gravity.parquet: sensor '3', columns ax, ay, az")
    ):
        read_sensors(tmp_path / "gravity.parquet", mapping=mapping)


WIDE = """
file = "wide.tsv"
delimiter = "\\t"
skip_rows = 2
rate = 50.0
[orientation]
kind = "euler"
order = "ZYX"
degrees = true
columns = ["{sensor}_yaw", "{sensor}_pitch", "{sensor}_roll"]
frame = "NWU"
[acceleration]
columns = ["{sensor}_fx", "{sensor}_fy", "{sensor}_fz"]
unit = "m/s^2"
gravity = "included"
frame = "sensor"
[sensors.left]
[sensors.right]
[sensors.right.acceleration]
columns = ["R_fx", "R_fy", "R_fz"]
"""


def test_mapping_wide_file_with_euler_angles(tmp_path):
    """One wide table (two junk lines, tab-separated, no time column: the rate makes the
    clock), per-sensor columns through {sensor} and an override, intrinsic ZYX Euler in degrees."""
    columns: dict[str, np.ndarray] = {}
    truth = {}
    for seed, name in enumerate(("left", "right")):
        _, r, _, _, f = _motion(seconds=8.0, rate=50.0, seed=seed)
        yaw, pitch, roll = Rotation.from_matrix(r).as_euler("ZYX", degrees=True).T
        columns |= {f"{name}_yaw": yaw, f"{name}_pitch": pitch, f"{name}_roll": roll}
        fx = "R_f" if name == "right" else f"{name}_f"
        columns |= {f"{fx}{a}": f[:, i] for i, a in enumerate("xyz")}
        truth[name] = (r, f)
    path = tmp_path / "wide.tsv"
    _write_csv(path, columns, delimiter="\t")
    path.write_text("exported by a logger\n\n" + path.read_text())
    mapping = _toml(tmp_path / "wide.toml", WIDE)
    samples = {s.sensor: s for s in read_sensors(tmp_path, mapping=mapping)}
    assert sorted(samples) == ["left", "right"]
    for name, (r, f) in truth.items():
        s = samples[name]
        assert s.report["clock"] == "sample index at 50 Hz"
        np.testing.assert_allclose(s.t, np.arange(400) / 50.0)
        np.testing.assert_allclose(s.orientation, r, atol=1e-7)
        np.testing.assert_allclose(s.specific_force, f, atol=1e-6)
        assert s.source == str(path)


def _heading_free_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """The largest tilt error (deg) and the spread of the heading offset (deg) between two
    orientation sequences (a filter without magnetometer knows no heading)."""
    up = np.einsum("tji,j->ti", truth, [0, 0, 1])
    up_est = np.einsum("tji,j->ti", estimate, [0, 0, 1])
    tilt = np.degrees(np.arccos(np.clip((up * up_est).sum(1), -1, 1))).max()
    h = estimate @ np.swapaxes(truth, 1, 2)
    yaw = np.unwrap(np.arctan2(h[:, 1, 0], h[:, 0, 0]))
    return float(tilt), float(np.degrees(yaw.max() - yaw.min()))


def test_imufusion_orientation_of_a_known_rotation(tmp_path):
    """No orientation columns: imufusion's, from the accelerometer and gyroscope, follows the
    known rotation after its 3 s start-up (tilt within 2 deg, a constant heading offset within
    2 deg); with a magnetometer the heading too (within 2.5 deg of magnetic north)."""
    folder = _synthetic_folder(tmp_path / "data", orientation=False)
    mapping = _toml(tmp_path / "m.toml", SYNTHETIC.format(unit="m/s^2", gyro="rad/s"))
    samples = read_sensors(folder, mapping=mapping)
    for seed, s in enumerate(samples):
        t, r, _, _, _ = _motion(seed=seed, moving=False)
        assert s.report["orientation"] == "imufusion" and not s.report["orientation_magnetometer"]
        after = t > 3.0
        tilt, heading = _heading_free_error(s.orientation[after], r[after])
        assert tilt < 2.0 and heading < 2.0, (tilt, heading)
    t, r, w, _, f = _motion(seed=0, moving=False)
    dip = math.radians(60)
    field = np.array([math.cos(dip), 0.0, -math.sin(dip)]) * 48.0  # µT, north and down (NWU)
    mag = np.einsum("tji,j->ti", r, field)
    columns = {"time": t * 1000, **_xyz("a", f), **_xyz("g", w), **_xyz("m", mag)}
    _write_csv(tmp_path / "mag.csv", columns)
    text = (
        SYNTHETIC.format(unit="m/s^2", gyro="rad/s")
        + '[magnetometer]\ncolumns = ["mx", "my", "mz"]\n'
    )
    s = read_sensors(tmp_path / "mag.csv", mapping=_toml(tmp_path / "mag.toml", text))[0]
    assert s.report["orientation_magnetometer"]
    np.testing.assert_allclose(s.magnetometer, mag)
    error = np.degrees(rotation_angle(np.swapaxes(s.orientation, 1, 2) @ r))[t > 3.0]
    assert error.max() < 2.5, error.max()


def test_refuses_gyro_in_deg_per_s_without_orientation(tmp_path):
    """Without an orientation to compare with, a gyro in deg/s declared rad/s is caught by its
    sustained magnitude (no segment turns at 35 rad/s for 0.1 s)."""
    folder = _synthetic_folder(tmp_path / "data", gyro_scale=math.degrees(1.0), orientation=False)
    mapping = _toml(tmp_path / "m.toml", SYNTHETIC.format(unit="m/s^2", gyro="rad/s"))
    with pytest.raises(RecordingError) as info:
        read_sensors(folder, mapping=mapping)
    message = str(info.value)
    for needle in (
        "pelvis.csv",
        "'pelvis'",
        "columns gx, gy, gz",
        "stays above 35 rad/s",
        "looks like deg/s",
        "set unit = 'deg/s' in [gyro]",
    ):
        assert needle in message, message
    samples = read_sensors(
        folder, mapping=_toml(tmp_path / "d.toml", SYNTHETIC.format(unit="m/s^2", gyro="deg/s"))
    )
    np.testing.assert_allclose(samples[0].gyro, _motion(seed=0, moving=False)[2], atol=1e-6)


@pytest.mark.parametrize(
    ("edit", "error", "needle"),
    [
        (lambda s: s + "colour = 'red'\n", InputError, "unknown key(s) colour"),
        (lambda s: s.replace('unit = "ms"', 'unit = "minutes"'), InputError, "'minutes'"),
        (lambda s: s.replace('order = "wxyz"\n', ""), InputError, "[orientation] needs order"),
        (lambda s: s.replace('frame = "ENU"', 'frame = "up"'), InputError, "frame = 'up'"),
        (lambda s: s.replace('"qz"]', '"q_z"]'), RecordingError, "names column(s) q_z"),
        (lambda s: s.replace("[time]", "[time]\nunits = 1"), InputError, "[time] has unknown"),
    ],
)
def test_mapping_errors_name_the_key(tmp_path, edit, error, needle):
    folder = _synthetic_folder(tmp_path / "data")
    text = edit(SYNTHETIC.format(unit="m/s^2", gyro="rad/s") + ORIENTATION_WXYZ)
    mapping = _toml(tmp_path / "bad.toml", text)
    with pytest.raises(error) as info:
        read_sensors(folder, mapping=mapping)
    assert needle in str(info.value) and str(mapping) in str(info.value), str(info.value)


def test_transposed_matrix_with_a_gyro_is_refused_for_every_sensor(tmp_path):
    """Two of the 8 MTw turn mostly about the vertical, so their transposed matrices still put
    gravity within 10 deg of up; with a gyro the transposed orientation's rotation rate gives
    them away too: every file is refused, and the right convention passes."""
    from test_imu_readers import _edited, _with_gyro

    for src in sorted(MTW.glob("*.txt")):
        _edited(src, tmp_path / "data", _with_gyro(1.0))
    gyro = '[gyro]\ncolumns = ["Gyr_X", "Gyr_Y", "Gyr_Z"]\nunit = "rad/s"\n'
    right = _toml(tmp_path / "c.toml", MTW_MAPPING.replace("{order}", "column-major") + gyro)
    samples = read_sensors(tmp_path / "data", mapping=right)
    scales = [s.report["checks"]["gyro_to_orientation_scale"] for s in samples]
    assert len(samples) == 8 and all(abs(s - 1) < 0.05 for s in scales), scales
    wrong = _toml(tmp_path / "r.toml", MTW_MAPPING.replace("{order}", "row-major") + gyro)
    messages = []
    for path in sorted((tmp_path / "data").glob("*.txt")):
        with pytest.raises(RecordingError) as info:
            read_sensors(path, mapping=wrong)
        messages.append(str(info.value))
    assert sum("disagree about gravity" in m or "point down" in m for m in messages) == 6
    assert sum("gyro's integral disagrees" in m for m in messages) == 2
