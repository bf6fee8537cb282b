"""The pelvis path and the legs that follow it.

The feet's footprints come first (:func:`footprints`): where the foot-pinned base of
:func:`pinkp.synth.locomotion.place_base` puts each planted foot, averaged over its stance,
flat on the floor and rolling over its heel or ball as the gait shapes pitch it. The pelvis
then goes where the body's centre of mass takes it over them (:func:`pelvis_path`):
horizontally the centre of mass is a linear inverted pendulum over the centre of pressure and
the pelvis moves against it as the limbs swing; vertically the pelvis rides the arc the
stance leg gives it. A run goes with the foot-pinned base horizontally, sinks in each stance
and flies between stances (a ballistic arc). The leg joints are solved by inverse kinematics
onto the footprints (:func:`adapt_legs`), so the legs adapt to the pelvis, not the other way
round.

Targets per frame: the pose of each Foot link (position and orientation, so the foot pitch of
the textbook gait shapes is kept) and, with a tiny weight, the orientations of each LowerLeg
and UpperLeg: a leg has nine rotations for the foot's six coordinates, and the thigh and shank
orientations of the textbook shapes fix the other three (hip and knee rotation, knee varus:
the leg's swivel, and how its axial rotation splits between hip and knee, which a nearly
straight knee leaves undetermined). The nominal joint angles are the initial guess; the solver
is warm-started over time.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch
from scipy.signal import lfilter, lfilter_zi
from scipy.special import logsumexp

from pinkp.body import GRAVITY
from pinkp.dataset import schema
from pinkp.kinematics import KinematicModel
from pinkp.rotations import rot_x, rot_y, rot_z
from pinkp.synth.smooth import smoothstep
from pinkp.synth.trajectory import lowpass

FEET = ("LeftFoot", "RightFoot")
SHANKS = ("LeftLowerLeg", "RightLowerLeg")
THIGHS = ("LeftUpperLeg", "RightUpperLeg")
#: Low-pass cutoff (Hz) below which the centre of mass follows the foot-pinned base rather than
#: the pendulum (:func:`pelvis_path`): below the stride frequency (0.6–1.1 Hz over the tasks),
#: so the within-stride lurching of the pinned base goes, while starts, stops and turns (ramps
#: of 0.8–2 s) stay.
PROGRESSION_CUTOFF = 0.4
#: The body's segments for its centre of mass: (proximal link, distal link, share of the body
#: mass, position of the segment's centre from the proximal towards the distal link origin),
#: after de Leva (J Biomech 29:1223, 1996; male adults). The trunk is put at T12 and the head
#: at its joint: they move with the pelvis; what matters is how the limbs swing.
SEGMENTS = (
    ("T12", "T12", 0.4346, 0.0),
    ("Head", "Head", 0.0694, 0.0),
    *(
        (side + proximal, side + distal, mass, along)
        for side in ("Left", "Right")
        for proximal, distal, mass, along in (
            ("UpperArm", "ForeArm", 0.0271, 0.5772),
            ("ForeArm", "Hand", 0.0162, 0.4574),
            ("Hand", "Hand", 0.0061, 0.0),
            ("UpperLeg", "LowerLeg", 0.1416, 0.4095),
            ("LowerLeg", "Foot", 0.0433, 0.4459),
            ("Foot", "Toe", 0.0137, 0.5),
        )
    ),
)
#: The straightest knee (rad) the pelvis height asks of a leg on or near the ground: a walking
#: knee is at about 5 deg at initial contact and in terminal stance (Perry & Burnfield 2010), a
#: standing one from locked straight to a few degrees (retargeted real standing: 0–5). It keeps
#: the legs just off full extension, where the IK would lose them.
KNEE_MIN = 2.0 * np.pi / 180
#: Softness (m) of the minimum that keeps the pelvis within the legs' reach. Near full
#: extension a millimetre of hip height is several degrees of knee flexion, and a soft minimum
#: of two nearly equal heights lies ``softness * ln 2`` below both (a standing person's nominal
#: and straightest legs): at 5 mm that bent the standing knees by about 8 deg more than asked;
#: the corners it rounds at heel strike are rounded by :data:`VERTICAL_CUTOFF` too.
HEIGHT_SOFTNESS = 0.0005
#: Low-pass cutoff (Hz) of the pelvis height: it keeps the vault over each step (about 2 Hz)
#: and rounds off the corners where the legs' reach takes over around heel strike (a real
#: step-to-step transition spreads over the double support, about 0.1 s). Measured on the
#: default dataset: the pelvis IMU's vertical free acceleration is then 1.9 m/s² RMS in normal
#: forward walking (imported real walking, a little faster: 2.3–2.7; benchmarks/real_motion.py
#: --statistics) and at most 3.7 in steady walking up to 1.5 m/s; at 5 Hz, subjects with long
#: steps walking fast pass 4.
VERTICAL_CUTOFF = 4.0
#: The same in a run, whose steps come at up to 3.5 Hz and whose flight arcs start and end
#: abruptly (the ground reaction force rises within a few tens of ms: Cavanagh & Lafortune,
#: J Biomech 13:397, 1980).
RUNNING_CUTOFF = 10.0
#: Low-pass cutoff (Hz) of a running pelvis's horizontal path, the foot-pinned base's
#: (:func:`pelvis_path`): below the stride frequency, so the pelvis goes at the run's speed
#: and the legs, solved by IK, carry it over the stance foot.
RUNNING_PATH_CUTOFF = 1.0
#: Share of the body on the ground (the two feet's :func:`planted`, summed) below which a
#: running pelvis is in flight.
FLIGHT_BELOW = 0.5
#: How far (m) a running pelvis sinks below the line from landing to take-off at mid-stance:
#: with the leg's angle at landing and take-off it makes the 8–10 cm of vertical excursion
#: of running (the centre of mass: 4–7 cm in stance at 3–5 m/s, Cavagna et al., J Physiol
#: 262:639, 1976; McMahon & Cheng, J Biomech 23:65, 1990) and the knee flexed by about 50 deg
#: at mid-stance (Novacheck 1998: 45 jogging).
RUN_COMPRESSION = 0.03
#: Longest stance (s) of a run: a running foot is on the ground for 0.15–0.3 s (Cavanagh &
#: Kram 1989).
RUN_STANCE_LONGEST = 0.5
#: Foot pitch (the z component of the foot's forward axis) over which the pivot of a planted
#: foot passes from the heel (toes up) to the ball (heel off).
PIVOT_SCALE = 0.03
#: Stance weights at which a foot starts to be planted and is fully planted (:func:`planted`),
#: on a log scale: from terminal swing to loading response (and back from pre-swing to initial
#: swing), about 150 ms at the normal cadence, so the hand-over stays below the 8 Hz of
#: :data:`pinkp.synth.generate.SMOOTHING_CUTOFF`.
PLANT_FROM, PLANT_FULL = 1e-3, 0.3
#: Foot pitch (rad) within which a planted foot lies flat (a smooth dead zone): the nominal
#: gait shapes tilt the foot by a few degrees in mid-stance, where a real foot is flat on the
#: floor (foot flat from about 8 to 30 % of the cycle: Perry & Burnfield 2010).
FLAT_PITCH = 3.0 * np.pi / 180
#: Softness (m) of the floor under a swinging foot: it keeps the swing height it has under the
#: foot-pinned base (where that base lets a toe-off dip below the floor, it stays on top).
CLEARANCE_SOFTNESS = 0.01
#: Weight of the shank- and thigh-orientation targets relative to the feet's (squared radians
#: vs squared metres and radians): enough to fix the leg's redundant rotations, too small to
#: pull a foot.
SEGMENT_WEIGHT = 1e-3
#: Distance (rad) from a joint limit at which :func:`within_limits` starts to bend.
LIMIT_KNEE = 5.0 * np.pi / 180
#: Distance (rad) that :func:`fit_limits` keeps from a joint limit.
LIMIT_MARGIN = 1e-6
#: Pull towards the previous frame's solution; tiny, so the solved legs do not lag.
REGULARIZATION = 1e-4


def _heading(R: np.ndarray) -> np.ndarray:
    """Heading (rad, unwrapped) of feet with rotations ``R (T, 3, 3)``: the yaw of their
    lateral axis, which pitching the foot (steeply at toe-off) leaves alone."""
    return np.unwrap(np.arctan2(-R[:, 0, 1], R[:, 1, 1]))


def sole_points(model: KinematicModel) -> tuple[np.ndarray, np.ndarray]:
    """Heel and ball of the sole in the Foot frame: under the ankle and at the ball joint
    (the Xsens ball joint, the Toe origin, lies on the sole)."""
    T = model.forward_kinematics(["LeftFoot", "LeftToe"], np.eye(4), np.zeros(model.dofs))
    ball = np.linalg.solve(T[0], T[1])[:3, 3]
    return np.array([0.0, 0.0, ball[2]]), np.array([ball[0], 0.0, ball[2]])


def footprint_path(values: np.ndarray, contact: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``values (T, k)`` held at their mean over each contact run (a footprint), weighted by
    ``weights (T,)``, and carried from one footprint to the next across each gap (swing)
    along a quintic smooth step, the minimum-jerk profile of a point-to-point movement (Flash
    & Hogan, J Neurosci 5:1688, 1985); before the first and after the last run, the nearest
    footprint."""
    count = len(contact)
    run = np.cumsum(np.diff(contact.astype(int), prepend=0) == 1)  # runs so far
    if run[-1] == 0:  # never on the ground: the nominal path
        return values.copy()
    runs = run * contact
    total = np.bincount(runs, weights=weights, minlength=run[-1] + 1)
    means = np.stack([np.bincount(runs, weights=weights * v) for v in values.T], -1)
    means = means / np.maximum(total, 1e-12)[:, None]
    frame = np.arange(count)
    last_on = np.maximum.accumulate(np.where(contact, frame, -1))
    next_on = np.minimum.accumulate(np.where(contact, frame, count)[::-1])[::-1]
    inside = (~contact) & (last_on >= 0) & (next_on < count)
    progress = np.zeros(count)
    progress[inside] = (frame - last_on)[inside] / (next_on - last_on)[inside]
    before = np.clip(run, 1, None)  # the run a gap follows (or the first run)
    after = np.clip(run + ~contact, 1, run[-1])  # the run a gap leads to (or the last)
    blend = smoothstep(torch.as_tensor(progress)).numpy()[:, None]
    return (1 - blend) * means[before] + blend * means[after]


def rolling_foot(R: np.ndarray, sole) -> np.ndarray:
    """The point ``(T, 3)`` of the sole (Foot frame) that a planted foot with the orientation
    ``R (T, 3, 3)`` rolls over: the heel while the toes are up, the ball once the heel is off
    (smoothly, over :data:`PIVOT_SCALE` of foot pitch)."""
    heel, ball = sole
    toes_down = 0.5 - 0.5 * np.tanh(R[:, 2, 0] / PIVOT_SCALE)
    return heel + toes_down[:, None] * (ball - heel)


def planted(contact: np.ndarray) -> np.ndarray:
    """How firmly each foot stays on its footprint, ``(T, 2)`` in [0, 1], from how much it is
    on the ground (walking: its stance weight): 0 in swing, 1 from :data:`PLANT_FULL` (C2 in
    the log of ``contact``)."""
    ramp = np.log(np.maximum(contact, 1e-300) / PLANT_FROM) / np.log(PLANT_FULL / PLANT_FROM)
    return smoothstep(torch.as_tensor(ramp)).numpy()


def _planted_tilt(R: np.ndarray, plant: np.ndarray) -> np.ndarray:
    """A foot's rotation ``R (T, 3, 3)`` without heading (roll, then pitch about the foot's
    lateral axis) as it is on the ground, by how firmly it is planted: flat across (the
    nominal roll is the subtalar joint's, which the shank takes up on a foot that is down)
    and flat along within :data:`FLAT_PITCH`, so it rolls over the heel and the ball only."""
    roll = np.arcsin(np.clip(R[:, 2, 1], -1.0, 1.0))
    pitch = np.arctan2(-R[:, 2, 0], R[:, 2, 2])
    pitch = pitch - plant * FLAT_PITCH * np.tanh(pitch / FLAT_PITCH)
    return rot_x((1 - plant) * roll) @ rot_y(pitch)


def _soft_positive(x: np.ndarray, softness: float) -> np.ndarray:
    """A smooth ``max(x, 0)`` (softplus), within ``0.7 softness`` of it."""
    return softness * np.logaddexp(0.0, x / softness)


@dataclass(frozen=True)
class Footprints:
    """Where the feet go, ``(T, 2, ...)`` for the left and right foot (:func:`footprints`)."""

    pose: np.ndarray  # (T, 2, 4, 4) the Foot link's world pose while planted
    pivot: np.ndarray  # (T, 2, 3) the point on the floor it rolls over (its centre of pressure)
    swing: np.ndarray  # (T, 2) height (m) of its origin above the planted pose's in swing
    plant: np.ndarray  # (T, 2) how firmly it is planted (:func:`planted`)
    free: np.ndarray  # (T,) how much the gait is a run: a foot in the air goes with the legs

    def __getitem__(self, frames) -> Footprints:
        """The footprints at ``frames`` (an index or slice of time)."""
        return Footprints(*(getattr(self, f.name)[frames] for f in fields(self)))


def footprints(model: KinematicModel, s, pinned, weights, contact, running) -> Footprints:
    """The feet's footprints under the foot-pinned base ``pinned``: a planted foot stays where
    that base put it, averaged over the stance, with its heading, flat on the floor
    (:func:`_planted_tilt`) but for the nominal pitch of the joint angles ``s`` with which it
    rolls over heel or ball (:func:`rolling_foot`); between
    stances the footprint is carried to the next one and the heading turns with it
    (:func:`footprint_path`: a person turning re-aims the foot in swing). A swinging foot
    keeps its height under the foot-pinned base, above the floor
    (:data:`CLEARANCE_SOFTNESS`); in a run it goes with the legs (:func:`foot_targets`).
    ``weights``: stance weights ``(T, 2)``; ``contact (T, 2)``: how much each foot is on the
    ground (:func:`planted`); ``running (T,)``: how much the gait is a run."""
    placed = model.forward_kinematics(list(FEET), pinned, s)
    plant, sole = planted(contact), sole_points(model)
    pose, pivot, swing = placed.copy(), np.zeros((len(s), 2, 3)), np.zeros((len(s), 2))
    for f in range(len(FEET)):
        R = placed[:, f, :3, :3]
        # Averaged by stance weight: where the foot is while it carries the body, not where
        # the foot-pinned base lets it slide as the weight comes and goes.
        nominal = np.c_[placed[:, f, :2, 3], _heading(R)]
        footprint = footprint_path(nominal, plant[:, f] > 0.5, weights[:, f])
        flat = rot_z(footprint[:, 2])
        rotation = flat @ _planted_tilt(rot_z(-_heading(R)) @ R, plant[:, f])
        sole_point = rolling_foot(rotation, sole)
        # The pivot is where the sole point is when the foot is flat on the floor (z = 0).
        pivot[:, f, :2] = footprint[:, :2] + np.einsum("tij,tj->ti", flat, sole_point)[:, :2]
        pose[:, f, :3, :3] = rotation
        pose[:, f, :3, 3] = pivot[:, f] - np.einsum("tij,tj->ti", rotation, sole_point)
        swing[:, f] = _soft_positive(placed[:, f, 2, 3] - pose[:, f, 2, 3], CLEARANCE_SOFTNESS)
    return Footprints(pose, pivot, swing, plant, np.asarray(running, dtype=np.float64))


def foot_targets(model: KinematicModel, s, pose, feet: Footprints) -> np.ndarray:
    """World poses ``(T, 6, 4, 4)`` of the feet, shanks and thighs for the legs under the base
    poses ``pose``: a planted foot on its footprint (:func:`footprints`); a swinging one keeps
    its nominal place relative to the pelvis horizontally (the joint angles ``s`` under
    ``pose``), its swing height and the footprints' heading; in a run (``feet.free``) its
    nominal height under the pelvis too, above the floor, so both feet leave the ground in
    flight. The shank and thigh targets are nominal, turned with the foot."""
    targets = model.forward_kinematics([*FEET, *SHANKS, *THIGHS], pose, s)
    weight = feet.plant[..., None]
    held = feet.pose[..., :3, 3]
    targets[:, :2, :2, 3] = weight * held[..., :2] + (1 - weight) * targets[:, :2, :2, 3]
    flying = _soft_positive(targets[:, :2, 2, 3] - held[..., 2], CLEARANCE_SOFTNESS)
    free = feet.free[:, None]
    lift = (1 - free) * feet.swing + free * flying
    targets[:, :2, 2, 3] = held[..., 2] + (1 - feet.plant) * lift
    for f in range(len(FEET)):
        # A foot turned away from its nominal heading turns the whole leg with it: the hip
        # takes up the turn, not the knee (whose axial rotation the segment targets would
        # otherwise leave to it, up to its limits).
        turn = rot_z(_heading(feet.pose[:, f, :3, :3]) - _heading(targets[:, f, :3, :3]))
        for segment in (2 + f, 4 + f):
            targets[:, segment, :3, :3] = turn @ targets[:, segment, :3, :3]
    targets[:, :2, :3, :3] = feet.pose[..., :3, :3]
    return targets


def body_centre(model: KinematicModel, pose: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The whole-body centre of mass ``(T, 3)`` of the person with base poses ``pose`` and
    joint angles ``s``, from the segments of :data:`SEGMENTS`."""
    links = list(dict.fromkeys(name for segment in SEGMENTS for name in segment[:2]))
    origin = model.forward_kinematics(links, pose, s)[..., :3, 3]
    index = {name: i for i, name in enumerate(links)}
    centre = np.zeros((len(s), 3))
    for proximal, distal, mass, along in SEGMENTS:
        a, b = origin[:, index[proximal]], origin[:, index[distal]]
        centre += mass * (a + along * (b - a))
    return centre


def pendulum(cop: np.ndarray, height: float, fps: float) -> np.ndarray:
    """The horizontal path ``(T, 2)`` of a linear inverted pendulum of ``height`` (m) over the
    centre of pressure ``cop (T, 2)``: the bounded solution of ``ẍ = ω² (x - c)``,
    ``ω² = g / height`` (Kajita et al., IROS 2001; Hof et al., J Biomech 38:1, 2005), which
    is the convolution of ``c`` with ``(ω/2) exp(-ω|t|)``: here a first-order recursive filter
    run forwards and backwards."""
    decay = np.exp(-np.sqrt(-GRAVITY[2] / height) / fps)
    b, a = [1 - decay], [1, -decay]

    def causal(x):  # started at rest on the first sample
        return lfilter(b, a, x, axis=0, zi=lfilter_zi(b, a)[:, None] * x[:1])[0]

    forward, backward = causal(cop), causal(cop[::-1])[::-1]
    # Both passes count the sample itself: the symmetric kernel decay^|k| (1 - decay) / (1 + decay).
    return (forward + backward - (1 - decay) * cop) / (1 + decay)


def _leg_lengths(model: KinematicModel) -> tuple[float, float]:
    """Lengths (m) of the thigh (hip to knee) and the shank (knee to ankle)."""
    T = model.forward_kinematics([THIGHS[0], SHANKS[0], FEET[0]], np.eye(4), np.zeros(model.dofs))
    return tuple(float(np.linalg.norm(T[i + 1, :3, 3] - T[i, :3, 3])) for i in range(2))


def leg_heights(model: KinematicModel, s, pose, feet: Footprints):
    """Base heights ``(T, 2)`` over each foot's target (:func:`foot_targets`) with the base at
    the horizontal positions and rotations of ``pose``: where the leg puts the hip with its
    nominal knee flexion (the joint angles ``s``), and at its straightest (:data:`KNEE_MIN`)."""
    level = pose.copy()
    level[:, 2, 3] = 0.0
    T = model.forward_kinematics([*THIGHS, *FEET], level, s)
    hip = T[:, :2, :3, 3]
    target = foot_targets(model, s, level, feet)[:, :2, :3, 3]
    across = np.linalg.norm(hip[..., :2] - target[..., :2], axis=-1)

    def height(length):  # of the base when the hips are ``length`` from the ankles
        return target[..., 2] + np.sqrt(np.maximum(length**2 - across**2, 0.0)) - hip[..., 2]

    thigh, shank = _leg_lengths(model)
    longest = np.sqrt(thigh**2 + shank**2 + 2 * thigh * shank * np.cos(KNEE_MIN))
    return height(np.linalg.norm(hip - T[:, 2:, :3, 3], axis=-1)), height(longest)


def walking_height(nominal: np.ndarray, straightest: np.ndarray, weights) -> np.ndarray:
    """Base heights ``(T,)`` of a walk from the legs' heights (:func:`leg_heights`): where the
    stance legs put the hips (weighted by the stance ``weights``), which makes the pelvis
    vault over the stance leg (the inverted pendulum) and sink in loading response (the stance
    knee flexion of Saunders et al., J Bone Joint Surg 35:543, 1953); but never so high that a
    leg, planted or about to land, needs a knee straighter than :data:`KNEE_MIN` (a smooth
    minimum, :data:`HEIGHT_SOFTNESS`). So the pelvis is lowest in double support, with both
    legs long."""
    heights = np.c_[(weights * nominal).sum(-1), straightest]
    return -HEIGHT_SOFTNESS * logsumexp(-heights / HEIGHT_SOFTNESS, axis=-1)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of ``True`` in ``mask (T,)``."""
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def running_height(nominal: np.ndarray, plant: np.ndarray, fps: float) -> np.ndarray:
    """Base heights ``(T,)`` of a run from the legs' nominal heights (:func:`leg_heights`):
    a stance (at least :data:`FLIGHT_BELOW` of the body planted) lands and takes off where the
    planted leg's nominal angles put the hips, nearly straight, and sinks by
    :data:`RUN_COMPRESSION` (a half sine) in between, the leg's spring; a flight is a
    ballistic arc, free fall from take-off to landing. Only stances shorter than
    :data:`RUN_STANCE_LONGEST` are runs' (longer ones are the walking of a transition)."""
    share = plant.sum(-1)
    height = (plant * nominal).sum(-1) / np.maximum(share, 1e-12)
    ground = share >= FLIGHT_BELOW
    end = len(height)
    for start, stop in _runs(ground):
        if stop - start < 2 or stop - start > RUN_STANCE_LONGEST * fps or start == 0 or stop == end:
            continue
        u = np.linspace(0.0, 1.0, stop - start)
        line = height[start] + (height[stop - 1] - height[start]) * u
        height[start:stop] = line - RUN_COMPRESSION * np.sin(np.pi * u)
    for start, stop in _runs(~ground):
        if start == 0 or stop == end:  # no take-off or no landing within the clip
            continue
        t = np.arange(start - 1, stop + 1) / fps
        t0, t1 = t[0], t[-1]
        line = height[start - 1] + (height[stop] - height[start - 1]) * (t - t0) / (t1 - t0)
        height[start - 1 : stop + 1] = line - 0.5 * GRAVITY[2] * (t - t0) * (t1 - t)
    return height


def pelvis_path(model, s, body, pinned, feet: Footprints, weights, sway, fps: float) -> np.ndarray:
    """Base poses ``(T, 4, 4)``: the orientation of the foot-pinned poses ``pinned``;
    horizontally, the base where the body's centre of mass (:func:`body_centre` with the
    joint angles ``body``) follows a linear inverted pendulum over the feet's centre of
    pressure (:func:`pendulum`; the footprints' pivots weighted by the stance ``weights``)
    within each stride and the foot-pinned base's progression on average (below
    :data:`PROGRESSION_CUTOFF`), plus the postural ``sway (T, 2)``; vertically the height
    the legs give (:func:`walking_height`). A run (by how much the gait is one, ``feet.free``)
    goes with the foot-pinned base horizontally and at :func:`running_height` vertically."""
    pose = pinned.copy()
    cop = np.einsum("tf,tfi->ti", weights, feet.pivot[..., :2])
    # Where the centre of mass is relative to the base, as the limbs swing and the trunk turns.
    level = pinned.copy()
    level[:, :3, 3] = 0.0
    centre = body_centre(model, level, body)
    vault = pendulum(cop, (pinned[:, 2, 3] + centre[:, 2]).mean(), fps)
    # On average the centre of mass goes where the foot-pinned base carries it: the footprints
    # are placed for that progression, through starts, stops and turns.
    offset = lowpass(pinned[:, :2, 3] + centre[:, :2] - vault, fps, PROGRESSION_CUTOFF)
    pose[:, :2, 3] = vault + offset - centre[:, :2] + sway
    runs = np.any(feet.free > 0)
    if runs:
        # A run's long, fast steps leave the pendulum's path too far from the stance foot for
        # the leg to reach: the pelvis goes with the foot-pinned base, where the nominal legs
        # keep the stance foot on its footprint.
        held = lowpass(pinned[:, :2, 3], fps, RUNNING_PATH_CUTOFF) + sway
        pose[:, :2, 3] = pose[:, :2, 3] + feet.free[:, None] * (held - pose[:, :2, 3])
    nominal, straightest = leg_heights(model, s, pose, feet)
    height = lowpass(walking_height(nominal, straightest, weights), fps, VERTICAL_CUTOFF)
    if runs:
        run = lowpass(running_height(nominal, feet.plant, fps), fps, RUNNING_CUTOFF)
        height = height + feet.free * (run - height)
    pose[:, 2, 3] = height
    return pose


def within_limits(s: np.ndarray, limits: np.ndarray, margin: float = LIMIT_KNEE) -> np.ndarray:
    """``s (T, n)`` pressed smoothly into ``limits (n, 2)``: identity up to ``margin`` from a
    limit, then a tanh knee (C2) towards it. Applied before the low-pass, it rounds off the
    corners where the IK ran a joint into a limit, which the filter would ring past."""
    lo, hi = limits[:, 0] + margin, limits[:, 1] - margin
    out = np.clip(s, lo, hi)
    above, below = s > hi, s < lo
    out[above] = (hi + margin * np.tanh((s - hi) / margin))[above]
    out[below] = (lo - margin * np.tanh((lo - s) / margin))[below]
    return out


def fit_limits(s: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """``s (T, n)`` with each joint that leaves ``limits (n, 2)`` scaled about its mean until
    it fits (within :data:`LIMIT_MARGIN`): what the low-pass still rings
    past a limit after :func:`within_limits` (a fraction of a degree). A linear map keeps the
    trajectory as smooth as it was, so its derivatives stay consistent."""
    lo, hi = limits[:, 0] + LIMIT_MARGIN, limits[:, 1] - LIMIT_MARGIN
    centre = np.clip(s.mean(0), lo, hi)
    room = np.minimum((hi - centre) / np.maximum(s.max(0) - centre, 1e-12), 1.0)
    room = np.minimum((centre - lo) / np.maximum(centre - s.min(0), 1e-12), room)
    return centre + room * (s - centre)


def leg_joints(model: KinematicModel) -> np.ndarray:
    """Indices of the hip, knee and ankle rotations: the chain from the pelvis to a Foot."""
    keys = ("Hip", "Knee", "Ankle")
    return np.array([i for i, n in enumerate(model.joint_names) if any(k in n for k in keys)])


def adapt_legs(model: KinematicModel, s: np.ndarray, pose: np.ndarray, feet: Footprints):
    """Joint positions ``(T, n)``: ``s`` with the leg joints re-solved so that, with the base
    at ``pose``, the feet follow :func:`foot_targets`; and the feet's distance from their
    targets ``(T, 2)`` (m)."""
    frames = [*FEET, *SHANKS, *THIGHS]
    targets = foot_targets(model, s, pose, feet)
    guide = [SEGMENT_WEIGHT] * (len(frames) - len(FEET))
    result = model.inverse_kinematics(
        frames,
        positions=targets[..., :3, 3],
        orientations=targets[..., :3, :3],
        position_weights=np.array([1.0, 1.0, *[0.0] * len(guide)]),
        orientation_weights=np.array([1.0, 1.0, *guide]),
        base_pose=pose,
        initial_s=s[0],
        regularization=REGULARIZATION,
    )
    legs = leg_joints(model)
    out = s.copy()
    out[:, legs] = result.s[:, legs]
    return out, result.position_residual[:, : len(FEET)]


def stance_speed(model: KinematicModel, frame) -> np.ndarray:
    """``(T,)`` m/s: per frame of a stored sequence (a polars frame with the docs/design.md §4
    columns),
    the slowest of the two ankles and two balls of the feet — the point of the foot on the
    ground, whether the heel or the forefoot carries the body. The foot-contact quality measure
    of the synthetic and the imported data alike."""
    base = schema.base_columns()
    v = model.link_twist(
        ["LeftFoot", "RightFoot", "LeftToe", "RightToe"],
        schema.read_base_pose(frame),
        schema.read_block(frame, base["v"] + base["w"]),
        schema.read_block(frame, schema.joint_columns(model.joint_names, "s")),
        schema.read_block(frame, schema.joint_columns(model.joint_names, "sdot")),
    )
    return np.linalg.norm(v[..., :3], axis=-1).min(axis=-1)
