"""The shipped files (pinkp.resources) and the committed sample recording ``data/sample/``."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib

import numpy as np
import polars as pl
import pytest
from conftest import ROOT

from pinkp.body import ARM_TASKS, FPS, LOCOMOTION_TASKS
from pinkp.dataset.windows import WindowDataset, schema
from pinkp.errors import ResourceNotFoundError
from pinkp.resources import ROOT as RESOURCES
from pinkp.resources import default_urdf, resource, sample_dataset
from pinkp.synth.generate import GENERATOR_VERSION

SAMPLE = ROOT / "data" / "sample"
SHIPPED = ("urdf", "configs", "data")


def test_resources_are_the_top_level_folders_in_a_checkout():
    for folder in SHIPPED:
        assert resource(folder) == (ROOT / folder).resolve()
    assert default_urdf().samefile(ROOT / "urdf" / "human_66dof.urdf")
    assert sample_dataset().samefile(SAMPLE)
    with pytest.raises(ResourceNotFoundError, match=r"urdf/nope\.urdf"):
        resource("urdf", "nope.urdf")


def test_the_wheel_includes_every_shipped_file():
    """The include patterns of pyproject.toml cover all of urdf/, configs/ and data/sample/,
    so a file added there reaches the wheel too (the wheel test checks the real wheel)."""
    maturin = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["maturin"]
    included = {
        p.relative_to(RESOURCES)
        for entry in maturin["include"]
        for p in ROOT.glob(entry["path"])
        if p.is_file() and "wheel" in entry["format"]
    }
    files = {
        p.relative_to(ROOT)
        for folder in ("urdf", "configs", "data/sample")
        for p in (ROOT / folder).rglob("*")
        if p.is_file()
    }
    assert included == files


def test_sample_holds_a_locomotion_and_a_whole_body_test_sequence():
    manifest = schema.read_manifest(SAMPLE)
    assert manifest["generator_version"] == GENERATOR_VERSION, (
        "the sample is stale: run python scripts/make_sample.py"
    )
    test = {r["task"]: r["frames"] for r in schema.sequences(manifest, "test")}
    assert any(t in LOCOMOTION_TASKS and n >= 4 * FPS for t, n in test.items())
    assert any(t in ARM_TASKS and n >= 4 * FPS for t, n in test.items())
    windows = WindowDataset(SAMPLE, "test", stride=15)
    assert set(windows.tasks) == set(test) and len(windows) > 0
    size = sum(p.stat().st_size for p in SAMPLE.rglob("*") if p.is_file())
    assert size < 4e6  # it lives in git: keep it small


def _metadata(path):
    """A sequence's key-value metadata without polars' own schema record."""
    return {k: v for k, v in schema.read_metadata(path).items() if not k.startswith("ARROW:")}


def test_sample_is_what_the_script_makes(tmp_path):
    out = tmp_path / "sample"
    script = ROOT / "scripts" / "make_sample.py"
    subprocess.run([sys.executable, str(script), "--out", str(out)], check=True, cwd=tmp_path)
    stale = "the sample is stale: run python scripts/make_sample.py"
    manifest = schema.read_manifest(out)
    assert manifest == schema.read_manifest(SAMPLE), stale
    for record in manifest["subjects"]:
        assert (out / record["urdf"]).read_text() == (SAMPLE / record["urdf"]).read_text()
    # Values, not bytes: another CPU may round the last bits differently.
    stats = [json.loads((d / "normalization.json").read_text()) for d in (out, SAMPLE)]
    assert stats[0].keys() == stats[1].keys(), stale
    for column, moments in stats[0].items():
        assert moments == pytest.approx(stats[1][column], rel=1e-6, abs=1e-6), stale
    for record in manifest["sequences"]:
        new, old = out / record["file"], SAMPLE / record["file"]
        assert _metadata(new) == _metadata(old), stale
        a, b = pl.read_parquet(new), pl.read_parquet(old)
        assert a.columns == b.columns, stale
        np.testing.assert_allclose(a.to_numpy(), b.to_numpy(), rtol=0, atol=1e-6, err_msg=stale)
