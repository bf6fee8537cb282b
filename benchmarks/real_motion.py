"""How well checkpoints transfer to real motion, side by side on the same windows:
``python benchmarks/real_motion.py --checkpoint LABEL=PATH [...] [--markdown README.md]``.

The real recordings of ``../shared/mocap`` are imported once (``runs/data/``, with the same
commands as the README): Bandai Namco dataset 1 walking (walk, walk-back, walk-left,
walk-right) split by style, so the test styles (one actor's childish, chimpira and old walks)
are never trained on by ``configs/mixed.toml``; and GAMES-105 (another lab, skeleton and
person; all test). Each checkpoint is evaluated on their test windows with the truth buffer
(as ``python -m pinkp.evaluate``): pMAE at t = 30 per task next to holding the last state,
and the mean over the locomotion tasks. ``--markdown FILE`` writes the table into FILE
between the markers ``<!-- real_motion:start -->`` and ``<!-- real_motion:end -->``.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import torch

from pinkp.config import Config
from pinkp.data.importer import import_recordings
from pinkp.data.schema import MANIFEST
from pinkp.data.windows import WindowDataset
from pinkp.evaluate import evaluate, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
MOCAP = ROOT.parent / "shared" / "mocap"
DATA = ROOT / "runs" / "data"
IMPORTS = {
    "bandai1_walks": dict(
        files=sorted((MOCAP / "bandai1").glob("dataset-1_walk*.bvh")),
        task_from_name=r"dataset-1_(?P<task>[a-z-]+)_",
        subject_from_name=r"dataset-1_[a-z-]+_(?P<subject>[a-z-]+)_",
        split="subject",
    ),
    "games105": dict(
        files=sorted((MOCAP / "games105").glob("*.bvh")),
        task_from_name=r"^(?P<task>walk|run|idle)",
        subject="games105",
        split="test",
    ),
}
START, END = "<!-- real_motion:start -->", "<!-- real_motion:end -->"


def ensure_imports() -> dict[str, Path]:
    folders = {}
    for name, options in IMPORTS.items():
        folder = DATA / name
        if not (folder / MANIFEST).is_file():
            options = dict(options)
            import_recordings("bvh", options.pop("files"), folder, progress=False, **options)
        folders[name] = folder
    return folders


def pmae30(checkpoint: Path, folder: Path) -> tuple[dict[str, dict[str, float]], set[str]]:
    """``{task: {"pinkp": x, "hold": x}}`` on ``folder``'s test windows, and its locomotion
    tasks."""
    net, state = load_checkpoint(checkpoint)
    config = Config.from_dict(state["config"])
    dataset = WindowDataset(
        folder, "test", state["joints"], state["imu_links"], state["links"],
        window=config.data.window, horizon=config.data.horizon, stride=config.data.eval_stride,
    )  # fmt: skip
    result = evaluate(net, dataset, torch.device("cpu"))["tasks"]
    return {
        task: {m: methods[m]["pMAE"]["30"] for m in ("pinkp", "hold")}
        for task, methods in result.items()
    }, set(dataset.locomotion_tasks)


def table(checkpoints: dict[str, Path], folders: dict[str, Path]) -> str:
    labels = list(checkpoints)
    head = "| recordings | task | hold | " + " | ".join(labels) + " |"
    lines = [head, "|" + "---|" * (3 + len(labels))]
    for name, folder in folders.items():
        results = {label: pmae30(path, folder) for label, path in checkpoints.items()}
        first, locomotion = results[labels[0]]
        tasks = sorted(first)
        for task in tasks:
            hold = first[task]["hold"]
            cells = [_cell(results[label][0][task]["pinkp"], hold) for label in labels]
            lines.append(f"| {name} | {task} | {hold:.2f} | " + " | ".join(cells) + " |")
        moving = [t for t in tasks if t in locomotion]
        if moving:
            hold = sum(first[t]["hold"] for t in moving) / len(moving)
            cells = [
                _cell(sum(results[label][0][t]["pinkp"] for t in moving) / len(moving), hold)
                for label in labels
            ]
            lines.append(
                f"| {name} | **locomotion mean** | {hold:.2f} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


def _cell(value: float, hold: float) -> str:
    return f"{value:.2f} ({100 * (value / hold - 1):+.0f} %)"


def write_block(path: Path, text: str) -> None:
    readme = path.read_text()
    block = f"{START}\n{text}\n{END}"
    pattern = re.compile(re.escape(START) + ".*?" + re.escape(END), re.S)
    if not pattern.search(readme):
        raise SystemExit(f"{path} has no {START} ... {END} block")
    path.write_text(pattern.sub(lambda _: block, readme))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--checkpoint", action="append", required=True, metavar="LABEL=PATH",
        help="a checkpoint to evaluate, with its column label (repeatable)",
    )  # fmt: skip
    parser.add_argument("--markdown", type=Path, help="write the table into this file's block")
    args = parser.parse_args(argv)
    checkpoints = {}
    for item in args.checkpoint:
        label, _, path = item.partition("=")
        if not path:
            parser.error(f"--checkpoint takes LABEL=PATH, got {item!r}")
        checkpoints[label] = Path(path)
    text = table(checkpoints, ensure_imports())
    print("pMAE (deg) at t = 30, test windows, truth buffer; in brackets: change vs hold")
    print(text)
    if args.markdown:
        write_block(args.markdown, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
