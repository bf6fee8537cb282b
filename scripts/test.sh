#!/usr/bin/env bash
# Every check CI runs: formatting, lints, Rust tests, Python tests, then the installed wheel.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo fmt --all -- --check
cargo clippy --all-targets --all-features -- -D warnings
.venv/bin/ruff check python tests benchmarks scripts
.venv/bin/ruff format --check python tests benchmarks scripts
cargo test --workspace
.venv/bin/python -m pytest -q
.venv/bin/python -m pytest -q -m wheel tests/test_wheel.py
