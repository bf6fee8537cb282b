#!/usr/bin/env bash
# The main job on the embedded defaults: train the quick configuration on the default synthetic
# dataset (generated on first use) and the same configuration without a buffer (the reference its
# closed loop must beat), then evaluate it on the test subjects, in closed loop from the IMUs
# alone beside the truth buffer, against the references.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pinkp.train --config quick --out runs/quick "$@"
.venv/bin/python -m pinkp.train --config quick_no_buffer --out runs/quick_no_buffer "$@"
.venv/bin/python -m pinkp.evaluate --checkpoint runs/quick/best.pt --buffer truth refined \
  --no-buffer runs/quick_no_buffer/best.pt --json runs/quick/eval.json --plots runs/quick/plots
