"""The package's one direction of dependency (docs/design.md §1), checked on a fresh
interpreter: the run time, the networks and the checkpoint load neither the dataset layer
(polars) nor the synthesiser, the IMU simulator or the importers, and nothing imports a helper
from the training loop."""

from __future__ import annotations

import ast
import json
import subprocess
import sys

import pytest
from conftest import ROOT

#: Modules no light-weight consumer may load: the dataset layer and what builds datasets.
HEAVY = ("polars", "pinkp.dataset", "pinkp.synth", "pinkp.mocap", "pinkp.train")


def _loaded(module: str) -> list[str]:
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize(
    "module",
    [
        "pinkp.runtime",
        "pinkp.runtime.calibration",
        "pinkp.runtime.live",
        "pinkp.nets",
        "pinkp.checkpoint",
    ],
)
def test_light_modules_load_no_dataset_layer(module):
    heavy = [m for m in _loaded(module) if m.split(".")[0] in HEAVY or m.startswith(HEAVY)]
    assert heavy == [], f"importing {module} loads {heavy}"


def test_reading_a_recording_loads_polars_on_demand():
    assert "polars" in _loaded("pinkp.runtime.replay")


def _imports(path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, [alias.name for alias in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, []


def test_the_training_loop_lends_no_helpers():
    """Only the Trainer itself may be imported from ``pinkp.train`` (the experiments run it)."""
    offenders = []
    for path in [*(ROOT / "python").rglob("*.py"), *(ROOT / "benchmarks").glob("*.py")]:
        for module, names in _imports(path):
            if module == "pinkp.train" and set(names) - {"Trainer", "main"}:
                offenders.append(f"{path.relative_to(ROOT)}: {names}")
    assert offenders == []


def test_the_run_time_imports_neither_synthesiser_nor_dataset():
    offenders = [
        f"{path.relative_to(ROOT)}: {module}"
        for path in (ROOT / "python" / "pinkp" / "runtime").glob("*.py")
        if path.name not in ("replay.py", "run.py")  # read and write files, on demand
        for module, _ in _imports(path)
        if module.startswith(("pinkp.synth", "pinkp.mocap", "pinkp.dataset", "polars"))
    ]
    assert offenders == []
