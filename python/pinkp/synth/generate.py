"""The synthetic dataset: ``python -m pinkp.synth [--out DIR] [--subjects N]
[--minutes-per-task X] [--seed S] [--clean] [--workers N]``.

Subjects of varied height, mass and gait perform the seven tasks of the paper; each sequence is
one parquet file (docs/design.md §4) with joint states, base motion, the 17 simulated IMUs and the
poses and twists of the links the losses and checks use. Every subject's URDF is written into
the dataset folder and named in ``manifest.json``. The same seed gives byte-identical files.

With no flags it writes the default dataset (4 training subjects x 7 tasks x 2 min = 56 min,
plus 1 validation and 2 test subjects x 7 tasks x 1 min) into :func:`default_dataset_dir`,
where the trainer looks for it. ``--out`` must be new, empty or a pinkp dataset, which is
replaced once the new one is complete; any other folder, or a file, is refused and left
untouched (:mod:`pinkp.dataset.folders`).

The sequences are synthesised in ``--workers`` processes (default: every usable core), each
from its own random stream, so the files do not depend on the number of workers. The workers
are not forked from the calling process (:func:`worker_pool`); a script that calls
:func:`generate` must do it under ``if __name__ == "__main__":``, as each worker imports the
script again.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import math
import os
import sys
import time
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.interpolate import interp1d
from tqdm import tqdm

from pinkp.body import FPS, TASKS
from pinkp.dataset import schema
from pinkp.dataset.folders import output_folder
from pinkp.dataset.windows import compute_statistics
from pinkp.errors import DatasetError, DatasetNotFoundError, InputError, PinkpError
from pinkp.humanmodel import human_urdf
from pinkp.kinematics import KinematicModel
from pinkp.synth.imu import ImuNoise
from pinkp.synth.legs import (
    adapt_legs,
    fit_limits,
    footprints,
    pelvis_path,
    planted,
    within_limits,
)
from pinkp.synth.locomotion import BaseMotion, place_base
from pinkp.synth.motion import (
    CLAP_POSTURE,
    DEG,
    PROFILES,
    GaitStyle,
    MotionModel,
    Schedule,
)
from pinkp.synth.sequence import STORED_LINKS, sequence_columns
from pinkp.synth.smooth import time_derivatives
from pinkp.synth.trajectory import lowpass, resample
from pinkp.workers import run_jobs, usable_cores, worker_count, worker_pool

#: The default noise model of generated datasets.
DEFAULT_NOISE = ImuNoise()
GENERATOR = "pinkp.synth"
#: Bumped whenever the synthesis changes, so a cached default dataset is regenerated.
GENERATOR_VERSION = 17
#: Low-pass cutoff (Hz) applied to the joint trajectories after the leg IK, and to the pelvis
#: path with them: it keeps what the IK adds above the gait's harmonics (where a leg runs near
#: full extension or into a limit) out of the 60 Hz signals' differences (Winter 2009, §3.4,
#: recommends 6 Hz for gait kinematics).
SMOOTHING_CUTOFF = 8.0
#: The same in a run, whose steps are twice as fast and whose stance lasts 0.15–0.3 s: at 8 Hz
#: the filter spreads landing and take-off over most of the stance and the planted foot
#: slides (running kinematics are filtered at 10–15 Hz: Winter 2009, §3.4).
RUNNING_SMOOTHING_CUTOFF = 10.0
#: Seconds synthesised before and after each sequence and cropped away (filter transients).
MARGIN_SECONDS = 4.0


def default_dataset_dir() -> Path:
    """``$PINKP_DATA`` if set, else ``~/.cache/pinkp/datasets/default``."""
    root = os.environ.get("PINKP_DATA")
    return Path(root) if root else Path.home() / ".cache" / "pinkp" / "datasets" / "default"


@dataclass(frozen=True)
class Subject:
    name: str
    split: str  # train | val | test
    height: float
    mass: float
    style: GaitStyle
    minutes_per_task: float


def make_subjects(
    rng: np.random.Generator, counts: dict[str, int], minutes: dict[str, float]
) -> list[Subject]:
    """Adults of varied build (height N(1.74, 0.08) m, BMI N(23.5, 2.5)) and gait style."""
    subjects = []
    for split in ("train", "val", "test"):
        for _ in range(counts[split]):
            height = float(np.clip(rng.normal(1.74, 0.08), 1.55, 1.98))
            bmi = float(np.clip(rng.normal(23.5, 2.5), 18.5, 32))
            subjects.append(
                Subject(
                    name=f"S{len(subjects) + 1:02d}",
                    split=split,
                    height=round(height, 3),
                    mass=round(bmi * height**2, 2),
                    style=GaitStyle.random(rng),
                    minutes_per_task=minutes[split],
                )
            )
    return subjects


def clap_azimuth(model: KinematicModel, posture: dict[str, float] = CLAP_POSTURE) -> float:
    """The shoulder azimuth at which the palms meet (hand centres 3 cm apart across the
    midline) in the clapping ``posture`` of :data:`pinkp.synth.motion.CLAP_POSTURE`, by
    bisection on the signed lateral gap."""
    index = {n: i for i, n in enumerate(model.joint_names)}
    hands = (
        ["RightHandCOM", "LeftHandCOM"]
        if "RightHandCOM" in model.link_names
        else ["RightHand", "LeftHand"]
    )

    def gap(azimuth: float) -> float:
        s = np.zeros(model.dofs)
        for side, mirror in (("Right", 1.0), ("Left", -1.0)):
            s[index[f"j{side}Shoulder_rotx"]] = mirror * (90 * DEG - posture["abduction"])
            s[index[f"j{side}Shoulder_roty"]] = azimuth
            s[index[f"j{side}Shoulder_rotz"]] = mirror * posture["elevation"]
            s[index[f"j{side}Elbow_rotz"]] = mirror * posture["elbow"]
            s[index[f"j{side}Elbow_roty"]] = mirror * posture["pronation"]
            s[index[f"j{side}Elbow_rotx"]] = mirror * posture["carrying"]
        T = model.forward_kinematics(hands, np.eye(4), s)
        return float(T[1, 1, 3] - T[0, 1, 3]) - 0.03  # left minus right hand, along y

    lo, hi = 0.0, 1.4
    if gap(lo) < 0 or gap(hi) > 0:
        raise InputError(f"the hands of {model.name} cannot meet in the clapping posture")
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Motion:
    """Joint and base trajectories of one sequence, with their exact time derivatives."""

    t: np.ndarray  # (T,)
    s: np.ndarray  # (T, n), and its first and second derivatives
    sdot: np.ndarray
    sddot: np.ndarray
    base: BaseMotion


def _smoothed(x: np.ndarray, running: np.ndarray) -> np.ndarray:
    """``x (T, k)`` low-passed at :data:`SMOOTHING_CUTOFF`, or, by how much the gait is a run
    (``running (T,)``), at :data:`RUNNING_SMOOTHING_CUTOFF`."""
    out = lowpass(x, FPS, SMOOTHING_CUTOFF)
    if np.any(running > 0):
        out = out + running[:, None] * (lowpass(x, FPS, RUNNING_SMOOTHING_CUTOFF) - out)
    return out


def synthesize_motion(
    model: KinematicModel,
    task: str,
    style: GaitStyle,
    minutes: float,
    rng: np.random.Generator,
    clap: float,
) -> Motion:
    """The joint trajectories of one sequence of ``task`` and the base under them.

    The nominal motion (exact derivatives) first places a base that pins the stance foot;
    that fixes the footprints. The pelvis then goes where the body's centre of mass takes it
    over them and the legs are re-solved by IK to keep the feet on their footprints
    (:mod:`pinkp.synth.legs`). The samples are made smooth again by
    :func:`pinkp.synth.trajectory.resample` (low-pass, cubic spline), so the stored velocities
    and accelerations are derivatives of the stored positions.
    """
    count = round(minutes * 60 * FPS)
    dt = 1.0 / FPS
    # Synthesised with a margin on both sides, then cropped: the low-pass filters of the
    # pelvis path and of the resampling are not exact within a few seconds of an end.
    margin = round(MARGIN_SECONDS * FPS)
    t = (torch.arange(count + 2 * margin, dtype=torch.float64) - margin) * dt
    profile = PROFILES[task]
    schedule = Schedule.random(rng, count * dt, profile.speed, runs=profile.runs)
    motion = MotionModel(model.joint_names, task, style, schedule, clap_azimuth=clap)
    values, rates, accels = time_derivatives(motion.trajectories, t)
    (s, R, w, sway, contact, running), (sd, Rd, wd, *_), (sdd, Rdd, wdd, *_) = (
        tuple(x.numpy() for x in triple) for triple in (values, rates, accels)
    )
    airborne = running * np.clip(1 - planted(contact).sum(-1), 0.0, 1.0)
    pinned = place_base(model, dt, s, sd, sdd, R, Rd, Rdd, (w, wd, wdd), airborne).pose
    feet = footprints(model, s, pinned, w, contact, running)
    # The legs the IK solves move the body's centre of mass, under which the pelvis goes: a
    # first pass at half the frame rate finds them (enough for the centre of mass), the
    # second places the pelvis with them and solves the legs for good.
    pose = pelvis_path(model, s, s, pinned, feet, w, sway, FPS)
    coarse, _ = adapt_legs(model, s[::2], pose[::2], feet[::2])
    legs = interp1d(t[::2].numpy(), coarse, axis=0, fill_value="extrapolate")(t.numpy())
    pose = pelvis_path(model, s, legs, pinned, feet, w, sway, FPS)
    s, _ = adapt_legs(model, s, pose, feet)
    limits = model.joint_limits
    s = fit_limits(_smoothed(within_limits(s, limits), running), limits)
    # The pelvis through the same filter, so a planted foot stays where the legs put it.
    pose[:, :3, 3] = _smoothed(pose[:, :3, 3], running)
    # Already smooth: the resampling only fits the splines (its cutoff is at Nyquist).
    times, (s, sd, sdd), base = resample(t.numpy(), s, pose[:, :3, 3], pose[:, :3, :3], FPS, FPS)
    keep = slice(margin, margin + count)
    base = BaseMotion(base.pose[keep], base.twist[keep], base.acceleration[keep])
    return Motion(times[keep] - times[margin], s[keep], sd[keep], sdd[keep], base)


def synthesize(
    model: KinematicModel,
    task: str,
    style: GaitStyle,
    minutes: float,
    rng: np.random.Generator,
    noise: ImuNoise | None,
    clap: float,
) -> dict[str, np.ndarray]:
    """The columns of one sequence (docs/design.md §4): :func:`synthesize_motion`, then the
    simulated
    IMUs and the stored links (:func:`pinkp.synth.sequence.sequence_columns`)."""
    m = synthesize_motion(model, task, style, minutes, rng, clap)
    return sequence_columns(model, m.t, m.s, m.sdot, m.sddot, m.base, rng, noise)


# ---------------------------------------------------------------------------------------------
# The dataset


def generate(
    out: Path,
    train_subjects: int = 4,
    minutes_per_task: float = 2.0,
    seed: int = 0,
    noise: ImuNoise | None = DEFAULT_NOISE,
    val_subjects: int = 1,
    test_subjects: int = 2,
    eval_minutes_per_task: float = 1.0,
    tasks: tuple[str, ...] = TASKS,
    progress: bool = True,
    workers: int | None = None,
) -> Path:
    """Writes a dataset folder and returns it. ``out`` must not exist, be empty or hold a pinkp
    dataset, which is then replaced once the new one is complete
    (:mod:`pinkp.dataset.folders`); anything else raises
    :class:`~pinkp.errors.OutputFolderError` and is left untouched.

    The sequences are synthesised in ``workers`` processes (``None``: one per usable core,
    :func:`usable_cores`; 1: in this process), with the same files whatever their number. An
    error in one (the :class:`~pinkp.errors.PinkpError` it raised, naming the sequence) stops
    the others and leaves ``out`` as it was."""
    if train_subjects < 1 or minutes_per_task <= 0 or eval_minutes_per_task <= 0:
        raise InputError("need at least one training subject and a positive duration")
    unknown = [t for t in tasks if t not in PROFILES]
    if unknown:
        raise InputError(f"unknown tasks {unknown}; tasks: {', '.join(TASKS)}")
    counts = {"train": train_subjects, "val": val_subjects, "test": test_subjects}
    minutes = {
        "train": minutes_per_task,
        "val": eval_minutes_per_task,
        "test": eval_minutes_per_task,
    }
    workers = worker_count(workers, sum(counts.values()) * len(tasks))
    with output_folder(out) as staging:
        _write(staging, counts, minutes, seed, noise, tasks, progress, workers)
    return Path(out)


@functools.lru_cache(maxsize=8)
def _kinematic_model(urdf: str) -> KinematicModel:
    """The model of a subject's URDF text, built once per process (a Rust model does not
    pickle: workers get the text)."""
    return KinematicModel.from_urdf_string(urdf)


@dataclass(frozen=True)
class SequenceJob:
    """Everything one sequence needs, picklable, for :func:`synthesize_file`."""

    path: Path
    subject: Subject
    task: str
    stream: tuple[int, int, int]
    """The seed of its random stream: ``(seed, subject index, task index)``."""
    urdf: str
    urdf_sha256: str
    clap: float
    seed: int
    noise: ImuNoise | None


def synthesize_file(job: SequenceJob) -> int:
    """Synthesises one sequence into ``job.path`` and returns its frame count; a
    :class:`~pinkp.errors.PinkpError` says which sequence failed."""
    subject = job.subject
    try:
        model = _kinematic_model(job.urdf)
        # One stream per (seed, subject, task): a sequence does not depend on the others.
        rng = np.random.default_rng(list(job.stream))
        columns = synthesize(
            model, job.task, subject.style, subject.minutes_per_task, rng, job.noise, job.clap
        )
        metadata = {
            "pinkp.schema_version": schema.SCHEMA_VERSION,
            "task": job.task,
            "subject": subject.name,
            "fps": str(FPS),
            "urdf_sha256": job.urdf_sha256,
            "generator": GENERATOR,
            "seed": str(job.seed),
            "noise": "clean" if job.noise is None else "imu-noise-v1",
        }
        schema.write_sequence(job.path, columns, metadata)
    except PinkpError as e:
        # The same type, so callers catch what they did; the message names the sequence.
        raise type(e)(f"synthesising {job.path.name}: {e}") from e
    return len(columns["t"])


def _write(
    staging: Path,
    counts: dict[str, int],
    minutes: dict[str, float],
    seed: int,
    noise: ImuNoise | None,
    tasks: tuple[str, ...],
    progress: bool,
    workers: int = 1,
) -> None:
    """Every file of the dataset, into ``staging``: the sequences in ``workers`` processes
    (:func:`worker_pool`), the rest here."""
    (staging / "urdf").mkdir()
    rng = np.random.default_rng(seed)
    subjects = make_subjects(rng, counts, minutes)
    manifest = {
        "pinkp.schema_version": schema.SCHEMA_VERSION,
        "generator": GENERATOR,
        "generator_version": GENERATOR_VERSION,
        "seed": seed,
        "fps": FPS,
        "noise": noise.as_dict() if noise else None,
        "tasks": list(tasks),
        "links": list(STORED_LINKS),
        "subjects": [],
        "sequences": [],
    }
    jobs = []
    for i, subject in enumerate(subjects):
        text = human_urdf(subject.height, subject.mass, dofs=66, name=f"pinkp_{subject.name}")
        (staging / "urdf" / f"{subject.name}.urdf").write_text(text)
        sha = hashlib.sha256(text.encode()).hexdigest()
        # Found here, once per subject, so the workers need not each repeat the bisection.
        clap = clap_azimuth(_kinematic_model(text))
        manifest["subjects"].append(
            asdict(subject) | {"urdf": f"urdf/{subject.name}.urdf", "urdf_sha256": sha}
        )
        jobs += [
            SequenceJob(
                staging / f"{subject.name}_{task}.parquet",
                subject,
                task,
                (seed, i, j),
                text,
                sha,
                clap,
                seed,
                noise,
            )
            for j, task in enumerate(tasks)
        ]
    frames: list[int | None] = [None] * len(jobs)
    bar = tqdm(total=len(jobs), desc="synthesising", unit="seq", disable=not progress)
    try:
        with worker_pool(workers) as pool:
            for index, result in run_jobs(pool, synthesize_file, jobs, "synthesising"):
                if isinstance(result, PinkpError):
                    raise result  # the pool cancels the rest; output_folder removes staging
                frames[index] = result
                bar.set_postfix(subject=jobs[index].subject.name, task=jobs[index].task[:18])
                bar.update()
    finally:
        bar.close()
    # In the order of the jobs, whichever finished first.
    manifest["sequences"] = [
        {
            "file": job.path.name,
            "subject": job.subject.name,
            "task": job.task,
            "split": job.subject.split,
            "frames": count,
        }
        for job, count in zip(jobs, frames, strict=True)
    ]
    schema.write_manifest(staging, manifest)
    compute_statistics(staging)


def ensure_default_dataset(progress: bool = True) -> Path:
    """The default dataset folder, generated first if it is missing or was made by another
    version of the generator."""
    folder = default_dataset_dir()
    try:
        current = schema.read_manifest(folder).get("generator_version") == GENERATOR_VERSION
    except (DatasetNotFoundError, DatasetError):  # missing or unreadable: (re)generate
        current = False
    if not current:
        print(f"generating the default dataset into {folder} ...", file=sys.stderr)
        generate(folder, progress=progress)
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pinkp.synth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="dataset folder (default: the cache folder)"
    )
    parser.add_argument("--subjects", type=int, default=4, help="training subjects (default 4)")
    parser.add_argument(
        "--minutes-per-task", type=float, default=2.0, help="per training subject and task"
    )
    parser.add_argument(
        "--eval-subjects", type=int, nargs=2, default=(1, 2), metavar=("VAL", "TEST")
    )
    parser.add_argument("--eval-minutes-per-task", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clean", action="store_true", help="noise-free IMU signals")
    parser.add_argument(
        "--misalignment-deg", type=float, default=0.0, help="random IMU mounting error"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help=f"processes synthesising sequences (default: every usable core, {usable_cores()})",
    )
    args = parser.parse_args(argv)
    noise = None if args.clean else ImuNoise(misalignment=math.radians(args.misalignment_deg))
    out = args.out or default_dataset_dir()
    t0 = time.perf_counter()
    try:
        generate(
            out,
            train_subjects=args.subjects,
            minutes_per_task=args.minutes_per_task,
            seed=args.seed,
            noise=noise,
            val_subjects=args.eval_subjects[0],
            test_subjects=args.eval_subjects[1],
            eval_minutes_per_task=args.eval_minutes_per_task,
            workers=args.workers,
        )
    except (PinkpError, OSError, BrokenProcessPool) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    manifest = schema.read_manifest(out)
    frames = sum(r["frames"] for r in manifest["sequences"])
    seconds = time.perf_counter() - t0
    print(
        f"wrote {len(manifest['sequences'])} sequences, {frames} frames to {out} in {seconds:.1f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
