"""The docs/design.md §4 columns of one sequence from its joint and base trajectories: joint
states, base
pose and twist, the IMUs (simulated, or recorded where given) and the stored links' poses and
twists. Synthetic and imported sequences are written by this one function, so they are the
same kind of file."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from pinkp.body import imu_links
from pinkp.dataset import schema
from pinkp.kinematics import KinematicModel
from pinkp.synth.imu import ImuNoise, ImuSignals, simulate
from pinkp.synth.locomotion import BaseMotion

#: Links whose poses and twists are stored: the 5 IMU links, plus feet and hands for checks.
STORED_LINKS = (
    "Pelvis",
    "LeftForeArm",
    "RightForeArm",
    "LeftLowerLeg",
    "RightLowerLeg",
    "LeftFoot",
    "RightFoot",
    "LeftHand",
    "RightHand",
)


def sequence_columns(
    model: KinematicModel,
    t: np.ndarray,
    s: np.ndarray,
    sdot: np.ndarray,
    sddot: np.ndarray,
    base: BaseMotion,
    rng: np.random.Generator,
    noise: ImuNoise | None,
    recorded_imus: Mapping[str, ImuSignals] | None = None,
    links: Sequence[str] = STORED_LINKS,
) -> dict[str, np.ndarray]:
    """Every column of a sequence, ``(T,)`` float64 each.

    The IMUs on all sensor-carrying links are simulated from the kinematics (pinkp.synth.imu),
    with ``noise`` drawn from ``rng`` (``None``: clean); ``recorded_imus`` replaces the
    simulated signals of the links it names with recorded ones, which are stored as they are.
    """
    recorded = dict(recorded_imus or {})
    columns: dict[str, np.ndarray] = {"t": np.asarray(t, dtype=np.float64)}
    columns |= schema.block(schema.joint_columns(model.joint_names, "s"), s)
    columns |= schema.block(schema.joint_columns(model.joint_names, "sdot"), sdot)
    names = schema.base_columns()
    columns |= schema.block(names["p"], base.pose[:, :3, 3])
    columns |= schema.block(names["R"], base.pose[:, :3, :3])
    columns |= schema.block(names["v"], base.twist[:, :3])
    columns |= schema.block(names["w"], base.twist[:, 3:])
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    for link, clean in simulate(model, imu_links(model), base, s, sdot, sddot).items():
        if link in recorded:
            signals = recorded[link]
        else:
            signals = noise.apply(rng, clean, dt) if noise else clean
        imu = schema.imu_columns(link)
        for key in ("acc", "R", "gyro", "p"):
            columns |= schema.block(imu[key], getattr(signals, key))
    links = list(links)
    T = model.forward_kinematics(links, base.pose, s)
    v = model.link_twist(links, base.pose, base.twist, s, sdot)
    for i, link in enumerate(links):
        stored = schema.link_columns(link)
        columns |= schema.block(stored["p"], T[:, i, :3, 3])
        columns |= schema.block(stored["R"], T[:, i, :3, :3])
        columns |= schema.block(stored["v"], v[:, i, :3])
        columns |= schema.block(stored["w"], v[:, i, 3:])
    return columns
