"""IMU calibration for live sensors: raw IMU signals -> the network's ``acc`` and ``ori``.

The network reads, per IMU link k (docs/design.md §3), ``ori`` = the world orientation of the URDF
sensor frame ``U_k`` of link k (the iDynTree ``<sensor>`` frame,
:func:`pinkp.body.sensor_frame`) and ``acc`` = the sensor's free acceleration in the world
``I``, gravity removed. A live IMU knows neither ``I`` nor its link: it reports its own
orientation ``R_{I'_k S_k}`` relative to a gravity-aligned frame ``I'_k`` of arbitrary heading
(different per sensor), its specific force ``f_S = R_{I S_k}ᵀ (p̈ - g)`` and its angular velocity
``ω_S``, in its case frame ``S_k``, which is strapped to the segment ``B_k`` with an unknown
rotation. This is the TransPose / PIP recipe, with one heading offset per sensor.

Frames: ``I`` world (z up, ``g = (0, 0, -9.80665)``; its heading is the direction the subject
faces in the known pose, +x); ``I'_k`` sensor k's reference; ``S_k`` sensor k's case; ``B_k`` link
k; ``U_k`` the URDF sensor frame, fixed on ``B_k`` (``sensor_offset = R_{B_k U_k}``). Unknowns:
``heading = R_{I I'_k}`` (a rotation about z: both frames are gravity-aligned) and
``mounting = R_{B_k S_k}``.

1. Heading reference: all sensors are held still in one known orientation ``R_ref`` in ``I``
   (e.g. stacked flat in a box aligned with the direction the subject will face). Then
   ``R_{I S_k} = R_ref = R_{I I'_k} R_{I'_k S_k}``, so ``R_{I I'_k} = R_ref R̄_{I'_k S_k}ᵀ``,
   projected onto the nearest rotation about z (removes the tilt of a table that is not level
   and the filters' tilt noise). Sensors that share one reference frame (as Xsens does) need
   only one sensor held aligned (TransPose): ``shared_reference=True``.
2. Known pose: the subject stands still in a known pose (T-pose, N-pose or given joint angles),
   facing +x, with the pelvis at identity orientation; forward kinematics of the model gives
   ``R_{I B_k}``, and ``R_{I B_k} R_{B_k S_k} = R_{I I'_k} R_{I'_k S_k}`` gives
   ``R_{B_k S_k} = R_{I B_k}ᵀ R_{I I'_k} R̄_{I'_k S_k}``.
3. Apply, per frame: ``R_{I S_k}(t) = R_{I I'_k} R_{I'_k S_k}(t)``; the segment is
   ``R_{I B_k}(t) = R_{I S_k}(t) R_{B_k S_k}ᵀ`` and the network's ``ori`` is
   ``R_{I U_k}(t) = R_{I B_k}(t) R_{B_k U_k}``; ``acc = R_{I S_k}(t) f_S(t) + g``; the gyro in the
   URDF sensor frame is ``R_{U_k S_k} ω_S = R_{B_k U_k}ᵀ R_{B_k S_k} ω_S``.

``R̄`` is a robust average over the calibration frames: the chordal L1 median (Weiszfeld
iterations on ``Σ_t ||R_t - R̄||_F``, started at the chordal mean), so a few glitched frames do
not pull it. A recording during which a sensor moved is refused: the *spread*, the 95th
percentile over the frames of the angle between a frame and ``R̄``, must not exceed
``max_spread`` (default :data:`MAX_SPREAD`, 5 degrees). The physical sensor is assumed to sit
where the URDF sensor does; ``acc`` is the acceleration of the physical sensor's point.

Usage::

    calibration = calibrate(model, IMU_LINKS, box_ori, tpose_ori, pose="tpose")
    x = calibration.apply(f_S, R_sensor, gyro)  # x.acc, x.ori: the network's inputs; x.gyro
    stored = calibration.as_dict()  # JSON-able; ImuCalibration.from_dict(stored)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pinkp.body import free_acceleration, sensor_frame
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel
from pinkp.rotations import (
    chordal_median,
    nearest_rotation_about_z,
    rotation_angle,
)
from pinkp.runtime.validate import ROTATION_TOLERANCE, real_array, rotations

__all__ = [
    "MAX_REFERENCE_TILT",
    "MAX_SPREAD",
    "NPOSE_SHOULDERS",
    "ROTATION_TOLERANCE",
    "SPREAD_QUANTILE",
    "CalibratedImu",
    "ImuCalibration",
    "calibrate",
    "calibration_pose",
    "pelvis_orientation",
    "still_spread",
]

#: Largest spread (rad) of a sensor's orientation over a calibration stage: beyond it the
#: sensor is taken to have moved (see the module docstring).
MAX_SPREAD = math.radians(5.0)
#: Fraction of the frames whose angle to the median orientation must be within the spread.
SPREAD_QUANTILE = 0.95
#: Largest angle (rad) between a heading estimate and its rotation about z. A larger tilt means
#: the sensors were not in the orientation ``reference`` says (upside down, on their side).
MAX_REFERENCE_TILT = math.radians(10.0)
#: Weiszfeld iterations of the median: each shrinks the step about 2.5x; after 20 it is below
#: Shoulder angles of the N-pose: arms hanging at the sides, palms towards the thighs (the
#: T-pose arm turned 90 degrees down about the forward axis, docs/design.md §6 joint naming).
NPOSE_SHOULDERS = {"jRightShoulder_rotx": math.pi / 2, "jLeftShoulder_rotx": -math.pi / 2}

_FORMAT = "pinkp.imu_calibration"
_VERSION = 1


@dataclass(frozen=True, eq=False)
class CalibratedImu:
    """Calibrated signals of N IMUs: the network's inputs plus the gyro for the refinement."""

    acc: np.ndarray
    """``(..., N, 3)`` free acceleration in the world, gravity removed."""
    ori: np.ndarray
    """``(..., N, 3, 3)`` orientation of the URDF sensor frames in the world."""
    gyro: np.ndarray | None
    """``(..., N, 3)`` angular velocity in the URDF sensor frames, or None if not given."""


@dataclass(frozen=True, eq=False)
class ImuCalibration:
    """The result of :func:`calibrate`: per link in ``links`` (rows in that order), the
    rotations of the module docstring. Arrays are stored as read-only float64 copies."""

    links: tuple[str, ...]
    heading: np.ndarray
    """``(N, 3, 3)`` ``R_{I I'_k}``: the world seen from sensor k's own reference frame."""
    mounting: np.ndarray
    """``(N, 3, 3)`` ``R_{B_k S_k}``: the physical sensor on its link."""
    sensor_offset: np.ndarray
    """``(N, 3, 3)`` ``R_{B_k U_k}``: the URDF sensor frame on its link (from the model)."""

    def __post_init__(self) -> None:
        links = tuple(self.links)
        if not links or not all(isinstance(link, str) for link in links):
            raise InputError(f"links must be a non-empty sequence of link names, got {links!r}")
        object.__setattr__(self, "links", links)
        for name in ("heading", "mounting", "sensor_offset"):
            value = rotations(name, getattr(self, name), (len(links),)).copy()
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @property
    def sensor_to_urdf(self) -> np.ndarray:
        """``(N, 3, 3)`` ``R_{S_k U_k} = R_{B_k S_k}ᵀ R_{B_k U_k}``: the URDF sensor frame seen
        from the physical one."""
        return np.swapaxes(self.mounting, -1, -2) @ self.sensor_offset

    def apply(self, specific_force, orientation, gyro=None) -> CalibratedImu:
        """Network inputs from raw signals, for any leading dims (they broadcast).

        ``specific_force`` ``(..., N, 3)``: ``f_S`` in each sensor's frame, gravity included;
        ``orientation`` ``(..., N, 3, 3)``: ``R_{I'_k S_k}``; ``gyro`` ``(..., N, 3)``: ``ω_S`` in
        the sensor frame, or None. Raises :class:`~pinkp.errors.InputError` on wrong shapes,
        non-finite values or orientations that are not rotations.
        """
        n = len(self.links)
        force = real_array("specific_force", specific_force, (n, 3), batch=True)
        rot = rotations("orientation", orientation, (n,), batch=True)
        omega = None if gyro is None else real_array("gyro", gyro, (n, 3), batch=True)
        named = {"specific_force": force.shape[:-2], "orientation": rot.shape[:-3]}
        if omega is not None:
            named["gyro"] = omega.shape[:-2]
        try:
            np.broadcast_shapes(*named.values())
        except ValueError:
            shapes = ", ".join(f"{k} {v}" for k, v in named.items())
            raise InputError(f"leading dimensions do not broadcast: {shapes}") from None
        to_urdf = self.sensor_to_urdf
        world = self.heading @ rot  # R_{I S_k}(t)
        acc = free_acceleration(world, force)
        urdf_gyro = None if omega is None else np.einsum("nji,...nj->...ni", to_urdf, omega)
        return CalibratedImu(acc=acc, ori=world @ to_urdf, gyro=urdf_gyro)

    def as_dict(self) -> dict:
        """A JSON-able dict; rotations as 9 numbers each, row-major (docs/design.md §2)."""
        out: dict = {"format": _FORMAT, "version": _VERSION, "links": list(self.links)}
        for name in ("heading", "mounting", "sensor_offset"):
            out[name] = getattr(self, name).reshape(-1, 9).tolist()
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> ImuCalibration:
        """The inverse of :meth:`as_dict`; raises :class:`~pinkp.errors.InputError` naming the
        missing or malformed key."""
        if not isinstance(data, Mapping):
            raise InputError(f"data must be a mapping, got {type(data).__name__}")
        if data.get("format") != _FORMAT or data.get("version") != _VERSION:
            raise InputError(
                f"data is not a {_FORMAT} version {_VERSION} record "
                f"(format={data.get('format')!r}, version={data.get('version')!r})"
            )
        keys = ("links", "heading", "mounting", "sensor_offset")
        missing = [k for k in keys if k not in data]
        if missing:
            raise InputError(f"data lacks the keys {missing}")
        arrays = {}
        for name in keys[1:]:
            try:
                arrays[name] = np.asarray(data[name], dtype=np.float64).reshape(-1, 3, 3)
            except (TypeError, ValueError):
                raise InputError(f"data[{name!r}] must be a list of 9-number rows") from None
        return cls(links=tuple(data["links"]), **arrays)


def pelvis_orientation(calibration: ImuCalibration, orientation) -> np.ndarray | None:
    """``(..., 3, 3)`` ``R_{I B}`` of the pelvis from raw orientations ``(..., N, 3, 3)`` of the
    calibration's sensors (step 3 of the module docstring), or None without a pelvis sensor."""
    if "Pelvis" not in calibration.links:
        return None
    k = calibration.links.index("Pelvis")
    raw = rotations("orientation", orientation, (len(calibration.links),), batch=True)
    return calibration.heading[k] @ raw[..., k, :, :] @ calibration.mounting[k].T


def calibration_pose(model: KinematicModel, pose: str | np.ndarray) -> np.ndarray:
    """Joint angles ``(n,)`` of a calibration pose: ``"tpose"`` (all zeros, the model's zero),
    ``"npose"`` (:data:`NPOSE_SHOULDERS`, the rest zero) or an explicit array."""
    if isinstance(pose, str):
        if pose == "tpose":
            return np.zeros(model.dofs)
        if pose == "npose":
            missing = [j for j in NPOSE_SHOULDERS if j not in model.joint_names]
            if missing:
                raise InputError(f"pose='npose' needs the joints {missing}, not in the model")
            return np.array([NPOSE_SHOULDERS.get(j, 0.0) for j in model.joint_names])
        raise InputError(f"pose must be 'tpose', 'npose' or joint angles, got {pose!r}")
    return real_array("pose", pose, (model.dofs,))


def calibrate(
    model: KinematicModel,
    links: Sequence[str],
    reference_orientation,
    pose_orientation,
    pose: str | np.ndarray = "tpose",
    reference=None,
    shared_reference: bool = False,
    max_spread: float = MAX_SPREAD,
) -> ImuCalibration:
    """Heading offsets and mountings of the IMUs on ``links`` (module docstring, steps 1-2).

    - ``reference_orientation`` ``(T, N, 3, 3)``: ``R_{I'_k S_k}`` while the sensors are held
      in ``reference``. With ``shared_reference=True`` the sensors share one reference frame:
      either all N were held (the heading is their common average and they must agree within
      ``max_spread``) or ``(T, 3, 3)``, the one sensor that was held.
    - ``pose_orientation`` ``(T, N, 3, 3)``: ``R_{I'_k S_k}`` while the subject stands in
      ``pose`` (see :func:`calibration_pose`), facing +x.
    - ``reference``: ``R_{I S_k}`` during the heading stage, ``(3, 3)`` for all sensors or
      ``(N, 3, 3)``; default identity (sensor axes along the world's).

    Raises :class:`~pinkp.errors.InputError` on wrong shapes, non-finite values, non-rotations,
    a sensor whose spread exceeds ``max_spread`` (rad), or a reference stage tilted more than
    :data:`MAX_REFERENCE_TILT` from ``reference``;
    :class:`~pinkp.errors.UnknownNameError` for a link not in the model.
    """
    links = tuple(links)
    if not links or len(set(links)) != len(links):
        raise InputError(f"links must be distinct link names, got {links!r}")
    if not max_spread > 0:
        raise InputError(f"max_spread must be positive (radians), got {max_spread!r}")
    n = len(links)
    frames = [sensor_frame(model, link) for link in links]
    T = model.forward_kinematics([*links, *frames], np.eye(4), calibration_pose(model, pose))
    link_rot, sensor_rot = T[:n, :3, :3], T[n:, :3, :3]
    reference = np.eye(3) if reference is None else reference
    ref = rotations("reference", reference, batch=True)
    if ref.ndim == 2:
        ref = np.broadcast_to(ref, (n, 3, 3))
    elif ref.shape != (n, 3, 3):
        raise InputError(f"reference must have shape (3, 3) or ({n}, 3, 3), got {ref.shape}")
    heading = _heading(reference_orientation, ref, links, shared_reference, max_spread)
    held = _still_median("pose_orientation", pose_orientation, links, max_spread)
    mounting = np.swapaxes(link_rot, -1, -2) @ heading @ held
    offset = np.swapaxes(link_rot, -1, -2) @ sensor_rot
    return ImuCalibration(links=links, heading=heading, mounting=mounting, sensor_offset=offset)


def _heading(
    recorded, reference: np.ndarray, links: tuple[str, ...], shared: bool, max_spread: float
) -> np.ndarray:
    """``(N, 3, 3)`` heading offsets ``R_{I I'_k}`` from the reference stage."""
    name = "reference_orientation"
    n = len(links)
    if shared and np.ndim(recorded) == 3:
        if not np.allclose(reference, reference[0]):
            raise InputError("reference must be one (3, 3) rotation when one sensor was held")
        held = _still_median(name, np.asarray(recorded)[:, None], ("held sensor",), max_spread)
        reference, labels = reference[:1], ("held sensor",)
    else:
        held = _still_median(name, recorded, links, max_spread)
        labels = links
    raw = reference @ np.swapaxes(held, -1, -2)
    yaw = nearest_rotation_about_z(raw)
    tilt = rotation_angle(np.swapaxes(yaw, -1, -2) @ raw)
    for label, angle in zip(labels, tilt, strict=True):
        if angle > MAX_REFERENCE_TILT:
            raise InputError(
                f"{name}: sensor {label!r} is tilted {math.degrees(angle):.1f} deg from the "
                f"given reference orientation (at most {math.degrees(MAX_REFERENCE_TILT):.0f} "
                "deg): was it held as `reference` says?"
            )
    if not shared:
        return yaw
    common = nearest_rotation_about_z(yaw.sum(axis=0))
    spread = rotation_angle(np.swapaxes(common, -1, -2) @ yaw)
    worst = int(np.argmax(spread))
    if spread[worst] > max_spread:
        raise InputError(
            f"{name}: shared_reference=True but sensor {labels[worst]!r} has a heading "
            f"{math.degrees(spread[worst]):.1f} deg from the others' (at most "
            f"{math.degrees(max_spread):.1f} deg): the sensors do not share a reference frame"
        )
    return np.broadcast_to(common, (n, 3, 3))


def still_spread(recorded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The robust mean orientation ``(N, 3, 3)`` (chordal median) of each sensor over a
    calibration stage ``(T, N, 3, 3)`` and its spread ``(N,)`` (rad): the
    :data:`SPREAD_QUANTILE` quantile of the frames' angles to it (module docstring)."""
    median = chordal_median(recorded)
    deviation = rotation_angle(np.swapaxes(median, -1, -2) @ recorded)  # (T, N)
    return median, np.quantile(deviation, SPREAD_QUANTILE, axis=0)


def _still_median(name: str, value, links: Sequence[str], max_spread: float) -> np.ndarray:
    """``(N, 3, 3)`` robust mean orientation per sensor of a ``(T, N, 3, 3)`` recording that
    must be still (spread at most ``max_spread``)."""
    recorded = rotations(name, value, (len(links),), batch=True)
    if recorded.ndim != 4 or recorded.shape[0] < 1:
        raise InputError(
            f"{name} must have shape (T, {len(links)}, 3, 3) with T >= 1, got {recorded.shape}"
        )
    median, spread = still_spread(recorded)
    worst = int(np.argmax(spread))
    if spread[worst] > max_spread:
        raise InputError(
            f"{name}: sensor {links[worst]!r} moved during the calibration: "
            f"{SPREAD_QUANTILE:.0%} of its frames are within {math.degrees(spread[worst]):.1f} "
            f"deg of its median orientation, more than the {math.degrees(max_spread):.1f} deg "
            "allowed"
        )
    return median
