"""Synthetic whole-body motion for the paper's seven tasks (docs/design.md §5).

A sequence is a random *schedule* (standing periods, starts, stops and speed changes as C2
smooth steps of a gait envelope ``e(t)``, and a heading that goes straight on or turns along
curves of varying radius), turned into joint angles by gait-cycle shapes of the textbooks (Winter,
*Biomechanics and Motor Control of Human Movement*, 2009, ch. 4; Perry & Burnfield, *Gait
Analysis*, 2010: hip flexion about +30/-10 deg, knee flexion about 15 deg in loading response
and 60 deg in swing, ankle push-off about -20 deg). The gait phase advances at
``cadence * e(t)``, so the person stops when the envelope does. Every one of the 66 degrees of
freedom moves: the out-of-plane leg rotations (Kadaba et al., J Orthop Res 8:383, 1990;
Lafortune et al., J Biomech 25:347, 1992), the arm swing in three dimensions (Murray et al.,
Phys Ther 47:272, 1967 and J Bone Joint Surg 52:1267, 1970), the trunk counter-rotation and
sway (Stokes et al., J Biomech 22:43, 1989; Thorstensson et al., Acta Physiol Scand 121:9,
1984), the head stabilised in space (Pozzo et al., Exp Brain Res 82:97, 1990); standing
people now and then bow, at the hips and the spine (Esola et al., Spine 21:71, 1996), and fast
walkers now and then break into a run, with a flight phase (Novacheck, Gait Posture 7:77, 1998).
Strides vary
smoothly in duration and amplitude by a few per cent (stride-time CV about 2 %: Hausdorff et
al., J Appl Physiol 78:349, 1995), and a standing person sways (Winter, Gait Posture 3:193,
1995; Prieto et al., IEEE TBME 43:956, 1996).

Everything here is a torch function of time, so that joint velocities and accelerations are
exact derivatives (forward-mode autodiff, :func:`pinkp.synth.smooth.time_derivatives`). The
pelvis path and the legs under it are made by :mod:`pinkp.synth.locomotion` and
:mod:`pinkp.synth.legs` from these nominal trajectories.

Joint conventions of the Xsens-style model at its T-pose zero (x forward, y left, z up):
hip flexion = -roty, knee flexion = +roty, ankle dorsiflexion = -roty, hip abduction = +rotx on
the left and -rotx on the right; an arm with shoulder angles (rotx, roty, rotz) =
(±(90° - abduction), azimuth, ±elevation) hangs at ``elevation`` from vertical (0 = down,
90 = forward), turned ``azimuth`` towards the midline; elbow flexion = ±rotz (right +, left -),
forearm rotation = elbow roty; shoulder-girdle elevation = -rotx on the right, +rotx on the
left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from pinkp.body import TASKS
from pinkp.errors import InputError
from pinkp.rotations import rot_x, rot_y, rot_z
from pinkp.synth.smooth import TAU, bump, ramps, smoothstep

DEG = math.pi / 180
CM = 0.01
#: Gait-cycle phase of peak hip flexion (terminal swing).
HIP_PEAK, HIP_AMPLITUDE = 0.95, 21.0
#: Knee flexion waves on top of 4 deg, (phase of the peak, sharpness of the bump, amplitude in
#: deg) (Perry & Burnfield 2010; Winter 2009). Loading response: about 17 deg at 15 % of the
#: cycle, back to about 5 deg only by terminal stance (40 %), so the pelvis rises smoothly over
#: the stance leg. Swing: about 60 deg at 72 %, already 35–40 deg at toe-off (60 %) and nearly
#: straight again at initial contact: the trailing foot leaves the floor well behind the body,
#: which sets the step length.
KNEES = ((0.15, 4.0, 13.0), (0.72, 2.6, 52.0))
#: Stance-weight hand-over between the feet, (centre, sharpness, power) of
#: :func:`_stance_weights`, for walking and for side stepping. Chosen (by measuring foot skate
#: and 60 Hz signal consistency on generated data) so the weight passes to the leading foot
#: when the two feet move alike, and gradually enough for the base acceleration.
STANCE_WALKING, STANCE_SIDE = (0.3, 2.0, 2), (0.3, 2.0, 2)
#: Running (Novacheck 1998, jogging at about 3 m/s; Cavanagh & Kram, Med Sci Sports Exerc
#: 21:467, 1989): the chance that a speed change (other than a stop) of a task that runs
#: (:class:`TaskProfile`) breaks into a run or, running, changes its pace (in the default
#: dataset a quarter of forward_walking_fast's frames are then a run), and the running
#: envelope level over the task's walking level (uniform): the cadence rises with it, to
#: 145–195 steps/min from the fast walk's 120–140. The gait passes
#: from walking to running over the speed ramp (0.8–2 s, a few steps, as people break into a
#: run; :attr:`Schedule.run_steps`).
RUN_CHANCE, RUN_LEVEL = 0.7, (1.2, 1.4)
#: Phase of toe-off in a running stride (each foot is on the ground from 0 to here, then in
#: the air: the flight phases are the gaps between the two feet's stances), and the phase width
#: over which a foot lands or leaves (smooth).
RUN_TOE_OFF, RUN_CONTACT_EDGE = 0.34, 0.03
#: The stance weights (:data:`STANCE_WALKING`) of a run: centred on mid-stance, so the weight
#: passes to the landing foot in mid-flight, where neither carries it (:func:`_running_contact`
#: says which foot is down).
STANCE_RUNNING = (RUN_TOE_OFF / 2, 4.0, 2)
#: Running knee flexion on top of 15 deg, (peak phase, sharpness, amplitude in deg) as
#: :data:`KNEES`: about 45 deg at mid-stance, the leg's spring (Novacheck 1998; Cavagna et al.,
#: J Physiol 262:639, 1976), then, in swing, flexing fast after toe-off to about 60 deg at
#: half the stride and 85–110 deg at 60–70 % of it, more the faster the run (the swing bumps
#: scale with the run's speed).
RUN_KNEES = ((RUN_TOE_OFF / 2, 6.0, 30.0), (0.56, 3.5, 55.0), (0.68, 3.5, 55.0))
#: Running ankle dorsiflexion on top of 5 deg, as :data:`RUN_KNEES`: dorsiflexed by about 20
#: deg at mid-stance, the shank rolling over the foot, and plantar-flexed by about 20 deg just
#: after toe-off, the push-off (Novacheck 1998).
RUN_ANKLES = ((RUN_TOE_OFF / 2, 8.0, 15.0), (RUN_TOE_OFF + 0.03, 10.0, -28.0))
#: Running hip flexion: mean and amplitude (deg) of a cosine peaking in late swing, about
#: +45 deg, and extended by about 10 deg at toe-off (Novacheck 1998).
RUN_HIP_PEAK, RUN_HIP_MEAN, RUN_HIP_AMPLITUDE = 0.85, 15.0, 32.0
#: Extra anterior pelvic tilt and forward trunk lean when running (deg; Novacheck 1998:
#: pelvic tilt about 5 deg more than walking; Thorstensson et al. 1984), the arm's swing
#: (shoulder flexion amplitude, deg) and the elbow flexion it is held at (deg; about 90).
RUN_TILT, RUN_LEAN, RUN_ARM_SWING, RUN_ELBOW = 4.0, 5.0, 30.0, 85.0
#: Gait amplitude (share of the task's speed level) below which the stance weights pass from
#: alternating to even: starting and stopping take the weight off and onto both feet.
STANDING_LEVEL = 0.3
#: Share of the trunk's counter-rotation, lateral bending and flexion taken by each spinal
#: joint, lumbar to thoracic (the thoracic spine rotates most: Stokes et al. 1989).
SPINE = (("jL5S1", 0.15), ("jL4L3", 0.15), ("jL1T12", 0.3), ("jT9T8", 0.4))
#: The (left, right) reach of one raise of the arm tasks: both arms, or one arm leading or
#: alone, as in everyday bimanual and one-handed reaching.
ARM_BOUTS = ((1.0, 1.0), (1.0, 0.15), (0.15, 1.0), (0.9, 0.7), (0.7, 0.9))
#: A wave's two extreme postures (deg, the keys of :meth:`MotionModel._set_arm`): the hand
#: held high in front, or the arm raised sideways to the horizontal with the forearm up, as
#: in real waving (Bandai ``bye``: abducted about 90 deg, the humerus rotated about -40 deg,
#: the elbow bent about 50 deg); each bout waves in a random blend of the two, with the arm
#: of the larger reach or both (:data:`ARM_BOUTS`), at a random rate (Hz, log-uniform) and
#: size (the share of :data:`WAVE_ELBOW`, log-uniform; the wrist always waves by
#: :data:`WAVE_WRIST`). Real waves differ in both: in the Bandai ``bye`` recordings of the
#: training styles the forearm sweeps by ±20 deg at 1.1 Hz (``masculinity``), the arm rocks
#: by ±10 deg at 0.85 Hz (``feminine``), or a raised forearm hardly moves while the hand
#: waves (``normal``, ``happy``: under ±2 deg). The shoulder rocks with the wave too (all
#: styles: humeral ab/adduction, rotation and flexion of 1–23 deg standard deviation at the
#: wave's rate; abducting and flexing as the elbow flexes, the rotation either way): by
#: :data:`WAVE_SHOULDER` times a size of its own (:data:`WAVE_SIZE`), the rotation by
#: :data:`WAVE_TWIST` of that, its sign drawn per bout. A wave can also be made low, the upper arm
#: hanging and the forearm up (:data:`WAVE_LOW`: half the training styles' ``bye``, abducted 15–31
#: deg, the elbow at 109–133), in a share of each bout drawn from Beta(0.5, 0.5), and the sideways
#: wave's abduction and every wave's elbow flexion differ per bout by up to :data:`WAVE_SPREAD` (the
#: training styles' sideways waves: 52–128 deg of abduction, the elbow at 4–64).
WAVE_HIGH = {"elevation": 150.0, "azimuth": -80.0, "pronation": -20.0, "elbow": 55.0}
WAVE_SIDEWAYS = {"elevation": 20.0, "azimuth": -40.0, "pronation": -30.0, "elbow": 50.0}
WAVE_LOW = {"elevation": 0.0, "azimuth": -10.0, "pronation": -10.0, "elbow": 100.0}
WAVE_SPREAD = {"abduction": 20.0, "elbow": 15.0}
WAVE_SIDEWAYS_ABDUCTION, WAVE_RATE, WAVE_SIZE = 88.0, (0.8, 3.0), (0.05, 1.0)
WAVE_ELBOW, WAVE_WRIST, WAVE_SHOULDER, WAVE_TWIST = 30.0, 15.0, 25.0, 0.3
#: Gait oscillations (deg or share) measured on the imported real walking (Bandai Namco
#: dataset 1, GAMES-105; first stride harmonic against the hip's flexion, ``benchmarks/
#: real_motion.py`` imports them). The hanging arm abducts as it swings
#: forward, by about a quarter of its flexion (real: 2.5–7.8 deg against 10–15 deg of flexion,
#: in phase in both sources); ``SWING_ABDUCTION`` is the share of the subject's abduction it
#: adds and takes away (the abduction stays above 0, the URDF's limit). The forearm's rotation
#: during the swing (real: ±0.8–2.3 deg) and the knee's axial rotation (real: ±0.8–1.4 deg
#: in three of four legs, 6 in one GAMES-105 leg; Lafortune et al. 1992 measured about ±4
#: with bone pins, where skin markers and a BVH's knee hardly see it) are smaller than
#: textbook values.
SWING_ABDUCTION, SWING_PRONATION, KNEE_ROTATION = 0.5, 1.5, 2.0
#: Share of the pelvis's rotation that the ankle complex takes up under a planted foot, the
#: hip the rest. Kadaba et al. 1990 give the hip about ±5 deg against the pelvis; bone pins
#: put several degrees of axial rotation between tibia and calcaneus in stance (Lundgren et
#: al., Gait Posture 28:93, 2008). The imported real walking splits it about half and half
#: (stride harmonic, hip against ankle: Bandai 1.5–2.6 against 3.4–5.4 deg, GAMES-105 2.5–5.9
#: against 1.3–2.6).
ANKLE_ROTATION_SHARE = 0.5
#: Range of a sequence's scale of its heading's turns (log-uniform): from walking straight on
#: to curves of a few metres' radius. Real walks are either: the Bandai recordings turn at a
#: median 1.5 deg/s (90th percentile 5), the GAMES-105 walk at 36 (65).
CURVINESS = (0.05, 1.0)
#: Share of :data:`CURVINESS` that side stepping turns with. People step sideways to keep
#: facing something (a counter, a shelf, a partner) and reorient between bouts, not while
#: stepping. Turning the pelvis over planted feet that step sideways makes the legs' IK add
#: hip axial rotation (4.3 deg std beyond the nominal 2.0 at full curviness; 0.9 with no
#: turning).
SIDE_STEP_TURNING = 0.1
#: Sharpness of the side step's lift (hip and knee flexion, ankle dorsiflexion; a bump at
#: 0.8 of the cycle, mid-swing): the walking swing knee's (:data:`KNEES`), half its peak over
#: about a quarter of the cycle. With it the foot makes 81 % of its sideways travel within
#: 1 cm of the floor (the default dataset; forward walking 14 %; a sharpness of 6, a lift
#: over the middle 15 % of the cycle only, 92 %): side stepping is the task whose feet slide
#: most.
SIDE_LIFT_SHARPNESS = 2.6
#: Range (s) of an arm-task bout's duration and of the pause after it (log-uniform), and the
#: longest easing in and out of a bout: people raise, wave or clap for a moment or hold it
#: for many seconds, so a raised arm says nothing of when it comes down.
ARM_BOUT_DURATION, ARM_BOUT_GAP, ARM_BOUT_EASE = (1.5, 12.0), (0.5, 6.0), 0.6
#: Range (s, log-uniform) of a standing pause between walking bouts: from a brief stop to
#: standing still for a while, so that standing says nothing of when walking resumes.
STANDING_HOLD = (1.5, 15.0)
#: A standing person bows now and then: the chance that a standing pause holds a bow, the
#: bow's duration (s, uniform; easing down, holding and coming up a third each) and its depth
#: (deg of trunk inclination, uniform; the 15, 30 and 45 deg of the nod, the greeting and the
#: deep bow of Japanese etiquette, as in the real ``bow`` recordings).
BOW_CHANCE, BOW_DURATION, BOW_DEPTH = 0.5, (1.5, 4.5), (10.0, 50.0)
#: Share of a bow's inclination taken by the pelvis (flexing the hips); the rest is spinal
#: flexion. Forward bending starts in the lumbar spine and the hips take over as it deepens,
#: about half and half over the whole movement (Esola et al., Spine 21:71, 1996).
BOW_PELVIS = 0.55
#: How far (m, times the sine of the inclination) the pelvis moves back in a bow: the upper
#: body, about 60 % of the mass with its centre about 0.35 m above the hips (de Leva 1996),
#: leans forward, and the hips move back to keep the centre of mass over the feet, which
#: plantar-flexes the ankles.
BOW_HIP_SHIFT = 0.2
#: Anterior pelvic tilt added in walking at the task's speed level (deg): the pelvis tilts
#: forward with speed (Murray et al. 1964; Kadaba et al. 1990).
WALKING_TILT = 1.5
#: Share of the pelvis's tilt and list undone at the lumbosacral joint: the thorax moves far
#: less than the pelvis in gait (Thorstensson et al. 1984; Stokes et al. 1989).
PELVIS_COMPENSATION = 0.7
#: The clapping posture (rad) in which :func:`pinkp.synth.generate.clap_azimuth` solves where the
#: palms meet: arms forward at shoulder height, elbows slightly bent, just off the URDF's
#: adduction limit, the shoulder girdles neutral.
CLAP_POSTURE = {
    "elevation": 80 * DEG,
    "elbow": 25 * DEG,
    "abduction": 1 * DEG,
    "pronation": 0.0,
    "carrying": 0.0,
    "girdle_elevation": 0.0,
    "girdle_protraction": 0.0,
    "girdle_tilt": 0.0,
}
#: Slow random components (count) of the stride variability, gaze and postural sway.
SLOW_TERMS = 3
#: How differently people hold their arms while walking or standing (deg): per posture angle
#: of the hanging arm (``azimuth`` is the humeral rotation, ``Shoulder_roty``; the ``girdle_*``
#: angles are the shoulder girdle's ``C7Shoulder`` elevation, protraction and tilt), the range
#: of a sequence's offset and of each of its slow drift's :data:`SLOW_TERMS` amplitudes
#: (0.01–0.05 Hz). Retargeted real walking and standing (Bandai Namco dataset 1, GAMES-105:
#: ``benchmarks/real_motion.py``) hold the arms flexed or extended by −10–15 deg, 20–35 deg
#: abducted, the humerus rotated by ±30–40 deg, the elbows bent 25–50 deg, the forearms ±40 deg
#: about neutral and the girdle elevated by up to 15 deg, protracted ±13 deg and tilted by
#: −6–15 deg (5th–95th percentiles of the sequences' means), well outside a single textbook
#: posture (Murray et al. 1967: 4–10 deg abduction, 15 deg elbow flexion). With the swing
#: added the angles stay inside their URDF limits but for the elbow's flexion, which can reach
#: about 1 deg past its 0 in the rare worst case of swing, offset and drift together; the
#: generator clips every joint to its limits (:func:`pinkp.synth.generate`).
ARM_POSTURE = {
    "elevation": ((-10.0, 15.0), (1.0, 3.0)),
    "abduction": ((5.0, 35.0), (0.5, 1.5)),
    "azimuth": ((-30.0, 40.0), (1.0, 4.0)),
    "elbow": ((3.0, 45.0), (0.5, 2.0)),
    "pronation": ((-45.0, 15.0), (1.0, 4.0)),
    "girdle_elevation": ((-5.0, 12.0), (0.5, 2.0)),
    "girdle_protraction": ((-12.0, 12.0), (0.5, 2.0)),
    "girdle_tilt": ((-6.0, 12.0), (0.5, 2.0)),
}
#: How differently people hold the trunk (deg), offset and drift ranges as for
#: :data:`ARM_POSTURE`: the thorax's twist against the pelvis, its lateral bending and its
#: forward flexion, shared out over the spine by :data:`SPINE` (the head keeps looking where
#: the person goes). Retargeted real recordings twist the spine by up to ±20 deg at T9T8
#: alone, flex it by up to 25 deg in all and bend it by ±5 deg (sequence means, 5th–95th
#: percentiles); a single upright posture leaves the forearm IMUs' orientation relative to the
#: pelvis to the arm joints alone, which a real trunk contradicts.
TRUNK_POSTURE = {
    "twist": ((-30.0, 30.0), (1.0, 3.0)),
    "bending": ((-6.0, 6.0), (0.5, 1.5)),
    "flexion": ((-3.0, 15.0), (1.0, 3.0)),
}
#: How differently people hold their legs (deg), offset and drift ranges as for
#: :data:`ARM_POSTURE`: the hip's and the knee's axial rotation (mirrored between the legs);
#: the ankle takes :data:`FOOT_PROGRESSION_KEPT` of the turn back so the feet keep
#: most of their progression angle. Retargeted real walking holds the hip rotated by −22–15 deg
#: and the knee by −16–9 deg (sequence means, 5th–95th percentiles).
LEG_POSTURE = {
    "hip_rotation": ((-18.0, 18.0), (0.5, 2.0)),
    "knee_rotation": ((-6.0, 6.0), (0.3, 1.0)),
}
#: Share of a leg's posture turn (:data:`LEG_POSTURE`) that the ankle undoes.
FOOT_PROGRESSION_KEPT = 0.75
#: How people stand (deg), offset and drift ranges as for :data:`ARM_POSTURE`, blended in as
#: the gait stops (:meth:`MotionModel.standing`): ``width``, both hips abducted (the feet
#: apart; negative: together), ``shift``, the pelvis over one foot (the left hip abducted and
#: the right adducted: the weight on the right leg; people standing for a while shift their
#: weight from foot to foot: Duarte & Zatsiorsky, Motor Control 3:12, 1999), ``knee``, knees
#: bent beyond the style's :attr:`GaitStyle.knee_flexion` (negative: straighter, down to the
#: legs' :data:`pinkp.synth.legs.KNEE_MIN`), and ``list``, the pelvis's (positive: the left
#: side up), which the legs' IK turns into one knee bent more than the other. Retargeted real
#: standing (Bandai Namco dataset 1, the training styles' ``bye``, ``byebye``, ``guide``,
#: ``call`` and ``respond``, 5th–95th percentiles of the clips' means) stands at widths of
#: −6–15 deg, shifts of −4–18 deg, knees bent by 3–32 deg and 0.4–10 deg apart, and a list of
#: −6–2 deg; GAMES-105's ``idle`` on straight knees (0.3 deg). A person standing with the
#: hips within ±0.5 deg of neutral and the knees at 3–10 deg only teaches the network to
#: predict real standing legs drifting towards that posture.
STANCE_POSTURE = {
    "width": ((-6.0, 12.0), (0.5, 2.0)),
    "shift": ((-10.0, 10.0), (1.0, 4.0)),
    "knee": ((-6.0, 24.0), (1.0, 3.0)),
    "list": ((-5.0, 5.0), (0.5, 1.5)),
}


@dataclass(frozen=True)
class GaitStyle:
    """A subject's way of moving and standing (angles in degrees, lengths in metres)."""

    cadence: float = 0.97
    """Strides per second at normal walking (about 116 steps/min; adults' free cadence is
    105–125 steps/min: Murray et al. 1964, Perry & Burnfield 2010)."""
    step_scale: float = 1.0
    """Scales the sagittal hip and knee amplitudes (step length)."""
    arm_swing: float = 1.0
    asymmetry: float = 0.0
    """Relative amplitude difference, left minus right."""
    pelvis_rotation: float = 5.0
    """Transverse pelvic rotation amplitude, ±4–8 deg (Kadaba et al. 1990; Murray 1964)."""
    obliquity: float = 4.5
    """Pelvic list amplitude, ±4–5 deg (Kadaba et al. 1990; Perry & Burnfield 2010)."""
    tilt: float = 2.0
    """Sagittal pelvic tilt amplitude, ±1.5–3 deg twice a stride (Kadaba et al. 1990)."""
    hip_abduction: float = 6.0
    """Hip ab/adduction amplitude, ±5–8 deg (Kadaba et al. 1990)."""
    toe_out: float = 7.0
    """Foot progression angle, 3–11 deg out (Murray et al. 1964: 6.7 ± 5 deg)."""
    carrying: float = 7.0
    """Elbow carrying (valgus) angle kept by the model's ±10 deg elbow rotx (anatomy: 10–15)."""
    pronation: float = 20.0
    """Forearm pronation of the hanging arm, palms towards the thighs."""
    arm_abduction: float = 7.0
    """Shoulder abduction of the hanging arm, clear of the hips (Murray et al. 1967)."""
    trunk_lean: float = 3.0
    """Forward trunk flexion of the upright posture, 0–6 deg."""
    knee_flexion: float = 4.0
    """Standing knee flexion, 2–6 deg, taken up equally by hip flexion and ankle
    dorsiflexion so the feet stay flat (quiet stance is not locked straight: Perry & Burnfield
    2010)."""
    head_pitch: float = 0.0
    """Head posture, flexion positive, ±5 deg."""

    @staticmethod
    def random(rng: np.random.Generator) -> GaitStyle:
        u = rng.uniform
        return GaitStyle(
            cadence=float(u(0.9, 1.05)),
            step_scale=float(u(0.9, 1.1)),
            arm_swing=float(u(0.6, 1.4)),
            asymmetry=float(u(-0.06, 0.06)),
            pelvis_rotation=float(u(4.0, 8.0)),
            obliquity=float(u(3.5, 5.5)),
            tilt=float(u(1.5, 3.0)),
            hip_abduction=float(u(5.0, 8.0)),
            toe_out=float(u(3.0, 11.0)),
            carrying=float(u(4.0, 9.5)),
            pronation=float(u(10.0, 35.0)),
            arm_abduction=float(u(4.0, 10.0)),
            trunk_lean=float(u(0.0, 6.0)),
            knee_flexion=float(u(2.0, 6.0)),
            head_pitch=float(u(-5.0, 5.0)),
        )


@dataclass(frozen=True)
class TaskProfile:
    speed: float  # envelope level while moving (scales amplitudes)
    cadence: float  # multiplies the subject's cadence
    direction: str  # forward | backward | side
    arms: str | None = None  # lifting | waving | clapping
    runs: bool = False  # speed changes may break into a run (:data:`RUN_CHANCE`)


PROFILES = {
    "forward_walking_normal": TaskProfile(1.0, 1.0, "forward"),
    "forward_walking_fast": TaskProfile(1.1, 1.15, "forward", runs=True),
    "backward_walking": TaskProfile(0.8, 0.85, "backward"),
    "side_stepping": TaskProfile(1.0, 0.75, "side"),
    "forward_walking_lifting_arms": TaskProfile(1.0, 1.0, "forward", "lifting"),
    "forward_walking_waving_arms": TaskProfile(1.0, 1.0, "forward", "waving"),
    "forward_walking_clapping_hands": TaskProfile(1.0, 1.0, "forward", "clapping"),
}


@dataclass(frozen=True)
class SlowNoise:
    """A smooth random signal: a few sinusoids of random low frequency and phase."""

    amplitudes: tuple[float, ...]
    frequencies: tuple[float, ...]
    phases: tuple[float, ...]

    @staticmethod
    def random(rng: np.random.Generator, amplitude: tuple[float, float], band: tuple[float, float]):
        """Each term's amplitude uniform in ``amplitude``, frequency (Hz) in ``band``."""
        return SlowNoise(
            tuple(rng.uniform(*amplitude, SLOW_TERMS)),
            tuple(rng.uniform(*band, SLOW_TERMS)),
            tuple(rng.uniform(0, TAU, SLOW_TERMS)),
        )

    def scaled(self, factor: float) -> SlowNoise:
        """The same signal times ``factor``."""
        return SlowNoise(tuple(a * factor for a in self.amplitudes), self.frequencies, self.phases)

    def __call__(self, t: torch.Tensor) -> torch.Tensor:
        out = torch.zeros_like(t)
        for a, f, p in zip(self.amplitudes, self.frequencies, self.phases, strict=True):
            out = out + a * torch.sin(TAU * f * t + p)
        return out


@dataclass(frozen=True)
class Schedule:
    """The random timeline of one sequence."""

    duration: float
    ramp_starts: tuple[float, ...]
    ramp_durations: tuple[float, ...]
    ramp_steps: tuple[float, ...]
    side_sign: tuple[float, ...]  # per ramp, for side stepping: +1 left, -1 right
    run_steps: tuple[float, ...]  # per ramp: +1 breaks into a run, -1 back to a walk, else 0
    heading: SlowNoise
    heading0: float
    arm_bouts: tuple[tuple[float, ...], ...]
    """The arm task's bouts, ``(start, duration, left reach, right reach, wave posture, wave
    rate, wave size, shoulder size, twist sign, low share, abduction spread, elbow spread)``
    (s, s, -, -, 0 for :data:`WAVE_HIGH` to 1 for :data:`WAVE_SIDEWAYS`, Hz, -:
    :data:`WAVE_SIZE`, -: :data:`WAVE_SIZE`, ±1, 0–1 of :data:`WAVE_LOW`, rad, rad:
    :data:`WAVE_SPREAD`):
    one-handed or both, held for :data:`ARM_BOUT_DURATION` with :data:`ARM_BOUT_GAP` between
    bouts."""
    bows: tuple[tuple[float, float, float], ...]
    """Bows while standing, ``(start, duration, depth)`` (s, s, rad): :data:`BOW_CHANCE`."""
    stride_drift: SlowNoise
    """Phase wander (cycles): stride-time variability of a few per cent."""
    amplitude_drift: SlowNoise
    """Relative stride amplitude variability."""
    gaze: tuple[SlowNoise, SlowNoise]
    """Head yaw and pitch (rad): looking around."""
    sway: tuple[SlowNoise, SlowNoise]
    """Standing postural sway of the pelvis (m), forward and lateral."""
    posture: tuple[SlowNoise, SlowNoise]
    """Slow changes of pelvic tilt and list (rad): leaning, shifting the weight."""
    arm_posture: tuple[tuple[tuple[float, SlowNoise], ...], ...]
    """Per arm (left, right), for each of :data:`ARM_POSTURE`: this sequence's offset of the
    hanging arm's posture and its slow drift (rad)."""
    trunk_posture: tuple[tuple[float, SlowNoise], ...]
    """For each of :data:`TRUNK_POSTURE`: this sequence's offset and slow drift (rad)."""
    leg_posture: tuple[tuple[tuple[float, SlowNoise], ...], ...]
    """Per leg (left, right), for each of :data:`LEG_POSTURE`: offset and drift (rad)."""
    stance: tuple[tuple[float, SlowNoise], ...]
    """For each of :data:`STANCE_POSTURE`: this sequence's offset and slow drift (rad)."""

    @staticmethod
    def random(
        rng: np.random.Generator, duration: float, speed: float, runs: bool = False
    ) -> Schedule:
        """Stand, start, walk with speed changes, stop, repeat: each level change a C2 ramp.
        With ``runs``, a speed change breaks into a run or back to a walk
        (:data:`RUN_CHANCE`, :data:`RUN_LEVEL`)."""
        starts, durations, steps, signs, bows, run_steps = [], [], [], [], [], []
        t, level, sign, running = float(rng.uniform(1.0, 3.0)), 0.0, 1.0, False
        while t < duration:
            if level == 0.0:  # start walking
                target = speed * float(rng.uniform(0.85, 1.1))
                sign = float(rng.choice([-1.0, 1.0]))
            elif rng.random() < 0.35:  # stop
                target = 0.0
            elif runs and rng.random() < RUN_CHANCE:  # break into a run, or run at a new pace
                target = speed * float(rng.uniform(*RUN_LEVEL))
            else:  # change speed (from a run: back to a walk)
                target = speed * float(rng.uniform(0.75, 1.15))
            run = target > 1.15 * speed
            run_steps.append(float(run) - float(running))
            running = run
            ramp = float(rng.uniform(0.8, 2.0))
            starts.append(t)
            durations.append(ramp)
            steps.append(target - level)
            signs.append(sign)
            level = target
            hold = _log_uniform(rng, STANDING_HOLD) if level == 0.0 else rng.uniform(5.0, 15.0)
            if level == 0.0 and hold > BOW_DURATION[0] + 1.0 and rng.random() < BOW_CHANCE:
                length = float(rng.uniform(BOW_DURATION[0], min(BOW_DURATION[1], hold - 1.0)))
                start = t + ramp + float(rng.uniform(0.5, hold - length - 0.5))
                bows.append((start, length, float(rng.uniform(*BOW_DEPTH)) * DEG))
            t += ramp + float(hold)
        bouts, t = [], -float(rng.uniform(0.0, ARM_BOUT_DURATION[1]))
        # The wave sizes, the shoulder's share, the low waves and spreads and the stance come
        # from a stream of their own, so adding a draw there leaves every other draw of a
        # schedule as it is.
        sizes = rng.spawn(1)[0]
        while t < duration:
            length = _log_uniform(rng, ARM_BOUT_DURATION)
            reach = ARM_BOUTS[int(rng.integers(len(ARM_BOUTS)))]
            wave = (
                float(rng.uniform()),
                _log_uniform(rng, WAVE_RATE),
                _log_uniform(sizes, WAVE_SIZE),
                _log_uniform(sizes, WAVE_SIZE),
                float(sizes.choice([-1.0, 1.0])),
                float(sizes.beta(0.5, 0.5)),
                *(
                    float(sizes.uniform(-WAVE_SPREAD[key], WAVE_SPREAD[key])) * DEG
                    for key in ("abduction", "elbow")
                ),
            )
            bouts.append((t, length, *reach, *wave))
            t += length + _log_uniform(rng, ARM_BOUT_GAP)
        curviness = _log_uniform(sizes, CURVINESS)
        stance = _posture_offsets(sizes, STANCE_POSTURE)
        return Schedule(
            duration=duration,
            ramp_starts=tuple(starts),
            ramp_durations=tuple(durations),
            ramp_steps=tuple(steps),
            side_sign=tuple(signs),
            run_steps=tuple(run_steps),
            heading=SlowNoise.random(rng, (0.4, 1.4), (1 / 40, 1 / 12)).scaled(curviness),
            heading0=float(rng.uniform(-math.pi, math.pi)),
            arm_bouts=tuple(bouts),
            bows=tuple(bows),
            # Hausdorff et al. 1995: stride-time CV ≈ 2 %; a phase wander of a few hundredths
            # of a cycle at 0.03–0.15 Hz changes the cadence by about that.
            stride_drift=SlowNoise.random(rng, (0.03, 0.06), (0.03, 0.15)),
            amplitude_drift=SlowNoise.random(rng, (0.005, 0.015), (0.03, 0.2)),
            gaze=(
                SlowNoise.random(rng, (3 * DEG, 8 * DEG), (0.03, 0.2)),
                SlowNoise.random(rng, (1 * DEG, 3 * DEG), (0.03, 0.2)),
            ),
            # Prieto et al. 1996 / Winter 1995: quiet-standing sway of a few mm RMS, mostly below
            # 0.5 Hz.
            sway=(
                SlowNoise.random(rng, (0.15 * CM, 0.3 * CM), (0.05, 0.3)),
                SlowNoise.random(rng, (0.1 * CM, 0.2 * CM), (0.05, 0.3)),
            ),
            # Slow posture changes of a few degrees (Kadaba et al. 1990: the mean pelvic
            # tilt differs by ±4 deg between people and trials).
            posture=(
                SlowNoise.random(rng, (1.5 * DEG, 2.5 * DEG), (0.02, 0.1)),
                SlowNoise.random(rng, (0.5 * DEG, 1.0 * DEG), (0.02, 0.1)),
            ),
            arm_posture=tuple(_posture_offsets(rng, ARM_POSTURE) for _ in ("Left", "Right")),
            trunk_posture=_posture_offsets(rng, TRUNK_POSTURE),
            leg_posture=tuple(_posture_offsets(rng, LEG_POSTURE) for _ in ("Left", "Right")),
            stance=stance,
        )


def _activity(t: torch.Tensor, start, length, ease: float) -> torch.Tensor:
    """``(T, bouts)``: 1 inside each bout ``[start, start + length]`` (tensors of the
    bouts), easing in and out (C2) over ``min(length / 3, ease)``, 0 outside."""
    u = t[..., None] - start
    ramp = torch.clamp(length / 3, max=ease)
    return smoothstep(u / ramp) * (1 - smoothstep((u - length + ramp) / ramp))


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(math.exp(rng.uniform(math.log(bounds[0]), math.log(bounds[1]))))


def _posture_offsets(rng: np.random.Generator, table: dict) -> tuple[tuple[float, SlowNoise], ...]:
    """Per entry of a posture ``table`` (:data:`ARM_POSTURE`, ...): a sequence's offset and
    its slow drift (0.01–0.05 Hz), in radians."""
    return tuple(
        (
            float(rng.uniform(*offset)) * DEG,
            SlowNoise.random(rng, (drift[0] * DEG, drift[1] * DEG), (0.01, 0.05)),
        )
        for offset, drift in table.values()
    )


def _posture_at(t: torch.Tensor, table: dict, posture) -> dict[str, torch.Tensor]:
    """The posture angles (rad) of ``table``'s entries at times ``t``: offset plus drift."""
    return {key: bias + drift(t) for key, (bias, drift) in zip(table, posture, strict=True)}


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


def _wave(p: torch.Tensor, amplitude, peak: float, harmonic: int = 1) -> torch.Tensor:
    """``amplitude · cos(2π h (p - peak))``: a gait-cycle oscillation peaking at ``peak``."""
    return amplitude * torch.cos(TAU * harmonic * (p - peak))


def _legs(style: GaitStyle) -> tuple[tuple[str, float, float], ...]:
    """``(side, phase offset, amplitude gain)`` of the left and right leg: the right half a
    cycle behind, the amplitudes split by the subject's asymmetry."""
    return (("Left", 0.0, 1 + style.asymmetry / 2), ("Right", 0.5, 1 - style.asymmetry / 2))


def _mirror(side: str) -> float:
    return 1.0 if side == "Left" else -1.0


class MotionModel:
    """Joint angles, pelvis orientation and postural sway of one subject performing one task.

    Call :meth:`trajectories` with times ``(T,)``; it returns
    ``(s, R_B, weights, sway, contact, running)``: joint positions in ``joint_names`` order,
    the pelvis rotation, the stance weights of the left and right foot ``(T, 2)``, which sum to
    one, the postural sway of the pelvis ``(T, 2)`` that :func:`pinkp.synth.legs.pelvis_path`
    adds to its centre-of-mass path, how much each foot is on the ground ``(T, 2)`` (walking:
    its stance weight; running: 0 in flight) and how much the gait is a run ``(T,)``. All are
    smooth torch functions of time.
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

    def running(self, t: torch.Tensor) -> torch.Tensor:
        """How much the gait is a run, 0 (walking) to 1: C2 over the speed ramps of the
        schedule that break into a run or back to a walk."""
        sch = self.schedule
        run, _ = ramps(t, sch.ramp_starts, sch.ramp_durations, sch.run_steps)
        return run.clamp(0.0, 1.0)

    def gait(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(phase, amplitude, ∫e)``. At the task's speed level the gait runs at the subject's
        cadence, wandering by a few per cent; amplitudes scale with the level (a faster task
        also takes longer steps) and vary slowly from stride to stride."""
        e, e_integral = self.envelope(t)
        sch, level = self.schedule, self.profile.speed
        cadence = self.style.cadence * self.profile.cadence
        sign = -1.0 if self.profile.direction == "backward" else 1.0
        phase = sign * (cadence * e_integral + e * sch.stride_drift(t)) / level
        amp = e * (1 + sch.amplitude_drift(t))
        return phase, amp, e_integral

    def standing(self, amp: torch.Tensor) -> torch.Tensor:
        """How much the person stands, 1 (still) to 0 (walking at :data:`STANDING_LEVEL` of
        the task's speed or faster), from the gait amplitude ``amp`` (:meth:`gait`)."""
        return 1 - smoothstep(amp / (STANDING_LEVEL * self.profile.speed))

    def trajectories(self, t: torch.Tensor):
        phase, amp, e_integral = self.gait(t)
        run = self.running(t)
        standing = self.standing(amp)
        stance = {
            key: standing * angle
            for key, angle in _posture_at(t, STANCE_POSTURE, self.schedule.stance).items()
        }
        pelvis = self.pelvis_angles(t, phase, amp, run, stance)
        bow = self.bow(t)
        joints: dict[str, torch.Tensor] = {}
        if self.profile.direction == "side":
            self._side_step(joints, phase, amp, _side_envelope(t, self.schedule))
        else:
            self._walk(joints, phase, amp)
            self._run(joints, phase, amp, run)
        self._stance(joints, stance)
        self._feet(joints, t, phase, amp, pelvis)
        self._posture(joints, bow, stance)
        self._arms(joints, t, phase, amp, run)
        self._trunk(joints, t, phase, amp, pelvis, bow, run)
        s = torch.zeros(*t.shape, self.n, dtype=t.dtype)
        columns = [s[..., i] for i in range(self.n)]
        for name, value in joints.items():
            if name in self.index:
                columns[self.index[name]] = value + torch.zeros_like(t)
        s = torch.stack(columns, -1)
        # A person standing still stands on both feet: the weights even out as the gait stops.
        walking = 1 - standing[..., None]
        side = self.profile.direction == "side"
        stepping = _stance_weights(phase, STANCE_SIDE if side else STANCE_WALKING)
        running = run[..., None]
        stepping = stepping + running * (_stance_weights(phase, STANCE_RUNNING) - stepping)
        weights = walking * stepping + (1 - walking) * 0.5
        contact = weights + running * (_running_contact(phase) - weights)
        heading = self.heading(t, e_integral)
        return (
            s,
            self._pelvis(heading, pelvis, bow),
            weights,
            self._sway(t, heading, bow),
            contact,
            run,
        )

    # -- legs -------------------------------------------------------------------------------

    def _walk(self, joints: dict, phase: torch.Tensor, amp: torch.Tensor) -> None:
        style = self.style
        for side, offset, gain in _legs(style):
            p = phase + offset
            a = amp * gain * style.step_scale
            mirror = _mirror(side)
            hip_flexion = 10 + HIP_AMPLITUDE * torch.cos(TAU * (p - HIP_PEAK))
            knee_flexion = 4 + sum(size * bump(p, peak, sharp) for peak, sharp, size in KNEES)
            dorsiflexion = -5 * bump(p, 0.05, 10) + 10 * bump(p, 0.42, 6) - 20 * bump(p, 0.63, 12)
            # Kadaba et al. 1990: adduction peaks in loading response, abduction in swing;
            # internal rotation in early stance.
            abduction = -_wave(p, style.hip_abduction, 0.2)
            joints[f"j{side}Hip_roty"] = -a * hip_flexion * DEG
            joints[f"j{side}Knee_roty"] = (amp * 4 + a * (knee_flexion - 4)) * DEG
            joints[f"j{side}Ankle_roty"] = -amp * dorsiflexion * DEG
            joints[f"j{side}Hip_rotx"] = mirror * amp * abduction * DEG

    def _run(self, joints: dict, phase: torch.Tensor, amp: torch.Tensor, run) -> None:
        """Blends the sagittal leg angles towards the running gait by ``run``
        (:meth:`running`): :data:`RUN_HIP_AMPLITUDE`, :data:`RUN_KNEES`,
        :data:`RUN_ANKLES`. The swing grows with the speed of the run."""
        if not self.profile.runs:
            return
        style = self.style
        stride = amp / (self.profile.speed * RUN_LEVEL[0]) * style.step_scale
        (stance_peak, stance_sharp, stance_size), *swing = RUN_KNEES
        for side, offset, gain in _legs(style):
            p = phase + offset
            a = stride * gain
            hip = RUN_HIP_MEAN + a * RUN_HIP_AMPLITUDE * torch.cos(TAU * (p - RUN_HIP_PEAK))
            knee = 15 + stance_size * bump(p, stance_peak, stance_sharp)
            knee = knee + a * sum(size * bump(p, peak, sharp) for peak, sharp, size in swing)
            dorsiflexion = 5 + sum(size * bump(p, peak, sharp) for peak, sharp, size in RUN_ANKLES)
            angles = {"Hip_roty": -hip, "Knee_roty": knee, "Ankle_roty": -dorsiflexion}
            for joint, angle in angles.items():
                key = f"j{side}{joint}"
                joints[key] = joints[key] + run * (angle * DEG - joints[key])

    def _side_step(self, joints: dict, phase: torch.Tensor, amp: torch.Tensor, direction) -> None:
        """Lateral steps: the leading leg abducts in its swing, the trailing one closes in."""
        for side, offset in (("Left", 0.0), ("Right", 0.5)):
            p = phase + offset
            mirror = _mirror(side)
            # Lateral foot displacement relative to the pelvis, the same world direction for
            # both legs: out in swing (0.6 -> 1.0), back in during stance.
            lateral = 0.5 - 0.5 * torch.cos(TAU * (p - 0.8) / 2) ** 2
            leading = 0.5 + 0.5 * direction * mirror  # 1 for the leg stepping out
            width = 9 + 3 * leading
            joints[f"j{side}Hip_rotx"] = direction * amp * (width * lateral - 6) * DEG
            lift = bump(p, 0.8, SIDE_LIFT_SHARPNESS)
            joints[f"j{side}Hip_roty"] = -amp * (8 + 18 * lift) * DEG
            joints[f"j{side}Knee_roty"] = amp * (8 + 35 * lift) * DEG
            joints[f"j{side}Ankle_roty"] = -amp * (4 + 8 * lift) * DEG

    def _feet(self, joints: dict, t, phase: torch.Tensor, amp: torch.Tensor, pelvis) -> None:
        """The small rotations below the hip, in every task: tibial rotation (internal in
        stance, :data:`KNEE_ROTATION`) and knee varus/valgus (±2 deg in swing) (Lafortune et
        al. 1992); subtalar eversion in loading and inversion at push-off (±4 deg) and the
        foot's toe-out with ±2 deg of abduction oscillation (Perry & Burnfield 2010); toe
        extension at push-off (Perry & Burnfield 2010, metatarsophalangeal joint). The hip and ankle
        rotations (:data:`ANKLE_ROTATION_SHARE`) and the ankle's inversion take up the pelvis's
        rotation and list and the leg's frontal tilt, so a foot on the ground keeps its heading
        and stays flat, about the sequence's leg posture (:data:`LEG_POSTURE`)."""
        toe_out = self.style.toe_out
        rotation, obliquity, _ = pelvis
        for (side, offset), posture in zip(
            (("Left", 0.0), ("Right", 0.5)), self.schedule.leg_posture, strict=True
        ):
            p = phase + offset
            mirror = _mirror(side)
            held = _posture_at(t, LEG_POSTURE, posture)
            knee_rotation = mirror * amp * _wave(p, KNEE_ROTATION, 0.3) * DEG
            foot_abduction = mirror * amp * _wave(p, 2.0, 0.6) * DEG
            knee_varus = mirror * amp * 2 * bump(p, 0.72, 4) * DEG
            turn = mirror * (held["hip_rotation"] + held["knee_rotation"])
            joints[f"j{side}Knee_rotz"] = knee_rotation + mirror * held["knee_rotation"]
            joints[f"j{side}Knee_rotx"] = knee_varus
            joints[f"j{side}Hip_rotz"] = mirror * held["hip_rotation"] - (
                (1 - ANKLE_ROTATION_SHARE) * rotation + knee_rotation + foot_abduction
            )
            joints[f"j{side}Ankle_rotz"] = (
                mirror * toe_out * DEG
                + foot_abduction
                - FOOT_PROGRESSION_KEPT * turn
                - ANKLE_ROTATION_SHARE * rotation
            )
            tilt = obliquity + joints[f"j{side}Hip_rotx"] + knee_varus
            joints[f"j{side}Ankle_rotx"] = mirror * amp * _wave(p, 4.0, 0.6) * DEG - tilt
            joints[f"j{side}BallFoot_roty"] = -amp * 8 * bump(p, 0.6, 6) * DEG
            joints[f"j{side}BallFoot_rotx"] = mirror * amp * 2 * bump(p, 0.55, 6) * DEG
            joints[f"j{side}BallFoot_rotz"] = mirror * amp * 1.5 * bump(p, 0.6, 6) * DEG

    def _stance(self, joints: dict, stance: dict) -> None:
        """Adds the standing width and weight shift of :data:`STANCE_POSTURE` (``stance``:
        its angles, blended by how much the person stands) to the hips' ab/adduction; the
        ankles (:meth:`_feet`) keep the feet flat."""
        for side in ("Left", "Right"):
            key = f"j{side}Hip_rotx"
            joints[key] = joints[key] + _mirror(side) * stance["width"] + stance["shift"]

    def _posture(self, joints: dict, bow: torch.Tensor, stance: dict) -> None:
        """Adds the standing knee flexion (the style's and the stance's,
        :data:`STANCE_POSTURE`), with half of it at the hip and half at the ankle, and the
        hip flexion of a bow's pelvis tilt (the legs stay upright; their IK,
        :mod:`pinkp.synth.legs`, then follows the hips back)."""
        knee = self.style.knee_flexion * DEG + stance["knee"]
        for side in ("Left", "Right"):
            joints[f"j{side}Knee_roty"] = joints[f"j{side}Knee_roty"] + knee
            joints[f"j{side}Hip_roty"] = joints[f"j{side}Hip_roty"] - knee / 2 - BOW_PELVIS * bow
            joints[f"j{side}Ankle_roty"] = joints[f"j{side}Ankle_roty"] - knee / 2

    # -- arms -------------------------------------------------------------------------------

    def _set_arm(self, joints: dict, side: str, pose: dict) -> None:
        """Writes an arm ``pose`` (elevation, azimuth, abduction, elbow, pronation, wrist,
        girdle) in radians; left and right are mirror images."""
        mirror = -_mirror(side)  # +1 right
        joints[f"j{side}Shoulder_rotx"] = mirror * (90 * DEG - pose["abduction"])
        joints[f"j{side}Shoulder_roty"] = pose["azimuth"]
        joints[f"j{side}Shoulder_rotz"] = mirror * pose["elevation"]
        joints[f"j{side}Elbow_rotz"] = mirror * pose["elbow"]
        joints[f"j{side}Elbow_roty"] = mirror * pose["pronation"]
        joints[f"j{side}Elbow_rotx"] = mirror * pose["carrying"]
        flexion, deviation, twist = pose["wrist"]
        joints[f"j{side}Wrist_rotx"] = flexion
        joints[f"j{side}Wrist_roty"] = mirror * twist
        joints[f"j{side}Wrist_rotz"] = mirror * deviation
        joints[f"j{side}C7Shoulder_rotx"] = -mirror * pose["girdle_elevation"]
        joints[f"j{side}C7Shoulder_roty"] = pose["girdle_protraction"]
        joints[f"j{side}C7Shoulder_rotz"] = mirror * pose["girdle_tilt"]

    def _swing(self, p: torch.Tensor, amp: torch.Tensor, run: torch.Tensor) -> dict:
        """Walking arm swing (Murray et al. 1967, 1970): shoulder flexion ±15 deg, elbow 15 ±8
        deg, the arm abducting as it swings forward (:data:`SWING_ABDUCTION`) and rotating a
        little (±3 deg), the forearm (:data:`SWING_PRONATION`) and wrist (±4 deg) following
        passively, the shoulder girdle bobbing (±1.5 deg) twice a stride. Side stepping swings
        the arms sideways instead (abduction about ±4 deg). The abduction oscillates about the
        subject's offset and never crosses zero (the URDF's limit). A run (``run``,
        :meth:`running`) swings the arm by :data:`RUN_ARM_SWING` with the elbow held at about
        :data:`RUN_ELBOW`."""
        style = self.style
        a = amp * style.arm_swing
        side = self.profile.direction == "side"
        sagittal = 0.3 if side else 1.0
        swing = torch.cos(TAU * p)
        running_elevation = RUN_ARM_SWING * a / (self.profile.speed * RUN_LEVEL[0]) * swing
        running_elbow = RUN_ELBOW + 10 * swing
        return {
            "elevation": ((1 - run) * sagittal * a * 15 * swing + run * running_elevation) * DEG,
            "azimuth": a * _wave(p, 3.0, 0.1) * DEG,
            "abduction": style.arm_abduction
            * DEG
            * (1 + a * (_wave(p, 0.55, 0.25) if side else SWING_ABDUCTION * swing)),
            "elbow": ((1 - run) * (15 + a * 8 * swing) + run * running_elbow) * DEG,
            "pronation": (style.pronation + a * _wave(p, SWING_PRONATION, 0.1)) * DEG,
            "carrying": torch.full_like(p, style.carrying * DEG),
            "wrist": (
                (5 + a * _wave(p, 4.0, 0.15)) * DEG,
                (-3 + a * _wave(p, 2.0, 0.2)) * DEG,
                a * _wave(p, 2.0, 0.1) * DEG,
            ),
            "girdle_elevation": (1.5 + amp * _wave(p, 1.5, 0.3, 2)) * DEG,
            "girdle_protraction": a * _wave(p, 2.0, 0.5) * DEG,
            "girdle_tilt": amp * _wave(p, 1.5, 0.0) * DEG,
        }

    def _bout(self, t: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Activity of the arm task: on during each bout of the schedule, easing in and out
        over :data:`ARM_BOUT_EASE` (C2), and the bout's parameters: each arm's reach
        (:data:`ARM_BOUTS`), the wave's posture, rate and size. They change only between bouts,
        where the activity and its derivatives vanish."""
        bouts = torch.as_tensor(self.schedule.arm_bouts, dtype=t.dtype)
        start = bouts[:, 0].contiguous()
        active = _activity(t, start, bouts[:, 1], ARM_BOUT_EASE)
        index = (torch.searchsorted(start, t.contiguous(), right=True) - 1).clamp(min=0)
        bout = bouts[index]
        return active.sum(-1), {
            "Left": bout[..., 2],
            "Right": bout[..., 3],
            "wave posture": bout[..., 4],
            "wave rate": bout[..., 5],
            "wave size": bout[..., 6],
            "shoulder size": bout[..., 7],
            "twist sign": bout[..., 8],
            "low share": bout[..., 9],
            "abduction spread": bout[..., 10],
            "elbow spread": bout[..., 11],
        }

    def bow(self, t: torch.Tensor) -> torch.Tensor:
        """The trunk's inclination (rad) of the schedule's bows at times ``t``: down, held and
        up again a third of each bow's duration each (C2), 0 between bows."""
        if not self.schedule.bows:
            return torch.zeros_like(t)
        bows = torch.as_tensor(self.schedule.bows, dtype=t.dtype)
        return (_activity(t, bows[:, 0], bows[:, 1], math.inf) * bows[:, 2]).sum(-1)

    def _arm_task(self, pose: dict, side: str, t, active, bout) -> dict:
        """Blends the swing ``pose`` of one arm towards the task posture by ``active``, with
        the bout's parameters ``bout`` (:meth:`_bout`)."""
        arms = self.profile.arms

        def towards(key, target):
            pose[key] = pose[key] + active * (target - pose[key])

        if arms == "lifting":
            # Raised forward to 120–160 deg by the arm's reach, elbow straight; the girdle
            # elevates about a third of the humerus above 90 deg (Inman et al., J Bone Joint
            # Surg 26:1, 1944, scapulohumeral rhythm).
            lift = active * bout[side]
            pose["elevation"] = pose["elevation"] + lift * (160 * DEG - pose["elevation"])
            pose["elbow"] = pose["elbow"] * (1 - lift)
            pose["girdle_elevation"] = pose["girdle_elevation"] + lift * 20 * DEG
        elif arms == "waving":
            other = bout["Right" if side == "Left" else "Left"]
            # The leading arm waves, or both (``towards`` blends by this activity too).
            active = active * (bout[side] >= other).to(t.dtype)
            wave = torch.sin(TAU * bout["wave rate"] * t)
            low = bout["low share"]
            sideways = (1 - low) * bout["wave posture"]
            target = {
                key: ((1 - low - sideways) * high + sideways * WAVE_SIDEWAYS[key]) * DEG
                + low * WAVE_LOW[key] * DEG
                for key, high in WAVE_HIGH.items()
            }
            target["elbow"] = target["elbow"] + bout["elbow spread"]
            rock = WAVE_SHOULDER * DEG * bout["shoulder size"] * wave
            target["elevation"] = target["elevation"] + rock
            target["azimuth"] = target["azimuth"] + WAVE_TWIST * bout["twist sign"] * rock
            for key in ("elevation", "azimuth", "pronation"):  # pronation: palm forward
                towards(key, target[key])
            towards("elbow", target["elbow"] + WAVE_ELBOW * DEG * bout["wave size"] * wave)
            abduction = pose["abduction"] + sideways * (
                WAVE_SIDEWAYS_ABDUCTION * DEG + bout["abduction spread"] - pose["abduction"]
            )
            towards("abduction", abduction + rock)
            flexion, deviation, twist = pose["wrist"]
            pose["wrist"] = (flexion + active * WAVE_WRIST * DEG * wave, deviation, twist)
        elif arms == "clapping":
            # Arms forward at shoulder height (:data:`CLAP_POSTURE`); the azimuth closes to the
            # clap angle at which the hands meet (solved per subject), twice a second.
            clap = 0.5 - 0.5 * torch.cos(TAU * 2.0 * t)
            for key, value in CLAP_POSTURE.items():
                towards(key, torch.full_like(t, value))
            towards("azimuth", -0.3 + clap * (self.clap_azimuth + 0.3))
        return pose

    def _arms(self, joints: dict, t: torch.Tensor, phase, amp, run) -> None:
        active, bout = self._bout(t)
        for (side, offset), posture in zip(
            (("Left", 0.45), ("Right", 0.95)), self.schedule.arm_posture, strict=True
        ):
            pose = self._swing(phase + offset, amp, run)
            for key, angle in _posture_at(t, ARM_POSTURE, posture).items():
                pose[key] = pose[key] + angle
            if self.profile.arms:
                pose = self._arm_task(pose, side, t, active, bout)
            self._set_arm(joints, side, pose)

    # -- trunk and head ---------------------------------------------------------------------

    def _trunk(self, joints: dict, t, phase, amp, pelvis, bow, run) -> None:
        """Spine and head. The thorax counter-rotates against the pelvis (±7 deg relative:
        Stokes et al. 1989), bends laterally against the pelvic list (±3 deg: Thorstensson
        et al. 1984) and flexes twice a stride (±1.5 deg) about a forward lean that grows
        with speed; the head is held steady in space, pitching ±2 deg twice a stride
        (Pozzo et al. 1990), and looks around slowly. Standing, the trunk sways by about
        0.5 deg (Winter 1995). The lumbosacral joint takes up most of the pelvis's tilt and list
        (:data:`PELVIS_COMPENSATION`), so the trunk stays upright over a rocking pelvis. In a
        bow the spine flexes by the share the pelvis leaves (:data:`BOW_PELVIS`) and the head
        goes down with the trunk. A run leans the trunk forward (:data:`RUN_LEAN`)."""
        style, sch = self.style, self.schedule
        sway_pitch, sway_roll = (s(t) * 1.5 for s in sch.sway)  # m -> ~rad: 0.5 deg per 6 mm
        posture = _posture_at(t, TRUNK_POSTURE, sch.trunk_posture)
        rotation = amp * _wave(phase, 7.0, 0.1) * DEG + posture["twist"]  # against the pelvis
        bending = -amp * _wave(phase, 3.0, 0.35) * DEG + sway_roll + posture["bending"]
        flexion = (style.trunk_lean + amp * (2 + _wave(phase, 1.5, 0.3, 2)) + run * RUN_LEAN) * DEG
        flexion = flexion + sway_pitch + posture["flexion"]
        bending_forward = (1 - BOW_PELVIS) * bow
        for joint, share in SPINE:
            joints[f"{joint}_rotz"] = share * rotation
            joints[f"{joint}_rotx"] = share * bending
            joints[f"{joint}_roty"] = share * (flexion + bending_forward)
        _, obliquity, tilt = pelvis
        joints["jL5S1_rotx"] = joints["jL5S1_rotx"] - PELVIS_COMPENSATION * obliquity
        joints["jL5S1_roty"] = joints["jL5S1_roty"] - PELVIS_COMPENSATION * tilt
        yaw, pitch = sch.gaze[0](t), sch.gaze[1](t)
        head_pitch = style.head_pitch * DEG + pitch - amp * _wave(phase, 2.0, 0.3, 2) * DEG
        # The head undoes the trunk's counter-rotation and bending (held in space).
        for joint, share in (("jT1C7", 0.6), ("jC1Head", 0.4)):
            joints[f"{joint}_rotz"] = share * (yaw - rotation)
            joints[f"{joint}_rotx"] = -share * bending
            joints[f"{joint}_roty"] = share * (head_pitch - flexion)

    # -- pelvis -----------------------------------------------------------------------------

    def heading(self, t: torch.Tensor, e_integral: torch.Tensor) -> torch.Tensor:
        """Keeps turning while walking, driven by ``∫e``: the random sinusoids make curves of
        varying radius. A standing person keeps the heading (turning on the spot would need
        steps, and the feet are planted); a side-stepping one turns little
        (:data:`SIDE_STEP_TURNING`)."""
        del t
        turning = self.schedule.heading
        if self.profile.direction == "side":
            turning = turning.scaled(SIDE_STEP_TURNING)
        return self.schedule.heading0 + turning(e_integral)

    def pelvis_angles(
        self, t, phase, amp, run, stance
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(rotation, obliquity, tilt)`` of the pelvis (rad): the rotation forward with the
        swinging leg, the list (the swing side drops after loading, once a stride) and the
        tilt (twice a stride) of Kadaba et al. 1990, with the anterior tilt that grows with
        walking speed (Murray 1964) and more in a run (``run``, :data:`RUN_TILT`), slow
        posture changes, and standing, the list of the ``stance`` (:data:`STANCE_POSTURE`).
        Side stepping does not rotate the pelvis."""
        style, posture = self.style, self.schedule.posture
        side = self.profile.direction == "side"
        # Negative yaw turns the left hip forward: it leads at the left heel strike (phase 0;
        # imported Bandai walking: pelvis yaw against left hip flexion correlates by +0.6).
        rotation = -amp * _wave(phase, 0.0 if side else style.pelvis_rotation, 0.1) * DEG
        obliquity = amp * _wave(phase, style.obliquity, 0.15) * DEG + posture[1](t)
        obliquity = obliquity + stance["list"]
        tilt = amp * (WALKING_TILT + _wave(phase, style.tilt, 0.05, 2)) * DEG + posture[0](t)
        tilt = tilt + run * RUN_TILT * DEG
        return rotation, obliquity, tilt

    def _pelvis(self, heading, angles, bow) -> torch.Tensor:
        rotation, obliquity, tilt = angles
        return rot_z(heading + rotation) @ rot_y(tilt + BOW_PELVIS * bow) @ rot_x(obliquity)

    def _sway(self, t, heading, bow) -> torch.Tensor:
        """Quiet-standing sway of the pelvis ``(T, 2)`` in the world, forward and lateral
        (Prieto et al. 1996); it goes on while walking, where it is lost in the gait. A bow
        moves the hips back (:data:`BOW_HIP_SHIFT`)."""
        forward, left = (sway(t) for sway in self.schedule.sway)
        forward = forward - BOW_HIP_SHIFT * torch.sin(bow)
        c, s = torch.cos(heading), torch.sin(heading)
        return torch.stack([c * forward - s * left, s * forward + c * left], -1)


def _stance_weights(phase: torch.Tensor, shape: tuple[float, float, int]) -> torch.Tensor:
    """Smooth stance weights ``(T, 2)`` of the left and right foot (left heel strike at phase
    0, the right foot half a cycle later) of the ``(centre, sharpness, power)`` of
    :data:`STANCE_WALKING`, :data:`STANCE_SIDE` or :data:`STANCE_RUNNING`; they sum to one."""
    centre, sharpness, power = shape
    left = bump(phase, centre, sharpness) ** power
    right = bump(phase + 0.5, centre, sharpness) ** power
    return torch.stack([left, right], -1) / (left + right)[..., None]


def _running_contact(phase: torch.Tensor) -> torch.Tensor:
    """``(T, 2)``: 1 while the left and right foot are on the ground in a running stride (from
    landing at phase 0 of its own cycle to :data:`RUN_TOE_OFF`), 0 in the air, with smooth
    edges :data:`RUN_CONTACT_EDGE` wide."""
    half, edge = RUN_TOE_OFF / 2, RUN_CONTACT_EDGE / 2
    low, high = math.cos(TAU * (half + edge)), math.cos(TAU * (half - edge))

    def down(p):
        return smoothstep((torch.cos(TAU * (p - half)) - low) / (high - low))

    return torch.stack([down(phase), down(phase + 0.5)], -1)
