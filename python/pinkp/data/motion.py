"""Synthetic whole-body motion for the paper's seven tasks (DESIGN.md §5).

A sequence is a random *schedule* (standing periods, starts, stops and speed changes as C2
smooth steps of a gait envelope ``e(t)``, and a heading that keeps turning), turned into joint
angles by gait-cycle shapes of the textbooks (Winter, *Biomechanics and Motor Control of Human
Movement*, 2009, ch. 4; Perry & Burnfield, *Gait Analysis*, 2010: hip flexion about +30/-10 deg,
knee flexion about 15 deg in loading response and 60 deg in swing, ankle push-off about -20 deg).
The gait phase advances at ``cadence * e(t)``, so the person stops when the envelope does.

Everything here is a torch function of time, so that joint velocities and accelerations are
exact derivatives (forward-mode autodiff, :func:`pinkp.data.smooth.time_derivatives`).
The floating base is placed afterwards by :mod:`pinkp.data.locomotion` so that the stance foot
does not slide.

Joint conventions of the Xsens-style model at its T-pose zero (x forward, y left, z up):
hip flexion = -roty, knee flexion = +roty, ankle dorsiflexion = -roty, hip abduction = +rotx on
the left and -rotx on the right; an arm with shoulder angles (rotx, roty, rotz) =
(±90°, azimuth, ±elevation) hangs at ``elevation`` from vertical (0 = down, 90 = forward),
turned ``azimuth`` towards the midline; elbow flexion = ±rotz (right +, left -).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from pinkp.data.smooth import TAU, bump, ramps, rot_x, rot_y, rot_z, smoothstep
from pinkp.errors import InputError

DEG = math.pi / 180
#: Gait-cycle phase of peak hip flexion (terminal swing).
HIP_PEAK, HIP_AMPLITUDE = 0.95, 21.0
KNEE_SWING = (0.75, 5.0)
#: Stance-weight hand-over between the feet, (centre, sharpness, power) of
#: :func:`_stance_weights`, for walking and for side stepping. Chosen (by measuring foot skate
#: and 60 Hz signal consistency on generated data) so the weight passes to the leading foot
#: when the two feet move alike, and gradually enough for the base acceleration.
STANCE_WALKING, STANCE_SIDE = (0.4, 2.0, 2), (0.3, 2.0, 2)

LOCOMOTION_TASKS = (
    "forward_walking_normal",
    "forward_walking_fast",
    "backward_walking",
    "side_stepping",
)
ARM_TASKS = (
    "forward_walking_lifting_arms",
    "forward_walking_waving_arms",
    "forward_walking_clapping_hands",
)
TASKS = LOCOMOTION_TASKS + ARM_TASKS


@dataclass(frozen=True)
class GaitStyle:
    """A subject's way of moving."""

    cadence: float = 0.92
    """Strides per second at normal walking (about 110 steps/min)."""
    step_scale: float = 1.0
    """Scales the sagittal hip and knee amplitudes (step length)."""
    arm_swing: float = 1.0
    asymmetry: float = 0.0
    """Relative amplitude difference, left minus right."""

    @staticmethod
    def random(rng: np.random.Generator) -> GaitStyle:
        return GaitStyle(
            cadence=float(rng.uniform(0.85, 1.0)),
            step_scale=float(rng.uniform(0.9, 1.1)),
            arm_swing=float(rng.uniform(0.6, 1.4)),
            asymmetry=float(rng.uniform(-0.06, 0.06)),
        )


@dataclass(frozen=True)
class TaskProfile:
    speed: float  # envelope level while moving (scales amplitudes)
    cadence: float  # multiplies the subject's cadence
    direction: str  # forward | backward | side
    arms: str | None = None  # lifting | waving | clapping


PROFILES = {
    "forward_walking_normal": TaskProfile(1.0, 1.0, "forward"),
    "forward_walking_fast": TaskProfile(1.1, 1.15, "forward"),
    "backward_walking": TaskProfile(0.8, 0.85, "backward"),
    "side_stepping": TaskProfile(1.0, 0.75, "side"),
    "forward_walking_lifting_arms": TaskProfile(1.0, 1.0, "forward", "lifting"),
    "forward_walking_waving_arms": TaskProfile(1.0, 1.0, "forward", "waving"),
    "forward_walking_clapping_hands": TaskProfile(1.0, 1.0, "forward", "clapping"),
}


@dataclass(frozen=True)
class Schedule:
    """The random timeline of one sequence."""

    duration: float
    ramp_starts: tuple[float, ...]
    ramp_durations: tuple[float, ...]
    ramp_steps: tuple[float, ...]
    side_sign: tuple[float, ...]  # per ramp, for side stepping: +1 left, -1 right
    heading_amplitudes: tuple[float, ...]
    heading_frequencies: tuple[float, ...]
    heading_phases: tuple[float, ...]
    heading0: float
    arm_period: float
    arm_phase: float

    @staticmethod
    def random(rng: np.random.Generator, duration: float, speed: float) -> Schedule:
        """Stand, start, walk with speed changes, stop, repeat: each level change a C2 ramp."""
        starts, durations, steps, signs = [], [], [], []
        t, level, sign = float(rng.uniform(1.0, 3.0)), 0.0, 1.0
        while t < duration:
            if level == 0.0:  # start walking
                target = speed * float(rng.uniform(0.85, 1.1))
                sign = float(rng.choice([-1.0, 1.0]))
            elif rng.random() < 0.35:  # stop
                target = 0.0
            else:  # change speed
                target = speed * float(rng.uniform(0.75, 1.15))
            ramp = float(rng.uniform(0.8, 2.0))
            starts.append(t)
            durations.append(ramp)
            steps.append(target - level)
            signs.append(sign)
            level = target
            hold = rng.uniform(1.5, 4.0) if level == 0.0 else rng.uniform(5.0, 15.0)
            t += ramp + float(hold)
        k = 3
        return Schedule(
            duration=duration,
            ramp_starts=tuple(starts),
            ramp_durations=tuple(durations),
            ramp_steps=tuple(steps),
            side_sign=tuple(signs),
            heading_amplitudes=tuple(rng.uniform(0.4, 1.4, k)),
            heading_frequencies=tuple(rng.uniform(1 / 40, 1 / 12, k)),
            heading_phases=tuple(rng.uniform(0, TAU, k)),
            heading0=float(rng.uniform(-math.pi, math.pi)),
            arm_period=float(rng.uniform(3.0, 5.0)),
            arm_phase=float(rng.uniform(0, 1)),
        )


def _side_envelope(t: torch.Tensor, schedule: Schedule) -> torch.Tensor:
    """±1 per walking bout (side stepping direction), switching only while standing."""
    level = torch.zeros_like(t)
    previous = 0.0
    for start, duration, sign in zip(
        schedule.ramp_starts, schedule.ramp_durations, schedule.side_sign, strict=True
    ):
        level = level + (sign - previous) * smoothstep((t - start) / duration)
        previous = sign
    return level


class MotionModel:
    """Joint angles and pelvis orientation of one subject performing one task.

    Call :meth:`trajectories` with times ``(T,)``; it returns ``(s, R_B, weights)``: joint
    positions in ``joint_names`` order, the pelvis rotation, and the stance weights of the
    left and right foot ``(T, 2)``, which sum to one. All are smooth torch functions of time.
    """

    def __init__(
        self,
        joint_names: tuple[str, ...],
        task: str,
        style: GaitStyle,
        schedule: Schedule,
        clap_azimuth: float = 0.0,
    ):
        if task not in PROFILES:
            raise InputError(f"unknown task {task!r}; tasks: {', '.join(TASKS)}")
        self.index = {name: i for i, name in enumerate(joint_names)}
        self.n = len(joint_names)
        self.task, self.profile, self.style, self.schedule = task, PROFILES[task], style, schedule
        self.clap_azimuth = clap_azimuth

    def envelope(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sch = self.schedule
        return ramps(t, sch.ramp_starts, sch.ramp_durations, sch.ramp_steps)

    def trajectories(self, t: torch.Tensor):
        e, e_integral = self.envelope(t)
        cadence = self.style.cadence * self.profile.cadence
        sign = -1.0 if self.profile.direction == "backward" else 1.0
        # At the task's speed level the gait runs at the subject's cadence; amplitudes scale
        # with the level, so a faster task also takes longer steps.
        phase = sign * cadence * e_integral / self.profile.speed
        amp = e
        joints: dict[str, torch.Tensor] = {}
        if self.profile.direction == "side":
            self._side_step(joints, phase, amp, _side_envelope(t, self.schedule))
        else:
            self._walk(joints, phase, amp)
        self._arms(joints, t, phase, amp)
        s = torch.zeros(*t.shape, self.n, dtype=t.dtype)
        columns = [s[..., i] for i in range(self.n)]
        for name, value in joints.items():
            if name in self.index:
                columns[self.index[name]] = value
        s = torch.stack(columns, -1)
        weights = _stance_weights(phase, self.profile.direction == "side")
        return s, self._pelvis(t, phase, amp, e_integral), weights

    # -- legs -------------------------------------------------------------------------------

    def _walk(self, joints: dict, phase: torch.Tensor, amp: torch.Tensor) -> None:
        style = self.style
        for side, offset, gain in (
            ("Left", 0.0, 1 + style.asymmetry / 2),
            ("Right", 0.5, 1 - style.asymmetry / 2),
        ):
            p = phase + offset
            a = amp * gain * style.step_scale
            hip_flexion = 10 + HIP_AMPLITUDE * torch.cos(TAU * (p - HIP_PEAK))
            knee_flexion = 4 + 13 * bump(p, 0.13, 10) + 56 * bump(p, KNEE_SWING[0], KNEE_SWING[1])
            dorsiflexion = -5 * bump(p, 0.05, 10) + 10 * bump(p, 0.42, 6) - 20 * bump(p, 0.63, 12)
            abduction = -4 * torch.cos(TAU * (p - 0.2))
            rotation = 4 * torch.cos(TAU * (p - 0.1))
            mirror = 1.0 if side == "Left" else -1.0
            joints[f"j{side}Hip_roty"] = -a * hip_flexion * DEG
            joints[f"j{side}Knee_roty"] = (amp * 4 + a * (knee_flexion - 4)) * DEG
            joints[f"j{side}Ankle_roty"] = -amp * dorsiflexion * DEG
            joints[f"j{side}Hip_rotx"] = mirror * amp * abduction * DEG
            joints[f"j{side}Hip_rotz"] = mirror * amp * rotation * DEG
            joints[f"j{side}BallFoot_roty"] = -amp * 8 * bump(p, 0.6, 6) * DEG
            joints[f"j{side}Knee_rotz"] = mirror * amp * 3 * bump(p, 0.72, 4) * DEG
            joints[f"j{side}Ankle_rotx"] = mirror * amp * 3 * torch.cos(TAU * (p - 0.3)) * DEG

    def _side_step(self, joints: dict, phase: torch.Tensor, amp: torch.Tensor, direction) -> None:
        """Lateral steps: the leading leg abducts in its swing, the trailing one closes in."""
        for side, offset in (("Left", 0.0), ("Right", 0.5)):
            p = phase + offset
            mirror = 1.0 if side == "Left" else -1.0
            # Lateral foot displacement relative to the pelvis, the same world direction for
            # both legs: out in swing (0.6 -> 1.0), back in during stance.
            lateral = 0.5 - 0.5 * torch.cos(TAU * (p - 0.8) / 2) ** 2
            leading = 0.5 + 0.5 * direction * mirror  # 1 for the leg stepping out
            width = 9 + 3 * leading
            joints[f"j{side}Hip_rotx"] = direction * amp * (width * lateral - 6) * DEG
            lift = bump(p, 0.8, 6)
            joints[f"j{side}Hip_roty"] = -amp * (8 + 18 * lift) * DEG
            joints[f"j{side}Knee_roty"] = amp * (8 + 35 * lift) * DEG
            joints[f"j{side}Ankle_roty"] = -amp * (4 + 8 * lift) * DEG

    # -- arms -------------------------------------------------------------------------------

    def _set_arm(self, joints: dict, side: str, elevation, azimuth, elbow) -> None:
        mirror = 1.0 if side == "Right" else -1.0
        joints[f"j{side}Shoulder_rotx"] = mirror * torch.full_like(elevation, 90 * DEG)
        joints[f"j{side}Shoulder_roty"] = azimuth
        joints[f"j{side}Shoulder_rotz"] = mirror * elevation
        joints[f"j{side}Elbow_rotz"] = mirror * elbow

    def _arms(self, joints: dict, t: torch.Tensor, phase: torch.Tensor, amp: torch.Tensor) -> None:
        style, arms = self.style, self.profile.arms
        swing = {}
        for side, offset in (("Left", 0.45), ("Right", 0.95)):
            p = phase + offset
            a = amp * style.arm_swing
            swing[side] = (
                a * 15 * torch.cos(TAU * p) * DEG,
                (15 + a * 8 * torch.cos(TAU * p)) * DEG,
            )
        zero = torch.zeros_like(t)
        cycle = (t / self.schedule.arm_period + self.schedule.arm_phase) % 1.0
        # Activity bouts: on for most of each arm cycle, easing in and out (C2).
        active = smoothstep((cycle - 0.05) / 0.15) * (1 - smoothstep((cycle - 0.8) / 0.15))
        for side in ("Left", "Right"):
            elevation, elbow = swing[side]
            azimuth = zero
            if arms == "lifting":
                # Both arms raised forward to about 150 deg and lowered again.
                elevation = elevation + active * (150 * DEG - elevation)
                elbow = elbow * (1 - active)
            elif arms == "waving" and side == "Right":
                wave = torch.sin(TAU * 2.0 * t)
                elevation = elevation + active * (150 * DEG - elevation)
                azimuth = active * (-80 * DEG)  # raised sideways
                elbow = elbow + active * ((55 + 30 * wave) * DEG - elbow)
            elif arms == "clapping":
                # Arms forward at shoulder height; the azimuth closes to the clap angle at which
                # the hands meet (solved per subject), twice a second.
                clap = 0.5 - 0.5 * torch.cos(TAU * 2.0 * t)
                elevation = elevation + active * (80 * DEG - elevation)
                azimuth = active * (-0.3 + clap * (self.clap_azimuth + 0.3))
                elbow = elbow + active * (25 * DEG - elbow)
            self._set_arm(joints, side, elevation, azimuth, elbow)
        joints["jT9T8_rotx"] = 2 * DEG * amp * torch.sin(TAU * phase)
        joints["jT9T8_rotz"] = -4 * DEG * amp * torch.cos(TAU * (phase - 0.1))
        joints["jL5S1_roty"] = (2 + 2 * torch.cos(2 * TAU * phase)) * DEG * amp

    # -- pelvis -----------------------------------------------------------------------------

    def heading(self, t: torch.Tensor, e_integral: torch.Tensor) -> torch.Tensor:
        """Keeps turning, faster while walking: driven by ``0.3 t + 0.7 ∫e``."""
        sch = self.schedule
        clock = 0.3 * t + 0.7 * e_integral
        psi = torch.full_like(t, sch.heading0)
        for a, f, p in zip(
            sch.heading_amplitudes, sch.heading_frequencies, sch.heading_phases, strict=True
        ):
            psi = psi + a * torch.sin(TAU * f * clock + p)
        return psi

    def _pelvis(self, t, phase, amp, e_integral) -> torch.Tensor:
        yaw = self.heading(t, e_integral) + amp * 4 * DEG * torch.cos(TAU * (phase - 0.1))
        if self.profile.direction == "side":
            yaw = self.heading(t, e_integral)
        obliquity = amp * 4 * DEG * torch.sin(2 * TAU * phase)
        tilt = amp * (2 + 1.5 * torch.cos(2 * TAU * phase)) * DEG
        return rot_z(yaw) @ rot_y(tilt) @ rot_x(obliquity)


def _stance_weights(phase: torch.Tensor, side_stepping: bool) -> torch.Tensor:
    """Smooth stance weights ``(T, 2)`` of the left and right foot (left heel strike at phase
    0, the right foot half a cycle later); they sum to one."""
    centre, sharpness, power = STANCE_SIDE if side_stepping else STANCE_WALKING
    left = bump(phase, centre, sharpness) ** power
    right = bump(phase + 0.5, centre, sharpness) ** power
    return torch.stack([left, right], -1) / (left + right)[..., None]
