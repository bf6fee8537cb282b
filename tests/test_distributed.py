"""Training over several processes (pinkp.distributed, pinkp.train under torchrun): two gloo
processes on the CPU against one process on the same windows."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from pinkp.augment import freeze_windows, mix_loop_buffers, perturb_buffers
from pinkp.config import DataConfig
from pinkp.distributed import World, share

ROOT = Path(__file__).resolve().parents[1]
WORKER = ROOT / "tests" / "distributed_worker.py"
TORCHRUN = shutil.which("torchrun", path=str(Path(sys.executable).parent)) or shutil.which(
    "torchrun"
)

needs_torchrun = pytest.mark.skipif(
    TORCHRUN is None or not torch.distributed.is_gloo_available(),
    reason="torchrun with the gloo backend is not available",
)


def _config(folder: Path, path: Path, epochs: int = 2) -> Path:
    """A tiny run: the relative weights, still windows, perturbed buffers and (from epoch 2)
    the closed-loop buffers all on, so every path that draws or normalises over the batch
    is exercised."""
    path.write_text(
        f"""
[data]
folder = "{folder}"
stride = 10
eval_stride = 30
[optim]
epochs = {epochs}
batch_size = 16
max_steps_per_epoch = 4
ema = 0.9
[run]
seed = 3
device = "cpu"
"""
    )
    return path


def _env(threads: int = 1) -> dict[str, str]:
    return os.environ | {"RAYON_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}


def _torchrun(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    cmd = [TORCHRUN, "--standalone", "--nproc_per_node", "2", *args]
    return subprocess.run(
        cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=timeout
    )


def _python(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, env=_env(2), capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


def _history(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


# -- the parts of a batch, without processes ------------------------------------------------


def test_parts_cover_the_batch_and_their_shares_average_to_one():
    for total in (7, 16, 256):
        for size in (1, 2, 3, 5):
            parts = [World(rank, size).part(total) for rank in range(size)]
            rows = [i for p in parts for i in range(total)[p.rows]]
            assert rows == list(range(total))
            assert max(p.size for p in parts) - min(p.size for p in parts) <= 1
            worlds = [World(rank, size) for rank in range(size)]
            mean = sum(share(p, w) for p, w in zip(parts, worlds, strict=True)) / size
            assert mean == pytest.approx(1.0)


@pytest.fixture(scope="module")
def train_set(clean_dataset):
    from pinkp.body import LOSS_LINKS, PAPER_JOINTS
    from pinkp.dataset.windows import WindowDataset

    return WindowDataset(clean_dataset, "train", PAPER_JOINTS, links=LOSS_LINKS, stride=5)


def test_augmenting_parts_equals_augmenting_the_whole_batch(train_set):
    """Each augmentation draws for the whole global batch: two parts augmented with copies
    of one generator give the rows of the whole batch augmented once (the frozen windows'
    nearby postures included), and leave the generators in the same state."""
    from pinkp.augment import StillPostures

    batch = train_set[torch.arange(0, 400, 20)]
    n = len(batch["s"])
    loop = {k: batch[k] + 0.1 for k in ("s_buffer", "sdot_buffer")}
    batch |= {f"{k}_loop": v for k, v in loop.items()}
    postures = StillPostures(train_set, 0.5)
    data = DataConfig(buffer_noise_fraction=0.5)

    def augment(b, generator, part=None):
        b = mix_loop_buffers(b, 0.5, generator, part)
        b = freeze_windows(b, 0.3, generator, postures, part)
        return perturb_buffers(b, data, generator, part)

    whole = augment(dict(batch), torch.Generator().manual_seed(5))
    after = torch.Generator().manual_seed(5)
    augment(dict(batch), after)
    for size in (2, 3):
        for rank in range(size):
            part = World(rank, size).part(n)
            rows = {k: v[part.rows] for k, v in batch.items()}
            generator = torch.Generator().manual_seed(5)
            mine = augment(rows, generator, part)
            for key, value in whole.items():
                assert torch.equal(mine[key], value[part.rows]), (size, rank, key)
            assert torch.equal(generator.get_state(), after.get_state())
    assert whole["buffer_loop"].any() and not whole["buffer_loop"].all()


# -- processes ------------------------------------------------------------------------------


@needs_torchrun
def test_one_step_of_two_ranks_equals_one_process_on_the_same_batch(clean_dataset, tmp_path):
    """Global batch 2B = 16 windows: two ranks of B each give, after one step, the parameters
    of one process stepping on all 2B (float64)."""
    config = _config(clean_dataset, tmp_path / "c.toml")
    one = _python(str(WORKER), "step", str(config), str(tmp_path / "one.pt"))
    assert one.returncode == 0, one.stderr[-3000:]
    two = _torchrun(str(WORKER), "step", str(config), str(tmp_path / "two.pt"))
    assert two.returncode == 0, two.stderr[-3000:]
    a, b = (torch.load(tmp_path / f"{k}.pt", weights_only=True) for k in ("one", "two"))
    assert a.keys() == b.keys()
    weights = [k for k in a if a[k].dtype == torch.float64]
    assert weights, "the parameters must be float64"
    worst = max(float((a[k] - b[k]).abs().max()) for k in weights)
    assert worst < 1e-9, worst
    # The step moved the weights (the comparison is not between two untrained networks).
    untrained = _python(
        "-c",
        "import sys, torch; sys.argv = ['x']; torch.set_default_dtype(torch.float64);"
        "from pinkp.config import Config; from pinkp.train import Trainer;"
        f"t = Trainer(Config.load({str(config)!r}), {str(tmp_path / 'u')!r}, progress=False);"
        f"torch.save(t.net.state_dict(), {str(tmp_path / 'u.pt')!r})",
    )
    assert untrained.returncode == 0, untrained.stderr[-3000:]
    u = torch.load(tmp_path / "u.pt", weights_only=True)
    moved = max(float((a[k] - u[k]).abs().max()) for k in weights)
    assert moved > 1e-4, moved


@needs_torchrun
def test_two_ranks_train_evaluate_in_one_process_and_resume_with_any_number(
    clean_dataset, tmp_path
):
    """Two ranks train two epochs (the second with the closed-loop rollout split over them):
    one set of outputs, the same epoch as one process trains; the checkpoint evaluates in one
    process. A run whose rank 1 dies in epoch 2 stops (torchrun stops the other rank) with
    the failure reported, and ``--resume`` in one process finishes it as the two ranks did;
    a one-process run that dies is finished by two ranks."""
    config = _config(clean_dataset, tmp_path / "c.toml")
    two = tmp_path / "two"
    run = _torchrun("-m", "pinkp.train", "--config", str(config), "--out", str(two),
                    "--no-progress")  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stderr.count("epoch 2/2") == 1  # rank 0 alone reports
    assert "x 2 processes" in run.stderr and "closed loop (refined)" in run.stderr
    history = _history(two)
    assert [r["processes"] for r in history] == [2, 2]
    one = tmp_path / "one"
    single = _python("-m", "pinkp.train", "--config", str(config), "--out", str(one),
                     "--no-progress")  # fmt: skip
    assert single.returncode == 0, single.stderr[-3000:]
    reference = _history(one)
    for key, value in reference[0]["train"].items():
        assert history[0]["train"][key] == pytest.approx(value, rel=1e-5), key
    assert history[0]["val"]["pMAE30_deg"] == pytest.approx(
        reference[0]["val"]["pMAE30_deg"], rel=1e-5
    )

    evaluated = _python("-m", "pinkp.evaluate", "--checkpoint", str(two / "best.pt"),
                        "--json", str(tmp_path / "e.json"))  # fmt: skip
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert json.loads((tmp_path / "e.json").read_text())

    dead = tmp_path / "dead"
    died = _torchrun(str(WORKER), "die", str(config), str(dead), timeout=120)
    assert died.returncode != 0
    assert "exitcode  : 17" in died.stderr  # torchrun names the rank that died
    assert [r["epoch"] for r in _history(dead)] == [1]
    resumed = _python("-m", "pinkp.train", "--config", str(config), "--out", str(dead),
                      "--resume", "--no-progress")  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    after = _history(dead)
    assert [r["processes"] for r in after] == [2, 1]
    assert after[0]["train"] == history[0]["train"]
    for key, value in history[1]["train"].items():
        assert after[1]["train"][key] == pytest.approx(value, rel=1e-4), key

    # And the other way round: one process dies in epoch 2, two ranks finish its run.
    lone = tmp_path / "lone"
    died = _python(str(WORKER), "die", str(config), str(lone))
    assert died.returncode == 17 and [r["epoch"] for r in _history(lone)] == [1]
    resumed = _torchrun("-m", "pinkp.train", "--config", str(config), "--out", str(lone),
                        "--resume", "--no-progress")  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    after = _history(lone)
    assert [r["processes"] for r in after] == [1, 2]
    assert after[0]["train"] == reference[0]["train"]
    for key, value in reference[1]["train"].items():
        assert after[1]["train"][key] == pytest.approx(value, rel=1e-4), key


@needs_torchrun
def test_a_rank_that_hangs_makes_the_other_stop_with_an_error(clean_dataset, tmp_path):
    config = _config(clean_dataset, tmp_path / "c.toml")
    hung = _torchrun(str(WORKER), "hang", str(config), str(tmp_path / "hung"), timeout=150)
    assert hung.returncode != 0
    assert "error: rank 0 of 2: the other processes stopped answering" in hung.stderr
    assert "exitcode  : 3" in hung.stderr
