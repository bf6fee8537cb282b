"""The checkpoint format, shared by training, evaluation, the experiments and the run-time
stream.

A checkpoint is one ``torch.save`` dict that loads with ``torch.load(path, weights_only=True)``
and describes itself: ``format``, the weights, the run's config (which names the network's
kind and sizes), the joint, IMU and physics-link lists, the normalisation statistics, the
dataset folders (absolute) and the subjects' URDF hashes. Training adds its optimiser,
scheduler, epoch and history so that ``--resume`` continues exactly.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import nn

from pinkp.config import Config
from pinkp.errors import InputError
from pinkp.nets import build_network
from pinkp.normalization import Normalization, held_posture

if TYPE_CHECKING:  # the dataset layer is not loaded to read a checkpoint
    from pinkp.dataset.windows import WindowDataset

FORMAT = "pinkp-checkpoint/1"


def describe(
    config: Config,
    dataset: WindowDataset,
    folders: Sequence[Path],
    urdf_sha256: Mapping[str, str],
) -> dict:
    """The self-describing part of a checkpoint of a network trained with ``config`` on
    ``dataset`` (read from ``folders``, whose subjects' URDFs have the hashes ``urdf_sha256``)."""
    return {
        "format": FORMAT,
        "config": config.as_dict(),
        "joints": list(dataset.joints),
        "imu_links": list(dataset.imu_links),
        "links": list(dataset.links),
        "normalization": dataset.normalization.as_dict(),
        "held_joints": held_posture(dataset.statistics, dataset.joints),
        "urdf_sha256": dict(urdf_sha256),
        "datasets": [str(Path(f).resolve()) for f in folders],
    }


def save_checkpoint(path: Path, state: dict) -> None:
    """Writes ``state`` atomically: a kill never leaves a half-written checkpoint."""
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def read_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict:
    """The checkpoint dict at ``path`` (``weights_only``), checked to be one of ours."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"no checkpoint {path}")
    state = torch.load(path, weights_only=True, map_location=device)
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise InputError(f"{path} is not a pinkp checkpoint")
    # Written before closed-loop training existed: it was trained without (the default now
    # trains with it), so say so rather than let the default speak for it.
    state["config"].get("data", {}).setdefault("closed_loop_fraction", 0.0)
    # Written before the rollouts took turns: every sequence was rolled out every epoch.
    state["config"].get("data", {}).setdefault("closed_loop_period", 1)
    # Written before the refinement solved the context joints: it held them.
    state["config"].get("data", {}).setdefault("refine_context", False)
    # Likewise for the closed-loop flag input (pinkp.nets.base) and the motion gate
    # (pinkp.nets.pinkp): their weights are not there.
    for key in ("buffer_source", "motion_gate"):
        state["config"].get("model", {}).setdefault(key, False)
    # Written before the buffer could be an input only: its network predicted offsets from it.
    state["config"].get("model", {}).setdefault("residual", True)
    return state


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[nn.Module, dict]:
    """The network of a checkpoint (in eval mode, on ``device``) and the checkpoint dict."""
    state = read_checkpoint(path, device)
    config = Config.from_dict(state["config"])
    normalization = Normalization.from_dict(state["normalization"])
    net = build_network(config, state["joints"], normalization, len(state["imu_links"]))
    net.load_state_dict(state["weights"])
    net.held_joints = dict(state.get("held_joints", {}))
    net.refine_context = config.data.refine_context
    return net.to(device).eval(), state


def checkpoint_folders(state: dict) -> list[Path]:
    """The dataset folders a checkpoint was trained on."""
    if "datasets" in state:
        return [Path(f) for f in state["datasets"]]
    return [Path(state["dataset"])]  # checkpoints written before several folders
