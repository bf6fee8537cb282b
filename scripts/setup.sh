#!/usr/bin/env bash
# Creates .venv (if missing), installs the Python dependencies declared in pyproject.toml
# (with the test extras) and builds the Rust extension into it. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip "maturin>=1.9.4,<2"
# maturin installs the [project] dependencies and the extras, then the extension (release build).
VIRTUAL_ENV="$PWD/.venv" .venv/bin/maturin develop --release --extras "${PINKP_EXTRAS:-test}" -q
