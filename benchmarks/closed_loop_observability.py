"""How much of the closed loop's buffer error the IMUs can see: ``python
benchmarks/closed_loop_observability.py [--checkpoint PATH] [--mode refined|predicted]
[--every N] [--json OUT] [--markdown docs/results.md]``.

Runs the checkpoint in closed loop over its test sequences (``pinkp.closed_loop``, as
``python -m pinkp.evaluate --buffer refined`` does) and splits each buffered state's error
``e = s_loop - s_true`` at the true state: the part in the row space of the IMU orientations'
Jacobian with respect to the joints (what a change of the measured orientations, or of the
angular velocities the refinement is given, can reveal: the same rows) and the rest, its null
space, which no IMU orientation or gyro reading moves at first order: only priors (what the
network learned of how people hold themselves) or the accelerations can correct it. The
pelvis IMU's orientation is the base's, so the four limb IMUs give 12 of the 31 directions;
the ankles and balls of the feet, below the lower-leg IMUs, are in the null space entirely.

The angular Jacobian's columns are joint axes, which link lengths do not change, so the
default model serves every subject; the base orientation turns all rows alike and leaves the
null space as it is. Errors are over each task's evaluated joints (``pinkp.evaluate``: the
lower body for locomotion tasks, all predicted joints for whole-body tasks), every ``--every``
frame of every test sequence.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from pinkp.checkpoint import checkpoint_folders, load_checkpoint
from pinkp.closed_loop import MODES, closed_loop_states
from pinkp.evaluate import evaluation_joints, evaluation_windows
from pinkp.kinematics import KinematicModel
from pinkp.markdown import publish
from pinkp.resources import default_urdf

ROOT = Path(__file__).resolve().parents[1]


def null_space_part(jacobian: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, int]:
    """``e (F, n)`` less its projection onto the row space of ``jacobian (F, r, n)``, and the
    largest rank of the frames' Jacobians."""
    _, sv, vt = np.linalg.svd(jacobian, full_matrices=False)
    rows = sv > 1e-9 * sv[:, :1]  # (F, r): the row space's basis vectors per frame
    basis = vt * rows[..., None]
    return e - np.einsum("fri,frj,fj->fi", basis, basis, e), int(rows.sum(-1).max())


def observability(checkpoint: Path, mode: str, every: int) -> dict:
    net, state = load_checkpoint(checkpoint)
    dataset = evaluation_windows(state, checkpoint_folders(state))
    s_loop, _ = closed_loop_states(net, dataset, mode)
    truth = dataset.frames("s").double().numpy()
    tasks = np.concatenate([[r["task"]] * r["frames"] for _, _, r in dataset.records])
    model = KinematicModel.from_urdf(default_urdf(), joints=state["joints"])
    frames = np.arange(0, len(truth), every)
    jacobian = model.jacobian(state["imu_links"], np.eye(4), truth[frames])[..., 3:, 6:]
    jacobian = jacobian.reshape(len(frames), -1, model.dofs)
    e = s_loop.double().numpy()[frames] - truth[frames]
    null, rank = null_space_part(jacobian, e)
    result = {"checkpoint": str(checkpoint), "mode": mode, "rank": rank, "tasks": {}}
    for task in dataset.tasks:
        pick = tasks[frames] == task
        joints = evaluation_joints(dataset, task).numpy()
        et, nt = e[pick][:, joints], null[pick][:, joints]
        result["tasks"][task] = {
            "buffer_error_deg": float(np.degrees(np.abs(et).mean())),
            "null_space_error_deg": float(np.degrees(np.abs(nt).mean())),
            "null_space_share": float((nt**2).sum() / (et**2).sum()),
        }
    return result


def markdown(r: dict) -> str:
    lines = [
        "| task | closed-loop buffer error (deg) | of it unseen by the IMUs (deg) | share of "
        "the squared error unseen |",
        "|---|---|---|---|",
    ]
    for task, t in r["tasks"].items():
        lines.append(
            f"| {task.replace('_', ' ')} | {t['buffer_error_deg']:.2f} | "
            f"{t['null_space_error_deg']:.2f} | {100 * t['null_space_share']:.0f} % |"
        )
    lines.append("")
    lines.append(
        f"Closed loop `{r['mode']}`, test subjects; the IMU orientations' Jacobian has rank "
        f"{r['rank']} of the 31 joints. Written by `benchmarks/closed_loop_observability.py "
        "--markdown docs/results.md`."
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "runs/quick/best.pt")
    parser.add_argument("--mode", choices=MODES, default="refined")
    parser.add_argument("--every", type=int, default=5, help="every N-th frame (default 5)")
    parser.add_argument("--json", type=Path, help="write the numbers as JSON")
    parser.add_argument("--markdown", type=Path, help="write the table into this file's block")
    args = parser.parse_args(argv)
    if args.every < 1:
        parser.error("--every must be >= 1")
    torch.set_num_threads(2)
    result = observability(args.checkpoint, args.mode, args.every)
    publish(markdown(result), result, "observability", args.json, args.markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
