"""Skeleton maps: which joint of a recording's skeleton sits at which segment of the human model.

A map names, for Xsens-style model links (docs/design.md §6 segment names), the source joint whose
*position* is that link's joint centre and whose *frame* turns with that segment (a BVH joint's
frame turns its outgoing bone). Links a family does not have (most skeletons have fewer spine
joints than the model) are left out; retargeting then spans the gap with the model's own
segments.

The maps cover the families of the real recordings the project is tested on (Bandai Namco,
GAMES-105, Xsens MVN BVH export, older and newer naming) and the two most common public namings
(CMU, as in the widely
used BVH conversions of the CMU database, and Mixamo). :func:`detect` picks the family from the
joint names alone.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from pinkp.errors import InputError, RecordingError

SIDES = ("Left", "Right")

#: The nearest ancestor of each model link among the links a map may name (the model tree of
#: ``pinkp.humanmodel``, which is the tree of the Xsens fixtures).
MODEL_PARENT: dict[str, str] = {
    "L5": "Pelvis",
    "L3": "L5",
    "T12": "L3",
    "T8": "T12",
    "Neck": "T8",
    "Head": "Neck",
}
for _side in SIDES:
    MODEL_PARENT |= {
        f"{_side}Shoulder": "T8",
        f"{_side}UpperArm": f"{_side}Shoulder",
        f"{_side}ForeArm": f"{_side}UpperArm",
        f"{_side}Hand": f"{_side}ForeArm",
        f"{_side}UpperLeg": "Pelvis",
        f"{_side}LowerLeg": f"{_side}UpperLeg",
        f"{_side}Foot": f"{_side}LowerLeg",
        f"{_side}Toe": f"{_side}Foot",
    }

#: Links every map must name: without them the limbs and the base are not determined.
REQUIRED_LINKS: tuple[str, ...] = (
    "Pelvis",
    *tuple(
        f"{side}{seg}"
        for side in SIDES
        for seg in ("UpperArm", "ForeArm", "Hand", "UpperLeg", "LowerLeg", "Foot")
    ),
)


@dataclass(frozen=True)
class SkeletonMap:
    """``joints[link]`` is the source joint name for a model link."""

    name: str
    joints: Mapping[str, str]
    #: Source names that must be present for this family to be chosen (beyond the required
    #: links' joints): what tells it apart from a family with the same limb names.
    markers: tuple[str, ...] = ()

    def links(self) -> tuple[str, ...]:
        """The mapped links, parents before children (the order retargeting builds them in)."""
        return tuple(link for link in _MODEL_ORDER if link in self.joints)


def _sided(pattern: Mapping[str, str]) -> dict[str, str]:
    """Per-side entries from ``{segment: "name with {side}, {s} or {S}"}``: ``{side}`` is
    Left/Right, ``{s}`` l/r, ``{S}`` L/R."""
    out = {}
    for side in SIDES:
        for segment, name in pattern.items():
            out[f"{side}{segment}"] = name.format(side=side, s=side[0].lower(), S=side[0])
    return out


_MODEL_ORDER: tuple[str, ...] = (
    "Pelvis",
    "L5",
    "L3",
    "T12",
    "T8",
    "Neck",
    "Head",
    *tuple(
        f"{side}{seg}"
        for side in SIDES
        for seg in (
            "Shoulder",
            "UpperArm",
            "ForeArm",
            "Hand",
            "UpperLeg",
            "LowerLeg",
            "Foot",
            "Toe",
        )
    ),
)

_CMU_LIMBS = {
    "Shoulder": "{side}Shoulder",
    "UpperArm": "{side}Arm",
    "ForeArm": "{side}ForeArm",
    "Hand": "{side}Hand",
    "UpperLeg": "{side}UpLeg",
    "LowerLeg": "{side}Leg",
    "Foot": "{side}Foot",
    "Toe": "{side}ToeBase",
}

FAMILIES: tuple[SkeletonMap, ...] = (
    SkeletonMap(
        "bandai",
        {"Pelvis": "Hips", "L3": "Spine", "T8": "Chest", "Neck": "Neck", "Head": "Head"}
        | _sided(
            {
                "Shoulder": "Shoulder_{S}",
                "UpperArm": "UpperArm_{S}",
                "ForeArm": "LowerArm_{S}",
                "Hand": "Hand_{S}",
                "UpperLeg": "UpperLeg_{S}",
                "LowerLeg": "LowerLeg_{S}",
                "Foot": "Foot_{S}",
                "Toe": "Toes_{S}",
            }
        ),
    ),
    SkeletonMap(
        "games105",
        {"Pelvis": "RootJoint", "L3": "pelvis_lowerback", "T8": "lowerback_torso"}
        | {"Head": "torso_head"}
        | _sided(
            {
                "Shoulder": "{s}Torso_Clavicle",
                "UpperArm": "{s}Shoulder",
                "ForeArm": "{s}Elbow",
                "Hand": "{s}Wrist",
                "UpperLeg": "{s}Hip",
                "LowerLeg": "{s}Knee",
                "Foot": "{s}Ankle",
                "Toe": "{s}ToeJoint",
            }
        ),
    ),
    SkeletonMap(
        "xsens",
        {"Pelvis": "Hips", "L5": "Chest", "L3": "Chest2", "T12": "Chest3", "T8": "Chest4"}
        | {"Neck": "Neck", "Head": "Head"}
        | _sided(
            {
                "Shoulder": "{side}Collar",
                "UpperArm": "{side}Shoulder",
                "ForeArm": "{side}Elbow",
                "Hand": "{side}Wrist",
                "UpperLeg": "{side}Hip",
                "LowerLeg": "{side}Knee",
                "Foot": "{side}Ankle",
                "Toe": "{side}Toe",
            }
        ),
    ),
    # Newer Xsens MVN exports (and MVNX-derived files) name joints by their segments.
    SkeletonMap("xsens_segments", {link: link for link in _MODEL_ORDER}, markers=("T8",)),
    SkeletonMap(
        "cmu",
        {"Pelvis": "Hips", "L3": "Spine", "T8": "Spine1", "Neck": "Neck", "Head": "Head"}
        | _sided(_CMU_LIMBS),
    ),
    SkeletonMap(
        "mixamo",
        {"Pelvis": "Hips", "L3": "Spine", "T12": "Spine1", "T8": "Spine2"}
        | {"Neck": "Neck", "Head": "Head"}
        | _sided(_CMU_LIMBS),
        markers=("Spine2",),
    ),
)

_PREFIX = re.compile(r"^.*:")


def plain(name: str) -> str:
    """A joint name without its namespace (``mixamorig:LeftArm`` -> ``LeftArm``), lower case:
    the form names are matched in."""
    return _PREFIX.sub("", name).strip().lower()


def family(name: str) -> SkeletonMap:
    """The map called ``name`` (see :data:`FAMILIES`)."""
    for skeleton in FAMILIES:
        if skeleton.name == name:
            return skeleton
    known = ", ".join(s.name for s in FAMILIES)
    raise InputError(f"unknown skeleton {name!r}; known: {known}")


def _coverage(skeleton: SkeletonMap, names: set[str]) -> tuple[bool, int]:
    required = [skeleton.joints[link] for link in REQUIRED_LINKS] + list(skeleton.markers)
    complete = all(plain(n) in names for n in required)
    return complete, sum(plain(n) in names for n in skeleton.joints.values())


def detect(joint_names: Iterable[str], source: str = "recording") -> SkeletonMap:
    """The family whose required joints are all present and that maps the most joints.

    Raises :class:`~pinkp.errors.RecordingError` naming the closest family and what it lacks
    when none fits (pass ``--skeleton`` to force one, after checking the names).
    """
    names = {plain(n) for n in joint_names}
    scored = [(_coverage(s, names), s) for s in FAMILIES]
    complete = [(count, s) for (ok, count), s in scored if ok]
    if complete:
        return max(complete, key=lambda item: item[0])[1]
    (_, _), best = max(scored, key=lambda item: item[0][1])
    missing = [
        best.joints[link] for link in REQUIRED_LINKS if plain(best.joints[link]) not in names
    ] + [m for m in best.markers if plain(m) not in names]
    raise RecordingError(
        f"{source}: no known skeleton fits its joint names; closest is {best.name!r}, which "
        f"lacks {', '.join(missing)}"
    )


def resolve(skeleton: SkeletonMap, joint_names: Iterable[str], source: str) -> dict[str, str]:
    """``{model link: the recording's own joint name}`` for the links present in the file.

    Raises :class:`~pinkp.errors.RecordingError` when a required link's joint is missing.
    """
    by_plain = {plain(n): n for n in joint_names}
    out = {}
    for link in skeleton.links():
        actual = by_plain.get(plain(skeleton.joints[link]))
        if actual is not None:
            out[link] = actual
        elif link in REQUIRED_LINKS:
            raise RecordingError(
                f"{source}: skeleton {skeleton.name!r} needs joint {skeleton.joints[link]!r} "
                f"(for {link}), which the file does not have"
            )
    return out
