"""Synthesis and import in worker processes: the same files whatever the number of workers,
errors in a worker raised (synthesis) or reported (import) as in one process, and no
half-written output when a run fails."""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path

import pytest
from conftest import GAMES105

from pinkp.dataset import schema
from pinkp.dataset.folders import staging_folder
from pinkp.errors import DatasetError, InputError, RecordingError
from pinkp.mocap import importer
from pinkp.mocap.importer import import_recordings
from pinkp.synth import generate as synth
from pinkp.synth.generate import generate
from pinkp.synth.imu import ImuNoise
from pinkp.workers import usable_cores, worker_count

#: A tiny dataset: one training subject (6 s per task) and one validation subject (3 s).
TINY = dict(
    train_subjects=1,
    minutes_per_task=0.1,
    val_subjects=1,
    test_subjects=0,
    eval_minutes_per_task=0.05,
    tasks=("forward_walking_normal", "side_stepping"),
    seed=11,
    progress=False,
)


def _files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder``, by relative path."""
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.fixture
def pools(monkeypatch) -> list:
    """The pools the runs of the test used (None: a run in this process), so a test can tell
    that its two-worker run really ran in workers."""
    used = []
    real = synth.worker_pool

    def spy(workers):
        with real(workers) as pool:
            used.append(pool)
            yield pool

    wrapped = contextlib.contextmanager(spy)
    monkeypatch.setattr(synth, "worker_pool", wrapped)
    monkeypatch.setattr(importer, "worker_pool", wrapped)
    return used


def test_worker_count_defaults_to_the_usable_cores_and_never_exceeds_the_jobs():
    assert usable_cores() >= 1
    assert worker_count(None, 10_000) == usable_cores()
    assert worker_count(8, 3) == 3 and worker_count(2, 0) == 1
    with pytest.raises(InputError, match="at least 1"):
        worker_count(0, 5)


def test_two_workers_write_the_same_dataset_as_one(tmp_path, pools):
    one = generate(tmp_path / "one", workers=1, **TINY)
    two = generate(tmp_path / "two", workers=2, **TINY)
    assert pools[0] is None and pools[1] is not None  # the second run used worker processes
    a, b = _files(one), _files(two)
    assert {"manifest.json", "normalization.json", "urdf/S01.urdf", "urdf/S02.urdf"} <= set(a)
    assert sum(name.endswith(".parquet") for name in a) == 4
    assert a.keys() == b.keys()
    for name in a:
        assert a[name] == b[name], name
    manifest = schema.read_manifest(two)
    assert [(r["subject"], r["task"]) for r in manifest["sequences"]] == [
        (s, t) for s in ("S01", "S02") for t in TINY["tasks"]
    ]


@dataclasses.dataclass(frozen=True)
class FailingNoise(ImuNoise):
    """IMU noise that fails, in the worker, for sequences of ``frames`` frames (the
    validation subject's), so the training subject's finish first and are written."""

    frames: int = 0

    def apply(self, rng, clean, dt):
        if len(clean.acc) == self.frames:
            raise DatasetError("the noise model failed")
        return super().apply(rng, clean, dt)


@pytest.mark.parametrize("workers", [1, 2])
def test_an_error_in_a_worker_is_raised_and_leaves_the_old_dataset(tmp_path, pools, workers):
    out = tmp_path / "ds"
    kwargs = TINY | {"tasks": ("forward_walking_normal",)}
    generate(out, workers=1, **kwargs)
    before = _files(out)
    noise = FailingNoise(frames=round(TINY["eval_minutes_per_task"] * 3600))
    with pytest.raises(DatasetError, match=r"synthesising S02_forward_walking_normal\.parquet: "):
        generate(out, workers=workers, noise=noise, **kwargs)
    assert (pools[-1] is not None) == (workers > 1)
    assert _files(out) == before  # not replaced
    assert not staging_folder(out).exists()  # nothing half-written left
    with pytest.raises(DatasetError):
        generate(tmp_path / "new", workers=workers, noise=noise, **kwargs)
    assert not (tmp_path / "new").exists() and not staging_folder(tmp_path / "new").exists()


def test_the_synthesis_cli_takes_workers(tmp_path, capsys):
    args = ["--subjects", "1", "--minutes-per-task", "0.05", "--eval-subjects", "0", "0"]
    assert synth.main(["--out", str(tmp_path / "ds"), *args, "--workers", "0"]) == 2
    assert "workers must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()


def _broken_recordings(folder: Path) -> list[Path]:
    """A BVH file cut short (its reading fails) and one of a single frame (read, then its
    import fails, in the second round of jobs), from a GAMES-105 clip."""
    lines = (GAMES105 / "run_forward.bvh").read_text().splitlines()
    motion = lines.index("MOTION")
    cut, single = folder / "cut_short.bvh", folder / "one_frame.bvh"
    cut.write_text("\n".join([*lines[: motion + 3], "1 2 three"]) + "\n")
    single.write_text(
        "\n".join([*lines[: motion + 1], "Frames: 1", *lines[motion + 2 : motion + 4]]) + "\n"
    )
    return [cut, single]


def test_two_workers_import_the_same_dataset_as_one(tmp_path, pools):
    files = [*_broken_recordings(tmp_path), *sorted(GAMES105.glob("*.bvh"))]
    kwargs = dict(subject_from_name=r"^([a-z]+)", split="subject", progress=False)
    one, one_reports = import_recordings("bvh", files, tmp_path / "one", workers=1, **kwargs)
    two, two_reports = import_recordings("bvh", files, tmp_path / "two", workers=2, **kwargs)
    assert pools[0] is None and pools[1] is not None
    assert one_reports == two_reports
    statuses = [(r.file, r.status.split(":")[0]) for r in two_reports]
    assert statuses[:2] == [("cut_short.bvh", "failed"), ("one_frame.bvh", "failed")]
    assert [s for _, s in statuses[2:]] == ["ok"] * 6
    assert "too short to import" in two_reports[1].status  # failed in a worker's import
    a, b = _files(one), _files(two)
    assert sum(name.endswith(".parquet") for name in a) == 6 and "normalization.json" in a
    assert a.keys() == b.keys()
    for name in a:
        assert a[name] == b[name], name


def test_an_import_that_fails_in_the_workers_leaves_the_old_dataset(tmp_path, pools):
    out = tmp_path / "ds"
    import_recordings("bvh", [GAMES105 / "walkF.bvh"], out, progress=False)
    before = _files(out)
    broken = _broken_recordings(tmp_path)
    with pytest.raises(RecordingError, match="no file could be imported") as raised:
        import_recordings("bvh", broken, out, workers=2, progress=False)
    assert pools[-1] is not None
    assert "too short to import" in str(raised.value) and "cut_short.bvh" in str(raised.value)
    assert _files(out) == before
    assert not staging_folder(out).exists()


def test_the_import_cli_takes_workers(tmp_path, capsys):
    files = [str(p) for p in sorted(GAMES105.glob("*.bvh"))[:2]]
    assert importer.main(["bvh", *files, "--out", str(tmp_path / "ds"), "--workers", "2"]) == 0
    assert "2 of 2 files imported" in capsys.readouterr().out
    assert importer.main(["bvh", *files, "--out", str(tmp_path / "x"), "--workers", "0"]) == 2
    assert "workers must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
