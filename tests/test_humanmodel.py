"""The generated Xsens-style human model: its tree is the fixtures' tree, it loads in pinkp and
pinocchio with the same kinematics, its masses, inertias and sensors are physical, it scales with
the body, its segments are close to the real subjects' of the same height, and the CLI and the
committed urdf/ files agree."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from decimal import Decimal

import numpy as np
import pinocchio as pin
import pytest
from conftest import PAPER_JOINTS, ROOT, URDF_48, URDF_66, PinocchioMirror, random_base_pose

from pinkp.errors import InputError
from pinkp.humanmodel import IMU_SEGMENTS, human_urdf, main
from pinkp.kinematics import KinematicModel

VARIANTS = {66: (URDF_66, 69), 48: (URDF_48[0], 51)}
FIXTURES = [URDF_66, *URDF_48]


@pytest.fixture(scope="module", params=[66, 48], ids=["66dof", "48dof"])
def variant(request) -> tuple[int, str]:
    return request.param, human_urdf(1.78, 75.0, request.param)


def _structure(text: str):
    """Links, joints (name, type, parent, child, axis) and sensors, in file order."""
    root = ET.fromstring(text)
    links = [link.get("name") for link in root.findall("link")]
    joints = []
    for j in root.findall("joint"):
        axis = j.find("axis")
        movable = j.get("type") != "fixed"
        joints.append(
            (
                j.get("name"),
                j.get("type"),
                j.find("parent").get("link"),
                j.find("child").get("link"),
                axis.get("xyz") if movable and axis is not None else None,
            )
        )
    sensors = [
        (s.get("name"), s.get("type"), s.find("parent").get("link")) for s in root.iter("sensor")
    ]
    return links, joints, sensors


def _floats(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def _segment_offsets(text: str) -> dict[str, np.ndarray]:
    """Per joint (``jRightElbow``), the origin of the first joint of its chain: the vector from
    the parent joint to it, in the parent frame."""
    out = {}
    for j in ET.fromstring(text).findall("joint"):
        if not j.find("parent").get("link").endswith(("_f1", "_f2")):
            out[j.get("name").rsplit("_rot", 1)[0]] = _floats(j.find("origin").get("xyz"))
    return out


def _link_masses(text: str) -> dict[str, str]:
    return {
        link.get("name"): link.find("inertial/mass").get("value")
        for link in ET.fromstring(text).findall("link")
    }


def _span(text: str) -> float:
    """Vertical distance from the ankle joints to jC1Head in the zero pose."""
    m = KinematicModel.from_urdf_string(text)
    T = m.forward_kinematics(["Head", "RightFoot", "LeftFoot"], np.eye(4), np.zeros(m.dofs))
    return float(T[0, 2, 3] - (T[1, 2, 3] + T[2, 2, 3]) / 2)


# ---------------------------------------------------------------------------------------------
# Structure and loading


@pytest.mark.parametrize("dofs", [66, 48])
def test_tree_is_the_fixture_tree(dofs):
    """Same links, joints (names, parents, children, axes) and sensors as the real fixtures, in
    the same order (so the default DoF order is the fixtures')."""
    ours = _structure(human_urdf(1.78, 75.0, dofs))
    for fixture in [URDF_66] if dofs == 66 else URDF_48:
        assert ours == _structure(fixture.read_text()), fixture.name


def test_loads_in_pinkp(variant):
    dofs, text = variant
    m = KinematicModel.from_urdf_string(text)
    assert m.dofs == dofs
    assert len(m.link_names) == VARIANTS[dofs][1]
    assert m.root_link == "Pelvis"
    assert m.warnings == ()
    assert len(m.sensors) == 34
    assert [s.link for s in m.sensors] == [link for link in IMU_SEGMENTS for _ in range(2)]
    for gyro, acc in zip(m.sensors[::2], m.sensors[1::2], strict=True):
        assert (gyro.name, gyro.type) == (f"{gyro.link}_gyro", "gyroscope")
        assert (acc.name, acc.type) == (f"{acc.link}_accelerometer", "accelerometer")
        np.testing.assert_array_equal(gyro.pose, acc.pose)
    paper = KinematicModel.from_urdf_string(text, PAPER_JOINTS)
    assert paper.joint_names == tuple(PAPER_JOINTS)


def test_forward_kinematics_agrees_with_pinocchio(variant):
    _, text = variant
    model = KinematicModel.from_urdf_string(text)
    mirror = PinocchioMirror(text, list(model.joint_names))
    rng = np.random.default_rng(7)
    H = random_base_pose(rng, (3,))
    s = rng.uniform(-1.5, 1.5, (3, model.dofs))
    links = list(model.link_names)
    T = model.forward_kinematics(links, H, s)
    for b in range(3):
        q, _ = mirror.configuration(H[b], s[b])
        pin.forwardKinematics(mirror.model, mirror.data, q)
        pin.updateFramePlacements(mirror.model, mirror.data)
        for i, link in enumerate(links):
            placement = mirror.data.oMf[mirror.model.getFrameId(link)].homogeneous
            np.testing.assert_allclose(T[b, i], placement, atol=1e-9, err_msg=link)


def test_zero_pose_is_the_t_pose(variant):
    """z up, x forward, arms along ±y at shoulder height, legs straight down, left = mirrored
    right."""
    _, text = variant
    m = KinematicModel.from_urdf_string(text)
    names = list(m.link_names)
    T = m.forward_kinematics(names, np.eye(4), np.zeros(m.dofs))
    p = {n: T[i, :3, 3] for i, n in enumerate(names)}
    np.testing.assert_allclose(T[:, :3, :3], np.broadcast_to(np.eye(3), (len(names), 3, 3)))
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        arm = [p[side + n] for n in ("UpperArm", "ForeArm", "Hand", "HandCOM")]
        assert all(np.allclose(a[[0, 2]], arm[0][[0, 2]]) for a in arm)
        assert all(sign * (b[1] - a[1]) > 0 for a, b in itertools.pairwise(arm))
        leg = [p[side + n] for n in ("UpperLeg", "LowerLeg", "Foot")]
        assert all(np.allclose(a[:2], leg[0][:2]) for a in leg)
        assert all(b[2] < a[2] for a, b in itertools.pairwise(leg))
        assert p[side + "Toe"][0] > p[side + "Foot"][0] == pytest.approx(0.0)
    for name in names:
        twin = name.replace("Right", "Left")
        if twin != name:
            np.testing.assert_allclose(p[twin], p[name] * [1, -1, 1], atol=1e-12)
    spine = [p[n] for n in ("Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head")]
    assert all(b[2] > a[2] and np.allclose(b[:2], 0) for a, b in itertools.pairwise(spine))


# ---------------------------------------------------------------------------------------------
# Masses and inertias


@pytest.mark.parametrize("height,mass", [(1.78, 75.0), (1.6, 52.3), (1.93, 104.75), (1.0, 20.0)])
@pytest.mark.parametrize("dofs", [66, 48])
def test_total_mass_is_the_input(height, mass, dofs):
    text = human_urdf(height, mass, dofs)
    masses = _link_masses(text)
    assert sum(Decimal(v) for v in masses.values()) == Decimal(repr(mass))
    assert sum(float(v) for v in masses.values()) == pytest.approx(mass, abs=1e-9)
    for name, value in masses.items():
        zero = name.endswith(("_f1", "_f2", "HandCOM"))
        assert (float(value) == 0) == zero, name
    model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    assert pin.computeTotalMass(model) == pytest.approx(mass, abs=1e-9)


def test_inertias_are_physical(variant):
    _, text = variant
    for link in ET.fromstring(text).findall("link"):
        inertial = link.find("inertial")
        mass = float(inertial.find("mass").get("value"))
        if mass == 0:
            continue
        attrs = inertial.find("inertia").attrib
        moments = np.array([float(attrs[k]) for k in ("ixx", "iyy", "izz")])
        assert all(float(attrs[k]) == 0 for k in ("ixy", "ixz", "iyz"))
        assert np.all(moments > 0), link.get("name")
        for i in range(3):  # strict triangle inequality of a solid body
            assert moments[i] < moments[(i + 1) % 3] + moments[(i + 2) % 3], link.get("name")
        # The COM is the middle of the solid that the visual shows.
        com = inertial.find("origin").get("xyz")
        assert link.find("visual/origin").get("xyz") == com
        box = link.find("visual/geometry/box")
        if box is not None:
            a, b, c = _floats(box.get("size"))
            expected = mass / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
            np.testing.assert_allclose(moments, expected, rtol=1e-8)


def test_pinocchio_sees_the_same_inertias(variant):
    _, text = variant
    model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    data = model.createData()
    pin.ccrba(model, data, pin.neutral(model), np.zeros(model.nv))
    assert np.all(np.linalg.eigvalsh(data.Ig.inertia) > 0)
    assert data.Ig.mass == pytest.approx(75.0, abs=1e-9)


# ---------------------------------------------------------------------------------------------
# Scaling with the body


def _geometry(text: str) -> dict[str, np.ndarray]:
    """Every length in the file: joint origins, COM origins, sensor origins, solid sizes."""
    root = ET.fromstring(text)
    out = {}
    for j in root.findall("joint"):
        out["joint " + j.get("name")] = _floats(j.find("origin").get("xyz"))
    for s in root.iter("sensor"):
        out["sensor " + s.get("name")] = _floats(s.find("origin").get("xyz"))
    for link in root.findall("link"):
        name = link.get("name")
        out["com " + name] = _floats(link.find("inertial/origin").get("xyz"))
        geometry = link.find("visual/geometry")
        if geometry is not None:
            shape = geometry[0]
            values = [_floats(v) for _, v in sorted(shape.attrib.items())]
            out["solid " + name] = np.concatenate(values)  # box size, or cylinder length, radius
    return out


def test_lengths_scale_linearly_with_height():
    small, tall = human_urdf(1.6, 70.0), human_urdf(1.9, 70.0)
    a, b = _segment_offsets(small), _segment_offsets(tall)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_allclose(b[name], a[name] * 1.9 / 1.6, atol=2e-9, err_msg=name)
    ga, gb = _geometry(small), _geometry(tall)
    for name in ga:
        if name.startswith(("joint", "com")):  # along the bones: independent of the mass
            np.testing.assert_allclose(gb[name], ga[name] * 1.9 / 1.6, atol=2e-9, err_msg=name)
    assert _span(tall) / _span(small) == pytest.approx(1.9 / 1.6, rel=1e-9)


def test_geometrically_similar_bodies_scale_everything():
    """At mass ∝ height³ the whole model, girths and sensor mountings included, is scaled."""
    k = 1.9 / 1.6
    small, tall = human_urdf(1.6, 60.0), human_urdf(1.9, 60.0 * k**3)
    ga, gb = _geometry(small), _geometry(tall)
    assert ga.keys() == gb.keys()
    for name in ga:
        np.testing.assert_allclose(gb[name], ga[name] * k, atol=5e-9, err_msg=name)
    ra = ET.fromstring(small).iter("sensor")
    rb = ET.fromstring(tall).iter("sensor")
    for sa, sb in zip(ra, rb, strict=True):
        assert sa.find("origin").get("rpy") == sb.find("origin").get("rpy")


def test_a_heavier_body_is_thicker_not_longer():
    light, heavy = human_urdf(1.75, 55.0), human_urdf(1.75, 95.0)
    assert _segment_offsets(light).keys() == _segment_offsets(heavy).keys()
    for name, value in _segment_offsets(light).items():
        np.testing.assert_array_equal(_segment_offsets(heavy)[name], value)
    gl, gh = _geometry(light), _geometry(heavy)
    for name in ("solid RightUpperLeg", "solid RightForeArm"):  # (length, radius)
        assert gh[name][0] == gl[name][0] and gh[name][1] > gl[name][1]
    assert gh["solid T8"][0] > gl["solid T8"][0]  # deeper chest


# ---------------------------------------------------------------------------------------------
# Against the real subjects


SEGMENTS = {
    "upper arm": "jRightElbow",
    "forearm": "jRightWrist",
    "thigh": "jRightKnee",
    "shank": "jRightAnkle",
    "foot (ankle to ball)": "jRightBallFoot",
    "shoulder girdle": "jRightShoulder",
    "sternoclavicular on T8": "jRightC7Shoulder",
    "hip joint from pelvis": "jRightHip",
    "pelvis (hips to L5S1)": "jL5S1",
    "L5": "jL4L3",
    "L3": "jL1T12",
    "T12": "jT9T8",
    "T8": "jT1C7",
    "neck": "jC1Head",
}


@pytest.mark.parametrize("fixture", FIXTURES, ids=[f.stem for f in FIXTURES])
def test_segments_are_within_15_percent_of_a_real_subject(fixture):
    """Each fixture subject's height is estimated from its own geometry: its vertical
    ankle-to-jC1Head span in the zero pose divided by our model's span per metre of height.
    Our model at that height (and the subject's mass) has every segment, left and right,
    within 15 % of the subject's."""
    text = fixture.read_text()
    per_metre = _span(human_urdf(1.0, 25.0))
    height = _span(text) / per_metre
    mass = sum(float(v) for v in _link_masses(text).values())
    assert 1.6 < height < 1.95  # adult subjects
    ours, theirs = _segment_offsets(human_urdf(height, mass)), _segment_offsets(text)
    for label, joint in SEGMENTS.items():
        for name in (joint, joint.replace("Right", "Left")):
            ratio = np.linalg.norm(ours[name]) / np.linalg.norm(theirs[name])
            assert abs(ratio - 1) <= 0.15, f"{label} ({name}): ours / {fixture.stem} = {ratio:.3f}"


# ---------------------------------------------------------------------------------------------
# Sensors

OUTWARD = {  # expected outward skin normal (the sensor z axis) in the link frame, right side
    "Pelvis": (-1, 0, 0),  # sacrum, at the back
    "T8": (1, 0, 0),  # sternum
    "Head": (-1, 0, 0),
    "Shoulder": (-1, 0, 0),  # scapula
    "UpperArm": (0, 0, 1),  # lateral side (T-pose, palms down)
    "ForeArm": (0, 0, 1),  # dorsal side
    "Hand": (0, 0, 1),
    "UpperLeg": (0, -1, 0),  # lateral side
    "LowerLeg": (math.sqrt(0.5), math.sqrt(0.5), 0),  # antero-medial face of the tibia
}


def test_sensors_sit_on_the_skin_with_z_along_the_normal(variant):
    _, text = variant
    m = KinematicModel.from_urdf_string(text)
    links = {link.get("name"): link for link in ET.fromstring(text).findall("link")}
    for sensor in m.sensors[::2]:
        side = -1.0 if sensor.link.startswith("Left") else 1.0
        segment = sensor.link.removeprefix("Right").removeprefix("Left")
        R, p = sensor.pose[:3, :3], sensor.pose[:3, 3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        visual = links[sensor.link].find("visual")
        centre = _floats(visual.find("origin").get("xyz"))
        shape = visual.find("geometry")[0]
        if segment == "Foot":  # on the instep: between ankle and ball, facing up and forward
            toe = _segment_offsets(text)["j" + sensor.link.replace("Foot", "BallFoot")]
            assert 0 < p[0] < toe[0] and toe[2] < p[2] < 0
            assert R[2, 2] > 0.9 and R[0, 2] > 0
            continue
        normal = np.array(OUTWARD[segment]) * [1, side, 1]
        np.testing.assert_allclose(R[:, 2], normal, atol=1e-8, err_msg=sensor.name)
        if shape.tag == "box":  # on the face the normal points through
            half = _floats(shape.get("size")) / 2
            assert (p - centre) @ normal == pytest.approx(half @ np.abs(normal)), sensor.name
            assert np.all(np.abs(p - centre) <= half + 1e-9), sensor.name
        else:  # on the cylinder's surface
            axis = np.abs(np.round(R[:, 0]))  # x runs along the limb
            radial = (p - centre) - ((p - centre) @ axis) * axis
            assert np.linalg.norm(radial) == pytest.approx(float(shape.get("radius")))
            assert abs((p - centre) @ axis) <= float(shape.get("length")) / 2
        assert abs(R[:, 0] @ normal) < 1e-9  # x along the segment, in the skin plane


def test_sensor_mountings_have_the_fixtures_magnitudes():
    """Each IMU is within a few centimetres of where Xsens put it on subject 01."""
    ours = KinematicModel.from_urdf_string(human_urdf(1.72, 62.2)).sensors
    theirs = KinematicModel.from_urdf(URDF_66).sensors
    for a, b in zip(ours, theirs, strict=True):
        assert a.name == b.name
        assert np.linalg.norm(a.pose[:3, 3] - b.pose[:3, 3]) < 0.09, a.name


# ---------------------------------------------------------------------------------------------
# Input checks and the command line


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"height": 0.0}, "height"),
        ({"height": -1.7}, "height"),
        ({"height": 0.9}, "height"),
        ({"height": 2.5}, "height"),
        ({"height": math.nan}, "height"),
        ({"height": math.inf}, "height"),
        ({"height": "1.8"}, "height"),
        ({"mass": 0.0}, "mass"),
        ({"mass": 15.0}, "mass"),
        ({"mass": 300.0}, "mass"),
        ({"mass": math.nan}, "mass"),
        ({"height": 1.0, "mass": 240.0}, "body mass index"),
        ({"height": 2.3, "mass": 21.0}, "body mass index"),
        ({"dofs": 50}, "dofs"),
        ({"dofs": True}, "dofs"),
        ({"name": ""}, "name"),
    ],
)
def test_bad_input_raises_input_error(kwargs, match):
    args = {"height": 1.78, "mass": 75.0, "dofs": 66} | kwargs
    with pytest.raises(InputError, match=match):
        human_urdf(**args)


def test_numpy_scalars_and_odd_names_are_fine():
    text = human_urdf(np.float32(1.7), np.int64(68), np.int64(48), name='Sam "Q" & <co>')
    model = KinematicModel.from_urdf_string(text)
    assert model.name == 'Sam "Q" & <co>' and model.dofs == 48


@pytest.mark.parametrize("dofs", [66, 48])
def test_committed_models_are_what_the_cli_generates(dofs, tmp_path, monkeypatch):
    relative = f"urdf/human_{dofs}dof.urdf"
    committed = (ROOT / relative).read_text()
    monkeypatch.chdir(tmp_path)
    argv = ["--height", "1.78", "--mass", "75", "--dofs", str(dofs), "-o", relative]
    assert main(argv) == 0
    assert (tmp_path / relative).read_text() == committed
    short = ["-H", "1.78", "-M", "75", "-d", str(dofs), "-o", "short.urdf"]
    assert main(short) == 0
    assert (tmp_path / "short.urdf").read_text() == committed.replace(relative, "short.urdf")
    # The header names the exact command that regenerates the file (in short options: an XML
    # comment cannot hold "--").
    command = f"python -m pinkp.humanmodel -H 1.78 -M 75 -d {dofs} -o {relative}"
    assert committed.splitlines()[0].startswith(f"<!-- Generated by pinkp.humanmodel: {command} ")


def test_cli_writes_to_stdout_by_default(capsys):
    assert main(["--height", "1.7", "--mass", "65", "--dofs", "48"]) == 0
    out = capsys.readouterr().out
    assert out == human_urdf(1.7, 65.0, 48)


@pytest.mark.parametrize(
    "args",
    [
        ["--height", "0", "--mass", "75"],
        ["--height", "1.8", "--mass", "-3"],
        ["-H", "9", "-M", "75"],
    ],
)
def test_cli_rejects_bad_input_with_exit_code_2(args):
    run = subprocess.run(
        [sys.executable, "-m", "pinkp.humanmodel", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert run.stdout == ""
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), run.stderr


def test_cli_rejects_an_unknown_variant(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--height", "1.8", "--mass", "80", "--dofs", "50"])
    assert exit_info.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
