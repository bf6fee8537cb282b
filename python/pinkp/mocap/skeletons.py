"""Skeleton maps: which joint of a recording's skeleton sits at which segment of the human model.

A map names, for Xsens-style model links (docs/design.md §6 segment names), the source joint whose
*position* is that link's joint centre and whose *frame* turns with that segment (a BVH joint's
frame turns its outgoing bone). Links a family does not have (most skeletons have fewer spine
joints than the model) are left out; retargeting then spans the gap with the model's own
segments.

The maps cover the families of the real recordings the project is tested on (Bandai Namco,
GAMES-105, Xsens MVN BVH export, older and newer naming, the CMU database in its "3dsMax-friendly"
BVH conversion) and the other common public namings (the CMU conversion with ``LeftUpLeg``,
``LeftLeg``, ... names, and Mixamo). :func:`detect` picks the family from the joint names alone;
a joint map (:func:`read_joint_map`, ``--joint-map FILE.toml``) overrides or extends it, or
completes the closest family for a skeleton no family fits (:func:`choose`).

A map may name a joint that sits at the same place as its mapped parent's (zero-length bones are
common in BVH files: CMU's ``LeftCollar`` at ``Chest2``, ``lowerback`` at ``Hips``); retargeting
merges such a segment into its parent's place and keeps only its frame
(pinkp.mocap.retarget.placement).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from pinkp.config import read_toml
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


#: The limb joints of the Xsens MVN BVH export, which the CMU 3dsMax conversion shares.
_XSENS_LIMBS = {
    "Shoulder": "{side}Collar",
    "UpperArm": "{side}Shoulder",
    "ForeArm": "{side}Elbow",
    "Hand": "{side}Wrist",
    "UpperLeg": "{side}Hip",
    "LowerLeg": "{side}Knee",
    "Foot": "{side}Ankle",
    "Toe": "{side}Toe",
}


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
    # The CMU database in its "3dsMax-friendly" conversion (cgspeed): Xsens-like limb names,
    # zero-length LHipJoint/RHipJoint, lowerback, lowerneck and collars. The collars and the
    # neck hang from Chest2, as the model's shoulders and neck hang from T8; lowerback, at the
    # Hips, turns the lumbar bone as the model's L5 does.
    SkeletonMap(
        "cmu_3dsmax",
        {"Pelvis": "Hips", "L5": "lowerback", "L3": "Chest", "T8": "Chest2"}
        | {"Neck": "Neck", "Head": "Head"}
        | _sided(_XSENS_LIMBS),
        markers=("LHipJoint", "RHipJoint", "lowerback"),
    ),
    SkeletonMap(
        "xsens",
        {"Pelvis": "Hips", "L5": "Chest", "L3": "Chest2", "T12": "Chest3", "T8": "Chest4"}
        | {"Neck": "Neck", "Head": "Head"}
        | _sided(_XSENS_LIMBS),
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


def joint_map_hint() -> str:
    """How to pass a joint mapping, for the messages that refuse a skeleton."""
    return (
        "pass --joint-map FILE.toml with one line per model segment naming the recorded joint "
        'at that segment\'s joint centre (Pelvis = "Hips", LeftUpperLeg = "LeftUpLeg", ...; '
        "docs/data.md, 'Importing real recordings')"
    )


def read_joint_map(path: str | Path) -> dict[str, str]:
    """``{model segment: recorded joint name}`` from a TOML file of ``Segment = "joint"`` lines
    (segment names as in :data:`MODEL_PARENT`, any case; ``""`` leaves a segment unmapped).

    Raises :class:`~pinkp.errors.InputError` naming the file for a missing or malformed file,
    a key that is no model segment, or a value that is not a string.
    """
    path = Path(path)
    table = read_toml(path, "joint map", label=f"--joint-map {path}")
    canonical = {link.lower(): link for link in _MODEL_ORDER}
    out: dict[str, str] = {}
    for key, value in table.items():
        segment = canonical.get(key.lower())
        if segment is None:
            raise InputError(
                f"--joint-map {path}: {key!r} is no model segment; the segments are "
                f"{', '.join(_MODEL_ORDER)}"
            )
        if not isinstance(value, str):
            raise InputError(
                f"--joint-map {path}: {key} must name a recorded joint as a string "
                f'({key} = "JointName"), not {value!r}'
            )
        if segment in out:
            raise InputError(f"--joint-map {path}: {segment} is mapped twice")
        out[segment] = value.strip()
    return out


def with_joint_map(skeleton: SkeletonMap | None, joint_map: Mapping[str, str]) -> SkeletonMap:
    """``skeleton``'s map (or none) overridden and extended by ``joint_map`` (an empty joint
    name removes a segment), named ``<family>+map`` (or ``joint-map``)."""
    joints = dict(skeleton.joints) if skeleton else {}
    for segment, joint in joint_map.items():
        if joint:
            joints[segment] = joint
        else:
            joints.pop(segment, None)
    name = f"{skeleton.name}+map" if skeleton else "joint-map"
    return SkeletonMap(name, joints)


def _coverage(skeleton: SkeletonMap, names: set[str]) -> tuple[bool, tuple[int, int]]:
    """Whether the family's required and marker joints are all in ``names``, and its score:
    the number of its joints found, then its number of markers (a family told apart by
    markers is the more specific one when both map as many joints)."""
    required = [skeleton.joints[link] for link in REQUIRED_LINKS] + list(skeleton.markers)
    complete = all(plain(n) in names for n in required)
    found = sum(plain(n) in names for n in skeleton.joints.values())
    return complete, (found, len(skeleton.markers))


def _closest(names: set[str]) -> SkeletonMap:
    """The family that finds the most of its joints in ``names``."""
    return max(FAMILIES, key=lambda s: _coverage(s, names)[1][0])


def _unplaced(skeleton: SkeletonMap, names: set[str]) -> list[str]:
    """The required segments whose joint ``skeleton`` names but ``names`` lacks."""
    return [
        link
        for link in REQUIRED_LINKS
        if link not in skeleton.joints or plain(skeleton.joints[link]) not in names
    ]


def detect(joint_names: Iterable[str], source: str = "recording") -> SkeletonMap:
    """The family whose required joints are all present and that maps the most joints.

    Raises :class:`~pinkp.errors.RecordingError` naming the closest family, the joints it
    lacks and the model segments it therefore cannot place, and how to pass a joint map
    (``--joint-map``; or ``--skeleton`` to force a family, after checking the names).
    """
    names = {plain(n) for n in joint_names}
    scored = [(_coverage(s, names), s) for s in FAMILIES]
    complete = [(score, s) for (ok, score), s in scored if ok]
    if complete:
        return max(complete, key=lambda item: item[0])[1]
    best = _closest(names)
    unplaced = _unplaced(best, names)
    missing = [best.joints[link] for link in unplaced] + [
        m for m in best.markers if plain(m) not in names
    ]
    segments = (
        f"so it cannot place the model segments {', '.join(unplaced)}"
        if unplaced
        else "which tell that family apart"
    )
    raise RecordingError(
        f"{source}: no known skeleton fits its joint names; closest is {best.name!r}, which "
        f"lacks {', '.join(missing)}, {segments}; {joint_map_hint()}"
    )


def choose(
    joint_names: Iterable[str],
    source: str = "recording",
    skeleton: str | None = None,
    joint_map: Mapping[str, str] | None = None,
) -> SkeletonMap:
    """The map for a recording: the family ``skeleton`` or else the detected one
    (:func:`detect`), overridden and extended by ``joint_map`` (:func:`read_joint_map`).
    With a joint map and no family that fits, the map extends the closest family, so that it
    need only name the segments :func:`detect` reported unplaced.

    Raises :class:`~pinkp.errors.RecordingError` as :func:`detect` does without a joint map,
    and, with one, naming the required segments that still have no joint in the file.
    """
    names = list(joint_names)
    if skeleton:
        base = family(skeleton)
    elif joint_map:
        try:
            base = detect(names, source)
        except RecordingError:
            base = _closest({plain(n) for n in names})
    else:
        return detect(names, source)
    if not joint_map:
        return base
    chosen = with_joint_map(base, joint_map)
    unplaced = [link for link in REQUIRED_LINKS if link not in chosen.joints]
    if unplaced:
        raise RecordingError(
            f"{source}: the joint map leaves the model segments {', '.join(unplaced)} "
            f"without a joint; {joint_map_hint()}"
        )
    return chosen


def resolve(
    skeleton: SkeletonMap,
    joint_names: Iterable[str],
    source: str,
    joint_map: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """``{model link: the recording's own joint name}`` for the links present in the file.

    Raises :class:`~pinkp.errors.RecordingError` naming every required segment whose joint
    the file does not have (and how to pass a joint map), or a joint of ``joint_map`` (the
    entries a user gave) that the file does not have.
    """
    names = list(joint_names)
    by_plain = {plain(n): n for n in names}
    for segment, joint in (joint_map or {}).items():
        if joint and plain(joint) not in by_plain:
            raise RecordingError(
                f"{source}: the joint map names {joint!r} for {segment}, which the file does "
                f"not have (its joints: {', '.join(names)})"
            )
    out = {}
    for link in skeleton.links():
        actual = by_plain.get(plain(skeleton.joints[link]))
        if actual is not None:
            out[link] = actual
    unplaced = [link for link in REQUIRED_LINKS if link not in out]
    if unplaced:
        lacking = ", ".join(f"{skeleton.joints[link]!r} (for {link})" for link in unplaced)
        raise RecordingError(
            f"{source}: skeleton {skeleton.name!r} needs joint(s) {lacking}, which the file "
            f"does not have, so it cannot place the model segments {', '.join(unplaced)}; "
            f"{joint_map_hint()}"
        )
    return out
