"""The pelvis path and the legs that follow it.

The pelvis follows the path a person's centre of mass would take (:func:`pelvis_path`): the
mean progression of the foot-pinned base (:func:`pinkp.data.locomotion.place_base`, low-passed
below the stride frequency) plus the inverted-pendulum excursion of the motion model. The feet
get world targets (:func:`foot_targets`): a planted foot stays on its footprint, rolling over
its heel or ball as the gait shapes pitch it; a swinging foot keeps its nominal place relative
to the pelvis. The leg joints are then solved by inverse kinematics on these targets
(:func:`adapt_legs`), so the legs adapt to the pelvis, not the other way round.

Targets per frame: the pose of each Foot link (position and orientation, so the foot pitch of
the textbook gait shapes is kept) and, with a tiny weight, the orientation of each LowerLeg:
a leg has nine rotations for the foot's six coordinates, and the shank orientation of the
textbook shapes fixes the other three (knee rotation and varus, the leg's swivel). The nominal
joint angles are the initial guess; the solver is warm-started over time.
"""

from __future__ import annotations

import numpy as np
import torch

from pinkp.data import schema
from pinkp.data.smooth import smoothstep
from pinkp.data.trajectory import lowpass
from pinkp.kinematics import KinematicModel

FEET = ("LeftFoot", "RightFoot")
SHANKS = ("LeftLowerLeg", "RightLowerLeg")
#: Low-pass cutoff (Hz) that turns the foot-pinned base into the pelvis's mean progression:
#: below the stride frequency (0.6–1.1 Hz over the tasks), so the within-stride lurching of
#: the pinned base goes, while starts, stops and turns (ramps of 0.8–2 s) stay.
PROGRESSION_CUTOFF = 0.4
#: How much lower (m) the pelvis goes than the foot-pinned base's mean height, so that the
#: stance knee keeps some flexion at the top of the inverted-pendulum arc (mid-stance knee
#: flexion of a few degrees: Perry & Burnfield 2010) and the legs reach their footprints.
PELVIS_DROP = 0.025
#: Foot pitch (the z component of the foot's forward axis) over which the pivot of a planted
#: foot passes from the heel (toes up) to the ball (heel off).
PIVOT_SCALE = 0.03
#: Stance weight at which a foot starts to be planted, and the weight range over which it
#: becomes fully planted (:func:`planted`): from late terminal swing to loading response.
PLANT_FROM, PLANT_RAMP = 0.005, 0.3
#: Softness (m) of the floor under a swinging foot: it keeps the swing height it has under the
#: foot-pinned base (where that base lets a toe-off dip below the floor, it stays on top).
CLEARANCE_SOFTNESS = 0.01
#: Weight of the shank-orientation targets relative to the feet's (squared radians vs squared
#: metres and radians): enough to fix the leg's redundant rotations, too small to pull a foot.
SHANK_WEIGHT = 1e-3
#: Distance (rad) from a joint limit at which :func:`within_limits` starts to bend.
LIMIT_KNEE = 5.0 * np.pi / 180
#: Distance (rad) that :func:`fit_limits` keeps from a joint limit.
LIMIT_MARGIN = 1e-6
#: Pull towards the previous frame's solution; tiny, so the solved legs do not lag.
REGULARIZATION = 1e-4


def pelvis_path(pinned: np.ndarray, excursion: np.ndarray, fps: float) -> np.ndarray:
    """Base poses ``(T, 4, 4)``: the orientation of the foot-pinned poses ``pinned``, their
    position low-passed to the mean progression (:data:`PROGRESSION_CUTOFF`), lowered by
    :data:`PELVIS_DROP`, plus the centre-of-mass-like ``excursion (T, 3)`` of the motion model
    (:meth:`pinkp.data.motion.MotionModel.trajectories`)."""
    pose = pinned.copy()
    pose[:, :3, 3] = lowpass(pinned[:, :3, 3], fps, PROGRESSION_CUTOFF) + excursion
    pose[:, 2, 3] -= PELVIS_DROP
    return pose


def _yaw(R: np.ndarray) -> np.ndarray:
    return np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))


def _rot_z(yaw: np.ndarray) -> np.ndarray:
    c, s, z, o = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*yaw.shape, 3, 3)


def sole_points(model: KinematicModel) -> tuple[np.ndarray, np.ndarray]:
    """Heel and ball of the sole in the Foot frame: under the ankle and at the ball joint
    (the Xsens ball joint, the Toe origin, lies on the sole)."""
    T = model.forward_kinematics(["LeftFoot", "LeftToe"], np.eye(4), np.zeros(model.dofs))
    ball = np.linalg.solve(T[0], T[1])[:3, 3]
    return np.array([0.0, 0.0, ball[2]]), np.array([ball[0], 0.0, ball[2]])


def footprint_path(values: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """``values (T, k)`` held at their mean over each contact run (a footprint), and carried
    from one footprint to the next across each gap (swing) along a quintic smooth step, the
    minimum-jerk profile of a point-to-point movement (Flash & Hogan, J Neurosci 5:1688,
    1985); before the first and after the last run, the nearest footprint."""
    count = len(contact)
    run = np.cumsum(np.diff(contact.astype(int), prepend=0) == 1)  # runs so far
    if run[-1] == 0:  # never on the ground: the nominal path
        return values.copy()
    runs = run * contact
    total = np.bincount(runs, minlength=run[-1] + 1)
    means = np.stack([np.bincount(runs, weights=v) for v in values.T], -1)
    means = means / np.maximum(total, 1)[:, None]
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


def planted_offset(R: np.ndarray, yaw: np.ndarray, sole) -> tuple[np.ndarray, np.ndarray]:
    """The foot's rotation with the pitch and roll of ``R (T, 3, 3)`` and heading ``yaw``,
    and the offset ``(T, 3)`` of its origin from where it is when flat: it rolls over its
    heel (toes up) or ball (heel off), so the pivot stays on the floor."""
    heel, ball = sole
    flat = _rot_z(yaw)
    rotation = flat @ _rot_z(-_yaw(R)) @ R
    toes_down = 0.5 - 0.5 * np.tanh(rotation[:, 2, 0] / PIVOT_SCALE)
    pivot = heel + toes_down[:, None] * (ball - heel)
    return rotation, np.einsum("tij,tj->ti", flat - rotation, pivot)


def planted(weights: np.ndarray) -> np.ndarray:
    """How firmly each foot stays on its footprint, ``(T, 2)`` in [0, 1], from its stance
    weight: 0 in swing, 1 once it carries :data:`PLANT_FROM` + :data:`PLANT_RAMP` (C2)."""
    return smoothstep(torch.as_tensor((weights - PLANT_FROM) / PLANT_RAMP)).numpy()


def _soft_positive(x: np.ndarray, softness: float) -> np.ndarray:
    """A smooth ``max(x, 0)`` (softplus), within ``0.7 softness`` of it."""
    return softness * np.logaddexp(0.0, x / softness)


def foot_targets(model, s, pinned, pose, weights) -> np.ndarray:
    """World poses ``(T, 4, 4, 4)`` of the feet and the shanks for the legs under ``pose``.

    A planted foot (:func:`planted`) stays on its footprint: where the foot-pinned base
    ``pinned`` put it, averaged over the stance, with its heading, rolling with the nominal
    pitch over heel or ball (:func:`planted_offset`). A swinging foot keeps its nominal
    place relative to the pelvis horizontally (the joint angles ``s`` under ``pose``) and
    its height under the foot-pinned base, above the floor (:data:`CLEARANCE_SOFTNESS`), and
    turns from one
    footprint's heading to the next (:func:`footprint_path`: a person turning re-aims the
    foot in swing). The shank targets are nominal.
    """
    targets = model.forward_kinematics([*FEET, *SHANKS], pose, s)
    placed = model.forward_kinematics(list(FEET), pinned, s)
    plant, sole = planted(weights), sole_points(model)
    for f in range(len(FEET)):
        R, weight = targets[:, f, :3, :3], plant[:, f, None]
        footprint = np.c_[placed[:, f, :2, 3], _yaw(R)]
        footprint = footprint_path(footprint, plant[:, f] > 0)
        rotation, offset = planted_offset(R, footprint[:, 2], sole)
        held = np.c_[footprint[:, :2], np.full(len(R), -sole[0][2])] + offset
        targets[:, f, :2, 3] = weight * held[:, :2] + (1 - weight) * targets[:, f, :2, 3]
        lift = _soft_positive(placed[:, f, 2, 3] - held[:, 2], CLEARANCE_SOFTNESS)
        targets[:, f, 2, 3] = held[:, 2] + (1 - weight[:, 0]) * lift
        targets[:, f, :3, :3] = rotation
    return targets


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


def adapt_legs(
    model: KinematicModel, s: np.ndarray, pinned: np.ndarray, pose: np.ndarray, weights
) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions ``(T, n)``: ``s`` with the leg joints re-solved so that, with the base
    at ``pose``, the feet follow :func:`foot_targets` (``weights``: stance weights ``(T, 2)``
    of the left and right foot); and the feet's distance from their targets ``(T, 2)`` (m)."""
    frames = [*FEET, *SHANKS]
    targets = foot_targets(model, s, pinned, pose, weights)
    result = model.inverse_kinematics(
        frames,
        positions=targets[..., :3, 3],
        orientations=targets[..., :3, :3],
        position_weights=np.array([1.0, 1.0, 0.0, 0.0]),
        orientation_weights=np.array([1.0, 1.0, SHANK_WEIGHT, SHANK_WEIGHT]),
        base_pose=pose,
        initial_s=s[0],
        regularization=REGULARIZATION,
    )
    legs = leg_joints(model)
    out = s.copy()
    out[:, legs] = result.s[:, legs]
    return out, result.position_residual[:, : len(FEET)]


def stance_speed(model: KinematicModel, frame) -> np.ndarray:
    """``(T,)`` m/s: per frame of a stored sequence (a polars frame with the DESIGN §4 columns),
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
