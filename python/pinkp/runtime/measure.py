"""What the run-time refinement is measured against, from the IMUs alone or with the base state
and link velocities a motion-capture stream gives (docs/design.md §5, "Inference").

From the IMUs alone: a sensor is rigidly fixed on its link, so the link's angular velocity is
the sensor's, ``ω = R_S gyro`` in the world (``gyro`` is in the sensor frame). The base (the
URDF root, the pelvis) takes its orientation from the pelvis IMU, ``R_B = R_S R_BSᵀ`` with
``R_BS`` the URDF sensor frame's rotation on the pelvis, and its angular velocity likewise; its
position and linear velocity are unknown, so they are set to zero and only the angular
components of the refinement frames are measured (``mask``). MIXED angular velocities do not
depend on the base's position or linear velocity, so the zeros do not bias them. With
``base_pose``, ``base_twist`` and ``link_velocity`` given (e.g. from an Xsens MVN stream), all
six components of each frame are measured.

Every function is shape-polymorphic over leading dimensions (one stream step, or T frames of
a sequence, or B x T).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pinkp.body import sensor_frame
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel


@dataclass(frozen=True)
class Measurement:
    """Arrays for :class:`pinkp._pinkp_kin.StreamCore`: ``base_pose (..., 4, 4)``,
    ``base_twist (..., 6)``, ``link_velocity (..., D, 6)`` and ``mask (..., D, 6)``."""

    base_pose: np.ndarray
    base_twist: np.ndarray
    link_velocity: np.ndarray
    mask: np.ndarray


class Measurer:
    """Builds :class:`Measurement`\\ s for one model, IMU set and list of refinement links."""

    def __init__(
        self, model: KinematicModel, imu_links: Sequence[str], refine_links: Sequence[str]
    ):
        self.imu_links, self.refine_links = tuple(imu_links), tuple(refine_links)
        root = model.root_link
        if root not in self.imu_links:
            raise InputError(f"the IMUs {self.imu_links} include none on the base link {root}")
        missing = [link for link in self.refine_links if link not in self.imu_links]
        if missing:
            raise InputError(f"refinement links without an IMU: {missing} (IMUs {self.imu_links})")
        self._base_imu = self.imu_links.index(root)
        self._imu_of = np.array([self.imu_links.index(link) for link in self.refine_links])
        frame = sensor_frame(model, root)
        zero = np.zeros(model.dofs)
        # The sensor frame's pose in the base frame: its world pose with the base at identity.
        self._base_sensor = model.forward_kinematics([frame], np.eye(4), zero)[0, :3, :3]

    def __call__(
        self,
        ori: np.ndarray,
        gyro: np.ndarray,
        base_pose: np.ndarray | None = None,
        base_twist: np.ndarray | None = None,
        link_velocity: np.ndarray | None = None,
    ) -> Measurement:
        """``ori (..., I, 3, 3)`` and ``gyro (..., I, 3)`` of the IMUs; ``base_pose
        (..., 4, 4)``, ``base_twist (..., 6)`` and ``link_velocity (..., D, 6)`` (MIXED, the
        refinement links' frames) optional; link velocities need the base state."""
        ori, gyro = np.asarray(ori, dtype=np.float64), np.asarray(gyro, dtype=np.float64)
        lead = ori.shape[:-3]
        omega = np.einsum("...ij,...j->...i", ori, gyro)  # (..., I, 3) in the world
        if base_pose is None:
            base_pose = np.broadcast_to(np.eye(4), (*lead, 4, 4)).copy()
            base_pose[..., :3, :3] = ori[..., self._base_imu, :, :] @ self._base_sensor.T
        if base_twist is None:
            base_twist = np.zeros((*lead, 6))
            base_twist[..., 3:] = omega[..., self._base_imu, :]
        d = len(self.refine_links)
        if link_velocity is not None:
            link_velocity = np.asarray(link_velocity, dtype=np.float64)
            return Measurement(base_pose, base_twist, link_velocity, np.ones((*lead, d, 6)))
        twist = np.zeros((*lead, d, 6))
        twist[..., 3:] = omega[..., self._imu_of, :]
        mask = np.zeros((*lead, d, 6))
        mask[..., 3:] = 1.0
        return Measurement(base_pose, np.asarray(base_twist, dtype=np.float64), twist, mask)
