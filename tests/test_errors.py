"""Every broken or hostile input raises its documented pinkp exception with a useful message."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from conftest import PAPER_JOINTS, URDF_66

import pinkp
from pinkp.kinematics import KinematicModel, link_poses

LINK = '<link name="{0}"/>'
JOINT = (
    '<joint name="{0}" type="{1}"><parent link="{2}"/><child link="{3}"/>'
    '<origin xyz="{4}" rpy="0 0 0"/><axis xyz="{5}"/>'
    '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
)


def robot(*parts: str) -> str:
    return '<robot name="r">' + "".join(parts) + "</robot>"


def chain(kind="revolute", axis="0 0 1", xyz="0 0 0.1") -> str:
    return robot(LINK.format("a"), LINK.format("b"), JOINT.format("j", kind, "a", "b", xyz, axis))


BOMB = (
    '<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol">'
    + "".join(f'<!ENTITY lol{i} "{("&lol" + str(i - 1) + ";") * 10}">' for i in range(1, 10))
    + ']><robot name="&lol9;"><link name="a"/></robot>'
).replace("&lol0;", "&lol;")

BAD_URDFS = {
    "malformed xml": ("<robot><link name='a'></robot>", "line 1"),
    "entity bomb": (BOMB, "DTD"),
    "not a robot": ("<model/>", "<robot>"),
    "no links": (robot(), "no <link>"),
    "two roots": (robot(LINK.format("a"), LINK.format("b")), "several root links: a, b"),
    "no root": (
        robot(
            LINK.format("a"),
            LINK.format("b"),
            JOINT.format("j1", "fixed", "a", "b", "0 0 0", "0 0 0"),
            JOINT.format("j2", "fixed", "b", "a", "0 0 0", "0 0 0"),
        ),
        "no root link",
    ),
    "cycle": (
        robot(
            LINK.format("r"),
            LINK.format("a"),
            LINK.format("b"),
            LINK.format("c"),
            JOINT.format("j0", "fixed", "r", "a", "0 0 0", "0 0 0"),
            JOINT.format("j1", "fixed", "b", "c", "0 0 0", "0 0 0"),
            JOINT.format("j2", "fixed", "c", "b", "0 0 0", "0 0 0"),
        ),
        "cycle through link 'b'",
    ),
    "unknown child": (
        robot(LINK.format("a"), JOINT.format("j", "fixed", "a", "ghost", "0 0 0", "0 0 0")),
        "joint 'j' names unknown child link 'ghost'",
    ),
    "two parents": (
        robot(
            LINK.format("a"),
            LINK.format("b"),
            LINK.format("c"),
            JOINT.format("j1", "fixed", "a", "c", "0 0 0", "0 0 0"),
            JOINT.format("j2", "fixed", "b", "c", "0 0 0", "0 0 0"),
        ),
        "link 'c' is the child of two joints",
    ),
    "floating": (chain("floating"), "joint 'j' has unsupported type 'floating'"),
    "planar": (chain("planar"), "joint 'j' has unsupported type 'planar'"),
    "zero axis": (chain(axis="0 0 0"), "joint 'j' has a zero or non-finite axis"),
    "nan axis": (chain(axis="nan 0 1"), "joint 'j' has a zero or non-finite axis"),
    "inf origin": (chain(xyz="inf 0 0"), "joint 'j' has a non-finite origin"),
    "duplicate link": (robot(LINK.format("a"), LINK.format("a")), "duplicate link name 'a'"),
    "duplicate joint": (
        robot(
            LINK.format("a"),
            LINK.format("b"),
            LINK.format("c"),
            JOINT.format("j", "fixed", "a", "b", "0 0 0", "0 0 0"),
            JOINT.format("j", "fixed", "a", "c", "0 0 0", "0 0 0"),
        ),
        "duplicate joint name 'j'",
    ),
    "deep nesting": ("<robot>" + "<x>" * 5000 + "</x>" * 5000 + "</robot>", "nested deeper"),
    "sensor on unknown link": (
        robot(LINK.format("a"), '<sensor name="s" type="gyroscope"><parent link="x"/></sensor>'),
        "sensor 's' names unknown parent link 'x'",
    ),
}


@pytest.mark.parametrize("case", list(BAD_URDFS), ids=list(BAD_URDFS))
def test_bad_urdf_raises_urdf_error(case):
    text, fragment = BAD_URDFS[case]
    t0 = time.perf_counter()
    with pytest.raises(pinkp.UrdfError) as info:
        KinematicModel.from_urdf_string(text)
    assert time.perf_counter() - t0 < 1.0
    assert isinstance(info.value, ValueError) and isinstance(info.value, pinkp.PinkpError)
    assert fragment in str(info.value)


def test_error_positions_point_at_the_element():
    text = robot(LINK.format("a"), "\n\n", JOINT.format("j", "planar", "a", "a", "0 0 0", "1 0 0"))
    with pytest.raises(pinkp.UrdfError, match="line 3"):
        KinematicModel.from_urdf_string(text)


def test_random_bytes_never_crash():
    rng = np.random.default_rng(0)
    for _ in range(200):
        blob = rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8).tobytes()
        with pytest.raises(pinkp.UrdfError):
            KinematicModel.from_urdf_string(blob.decode("latin-1"))


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(pinkp.UrdfFileNotFoundError) as info:
        KinematicModel.from_urdf(tmp_path / "nope.urdf")
    assert isinstance(info.value, FileNotFoundError) and "nope.urdf" in str(info.value)
    binary = tmp_path / "binary.urdf"
    binary.write_bytes(b"\xff\xfe\x00<robot>")
    with pytest.raises(pinkp.UrdfError, match="not UTF-8"):
        KinematicModel.from_urdf(binary)
    with pytest.raises(pinkp.UrdfReadError):
        KinematicModel.from_urdf(tmp_path)  # a directory


def test_bad_joint_selections():
    with pytest.raises(pinkp.UnknownNameError, match="unknown joint 'jNope'") as info:
        KinematicModel.from_urdf(URDF_66, ["jNope"])
    assert isinstance(info.value, KeyError)
    with pytest.raises(pinkp.UrdfError, match="'jRightHandCOM' is fixed"):
        KinematicModel.from_urdf(URDF_66, ["jRightHandCOM"])
    with pytest.raises(pinkp.UrdfError, match="appears twice"):
        KinematicModel.from_urdf(URDF_66, ["jL5S1_rotx", "jL5S1_rotx"])
    with pytest.raises(pinkp.InputError):
        KinematicModel.from_urdf(URDF_66, [3])


@pytest.fixture(scope="module")
def model():
    return KinematicModel.from_urdf(URDF_66, PAPER_JOINTS)


def test_bad_queries(model):
    H, s = np.eye(4), np.zeros(model.dofs)
    with pytest.raises(pinkp.UnknownNameError, match="'Tail'"):
        model.forward_kinematics(["Tail"], H, s)
    with pytest.raises(pinkp.InputError, match=r"s must have shape \(\.\.\., 31\)"):
        model.forward_kinematics(["Head"], H, np.zeros(30))
    with pytest.raises(pinkp.InputError, match=r"base_pose must have shape \(\.\.\., 4, 4\)"):
        model.forward_kinematics(["Head"], np.eye(3), s)
    with pytest.raises(pinkp.InputError, match="do not broadcast"):
        model.forward_kinematics(["Head"], np.tile(H, (2, 1, 1)), np.zeros((3, model.dofs)))
    with pytest.raises(pinkp.InputError, match="non-finite"):
        model.forward_kinematics(["Head"], H, np.full(model.dofs, np.nan))
    with pytest.raises(pinkp.InputError, match="not a rigid transform"):
        model.forward_kinematics(["Head"], 2 * H, s)
    with pytest.raises(pinkp.InputError, match="real numeric"):
        model.forward_kinematics(["Head"], H, np.array(["a"] * model.dofs))
    with pytest.raises(pinkp.InputError, match="base_twist"):
        model.link_twist(["Head"], H, np.zeros(5), s, s)


def test_bad_torch_inputs(model):
    with pytest.raises(pinkp.InputError, match=r"torch\.Tensor"):
        link_poses(model, ["Head"], np.eye(4), torch.zeros(model.dofs))
    with pytest.raises(pinkp.UnknownNameError):
        link_poses(model, ["Tail"], torch.eye(4), torch.zeros(model.dofs))
    with pytest.raises(pinkp.InputError, match=r"\(\.\.\., 31\)"):
        link_poses(model, ["Head"], torch.eye(4), torch.zeros(3))
