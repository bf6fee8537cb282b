#!/usr/bin/env bash
# The main job on the embedded defaults: train the quick configuration on the default synthetic
# dataset (generated on first use), then evaluate it on the test subjects against the baselines.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pinkp.train --config quick --out runs/quick "$@"
.venv/bin/python -m pinkp.evaluate --checkpoint runs/quick/best.pt \
  --json runs/quick/eval.json --plots runs/quick/plots
