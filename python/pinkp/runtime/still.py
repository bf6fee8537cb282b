"""Still means still: the run-time gate that holds a part of the body while its IMUs say the
person keeps it still (Rust ``pinkp_kin::stream::StillGate``).

A network predicts motion from postures and from its own buffer; where the pelvis and the
lower legs (the forearms) turned slower than :data:`DEFAULT_ANGULAR_RATE` and accelerated less
than :data:`DEFAULT_ACCELERATION` over the whole IMU window, the lower-body (upper-body) joints
keep the first step's position for all K steps at zero velocity, and the buffer takes that zero
velocity. The thresholds sit between standing and walking in the recordings: over 10-frame
windows, a person standing idle stays below them in 92 % of the windows (GAMES-105 ``idle``),
walking never does (Bandai walking: the 10th percentile of the window's largest angular rate is
4 rad/s).
"""

from __future__ import annotations

from collections.abc import Sequence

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
