"""How well checkpoints transfer to real motion, side by side on the same windows:
``python benchmarks/real_motion.py --checkpoint LABEL=PATH [...] [--closed-loop]
[--no-buffer LABEL=PATH ...] [--statistics] [--json OUT] [--bandai DIR]
[--markdown docs/results.md]``.

The real recordings are imported once into ``runs/data/`` (docs/data.md's commands): all of
Bandai Namco dataset 1 (``--bandai DIR``, default ``$PINKP_TEST_RECORDINGS/bandai1``), split by
style (``--split-by subject``, seed 0), the training styles also as their mirror images
(``--mirror``), so the test styles (childish, chimpira, old) are never trained on by
``configs/mixed.toml``, which trains on the training styles of this same import (the statistics
below read the recordings as read, not their mirror images); and GAMES-105 (another lab,
skeleton and person; all test; the clips the project carries in
``tests/fixtures/mocap/games105``). Each
checkpoint is evaluated on their test windows with the truth buffer (as
``python -m pinkp.evaluate``): pMAE and vMAE at t = 1, 30, 60 per content label next to
holding the last state and constant velocity, and the fraction of out-of-distribution
windows. The table shows pMAE at t = 30 and, per recording set, the mean over locomotion and
over standing content; ``--json`` keeps every number.

``--closed-loop`` adds what a user of the IMUs gets: each checkpoint also in closed loop from
the IMUs alone (refined as ``Stream`` runs), at t = 1 (its current-state estimate) and t = 30,
beside the two references that need no truth: holding the loop's own current estimate, and
the network of ``--no-buffer LABEL=PATH`` (the same configuration trained without a buffer,
``configs/quick_no_buffer.toml``) for the checkpoint of the same label; the truth buffer and
holding the true last state stand beside them for scale. The loop starts as the paper's
protocol does, from the recording's true first states, and again from the rest state (zeros,
``evaluate --start rest``), where a user's stream starts: the clips last a few seconds, so the
true start is still in the buffer for much of each.

``--statistics`` also prints how the default synthetic dataset compares with the imported real
walking (constant joints, pelvis acceleration and tilt, stance-foot speed), its runs with
Bandai's runs and dashes (speed, free accelerations of the pelvis, forearm and lower-leg IMUs),
its standing with real standing (stance width, weight shift, knees, pelvic list), and the
stride harmonics of the out-of-plane joints, the pelvis's yaw and the foot's in walking.
``--markdown FILE`` writes the tables into FILE between ``<!-- real_motion:start -->`` and
``<!-- real_motion:end -->``.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

import numpy as np
import polars as pl
import torch
from scipy.signal import butter, filtfilt, hilbert

from pinkp.body import PAPER_JOINTS
from pinkp.checkpoint import load_checkpoint
from pinkp.dataset import schema
from pinkp.evaluate import evaluate, evaluation_windows
from pinkp.kinematics import KinematicModel
from pinkp.markdown import publish
from pinkp.mocap.importer import IMPORTER_VERSION, import_recordings, is_mirror_image
from pinkp.synth.generate import ensure_default_dataset
from pinkp.synth.legs import stance_speed

ROOT = Path(__file__).resolve().parents[1]
GAMES105 = ROOT / "tests" / "fixtures" / "mocap" / "games105"
#: The folder of the recordings the project may not carry (docs/data.md, "Test data").
RECORDINGS_VARIABLE = "PINKP_TEST_RECORDINGS"
DATA = ROOT / "runs" / "data"
IMPORTS = {
    "bandai1": dict(
        files="dataset-1_*.bvh",
        task_from_name=r"dataset-1_(?P<task>[a-z-]+)_",
        subject_from_name=r"dataset-1_[a-z-]+_(?P<subject>[a-z-]+)_",
        split="subject",
        mirror=True,  # the import configs/mixed.toml trains on (its test styles are not mirrored)
    ),
    "games105": dict(
        files="*.bvh",
        task_from_name=r"^(?P<task>walk|run|idle)",
        subject="games105",
        split="test",
    ),
}
#: Walking content.
WALKING = re.compile(r"^walk")
#: Content labels of people standing or turning on the spot (the rest are locomotion).
STANDING = re.compile(r"^(idle|bow|bye|byebye|guide|respond|call|punch|slash|kick|dance.*)$")


def default_bandai() -> Path | None:
    """``$PINKP_TEST_RECORDINGS/bandai1``, or None when the variable is not set."""
    recordings = os.environ.get(RECORDINGS_VARIABLE)
    return Path(recordings) / "bandai1" if recordings else None


def ensure_imports(bandai: Path) -> dict[str, Path]:
    """``{name: folder}`` of the imports of :data:`IMPORTS` (Bandai's BVH files from
    ``bandai``), imported anew where missing or made by another importer version."""
    sources = {"bandai1": Path(bandai), "games105": GAMES105}
    folders = {}
    for name, options in IMPORTS.items():
        folder = DATA / name
        manifest = folder / schema.MANIFEST
        current = manifest.is_file() and (
            schema.read_manifest(folder).get("importer_version") == IMPORTER_VERSION
        )
        if not current:
            options = dict(options)
            files = sorted(sources[name].glob(options.pop("files")))
            if not files:
                raise SystemExit(
                    f"error: no {name} recordings in {sources[name]} (Bandai: pass --bandai "
                    f"DIR with the BVH files of Bandai Namco Research Motion Dataset 1, or set "
                    f"{RECORDINGS_VARIABLE})"
                )
            import_recordings("bvh", files, folder, progress=False, **options)
        folders[name] = folder
    return folders


def evaluate_on(
    checkpoint: Path, folder: Path, closed_loop: bool = False, no_buffer: Path | None = None
) -> dict:
    """``python -m pinkp.evaluate``'s result on ``folder``'s test windows (with
    ``closed_loop``, also ``--buffer predicted refined`` and ``--no-buffer``, and the refined
    loop of ``--start rest`` as method ``pinkp_refined_rest``)."""
    net, state = load_checkpoint(checkpoint)
    reference = load_checkpoint(no_buffer)[0] if no_buffer else None
    buffers = ("truth", "predicted", "refined") if closed_loop else ("truth",)
    windows = evaluation_windows(state, [folder])
    result = evaluate(net, windows, torch.device("cpu"), buffers, no_buffer=reference)
    if closed_loop:
        rest = evaluate(net, windows, torch.device("cpu"), ("refined",), start="rest")
        for task, methods in rest["tasks"].items():
            result["tasks"][task]["pinkp_refined_rest"] = methods["pinkp_refined"]
    return result


#: The closed-loop table's columns: (method, step, heading).
LOOP_COLUMNS = (
    ("pinkp_refined", "1", "loop t=1"),
    ("no_buffer", "1", "no buffer t=1"),
    ("pinkp_refined", "30", "loop t=30"),
    ("no_buffer", "30", "no buffer t=30"),
    ("pinkp_refined_rest", "1", "loop from rest t=1"),
    ("pinkp_refined_rest", "30", "loop from rest t=30"),
    ("pinkp_refined_own_hold", "30", "own estimate held t=30"),
    ("pinkp", "30", "truth buffer t=30"),
    ("hold", "30", "hold (true state) t=30"),
)


def closed_loop_table(results: dict[str, dict[str, dict]]) -> str:
    """Per recording set, checkpoint and content label: the closed loop (IMU-only, refined)
    at t = 1 and 30 against the no-buffer network and the loop's own estimate held, with the
    truth buffer and holding the true state for scale; group means as the transfer table's."""
    any_reference = _has_no_buffer(results)
    columns = [c for c in LOOP_COLUMNS if c[0] != "no_buffer" or any_reference]
    head = "| recordings | model | content | " + " | ".join(h for _, _, h in columns)
    if any_reference:
        head += " | loop vs no buffer t=1 | t=30"
    lines = [head + " |", "|" + "---|" * (head.count("|") - 1)]
    for name, by_label in results.items():
        for label, result in by_label.items():
            tasks = sorted(result["tasks"])
            groups = [(task, [task]) for task in tasks]
            groups += [
                (g, chosen)
                for g, chosen in (
                    ("**locomotion mean**", [t for t in tasks if not STANDING.match(t)]),
                    ("**standing mean**", [t for t in tasks if STANDING.match(t)]),
                )
                if chosen
            ]
            for content, chosen in groups:

                def mean(method: str, step: str, chosen=chosen, result=result) -> float:
                    return float(
                        np.mean([result["tasks"][t][method]["pMAE"][step] for t in chosen])
                    )

                has = "no_buffer" in result["tasks"][chosen[0]]
                cells = [
                    f"{mean(m, s):.2f}" if m != "no_buffer" or has else "–" for m, s, _ in columns
                ]
                if any_reference:
                    cells += [
                        f"{100 * (mean('pinkp_refined', s) / mean('no_buffer', s) - 1):+.0f} %"
                        if has
                        else "–"
                        for s in ("1", "30")
                    ]
                lines.append(f"| {name} | {label} | {content} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def refinement_guard(results: dict[str, dict[str, dict]]) -> str:
    """A correction that hurts, caught: per checkpoint, the content labels of recordings it
    never saw on which the refined loop's current-state estimate (t = 1) is worse than the
    unrefined loop's."""
    parts = []
    for label in next(iter(results.values())):
        worse, total = [], 0
        for name, by_label in results.items():
            for task, methods in by_label[label]["tasks"].items():
                total += 1
                refined = methods["pinkp_refined"]["pMAE"]["1"]
                predicted = methods["pinkp_predicted"]["pMAE"]["1"]
                if refined > predicted:
                    worse.append(f"{name} {task} {refined:.2f} vs {predicted:.2f}")
        listed = "; ".join(worse) if worse else "none"
        parts.append(f"{label}: {len(worse)} of {total} ({listed})")
    return (
        "Refinement that hurts (the refined loop's t = 1 above the unrefined loop's): "
        + "; ".join(parts)
        + "."
    )


def _has_no_buffer(results: dict[str, dict[str, dict]]) -> bool:
    """Whether any checkpoint was evaluated with its no-buffer reference."""
    return any(
        "no_buffer" in next(iter(r["tasks"].values()))
        for by_label in results.values()
        for r in by_label.values()
    )


def _at30(result: dict, task: str, method: str) -> float:
    return result["tasks"][task][method]["pMAE"]["30"]


def _row(name: str, content: str, chosen: list[str], by_label: dict[str, dict]) -> str:
    """One table row: the means over the content labels ``chosen``."""
    labels = list(by_label)
    first = by_label[labels[0]]
    hold = np.mean([_at30(first, t, "hold") for t in chosen])
    const = np.mean([_at30(first, t, "constant_velocity") for t in chosen])
    cells = []
    for label in labels:
        value = np.mean([_at30(by_label[label], t, "pinkp") for t in chosen])
        cells.append(f"{value:.2f} ({100 * (value / hold - 1):+.0f} %)")
    ood = np.mean([by_label[labels[-1]]["ood"][t]["windows"] for t in chosen])
    return (
        f"| {name} | {content} | {hold:.2f} | {const:.2f} | "
        + " | ".join(cells)
        + f" | {ood:.0%} |"
    )


def transfer_table(results: dict[str, dict[str, dict]]) -> str:
    """``results[recordings][label]`` -> the markdown table of pMAE at t = 30."""
    labels = list(next(iter(results.values())))
    head = "| recordings | content | hold | const. vel. | " + " | ".join(labels) + " | OOD |"
    lines = [head, "|" + "---|" * (5 + len(labels))]
    for name, by_label in results.items():
        tasks = sorted(by_label[labels[0]]["tasks"])
        lines += [_row(name, task, [task], by_label) for task in tasks]
        for group, chosen in (
            ("**walking mean**", [t for t in tasks if WALKING.match(t)]),
            ("**all locomotion mean**", [t for t in tasks if not STANDING.match(t)]),
            ("**standing mean**", [t for t in tasks if STANDING.match(t)]),
        ):
            if chosen:
                lines.append(_row(name, group, chosen, by_label))
    return "\n".join(lines)


def guards_line(results: dict[str, dict[str, dict]]) -> str:
    """Issue 9's guard: per checkpoint, the largest pMAE of a single evaluated window (any of
    t = 1/30/60, any content) and the windows with a non-finite prediction."""
    parts = []
    labels = list(next(iter(results.values())))
    for label in labels:
        methods = [
            m["pinkp"] for by_label in results.values() for m in by_label[label]["tasks"].values()
        ]
        worst = max(m["worst_window_pMAE"] for m in methods)
        nonfinite = sum(m["nonfinite_windows"] for m in methods)
        parts.append(f"{label}: worst window {worst:.1f} deg, {nonfinite} non-finite")
    return "Every evaluated real window (bar: finite, pMAE <= 90 deg): " + "; ".join(parts) + "."


# ---------------------------------------------------------------------------------------------
# Statistics of the synthetic person against real walking and running.

#: Synthetic frames of forward walking fast at this speed or more (m/s) are running: its
#: fast walk stays below 2 m/s, its runs go at 2.6–3.8 (5th–95th percentile).
SYNTHETIC_RUN_SPEED = 2.2


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def _yaw(R: np.ndarray) -> np.ndarray:
    """Heading (rad, unwrapped) of the x axis of rotations ``R (T, 3, 3)``."""
    return np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))


def _pelvis_acceleration(frame: pl.DataFrame, R: np.ndarray) -> np.ndarray:
    """The pelvis IMU's free acceleration ``(T, 3)`` in the heading frame (forward, lateral,
    up): rotated by the pelvis's yaw (``R``: base orientations)."""
    acc = schema.read_block(frame, schema.imu_columns("Pelvis")["acc"])
    yaw = _yaw(R)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * acc[:, 0] + s * acc[:, 1], -s * acc[:, 0] + c * acc[:, 1], acc[:, 2]], -1)


def _pelvis_tilt_and_list(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pelvis's tilt (the pitch of its x axis) and list (the roll of its y axis, positive:
    the left side up), in degrees, from base orientations ``R (T, 3, 3)``."""
    return (
        np.degrees(np.arcsin(np.clip(-R[:, 2, 0], -1, 1))),
        np.degrees(np.arcsin(np.clip(R[:, 2, 1], -1, 1))),
    )


def _sequence_statistics(folder: Path, record: dict, model: KinematicModel) -> dict[str, float]:
    frame = pl.read_parquet(folder / record["file"])
    s = schema.read_block(frame, schema.joint_columns(PAPER_JOINTS, "s"))
    constant = int((np.degrees(s.std(axis=0)) < 0.5).sum())
    R = schema.read_block(frame, schema.base_columns()["R"], (3, 3))
    tilt, obliquity = _pelvis_tilt_and_list(R)
    speed = stance_speed(model, frame)
    acc = _pelvis_acceleration(frame, R)
    return {
        "constant joints (of 31)": constant,
        "pelvis acc RMS forward (m/s²)": _rms(acc[:, 0]),
        "pelvis acc RMS lateral (m/s²)": _rms(acc[:, 1]),
        "pelvis acc RMS vertical (m/s²)": _rms(acc[:, 2]),
        "pelvis tilt std (deg)": float(tilt.std()),
        "pelvis obliquity std (deg)": float(obliquity.std()),
        "stance foot speed median (cm/s)": float(100 * np.median(speed)),
    }


def recorded(manifest: dict, task: re.Pattern) -> list[dict]:
    """The sequence records of ``manifest`` whose task matches ``task``, the recordings as
    read: mirror images (``--mirror``) are not another person's motion."""
    return [r for r in manifest["sequences"] if task.search(r["task"]) and not is_mirror_image(r)]


def walking_statistics(folder: Path, task: re.Pattern) -> dict[str, float]:
    """Medians over the walking sequences of ``folder`` whose task matches ``task``."""
    manifest = schema.read_manifest(folder)
    models = {s["name"]: KinematicModel.from_urdf(folder / s["urdf"]) for s in manifest["subjects"]}
    rows = [_sequence_statistics(folder, r, models[r["subject"]]) for r in recorded(manifest, task)]
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def running_statistics(folder: Path, task: re.Pattern, min_speed: float) -> dict[str, float]:
    """Over all frames of the sequences of ``folder`` whose task matches ``task`` where the
    pelvis goes at least ``min_speed`` (m/s) horizontally: the speed and the RMS free
    accelerations of the IMUs."""
    speeds, pelvis, forearm, shank = [], [], [], []
    manifest, base = schema.read_manifest(folder), schema.base_columns()
    for r in recorded(manifest, task):
        frame = pl.read_parquet(folder / r["file"])
        speed = np.linalg.norm(schema.read_block(frame, base["v"])[:, :2], axis=1)
        keep = speed >= min_speed
        acc = {
            link: np.linalg.norm(schema.read_block(frame, schema.imu_columns(link)["acc"]), axis=1)
            for link in ("LeftForeArm", "RightForeArm", "LeftLowerLeg", "RightLowerLeg")
        }
        R = schema.read_block(frame, base["R"], (3, 3))
        speeds.append(speed[keep])
        pelvis.append(_pelvis_acceleration(frame, R)[keep])
        forearm += [acc["LeftForeArm"][keep], acc["RightForeArm"][keep]]
        shank += [acc["LeftLowerLeg"][keep], acc["RightLowerLeg"][keep]]
    pelvis_acc = np.concatenate(pelvis)
    return {
        "speed median (m/s)": float(np.median(np.concatenate(speeds))),
        "pelvis acc RMS forward (m/s²)": _rms(pelvis_acc[:, 0]),
        "pelvis acc RMS lateral (m/s²)": _rms(pelvis_acc[:, 1]),
        "pelvis acc RMS vertical (m/s²)": _rms(pelvis_acc[:, 2]),
        "forearm acc RMS (m/s²)": _rms(np.concatenate(forearm)),
        "lower leg acc RMS (m/s²)": _rms(np.concatenate(shank)),
    }


#: Synthetic frames where the pelvis goes slower than this (m/s) horizontally, for at least
#: :data:`STANDING_MIN_SECONDS` in a sequence, are its standing.
STANDING_SPEED, STANDING_MIN_SECONDS = 0.05, 1.0
#: Real content labels of standing upright (``bow`` and the fighting moves lean or lunge).
UPRIGHT = re.compile(r"^(idle|bye|byebye|guide|respond|call)$")


def _stance(frame: pl.DataFrame, keep: np.ndarray) -> dict[str, float]:
    """A standing sequence's mean stance over the frames ``keep`` (deg): the hips' mean
    abduction (width), half their difference (shift: positive over the right foot), the
    knees' mean flexion and half their difference, and the pelvis's list."""

    def angle(joint: str) -> float:
        return float(np.degrees(frame[f"s/{joint}"].to_numpy()[keep]).mean())

    left, right = angle("jLeftHip_rotx"), -angle("jRightHip_rotx")  # abduction positive
    knees = angle("jLeftKnee_roty"), angle("jRightKnee_roty")
    R = schema.read_block(frame, schema.base_columns()["R"], (3, 3))[keep]
    return {
        "width": (left + right) / 2,
        "shift": (left - right) / 2,
        "knee": sum(knees) / 2,
        "knee asymmetry": abs(knees[0] - knees[1]) / 2,
        "list": float(_pelvis_tilt_and_list(R)[1].mean()),
    }


def standing_statistics(folder: Path, task: re.Pattern, synthetic: bool = False) -> dict:
    """The 5th, 50th and 95th percentiles over ``folder``'s sequences whose task matches
    ``task`` of their stance (:func:`_stance`): over all frames of a real standing clip, over
    the standing frames of a ``synthetic`` one (:data:`STANDING_SPEED`)."""
    rows = []
    manifest = schema.read_manifest(folder)
    for r in recorded(manifest, task):
        frame = pl.read_parquet(folder / r["file"])
        keep = np.ones(len(frame), bool)
        if synthetic:
            v = schema.read_block(frame, schema.base_columns()["v"])
            keep = np.linalg.norm(v[:, :2], axis=1) < STANDING_SPEED
        if keep.sum() >= STANDING_MIN_SECONDS * manifest["fps"]:
            rows.append(_stance(frame, keep))
    return {
        f"{key} (deg), 5th / 50th / 95th percentile": " / ".join(
            f"{v:.1f}" for v in np.percentile([r[key] for r in rows], [5, 50, 95])
        )
        for key in rows[0]
    }


#: Joints whose stride harmonics :func:`stride_harmonics` reports: the out-of-plane rotations
#: that the synthesiser fits to the real walking (``pinkp.synth.motion``).
HARMONIC_JOINTS = (
    *(
        f"j{side}{joint}"
        for joint in ("Hip_rotz", "Knee_rotz", "Ankle_rotz", "Shoulder_rotx", "Elbow_roty")
        for side in ("Left", "Right")
    ),
    "jT9T8_rotz",
)
#: The left leg's axial rotations, which add up to its foot's yaw against the pelvis.
LEFT_LEG_ROTATIONS = ("jLeftHip_rotz", "jLeftKnee_rotz", "jLeftAnkle_rotz")
#: Rows of the stride-harmonics table after the joints: the pelvis's yaw, the left foot's
#: against it and the left leg's summed axial rotation, which shows whether two recordings
#: that split the rotation differently between hip, knee and ankle turn pelvis and foot alike.
HARMONIC_YAWS = ("pelvis yaw", "left foot yaw against the pelvis", "left hip + knee + ankle rotz")
#: Walking band (Hz) of the stride harmonics' fit: the stride (about 1 Hz) and its double.
STRIDE_BAND = (0.4, 4.0)


def harmonic_signals(frame: pl.DataFrame) -> np.ndarray:
    """``(T, rows)`` (rad): the :data:`HARMONIC_JOINTS` angles, then the
    :data:`HARMONIC_YAWS`."""
    joints = schema.read_block(frame, schema.joint_columns(HARMONIC_JOINTS, "s"))
    pelvis = _yaw(schema.read_block(frame, schema.base_columns()["R"], (3, 3)))
    foot = _yaw(schema.read_block(frame, schema.link_columns("LeftFoot")["R"], (3, 3)))
    leg = schema.read_block(frame, schema.joint_columns(LEFT_LEG_ROTATIONS, "s")).sum(1)
    return np.c_[joints, pelvis, foot - pelvis, leg]


def sequence_harmonics(frame: pl.DataFrame, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """The first and second stride harmonics (complex, rad) of each of
    :func:`harmonic_signals` of one walking sequence: band-passed (:data:`STRIDE_BAND`,
    zero-phase), the stride phase that of the left hip's flexion (its analytic signal), the
    harmonics a least-squares fit on cos/sin of the phase and twice it (``A e^{iθ}``:
    amplitude ``A``, peaking ``θ`` after the hip's flexion)."""
    b, a = butter(2, [f / (fps / 2) for f in STRIDE_BAND], "band")
    x = filtfilt(b, a, harmonic_signals(frame), axis=0)
    phase = np.angle(hilbert(filtfilt(b, a, -frame["s/jLeftHip_roty"].to_numpy())))
    inner = slice(int(fps), -int(fps))  # the filters' ends left out
    X = np.stack([f(k * phase) for k in (1, 2) for f in (np.cos, np.sin)], 1)[inner]
    coef, *_ = np.linalg.lstsq(X, x[inner], rcond=None)
    return coef[0] + 1j * coef[1], coef[2] + 1j * coef[3]


def stride_harmonics(folder: Path, task: re.Pattern) -> dict[str, str]:
    """Per :data:`HARMONIC_JOINTS` joint and :data:`HARMONIC_YAWS` row, its stride harmonics
    (:func:`sequence_harmonics`) averaged as complex numbers over ``folder``'s sequences whose
    task matches ``task``: ``"A1 @ θ1, A2 @ θ2"``, amplitudes and phases in degrees."""
    manifest = schema.read_manifest(folder)
    fits = [
        sequence_harmonics(pl.read_parquet(folder / r["file"]), manifest["fps"])
        for r in recorded(manifest, task)
    ]
    c1, c2 = (np.mean([fit[k] for fit in fits], 0) for k in (0, 1))

    def harmonic(c: complex) -> str:
        return f"{np.degrees(abs(c)):.1f} @ {np.degrees(np.angle(c)):+.0f}"

    rows = (*HARMONIC_JOINTS, *HARMONIC_YAWS)
    return {row: f"{harmonic(c1[i])}, {harmonic(c2[i])}" for i, row in enumerate(rows)}


def _table(title: str, columns: dict[str, dict[str, float | str]]) -> str:
    names = list(columns)
    lines = [f"| {title} | " + " | ".join(names) + " |", "|" + "---|" * (1 + len(names))]
    for key in next(iter(columns.values())):
        cells = (v if isinstance(v, str) else f"{v:.2f}" for v in (columns[n][key] for n in names))
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def statistics_table(folders: dict[str, Path]) -> str:
    """The synthetic default against real walking, and its runs against real runs."""
    synthetic = ensure_default_dataset()
    walking = {
        "synthetic default (forward walking)": walking_statistics(
            synthetic, re.compile(r"^forward_walking_normal$")
        ),
        "Bandai walk (real)": walking_statistics(folders["bandai1"], re.compile(r"^walk$")),
        "GAMES-105 walk (real)": walking_statistics(folders["games105"], re.compile(r"^walk$")),
    }
    fast = re.compile(r"^forward_walking_fast$")
    running = {
        f"synthetic default (forward walking fast, >= {SYNTHETIC_RUN_SPEED} m/s)": (
            running_statistics(synthetic, fast, SYNTHETIC_RUN_SPEED)
        ),
        "Bandai run (real)": running_statistics(folders["bandai1"], re.compile(r"^run$"), 0.0),
        "Bandai dash (real)": running_statistics(folders["bandai1"], re.compile(r"^dash$"), 0.0),
    }
    standing = {
        "synthetic default (standing frames)": standing_statistics(
            synthetic, re.compile("."), synthetic=True
        ),
        "Bandai standing (real)": standing_statistics(folders["bandai1"], UPRIGHT),
        "GAMES-105 idle (real)": standing_statistics(folders["games105"], UPRIGHT),
    }
    walks = {
        "synthetic default (forward walking)": stride_harmonics(
            synthetic, re.compile(r"^forward_walking_normal$")
        ),
        "Bandai walk (real)": stride_harmonics(folders["bandai1"], re.compile(r"^walk$")),
        "GAMES-105 walk (real)": stride_harmonics(folders["games105"], re.compile(r"^walk$")),
    }
    return "\n\n".join(
        (
            _table("statistic (median over sequences)", walking),
            _table("running (over all running frames)", running),
            _table("standing (over sequences)", standing),
            _table("stride harmonics (deg @ deg against hip flexion)", walks),
        )
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--checkpoint", action="append", required=True, metavar="LABEL=PATH",
        help="a checkpoint to evaluate, with its column label (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--bandai", type=Path, default=default_bandai(),
        help="the BVH files of Bandai Namco dataset 1 (default: $PINKP_TEST_RECORDINGS/bandai1)",
    )  # fmt: skip
    parser.add_argument(
        "--closed-loop", action="store_true",
        help="also evaluate in closed loop from the IMUs alone (refined), with its references",
    )  # fmt: skip
    parser.add_argument(
        "--no-buffer", action="append", default=[], metavar="LABEL=PATH",
        help="the checkpoint LABEL's configuration trained without a buffer (--closed-loop)",
    )  # fmt: skip
    parser.add_argument("--statistics", action="store_true", help="also compare the data")
    parser.add_argument("--json", type=Path, help="write every metric as JSON")
    parser.add_argument("--markdown", type=Path, help="write the tables into this file's block")
    args = parser.parse_args(argv)
    checkpoints, no_buffer = {}, {}
    for option, items, into in (
        ("--checkpoint", args.checkpoint, checkpoints),
        ("--no-buffer", args.no_buffer, no_buffer),
    ):
        for item in items:
            label, _, path = item.partition("=")
            if not path:
                parser.error(f"{option} takes LABEL=PATH, got {item!r}")
            into[label] = Path(path)
    unknown = set(no_buffer) - set(checkpoints)
    if unknown:
        parser.error(f"--no-buffer labels {sorted(unknown)} name no --checkpoint")
    if no_buffer and not args.closed_loop:
        parser.error("--no-buffer is a reference of the closed loop: add --closed-loop")
    if args.bandai is None:
        parser.error(f"pass --bandai DIR or set {RECORDINGS_VARIABLE} (docs/data.md)")
    folders = ensure_imports(args.bandai)
    results = {
        name: {
            label: evaluate_on(path, folder, args.closed_loop, no_buffer.get(label))
            for label, path in checkpoints.items()
        }
        for name, folder in folders.items()
    }
    text = (
        "pMAE (deg) at t = 30 on held-out real recordings (test windows, truth buffer); in "
        "brackets the change against holding the last state; OOD: windows out of "
        f"distribution for {list(checkpoints)[-1]}.\n\n" + transfer_table(results)
    )
    text += "\n\n" + guards_line(results)
    if args.closed_loop:
        text += (
            "\n\nIn closed loop from the IMUs alone (refined, as `Stream` runs), pMAE (deg): "
            "the loop's current-state estimate (t = 1) and its prediction half a second ahead "
            "(t = 30), against the references that need no truth (the network trained without a "
            "buffer; the loop's own estimate held), with the truth buffer and holding the true "
            "last state (both need motion capture) for scale. The loop starts from the clip's "
            "true first states (the paper's protocol) and, in the columns *from rest*, from the "
            "rest state (zeros), as a stream does without motion capture.\n\n"
            + closed_loop_table(results)
        )
        text += "\n\n" + refinement_guard(results)
    if args.statistics:
        text += "\n\n" + statistics_table(folders)
    publish(text, results, "real_motion", args.json, args.markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
