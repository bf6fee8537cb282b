"""Output folders (pinkp.dataset.folders): a folder that is neither new, empty nor a pinkp dataset
is refused and left byte-identical, with no staging folder created; an old dataset is replaced
only once the new one is complete; the synthesiser's command line obeys the same rules."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

from pinkp.dataset import schema
from pinkp.dataset.folders import (
    MARKER,
    begin_output,
    check_output,
    output_folder,
    publish,
    staging_folder,
)
from pinkp.errors import OutputFolderError


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` (and ``root``'s siblings) with its bytes (None for folders)."""
    out = {}
    for path in sorted(root.parent.rglob("*")):
        out[str(path.relative_to(root.parent))] = None if path.is_dir() else path.read_bytes()
    return out


def make_dataset(folder: Path, tag: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    schema.write_manifest(folder, {"tasks": [], "subjects": [], "sequences": [], "tag": tag})
    (folder / "data.parquet").write_text(tag)


def test_a_folder_with_a_foreign_file_is_refused_and_left_byte_identical(tmp_path):
    out = tmp_path / "home"
    (out / "docs").mkdir(parents=True)
    (out / "thesis.tex").write_text("years of work")
    (out / "docs" / "notes.txt").write_bytes(b"\x00\x01 binary")
    before = snapshot(out)
    with pytest.raises(OutputFolderError, match="neither empty nor a pinkp dataset"):
        begin_output(out)
    with pytest.raises(OutputFolderError), output_folder(out):
        pass
    assert snapshot(out) == before
    assert not staging_folder(out).exists()


def test_a_file_path_is_refused(tmp_path):
    out = tmp_path / "file.txt"
    out.write_text("keep me")
    with pytest.raises(OutputFolderError, match="not a folder"):
        check_output(out)
    assert out.read_text() == "keep me" and sorted(os.listdir(tmp_path)) == ["file.txt"]


def test_new_and_empty_folders_are_written(tmp_path):
    for out in (tmp_path / "new" / "deeper", tmp_path / "empty"):
        if out.name == "empty":
            out.mkdir()
        with output_folder(out) as staging:
            assert staging == staging_folder(out) and (staging / MARKER).is_file()
            assert not (out.exists() and any(out.iterdir()))  # nothing published yet
            make_dataset(staging, "new")
        assert schema.read_manifest(out)["tag"] == "new"
        assert not (out / MARKER).exists() and not staging_folder(out).exists()


def test_an_old_dataset_is_replaced_only_at_the_end(tmp_path):
    out = tmp_path / "ds"
    make_dataset(out, "old")
    (out / "stale_file.parquet").write_text("from the old dataset")
    staging = begin_output(out)
    make_dataset(staging, "new")
    assert schema.read_manifest(out)["tag"] == "old"  # still the old one while building
    publish(staging, out)
    assert schema.read_manifest(out)["tag"] == "new"
    assert not (out / "stale_file.parquet").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no staging, no trash left


def test_a_failed_build_keeps_the_old_dataset(tmp_path):
    out = tmp_path / "ds"
    make_dataset(out, "old")
    with pytest.raises(RuntimeError, match="boom"), output_folder(out) as staging:
        make_dataset(staging, "half")
        raise RuntimeError("boom")
    assert schema.read_manifest(out)["tag"] == "old"
    assert not staging_folder(out).exists()


def test_stale_staging_folders_ours_by_the_marker_only(tmp_path):
    out = tmp_path / "ds"
    stale = staging_folder(out)
    stale.mkdir()
    (stale / MARKER).write_text("")
    (stale / "half.parquet").write_text("killed run")
    with output_folder(out) as staging:  # ours: deleted and rebuilt
        assert sorted(p.name for p in staging.iterdir()) == [MARKER]
        make_dataset(staging, "new")
    assert schema.read_manifest(out)["tag"] == "new"

    foreign = staging_folder(tmp_path / "other")
    foreign.mkdir()
    (foreign / "precious.txt").write_text("not ours")
    before = snapshot(foreign)
    with pytest.raises(OutputFolderError, match="not a pinkp staging folder"):
        begin_output(tmp_path / "other")
    assert snapshot(foreign) == before and not (tmp_path / "other").exists()


def _synth(out: Path) -> subprocess.CompletedProcess:
    flags = ["--subjects", "1", "--minutes-per-task", "0.02", "--eval-subjects", "0", "0"]
    return subprocess.run(
        [sys.executable, "-m", "pinkp.synth.generate", "--out", str(out), *flags, "--clean"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )


def test_the_synth_command_line_refuses_foreign_outputs_and_writes_datasets(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    (home / "important.txt").write_text("do not delete")
    a_file = tmp_path / "a_file"
    a_file.write_text("a file")
    before = snapshot(home)
    for out in (home, a_file):
        done = _synth(out)
        assert done.returncode == 2 and "error:" in done.stderr and str(out) in done.stderr
    assert snapshot(home) == before

    out = tmp_path / "empty"
    out.mkdir()
    done = _synth(out)
    assert done.returncode == 0, done.stderr
    manifest = schema.read_manifest(out)
    assert len(manifest["sequences"]) == 7 and (out / "normalization.json").is_file()
    assert not staging_folder(out).exists() and not (out / MARKER).exists()
