"""A synthetic sequence written out as the Xsens DOT CSV exports a user would record: the test
of the whole path from sensor files to predictions (``calibrate`` + ``run``), where the truth
is known.

The session has three stages, like a real one (docs/runtime.md, "Calibrating"):

1. heading reference: every sensor held still in a box aligned with the world (``R_{IS} = I``);
2. the known pose: the person stands in the T-pose facing +x, the pelvis at identity;
3. the motion: the sequence's own IMU signals (``ori`` of the URDF sensor frames in the world,
   the free acceleration, the gyro in the URDF sensor frames).

Smooth half-second turns join them. Each sensor gets a random mounting ``R_{US}`` (the case on
the URDF sensor frame) and a random heading of its own reference frame ``I'`` (a rotation about
z: ``R_{I'I}``), so what the file says is ``R_{I'S} = R_{I'I} R_{IU} R_{US}``, the specific force
``f_S = R_{IS}ᵀ (a - g)`` (``Acc_*``, gravity in it) or the free acceleration in ``I'``
(``FreeAcc_*``), and the gyro ``ω_S = R_{US}ᵀ ω_U`` in deg/s (``Gyr_*``), each with noise.
The device clock (``SampleTimeFine``, µs, 32 bits) starts near its wrap, as real ones do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pinkp.body import FPS, GRAVITY, sensor_frame
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel
from pinkp.rotations import rot_z

#: The two layouts of a DOT export: quaternion + specific force + gyro, or quaternion + free
#: acceleration (no gyro: the refinement has nothing to measure).
LAYOUTS = ("acc_gyro", "free_acc")
_WRAP = 2**32


@dataclass(frozen=True)
class DotSession:
    """What was written: the files, the sensor map (file stem -> link) and the stages' spans
    (seconds from the first sample): ``heading``, ``pose`` and ``motion`` (``[start, stop)``)."""

    files: tuple[Path, ...]
    sensor_map: dict[str, str]
    heading: tuple[float, float]
    pose: tuple[float, float]
    motion: tuple[float, float]

    def write_sensor_map(self, path: str | Path) -> Path:
        """Writes :attr:`sensor_map` as the sensor-map TOML the run-time commands read."""
        path = Path(path)
        lines = "".join(f'"{stem}" = "{link}"\n' for stem, link in self.sensor_map.items())
        path.write_text("[sensors]\n" + lines)
        return path


def _turn(a: np.ndarray, b: np.ndarray, count: int) -> np.ndarray:
    """``count`` rotations ``(count, N, 3, 3)`` from ``a`` to ``b`` (each ``(N, 3, 3)``),
    eased in and out (smoothstep in the slerp fraction)."""
    u = np.linspace(0.0, 1.0, count + 2)[1:-1]
    eased = u * u * (3 - 2 * u)
    out = np.empty((count, *a.shape))
    for k in range(a.shape[0]):
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a[k], b[k]])))
        out[:, k] = slerp(eased).as_matrix()
    return out


def write_dot_session(
    out: str | Path,
    model: KinematicModel,
    links: Sequence[str],
    orientation: np.ndarray,
    free_acceleration: np.ndarray,
    gyro: np.ndarray,
    layout: str = "acc_gyro",
    seed: int = 0,
    still_seconds: float = 3.0,
    turn_seconds: float = 0.5,
    noise: tuple[float, float, float] = (0.05, 0.01, math.radians(0.3)),
) -> DotSession:
    """Writes one ``<link>_<device>.csv`` per link into ``out`` for a motion given as the
    network's clean inputs on ``links`` (``orientation (T, N, 3, 3)`` of the URDF sensor
    frames, ``free_acceleration (T, N, 3)``, ``gyro (T, N, 3)``, at :data:`~pinkp.body.FPS`).
    ``noise``: white noise of the specific force (m/s²) and the gyro (rad/s), and the
    orientation's error (rad per axis, drifting over half a second); the defaults are of the
    order of an Xsens DOT's data sheet (0.3 deg of roll and pitch error)."""
    if layout not in LAYOUTS:
        raise InputError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    n = len(links)
    mounting = Rotation.random(n, random_state=rng.integers(2**31)).as_matrix()  # R_{US}
    heading = rot_z(rng.uniform(-math.pi, math.pi, n))  # R_{I'I}
    frames = [sensor_frame(model, link) for link in links]
    tpose = model.forward_kinematics(frames, np.eye(4), np.zeros(model.dofs))[:, :3, :3]
    still, turn = round(still_seconds * FPS), round(turn_seconds * FPS)
    box = np.broadcast_to(np.eye(3), (n, 3, 3))  # R_{IS} in the box
    posed = tpose @ mounting  # R_{IS} in the T-pose
    moving = orientation @ mounting  # R_{IS}(t)
    world = np.concatenate([
        np.broadcast_to(box, (still, n, 3, 3)), _turn(box, posed, turn),
        np.broadcast_to(posed, (still, n, 3, 3)), _turn(posed, moving[0], turn), moving,
    ])  # fmt: skip
    count = len(world)
    acc = np.zeros((count, n, 3))
    acc[count - len(moving) :] = free_acceleration
    # The gyro of the stages and turns from the orientation's own change (R_k^T R_{k+1} per
    # frame), the motion's from the sequence.
    step = np.swapaxes(world[:-1], -1, -2) @ world[1:]
    omega_s = np.zeros((count, n, 3))
    omega_s[1:] = Rotation.from_matrix(step.reshape(-1, 3, 3)).as_rotvec().reshape(-1, n, 3) * FPS
    omega_s[count - len(moving) :] = np.einsum("nji,tnj->tni", mounting, gyro)
    reported = heading @ world @ _orientation_error(rng, count, n, noise[2])  # R_{I'S}
    specific = np.einsum("tnji,tnj->tni", world, acc - GRAVITY) + rng.normal(
        scale=noise[0], size=acc.shape
    )
    omega_s = omega_s + rng.normal(scale=noise[1], size=omega_s.shape)
    start_clock = _WRAP - int(1.5e6)  # the device clock wraps 1.5 s into the recording
    clock = (start_clock + np.round(np.arange(count) * 1e6 / FPS).astype(np.int64)) % _WRAP
    files, sensor_map = [], {}
    for k, link in enumerate(links):
        stem = f"{link}_{20260101 + k:08d}"
        quat = Rotation.from_matrix(reported[:, k]).as_quat(scalar_first=True)
        columns = {"PacketCounter": np.arange(1, count + 1), "SampleTimeFine": clock}
        columns |= {f"Quat_{a}": quat[:, i] for i, a in enumerate("WXYZ")}
        if layout == "acc_gyro":
            columns |= {f"Acc_{a}": specific[:, k, i] for i, a in enumerate("XYZ")}
            gyro_deg = np.degrees(omega_s[:, k])
            columns |= {f"Gyr_{a}": gyro_deg[:, i] for i, a in enumerate("XYZ")}
        else:  # free acceleration in the sensor's own reference frame, gravity removed
            free = np.einsum("ij,tj->ti", heading[k], acc[:, k]) + rng.normal(
                scale=noise[0], size=(count, 3)
            )
            columns |= {f"FreeAcc_{a}": free[:, i] for i, a in enumerate("XYZ")}
        path = out / f"{stem}.csv"
        _write_dot_csv(path, columns, tag=link, quaternion_only=layout == "free_acc")
        files.append(path)
        sensor_map[stem] = link
    margin = 0.25  # seconds kept clear of each stage's edges
    pose_start = (still + turn) / FPS
    motion_start = (2 * still + 2 * turn) / FPS
    return DotSession(
        files=tuple(files),
        sensor_map=sensor_map,
        heading=(margin, still / FPS - margin),
        pose=(pose_start + margin, pose_start + still / FPS - margin),
        motion=(motion_start, count / FPS),
    )


def _orientation_error(rng: np.random.Generator, count: int, n: int, scale: float) -> np.ndarray:
    """``(count, n, 3, 3)`` small rotations whose rotation vectors wander smoothly with a
    standard deviation ``scale`` per axis: a sensor-fusion filter's error drifts over a second
    or so, it does not jump from sample to sample (white noise would give the orientation a rate
    of its own that the gyro does not see)."""
    width = FPS // 2
    white = rng.normal(size=(count + width - 1, n, 3))
    kernel = np.ones(width) / np.sqrt(width)  # a moving sum with the white noise's variance
    smooth = np.apply_along_axis(lambda x: np.convolve(x, kernel, mode="valid"), 0, white)
    return Rotation.from_rotvec(scale * smooth.reshape(-1, 3)).as_matrix().reshape(count, n, 3, 3)


def _write_dot_csv(path: Path, columns: dict, tag: str, quaternion_only: bool) -> None:
    mode = "Extended(Quaternion)" if quaternion_only else "Complete(Quaternion)"
    header = [
        "sep=,", f"DeviceTag:,{tag}", "FirmwareVersion:,2.0.0", "AppVersion:,2021.0",
        "SyncStatus:,Synced", f"OutputRate:,{FPS}Hz", "FilterProfile:,General",
        f"Measurement Mode:,Sensor fusion Mode - {mode}",
        "StartTime: ,2026-01-01_12:00:00_000 GMT+0", "© synthetic (pinkp.synth.dot_files)", "",
    ]  # fmt: skip
    names = list(columns)
    integer = {"PacketCounter", "SampleTimeFine"}
    rows = zip(*(columns[name] for name in names), strict=True)
    lines = [
        ",".join(
            str(int(v)) if name in integer else f"{v:.6f}"
            for name, v in zip(names, row, strict=True)
        )
        for row in rows
    ]
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text("\n".join([*header, ",".join(names), *lines]) + "\n")
    tmp.replace(path)
