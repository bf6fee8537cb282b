"""Evaluate a checkpoint: ``python -m pinkp.evaluate --checkpoint PATH [--data DIR ...]
[--json OUT] [--plots DIR]``.

On the test subjects (unseen in training) of the checkpoint's dataset folders, or of the
folders given with ``--data`` (which may be datasets the model never saw, e.g. an imported
recording with only a test split): pMAE (deg) and vMAE (deg/s) at prediction steps
t = 1, 30, 60 per task — over the lower-body joints for locomotion tasks (the manifest's
``locomotion_tasks``, by default the synthetic four) and all predicted joints for whole-body
tasks (DESIGN §5) — for PINKP and two baselines on the same windows: ``hold`` (the last
buffered state, held, at zero velocity) and ``constant_velocity`` (extrapolated from the last
buffered state and velocity).

``--buffer`` chooses what feeds PINKP's joint-state buffer: ``truth`` (teacher forcing, method
``pinkp``), ``predicted`` (closed loop on its own first steps, ``pinkp_predicted``),
``refined`` (closed loop on the first steps refined against the IMUs' angular velocities,
``pinkp_refined``; :mod:`pinkp.runtime.closed_loop`) or ``all``. The baselines always hold or
extrapolate the true last state.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from pinkp.body import body_part
from pinkp.checkpoint import checkpoint_folders, load_checkpoint
from pinkp.config import Config
from pinkp.data import WindowDataset
from pinkp.data.synth import FPS
from pinkp.errors import DatasetError, PinkpError
from pinkp.markdown import write_block
from pinkp.nets import OOD_K, OOD_WINDOW
from pinkp.runtime.closed_loop import closed_loop_predictions
from pinkp.train import pick_device

STEPS = (1, 30, 60)
METHODS = ("pinkp", "hold", "constant_velocity")
BUFFERS = ("truth", "predicted", "refined")


def step_indices(horizon: int) -> list[int]:
    """0-based horizon indices of :data:`STEPS` (clipped to the horizon)."""
    return [min(step, horizon) - 1 for step in STEPS]


@torch.no_grad()
def predict(net, dataset: WindowDataset, device, batch_size: int = 1024):
    """PINKP's predictions and the two baselines for every window at :data:`STEPS` (method ->
    (s, ṡ), each ``(windows, steps, n)``), and each window's out-of-distribution score
    (:meth:`pinkp.nets.PINKP.ood_score`)."""
    out = {m: ([], []) for m in METHODS}
    keep = step_indices(dataset.horizon)
    ood = []
    steps = torch.arange(1, dataset.horizon + 1, dtype=torch.float32)[None, :, None] / FPS
    for index in torch.arange(len(dataset)).split(batch_size):
        w = dataset[index]
        inputs = [w[k].to(device) for k in ("acc", "ori", "s_buffer", "sdot_buffer")]
        s, sdot = net(*inputs)
        ood.append(net.ood_score(*inputs).cpu())
        last_s, last_v = w["s_buffer"][:, -1:], w["sdot_buffer"][:, -1:]
        horizon = (-1, dataset.horizon, -1)
        for method, (ps, pv) in {
            "pinkp": (s.cpu(), sdot.cpu()),
            "hold": (last_s.expand(horizon), torch.zeros_like(last_v).expand(horizon)),
            "constant_velocity": (last_s + last_v * steps, last_v.expand(horizon)),
        }.items():
            out[method][0].append(ps[:, keep])
            out[method][1].append(pv[:, keep])
    return {m: (torch.cat(a), torch.cat(b)) for m, (a, b) in out.items()}, torch.cat(ood)


def evaluation_joints(dataset: WindowDataset, task: str) -> torch.Tensor:
    """Lower-body joints for locomotion tasks, every predicted joint for whole-body tasks."""
    if task in dataset.locomotion_tasks:
        return torch.tensor([i for i, j in enumerate(dataset.joints) if body_part(j) == "lower"])
    return torch.arange(len(dataset.joints))


def evaluate(net, dataset: WindowDataset, device, buffers: Sequence[str] = ("truth",)) -> dict:
    """``{"tasks": {task: {method: {"pMAE": {"1": deg, ...}, "vMAE": {...}}}}, "ood": {task:
    {"windows": fraction of windows out of distribution, "features": mean fraction of
    features}}}``, with ``"fallbacks"`` (refinements that kept the prediction) when the
    refined closed loop ran. ``buffers``: any of :data:`BUFFERS`."""
    predictions, ood = predict(net, dataset, device)
    if "truth" not in buffers:
        del predictions["pinkp"]
    extra = {}
    for mode in ("predicted", "refined"):
        if mode in buffers:
            s, sdot, fallbacks = closed_loop_predictions(net, dataset, mode, STEPS)
            predictions[f"pinkp_{mode}"] = (s, sdot)
            if mode == "refined":
                extra["fallbacks"] = fallbacks
    ood_result = {}
    truth = dataset[torch.arange(len(dataset))]
    keep = step_indices(dataset.horizon)
    result = {}
    for t, task in enumerate(dataset.tasks):
        rows = (truth["task"] == t).nonzero().squeeze(1)
        if len(rows) == 0:
            continue
        joints = evaluation_joints(dataset, task)
        ood_result[task] = {
            "windows": float((ood[rows] > OOD_WINDOW).float().mean()),
            "features": float(ood[rows].mean()),
        }
        result[task] = {}
        for method, (s, sdot) in predictions.items():
            metrics = {"pMAE": {}, "vMAE": {}}
            for i, (step, k) in enumerate(zip(STEPS, keep, strict=True)):
                ds = (s[rows, i][:, joints] - truth["s"][rows, k][:, joints]).abs().mean()
                dv = (sdot[rows, i][:, joints] - truth["sdot"][rows, k][:, joints]).abs().mean()
                metrics["pMAE"][str(step)] = math.degrees(float(ds))
                metrics["vMAE"][str(step)] = math.degrees(float(dv))
            result[task][method] = metrics
    return {"tasks": result, "ood": ood_result, **extra}


def format_table(result: dict) -> str:
    head = f"{'task':32s} {'method':18s}" + "".join(f"  pMAE@{t:<3d}" for t in STEPS)
    head += "".join(f"  vMAE@{t:<3d}" for t in STEPS)
    lines = [head, "-" * len(head)]
    for task, methods in result["tasks"].items():
        for i, (method, m) in enumerate(methods.items()):
            row = f"{task if i == 0 else '':32s} {method:18s}"
            row += "".join(f"  {m['pMAE'][str(t)]:8.2f}" for t in STEPS)
            row += "".join(f"  {m['vMAE'][str(t)]:8.2f}" for t in STEPS)
            lines.append(row)
    lines.append("pMAE in deg, vMAE in deg/s, at prediction steps t (60 Hz); lower-body joints for")
    lines.append("locomotion tasks, all predicted joints for whole-body tasks; test subjects only.")
    ood = result.get("ood", {})
    if ood:
        lines.append(
            f"out of distribution (more than {OOD_WINDOW:.0%} of a window's inputs beyond "
            f"{OOD_K:g} training std): "
            + ", ".join(f"{task} {o['windows']:.0%}" for task, o in ood.items())
        )
    return "\n".join(lines)


#: PINKP's methods, by buffer, with their table headings.
PINKP_METHODS = {
    "pinkp": "PINKP",
    "pinkp_predicted": "PINKP closed loop",
    "pinkp_refined": "PINKP closed loop, refined",
}


def markdown_table(result: dict) -> str:
    """pMAE at t = 30 per task of every PINKP method evaluated against the baselines (the
    ratios are of the first PINKP method), as a Markdown table."""
    first = next(iter(result["tasks"].values()))
    ours = [m for m in PINKP_METHODS if m in first]
    head = [PINKP_METHODS[m] for m in ours] + ["hold", "constant velocity", "vs hold"]
    lines = [
        "| task | " + " | ".join(head) + " | vs const. vel. | OOD windows |",
        "|---|" + "---|" * (len(head) + 2),
    ]
    for task, methods in result["tasks"].items():
        values = [methods[m]["pMAE"]["30"] for m in ours]
        hold, const = (methods[m]["pMAE"]["30"] for m in ("hold", "constant_velocity"))
        ood = result.get("ood", {}).get(task, {}).get("windows", 0.0)
        cells = " | ".join(f"{v:.2f}" for v in values)
        lines.append(
            f"| {task.replace('_', ' ')} | {cells} | {hold:.2f} | {const:.2f} | "
            f"{100 * (values[0] / hold - 1):+.0f} % | {100 * (values[0] / const - 1):+.0f} % | "
            f"{ood:.0%} |"
        )
    return "\n".join(lines)


def plot(
    net, dataset: WindowDataset, state: dict, out: Path, device, seconds: float = 8.0
) -> list[Path]:
    """PNGs of true vs predicted (t = 1 and t = 30) trajectories of a few joints, for the
    first locomotion task and the first whole-body task of ``dataset``'s folders."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = Config.from_dict(state["config"])
    out.mkdir(parents=True, exist_ok=True)
    wanted = ["jLeftHip_roty", "jLeftKnee_roty", "jRightShoulder_rotz", "jRightElbow_rotz"]
    joints = [j for j in wanted if j in state["joints"]]
    locomotion = [t for t in dataset.tasks if t in dataset.locomotion_tasks]
    whole_body = [t for t in dataset.tasks if t not in dataset.locomotion_tasks]
    paths = []
    for task in locomotion[:1] + whole_body[:1]:
        try:
            ds = WindowDataset(
                dataset.folders, "test", state["joints"], state["imu_links"], state["links"],
                window=config.data.window, horizon=config.data.horizon, tasks=[task],
            )  # fmt: skip
        except DatasetError:
            continue
        count = min(len(ds), int(seconds * FPS))
        lag = min(29, ds.horizon - 1)
        if not joints or count <= lag:
            continue
        w = ds[torch.arange(count)]
        with torch.no_grad():
            s, _ = net(*(w[k].to(device) for k in ("acc", "ori", "s_buffer", "sdot_buffer")))
        s, true, held = s.cpu().numpy(), w["s"].numpy(), w["s_buffer"].numpy()
        time = np.arange(count) / FPS
        fig, axes = plt.subplots(
            len(joints), 1, figsize=(10, 2.2 * len(joints)), sharex=True, constrained_layout=True,
            squeeze=False,
        )  # fmt: skip
        for ax, joint in zip(axes[:, 0], joints, strict=True):
            j = ds.joints.index(joint)
            ahead = f"PINKP t={lag + 1} ({lag / FPS:.2f} s ahead)"
            ax.plot(time, np.degrees(true[:, 0, j]), "k", lw=2, label="true")
            ax.plot(time, np.degrees(s[:, 0, j]), label="PINKP t=1")
            ax.plot(time[lag:], np.degrees(s[: count - lag, lag, j]), label=ahead)
            ax.plot(time[lag:], np.degrees(held[: count - lag, -1, j]), ":", label="hold")
            ax.set_ylabel(f"{joint} (deg)", fontsize=8)
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8, ncol=4)
        axes[0, 0].set_title(f"{task}, test subject {ds.subjects[int(w['subject'][0])]}")
        axes[-1, 0].set_xlabel("time (s)")
        path = out / f"{task}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pinkp.evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--checkpoint", required=True, type=Path)
    parser.add_argument(
        "--data",
        type=Path,
        nargs="+",
        default=None,
        metavar="DIR",
        help="dataset folder(s) to evaluate (default: the checkpoint's)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the metrics as JSON")
    parser.add_argument("--plots", type=Path, default=None, help="folder for trajectory PNGs")
    parser.add_argument(
        "--stride", type=int, default=None, help="window stride (default: the config's eval_stride)"
    )
    parser.add_argument("--device", default="auto")
    parser.add_argument(
        "--buffer",
        choices=(*BUFFERS, "all"),
        default="truth",
        help="what feeds PINKP's buffer: ground truth, its own or its refined first steps",
    )
    parser.add_argument(
        "--markdown",
        type=Path,
        default=None,
        help="write the pMAE@30 table into this Markdown file's <!-- evaluate --> block",
    )
    parser.add_argument(
        "--markdown-block",
        default="evaluate",
        metavar="NAME",
        help="the block's name (default evaluate; the README's closed-loop table: closed_loop)",
    )
    args = parser.parse_args(argv)
    try:
        device = pick_device(args.device)
        net, state = load_checkpoint(args.checkpoint, device)
        config = Config.from_dict(state["config"])
        folders = args.data or checkpoint_folders(state)
        dataset = WindowDataset(
            folders, "test", state["joints"], state["imu_links"], state["links"],
            window=config.data.window, horizon=config.data.horizon,
            stride=args.stride or config.data.eval_stride,
        )  # fmt: skip
        buffers = BUFFERS if args.buffer == "all" else (args.buffer,)
        result = evaluate(net, dataset, device, buffers)
        result["checkpoint"], result["datasets"] = str(args.checkpoint), list(map(str, folders))
        result["windows"], result["subjects"] = len(dataset), list(dataset.subjects)
        print(format_table(result))
        if args.markdown:
            write_block(args.markdown, args.markdown_block, markdown_table(result))
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(result, indent=2) + "\n")
        if args.plots:
            for path in plot(net, dataset, state, args.plots, device):
                print(f"wrote {path}")
    except (PinkpError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
