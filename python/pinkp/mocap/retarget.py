"""Retargeting: a recording's joint centres and segment frames -> joint states of the human model.

The recorded person and the model differ in proportions, and skeletons differ in rest pose
(T-pose, A-pose, Bandai's bones along +X), so neither positions nor joint rotations can be
copied. Instead, for the model links a skeleton map names (pinkp.mocap.skeletons):

0. **Places.** A mapped joint at the same place as its mapped parent's in every frame (a
   zero-length bone: CMU's ``LeftCollar`` at ``Chest2``, ``lowerback`` at ``Hips``) stands for
   a segment merged into its parent's place (:func:`placement`): it gets no position target,
   only its frame, and its children are placed from the nearest ancestor with a place of its
   own. A required segment (pinkp.mocap.skeletons.REQUIRED_LINKS) cannot be merged: the
   recording is refused, naming it and how to pass a joint map.
1. **Scaled targets.** Each placed link's target is its placing parent's target plus the model's
   own segment length along the recorded segment direction. The targets are thus reachable
   by the model up to its rigid shoulder girdle, whatever the recording's proportions. The
   pelvis is rigid too, and where a skeleton puts its pelvis joint relative to its hips is a
   convention, so the midpoint of the recorded hip joints, scaled by the ratio of the model's
   leg length to the recording's (so strides and feet stay consistent with the model's
   legs), carries the model's own hips and pelvis origin, turned with the recorded hip axis
   and trunk (:func:`scaled_targets`).
   One segment's direction is a skeleton convention rather than a posture: where a skeleton
   puts its ankle and toe joints. Bandai's ankle sits 12 cm above the floor, so its
   ankle-to-toe line dips 40 degrees in quiet standing where the model's dips 20; copied, it
   plantar-flexes every imported ankle by 20 degrees. So the toe's direction is raised by
   the angle that makes a flat foot flat (:func:`toe_raise`: the median dip of the recorded
   line over the frames where that foot stands still, minus the model's).
2. **Positions first.** Multi-target IK (the Rust ``inverse_kinematics``, warm started frame
   to frame, joint limits on) on those positions fixes every swing angle.
3. **Frames next** (skipped when the recording's frames already are the model's link frames,
   as in MVNX). Each recorded segment frame differs from the model's link frame by a constant
   rotation. When the recording's rest pose stands like the model's T-pose (legs and spine),
   the offset is read off the rest pose, twist included, taking each segment as the T-pose's
   swung onto its rest bone (T-pose, A-pose, MVN's calibration pose). Otherwise (Bandai's
   bones along +X) it is the chordal median, over the clip, of ``R_recordedᵀ R_model`` from
   step 2: no rest pose is assumed, but a twist that positions cannot see keeps step 2's mean;
   the feet, whose roll positions cannot see, take theirs from where they stand still
   (:func:`flat_foot_offsets`: a still foot stands flat).
   A second IK pass adds the recorded frames, so rotated, as orientation targets: they fix
   the twists (forearm pronation, hip and shoulder rotation).

The per-frame residuals of the final pass are reported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pinkp.errors import RecordingError
from pinkp.humanmodel import BodyDimensions
from pinkp.kinematics import KinematicModel
from pinkp.mocap.skeletons import MODEL_PARENT, REQUIRED_LINKS, SIDES, joint_map_hint
from pinkp.rotations import chordal_median, exp_so3, rot_z, rotation_angle

#: Hip-to-knee plus knee-to-ankle length per metre of standing height, in pinkp.humanmodel's
#: proportions (Winter 2009): the recording's height estimate divides its leg length by it.
LEG_PER_HEIGHT = BodyDimensions.from_height(1.0).thigh + BodyDimensions.from_height(1.0).shank
#: IK weight of position targets (per metre) by link; other links get 1.
POSITION_WEIGHTS = {"Pelvis": 0.5, "L5": 0.5, "L3": 0.5, "T12": 0.5, "T8": 0.5}
#: IK weight of orientation targets (per radian): 0.2 makes 10 degrees cost like 3.5 cm.
ORIENTATION_WEIGHT = 0.2
#: A rest pose whose legs and spine are this close to the model's T-pose gives the offsets.
REST_TOLERANCE_DEG = 15.0
#: A foot stands flat where its ankle and toe joints both move slower than this (m/s).
FLAT_FOOT_SPEED = 0.1
#: Standing time (seconds, over all of a subject's clips) below which no toe raise is taken.
FLAT_FOOT_MIN_SECONDS = 0.5
#: A mapped joint closer than this (metres) to its mapped parent's joint in every frame is at
#: the same place: far below any real bone (a phalanx is 2 cm), far above float rounding.
COINCIDENT_M = 1e-3
_LEGS = (
    ("LeftUpperLeg", "LeftLowerLeg", "LeftFoot"),
    ("RightUpperLeg", "RightLowerLeg", "RightFoot"),
)


@dataclass(frozen=True)
class SourceMotion:
    """What a recording says about the model links it maps, in the pinkp world (metres, z up).

    ``positions (T, L, 3)`` are the joint centres of ``links``; ``orientations (T, L, 3, 3)``
    the recorded segment frames (in the recording's own segment axes, unless
    ``frames_match_model``: then they are the model's link frames already). ``rest_positions``
    and ``rest_orientations`` ``(L, 3)``, ``(L, 3, 3)``: the same in the skeleton's rest pose,
    where the format has one (BVH: every channel zero). ``joints``: the recording's own name
    of each link's joint, for messages (default: the link names).
    """

    links: tuple[str, ...]
    positions: np.ndarray
    orientations: np.ndarray
    fps: float
    frames_match_model: bool = False
    source: str = "recording"
    rest_positions: np.ndarray | None = None
    rest_orientations: np.ndarray | None = None
    joints: tuple[str, ...] | None = None

    def point(self, link: str) -> np.ndarray:
        return self.positions[:, self.links.index(link)]

    def leg_length(self) -> float:
        """Median over frames of the mean hip-knee-ankle length of both legs (metres)."""
        lengths = [
            np.linalg.norm(self.point(hip) - self.point(knee), axis=-1)
            + np.linalg.norm(self.point(knee) - self.point(ankle), axis=-1)
            for hip, knee, ankle in _LEGS
        ]
        return float(np.median(np.mean(lengths, axis=0)))

    def estimated_height(self) -> float:
        """Standing height (metres) from the leg length in the model's proportions."""
        return self.leg_length() / LEG_PER_HEIGHT

    def joint(self, link: str) -> str:
        """``link`` with the recording's name of its joint: ``LeftShoulder (LeftCollar)``."""
        if self.joints is None:
            return link
        return f"{link} ({self.joints[self.links.index(link)]})"


#: The reflection of :func:`mirrored`: the world's x axis reversed (a vertical plane, z up).
MIRROR = np.diag([-1.0, 1.0, 1.0])
#: How a mirror image's source name ends (:func:`mirrored`; the import's manifests too).
MIRRORED_SOURCE = " (mirrored)"


def mirror_link(link: str) -> str:
    """The link on the other side: ``LeftUpperArm`` <-> ``RightUpperArm``; others unchanged."""
    for side, other in (SIDES, SIDES[::-1]):
        if link.startswith(side):
            return other + link[len(side) :]
    return link


def mirrored(motion: SourceMotion) -> SourceMotion:
    """The same recording of the person's mirror image: reflected through the world's y-z plane
    (:data:`MIRROR`), left and right swapped, so a wave of the right hand becomes one of the
    left and a turn to the left one to the right (the training data's symmetry augmentation,
    ``python -m pinkp.mocap ... --mirror``).

    Each link takes its opposite link's joint centres, reflected, ``M p``, and frames
    ``M R M``: the reflected frame ``M R`` is left-handed, so one of its axes (x) is turned
    back to keep it a rotation. Which one does not matter: the retargeting reads each
    segment's constant offset to the model's link frame from the clip or the rest pose
    (module docs, step 3), which absorbs it, and the model's own frames come out as the
    mirror image of the recording's import (``M R`` with the lateral y axis turned back;
    tested to 1e-9). The rest pose goes the same way. Every link needs its opposite among the
    links (a skeleton map names both sides), else :class:`~pinkp.errors.RecordingError`.
    Mirroring twice gives the same positions and frames back."""
    links = motion.links
    missing = [link for link in links if mirror_link(link) not in links]
    if missing:
        raise RecordingError(
            f"{motion.source}: cannot mirror, no opposite link of {', '.join(missing)}"
        )
    order = [links.index(mirror_link(link)) for link in links]

    def frames(R: np.ndarray | None) -> np.ndarray | None:
        return None if R is None else MIRROR @ R[..., order, :, :] @ MIRROR

    def points(p: np.ndarray | None) -> np.ndarray | None:
        return None if p is None else p[..., order, :] @ MIRROR

    return SourceMotion(
        links=links,
        positions=points(motion.positions),
        orientations=frames(motion.orientations),
        fps=motion.fps,
        frames_match_model=motion.frames_match_model,
        source=f"{motion.source}{MIRRORED_SOURCE}",
        rest_positions=points(motion.rest_positions),
        rest_orientations=frames(motion.rest_orientations),
        joints=None if motion.joints is None else tuple(motion.joints[i] for i in order),
    )


@dataclass(frozen=True)
class Retargeted:
    """Joint states ``s (T, n)`` (the model's joint order) and base poses ``(T, 4, 4)`` at the
    recording's frames, with the final pass's residuals per frame and mapped link."""

    s: np.ndarray
    base_pose: np.ndarray
    position_residual: np.ndarray  # (T, L) metres; NaN for merged links (no position target)
    orientation_residual: np.ndarray | None  # (T, L) radians; None without frame targets
    links: tuple[str, ...]


def _dip(direction: np.ndarray) -> np.ndarray:
    """Angle (radians) of ``(..., 3)`` directions below the horizontal."""
    return np.arctan2(-direction[..., 2], np.hypot(direction[..., 0], direction[..., 1]))


def _still_feet(motion: SourceMotion) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{side: (ankle-to-toe line (T', 3), frames (T',))}`` over the frames where that foot
    stands still (its ankle and toe both slower than :data:`FLAT_FOOT_SPEED`); sides whose toe
    the recording does not map are left out."""
    feet = {}
    for side in SIDES:
        foot, toe = f"{side}Foot", f"{side}Toe"
        if toe not in motion.links or len(motion.positions) < 2:
            continue
        ankle, tip = motion.point(foot), motion.point(toe)
        still = np.ones(len(ankle), dtype=bool)
        for point in (ankle, tip):
            speed = np.linalg.norm(np.gradient(point, axis=0), axis=-1) * motion.fps
            still &= speed < FLAT_FOOT_SPEED
        feet[side] = (tip[still] - ankle[still], np.flatnonzero(still))
    return feet


def flat_foot_dips(motion: SourceMotion) -> dict[str, np.ndarray]:
    """``{side: dips}``: the recorded ankle-to-toe line's angle below the horizontal
    (radians) in each frame where that foot stands still (:data:`FLAT_FOOT_SPEED`); sides
    whose toe the recording does not map are left out."""
    return {side: _dip(line) for side, (line, _) in _still_feet(motion).items()}


def _standing_long_enough(samples: Sequence[tuple[np.ndarray, float]]) -> bool:
    """Whether ``(frames, fps)`` samples of still feet add up to :data:`FLAT_FOOT_MIN_SECONDS`."""
    return sum(len(x) / fps for x, fps in samples) >= FLAT_FOOT_MIN_SECONDS


def flat_foot_offsets(motions: Sequence[SourceMotion]) -> dict[str, np.ndarray]:
    """``{link: (3, 3)}``: the constant rotation from each recorded foot and toe segment's
    frame to the model's link frame (``R_model = R_recorded @ offset``, step 3), for one or
    several clips of one skeleton. A foot that stands still stands flat, toes too, heading
    along its ankle-to-toe line, where the model's foot and toe frames are the world's turned
    about the vertical; the offset is the chordal median of ``R_recordedᵀ Rz(heading)`` over
    those frames. Positions cannot see the foot's roll about that line, so the clip's own
    chordal median of step 2 (which is what other segments use) leaves it to the IK's null
    space: Bandai walks came in with the stance foot rolled onto its edge by 28–34 deg, a
    standing clip of the same actor by 0–5. A side with less than
    :data:`FLAT_FOOT_MIN_SECONDS` of standing in all of them is left out (step 2 then gives
    its offsets)."""
    feet = [(motion, _still_feet(motion)) for motion in motions]
    offsets = {}
    for side in SIDES:
        links = [f"{side}Foot", f"{side}Toe"]
        samples: dict[str, list[np.ndarray]] = {link: [] for link in links}
        time = []
        for motion, still in feet:
            if side not in still:
                continue
            line, frames = still[side]
            flat = rot_z(np.arctan2(line[:, 1], line[:, 0]))
            for link in links:
                recorded = motion.orientations[frames, motion.links.index(link)]
                samples[link].append(np.swapaxes(recorded, -1, -2) @ flat)
            time.append((frames, motion.fps))
        if _standing_long_enough(time):
            offsets.update({link: chordal_median(np.concatenate(samples[link])) for link in links})
    return offsets


def toe_raise(model: KinematicModel, motions: Sequence[SourceMotion]) -> dict[str, float]:
    """``{side: radians}`` by which to raise the ankle-to-toe directions of ``motions`` (one
    or several clips of one skeleton): the median of their :func:`flat_foot_dips` minus the
    model's own dip at rest, where its feet are flat. A side with less than
    :data:`FLAT_FOOT_MIN_SECONDS` of standing in all of them is not raised."""
    dips = [(flat_foot_dips(motion), motion.fps) for motion in motions]
    raised = {}
    for side in SIDES:
        found = [(d[side], fps) for d, fps in dips if side in d]
        if not _standing_long_enough(found):
            continue
        samples = np.concatenate([x for x, _ in found])
        rest = model.forward_kinematics(
            [f"{side}Foot", f"{side}Toe"], np.eye(4), np.zeros(model.dofs)
        )
        raised[side] = float(np.median(samples) - _dip(rest[1, :3, 3] - rest[0, :3, 3]))
    return raised


def _raised(direction: np.ndarray, angle: float) -> np.ndarray:
    """``(T, 3)`` directions turned up by ``angle`` about their own horizontal normal (a
    vertical direction, which has none, is kept)."""
    axis = np.cross(direction, [0.0, 0.0, 1.0])
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = np.divide(axis, norm, out=np.zeros_like(axis), where=norm > 1e-9)
    turned = direction * np.cos(angle) + np.cross(axis, direction) * np.sin(angle)
    return np.where(norm > 1e-9, turned, direction)


def _mapped_parent(link: str, mapped: Sequence[str]) -> str:
    parent = MODEL_PARENT[link]
    while parent not in mapped:
        parent = MODEL_PARENT[parent]
    return parent


@dataclass(frozen=True)
class Placement:
    """Where each mapped link's joint is (step 0): ``parent[link]`` is the nearest mapped
    ancestor whose joint has a place of its own (the link the target is built from) and
    ``merged`` the links whose joint sits at their mapped parent's place in every frame."""

    parent: Mapping[str, str]
    merged: frozenset[str]


def placement(motion: SourceMotion) -> Placement:
    """Step 0: which mapped joints coincide with their mapped parent's (closer than
    :data:`COINCIDENT_M` in every frame, or in the rest pose for a recording without frames).

    Raises :class:`~pinkp.errors.RecordingError` naming the required segments
    (:data:`~pinkp.mocap.skeletons.REQUIRED_LINKS`) that coincide with their parent, which
    cannot be placed, and how to pass a joint map instead.
    """
    links = motion.links
    points = motion.positions if len(motion.positions) else motion.rest_positions
    anchor = {links[0]: links[0]}
    parent, merged = {}, set()
    for i, link in enumerate(links[1:], start=1):
        mapped = _mapped_parent(link, links)
        place = anchor[mapped]
        if points is not None and len(points):
            gap = np.linalg.norm(points[..., i, :] - points[..., links.index(place), :], axis=-1)
            if np.max(gap) < COINCIDENT_M:
                merged.add(link)
                anchor[link] = place
                parent[link] = place
                continue
        anchor[link] = link
        parent[link] = place
    stuck = [link for link in REQUIRED_LINKS if link in merged]
    if stuck:
        pairs = "; ".join(
            f"{motion.joint(link)} is at the place of {motion.joint(parent[link])}"
            for link in stuck
        )
        raise RecordingError(
            f"{motion.source}: cannot place the model segments {', '.join(stuck)}: {pairs} "
            f"in every frame; {joint_map_hint()}"
        )
    return Placement(parent=parent, merged=frozenset(merged))


def scaled_targets(
    model: KinematicModel, motion: SourceMotion, raise_toes: Mapping[str, float] | None = None
) -> np.ndarray:
    """Step 1: ``(T, L, 3)`` targets with the model's segment lengths and the recording's
    segment directions (links ordered parents first, as :class:`SourceMotion` holds them),
    the toes' raised by ``raise_toes`` (``{side: radians}``, from :func:`toe_raise`), the
    pelvis and hips the model's own (:func:`_pelvis_targets`). A merged link
    (:func:`placement`) gets its place's target, which the IK weighs by 0."""
    raise_toes = raise_toes or {}
    places = placement(motion)
    rest = model.forward_kinematics(list(motion.links), np.eye(4), np.zeros(model.dofs))[..., :3, 3]
    model_legs = np.mean(
        [
            np.linalg.norm(rest[motion.links.index(a)] - rest[motion.links.index(b)])
            + np.linalg.norm(rest[motion.links.index(b)] - rest[motion.links.index(c)])
            for a, b, c in _LEGS
        ]
    )
    targets = np.empty_like(motion.positions)
    ratio = model_legs / motion.leg_length()
    hips = [motion.links.index(f"{side}UpperLeg") for side in SIDES]
    targets[:, [0, *hips]] = _pelvis_targets(rest, motion, places, ratio)
    for i, link in enumerate(motion.links[1:], start=1):
        j = motion.links.index(places.parent[link])
        if i in hips:
            continue
        if link in places.merged:
            # No position target (weight 0 in the IK); a finite value all the same.
            targets[:, i] = targets[:, j]
            continue
        direction = motion.positions[:, i] - motion.positions[:, j]
        norm = np.linalg.norm(direction, axis=-1, keepdims=True)
        if np.any(norm < 1e-9):
            frame = int(np.argmax(norm[:, 0] < 1e-9))
            raise RecordingError(
                f"{motion.source}: the joints of {motion.joint(link)} and "
                f"{motion.joint(motion.links[j])} coincide in frame {frame} (not in every "
                f"frame), so {link} has no direction there; {joint_map_hint()}"
            )
        direction = direction / norm
        side = link.removesuffix("Toe")
        if side != link and side in raise_toes:
            direction = _raised(direction, raise_toes[side])
        targets[:, i] = targets[:, j] + np.linalg.norm(rest[i] - rest[j]) * direction
    return targets


def _pelvis_targets(
    rest: np.ndarray, motion: SourceMotion, places: Placement, ratio: float
) -> np.ndarray:
    """``(T, 3, 3)``: the targets of the pelvis and of the left and right hips (step 1).

    Where a skeleton puts its pelvis joint is a convention (CMU's ``Hips`` is 10 cm above the
    midpoint of its hip joints, GAMES-105's 5, Bandai's 2, Xsens' 0.1), and the model's hips
    cannot reach hip targets hung from it along the recorded directions: the IK's compromise
    straightens CMU's knees by 5 degrees. So the recorded hip joints' midpoint, scaled like
    the root, carries the model's own pelvis (its hips and origin about their midpoint),
    turned with the recorded pelvis: the hip axis, and the trunk (the first placed spine
    joint) for up.
    """
    links = motion.links
    left, right = (motion.point(f"{side}UpperLeg") for side in SIDES)
    y = left - right
    width = np.linalg.norm(y, axis=-1, keepdims=True)
    if np.any(width < 1e-9):
        raise RecordingError(
            f"{motion.source}: the hip joints {motion.joint('LeftUpperLeg')} and "
            f"{motion.joint('RightUpperLeg')} coincide in frame {int(np.argmin(width))}"
        )
    y = y / width
    spine = ("L5", "L3", "T12", "T8", "Neck", "Head")
    trunk = next((k for k in spine if k in links and k not in places.merged), None)
    up = motion.point(trunk) - motion.positions[:, 0] if trunk else np.array([0.0, 0.0, 1.0])
    z = up - y * np.sum(up * y, -1, keepdims=True)
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    pelvis = np.stack([np.cross(y, z), y, z], axis=-1)
    own = rest[[0, links.index("LeftUpperLeg"), links.index("RightUpperLeg")]]
    middle = 0.5 * (left + right) * ratio
    return middle[:, None] + np.einsum("tij,kj->tki", pelvis, own - 0.5 * (own[1] + own[2]))


def _initial_base(
    targets: np.ndarray, links: Sequence[str], merged: frozenset[str] = frozenset()
) -> np.ndarray:
    """A base pose for the first frame from the hips and the trunk (placed links only), so
    IK starts close."""
    p = {link: targets[0, i] for i, link in enumerate(links) if link not in merged}
    left = p["LeftUpperLeg"] - p["RightUpperLeg"]
    up = next((p[k] for k in ("T8", "Neck", "Head", "L3") if k in p), p["Pelvis"] + [0, 0, 1])
    y = left / np.linalg.norm(left)
    z = up - p["Pelvis"]
    z = z - y * (z @ y)
    z /= np.linalg.norm(z)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    pose[:3, 3] = p["Pelvis"]
    return pose


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``a`` onto direction ``b``."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-9:  # opposite: any axis normal to a
        normal = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return exp_so3(np.pi * normal / np.linalg.norm(normal))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def _rest_offsets(model_rest: np.ndarray, motion: SourceMotion) -> dict[int, np.ndarray]:
    """``{link index: offset}`` read off the recording's rest pose (step 3), or ``{}`` when
    the rest pose does not stand like the model's T-pose (legs and spine within
    :data:`REST_TOLERANCE_DEG`; Bandai's rest pose, every bone along one axis, does not).

    The rest pose is turned to face +x (ψ from the hips). Each segment is taken to be the
    model's T-pose segment swung, without twist, onto its rest-pose bone direction (``Q``,
    the identity for a T-pose; a rotation about the forward axis for A-pose arms), so
    ``R_model = R_recorded @ offset`` with ``offset = R_restᵀ Q Rz(ψ)``. A segment with no
    mapped bone of its own (hand, toe, head) swings with the bone that carries it. Bones run
    between placed joints (:func:`placement`): a merged segment's bone is the one from its
    place to its first placed child (CMU's collar: ``Chest2`` to the shoulder joint), a merged
    segment without one swings with the segment whose place it shares.
    """
    if motion.rest_positions is None or motion.rest_orientations is None:
        return {}
    links, rest = motion.links, motion.rest_positions
    places = placement(motion)
    left = rest[links.index("LeftUpperLeg")] - rest[links.index("RightUpperLeg")]
    if np.hypot(left[0], left[1]) < 0.9 * np.linalg.norm(left):
        return {}  # hips not side by side: not a standing rest pose
    psi = np.arctan2(-left[0], left[1])  # Rz(ψ) takes +y (model left) onto ``left``
    c, s = np.cos(psi), np.sin(psi)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    legs = ("UpperLeg", "LowerLeg", "Foot")
    own, carried, standing = {}, {0: np.eye(3)}, True
    # Children in map order: a trunk link's spine child comes before its sided children.
    for j, link in enumerate(links[1:], start=1):
        if link in places.merged:
            continue
        i = links.index(places.parent[link])
        recorded, expected = rest[j] - rest[i], Rz @ (model_rest[j] - model_rest[i])
        if min(np.linalg.norm(recorded), np.linalg.norm(expected)) < 1e-9:
            return {}
        swing = _swing(expected, recorded)
        if links[i].endswith(legs) or (links[i] == "Pelvis" and not link.endswith(legs)):
            standing &= rotation_angle(swing) <= np.radians(REST_TOLERANCE_DEG)
        between = _mapped_parent(link, links)
        while between in places.merged:
            own.setdefault(links.index(between), swing)
            between = _mapped_parent(between, links)
        own.setdefault(i, swing)
        carried[j] = swing
    if not standing:
        return {}

    def segment(i: int) -> np.ndarray:
        if i in own:
            return own[i]
        if i in carried:
            return carried[i]
        return segment(links.index(places.parent[links[i]]))  # merged, with no bone

    return {i: motion.rest_orientations[i].T @ segment(i) @ Rz for i in range(len(links))}


def retarget(
    model: KinematicModel,
    motion: SourceMotion,
    raise_toes: Mapping[str, float] | None = None,
    max_iterations: int = 30,
    foot_offsets: Mapping[str, np.ndarray] | None = None,
) -> Retargeted:
    """Steps 1-3 of the module docstring for one recording. ``raise_toes`` and
    ``foot_offsets`` default to :func:`toe_raise` and :func:`flat_foot_offsets` of this
    recording alone; an importer of several clips of one skeleton passes those of all of them
    (a running clip has no foot standing still)."""
    if raise_toes is None:
        raise_toes = toe_raise(model, [motion])
    links = list(motion.links)
    places = placement(motion)
    targets = scaled_targets(model, motion, raise_toes)
    weights = np.array(
        [0.0 if link in places.merged else POSITION_WEIGHTS.get(link, 1.0) for link in links]
    )
    base0 = _initial_base(targets, links, places.merged)
    common = dict(
        position_weights=weights,
        initial_base_pose=base0,
        max_iterations=max_iterations,
    )
    if motion.frames_match_model:
        orientations = motion.orientations
    else:
        first = model.inverse_kinematics(links, positions=targets, **common)
        R_model = model.forward_kinematics(links, first.base_pose, first.s)[..., :3, :3]
        model_rest = model.forward_kinematics(links, np.eye(4), np.zeros(model.dofs))
        from_rest = _rest_offsets(model_rest[..., :3, 3], motion)
        if not from_rest:
            if foot_offsets is None:
                foot_offsets = flat_foot_offsets([motion])
            from_rest = {links.index(link): offset for link, offset in foot_offsets.items()}
        offsets = np.stack(
            [
                from_rest.get(i)
                if i in from_rest
                else chordal_median(np.swapaxes(motion.orientations[:, i], -1, -2) @ R_model[:, i])
                for i in range(len(links))
            ]
        )
        orientations = motion.orientations @ offsets
        common["initial_s"] = first.s[0]
        common["initial_base_pose"] = first.base_pose[0]
    result = model.inverse_kinematics(
        links,
        positions=targets,
        orientations=orientations,
        orientation_weights=ORIENTATION_WEIGHT,
        **common,
    )
    position_residual = np.array(result.position_residual, dtype=np.float64)
    position_residual[:, [links.index(link) for link in places.merged]] = np.nan
    return Retargeted(
        s=result.s,
        base_pose=result.base_pose,
        position_residual=position_residual,
        orientation_residual=result.orientation_residual,
        links=motion.links,
    )
