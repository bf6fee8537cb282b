"""The paper's qualitative figure as a PNG: :func:`filmstrip` draws, at 1 s intervals, the
current pose, the true pose and the predicted pose a number of prediction steps ahead, side by
side, and :func:`evaluation_filmstrip` does so for a test sequence of an evaluation
(``python -m pinkp.evaluate --filmstrip PNG``).

Each panel is one instant, seen from the side: the person's current heading points right,
each body is centred on its own pelvis (so the three stand next to each other) and keeps its
height above the ground (world z). The truth is drawn again, faintly, behind the prediction,
so its error shows. Drawn with matplotlib's Agg canvas, without pyplot: no global state, no
display.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pinkp.body import FPS
from pinkp.config import Config
from pinkp.errors import InputError
from pinkp.runtime.validate import real_array, rotations
from pinkp.view.skeleton import Model, Skeleton

#: The task :func:`evaluation_filmstrip` shows by default (when the data has it): the arms
#: and the legs both move.
DEFAULT_TASK = "forward_walking_waving_arms"
#: Most panels in one figure (the first seconds of a longer sequence).
MAX_PANELS = 12
#: Size of one panel (inches) and the resolution: the PNG is ``panels * 320`` x 300 pixels.
PANEL_SIZE = (3.2, 3.0)
DPI = 100
#: Horizontal distance between the three bodies of a panel (m).
SPACING = 0.9
COLORS = {"now": "#7f7f7f", "truth": "#1f77b4", "prediction": "#d62728"}


def _panel_frames(times: np.ndarray, every: float, fps: float, limit: int) -> list[int]:
    """The frames at ``every`` seconds from the first one (within half a frame), at most
    ``limit``."""
    chosen = [0]
    for k in range(1, len(times)):
        if len(chosen) >= limit:
            break
        if times[k] >= times[chosen[-1]] + every - 0.5 / fps:
            chosen.append(k)
    return chosen


def _yaw(rotation: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations about z that undo the heading (yaw) of ``rotation``."""
    yaw = np.arctan2(rotation[..., 1, 0], rotation[..., 0, 0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    out = np.zeros((*yaw.shape, 3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def filmstrip(
    model: Model,
    joints: Sequence[str],
    base_pose,
    s_now,
    s_truth_ahead,
    s_pred_ahead,
    times,
    path: str | os.PathLike[str],
    ahead: int = 30,
    fps: float = FPS,
    base_pose_ahead=None,
    every: float = 1.0,
    max_panels: int = MAX_PANELS,
    label: str = "prediction",
    title: str | None = None,
    urdf: str | os.PathLike[str] | None = None,
):
    """Writes the filmstrip PNG to ``path`` (atomically) and returns its
    :class:`matplotlib.figure.Figure`: one panel per frame at ``every`` seconds (at most
    ``max_panels``), each with the body at ``s_now`` (grey), at ``s_truth_ahead`` (blue) and
    at ``s_pred_ahead`` (red, the truth faint behind it).

    Per frame ``T``: ``base_pose (T, 4, 4)``, the joint states ``(T, n)`` of ``joints`` (the
    current one, and the truth and the prediction at prediction step ``ahead``, 1-based as in
    :data:`pinkp.evaluate.STEPS`: ``(ahead - 1) / fps`` s after the frame), ``times (T,)``
    seconds, increasing. ``base_pose_ahead (T, 4, 4)``: the base pose at that step, for the
    truth and the prediction (default: ``base_pose``; the network does not predict the base).
    ``model``, ``joints``, ``urdf``: as :class:`~pinkp.view.skeleton.Skeleton`; ``label``
    names the prediction (e.g. ``"PINKP"``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InputError(f"the filmstrip is a PNG: path must end in .png, got {path}")
    skeleton = Skeleton(model, joints, urdf)
    n = len(skeleton.joints)
    times = real_array("times", times, (len(np.asarray(times)),))
    count = len(times)
    if count == 0:
        raise InputError("the filmstrip needs at least one frame")
    if np.any(np.diff(times) <= 0):
        raise InputError("times must increase")
    if not (isinstance(ahead, int | np.integer) and ahead >= 1):
        raise InputError(f"ahead must be a prediction step >= 1, got {ahead!r}")
    if not (fps > 0 and every > 0 and max_panels >= 1):
        raise InputError(
            f"need fps > 0, every > 0 and max_panels >= 1, got {fps}, {every}, {max_panels}"
        )
    poses = real_array("base_pose", base_pose, (count, 4, 4))
    rotations("base_pose[..., :3, :3]", poses[:, :3, :3], (count,))
    poses_ahead = poses
    if base_pose_ahead is not None:
        poses_ahead = real_array("base_pose_ahead", base_pose_ahead, (count, 4, 4))
    states = [
        real_array(name, value, (count, n))
        for name, value in (
            ("s_now", s_now), ("s_truth_ahead", s_truth_ahead), ("s_pred_ahead", s_pred_ahead)
        )
    ]  # fmt: skip

    frames = _panel_frames(times, every, fps, max_panels)
    bases = np.stack([poses[frames], poses_ahead[frames], poses_ahead[frames]], 1)
    q = np.stack([s[frames] for s in states], 1)
    points = skeleton.points(bases, q)  # (panels, 3, P, 3)
    root = skeleton.index(skeleton.model.root_link)
    centred = points - points[..., root : root + 1, :] * np.array([1.0, 1.0, 0.0])
    heading = _yaw(poses[frames][:, :3, :3])  # the current heading of each panel
    side = np.einsum("kij,kbpj->kbpi", heading, centred)  # x: forward, z: up
    side[:, :, :, 0] += SPACING * np.arange(3)[None, :, None]
    low, high = min(0.0, side[..., 2].min()) - 0.05, side[..., 2].max() + 0.1

    panels = len(frames)
    fig = Figure(figsize=(PANEL_SIZE[0] * panels, PANEL_SIZE[1]), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, panels, sharex=True, sharey=True, squeeze=False)[0]
    seconds = (ahead - 1) / fps
    names = ("now", "truth", "prediction")
    for ax, k, bodies in zip(axes, frames, side, strict=True):
        faint = bodies[1] + np.array([SPACING, 0.0, 0.0])  # the truth behind the prediction
        for chain in skeleton.chains:
            ax.plot(*faint[chain][:, [0, 2]].T, color=COLORS["truth"], lw=1.5, alpha=0.3,
                    ls="--", gid="truth_behind")  # fmt: skip
            for name, body in zip(names, bodies, strict=True):
                ax.plot(*body[chain][:, [0, 2]].T, color=COLORS[name], lw=2.2, gid=name,
                        solid_capstyle="round")  # fmt: skip
        ax.axhline(0.0, color="k", lw=0.6, alpha=0.4)
        ax.set_title(f"t = {times[k]:.2f} s", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlim(-0.6, 2 * SPACING + 0.6)
        ax.set_ylim(low, high)
        ax.set_xticks(SPACING * np.arange(3), ["now", "truth", label], fontsize=9)
        ax.grid(alpha=0.2)
    axes[0].set_ylabel("height (m)")
    fig.suptitle(
        title or f"current pose, truth and {label} at step {ahead} (+{seconds:.2f} s)",
        fontsize=11,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    fig.savefig(tmp, format="png", dpi=DPI)
    os.replace(tmp, path)
    return fig


def evaluation_filmstrip(
    net,
    dataset,
    state: dict,
    path: str | os.PathLike[str],
    device="cpu",
    task: str | None = None,
    ahead: int = 30,
    panels: int = MAX_PANELS,
) -> Path:
    """The filmstrip of the first test sequence of ``task`` (default :data:`DEFAULT_TASK` if
    ``dataset`` has it, else its first task) in the folders of ``dataset`` (a
    :class:`~pinkp.dataset.windows.WindowDataset` of :func:`pinkp.evaluate.evaluation_windows`),
    with ``net``'s predictions from the true buffer, as in evaluate's main table, at step
    ``ahead``, one panel a second for at most ``panels``; the bodies are the test subject's
    model at the true base pose. Returns the path written."""
    import torch

    from pinkp.dataset.windows import NETWORK_INPUTS
    from pinkp.evaluate import evaluation_windows, network_methods

    tasks = tuple(dataset.tasks)
    if task is None:
        task = DEFAULT_TASK if DEFAULT_TASK in tasks else tasks[0]
    if task not in tasks:
        raise InputError(f"no task {task!r} in the evaluation data (tasks: {', '.join(tasks)})")
    windows = evaluation_windows(state, dataset.folders, stride=1, tasks=[task])
    if not 1 <= ahead <= windows.horizon:
        raise InputError(f"ahead must be in 1..{windows.horizon}, got {ahead}")
    # Windows end at frames M-1 .. frames-K of each sequence; the first sequence's come first.
    frames = int(windows.records[0][2]["frames"])
    count = min(len(windows), max(0, frames - windows.horizon - windows.window + 2))
    if count == 0:
        raise InputError(f"the first test sequence of {task} is too short for one window")
    if not 1 <= panels <= MAX_PANELS:
        raise InputError(f"panels must be in 1..{MAX_PANELS}, got {panels}")
    rows = torch.arange(0, count, FPS)[:panels]  # one window a second
    w = windows[rows]
    with torch.no_grad():
        s, _ = net(*(w[k].to(device) for k in NETWORK_INPUTS))
    s = s.cpu().double().numpy()
    truth, base = w["s"].double().numpy(), w["base_pose"].numpy()
    subject = int(w["subject"][0])
    kind = Config.from_dict(state["config"]).model.kind
    label = network_methods(kind)[kind].split(",")[0]  # the network, not its buffer
    title = (
        f"{task.replace('_', ' ')}, test subject {windows.subjects[subject]}: now, truth and "
        f"{label} at step {ahead} (+{(ahead - 1) / FPS:.2f} s)"
    )
    filmstrip(
        windows.subject_urdfs[subject], windows.joints, base[:, 0], truth[:, 0],
        truth[:, ahead - 1], s[:, ahead - 1], (windows.window - 1 + rows.numpy()) / FPS, path,
        ahead=ahead, base_pose_ahead=base[:, ahead - 1], label=label, title=title,
    )  # fmt: skip
    return Path(path)
