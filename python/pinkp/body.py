"""Named sets of the Xsens-style human model (DESIGN.md §3, §6)."""

from __future__ import annotations

#: The five input IMUs, in network input order.
IMU_LINKS: tuple[str, ...] = (
    "Pelvis",
    "LeftForeArm",
    "RightForeArm",
    "LeftLowerLeg",
    "RightLowerLeg",
)

#: The paper's predicted joints: upper body (12), in paper order.
UPPER_BODY_JOINTS: tuple[str, ...] = (
    "jT9T8_rotx", "jT9T8_rotz", "jRightShoulder_rotx", "jRightShoulder_roty",
    "jRightShoulder_rotz", "jRightElbow_roty", "jRightElbow_rotz", "jLeftShoulder_rotx",
    "jLeftShoulder_roty", "jLeftShoulder_rotz", "jLeftElbow_roty", "jLeftElbow_rotz",
)  # fmt: skip

#: The paper's predicted joints: lower body (19), in paper order.
LOWER_BODY_JOINTS: tuple[str, ...] = (
    "jLeftHip_rotx", "jLeftHip_roty", "jLeftHip_rotz", "jLeftKnee_roty", "jLeftKnee_rotz",
    "jLeftAnkle_rotx", "jLeftAnkle_roty", "jLeftAnkle_rotz", "jLeftBallFoot_roty",
    "jRightHip_rotx", "jRightHip_roty", "jRightHip_rotz", "jRightKnee_roty", "jRightKnee_rotz",
    "jRightAnkle_rotx", "jRightAnkle_roty", "jRightAnkle_rotz", "jRightBallFoot_roty",
    "jL5S1_roty",
)  # fmt: skip

#: The default predicted set (31 joints).
PAPER_JOINTS: tuple[str, ...] = UPPER_BODY_JOINTS + LOWER_BODY_JOINTS

#: Segments whose joints count as lower body (the paper puts the lumbosacral joint there).
_LOWER_BODY_MARKERS = ("Hip", "Knee", "Ankle", "BallFoot", "L5S1", "L4L3")


def body_part(joint: str) -> str:
    """``"lower"`` or ``"upper"``: the network block that predicts ``joint``."""
    return "lower" if any(marker in joint for marker in _LOWER_BODY_MARKERS) else "upper"
