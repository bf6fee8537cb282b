"""``python -m pinkp.experiments --preset quick|paper [--data DIR ...] --out DIR``
(``--report DIR``: rewrite DIR/report.md and its figures from DIR/results.json)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pinkp.checkpoint import load_checkpoint
from pinkp.errors import PinkpError
from pinkp.evaluate import evaluation_windows
from pinkp.experiments import figures
from pinkp.experiments.models import MODELS, PRESETS
from pinkp.experiments.report import summary_table, write_report
from pinkp.experiments.run import run_experiments
from pinkp.markdown import write_block


def write_outputs(
    results: dict, out: Path, markdown: Path | None = None, block: str = "experiments"
) -> None:
    """report.md and the figures that come from results.json; with ``markdown``, the summary
    tables into that file's ``<!-- BLOCK -->`` block."""
    (out / "figures").mkdir(parents=True, exist_ok=True)
    figures.error_vs_step(results, out / "figures" / "error_vs_step.png")
    figures.buffer_ablation(results, out / "figures" / "buffer_ablation.png")
    (out / "report.md").write_text(write_report(results) + "\n")
    if markdown:
        write_block(markdown, block, summary_table(results))


def write_trajectories(out: Path, methods: list[str]) -> None:
    nets, dataset = {}, None
    for method in methods:
        net, state = load_checkpoint(out / "models" / method / "best.pt")
        nets[method] = net
        if dataset is None:
            dataset = evaluation_windows(state, [Path(f) for f in state["datasets"]])
    figures.trajectories(nets, dataset, out / "figures")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pinkp.experiments",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--preset", choices=list(PRESETS), default="quick")
    parser.add_argument(
        "--data", type=Path, nargs="+", default=(), metavar="DIR",
        help="dataset folder(s) instead of the default synthetic dataset",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=None, help="default: runs/experiments_PRESET")
    parser.add_argument(
        "--methods", nargs="+", choices=list(MODELS), default=list(MODELS),
        help="a subset of the models (default: all)",
    )  # fmt: skip
    parser.add_argument(
        "--epochs", type=int, default=None, help="override the preset's epochs (smoke runs)"
    )
    parser.add_argument(
        "--max-steps", type=int, default=None, help="cap the steps per epoch (smoke runs)"
    )
    parser.add_argument("--device", default="auto")
    parser.add_argument(
        "--report", type=Path, default=None, metavar="DIR",
        help="only rewrite DIR/report.md and figures from DIR/results.json",
    )  # fmt: skip
    parser.add_argument(
        "--markdown", type=Path, default=None,
        help="write the summary table into this Markdown file's <!-- experiments --> block",
    )  # fmt: skip
    parser.add_argument(
        "--markdown-block", default="experiments", metavar="NAME",
        help="the block --markdown writes (default: experiments)",
    )  # fmt: skip
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.report:
            path = args.report / "results.json"
            if not path.is_file():
                raise PinkpError(f"no {path}")
            results = json.loads(path.read_text())
            write_outputs(results, args.report, args.markdown, args.markdown_block)
            print(f"wrote {args.report / 'report.md'}")
            return 0
        optim = {}
        if args.epochs:
            optim["epochs"] = args.epochs
        if args.max_steps:
            optim["max_steps_per_epoch"] = args.max_steps
        out = args.out or Path("runs") / f"experiments_{args.preset}"
        results = run_experiments(
            args.preset, out, args.data, args.methods, optim, args.device, not args.no_progress
        )
        write_outputs(results, out, args.markdown, args.markdown_block)
        write_trajectories(out, args.methods)
        print(f"wrote {out / 'report.md'} ({results['minutes']:.1f} minutes)")
    except (PinkpError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
