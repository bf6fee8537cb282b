"""Still means still: the run-time gate that holds a part of the body while its IMUs say the
person keeps it still (Rust ``pinkp_kin::stream::StillGate``).

A network predicts motion from postures and from its own buffer; where the pelvis and the
lower legs (the forearms) turned slower than :data:`DEFAULT_ANGULAR_RATE` and accelerated less
than :data:`DEFAULT_ACCELERATION` over the whole IMU window, the lower-body (upper-body) joints
keep the first step's position for all K steps at zero velocity, and the buffer takes that zero
velocity. The thresholds sit between standing and walking in the recordings: over 10-frame
windows, a person standing idle stays below them in 92 % of the windows (GAMES-105 ``idle``),
walking never does (Bandai walking: the 10th percentile of the window's largest angular rate is
4 rad/s). :func:`hold_still` applies the same gate (the Rust one) to predictions made outside a
stream, e.g. from a ground-truth buffer in :mod:`pinkp.evaluate`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from pinkp import _pinkp_kin
from pinkp.body import FPS, body_part

#: rad/s: the largest angular rate of a still sensor over the window.
DEFAULT_ANGULAR_RATE = 0.3
#: m/s²: the largest free acceleration of a still sensor over the window.
DEFAULT_ACCELERATION = 0.6
#: The sensors that say whether each body part (:func:`pinkp.body.body_part`) is still.
PART_SENSORS = {
    "lower": ("Pelvis", "LeftLowerLeg", "RightLowerLeg"),
    "upper": ("Pelvis", "LeftForeArm", "RightForeArm"),
}


def still_gate(
    imu_links: Sequence[str],
    joints: Sequence[str],
    angular_rate: float = DEFAULT_ANGULAR_RATE,
    acceleration: float = DEFAULT_ACCELERATION,
    fps: float = FPS,
) -> dict:
    """The gate as the Rust core takes it, for IMUs ``imu_links`` and predicted ``joints``:
    each body part's joints with the indices of its sensors among the IMUs (a part none of
    whose sensors is worn is never held)."""
    parts = []
    for part, sensors in PART_SENSORS.items():
        imus = [imu_links.index(s) for s in sensors if s in imu_links]
        members = [j for j, name in enumerate(joints) if body_part(name) == part]
        if imus and members:
            parts.append((imus, members))
    return {
        "parts": parts,
        "angular_rate": float(angular_rate),
        "acceleration": float(acceleration),
        "dt": 1.0 / float(fps),
    }


def held_joints(acc: torch.Tensor, ori: torch.Tensor, gate: dict, joints: int) -> torch.Tensor:
    """``(B, joints)`` bool: the joints the gate ``gate`` (:func:`still_gate`) holds in each of
    the IMU windows ``acc`` ``(B, M, I, 3)`` and ``ori`` ``(B, M, I, 9)``."""
    a, o = (np.ascontiguousarray(x.detach().cpu().double().numpy()) for x in (acc, ori))
    flags = _pinkp_kin.still_held(a, o, int(acc.shape[2]), int(joints), gate)
    return torch.tensor(flags, dtype=torch.bool).view(len(acc), joints)


def hold_still(
    s: torch.Tensor, sdot: torch.Tensor, held: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Predictions ``s``, ``ṡ`` ``(B, K, n)`` with the ``held`` joints ``(B, n)`` (from
    :func:`held_joints`) kept at the first step's position for all K steps, at zero velocity:
    what the stream's gate does."""
    mask = held.to(s.device)[:, None]
    return torch.where(mask, s[:, :1], s), torch.where(mask, torch.zeros_like(sdot), sdot)
