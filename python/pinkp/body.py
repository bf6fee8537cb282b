"""The body contract (docs/design.md §2, §3, §5, §6): named sets of the Xsens-style human model
(IMUs, predicted joints, the links of the physics losses and the refinement, the synthetic
dataset's tasks), the sample rate, gravity, and where an IMU sits on its link.

Everything here is a definition the synthesiser, the importers, training and the run time
share; it imports nothing of theirs, so the run time loads neither the synthesiser nor the IMU
simulator."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pinkp.kinematics import KinematicModel

#: The sample rate of every dataset and of the run time (Hz), and its period (s).
FPS = 60
DT = 1.0 / FPS

#: Gravity in the world frame I (docs/design.md §2), m/s².
GRAVITY = np.array([0.0, 0.0, -9.80665])
GRAVITY.flags.writeable = False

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


#: The links of the physics losses and of the run-time refinement (docs/design.md §5).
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


def sensor_frame(model: KinematicModel, link: str) -> str:
    """The accelerometer frame of the IMU on ``link`` (iDynTree naming), else the link itself."""
    names = {s.name for s in model.sensors}
    return f"{link}_accelerometer" if f"{link}_accelerometer" in names else link


def imu_links(model: KinematicModel) -> list[str]:
    """Links carrying an accelerometer sensor tag, in file order."""
    return [s.link for s in model.sensors if s.type == "accelerometer"]


def free_acceleration(orientation: np.ndarray, specific_force: np.ndarray) -> np.ndarray:
    """World free acceleration ``R f + g`` of accelerometers whose specific force ``f (..., 3)``
    is measured in their own frame, oriented ``R (..., 3, 3)`` in the world."""
    return np.einsum("...ij,...j->...i", orientation, specific_force) + GRAVITY
