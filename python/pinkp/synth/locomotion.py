"""Places the floating base so that the stance foot does not slide. This fixes where the
feet go; the pelvis then follows a smoother, centre-of-mass-like path over them, to which the
legs are adapted (:mod:`pinkp.synth.legs`).

Given joint trajectories, the pelvis orientation and smooth stance weights ``w_f`` of the feet
(all with exact time derivatives), the base velocity is chosen so that the stance-weighted
contact point of the feet is at rest: ``ṗ_B = -Σ_f w_f ṙ_f`` with ``r_f`` the contact point
relative to the base. Vertically the same weighting holds the contact point on the ground
(``z = 0``) in closed form; horizontally the velocity is integrated with a fourth-order
Hermite rule that also uses the (analytic) acceleration. In the flight phases of a run no foot
is on the ground to pin: there the base keeps the horizontal velocity it had at take-off,
passing linearly to the one it has at landing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pinkp.kinematics import KinematicModel
from pinkp.rotations import vee

FEET = ("LeftFoot", "RightFoot")


@dataclass
class BaseMotion:
    pose: np.ndarray  # (T, 4, 4)
    twist: np.ndarray  # (T, 6) MIXED (ṗ_B, ω_B)
    acceleration: np.ndarray  # (T, 6) (p̈_B, ω̇_B)


def angular_motion(R: np.ndarray, Rd: np.ndarray, Rdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World angular velocity and acceleration from ``R, Ṙ, R̈``: ``[ω]x = Ṙ Rᵀ`` and
    ``[ω̇]x = skew(R̈ Rᵀ)`` (``Ṙ Ṙᵀ`` is symmetric)."""
    Rt = np.swapaxes(R, -1, -2)
    return vee(Rd @ Rt), vee(Rdd @ Rt)


def contact_offset(model: KinematicModel) -> np.ndarray:
    """The point of the foot held on the ground in stance, in the Foot frame: under the
    mid-foot, halfway from the ankle to the ball joint, at the height of the ball joint (the
    Xsens ball joint, the Toe origin, lies on the sole)."""
    T = model.forward_kinematics(["LeftFoot", "LeftToe"], np.eye(4), np.zeros(model.dofs))
    ball = np.linalg.solve(T[0], T[1])[:3, 3]
    return np.array([0.5 * ball[0], 0.0, ball[2]])


def link_motion(model, links, pose, twist, acc, s, sdot, sddot):
    """Pose ``(T, L, 4, 4)``, twist and classical acceleration ``(T, L, 6)`` of links."""
    T = model.forward_kinematics(links, pose, s)
    v = model.link_twist(links, pose, twist, s, sdot)
    a = model.classical_acceleration(links, pose, twist, acc, s, sdot, sddot)
    return T, v, a


def point_motion(T, v, a, offset):
    """Position, velocity and classical acceleration of the point at ``offset`` (link
    coordinates) of links with poses ``T``, twists ``v`` and accelerations ``a``."""
    r = np.einsum("...ij,j->...i", T[..., :3, :3], offset)
    w, wd = v[..., 3:], a[..., 3:]
    p = T[..., :3, 3] + r
    pd = v[..., :3] + np.cross(w, r)
    pdd = a[..., :3] + np.cross(wd, r) + np.cross(w, np.cross(w, r))
    return p, pd, pdd


def hermite_integral(v: np.ndarray, a: np.ndarray, dt: float) -> np.ndarray:
    """``∫ v`` from 0 sampled like ``v``, exact for quartic ``p`` (uses ``a = v̇``)."""
    steps = dt / 2 * (v[1:] + v[:-1]) + dt**2 / 12 * (a[:-1] - a[1:])
    return np.concatenate([np.zeros((1, *v.shape[1:])), np.cumsum(steps, axis=0)])


def _carried_through_flight(v: np.ndarray, airborne: np.ndarray, dt: float):
    """Horizontal velocities ``v (T, 2)`` blended, by ``airborne (T,)``, towards the line from
    each take-off's velocity to the next landing's, and their rates (finite differences: the
    blend has no analytic derivative, and the base it places only fixes the footprints)."""
    frames = np.arange(len(v))
    ground = airborne < 0.5
    carried = np.stack([np.interp(frames, frames[ground], v[ground, k]) for k in range(2)], -1)
    blended = v + airborne[:, None] * (carried - v)
    return blended, np.gradient(blended, dt, axis=0)


def place_base(
    model: KinematicModel, dt: float, s, sdot, sddot, R, Rd, Rdd, weights, airborne=None
) -> BaseMotion:
    """The base trajectory that keeps the stance-weighted foot contact point at rest.

    ``weights`` is ``(w, ẇ, ẅ)``, each ``(T, 2)`` for the left and right foot; ``airborne``
    ``(T,)``, in [0, 1], how much a frame is in flight (none if omitted).
    """
    count = len(s)
    w, wd, wdd = (x[..., None] for x in weights)
    omega, omega_dot = angular_motion(R, Rd, Rdd)
    pose = np.tile(np.eye(4), (count, 1, 1))
    pose[:, :3, :3] = R
    twist = np.concatenate([np.zeros((count, 3)), omega], -1)
    acc = np.concatenate([np.zeros((count, 3)), omega_dot], -1)
    feet = link_motion(model, list(FEET), pose, twist, acc, s, sdot, sddot)
    # The contact points relative to the base origin (the base is at the origin here).
    r, rd, rdd = point_motion(*feet, contact_offset(model))
    p = -(w * r).sum(1)
    pd = -(wd * r + w * rd).sum(1)
    pdd = -(wdd * r + 2 * wd * rd + w * rdd).sum(1)
    # Horizontally, pin the velocity only (the position is its integral); vertically the
    # closed form above holds the contact point on the ground, z = 0.
    v_xy = -(w * rd).sum(1)[:, :2]
    a_xy = -(wd * rd + w * rdd).sum(1)[:, :2]
    if airborne is not None and np.any(airborne > 0):
        v_xy, a_xy = _carried_through_flight(v_xy, airborne, dt)
    p[:, :2] = hermite_integral(v_xy, a_xy, dt)
    pd[:, :2], pdd[:, :2] = v_xy, a_xy
    pose[:, :3, 3] = p
    return BaseMotion(pose, np.concatenate([pd, omega], -1), np.concatenate([pdd, omega_dot], -1))
