"""The paper's comparison in one command (issue 10):
``python -m pinkp.experiments --preset quick|paper [--data DIR ...] --out DIR``.

Trains PINKP, its physics ablations and the LSTM, TCN and TIP-style baselines with the same
data, optimiser and budget (:mod:`pinkp.experiments.models`), evaluates each on the test
subjects — joint- and link-space metrics at t = 1/30/60, every model also in closed loop
with and without refinement — and writes ``DIR/results.json``, ``DIR/report.md``
(:mod:`pinkp.experiments.report`, regenerated from ``results.json`` alone with ``--report``)
and ``DIR/figures/`` (:mod:`pinkp.experiments.figures`). Runs resume
(:mod:`pinkp.experiments.run`): a finished model is neither retrained nor re-evaluated.
"""

from pinkp.experiments.models import MODELS, PRESETS, model_config
from pinkp.experiments.report import write_report
from pinkp.experiments.run import run_experiments

__all__ = ["MODELS", "PRESETS", "model_config", "run_experiments", "write_report"]
