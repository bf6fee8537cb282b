"""IMU simulation from the kinematics, analytically, plus a documented, seeded noise model.

Clean signals of a sensor frame S (docs/design.md §3):
- ``ori`` = R_S, the sensor orientation in the world (forward kinematics);
- ``acc`` = p̈_S, the free acceleration of the sensor origin in the world, gravity removed
  (the classical acceleration J ν̇ + J̇ ν of the frame, computed in Rust);
- ``gyro`` = R_Sᵀ ω_S, the angular velocity in the sensor frame (MIXED twist, rotated).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from pinkp.body import sensor_frame
from pinkp.kinematics import KinematicModel
from pinkp.rotations import exp_so3


@dataclass
class ImuSignals:
    R: np.ndarray  # (T, 3, 3)
    acc: np.ndarray  # (T, 3) world, gravity removed
    gyro: np.ndarray  # (T, 3) sensor frame
    p: np.ndarray  # (T, 3) ground-truth sensor position (validation only)


def simulate(model: KinematicModel, links, base, s, sdot, sddot) -> dict[str, ImuSignals]:
    """Clean signals of the IMUs on ``links`` for a base motion and joint trajectories."""
    frames = [sensor_frame(model, link) for link in links]
    T = model.forward_kinematics(frames, base.pose, s)
    v = model.link_twist(frames, base.pose, base.twist, s, sdot)
    a = model.classical_acceleration(
        frames, base.pose, base.twist, base.acceleration, s, sdot, sddot
    )
    out = {}
    for i, link in enumerate(links):
        R = T[:, i, :3, :3]
        gyro = np.einsum("tji,tj->ti", R, v[:, i, 3:])
        out[link] = ImuSignals(R=R, acc=a[:, i, :3], gyro=gyro, p=T[:, i, :3, 3])
    return out


@dataclass(frozen=True)
class ImuNoise:
    """Noise of an Xsens-class MEMS IMU (orders of magnitude of the MTw Awinda data sheet).

    Per axis and sample: white noise of standard deviation ``*_white``; a bias that starts at
    ``N(0, *_bias)`` and random-walks with ``*_bias_walk`` per sqrt(second); the orientation
    error is a rotation vector random-walking with ``ori_walk`` rad per sqrt(second) (yaw
    ``ori_yaw_factor`` times faster: heading is the least observable), starting at
    ``N(0, ori_error)``. ``misalignment`` (rad) rotates each sensor frame on its link by a
    fixed random rotation before the signals are computed (off by default).
    """

    acc_white: float = 0.03  # m/s^2
    acc_bias: float = 0.02
    acc_bias_walk: float = 0.002
    gyro_white: float = 0.008  # rad/s
    gyro_bias: float = 0.005
    gyro_bias_walk: float = 0.0005
    ori_error: float = 0.01  # rad
    ori_walk: float = 0.002
    ori_yaw_factor: float = 3.0
    misalignment: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)

    def _walk(self, rng, count: int, start: float, walk: float, dt: float) -> np.ndarray:
        steps = rng.normal(scale=walk * np.sqrt(dt), size=(count, 3))
        return rng.normal(scale=start, size=3) + np.cumsum(steps, axis=0)

    def apply(self, rng: np.random.Generator, clean: ImuSignals, dt: float) -> ImuSignals:
        """The measured signals of one sensor; ``rng`` draws everything, in a fixed order.

        A mounting misalignment ``M`` turns the sensor frame into ``R_S M``: the orientation and
        the gyro (``Mᵀ ω_S``) change, the free acceleration (of the same point, in I) does not.
        """
        count = len(clean.acc)
        mount = (
            exp_so3(rng.normal(scale=self.misalignment, size=3)) if self.misalignment else np.eye(3)
        )
        acc_bias = self._walk(rng, count, self.acc_bias, self.acc_bias_walk, dt)
        gyro_bias = self._walk(rng, count, self.gyro_bias, self.gyro_bias_walk, dt)
        err = self._walk(rng, count, self.ori_error, self.ori_walk, dt)
        err[:, 2] *= self.ori_yaw_factor
        acc_noise = rng.normal(scale=self.acc_white, size=(count, 3))
        gyro_noise = rng.normal(scale=self.gyro_white, size=(count, 3))
        # Accelerometer noise lives in the sensor frame; free acceleration is reported in I.
        R_sensor = clean.R @ mount
        acc = clean.acc + np.einsum("tij,tj->ti", R_sensor, acc_bias + acc_noise)
        gyro = clean.gyro @ mount + gyro_bias + gyro_noise
        return ImuSignals(R=exp_so3(err) @ R_sensor, acc=acc, gyro=gyro, p=clean.p)
