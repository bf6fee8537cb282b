#!/usr/bin/env bash
# Every check CI runs: formatting, lints, Rust tests and Python tests.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo fmt --all -- --check
cargo clippy --all-targets --all-features -- -D warnings
.venv/bin/ruff check python tests benchmarks
.venv/bin/ruff format --check python tests benchmarks
cargo test --workspace
.venv/bin/python -m pytest -q
