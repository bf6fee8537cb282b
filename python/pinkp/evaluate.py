"""Evaluate a checkpoint: ``python -m pinkp.evaluate --checkpoint PATH [--data DIR ...]
[--json OUT] [--plots DIR]``.

On the test subjects (unseen in training) of the checkpoint's dataset folders, or of the
folders given with ``--data`` (which may be datasets the model never saw, e.g. an imported
recording with only a test split): pMAE (deg) and vMAE (deg/s) at prediction steps
t = 1, 30, 60 per task — over the lower-body joints for locomotion tasks (the manifest's
``locomotion_tasks``, by default the synthetic four) and all predicted joints for whole-body
tasks (docs/design.md §5) — for PINKP and two baselines on the same windows: ``hold`` (the last
buffered state, held, at zero velocity) and ``constant_velocity`` (extrapolated from the last
buffered state and velocity).

Link-space metrics at the same steps (:func:`link_metrics`), over the physics links of the task
(:func:`pinkp.body.task_links`: the lower legs for locomotion tasks, plus the forearms for
whole-body tasks) and the windows of the task, each an RMS over (window, link) pairs:
``pRMSE`` (m) of the link origin positions ``|p̃ - p|``, ``oRMSE`` (deg) of the geodesic angle
between predicted and true link orientation (the angle of ``Rᵀ R̃``), ``vRMSE_lin`` (m/s) and
``vRMSE_ang`` (deg/s) of ``|ṽ - v|`` for the linear and angular parts of the MIXED link twist
(world-frame linear velocity of the link origin, world-frame angular velocity). The predicted
link poses and twists come from forward and differential kinematics of each subject's model
at ``(true base pose, predicted s)`` and ``(true base twist, predicted ṡ)`` of that future
step, the non-predicted joints that move the links (the context joints) at their recorded
values, as in the physics losses (:mod:`pinkp.losses`); the true ones are the dataset's.

``--buffer`` chooses what feeds PINKP's joint-state buffer: ``truth`` (teacher forcing, method
``pinkp``), ``predicted`` (closed loop on its own first steps, ``pinkp_predicted``),
``refined`` (closed loop on the first steps refined against the IMUs' angular velocities and
orientations, as the run time does, ``pinkp_refined``), ``refined_paper`` (refined against the
angular velocities alone, the paper's refinement), ``clik`` (the buffer of closed-loop inverse
kinematics on the IMUs, the paper's CLIK buffer; :mod:`pinkp.closed_loop`) or ``all``. A
baseline's checkpoint (``[model] kind`` lstm, tcn or tip) names its methods by its kind
(``tcn``, ``tcn_predicted``, ...). The closed loops start from the recording's true first
``M-1`` states (the paper's protocol), or with ``--start rest`` from the rest state (zeros),
where a stream starts without a motion-capture system: on recordings of a few seconds the true
start is still in the buffer for much of the clip.

References. ``hold`` and ``constant_velocity`` hold or extrapolate the *true* last state: they
need a motion-capture system a user of the IMUs does not have. Two need no truth: each closed
loop's ``*_own_hold`` holds the loop's own current estimate (its refined first step) for the
whole horizon, and ``--no-buffer CHECKPOINT`` evaluates the same configuration trained
without a buffer (``configs/quick_no_buffer.toml``; method ``no_buffer``), the network reading
the IMUs alone, which a closed loop must beat to justify its buffer.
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

from pinkp.body import FPS, body_part, task_links
from pinkp.checkpoint import checkpoint_folders, load_checkpoint
from pinkp.closed_loop import closed_loop_predictions
from pinkp.config import Config
from pinkp.dataset.windows import NETWORK_INPUTS, WindowDataset
from pinkp.device import pick_device
from pinkp.errors import DatasetError, InputError, PinkpError
from pinkp.kinematics import KinematicModel
from pinkp.markdown import write_block
from pinkp.nets import OOD_K, OOD_WINDOW
from pinkp.rotations import rotation_angle
from pinkp.runtime.still import held_joints, hold_still, still_gate
from pinkp.runtime.stream import STARTS

STEPS = (1, 30, 60)
METHODS = ("pinkp", "hold", "constant_velocity")
BUFFERS = ("truth", "predicted", "refined", "refined_paper", "clik")
#: The link-space metrics (:func:`link_metrics`) and their units.
LINK_METRICS = {"pRMSE": "m", "oRMSE": "deg", "vRMSE_lin": "m/s", "vRMSE_ang": "deg/s"}


def step_indices(horizon: int) -> list[int]:
    """0-based horizon indices of :data:`STEPS` (clipped to the horizon)."""
    return [min(step, horizon) - 1 for step in STEPS]


def evaluation_windows(
    state: dict,
    folders: Sequence[Path],
    stride: int | None = None,
    tasks: Sequence[str] | None = None,
    split: str = "test",
) -> WindowDataset:
    """The test windows (or those of ``split``) of ``folders`` for a checkpoint's joints, IMUs,
    links, window and horizon (``stride``: default the checkpoint's ``eval_stride``)."""
    config = Config.from_dict(state["config"])
    return WindowDataset(
        folders, split, state["joints"], state["imu_links"], state["links"],
        window=config.data.window, horizon=config.data.horizon,
        stride=stride or config.data.eval_stride, tasks=tasks,
    )  # fmt: skip


def reference_predictions(
    s_buffer: torch.Tensor, sdot_buffer: torch.Tensor, horizon: int
) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``hold`` (the last buffered state at zero velocity) and ``constant_velocity`` (the last
    state extrapolated with the last velocity): method -> (s, ṡ), each ``(B, K, n)``."""
    last_s, last_v = s_buffer[:, -1:], sdot_buffer[:, -1:]
    ahead = torch.arange(1, horizon + 1, dtype=last_s.dtype)[None, :, None] / FPS
    shape = (-1, horizon, -1)
    return {
        "hold": (last_s.expand(shape), torch.zeros_like(last_v).expand(shape)),
        "constant_velocity": (last_s + last_v * ahead, last_v.expand(shape)),
    }


@torch.no_grad()
def predict(
    net,
    dataset: WindowDataset,
    device,
    batch_size: int = 1024,
    name: str = "pinkp",
    still: bool = False,
):
    """The network's predictions (method ``name``) and the two baselines for every window at
    :data:`STEPS` (method -> (s, ṡ), each ``(windows, steps, n)``), and each window's
    out-of-distribution score (:meth:`pinkp.nets.PINKP.ood_score`). ``still``: the network's
    predictions pass the run time's still gate (:func:`pinkp.runtime.still.hold_still`), as in
    a stream."""
    out = {m: ([], []) for m in (name, *METHODS[1:])}
    keep = step_indices(dataset.horizon)
    gate = still_gate(dataset.imu_links, dataset.joints) if still else None
    ood = []
    for index in torch.arange(len(dataset)).split(batch_size):
        w = dataset[index]
        inputs = [w[k].to(device) for k in NETWORK_INPUTS]
        s, sdot = net(*inputs)
        if gate is not None:
            held = held_joints(w["acc"], w["ori"], gate, len(dataset.joints))
            s, sdot = hold_still(s, sdot, held)
        ood.append(net.ood_score(*inputs).cpu())
        references = reference_predictions(w["s_buffer"], w["sdot_buffer"], dataset.horizon)
        for method, (ps, pv) in {name: (s.cpu(), sdot.cpu()), **references}.items():
            out[method][0].append(ps[:, keep])
            out[method][1].append(pv[:, keep])
    return {m: (torch.cat(a), torch.cat(b)) for m, (a, b) in out.items()}, torch.cat(ood)


def evaluation_joints(dataset: WindowDataset, task: str) -> torch.Tensor:
    """Lower-body joints for locomotion tasks, every predicted joint for whole-body tasks."""
    if task in dataset.locomotion_tasks:
        return torch.tensor([i for i, j in enumerate(dataset.joints) if body_part(j) == "lower"])
    return torch.arange(len(dataset.joints))


def link_errors(
    dataset: WindowDataset,
    s: torch.Tensor,
    sdot: torch.Tensor,
    truth: dict[str, torch.Tensor] | None = None,
    models: dict[int, KinematicModel] | None = None,
) -> dict[str, np.ndarray]:
    """Squared link errors of the predictions ``s``, ``sdot`` ``(windows, len(STEPS), n)``
    (every window of ``dataset``, at :data:`STEPS`) for each link of ``dataset.links``, each
    ``(windows, steps, links)``: ``"p"`` position (m²), ``"o"`` geodesic orientation angle
    (rad²), ``"lin"`` / ``"ang"`` linear (m²/s²) and angular (rad²/s²) part of the MIXED twist.

    The predicted poses and twists are FK / DK of each subject's loss model
    (:meth:`WindowDataset.loss_models`, passed as ``models`` to reuse them) at the true base
    pose and twist of the step, the predicted joints and the recorded context joints; the true
    ones are the window's ``link_p``, ``link_R``, ``link_v``. One batched call per subject.
    ``truth``: ``dataset[all windows]``, if already at hand."""
    if truth is None:
        truth = dataset[torch.arange(len(dataset))]
    if models is None:
        models = dataset.loss_models()
    keep = step_indices(dataset.horizon)
    links = list(dataset.links)
    shape = (len(s), len(keep), len(links))
    out = {k: np.full(shape, np.nan) for k in ("p", "o", "lin", "ang")}
    n = len(dataset.joints)
    # A window with a non-finite prediction keeps NaN errors (kinematics refuses NaN input).
    finite = torch.isfinite(s).flatten(1).all(1) & torch.isfinite(sdot).flatten(1).all(1)
    for subject in truth["subject"].unique().tolist():
        rows = ((truth["subject"] == subject) & finite).nonzero().squeeze(1)
        if len(rows) == 0:
            continue
        model = models[subject]
        columns = [dataset.context_joints.index(j) for j in model.joint_names[n:]]

        def future(key: str, rows=rows) -> np.ndarray:
            return truth[key][rows][:, keep].double().numpy()

        q = np.concatenate([s[rows].double().numpy(), future("s_context")[..., columns]], -1)
        qd = np.concatenate([sdot[rows].double().numpy(), future("sdot_context")[..., columns]], -1)
        base_pose = future("base_pose")
        poses = model.forward_kinematics(links, base_pose, q)  # (R, S, L, 4, 4)
        twists = model.link_twist(links, base_pose, future("base_twist"), q, qd)  # (R, S, L, 6)
        true_p, true_r, true_v = future("link_p"), future("link_R"), future("link_v")
        rows = rows.numpy()
        out["p"][rows] = np.square(poses[..., :3, 3] - true_p).sum(-1)
        relative = np.swapaxes(true_r, -1, -2) @ poses[..., :3, :3]
        out["o"][rows] = np.square(rotation_angle(relative))
        out["lin"][rows] = np.square(twists[..., :3] - true_v[..., :3]).sum(-1)
        out["ang"][rows] = np.square(twists[..., 3:] - true_v[..., 3:]).sum(-1)
    return out


def link_metrics(
    dataset: WindowDataset,
    s: torch.Tensor,
    sdot: torch.Tensor,
    truth: dict[str, torch.Tensor] | None = None,
    models: dict[int, KinematicModel] | None = None,
) -> dict[str, dict[str, dict[str, float | None]]]:
    """``{task: {"pRMSE": {"1": m, "30": m, "60": m}, "oRMSE": {...: deg}, "vRMSE_lin":
    {...: m/s}, "vRMSE_ang": {...: deg/s}}}`` of the predictions ``s``, ``sdot`` ``(windows,
    len(STEPS), n)`` of every window of ``dataset``: RMS over the task's windows and its physics
    links (:func:`pinkp.body.task_links` among ``dataset.links``) of the errors of
    :func:`link_errors` — link position, geodesic orientation angle, linear and angular twist.
    ``None`` for a task none of whose physics links the dataset holds."""
    if truth is None:
        truth = dataset[torch.arange(len(dataset))]
    errors = link_errors(dataset, s, sdot, truth, models)
    scale = {"p": 1.0, "o": math.degrees(1.0), "lin": 1.0, "ang": math.degrees(1.0)}
    names = dict(zip(("p", "o", "lin", "ang"), LINK_METRICS, strict=True))
    result = {}
    for t, task in enumerate(dataset.tasks):
        rows = (truth["task"] == t).nonzero().squeeze(1).numpy()
        if len(rows) == 0:
            continue
        wanted = task_links(task, dataset.locomotion_tasks)
        columns = [i for i, link in enumerate(dataset.links) if link in wanted]
        result[task] = {}
        for key, name in names.items():
            block = errors[key][rows][..., columns]  # (windows, steps, links)
            result[task][name] = {
                str(step): float(math.sqrt(block[:, i].mean()) * scale[key]) if columns else None
                for i, step in enumerate(STEPS)
            }
    return result


def evaluate(
    net,
    dataset: WindowDataset,
    device,
    buffers: Sequence[str] = ("truth",),
    name: str = "pinkp",
    no_buffer=None,
    still: bool = True,
    start: str = "truth",
) -> dict:
    """``{"tasks": {task: {method: {"pMAE": {"1": deg, ...}, "vMAE": {...}, "pRMSE": {...},
    "oRMSE": {...}, "vRMSE_lin": {...}, "vRMSE_ang": {...}}}}, "ood": {task: {"windows":
    fraction of windows out of distribution, "features": mean fraction of features}}}``, with
    ``"fallbacks"`` (refinements that kept the prediction) when the refined closed loop ran.
    Every metric is given at the prediction steps :data:`STEPS` (keys ``"1"``, ``"30"``,
    ``"60"``).

    Joint space: pMAE (deg) and vMAE (deg/s), the mean absolute error of the joint positions
    and velocities over the task's evaluation joints (:func:`evaluation_joints`). Link space
    (:func:`link_metrics`): pRMSE (m) of the link origins, oRMSE (deg) of the geodesic angle
    between predicted and true link orientation, vRMSE_lin (m/s) and vRMSE_ang (deg/s) of the
    linear and angular parts of the MIXED link twist, each an RMS over the task's windows and
    physics links (:func:`pinkp.body.task_links`), the predicted links from FK / DK of the
    predicted joints with the true base pose and twist and the recorded context joints.
    Guards: ``worst_window_pMAE`` (deg), the largest pMAE of a single window at any of the
    steps, and ``nonfinite_windows``, the windows with a non-finite prediction.

    ``buffers``: any of :data:`BUFFERS`. ``name``: the network's method key, ``name`` with
    the true buffer and ``f"{name}_{mode}"`` in closed loop, each with ``f"{name}_{mode}_own_hold"``
    (the loop's own current estimate, held); the baselines are ``hold`` and
    ``constant_velocity``; ``no_buffer``: a network trained without a buffer, method
    ``no_buffer``. ``still``: every network's predictions (truth buffer, closed loops, the
    no-buffer reference) pass the run time's still gate (:mod:`pinkp.runtime.still`), which
    reads the IMUs alone, as a stream does; the truth-based references do not. ``start``: where
    the closed loops start (:data:`pinkp.runtime.stream.STARTS`): the true first ``M-1``
    states (the paper's protocol) or the rest state a user's stream starts from."""
    predictions, ood = predict(net, dataset, device, name=name, still=still)
    if "truth" not in buffers:
        del predictions[name]
    if no_buffer is not None:
        if no_buffer.use_buffer:
            raise InputError("the no-buffer reference must be trained with use_buffer = false")
        if (list(no_buffer.joints), no_buffer.horizon) != (list(net.joints), net.horizon):
            raise InputError("the no-buffer reference must predict the same joints and horizon")
        predictions["no_buffer"] = predict(
            no_buffer, dataset, device, name="no_buffer", still=still
        )[0]["no_buffer"]
    extra = {}
    for mode in BUFFERS[1:]:
        if mode in buffers:
            s, sdot, fallbacks = closed_loop_predictions(
                net, dataset, mode, STEPS, still=still, start=start
            )
            predictions[f"{name}_{mode}"] = (s, sdot)
            predictions[f"{name}_{mode}_own_hold"] = (s[:, :1].expand_as(s), torch.zeros_like(sdot))
            if mode != "predicted":
                extra.setdefault("fallbacks", {})[mode] = fallbacks
    ood_result = {}
    truth = dataset[torch.arange(len(dataset))]
    models = dataset.loss_models()
    links = {
        method: link_metrics(dataset, s, sdot, truth, models)
        for method, (s, sdot) in predictions.items()
    }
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
            per_window = (s[rows][..., joints] - truth["s"][rows][:, keep][..., joints]).abs()
            per_window = per_window.mean(-1)  # (windows, steps)
            for i, step in enumerate(STEPS):
                dv = (sdot[rows, i][:, joints] - truth["sdot"][rows, keep[i]][:, joints]).abs()
                metrics["pMAE"][str(step)] = math.degrees(float(per_window[:, i].mean()))
                metrics["vMAE"][str(step)] = math.degrees(float(dv.mean()))
            finite = torch.isfinite(s[rows]).all(-1).all(-1) & torch.isfinite(sdot[rows]).all(
                -1
            ).all(-1)
            metrics["worst_window_pMAE"] = math.degrees(float(per_window.max()))
            metrics["nonfinite_windows"] = int((~finite).sum())
            result[task][method] = metrics | links[method][task]
    return {"tasks": result, "ood": ood_result, **extra}


def _block(result: dict, columns: Sequence[tuple[str, str, int]]) -> list[str]:
    """Table lines: a row per task and method, for each ``(metric, label, decimals)`` of
    ``columns`` a column per step of :data:`STEPS`."""
    head = f"{'task':32s} {'method':20s}"
    head += "".join(f"  {f'{label}@{t}':>9s}" for _, label, _ in columns for t in STEPS)
    lines = [head, "-" * len(head)]
    for task, methods in result["tasks"].items():
        for i, (method, m) in enumerate(methods.items()):
            # A loop's own estimate held follows the loop it holds.
            label = "  its estimate held" if method.endswith("_own_hold") else method
            row = f"{task if i == 0 else '':32s} {label:20s}"
            for metric, _, decimals in columns:
                for t in STEPS:
                    value = m.get(metric, {}).get(str(t))
                    row += f"  {value:9.{decimals}f}" if value is not None else f"  {'-':>9s}"
            lines.append(row)
    return lines


#: The link blocks' legend in :func:`format_table`.
_LINK_LEGEND = [
    "pRMSE in m, oRMSE (geodesic angle) in deg, vLin = vRMSE_lin in m/s, vAng = vRMSE_ang in",
    "deg/s (MIXED link twist): RMS over windows and physics links (lower legs for locomotion",
    "tasks, plus forearms for whole-body tasks), FK/DK of the predicted joints at the true base.",
]


def format_table(result: dict) -> str:
    """The metrics of :func:`evaluate` as text: a joint-space block (pMAE, vMAE), then
    link-space blocks of the poses (pRMSE, oRMSE) and the twists (vRMSE_lin, vRMSE_ang) where
    the result has them."""
    lines = _block(result, [("pMAE", "pMAE", 2), ("vMAE", "vMAE", 2)])
    lines.append("pMAE in deg, vMAE in deg/s, at prediction steps t (60 Hz); lower-body joints for")
    lines.append("locomotion tasks, all predicted joints for whole-body tasks; test subjects only.")
    methods = [m for methods in result["tasks"].values() for m in methods.values()]
    if methods and all("pRMSE" in m for m in methods):
        lines.append("")
        lines += _block(result, [("pRMSE", "pRMSE", 4), ("oRMSE", "oRMSE", 2)])
        lines.append("")
        lines += _block(result, [("vRMSE_lin", "vLin", 3), ("vRMSE_ang", "vAng", 2)])
        lines += _LINK_LEGEND
    ood = result.get("ood", {})
    if ood:
        lines.append(
            f"out of distribution (more than {OOD_WINDOW:.0%} of a window's inputs beyond "
            f"{OOD_K:g} training std): "
            + ", ".join(f"{task} {o['windows']:.0%}" for task, o in ood.items())
        )
    return "\n".join(lines)


def network_methods(name: str = "pinkp") -> dict[str, str]:
    """The methods of network ``name`` and the references, in the order the tables show them
    (the closed loop first: it is what a user runs), with their table headings."""
    label = "PINKP" if name == "pinkp" else name.upper()
    return {
        f"{name}_refined": f"{label} closed loop, refined",
        f"{name}_refined_own_hold": "own estimate held",
        "no_buffer": "no buffer",
        f"{name}_refined_paper": "closed loop, paper's refinement",
        f"{name}_predicted": "closed loop, unrefined",
        f"{name}_clik": "CLIK buffer",
        name: f"{label}, truth buffer",
        "hold": "hold (true state)",
        "constant_velocity": "const. vel. (true state)",
    }


def markdown_table(result: dict, name: str = "pinkp") -> str:
    """pMAE at t = 30 per task of every method of network ``name`` and every reference
    evaluated, as a Markdown table, with the first method's ratio to the no-buffer network
    (when evaluated) and to holding the true last state."""
    first = next(iter(result["tasks"].values()))
    headings = network_methods(name)
    shown = [m for m in headings if m in first]
    ours = shown[0]
    ratios = [m for m in ("no_buffer", "hold") if m in first and m != ours]
    head = [headings[m] for m in shown] + [f"vs {headings[m]}" for m in ratios]
    lines = [
        "| task | " + " | ".join(head) + " | OOD windows |",
        "|---|" + "---|" * (len(head) + 1),
    ]
    for task, methods in result["tasks"].items():
        values = {m: methods[m]["pMAE"]["30"] for m in shown}
        ood = result.get("ood", {}).get(task, {}).get("windows", 0.0)
        cells = [f"{values[m]:.2f}" for m in shown]
        cells += [f"{100 * (values[ours] / values[m] - 1):+.0f} %" for m in ratios]
        lines.append(f"| {task.replace('_', ' ')} | " + " | ".join(cells) + f" | {ood:.0%} |")
    return "\n".join(lines)


def plot(
    net, dataset: WindowDataset, state: dict, out: Path, device, seconds: float = 8.0
) -> list[Path]:
    """PNGs of true vs predicted (t = 1 and t = 30) trajectories of a few joints, for the
    first locomotion task and the first whole-body task of ``dataset``'s folders."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    wanted = ["jLeftHip_roty", "jLeftKnee_roty", "jRightShoulder_rotz", "jRightElbow_rotz"]
    joints = [j for j in wanted if j in state["joints"]]
    locomotion = [t for t in dataset.tasks if t in dataset.locomotion_tasks]
    whole_body = [t for t in dataset.tasks if t not in dataset.locomotion_tasks]
    paths = []
    for task in locomotion[:1] + whole_body[:1]:
        try:
            ds = evaluation_windows(state, dataset.folders, stride=1, tasks=[task])
        except DatasetError:
            continue
        count = min(len(ds), int(seconds * FPS))
        lag = min(29, ds.horizon - 1)
        if not joints or count <= lag:
            continue
        w = ds[torch.arange(count)]
        with torch.no_grad():
            s, _ = net(*(w[k].to(device) for k in NETWORK_INPUTS))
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
        "--filmstrip",
        type=Path,
        default=None,
        metavar="PNG",
        help="write the qualitative figure: the current pose, the truth and the prediction 30 "
        "steps ahead at 1 s intervals, for the first test sequence of --filmstrip-task",
    )
    parser.add_argument(
        "--filmstrip-panels", type=int, default=12, help="the filmstrip's seconds (1-12)"
    )
    parser.add_argument(
        "--filmstrip-task",
        default=None,
        metavar="TASK",
        help="the filmstrip's task (default: forward_walking_waving_arms if the data has it, "
        "else the first task)",
    )
    parser.add_argument(
        "--stride", type=int, default=None, help="window stride (default: the config's eval_stride)"
    )
    parser.add_argument(
        "--split",
        choices=("test", "val"),
        default="test",
        help="the split to evaluate: test (default), or val to choose between configurations "
        "without touching the test subjects",
    )
    parser.add_argument("--device", default="auto")
    parser.add_argument(
        "--no-still-gate",
        action="store_true",
        help="run without the run time's still gate (pinkp.runtime.still), which holds a body "
        "part while its IMUs are still: in the closed loops, for the truth buffer and for the "
        "no-buffer reference",
    )
    parser.add_argument(
        "--refine-context",
        choices=("on", "off"),
        default=None,
        help="the closed loops' refinement solves the joints the network does not predict "
        "from their mean posture (on) or holds them there (off); default: as the checkpoint's "
        "[data] refine_context",
    )
    parser.add_argument(
        "--no-buffer",
        type=Path,
        default=None,
        metavar="CHECKPOINT",
        help="also evaluate this checkpoint trained without a buffer (use_buffer = false, e.g. "
        "configs/quick_no_buffer.toml) as the IMU-only reference, method no_buffer",
    )
    parser.add_argument(
        "--buffer",
        choices=(*BUFFERS, "all"),
        nargs="+",
        default=["truth"],
        help="what feeds PINKP's buffer (one or more): ground truth, its own first steps, "
        "refined against the IMUs (as the run time), refined the paper's way, or CLIK's",
    )
    parser.add_argument(
        "--start",
        choices=STARTS,
        default="truth",
        help="where the closed loops start: the recording's true first M-1 states (default, the "
        "paper's protocol) or the rest state (zeros), where a stream starts without a "
        "motion-capture system",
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
        help="the block's name (default evaluate; the closed-loop table of README.md and "
        "docs/results.md: closed_loop)",
    )
    args = parser.parse_args(argv)
    try:
        device = pick_device(args.device)
        net, state = load_checkpoint(args.checkpoint, device)
        if args.refine_context:
            net.refine_context = args.refine_context == "on"
        config = Config.from_dict(state["config"])
        folders = args.data or checkpoint_folders(state)
        dataset = evaluation_windows(state, folders, stride=args.stride, split=args.split)
        buffers = BUFFERS if "all" in args.buffer else tuple(dict.fromkeys(args.buffer))
        name = config.model.kind  # the method key: pinkp, lstm, tcn or tip
        reference = load_checkpoint(args.no_buffer, device)[0] if args.no_buffer else None
        result = evaluate(
            net, dataset, device, buffers, name=name, no_buffer=reference,
            still=not args.no_still_gate, start=args.start,
        )  # fmt: skip
        result["checkpoint"], result["datasets"] = str(args.checkpoint), list(map(str, folders))
        result["windows"], result["subjects"] = len(dataset), list(dataset.subjects)
        result["start"] = args.start
        print(format_table(result))
        if args.markdown:
            write_block(args.markdown, args.markdown_block, markdown_table(result, name))
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(result, indent=2) + "\n")
        if args.plots:
            for path in plot(net, dataset, state, args.plots, device):
                print(f"wrote {path}")
        if args.filmstrip:
            from pinkp.view import evaluation_filmstrip

            path = evaluation_filmstrip(
                net,
                dataset,
                state,
                args.filmstrip,
                device,
                task=args.filmstrip_task,
                panels=args.filmstrip_panels,
            )
            print(f"wrote {path}")
    except (PinkpError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
