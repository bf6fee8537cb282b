"""Runs the comparison: trains every model of :data:`pinkp.experiments.models.MODELS` (a
finished one is not retrained, an interrupted one resumes), evaluates each on the test
subjects (truth buffer, and in closed loop with and without refinement),
times one inference per model, and collects everything into ``results.json``.

Per model, ``OUT/models/METHOD/`` holds the training run (``best.pt``, ``last.pt``,
``metrics.jsonl``, ``loss_curve.png``) and ``summary.json`` (its metrics, error curve,
parameter count, inference time, training and evaluation seconds), written once the model
is evaluated; a rerun reads it instead of evaluating again.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from pinkp.checkpoint import load_checkpoint, read_checkpoint
from pinkp.config import Config
from pinkp.dataset.windows import NETWORK_INPUTS, WindowDataset
from pinkp.device import pick_device
from pinkp.errors import InputError
from pinkp.evaluate import (
    BUFFERS,
    evaluate,
    evaluation_joints,
    evaluation_windows,
    reference_predictions,
)
from pinkp.experiments.models import (
    EVALUATED_BUFFERS,
    MODELS,
    REFERENCE_METHODS,
    model_config,
)
from pinkp.nets import WindowNet, parameter_count
from pinkp.train import Trainer


def train(config: Config, folder: Path, progress: bool) -> float:
    """Trains (or resumes, or skips a finished) run in ``folder``; its seconds this time."""
    last = folder / "last.pt"
    if last.is_file():
        state = read_checkpoint(last)
        if state["config"] != config.as_dict():
            raise InputError(
                f"{folder} holds a model trained with another configuration (another preset, "
                "data or budget): use another --out"
            )
        if state["epoch"] >= config.optim.epochs:
            return 0.0
    start = time.perf_counter()
    trainer = Trainer(config, folder, progress=progress)
    if last.is_file():
        trainer.resume()
    trainer.run()
    return time.perf_counter() - start


@torch.no_grad()
def error_curves(net: WindowNet, dataset: WindowDataset, batch_size: int = 1024) -> dict:
    """pMAE (deg) at every prediction step 1..K, over all test windows (each window's
    evaluation joints: lower body for locomotion, all for whole-body tasks), of ``net`` (key
    ``"net"``) and of the hold and constant-velocity baselines."""
    k = dataset.horizon
    masks = torch.stack([_joint_mask(dataset, task) for task in dataset.tasks])
    sums = {m: torch.zeros(k, dtype=torch.float64) for m in ("net", *REFERENCE_METHODS)}
    weight = 0.0
    for index in torch.arange(len(dataset)).split(batch_size):
        w = dataset[index]
        s, sdot = net(*(w[key] for key in NETWORK_INPUTS))
        mask = masks[w["task"]][:, None, :]  # (B, 1, n)
        references = reference_predictions(w["s_buffer"], w["sdot_buffer"], k)
        for method, (pred, _) in {"net": (s, sdot), **references}.items():
            err = ((pred - w["s"]).abs() * mask).sum(-1) / mask.sum(-1)
            sums[method] += err.sum(0).double()
        weight += len(index)
    return {m: [math.degrees(float(v) / weight) for v in total] for m, total in sums.items()}


def _joint_mask(dataset: WindowDataset, task: str) -> torch.Tensor:
    mask = torch.zeros(len(dataset.joints))
    mask[evaluation_joints(dataset, task)] = 1.0
    return mask


def inference_us(net: WindowNet, dataset: WindowDataset, repeats: int = 200) -> dict:
    """Median microseconds of one forward pass at batch 1 on one thread: torch eager, and
    for networks it packs the run-time's packed Rust network (float16 weights)."""
    from pinkp.runtime.network import pack, packable

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        w = dataset[torch.arange(1)]
        x = [w[key] for key in NETWORK_INPUTS]
        out = {"torch": _median_us(lambda: net(*x), repeats)}
        if packable(net):
            packed = pack(net)
            flat = [a[0].double().numpy().ravel() for a in x]
            out["packed"] = _median_us(lambda: packed.forward(*flat), repeats)
    finally:
        torch.set_num_threads(threads)
    return out


@torch.no_grad()
def _median_us(f, repeats: int, warmup: int = 20) -> float:
    for _ in range(warmup):
        f()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e6)


def evaluate_model(method: str, folder: Path, device) -> dict:
    """``summary.json`` of a trained model (computed once, then read), on the test subjects
    of the folders it was trained on."""
    path = folder / "summary.json"
    if path.is_file():
        return json.loads(path.read_text())
    start = time.perf_counter()
    net, state = load_checkpoint(folder / "best.pt", device)
    dataset = evaluation_windows(state, [Path(f) for f in state["datasets"]])
    buffers = BUFFERS if method == "pinkp" else EVALUATED_BUFFERS[MODELS[method][3]]
    result = evaluate(net, dataset, device, buffers, name=method)
    curves = error_curves(net.cpu(), dataset)
    summary = {
        "method": method,
        "tasks": result["tasks"],
        "ood": result["ood"],
        "fallbacks": result.get("fallbacks"),
        "curves": {method: curves["net"], **{m: curves[m] for m in REFERENCE_METHODS}},
        "params": parameter_count(net),
        "inference_us": inference_us(net, dataset),
        "windows": len(dataset),
        "epochs": state["config"]["optim"]["epochs"],  # evaluated once training finished
        "best_epoch": state["epoch"],
    }
    summary["eval_seconds"] = time.perf_counter() - start
    path.write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def run_experiments(
    preset: str,
    out: Path,
    folders: Sequence[Path] = (),
    methods: Sequence[str] = tuple(MODELS),
    optim: dict[str, int] | None = None,
    device: str = "auto",
    progress: bool = True,
) -> dict:
    """Trains and evaluates ``methods`` under ``preset`` into ``out``; returns the results
    (also written to ``out/results.json``)."""
    out.mkdir(parents=True, exist_ok=True)
    dev = pick_device(device)
    summaries, seconds = {}, {}
    for i, method in enumerate(methods, 1):
        config = model_config(preset, method, folders, optim)
        config.run.device = device
        folder = out / "models" / method
        print(f"[{i}/{len(methods)}] {method}: training -> {folder}", file=sys.stderr)
        trained = train(config, folder, progress)
        record = folder / "train_seconds.json"
        total = trained + (json.loads(record.read_text()) if record.is_file() else 0.0)
        record.write_text(json.dumps(total))
        print(f"[{i}/{len(methods)}] {method}: evaluating", file=sys.stderr)
        summaries[method] = evaluate_model(method, folder, dev)
        seconds[method] = total + summaries[method]["eval_seconds"]
    results = collect(preset, summaries, seconds)
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    return results


def collect(preset: str, summaries: dict[str, dict], seconds: dict[str, float]) -> dict:
    """``results.json`` from the models' summaries."""
    first = next(iter(summaries.values()))
    tasks: dict[str, dict] = {task: {} for task in first["tasks"]}
    curves = {}
    for method, summary in summaries.items():
        for task, metrics in summary["tasks"].items():
            tasks[task].update(metrics)
        curves[method] = summary["curves"][method]
    for reference in REFERENCE_METHODS:
        curves[reference] = first["curves"][reference]
        for task in tasks:  # the references last, after the learned models
            tasks[task][reference] = tasks[task].pop(reference)
    return {
        "preset": preset,
        "minutes": sum(seconds.values()) / 60.0,
        "minutes_per_model": {m: s / 60.0 for m, s in seconds.items()},
        "params": {m: s["params"] for m, s in summaries.items()},
        "inference_us": {m: s["inference_us"] for m, s in summaries.items()},
        "epochs": {m: s["epochs"] for m, s in summaries.items()},
        "best_epoch": {m: s["best_epoch"] for m, s in summaries.items()},
        "windows": first["windows"],
        "fallbacks": {
            m: s["fallbacks"] for m, s in summaries.items() if s["fallbacks"] is not None
        },
        "ood": first["ood"],
        "tasks": tasks,
        "curves": curves,
    }
