"""Xsens-style human URDF generator, scaled from body height and mass.

``human_urdf(height, mass, dofs)`` returns the URDF text of a 23-segment Xsens-style human
(docs/design.md §3, §6): the segments Pelvis, L5, L3, T12, T8, Neck, Head and, per side, Shoulder,
UpperArm, ForeArm, Hand, UpperLeg, LowerLeg, Foot, Toe, plus the zero-mass frames RightHandCOM and
LeftHandCOM. Each spherical joint ``jX`` is the chain ``jX_rotx -> jX_roty -> jX_rotz`` through
zero-mass links ``<Child>_f1``, ``<Child>_f2``; the 48-DoF variant keeps only the axes the
Xsens-style 48-DoF models keep (and only the ``_f`` links its chains need). The zero pose is the
T-pose of those models: z up, x forward, arms along ±y (palms down), legs along -z, Pelvis the
root with its origin midway between the hip joint centres. The 17 Xsens IMUs are iDynTree
``<sensor>`` tags (a gyroscope and an accelerometer per IMU) at top level.

Command line::

    python -m pinkp.humanmodel --height 1.78 --mass 75 --dofs 66 -o urdf/human_66dof.urdf

Sources and how they are adapted to the Xsens segment definitions
-----------------------------------------------------------------
Lengths: Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed., Wiley 2009,
Figure 4.1 (segment lengths as fractions of body height H, after Drillis & Contini 1966):
ankle height 0.039 H, knee 0.285 H, hip 0.530 H, shoulder (acromion) 0.818 H, chin 0.870 H;
upper arm 0.186 H, forearm 0.146 H, hand 0.108 H, foot length 0.152 H, foot breadth 0.055 H,
shoulder breadth 0.259 H, hip breadth 0.191 H. Adapted to the Xsens joints as follows:

- jRightAnkle, jRightKnee, jRightHip at the ankle, knee and hip heights (thigh 0.245 H, shank
  0.246 H); jT1C7 at shoulder height and jC1Head at chin height, so the Neck is Winter's neck
  (0.052 H) and the Head runs from the chin level to the vertex (0.130 H).
- Hip joint centres half the hip breadth apart (the greater trochanters, which set the hip
  breadth, lie one femoral-neck offset plus soft tissue lateral of each joint centre).
- The glenohumeral centre (jRightShoulder) 0.030 H below and 0.032 H medial of the acromion
  surface (humeral-head radius plus acromion, deltoid and skin): upper arm = 0.186 H - 0.030 H
  = 0.156 H (de Leva's joint-centre upper arm is 0.162 H); jRightC7Shoulder (the
  sternoclavicular joint) 0.015 H lateral of the midline at the glenohumeral height, as the
  Xsens model has it.
- Winter's trunk (hip to shoulder height, 0.288 H) is split over Pelvis, L5, L3, T12, T8 in the
  proportions of the Xsens 23-segment model (0.215, 0.192, 0.174, 0.174, 0.245), the
  proportions found in the Xsens-scaled subject models of the paper's repository.
- Foot: the ankle joint above a point 0.20 of the foot length in front of the heel, the ball
  (metatarsophalangeal) joint 0.72 of the foot length from the heel (the ball line of footwear
  lasts) and at a quarter of the ankle height above the sole.

Masses: de Leva, "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters",
J. Biomech. 29(9):1223-1230, 1996, Table 4 (males), in % of body mass: head and neck 6.94,
trunk 43.46 (upper 15.96 C7-xiphion, middle 16.33 xiphion-omphalion, lower 11.17
omphalion-hip centres), upper arm 2.71, forearm 1.62, hand 0.61, thigh 14.16, shank 4.33,
foot 1.37 (they sum to 100). Adapted as follows:

- Head and neck split 3:1 between Head and Neck (as in the Xsens-style templates).
- Each shoulder girdle (clavicle, scapula and the muscles over them) takes a fifth of the upper
  trunk; the rest of the trunk mass is spread along the hip-to-C7 line with de Leva's three
  piecewise-uniform mass-per-length densities (each part's length rescaled to our trunk), and
  every Xsens trunk segment gets the integral over its own span.
- The foot mass is split between Foot and Toe in proportion to their box volumes.
- The masses are rounded to 1e-9 kg and Pelvis takes the remainder, so that the masses written
  in the file sum exactly (in decimal) to the given mass. The ``_f`` links and the COM frames
  have zero mass.

Solids: each segment is a solid box (trunk, shoulder girdles, head, hands, feet, toes) or a solid
cylinder (neck, upper arms, forearms, thighs, shanks) whose length is the segment length and
whose cross-section makes its volume equal to mass / density, with the segment densities of
Winter, Table 4.1 (Dempster): trunk 1030, head and neck 1110, upper arm 1070, forearm 1130, hand
1160, thigh 1050, leg 1090, foot 1100 kg/m^3. Box breadths where a table gives one: trunk 0.191 H
(hip breadth), foot 0.055 H; hand breadth 0.05 H (assumed). The COM is at the middle of the solid,
the inertia is the solid's, and the same solid is the ``<visual>`` and ``<collision>`` geometry.
A heavier body of the same height is therefore thicker, with its sensors further from the bones.

Sensors: on the skin of those solids, where Xsens MVN straps them: pelvis on the sacrum (back),
T8 on the sternum, head on the back of the head, shoulders on the scapulae, upper arms on the
lateral side, forearms on the dorsal side near the wrist, hands on the back of the hand, thighs
laterally, shanks on the flat antero-medial face of the tibia at mid-segment, feet on the instep.
Each sensor frame has its z axis along the outward skin normal and its x axis along the segment
(distally; down for the trunk and head, forward along the instep for the feet).

Joint limits: the ranges of motion of the Xsens-style 48-DoF models (in degrees, mirrored for the
left side); the axes only the 66-DoF model has get small ranges in the same spirit.
"""

from __future__ import annotations

import argparse
import math
import numbers
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from xml.sax.saxutils import quoteattr

from pinkp.errors import InputError

__all__ = [
    "BMI_RANGE",
    "DEFAULT_NAME",
    "DOF_VARIANTS",
    "HEIGHT_RANGE",
    "IMU_SEGMENTS",
    "MASS_RANGE",
    "BodyDimensions",
    "human_urdf",
    "main",
]

DEFAULT_NAME = "XsensStyleHuman"
#: Accepted body heights (m) and masses (kg), and the body mass index (kg/m²) that a height and
#: mass together must give.
HEIGHT_RANGE = (1.0, 2.3)
MASS_RANGE = (20.0, 250.0)
BMI_RANGE = (8.0, 100.0)
DOF_VARIANTS = (66, 48)

#: The links that carry an Xsens IMU, in the order of the sensor tags.
IMU_SEGMENTS: tuple[str, ...] = (
    "Pelvis", "T8", "Head",
    "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand",
    "RightUpperLeg", "RightLowerLeg", "RightFoot",
    "LeftUpperLeg", "LeftLowerLeg", "LeftFoot",
)  # fmt: skip

Vec3 = tuple[float, float, float]

#: Segments that exist once per side (named ``Right<X>`` and ``Left<X>``).
_SIDED = ("Shoulder", "UpperArm", "ForeArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toe")

# ----------------------------------------------------------------------------------------------
# Anthropometric tables (see the module docstring for the sources).

# Winter 2009, Figure 4.1: heights above the floor and lengths, as fractions of body height.
_ANKLE, _KNEE, _HIP, _SHOULDER, _CHIN, _VERTEX = 0.039, 0.285, 0.530, 0.818, 0.870, 1.0
_UPPER_ARM, _FOREARM, _HAND = 0.186, 0.146, 0.108
_FOOT_LENGTH, _FOOT_BREADTH = 0.152, 0.055
_SHOULDER_BREADTH, _HIP_BREADTH = 0.259, 0.191
# Adaptations to the Xsens joint centres (fractions of body height or of the foot length).
_GH_BELOW_ACROMION, _GH_MEDIAL, _SC_LATERAL = 0.030, 0.032, 0.015
_HAND_BREADTH = 0.05
_HEEL, _BALL, _BALL_HEIGHT = 0.20, 0.72, 0.25  # of foot length, foot length, ankle height
# Xsens trunk proportions of the hip-to-C7 length: Pelvis, L5, L3, T12, T8.
_TRUNK_SPLIT = (("Pelvis", 0.215), ("L5", 0.192), ("L3", 0.174), ("T12", 0.174), ("T8", 0.245))

# de Leva 1996, Table 4 (males): segment mass in % of body mass, and the lengths (mm) of the
# three trunk parts, bottom to top (omphalion-hip centres, xiphion-omphalion, C7-xiphion).
_MASS_PERCENT = {
    "head_neck": 6.94,
    "upper_arm": 2.71,
    "forearm": 1.62,
    "hand": 0.61,
    "thigh": 14.16,
    "shank": 4.33,
    "foot": 1.37,
}
_TRUNK_PARTS = ((145.7, 11.17), (215.5, 16.33), (170.7, 15.96))  # (length mm, mass %)
_SHOULDER_GIRDLE = 0.2  # of the upper trunk, per side
_NECK_SHARE = 0.25  # of head and neck

# Winter 2009, Table 4.1 (Dempster): segment densities, kg/m³.
_DENSITY = {
    "trunk": 1030.0,
    "head_neck": 1110.0,
    "upper_arm": 1070.0,
    "forearm": 1130.0,
    "hand": 1160.0,
    "thigh": 1050.0,
    "shank": 1090.0,
    "foot": 1100.0,
}

# ----------------------------------------------------------------------------------------------
# Joints: (joint, parent, child, kept axes in the 48-DoF model). The 66-DoF model keeps all three.
# Right-side names stand for both sides; the order is the fixtures' (the default DoF order).

_AXES_48 = {
    "jL5S1": "xy", "jL4L3": "xy", "jL1T12": "xy", "jT9T8": "xyz", "jT1C7": "xyz",
    "jC1Head": "xy", "jC7Shoulder": "x", "jShoulder": "xyz", "jElbow": "yz", "jWrist": "xz",
    "jHip": "xyz", "jKnee": "yz", "jAnkle": "xyz", "jBallFoot": "y",
}  # fmt: skip

# Ranges of motion in degrees, (lower, upper) per axis, for the right side and the spine.
_ROM = {
    "jL5S1": {"x": (-35, 35), "y": (-30, 75), "z": (-15, 15)},
    "jL4L3": {"x": (-35, 35), "y": (-30, 75), "z": (-15, 15)},
    "jL1T12": {"x": (-35, 35), "y": (-30, 75), "z": (-15, 15)},
    "jT9T8": {"x": (-20, 20), "y": (-15, 40), "z": (-35, 35)},
    "jT1C7": {"x": (-35, 35), "y": (-55, 90), "z": (-70, 70)},
    "jC1Head": {"x": (-35, 35), "y": (-25, 10), "z": (-45, 45)},
    "jC7Shoulder": {"x": (-45, 5), "y": (-15, 15), "z": (-20, 20)},
    "jShoulder": {"x": (-135, 90), "y": (-90, 90), "z": (-45, 180)},
    "jElbow": {"x": (-10, 10), "y": (-90, 85), "z": (0, 145)},
    "jWrist": {"x": (-50, 60), "y": (-15, 15), "z": (-30, 20)},
    "jHip": {"x": (-45, 30), "y": (-120, 15), "z": (-45, 45)},
    "jKnee": {"x": (-10, 10), "y": (0, 135), "z": (-40, 30)},
    "jAnkle": {"x": (-35, 45), "y": (-30, 50), "z": (-25, 50)},
    "jBallFoot": {"x": (-10, 10), "y": (-10, 90), "z": (-10, 10)},
}
_EFFORT, _VELOCITY, _DAMPING = 300.0, 20.0, 0.1  # placeholders: pinkp does no dynamics control


@dataclass(frozen=True)
class BodyDimensions:
    """The lengths (metres) of a body of a given height, as used by :func:`human_urdf`.

    Build it with :meth:`from_height`; every field is proportional to ``height``.
    """

    height: float
    ankle_height: float
    """Floor to ankle joint centre."""
    shank: float
    """Knee to ankle joint centre."""
    thigh: float
    """Hip to knee joint centre."""
    hip_lateral: float
    """Midline to each hip joint centre."""
    trunk: float
    """Hip joint centres to jT1C7."""
    pelvis: float
    l5: float
    l3: float
    t12: float
    t8: float
    neck: float
    """jT1C7 to jC1Head."""
    head: float
    """jC1Head to the vertex."""
    trunk_breadth: float
    sc_lateral: float
    """Midline to jRightC7Shoulder."""
    gh_above_t9t8: float
    """jT9T8 to the height of jRightC7Shoulder and jRightShoulder."""
    shoulder: float
    """jRightC7Shoulder to jRightShoulder."""
    upper_arm: float
    forearm: float
    hand: float
    hand_breadth: float
    foot_length: float
    foot_breadth: float
    heel: float
    """Ankle joint to the back of the heel, horizontally."""
    ball: float
    """Ankle joint to the ball joint, horizontally."""
    ball_height: float
    """Floor to the ball joint centre."""

    @classmethod
    def from_height(cls, height: float) -> BodyDimensions:
        """Scales the tables to ``height`` (metres)."""
        h = float(height)
        trunk = (_SHOULDER - _HIP) * h
        split = {name: share * trunk for name, share in _TRUNK_SPLIT}
        t9t8 = split["Pelvis"] + split["L5"] + split["L3"] + split["T12"]
        gh_lateral = (_SHOULDER_BREADTH / 2 - _GH_MEDIAL) * h
        foot = _FOOT_LENGTH * h
        return cls(
            height=h,
            ankle_height=_ANKLE * h,
            shank=(_KNEE - _ANKLE) * h,
            thigh=(_HIP - _KNEE) * h,
            hip_lateral=_HIP_BREADTH / 4 * h,
            trunk=trunk,
            pelvis=split["Pelvis"],
            l5=split["L5"],
            l3=split["L3"],
            t12=split["T12"],
            t8=split["T8"],
            neck=(_CHIN - _SHOULDER) * h,
            head=(_VERTEX - _CHIN) * h,
            trunk_breadth=_HIP_BREADTH * h,
            sc_lateral=_SC_LATERAL * h,
            gh_above_t9t8=trunk - _GH_BELOW_ACROMION * h - t9t8,
            shoulder=gh_lateral - _SC_LATERAL * h,
            upper_arm=(_UPPER_ARM - _GH_BELOW_ACROMION) * h,
            forearm=_FOREARM * h,
            hand=_HAND * h,
            hand_breadth=_HAND_BREADTH * h,
            foot_length=foot,
            foot_breadth=_FOOT_BREADTH * h,
            heel=_HEEL * foot,
            ball=(_BALL - _HEEL) * foot,
            ball_height=_BALL_HEIGHT * _ANKLE * h,
        )


# ----------------------------------------------------------------------------------------------
# The model, side-independent parts first.


@dataclass(frozen=True)
class _Segment:
    """A massive link: its parent joint, mass and solid, in its own frame (right side)."""

    name: str
    joint: str | None  # side-free base joint name ("jShoulder"), None for the root
    parent: str | None
    origin: Vec3  # joint origin in the parent frame
    mass: Decimal
    shape: str  # "box" or "cylinder"
    size: Vec3  # box edges along x, y, z; cylinder (radius, length, 0)
    axis: int  # cylinder axis (0, 1, 2)
    com: Vec3


@dataclass(frozen=True)
class _Imu:
    """Where an IMU is strapped, in its link's frame (right side)."""

    link: str
    position: Vec3
    normal: Vec3  # outward skin normal -> sensor z
    along: Vec3  # along the segment -> sensor x


def _trunk_masses(total: float) -> dict[str, float]:
    """de Leva's trunk (less the shoulder girdles) integrated over the Xsens trunk segments."""
    lengths = [length for length, _ in _TRUNK_PARTS]
    masses = [pct / 100 * total for _, pct in _TRUNK_PARTS]
    girdles = 2 * _SHOULDER_GIRDLE * masses[2]
    masses[2] -= girdles
    scale = 1.0 / sum(lengths)
    bounds = [0.0]
    for length in lengths:
        bounds.append(bounds[-1] + length * scale)
    densities = [m / (hi - lo) for m, lo, hi in zip(masses, bounds, bounds[1:], strict=False)]
    out, start = {}, 0.0
    for name, share in _TRUNK_SPLIT:
        end = start + share
        out[name] = sum(
            rho * max(0.0, min(end, hi) - max(start, lo))
            for rho, lo, hi in zip(densities, bounds, bounds[1:], strict=False)
        )
        start = end
    out["Shoulder"] = girdles / 2
    return out


def _segment_masses(mass: float, d: BodyDimensions) -> dict[str, float]:
    """Masses (kg) of the right-side and central segments, before rounding."""
    pct = {k: v / 100 * mass for k, v in _MASS_PERCENT.items()}
    foot_volume = (d.heel + d.ball) * d.foot_breadth * d.ankle_height
    toe_volume = (d.foot_length - d.heel - d.ball) * d.foot_breadth * 2 * d.ball_height
    toe_share = toe_volume / (foot_volume + toe_volume)
    out = _trunk_masses(mass)
    out.update(
        Neck=_NECK_SHARE * pct["head_neck"],
        Head=(1 - _NECK_SHARE) * pct["head_neck"],
        UpperArm=pct["upper_arm"],
        ForeArm=pct["forearm"],
        Hand=pct["hand"],
        UpperLeg=pct["thigh"],
        LowerLeg=pct["shank"],
        Foot=(1 - toe_share) * pct["foot"],
        Toe=toe_share * pct["foot"],
    )
    return out


def _rounded_masses(mass: float, d: BodyDimensions) -> dict[str, Decimal]:
    """Masses per link name (both sides), rounded to 1e-9 kg, Pelvis taking the remainder so
    that the decimal sum is exactly ``mass``."""
    raw = _segment_masses(mass, d)
    quantum = Decimal("1e-9")
    out: dict[str, Decimal] = {}
    for name, value in raw.items():
        q = Decimal(repr(value)).quantize(quantum)
        if name in _SIDED:
            out["Right" + name] = out["Left" + name] = q
        else:
            out[name] = q
    out["Pelvis"] = Decimal(repr(float(mass))) - sum(
        (v for k, v in out.items() if k != "Pelvis"), Decimal(0)
    )
    return out


def _box(length_axis: int, length: float, breadth: float, volume: float) -> Vec3:
    """Box edges: ``length`` along ``length_axis``, ``breadth`` along the next lateral axis
    (y for the trunk, x for the hand), the third edge from the volume."""
    depth = volume / (length * breadth)
    if length_axis == 2:  # trunk: depth along x, breadth along y
        return (depth, breadth, length)
    return (breadth, length, depth)  # hand: breadth along x, thickness along z


def _square_box(length_axis: int, length: float, volume: float) -> Vec3:
    """Box edges: ``length`` along ``length_axis``, a square cross-section of the volume."""
    side = math.sqrt(volume / length)
    size = [side, side, side]
    size[length_axis] = length
    return (size[0], size[1], size[2])


def _segments(d: BodyDimensions, masses: dict[str, Decimal]) -> list[_Segment]:
    """The central and right-side segments, parents first."""
    segs: list[_Segment] = []

    def volume(name: str, density: str) -> float:
        key = name if name in masses else "Right" + name
        return float(masses[key]) / _DENSITY[density]

    def add(
        name: str,
        joint: str | None,
        parent: str | None,
        origin: Vec3,
        shape: str,
        size: Vec3,
        axis: int,
        com: Vec3,
    ) -> None:
        key = name if name in masses else "Right" + name
        segs.append(_Segment(name, joint, parent, origin, masses[key], shape, size, axis, com))

    trunk = (
        ("Pelvis", None, None, (0.0, 0.0, 0.0), d.pelvis),
        ("L5", "jL5S1", "Pelvis", (0.0, 0.0, d.pelvis), d.l5),
        ("L3", "jL4L3", "L5", (0.0, 0.0, d.l5), d.l3),
        ("T12", "jL1T12", "L3", (0.0, 0.0, d.l3), d.t12),
        ("T8", "jT9T8", "T12", (0.0, 0.0, d.t12), d.t8),
    )
    for name, joint, parent, origin, length in trunk:
        size = _box(2, length, d.trunk_breadth, volume(name, "trunk"))
        add(name, joint, parent, origin, "box", size, 2, (0.0, 0.0, length / 2))

    r = math.sqrt(volume("Neck", "head_neck") / (math.pi * d.neck))
    add("Neck", "jT1C7", "T8", (0, 0, d.t8), "cylinder", (r, d.neck, 0), 2, (0, 0, d.neck / 2))
    size = _square_box(2, d.head, volume("Head", "head_neck"))
    add("Head", "jC1Head", "Neck", (0, 0, d.neck), "box", size, 2, (0, 0, d.head / 2))

    origin = (0.0, -d.sc_lateral, d.gh_above_t9t8)
    size = _square_box(1, d.shoulder, volume("Shoulder", "trunk"))
    add("Shoulder", "jC7Shoulder", "T8", origin, "box", size, 1, (0, -d.shoulder / 2, 0))
    arm = (
        ("UpperArm", "jShoulder", "Shoulder", d.shoulder, d.upper_arm, "upper_arm"),
        ("ForeArm", "jElbow", "UpperArm", d.upper_arm, d.forearm, "forearm"),
    )
    for name, joint, parent, offset, length, density in arm:
        r = math.sqrt(volume(name, density) / (math.pi * length))
        com = (0.0, -length / 2, 0.0)
        add(name, joint, parent, (0, -offset, 0), "cylinder", (r, length, 0), 1, com)
    size = _box(1, d.hand, d.hand_breadth, volume("Hand", "hand"))
    add("Hand", "jWrist", "ForeArm", (0, -d.forearm, 0), "box", size, 1, (0, -d.hand / 2, 0))

    leg = (
        ("UpperLeg", "jHip", "Pelvis", (0.0, -d.hip_lateral, 0.0), d.thigh, "thigh"),
        ("LowerLeg", "jKnee", "UpperLeg", (0.0, 0.0, -d.thigh), d.shank, "shank"),
    )
    for name, joint, parent, origin, length, density in leg:
        r = math.sqrt(volume(name, density) / (math.pi * length))
        add(name, joint, parent, origin, "cylinder", (r, length, 0), 2, (0, 0, -length / 2))
    foot = (d.heel + d.ball, d.foot_breadth, d.ankle_height)
    com = ((d.ball - d.heel) / 2, 0.0, -d.ankle_height / 2)
    add("Foot", "jAnkle", "LowerLeg", (0, 0, -d.shank), "box", foot, 0, com)
    toe_length = d.foot_length - d.heel - d.ball
    toe = (toe_length, d.foot_breadth, 2 * d.ball_height)
    origin = (d.ball, 0.0, d.ball_height - d.ankle_height)
    add("Toe", "jBallFoot", "Foot", origin, "box", toe, 0, (toe_length / 2, 0.0, 0.0))
    return segs


def _imus(segs: dict[str, _Segment], d: BodyDimensions) -> list[_Imu]:
    """Sensor mountings of the central and right-side IMUs (see the module docstring)."""
    pelvis, t8, head = segs["Pelvis"].size, segs["T8"].size, segs["Head"].size
    shoulder, hand = segs["Shoulder"].size, segs["Hand"].size
    r_ua, r_fa = segs["UpperArm"].size[0], segs["ForeArm"].size[0]
    r_ul, r_ll = segs["UpperLeg"].size[0], segs["LowerLeg"].size[0]
    down, right = (0.0, 0.0, -1.0), (0.0, -1.0, 0.0)
    c45 = math.sqrt(0.5)
    # The instep: the line from the top of the foot box above the ankle to the top of the toes.
    drop = d.ankle_height - 2 * d.ball_height
    slope = math.hypot(d.ball, drop)
    instep_normal = (drop / slope, 0.0, d.ball / slope)
    instep_along = (d.ball / slope, 0.0, -drop / slope)
    return [
        _Imu("Pelvis", (-pelvis[0] / 2, 0.0, 0.7 * d.pelvis), (-1.0, 0.0, 0.0), down),
        _Imu("T8", (t8[0] / 2, 0.0, 0.55 * d.t8), (1.0, 0.0, 0.0), down),
        _Imu("Head", (-head[0] / 2, 0.0, 0.55 * d.head), (-1.0, 0.0, 0.0), down),
        _Imu("Shoulder", (-shoulder[0] / 2, -0.5 * d.shoulder, -0.25 * shoulder[2]),
             (-1.0, 0.0, 0.0), right),
        _Imu("UpperArm", (0.0, -0.5 * d.upper_arm, r_ua), (0.0, 0.0, 1.0), right),
        _Imu("ForeArm", (0.0, -0.8 * d.forearm, r_fa), (0.0, 0.0, 1.0), right),
        _Imu("Hand", (0.0, -0.35 * d.hand, hand[2] / 2), (0.0, 0.0, 1.0), right),
        _Imu("UpperLeg", (0.0, -r_ul, -0.55 * d.thigh), (0.0, -1.0, 0.0), down),
        _Imu("LowerLeg", (c45 * r_ll, c45 * r_ll, -0.5 * d.shank), (c45, c45, 0.0), down),
        _Imu("Foot", (0.5 * d.ball, 0.0, -0.5 * drop), instep_normal, instep_along),
    ]  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Small geometry helpers.


def _side(v: Sequence[float], sign: float) -> Vec3:
    """``v`` on the side given by ``sign`` (-1 mirrors a right-side vector to the left)."""
    return (v[0], sign * v[1], v[2])


def _cross(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _frame_rpy(normal: Sequence[float], along: Sequence[float]) -> Vec3:
    """URDF roll-pitch-yaw of the frame with z = ``normal`` and x = ``along`` (made orthogonal
    to z), i.e. of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` with columns x, y, z."""
    nz = math.sqrt(sum(c * c for c in normal))
    z = [c / nz for c in normal]
    dot = sum(a * b for a, b in zip(along, z, strict=True))
    x = [a - dot * b for a, b in zip(along, z, strict=True)]
    nx = math.sqrt(sum(c * c for c in x))
    x = [c / nx for c in x]
    y = _cross(z, x)
    r = [[x[i], y[i], z[i]] for i in range(3)]
    if abs(r[2][0]) > 1.0 - 1e-12:  # gimbal lock: pitch = ±90°, yaw set to zero
        pitch = math.copysign(math.pi / 2, -r[2][0])
        return (math.atan2(-r[1][2], r[1][1]), pitch, 0.0)
    roll = math.atan2(r[2][1], r[2][2])
    pitch = math.atan2(-r[2][0], math.hypot(r[0][0], r[1][0]))
    yaw = math.atan2(r[1][0], r[0][0])
    return (roll, pitch, yaw)


def _inertia(shape: str, size: Vec3, axis: int, mass: float) -> Vec3:
    """Principal moments (about the link axes, at the COM) of a solid box or cylinder."""
    if shape == "box":
        a, b, c = size
        return (
            mass * (b * b + c * c) / 12,
            mass * (a * a + c * c) / 12,
            mass * (a * a + b * b) / 12,
        )
    radius, length, _ = size
    transverse = mass * (3 * radius * radius + length * length) / 12
    moments = [transverse] * 3
    moments[axis] = mass * radius * radius / 2
    return (moments[0], moments[1], moments[2])


def _num(v: float) -> str:
    """A length or angle with nanometre / nanoradian resolution, shortest form."""
    r = round(v, 9)
    if r == 0:
        return "0"
    return f"{r:.9f}".rstrip("0").rstrip(".")


def _vec(v: Sequence[float]) -> str:
    return " ".join(_num(c) for c in v)


def _sig(v: float) -> str:
    """An inertia with 10 significant digits."""
    return "0" if v == 0 else f"{v:.10g}"


def _arg(v: float) -> str:
    """A float as the shortest text that reads back to it (``75`` rather than ``75.0``)."""
    s = repr(float(v))
    return s[:-2] if s.endswith(".0") else s


def _comment(text: str) -> str:
    """``text`` as an XML comment ("--" is not allowed inside one)."""
    while "--" in text:
        text = text.replace("--", "- -")
    return f"<!-- {text.rstrip('-')} -->"


# ----------------------------------------------------------------------------------------------
# URDF text.


def _check(height: float, mass: float, dofs: int, name: str) -> tuple[float, float]:
    """Validates the inputs of :func:`human_urdf`; returns height and mass as floats."""
    for label, value in (("height", height), ("mass", mass)):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise InputError(f"{label} must be a number, got {value!r}")
    h, m = float(height), float(mass)
    if not (math.isfinite(h) and HEIGHT_RANGE[0] <= h <= HEIGHT_RANGE[1]):
        raise InputError(
            f"height must be between {HEIGHT_RANGE[0]} and {HEIGHT_RANGE[1]} m, got {height!r}"
        )
    if not (math.isfinite(m) and MASS_RANGE[0] <= m <= MASS_RANGE[1]):
        raise InputError(
            f"mass must be between {MASS_RANGE[0]:g} and {MASS_RANGE[1]:g} kg, got {mass!r}"
        )
    bmi = m / (h * h)
    if not BMI_RANGE[0] <= bmi <= BMI_RANGE[1]:
        raise InputError(
            f"a mass of {m:g} kg at a height of {h:g} m gives a body mass index of {bmi:.1f} "
            f"kg/m², outside the plausible {BMI_RANGE[0]:g}-{BMI_RANGE[1]:g}"
        )
    if isinstance(dofs, bool) or dofs not in DOF_VARIANTS:
        raise InputError(f"dofs must be one of {DOF_VARIANTS}, got {dofs!r}")
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"name must be a non-empty string, got {name!r}")
    return h, m


def _link(name: str, seg: _Segment | None, sign: float) -> list[str]:
    """A ``<link>``; ``seg`` None gives a zero-mass link."""
    if seg is None:
        return [
            f'  <link name="{name}">',
            '    <inertial><mass value="0"/><origin xyz="0 0 0" rpy="0 0 0"/>',
            '      <inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial>',
            "  </link>",
        ]
    com = _vec(_side(seg.com, sign))
    ixx, iyy, izz = _inertia(seg.shape, seg.size, seg.axis, float(seg.mass))
    if seg.shape == "box":
        geometry = f'<box size="{_vec(seg.size)}"/>'
        rpy = "0 0 0"
    else:
        geometry = f'<cylinder radius="{_num(seg.size[0])}" length="{_num(seg.size[1])}"/>'
        rpy = {0: f"0 {_num(math.pi / 2)} 0", 1: f"{_num(math.pi / 2)} 0 0", 2: "0 0 0"}[seg.axis]
    lines = [
        f'  <link name="{name}">',
        "    <inertial>",
        f'      <mass value="{format(seg.mass.normalize(), "f")}"/>',
        f'      <origin xyz="{com}" rpy="0 0 0"/>',
        f'      <inertia ixx="{_sig(ixx)}" iyy="{_sig(iyy)}" izz="{_sig(izz)}"'
        ' ixy="0" ixz="0" iyz="0"/>',
        "    </inertial>",
    ]
    for tag, material in (("visual", '      <material name="skin"/>'), ("collision", None)):
        lines += [
            f"    <{tag}>",
            f'      <origin xyz="{com}" rpy="{rpy}"/>',
            f"      <geometry>{geometry}</geometry>",
        ]
        lines += [material] if material else []
        lines.append(f"    </{tag}>")
    lines.append("  </link>")
    return lines


def _limits(joint: str, axis: str, left: bool) -> tuple[float, float]:
    """Lower and upper limit (radians) of one axis of a side-free joint."""
    lo, hi = _ROM[joint][axis]
    if left and axis in "xz":  # mirroring in the sagittal plane flips rotations about x and z
        lo, hi = -hi, -lo
    return math.radians(lo), math.radians(hi)


def _joint_chain(seg: _Segment, side: str, dofs: int) -> tuple[list[str], list[str]]:
    """The intermediate ``_f`` links and the joints between ``seg`` and its parent."""
    assert seg.joint is not None and seg.parent is not None
    base = "j" + side + seg.joint[1:]  # "jShoulder" -> "jRightShoulder"; spine: side is ""
    parent = side + seg.parent if seg.parent in _SIDED else seg.parent
    child = side + seg.name
    axes = "xyz" if dofs == 66 else _AXES_48[seg.joint]
    origin = _side(seg.origin, -1.0 if side == "Left" else 1.0)
    links = [f"{child}_f{i}" for i in range(1, len(axes))]
    chain = [parent, *links, child]
    unit = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}
    joints: list[str] = []
    for i, axis in enumerate(axes):
        lo, hi = _limits(seg.joint, axis, side == "Left")
        xyz = _vec(origin) if i == 0 else "0 0 0"
        joints += [
            f'  <joint name="{base}_rot{axis}" type="revolute">',
            f'    <origin xyz="{xyz}" rpy="0 0 0"/>',
            f'    <parent link="{chain[i]}"/>',
            f'    <child link="{chain[i + 1]}"/>',
            f'    <axis xyz="{unit[axis]}"/>',
            f'    <limit lower="{_num(lo)}" upper="{_num(hi)}" effort="{_EFFORT:g}"'
            f' velocity="{_VELOCITY:g}"/>',
            f'    <dynamics damping="{_DAMPING:g}" friction="0"/>',
            "  </joint>",
        ]
    return links, joints


def _command(height: float, mass: float, dofs: int, name: str, output: str | None) -> str:
    """The command line that regenerates a model, in short options (an XML comment may not
    contain "--")."""
    parts = ["python", "-m", "pinkp.humanmodel", "-H", _arg(height), "-M", _arg(mass)]
    parts += ["-d", str(dofs)]
    if name != DEFAULT_NAME:
        parts += ["-n", name]
    if output is not None:
        parts += ["-o", output]
    return " ".join(shlex.quote(p) for p in parts)


def human_urdf(
    height: float,
    mass: float,
    dofs: int = 66,
    name: str = DEFAULT_NAME,
    *,
    command: str | None = None,
) -> str:
    """URDF text of an Xsens-style human of ``height`` metres and ``mass`` kilograms.

    ``dofs`` is 66 (every spherical joint has three axes) or 48 (the axes of the Xsens-style
    48-DoF models). ``name`` is the robot name. ``command`` is the command line recorded in the
    header comment (default: the ``python -m pinkp.humanmodel`` call that prints this model).

    Raises :class:`~pinkp.errors.InputError` for a height outside :data:`HEIGHT_RANGE`, a mass
    outside :data:`MASS_RANGE`, an implausible combination of the two (body mass index outside
    8-100 kg/m²), or an unknown ``dofs``.
    """
    h, m = _check(height, mass, dofs, name)
    dims = BodyDimensions.from_height(h)
    masses = _rounded_masses(m, dims)
    segs = _segments(dims, masses)
    by_name = {s.name: s for s in segs}
    if command is None:
        command = _command(h, m, dofs, name, None)

    links: list[str] = []
    joints: list[str] = []
    central = [s for s in segs if s.name not in _SIDED]
    arm = [by_name[n] for n in ("Shoulder", "UpperArm", "ForeArm", "Hand")]
    leg = [by_name[n] for n in ("UpperLeg", "LowerLeg", "Foot", "Toe")]
    groups = [("", central), ("Right", arm), ("Left", arm), ("Right", leg), ("Left", leg)]
    for side, group in groups:
        sign = -1.0 if side == "Left" else 1.0
        for seg in group:
            if seg.joint is not None:
                f_links, seg_joints = _joint_chain(seg, side, dofs)
                for f in f_links:
                    links += _link(f, None, sign)
                joints += seg_joints
            links += _link(side + seg.name, seg, sign)
            if seg.name == "Hand":
                com_link = f"{side}HandCOM"
                links += _link(com_link, None, sign)
                joints += [
                    f'  <joint name="j{com_link}" type="fixed">',
                    f'    <origin xyz="{_vec(_side(seg.com, sign))}" rpy="0 0 0"/>',
                    f'    <parent link="{side}Hand"/>',
                    f'    <child link="{com_link}"/>',
                    "  </joint>",
                ]

    sensors: list[str] = []
    imus = {imu.link: imu for imu in _imus(by_name, dims)}
    for link in IMU_SEGMENTS:
        side = "Left" if link.startswith("Left") else "Right" if link.startswith("Right") else ""
        imu = imus[link[len(side) :]]
        pos, normal, along = imu.position, imu.normal, imu.along
        if side == "Left":
            pos, normal, along = (_side(v, -1.0) for v in (pos, normal, along))
        origin = f'<origin xyz="{_vec(pos)}" rpy="{_vec(_frame_rpy(normal, along))}"/>'
        for suffix, kind in (("gyro", "gyroscope"), ("accelerometer", "accelerometer")):
            sensors += [
                f'  <sensor name="{link}_{suffix}" type="{kind}">',
                f'    <parent link="{link}"/>',
                f"    {origin}",
                "  </sensor>",
            ]

    header = [
        _comment(
            f"Generated by pinkp.humanmodel: {command} "
            "(-H, -M, -d, -n, -o are the short forms of the height, mass, dofs, name and output "
            "options; an XML comment cannot hold a double hyphen)"
        ),
        _comment(
            f"Xsens-style human model, {dofs} DoF: height {_arg(h)} m, mass {_arg(m)} kg. "
            "Lengths from Winter (2009) Fig. 4.1, mass fractions from de Leva (1996) Table 4, "
            "densities from Winter (2009) Table 4.1; see pinkp/humanmodel.py."
        ),
        f"<robot name={quoteattr(name)}>",
        '  <material name="skin"><color rgba="0.8 0.6 0.5 1"/></material>',
        "  " + _comment("Links. The _f links are the zero-mass links inside spherical joints."),
    ]
    body = [
        *header,
        *links,
        "  " + _comment("Joints (zero pose: T-pose, z up, x forward)."),
        *joints,
        "  " + _comment("Xsens IMUs (iDynTree sensor tags): z along the outward skin normal."),
        *sensors,
        "</robot>",
    ]
    return "\n".join(body) + "\n"


# ----------------------------------------------------------------------------------------------
# Command line.


def _parser() -> argparse.ArgumentParser:
    """The command-line parser (long options, and short ones for XML-comment-safe commands)."""
    parser = argparse.ArgumentParser(
        prog="python -m pinkp.humanmodel",
        description="Write the URDF of an Xsens-style human scaled to a height and a mass.",
    )
    parser.add_argument("-H", "--height", type=float, required=True, help="body height in m")
    parser.add_argument("-M", "--mass", type=float, required=True, help="body mass in kg")
    parser.add_argument(
        "-d", "--dofs", type=int, choices=DOF_VARIANTS, default=66, help="66 or 48 (default 66)"
    )
    parser.add_argument("-n", "--name", default=DEFAULT_NAME, help="robot name in the URDF")
    parser.add_argument("-o", "--output", help="output file (default: standard output)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command line; returns the exit status (2 for bad input, 1 for a failed write)."""
    args = _parser().parse_args(argv)
    try:
        _check(args.height, args.mass, args.dofs, args.name)
        command = _command(args.height, args.mass, args.dofs, args.name, args.output)
        text = human_urdf(args.height, args.mass, args.dofs, args.name, command=command)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.output is None:
        sys.stdout.write(text)
        return 0
    try:
        path = Path(args.output)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    except OSError as e:
        print(f"error: cannot write {args.output}: {e.strerror or e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
