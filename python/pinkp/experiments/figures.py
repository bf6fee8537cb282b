"""The report's figures: error vs prediction step per method and the buffer ablation (both
from ``results.json``), and one trajectory plot per task (from the trained networks)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pinkp.dataset.windows import WindowDataset
from pinkp.nets import WindowNet

#: The joint each trajectory plot shows: a knee for locomotion, an elbow for whole-body tasks.
LOCOMOTION_JOINT, WHOLE_BODY_JOINT = "jLeftKnee_roty", "jRightElbow_rotz"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def error_vs_step(results: dict, path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for method, curve in results["curves"].items():
        style = ":" if method in ("hold", "constant_velocity") else "-"
        ax.plot(np.arange(1, len(curve) + 1), curve, style, label=method)
    ax.set_xlabel("prediction step (60 Hz)")
    ax.set_ylabel("pMAE (deg), all test windows")
    ax.set_title("error vs prediction step (truth buffer)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def buffer_ablation(results: dict, path: Path) -> None:
    """pMAE at t = 30 per task of each PINKP network with the true, its own and its refined
    first steps in the buffer."""
    plt = _pyplot()
    tasks = list(results["tasks"])
    first = results["tasks"][tasks[0]]
    bars = [m for m in first if m.endswith(("_predicted", "_refined"))]
    bars = sorted({m.rsplit("_", 1)[0] for m in bars})
    methods = [f"{b}{suffix}" for b in bars for suffix in ("", "_predicted", "_refined")]
    methods = [m for m in methods if m in first]
    fig, ax = plt.subplots(figsize=(max(8, 1.3 * len(tasks)), 4.5), constrained_layout=True)
    width = 0.8 / max(len(methods), 1)
    for i, method in enumerate(methods):
        values = [results["tasks"][t][method]["pMAE"]["30"] for t in tasks]
        ax.bar(np.arange(len(tasks)) + i * width, values, width, label=method)
    ax.set_xticks(np.arange(len(tasks)) + 0.4 - width / 2)
    ax.set_xticklabels([t.replace("_", "\n") for t in tasks], fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("pMAE at t = 30 (deg)")
    ax.set_title("buffer ablation: truth / own first steps / refined first steps")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3, axis="y")
    fig.savefig(path, dpi=100)
    plt.close(fig)


@torch.no_grad()
def trajectories(
    nets: dict[str, WindowNet], dataset: WindowDataset, out: Path, seconds: float = 6.0
) -> list[Path]:
    """Per task: the true trajectory of one joint over the first ``seconds`` of the test
    windows and every method's prediction 30 steps ahead (0.48 s)."""
    plt = _pyplot()
    lag = min(30, dataset.horizon) - 1
    paths = []
    everything = dataset[torch.arange(len(dataset))]
    for t, task in enumerate(dataset.tasks):
        rows = (everything["task"] == t).nonzero().squeeze(1)
        joint = LOCOMOTION_JOINT if task in dataset.locomotion_tasks else WHOLE_BODY_JOINT
        if len(rows) <= lag or joint not in dataset.joints:
            continue
        # Consecutive windows of one sequence (stride 1 would be denser; eval_stride is kept).
        rows = rows[: max(lag + 1, int(seconds * 60 / dataset.stride))]
        w = dataset[rows]
        j = dataset.joints.index(joint)
        time = np.arange(len(rows)) * dataset.stride / 60.0
        fig, ax = plt.subplots(figsize=(10, 3.5), constrained_layout=True)
        ax.plot(time, np.degrees(w["s"][:, lag, j].numpy()), "k", lw=2, label="true")
        ax.plot(time, np.degrees(w["s_buffer"][:, -1, j].numpy()), "k:", label="hold")
        for method, net in nets.items():
            s, _ = net(w["acc"], w["ori"], w["s_buffer"], w["sdot_buffer"])
            ax.plot(time, np.degrees(s[:, lag, j].numpy()), label=method, lw=1)
        ax.set_xlabel("window start (s)")
        ax.set_ylabel(f"{joint} at t = {lag + 1} (deg)")
        ax.set_title(f"{task}: {lag + 1} steps ({(lag + 1) / 60:.2f} s) ahead")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=5)
        path = out / f"{task}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths
