"""Regenerates the sample recording committed under ``data/sample/``:
``python scripts/make_sample.py [--out DIR]``.

A few seconds made by the project's synthesizer (:func:`pinkp.synth.generate.generate`, seed
0, the default IMU noise), a dataset folder like any other (docs/design.md §4): one test subject
with 4 s of a locomotion task and 4 s of a whole-body task, enough to replay through the online loop
and to evaluate (a window and horizon span 70 frames), and one training subject with 1 s per
task, there only because a dataset's normalisation statistics come from its training split.
There is no validation subject, so the sample cannot be trained on: every frame costs about
5 kB (619 float64 columns, which barely compress). The same code and library versions give
byte-identical files; rerun it whenever the generator changes (``GENERATOR_VERSION``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pinkp.synth.generate import generate

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample"
TASKS = ("forward_walking_normal", "forward_walking_waving_arms")


def make_sample(out: Path = SAMPLE) -> Path:
    """Writes the sample dataset folder into ``out`` (replacing a dataset there)."""
    return generate(
        out,
        train_subjects=1,
        minutes_per_task=1 / 60,
        seed=0,
        val_subjects=0,
        test_subjects=1,
        eval_minutes_per_task=4 / 60,
        tasks=TASKS,
        progress=False,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=SAMPLE, help="default: data/sample")
    out = make_sample(parser.parse_args().out)
    total = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"wrote {out} ({total / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
