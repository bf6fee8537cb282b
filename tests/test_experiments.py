"""``python -m pinkp.experiments`` end to end on a tiny dataset and budget: every model trains,
results.json has the documented schema, the report is regenerated from results.json alone,
and a rerun resumes without retraining."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ROOT

from pinkp.checkpoint import read_checkpoint
from pinkp.errors import InputError
from pinkp.evaluate import BUFFERS, evaluation_joints, evaluation_windows
from pinkp.experiments import MODELS, model_config, write_report
from pinkp.experiments.models import EVALUATED_BUFFERS
from pinkp.experiments.report import metric_table, not_best

STEPS = ("1", "30", "60")
METRICS = ("pMAE", "vMAE", "pRMSE", "oRMSE", "vRMSE_lin", "vRMSE_ang")


def _run(*args, timeout=900):
    cmd = [sys.executable, "-m", "pinkp.experiments", *map(str, args), "--no-progress"]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def experiment(clean_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("exp") / "out"
    done = _run("--data", clean_dataset, "--out", out, "--epochs", 1, "--max-steps", 2)
    assert done.returncode == 0, done.stderr[-3000:]
    return out


def test_results_schema_and_outputs(experiment):
    results = json.loads((experiment / "results.json").read_text())
    assert set(results["params"]) == set(MODELS)
    assert results["minutes"] > 0
    expected = set(MODELS) | {"hold", "constant_velocity"}
    for m, (_, _, _, buffer) in MODELS.items():
        modes = BUFFERS[1:] if m == "pinkp" else EVALUATED_BUFFERS[buffer][1:]
        expected |= {f"{m}_{mode}{own}" for mode in modes for own in ("", "_own_hold")}
    for task, methods in results["tasks"].items():
        assert set(methods) == expected, task
        for method, metrics in methods.items():
            for metric in METRICS:
                assert set(metrics[metric]) == set(STEPS), (task, method, metric)
    # Both of the paper's ablations ran: every model of each table has its row (the buffer
    # ablation: every task).
    report = (experiment / "report.md").read_text()
    assert "(not run" not in report
    for model in ("pinkp_no_buffer_no_physics", "pinkp_no_buffer_fk_only"):
        assert f"| {model} |" in report
    ablation = report.split("## Buffers in the closed loop")[1].split("##")[0]
    assert sum(line.startswith("| ") for line in ablation.splitlines()) == 1 + len(results["tasks"])
    for name in ("error_vs_step.png", "buffer_ablation.png"):
        assert (experiment / "figures" / name).stat().st_size > 1000
    assert len(list((experiment / "figures").glob("*.png"))) >= 2 + len(results["tasks"])
    curves = results["curves"]
    assert set(curves) == set(MODELS) | {"hold", "constant_velocity"}
    assert all(len(c) == 60 for c in curves.values())
    # Hold's curve from the windows directly: the mean change of the evaluation joints since
    # the last buffered state.
    state = read_checkpoint(experiment / "models" / "pinkp" / "best.pt")
    ds = evaluation_windows(state, [Path(f) for f in state["datasets"]])
    w = ds[torch.arange(len(ds))]
    errors = []
    for i in range(len(ds)):
        joints = evaluation_joints(ds, ds.tasks[int(w["task"][i])])
        change = (w["s"][i][:, joints] - w["s_buffer"][i, -1, joints]).abs().mean(-1)
        errors.append(np.degrees(change.numpy()))
    np.testing.assert_allclose(curves["hold"], np.mean(errors, 0), rtol=1e-5)


def test_report_is_regenerated_from_results_alone(experiment, tmp_path):
    results = json.loads((experiment / "results.json").read_text())
    assert (experiment / "report.md").read_text() == write_report(results) + "\n"
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / "results.json").write_text((experiment / "results.json").read_text())
    done = _run("--report", copy)
    assert done.returncode == 0, done.stderr
    assert (copy / "report.md").read_text() == (experiment / "report.md").read_text()
    assert (copy / "figures" / "error_vs_step.png").is_file()


def test_rerun_resumes_without_retraining(experiment, clean_dataset):
    stamps = {m: (experiment / "models" / m / "best.pt").stat().st_mtime_ns for m in MODELS}
    done = _run("--data", clean_dataset, "--out", experiment, "--epochs", 1, "--max-steps", 2,
                timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "training" in done.stderr
    after = {m: (experiment / "models" / m / "best.pt").stat().st_mtime_ns for m in MODELS}
    assert after == stamps


def test_another_configuration_in_the_same_folder_is_refused(experiment, clean_dataset):
    done = _run("--data", clean_dataset, "--out", experiment, "--epochs", 2, "--max-steps", 2,
                "--methods", "tcn", timeout=300)  # fmt: skip
    assert done.returncode == 2 and "another configuration" in done.stderr


def test_table_bold_and_not_best_cells():
    methods = {
        "pinkp": {"pMAE": {"1": 1.0, "30": 5.0, "60": 9.0}},
        "lstm": {"pMAE": {"1": 2.0, "30": 4.0, "60": 9.5}},
    }
    table = "\n".join(metric_table(methods, "pMAE"))
    assert "| pinkp | **1.000** | 5.000 | **9.000** |" in table
    assert "| lstm | 2.000 | **4.000** | 9.500 |" in table
    cells = not_best({"tasks": {"walk": methods}})
    assert cells == ["walk, pMAE at t = 30: lstm 4.000 vs PINKP 5.000"]


def test_model_configs():
    assert model_config("quick", "pinkp").optim.epochs == 6
    nophys = model_config("quick", "pinkp_no_physics")
    assert nophys.loss.fk == nophys.loss.dk == 0.0 and nophys.model.kind == "pinkp"
    fk = model_config("quick", "pinkp_fk_only")
    assert fk.loss.fk > 0 and fk.loss.dk == 0.0
    assert model_config("paper", "tip").model.kind == "tip"
    assert model_config("paper", "tip").optim.epochs == 30
    blind = model_config("quick", "pinkp_no_buffer")
    assert not blind.model.use_buffer and blind.loss.fk > 0
    clik = model_config("quick", "pinkp_clik_buffer")
    assert clik.model.use_buffer and clik.data.closed_loop_mode == "clik"
    assert clik.data.closed_loop_fraction == 1.0 and clik.data.closed_loop_from == 1
    with pytest.raises(InputError, match="unknown preset"):
        model_config("huge", "pinkp")
    with pytest.raises(InputError, match="unknown method"):
        model_config("quick", "gru")
