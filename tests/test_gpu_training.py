"""The training's GPU path: ``[loss] kinematics = "torch"`` (the physics losses on the training
device) against the Rust kinematics, on the CPU here and on CUDA where there is one."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from pinkp.config import Config
from pinkp.train import Trainer, physics_kinematics

ROOT = Path(__file__).resolve().parents[1]

needs_cuda = pytest.mark.skipif(
    not torch.cuda.is_available(), reason="no CUDA device on this machine: the GPU path is not run"
)


def _config(folder: Path, path: Path, kinematics: str, device: str = "cpu") -> Config:
    path.write_text(
        f"""
[data]
folder = "{folder}"
stride = 10
eval_stride = 30
[optim]
epochs = 1
batch_size = 32
max_steps_per_epoch = 3
ema = 0.0
[loss]
kinematics = "{kinematics}"
[run]
seed = 3
device = "{device}"
"""
    )
    return Config.load(path)


def test_auto_picks_torch_kinematics_on_cuda_and_rust_on_the_cpu():
    assert physics_kinematics("auto", torch.device("cpu")) == "rust"
    assert physics_kinematics("auto", torch.device("cuda", 0)) == "torch"
    assert physics_kinematics("torch", torch.device("cpu")) == "torch"


def _step_and_gradients(trainer: Trainer, batch: dict) -> tuple[dict, dict]:
    trainer.optimizer.zero_grad(set_to_none=True)
    terms = trainer.losses({k: v.to(trainer.device) for k, v in batch.items()})
    terms["total"].backward()
    grads = {n: p.grad.detach().cpu().clone() for n, p in trainer.net.named_parameters()}
    return {k: float(v.detach()) for k, v in terms.items()}, grads


def _compare(a: Trainer, b: Trainer, rel: float) -> None:
    batch = a.train_set[torch.arange(0, 640, 20)]
    terms_a, grads_a = _step_and_gradients(a, batch)
    terms_b, grads_b = _step_and_gradients(b, batch)
    assert terms_a["fk"] > 0 and terms_a["dk"] > 0
    for k, v in terms_a.items():
        assert terms_b[k] == pytest.approx(v, rel=rel), k
    for name, g in grads_a.items():
        scale = float(g.abs().max()) + 1e-12
        assert float((grads_b[name] - g).abs().max()) <= rel * 10 * scale, name


def test_torch_kinematics_train_as_the_rust_ones_on_the_cpu(clean_dataset, tmp_path):
    """The same network, batch and losses: the loss terms and every parameter's gradient of
    the torch kinematics equal the Rust kinematics' (float32 network)."""
    rust = Trainer(_config(clean_dataset, tmp_path / "r.toml", "rust"), tmp_path / "r", False)
    torch_ = Trainer(_config(clean_dataset, tmp_path / "t.toml", "torch"), tmp_path / "t", False)
    assert (rust.kinematics, torch_.kinematics) == ("rust", "torch")
    _compare(rust, torch_, rel=1e-5)


@needs_cuda
def test_cuda_step_equals_the_cpu_step(clean_dataset, tmp_path):
    cpu = Trainer(_config(clean_dataset, tmp_path / "c.toml", "rust"), tmp_path / "c", False)
    gpu = Trainer(
        _config(clean_dataset, tmp_path / "g.toml", "auto", "cuda"), tmp_path / "g", False
    )
    assert gpu.device.type == "cuda" and gpu.kinematics == "torch"
    assert all(p.is_cuda for p in gpu.net.parameters())
    _compare(cpu, gpu, rel=1e-4)


@needs_cuda
def test_training_on_cuda_end_to_end(clean_dataset, tmp_path):
    """``python -m pinkp.train --device cuda`` trains, and its checkpoint evaluates on the CPU."""
    _config(clean_dataset, tmp_path / "c.toml", "auto")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "pinkp.train", "--config", str(tmp_path / "c.toml")]
    run = subprocess.run(
        [*cmd, "--out", str(out), "--device", "cuda", "--no-progress"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert "training on cuda" in run.stderr
    evaluated = subprocess.run(
        [sys.executable, "-m", "pinkp.evaluate", "--checkpoint", str(out / "best.pt"),
         "--device", "cpu", "--json", str(tmp_path / "e.json")],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert json.loads((tmp_path / "e.json").read_text())
