"""How far the truth itself is from what the IMUs measure, for the refinement's model:
``python benchmarks/refinement_residual.py --checkpoint PATH [--data DIR ...] [--split val]
[--json OUT] [--markdown docs/results.md]``.

The refinement asks the refined state to agree with the IMUs: each forearm's and lower leg's
angular velocity within ``√ε`` (:data:`pinkp.runtime.stream.DEFAULT_EPSILON`), its
orientation relative to the pelvis within ``√ε_R`` (3 deg), softly. This script evaluates
those residuals at the *true* state of every frame of the ``--split`` sequences of each
``--data`` folder (default: the checkpoint's), measured as a stream measures them
(:class:`pinkp.runtime.measure.Measurer`, from the recorded IMU orientations and gyros), with
the person's refinement model (:func:`pinkp.kinematics.refinement_model`) holding the joints
the network does not predict at the checkpoint's mean posture. Where the true state misses
the measurement by more than the tolerance, the refinement must move the predicted joints
away from the truth to meet it: the part of the measured motion that the held joints (spine,
shoulder girdles, the elbows' and knees' third axes) make is put on the predicted ones. With
the context joints solved (``[data] refine_context``) those joints can take it.

The table gives, per dataset and link pair, the median and 90th percentile over frames of the
angular-velocity residual (rad/s) and the orientation residual (deg).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pinkp.body import LOSS_LINKS
from pinkp.checkpoint import checkpoint_folders, load_checkpoint
from pinkp.evaluate import evaluation_windows
from pinkp.kinematics import refinement_model
from pinkp.markdown import publish
from pinkp.rotations import rotation_angle
from pinkp.runtime.measure import Measurer
from pinkp.runtime.replay import read_replay

PAIRS = {"forearms": (0, 1), "lower legs": (2, 3)}  # indices into LOSS_LINKS


def residuals(checkpoint: Path, folder: Path, split: str) -> dict[str, np.ndarray]:
    """Per frame of the ``split`` sequences of ``folder``: ``"gyro"`` (rad/s) and
    ``"orientation"`` (rad) residuals of the true state, ``(frames, len(LOSS_LINKS))`` each."""
    net, state = load_checkpoint(checkpoint)
    dataset = evaluation_windows(state, [folder], split=split)
    models = {}
    gyro, orientation = [], []
    for record_folder, key, record in dataset.records:
        if key not in models:
            urdf = dataset.subject_urdfs[dataset.subjects.index(key)]
            models[key] = refinement_model(urdf, dataset.joints, net.held_joints)
        model = models[key]
        f = read_replay(record_folder / record["file"], dataset.imu_links, dataset.joints)
        x = Measurer(model, dataset.imu_links, LOSS_LINKS)(f["ori"], f["gyro"])
        twist = model.link_twist(LOSS_LINKS, x.base_pose, x.base_twist, f["s"], f["sdot"])
        gyro.append(np.linalg.norm(twist[..., 3:] - x.link_velocity[..., 3:], axis=-1))
        rot = model.forward_kinematics(LOSS_LINKS, x.base_pose, f["s"])[..., :3, :3]
        orientation.append(rotation_angle(np.swapaxes(x.link_rotation, -1, -2) @ rot))
    return {"gyro": np.concatenate(gyro), "orientation": np.concatenate(orientation)}


def table(results: dict[str, dict[str, np.ndarray]]) -> str:
    heads = ["data", "links", "gyro p50 (rad/s)", "gyro p90", "orientation p50 (deg)", "p90"]
    lines = ["| " + " | ".join(heads) + " |", "|---|" + "---|" * (len(heads) - 1)]
    for name, r in results.items():
        for pair, columns in PAIRS.items():
            g, o = r["gyro"][:, columns], np.degrees(r["orientation"][:, columns])
            cells = [np.percentile(g, 50), np.percentile(g, 90)]
            cells += [np.percentile(o, 50), np.percentile(o, 90)]
            values = " | ".join(f"{c:.2f}" if i < 2 else f"{c:.1f}" for i, c in enumerate(cells))
            lines.append(f"| {name} | {pair} | {values} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, action="append", help="default: the checkpoint's")
    parser.add_argument("--split", choices=("train", "val", "test"), default="val")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args(argv)
    folders = args.data or checkpoint_folders(load_checkpoint(args.checkpoint)[1])
    results = {}
    for folder in folders:
        name = folder.name if folder.name != "default" else "synthetic (default)"
        results[f"{name} {args.split}"] = residuals(args.checkpoint, folder, args.split)
    data = {
        name: {k: np.percentile(v, [50, 90], axis=0).tolist() for k, v in r.items()}
        for name, r in results.items()
    }
    publish(table(results), data, "refinement_residual", args.json, args.markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
