"""What the run-time refinement is measured against, from the IMUs alone or with the base state
and link velocities a motion-capture stream gives (docs/design.md §5, "Inference").

From the IMUs alone: a sensor is rigidly fixed on its link, so the link's angular velocity is
the sensor's, ``ω = R_S gyro`` in the world (``gyro`` is in the sensor frame). The base (the
URDF root, the pelvis) takes its orientation from the pelvis IMU, ``R_B = R_S R_BSᵀ`` with
``R_BS`` the URDF sensor frame's rotation on the pelvis, and its angular velocity likewise; its
position and linear velocity are unknown, so they are set to zero and only the angular
components of the refinement frames are measured (``mask``). MIXED angular velocities do not
depend on the base's position or linear velocity, so the zeros do not bias them.

The sensors' orientations are measurements too: each refinement link's world rotation is its
sensor's, ``R_L = R_S R_LSᵀ`` (``R_LS`` the sensor frame on the link). Relative to the base's
(also from an IMU) it pins the positions of the joints between them, where angular velocities
pin only their velocities (``link_rotation``, ``rotation_mask``; ``orientation=False`` leaves
them out: the paper's refinement, velocities only). With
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
    ``base_twist (..., 6)``, ``link_velocity (..., D, 6)`` and ``mask (..., D, 6)``, and the
    links' measured world rotations ``link_rotation (..., D, 3, 3)`` with their weights
    ``rotation_mask (..., D)`` (both ``None`` when orientations are not measured)."""

    base_pose: np.ndarray
    base_twist: np.ndarray
    link_velocity: np.ndarray
    mask: np.ndarray
    link_rotation: np.ndarray | None = None
    rotation_mask: np.ndarray | None = None

    def rotation_arrays(self) -> dict[str, np.ndarray]:
        """``link_rotation`` and ``rotation_mask`` as the Rust core's keyword arguments (flat
        float64); both empty when orientations are not measured (the core then measures none)."""
        if self.link_rotation is None:
            return {"link_rotation": np.zeros(0), "rotation_mask": np.zeros(0)}
        return {
            "link_rotation": np.ascontiguousarray(self.link_rotation, dtype=np.float64).ravel(),
            "rotation_mask": np.ascontiguousarray(self.rotation_mask, dtype=np.float64).ravel(),
        }


class Measurer:
    """Builds :class:`Measurement`\\ s for one model, IMU set and list of refinement links;
    ``orientation``: the links' rotations are measured too (the default)."""

    def __init__(
        self,
        model: KinematicModel,
        imu_links: Sequence[str],
        refine_links: Sequence[str],
        orientation: bool = True,
    ):
        self.imu_links, self.refine_links = tuple(imu_links), tuple(refine_links)
        self.orientation = bool(orientation)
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
        # Each refinement link's sensor frame in the link frame, R_LS = R_Lᵀ R_S at any state;
        # kept transposed, as the measurement uses it.
        link_sensor = np.zeros((len(self.refine_links), 3, 3))
        for i, link in enumerate(self.refine_links):
            poses = model.forward_kinematics([link, sensor_frame(model, link)], np.eye(4), zero)
            link_sensor[i] = poses[0, :3, :3].T @ poses[1, :3, :3]
        self._link_sensor_t = np.ascontiguousarray(np.swapaxes(link_sensor, -1, -2))
        self._base_sensor_t = np.ascontiguousarray(self._base_sensor.T)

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
            base_pose = np.zeros((*lead, 4, 4))
            base_pose[..., 3, 3] = 1.0
            base_pose[..., :3, :3] = ori[..., self._base_imu, :, :] @ self._base_sensor_t
        if base_twist is None:
            base_twist = np.zeros((*lead, 6))
            base_twist[..., 3:] = omega[..., self._base_imu, :]
        base_twist = np.asarray(base_twist, dtype=np.float64)
        d = len(self.refine_links)
        rotation = {}
        if self.orientation:
            rotation = {
                "link_rotation": ori[..., self._imu_of, :, :] @ self._link_sensor_t,
                "rotation_mask": np.ones((*lead, d)),
            }
        if link_velocity is not None:
            link_velocity = np.asarray(link_velocity, dtype=np.float64)
            mask = np.ones((*lead, d, 6))
            return Measurement(base_pose, base_twist, link_velocity, mask, **rotation)
        twist = np.zeros((*lead, d, 6))
        twist[..., 3:] = omega[..., self._imu_of, :]
        mask = np.zeros((*lead, d, 6))
        mask[..., 3:] = 1.0
        return Measurement(base_pose, base_twist, twist, mask, **rotation)
