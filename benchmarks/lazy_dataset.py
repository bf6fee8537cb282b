"""Training from a dataset larger than memory: ``python benchmarks/lazy_dataset.py [--data DIR]
[--scale 10] [--minutes 2] [--replicate] [--steps 200] [--chunk 20] [--workers N]
[--json OUT] [--markdown FILE]``; a smoke run: ``--scale 1 --minutes 0.25 --steps 20``.

The quick config's training with two loaders:

(a) the in-memory loader (``WindowDataset``, every frame in whole-dataset tensors) on the
    default synthetic dataset (``pinkp.synth.generate.ensure_default_dataset``: 4 training
    subjects x 7 tasks x 2 min, 1 validation and 2 test subjects x 7 tasks x 1 min, 60 Hz);
(b) the lazy loader (``WindowDataset(..., lazy=True)``, :mod:`pinkp.dataset.lazy`: windows
    read from a per-sequence cache on disk) on a dataset ``--scale`` times the default's
    subjects (10: 40 training, 10 validation, 20 test subjects; ``--minutes`` per training
    task, half that per evaluation task), synthesised into ``--data`` (default
    ``~/.cache/pinkp/datasets/ten_x`` for scale 10) unless it is already there (a dataset
    there that this script did not make is refused, not replaced). ``--data`` naming the
    default dataset runs both loaders on it: the loader's own cost, on the same data.
    ``--replicate``: instead of synthesising, the default dataset's subjects repeated
    ``--scale`` times under new names, their files symbolic links to the default's
    (:func:`replicate`; default folder ``~/.cache/pinkp/datasets/replicated_<scale>x``): the
    loader's work is that of a dataset of that size — each sequence its own file, its own
    cache file — made in seconds instead of hours.

Memory: each loader in a fresh subprocess, so that its peak is its own, builds a
:class:`pinkp.train.Trainer` (its training and validation sets; construction timed apart,
including the lazy cache's conversion where it is missing; a second lazy construction
afterwards times its reuse) and trains ``--steps`` steps of one epoch (``Trainer.train_epoch``
with ``max_steps_per_epoch``). Peak RSS is the child's ``VmHWM`` (``/proc/self/status``), over
its whole life and over the training steps alone (after ``clear_refs``; ``ru_maxrss`` where
``/proc`` is missing).

Throughput: on a machine that other work shares, two runs one after the other measure the
machine as much as the loaders, so one more subprocess holds three trainers — (a), (b), and the
lazy loader on the default dataset (the loader's own cost, apart from what the larger dataset
changes: more subjects per batch for the physics losses and the still postures) — and trains
them in turns of ``--chunk`` steps (each turn on new batches) until each has trained
``--steps``. Windows per second = batch size / the median iteration (gather, augmentation,
forward, backward, optimiser); the median batch gather is reported beside it.

``closed_loop_fraction = 0`` in both: with it the trainer runs every training sequence in
closed loop before each epoch from the second on (``Trainer.roll_out``), work over the
sequences that is neither the loader's nor part of the first epoch's steps timed here, and
whose cost grows with the dataset whatever the loader. The bars (issue 30): the lazy loader's
peak RSS on the larger dataset at most 1.3x the in-memory loader's on the default one, its
throughput at least 0.8x.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RSS_BAR, THROUGHPUT_BAR = 1.3, 0.8
DEFAULT = {"train": 4, "val": 1, "test": 2}


def default_data(scale: float) -> Path:
    name = "ten_x" if scale == 10 else f"scale_{scale:g}x"
    return Path.home() / ".cache" / "pinkp" / "datasets" / name


def subject_counts(scale: float) -> dict[str, int]:
    """The scaled dataset's subjects per split (at least one in each)."""
    return {split: max(1, round(n * scale)) for split, n in DEFAULT.items()}


def ensure_scaled(folder: Path, scale: float, minutes: float, workers: int | None) -> Path:
    """The dataset of :func:`subject_counts` at ``folder``, synthesised unless a dataset of
    that many subjects and minutes by the current generator is there already."""
    from pinkp.dataset import schema
    from pinkp.errors import DatasetError, DatasetNotFoundError
    from pinkp.synth.generate import GENERATOR_VERSION, generate

    counts = subject_counts(scale)
    wanted = {"generator_version": GENERATOR_VERSION, "counts": counts, "minutes": minutes}
    try:
        manifest = schema.read_manifest(folder)
        have = {
            "generator_version": manifest.get("generator_version"),
            "counts": {
                split: sum(1 for s in manifest["subjects"] if s["split"] == split)
                for split in counts
            },
            "minutes": manifest.get("benchmark_minutes_per_task"),
        }
    except (DatasetNotFoundError, DatasetError, KeyError):
        have = None
    if have == wanted:
        return folder
    if have is not None and have["minutes"] is None:
        # A dataset this benchmark did not make (generate would replace it): not ours to touch.
        raise SystemExit(
            f"{folder} holds a dataset that benchmarks/lazy_dataset.py did not synthesise: "
            "name another --data folder"
        )
    options = {}
    if "workers" in inspect.signature(generate).parameters:
        options["workers"] = workers
    print(f"synthesising {counts} subjects, {minutes} min per task, into {folder}", file=sys.stderr)
    generate(
        folder,
        train_subjects=counts["train"],
        minutes_per_task=minutes,
        seed=1,
        val_subjects=counts["val"],
        test_subjects=counts["test"],
        eval_minutes_per_task=minutes / 2,
        **options,
    )
    manifest = schema.read_manifest(folder)
    manifest["benchmark_minutes_per_task"] = minutes  # what the reuse check compares
    schema.write_manifest(folder, manifest)
    return folder


def replicate(default: Path, folder: Path, copies: int) -> Path:
    """A dataset of ``copies`` times the default dataset's subjects without synthesising: each
    subject ``S`` repeated as ``S-r0``, ``S-r1``, ... in its split, their URDFs and sequence
    files symbolic links to the default's, so every sequence is a file of its own to the
    loader (its own cache file, its own reads), in seconds instead of an hour of synthesis.
    The statistics are the default's (equal data), their counts scaled."""
    import shutil

    from pinkp.dataset import schema
    from pinkp.errors import DatasetError, DatasetNotFoundError

    try:
        if schema.read_manifest(folder).get("benchmark_replicated") == copies:
            return folder
        if "benchmark_replicated" not in schema.read_manifest(folder):
            raise SystemExit(f"{folder} holds a dataset this script did not make: name another")
    except (DatasetNotFoundError, DatasetError):
        pass
    staging = folder.with_name(folder.name + ".partial")
    shutil.rmtree(staging, ignore_errors=True)
    (staging / "urdf").mkdir(parents=True)
    manifest = schema.read_manifest(default)
    subjects, sequences = [], []
    for copy in range(copies):
        names = {s["name"]: f"{s['name']}-r{copy}" for s in manifest["subjects"]}
        for subject in manifest["subjects"]:
            name = names[subject["name"]]
            (staging / "urdf" / f"{name}.urdf").symlink_to((default / subject["urdf"]).resolve())
            subjects.append(subject | {"name": name, "urdf": f"urdf/{name}.urdf"})
        for record in manifest["sequences"]:
            file = f"{names[record['subject']]}_{record['task']}.parquet"
            (staging / file).symlink_to((default / record["file"]).resolve())
            sequences.append(record | {"file": file, "subject": names[record["subject"]]})
    manifest |= {"subjects": subjects, "sequences": sequences, "benchmark_replicated": copies}
    schema.write_manifest(staging, manifest)
    stats = json.loads((default / "normalization.json").read_text())
    for column in stats.values():
        column["count"] *= copies
    (staging / "normalization.json").write_text(json.dumps(stats, indent=1, sort_keys=True))
    if folder.exists():
        shutil.rmtree(folder)
    staging.rename(folder)
    return folder


def dataset_frames(folder: Path) -> dict[str, int]:
    from pinkp.dataset import schema

    manifest = schema.read_manifest(folder)
    out = {split: 0 for split in DEFAULT}
    for record in schema.sequences(manifest):
        out[record["split"]] += int(record["frames"])
    return out


# -- the measured child -------------------------------------------------------------------------


def _status_kb(key: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def _peak_mib() -> float:
    hwm = _status_kb("VmHWM")
    if hwm is not None:
        return hwm / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _reset_peak() -> bool:
    """Resets VmHWM to the current RSS (Linux ``clear_refs``); whether it could."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


class _Marked:
    """A dataset that notes the time of each gather, otherwise the dataset itself."""

    def __init__(self, dataset, marks: list[float]):
        self._dataset, self._marks = dataset, marks

    def __getitem__(self, index):
        self._marks.append(time.perf_counter())
        return self._dataset[index]

    def __len__(self) -> int:
        return len(self._dataset)

    def __getattr__(self, name: str):
        return getattr(self._dataset, name)


def build_trainer(folder: str, lazy: bool, steps: int):
    """A Trainer of the quick config (``closed_loop_fraction = 0``, ``steps`` steps per epoch)
    on ``folder`` (``""``: the default dataset) with the in-memory or the lazy loader, and the
    seconds its datasets took to build."""
    import pinkp.train
    from pinkp.config import Config
    from pinkp.dataset.windows import WindowDataset

    config = Config.load(None)
    config.data.folder = folder
    config.data.closed_loop_fraction = 0.0
    config.data.lazy = lazy
    config.optim.max_steps_per_epoch = steps
    seconds = [0.0]

    def dataset(*args, **kwargs) -> WindowDataset:
        # The trainer's datasets, training and validation, with the config's loader whether
        # or not the trainer passes it (setdefault: where it does, the same value).
        kwargs.setdefault("lazy", config.data.lazy)
        t0 = time.perf_counter()
        out = WindowDataset(*args, **kwargs)
        seconds[0] += time.perf_counter() - t0
        return out

    real, pinkp.train.WindowDataset = pinkp.train.WindowDataset, dataset
    try:
        trainer = pinkp.train.Trainer(config, Path(tempfile.mkdtemp()), progress=False)
    finally:
        pinkp.train.WindowDataset = real
    return trainer, seconds[0]


def timed_epoch(trainer, epoch: int) -> tuple[list[float], list[float]]:
    """Trains one epoch of ``max_steps_per_epoch`` steps on epoch ``epoch``'s batches; each
    iteration's seconds (from one gather to the next: gather, augmentation, step) and each
    gather's."""
    import numpy as np

    marks: list[float] = []
    gathers: list[float] = []
    train_set = trainer.train_set

    class Gathers(_Marked):
        def __getitem__(self, index):
            t0 = time.perf_counter()
            out = super().__getitem__(index)
            gathers.append(time.perf_counter() - t0)
            return out

    trainer.train_set, trainer.epoch = Gathers(train_set, marks), epoch
    try:
        trainer.train_epoch()
        end = time.perf_counter()
    finally:
        trainer.train_set = train_set
    return list(np.diff([*marks, end])), gathers


def child(folder: str, lazy: bool, steps: int) -> dict:
    """Memory: builds a Trainer on ``folder`` with the in-memory or the lazy loader and trains
    ``steps`` steps in this fresh process; its peak RSS, construction and timings."""
    import numpy as np

    from pinkp.dataset.windows import WindowDataset

    t0 = time.perf_counter()
    trainer, datasets = build_trainer(folder, lazy, steps)
    result = {
        "lazy": lazy,
        "folder": str(trainer.folders[0]),
        "windows": len(trainer.train_set),
        "subjects": len(trainer.train_set.subjects),
        "val_windows": len(trainer.val_set),
        "construction_s": time.perf_counter() - t0,
        "datasets_s": datasets,
        "rss_after_construction_mib": (_status_kb("VmRSS") or 0) / 1024,
        "peak_construction_mib": _peak_mib(),
        "steps": steps,
    }
    reset = _reset_peak()
    iterations, gathers = timed_epoch(trainer, 0)
    result["peak_training_mib"] = _peak_mib() if reset else None
    result["median_step_s"] = float(np.median(iterations))
    result["gather_ms"] = 1000 * float(np.median(gathers))
    if lazy:
        t0 = time.perf_counter()
        d, ds = trainer.config.data, trainer.train_set
        WindowDataset(
            trainer.folders,
            "train",
            joints=ds.joints,
            imu_links=ds.imu_links,
            links=ds.links,
            window=d.window,
            horizon=d.horizon,
            stride=d.stride,
            lazy=True,
            progress=False,
        )
        result["reuse_construction_s"] = time.perf_counter() - t0
    # The peak over the child's life: that of its construction or, since the reset, training.
    result["peak_mib"] = max(result["peak_construction_mib"], _peak_mib())
    return result


#: The throughput runs, interleaved in one process: the bar's pair and, between them, the lazy
#: loader on the default dataset (the loader's own cost, apart from the larger dataset's).
THROUGHPUT_RUNS = ("memory", "lazy_default", "lazy")


def throughput_child(scaled: str, steps: int, chunk: int) -> dict:
    """Throughput: the in-memory loader on the default dataset, the lazy one on the default
    and on ``scaled``, each a Trainer in this one process, trained ``chunk`` steps in turn
    until each has trained ``steps`` (each chunk on new batches), so that the machine's other
    work falls on all alike; windows per second from each one's median iteration."""
    import numpy as np
    import torch

    folders = {"memory": ("", False), "lazy_default": ("", True), "lazy": (scaled, True)}
    trainers = {name: build_trainer(*folders[name], chunk)[0] for name in THROUGHPUT_RUNS}
    iterations = {name: [] for name in THROUGHPUT_RUNS}
    gathers = {name: [] for name in THROUGHPUT_RUNS}
    for epoch in range(-(-steps // chunk)):
        for name, trainer in trainers.items():
            times, gathered = timed_epoch(trainer, epoch)
            iterations[name] += times
            gathers[name] += gathered
    batch = trainers["memory"].config.optim.batch_size
    return {
        name: {
            "steps": len(iterations[name]),
            "subjects": len(trainers[name].train_set.subjects),
            "median_step_s": float(np.median(iterations[name])),
            "mean_step_s": float(np.mean(iterations[name])),
            "windows_per_s": batch / float(np.median(iterations[name])),
            "gather_ms": 1000 * float(np.median(gathers[name])),
            "batch_size": batch,
            "torch_threads": torch.get_num_threads(),
        }
        for name in THROUGHPUT_RUNS
    }


def run_child(*arguments: str) -> dict:
    """This script with ``arguments`` in a fresh Python process; the JSON it prints last."""
    command = [sys.executable, __file__, *arguments]
    done = subprocess.run(command, stdout=subprocess.PIPE, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"failed: {' '.join(command)}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- report -------------------------------------------------------------------------------------


def verdict(ok: bool) -> str:
    return "MET" if ok else "MISSED"


def markdown(r: dict) -> str:
    memory, lazy, speed = r["memory"], r["lazy"], r["throughput"]
    rows = [
        "| loader | dataset | frames (train / val / test) | training windows (subjects) "
        "| construction (s) | peak RSS (MiB) | peak RSS, training (MiB) | windows/s "
        "| gather (ms/batch) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, x, t, name, data in (
        ("in-memory", memory, speed["memory"], "default", "default"),
        ("lazy", None, speed["lazy_default"], "default", "default"),
        ("lazy", lazy, speed["lazy"], r["lazy_dataset"], "lazy"),
    ):
        frames = " / ".join(f"{r['frames'][data][s]:,}" for s in DEFAULT)
        cells = [label, name, frames]
        if x is None:  # measured for its throughput alone
            cells += [f"({t['subjects']})", "", "", ""]
        else:
            training = x["peak_training_mib"]
            cells += [
                f"{x['windows']:,} ({x['subjects']})",
                f"{x['construction_s']:.1f} (datasets {x['datasets_s']:.1f})",
                f"{x['peak_mib']:.0f}",
                f"{training:.0f}" if training else "n/a",
            ]
        cells += [f"{t['windows_per_s']:.0f}", f"{t['gather_ms']:.1f}"]
        rows.append("| " + " | ".join(cells) + " |")
    rss, ratio = r["rss_ratio"], r["throughput_ratio"]
    t = speed["memory"]
    rows += [
        "",
        f"Peak RSS, lazy / in-memory: {rss:.2f} (bar <= {RSS_BAR}: {verdict(rss <= RSS_BAR)}); "
        f"windows per second, lazy / in-memory: {ratio:.2f} (bar >= {THROUGHPUT_BAR}: "
        f"{verdict(ratio >= THROUGHPUT_BAR)}).",
        f"The quick config with `closed_loop_fraction = 0`, batch {t['batch_size']}, "
        f"{t['torch_threads']} torch threads on {os.cpu_count()} cores. Memory and "
        f"construction: one fresh process per loader, {memory['steps']} training steps. "
        f"Windows/s: the batch over the median iteration, the three trainers in one process "
        f"taking turns of {r['chunk']} steps ({t['steps']} each), so that the machine's other "
        "work falls on all alike; gather: the median batch's. The lazy construction includes "
        "converting its cache where it was missing; reusing it took "
        f"{lazy.get('reuse_construction_s', float('nan')):.1f} s (training set). Written by "
        "`benchmarks/lazy_dataset.py --markdown FILE`.",
    ]
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", type=Path, default=None, help="the scaled dataset's folder")
    parser.add_argument("--scale", type=float, default=10.0, help="subjects, x the default's")
    parser.add_argument(
        "--minutes", type=float, default=2.0, help="per training task (evaluation: half)"
    )
    parser.add_argument("--steps", type=int, default=200, help="training steps per run")
    parser.add_argument(
        "--chunk", type=int, default=20, help="steps per turn in the throughput runs"
    )
    parser.add_argument("--workers", type=int, default=None, help="synthesis processes")
    parser.add_argument(
        "--replicate",
        action="store_true",
        help="instead of synthesising, the default dataset's subjects repeated --scale times "
        "(their files linked)",
    )
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--child", choices=("memory", "lazy", "throughput"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if min(args.steps, args.chunk) < 1 or args.scale <= 0 or args.minutes <= 0:
        parser.error("--steps, --chunk, --scale and --minutes must be positive")
    folder = str(args.data) if args.data else ""  # none: the default dataset
    if args.child == "throughput":
        print(json.dumps(throughput_child(folder, args.steps, args.chunk)))
        return 0
    if args.child:
        print(json.dumps(child(folder, args.child == "lazy", args.steps)))
        return 0

    from pinkp.markdown import publish
    from pinkp.synth.generate import ensure_default_dataset

    default = ensure_default_dataset()
    if args.data and args.data.resolve() == default.resolve():
        # Both loaders on the same data: the loader's own cost, no dataset made.
        scaled, label = default, "default"
    elif args.replicate:
        if args.scale != int(args.scale):
            parser.error("--replicate needs a whole --scale")
        copies = int(args.scale)
        target = args.data or default_data(args.scale).with_name(f"replicated_{copies}x")
        scaled = replicate(default, target, copies)
        label = f"the default's subjects x {copies} (replicated)"
    else:
        scaled = ensure_scaled(
            args.data or default_data(args.scale), args.scale, args.minutes, args.workers
        )
        label = f"{args.scale:g}x subjects, {args.minutes:g} min/task"
    steps = ["--steps", str(args.steps)]
    # The lazy run first: it converts the cache, so the throughput runs read a ready one.
    lazy = run_child("--child", "lazy", "--data", str(scaled), *steps)
    memory = run_child("--child", "memory", *steps)
    speed = run_child(
        "--child", "throughput", "--data", str(scaled), *steps, "--chunk", str(args.chunk)
    )
    result = {
        "scale": args.scale,
        "minutes": args.minutes,
        "chunk": args.chunk,
        "lazy_dataset": label,
        "frames": {"default": dataset_frames(default), "lazy": dataset_frames(scaled)},
        "memory": memory,
        "lazy": lazy,
        "throughput": speed,
        "rss_ratio": lazy["peak_mib"] / memory["peak_mib"],
        "throughput_ratio": speed["lazy"]["windows_per_s"] / speed["memory"]["windows_per_s"],
    }
    result["rss_met"] = result["rss_ratio"] <= RSS_BAR
    result["throughput_met"] = result["throughput_ratio"] >= THROUGHPUT_BAR
    publish(markdown(result), result, "lazy_dataset", args.json, args.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
