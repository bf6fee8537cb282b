#!/usr/bin/env bash
# The main job on the embedded defaults (for now: the kinematics demo on the 66-DoF fixture).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pinkp.demo "$@"
