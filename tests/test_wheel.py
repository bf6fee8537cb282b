"""The package as a user installs it: ``maturin build``, the wheel into a fresh virtual
environment, and the entry points run from a folder outside the source tree, so nothing can
come from the checkout. Marked ``wheel`` (a release build, about a minute when the extension
is already compiled): deselected by default, run by ``scripts/test.sh`` (``pytest -m wheel``).

The fresh environment downloads nothing: a ``.pth`` file lends it this interpreter's
site-packages for the dependencies (torch alone is gigabytes), listed after its own, and the
wheel goes in with ``pip install --no-deps``. The lent folders' own ``.pth`` files are not
run, so an editable pinkp there cannot shadow the wheel (the tests check where pinkp came
from)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path
from typing import Any

import pytest
from conftest import ROOT

from pinkp.body import FPS
from pinkp.config import Config

pytestmark = pytest.mark.wheel


class Installed:
    """A virtual environment with the wheel installed, and a working folder outside the
    source tree to run it in."""

    def __init__(self, root: Path):
        self.root = root
        self.python = root / "venv" / "bin" / "python"
        self.cwd = root / "elsewhere"
        self.cwd.mkdir()
        # Only what a user's shell would have: nothing pointing into the checkout.
        self.env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}

    def run(self, *args: str) -> subprocess.CompletedProcess:
        """``python ARGS`` in the environment, from the outside folder."""
        return _run([str(self.python), *args], cwd=self.cwd, env=self.env)

    def python_json(self, code: str) -> Any:
        """Runs ``code`` in the environment; its last line of output, as JSON."""
        return json.loads(self.run("-c", code).stdout.splitlines()[-1])


def _run(cmd: list[str], **kwargs) -> subprocess.CompletedProcess:
    """Runs ``cmd``; a failure shows its output."""
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kwargs)
    assert done.returncode == 0, f"{cmd}:\n{done.stdout}\n{done.stderr}"
    return done


def _maturin() -> str:
    """The maturin next to this interpreter (setup.sh installs it into .venv), else on PATH."""
    beside = Path(sys.executable).with_name("maturin")
    found = str(beside) if beside.is_file() else shutil.which("maturin")
    assert found, "maturin is needed to build the wheel (bash scripts/setup.sh installs it)"
    return found


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    root = tmp_path_factory.mktemp("wheel")
    dist = root / "dist"
    _run([_maturin(), "build", "--release", "-o", str(dist), "-i", sys.executable], cwd=ROOT)
    (wheel,) = dist.glob("pinkp-*.whl")
    venv.EnvBuilder(with_pip=False).create(root / "venv")
    env = Installed(root)
    site = Path(
        env.python_json("import json, sysconfig; print(json.dumps(sysconfig.get_path('purelib')))")
    )
    lent = dict.fromkeys(sysconfig.get_path(k) for k in ("purelib", "platlib"))
    (site / "_pinkp_test_dependencies.pth").write_text("".join(f"{p}\n" for p in lent))
    pip = [sys.executable, "-m", "pip", "--python", str(env.python)]
    _run([*pip, "install", "-q", "--no-deps", "--no-index", str(wheel)])
    return env


def test_installed_package_is_the_wheel(installed):
    where = installed.python_json("import json, pinkp; print(json.dumps(pinkp.__file__))")
    assert Path(where).is_relative_to(installed.root / "venv")


def test_installed_demo_runs(installed):
    out = installed.run("-m", "pinkp.demo", "--states", "16").stdout
    assert "IMU link poses" in out and "forward_kinematics" in out


def test_installed_configs_load_by_name(installed):
    loaded = installed.python_json(
        "import json; from pinkp.config import Config\n"
        "print(json.dumps({n: Config.load(n).as_dict() for n in ('paper', 'quick', 'mixed')}))"
    )
    for name, config in loaded.items():
        assert config == Config.load(ROOT / "configs" / f"{name}.toml").as_dict()
    help_text = installed.run("-m", "pinkp.train", "--help").stdout
    assert "--config" in help_text


def _digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_installed_package_ships_the_urdfs_configs_and_sample(installed):
    shipped = installed.python_json(
        "import hashlib, json; from pinkp.resources import ROOT\n"
        "print(json.dumps({str(p.relative_to(ROOT)): hashlib.sha256(p.read_bytes()).hexdigest()"
        " for p in sorted(ROOT.rglob('*')) if p.is_file()}))"
    )
    source = {
        f"{folder}/{name}": digest
        for folder in ("urdf", "configs", "data/sample")
        for name, digest in _digests(ROOT / folder).items()
    }
    assert shipped == source
    windows = installed.python_json(
        "import json; from pinkp.dataset.windows import WindowDataset; from pinkp.resources import "
        "sample_dataset\nw = WindowDataset(sample_dataset(), 'test', stride=15)\n"
        "print(json.dumps({'windows': len(w), 'tasks': list(w.tasks)}))"
    )
    assert windows["windows"] > 0 and len(windows["tasks"]) == 2


def test_installed_stream_replays_the_sample(installed):
    """A checkpoint trained in the installed package replays a recording of the shipped
    sample. The sample has no validation split to train on, so the checkpoint comes from a
    tiny dataset made by the installed synthesizer, with the sample's tasks."""
    data, run = installed.root / "tiny", installed.root / "run"
    installed.run(
        "-c",
        "from pinkp.synth.generate import generate\n"
        f"generate({str(data)!r}, train_subjects=1, minutes_per_task=2 / 60, val_subjects=1,"
        " test_subjects=0, eval_minutes_per_task=2 / 60,"
        " tasks=('forward_walking_normal', 'forward_walking_waving_arms'), progress=False)",
    )
    config = installed.root / "tiny.toml"
    config.write_text(
        f'[data]\nfolder = "{data}"\nstride = 10\n'
        "[optim]\nepochs = 1\nbatch_size = 8\nmax_steps_per_epoch = 2\n"
        '[run]\ndevice = "cpu"\n'
    )
    installed.run("-m", "pinkp.train", "--config", str(config), "--out", str(run), "--no-progress")
    replay = installed.python_json(
        "import json; from pinkp.resources import sample_dataset; from pinkp.runtime import "
        f"Stream\nstream = Stream.from_checkpoint({str(run / 'best.pt')!r})\n"
        "preds = list(stream.replay(sample_dataset() / 'S02_forward_walking_normal.parquet'))\n"
        "print(json.dumps({'steps': len(preds), 'shape': list(preds[-1].s.shape)}))"
    )
    # One prediction per frame once the window is full; K steps of the 31 predicted joints.
    assert replay["steps"] >= 4 * FPS - 10 and replay["shape"] == [60, 31]
