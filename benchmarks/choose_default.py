"""Which configuration is the default: its closed loop on a validation split of real recordings.

``python benchmarks/choose_default.py --candidate LABEL=CHECKPOINT [...] --data DIR
[--no-buffer CHECKPOINT] [--split val] [--context] [--json OUT] [--markdown docs/results.md
[--markdown-block NAME]]``

Each candidate runs the closed loop from the IMUs alone (refined, as ``Stream``) on the
``--split`` windows (default ``val``: styles or actors held out of training and never the test
ones, which the results tables use) of ``--data``; the table gives pMAE (deg) at t = 1 (the
current-state estimate) and t = 30 per content label, and their means, beside the network
trained without a buffer. The candidate with the lower mean at t = 30 wins. ``--context``:
each candidate runs twice, as its checkpoint's ``[data] refine_context`` says and with it
flipped (``LABEL, context joints`` / ``LABEL, held joints``: the refinement solving the joints
the network does not predict, or holding them). ``--markdown FILE`` writes the table into
FILE's ``<!-- choose_default -->`` block (``--markdown-block``: another).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from pinkp.checkpoint import load_checkpoint
from pinkp.evaluate import evaluate, evaluation_windows
from pinkp.markdown import publish

STEPS = ("1", "30")


def closed_loop(
    checkpoint: Path, data: Path, split: str, no_buffer: Path | None, context: bool | None = None
) -> dict:
    """``evaluate``'s result with the refined closed loop (and the no-buffer reference);
    ``context``: the refinement's context joints solved or held (None: as trained)."""
    net, state = load_checkpoint(checkpoint)
    if context is not None:
        net.refine_context = context
    reference = load_checkpoint(no_buffer)[0] if no_buffer else None
    windows = evaluation_windows(state, [data], split=split)
    return evaluate(net, windows, torch.device("cpu"), ("refined",), no_buffer=reference)


def table(results: dict[str, dict]) -> tuple[str, str]:
    """The Markdown table (rows: content labels and the mean; columns: each candidate's loop,
    then the no-buffer network, at t = 1 and 30) and the winner's label."""
    labels = list(results)
    first = results[labels[0]]["tasks"]
    columns = [(label, "pinkp_refined") for label in labels]
    if "no_buffer" in next(iter(first.values())):
        columns.append((labels[0], "no_buffer"))
    heads = [
        f"{'no buffer' if method == 'no_buffer' else label} t={t}"
        for label, method in columns
        for t in STEPS
    ]
    lines = ["| content | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    means = {}
    for task in [*first, "**mean**"]:
        cells = []
        for label, method in columns:
            for t in STEPS:
                if task == "**mean**":
                    tasks = results[label]["tasks"].values()
                    value = float(np.mean([m[method]["pMAE"][t] for m in tasks]))
                    means[label, method, t] = value
                else:
                    value = results[label]["tasks"][task][method]["pMAE"][t]
                cells.append(f"{value:.2f}")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    winner = min(labels, key=lambda label: means[label, "pinkp_refined", "30"])
    return "\n".join(lines), winner


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidate", action="append", required=True, metavar="LABEL=PATH")
    parser.add_argument("--data", type=Path, required=True, help="a dataset folder")
    parser.add_argument("--split", choices=("val", "test"), default="val")
    parser.add_argument("--no-buffer", type=Path, default=None, metavar="CHECKPOINT")
    parser.add_argument("--context", action="store_true", help="also flip refine_context")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--markdown-block", default="choose_default", metavar="NAME")
    args = parser.parse_args(argv)
    candidates = {}
    for item in args.candidate:
        label, _, path = item.partition("=")
        if not path:
            parser.error(f"--candidate takes LABEL=PATH, got {item!r}")
        candidates[label] = Path(path)
    missing = [p for p in (*candidates.values(), args.no_buffer) if p and not p.is_file()]
    if missing:
        print(f"no checkpoint {missing[0]}", file=sys.stderr)
        return 2
    runs = {label: (path, None) for label, path in candidates.items()}
    if args.context:
        runs = {}
        for label, path in candidates.items():
            trained = load_checkpoint(path)[0].refine_context
            for context in (trained, not trained):
                runs[f"{label}, {'context' if context else 'held'} joints"] = (path, context)
    results = {
        label: closed_loop(path, args.data, args.split, args.no_buffer, context)
        for label, (path, context) in runs.items()
    }
    text, winner = table(results)
    text = (
        f"Closed loop from the IMUs alone (refined), pMAE (deg), `{args.data.name}` "
        f"{args.split} split; the lower mean at t = 30 wins: **{winner}**. Written by "
        "`benchmarks/choose_default.py --markdown docs/results.md`.\n\n" + text
    )
    publish(text, results, args.markdown_block, args.json, args.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
