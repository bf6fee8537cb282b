"""Named sets of the Xsens-style human model (DESIGN.md §3, §5, §6): IMUs, predicted joints,
the links of the physics losses and the refinement, and the synthetic dataset's tasks."""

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


#: The links of the physics losses and of the run-time refinement (DESIGN §5).
LOSS_LINKS: tuple[str, ...] = ("LeftForeArm", "RightForeArm", "LeftLowerLeg", "RightLowerLeg")

#: The links that count for every task; the others of :data:`LOSS_LINKS` (the forearms) for
#: whole-body tasks only.
LOWER_LEGS: tuple[str, ...] = ("LeftLowerLeg", "RightLowerLeg")

#: The synthetic dataset's locomotion tasks (a dataset's manifest may name its own).
LOCOMOTION_TASKS: tuple[str, ...] = (
    "forward_walking_normal",
    "forward_walking_fast",
    "backward_walking",
    "side_stepping",
)
#: The synthetic dataset's whole-body tasks: walking with arm work.
ARM_TASKS: tuple[str, ...] = (
    "forward_walking_lifting_arms",
    "forward_walking_waving_arms",
    "forward_walking_clapping_hands",
)
TASKS: tuple[str, ...] = LOCOMOTION_TASKS + ARM_TASKS


def task_links(task: str, locomotion_tasks=LOCOMOTION_TASKS) -> tuple[str, ...]:
    """The physics links of ``task``: the lower legs for a locomotion task, all of
    :data:`LOSS_LINKS` for a whole-body one."""
    return LOWER_LEGS if task in locomotion_tasks else LOSS_LINKS
