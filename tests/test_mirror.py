"""The mirror image of a recording (``python -m pinkp.mocap bvh ... --mirror``): reflected and
left and right swapped before retargeting, it imports as the exact mirror image of the
recording's own import (every stored link's position reflected, its frame reflected with the
model's lateral axis turned back), the recording as read stays as it was imported without
mirroring, and only training recordings are mirrored."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from conftest import GAMES105

from pinkp.dataset import schema
from pinkp.errors import InputError, RecordingError
from pinkp.mocap.importer import bvh_motion, import_recordings, is_mirror_image, main
from pinkp.mocap.retarget import MIRROR, SourceMotion, mirror_link, mirrored
from pinkp.synth.sequence import STORED_LINKS

WALK = GAMES105 / "walk_forward.bvh"
#: The model's link frames: x forward, y to the left, z up; a mirror image's left is the
#: reflection of the right, so its frames are M R with the lateral axis turned back.
LATERAL_FLIP = np.diag([1.0, -1.0, 1.0])


def _frames(table: pl.DataFrame, link: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.stack([table[f"link/{link}/p/{c}"].to_numpy() for c in "xyz"], -1)
    R = np.stack(
        [table[f"link/{link}/R/{i}{j}"].to_numpy() for i in range(3) for j in range(3)], -1
    )
    return p, R.reshape(-1, 3, 3)


def test_mirroring_twice_gives_the_recording_back():
    motion, _ = bvh_motion(WALK)
    once = mirrored(motion)
    assert once.links == motion.links and once.source.endswith("(mirrored)")
    left = motion.links.index("LeftUpperArm")
    right = motion.links.index("RightUpperArm")
    np.testing.assert_array_equal(once.positions[:, left], motion.positions[:, right] @ MIRROR)
    R = once.orientations
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    twice = mirrored(once)
    for name in ("positions", "orientations", "rest_positions", "rest_orientations"):
        np.testing.assert_array_equal(getattr(twice, name), getattr(motion, name))
    assert twice.joints == motion.joints


def test_mirror_link_names():
    assert mirror_link("LeftForeArm") == "RightForeArm"
    assert mirror_link("RightLowerLeg") == "LeftLowerLeg"
    assert mirror_link("Pelvis") == "Pelvis"


def test_a_motion_without_its_other_side_cannot_be_mirrored():
    motion = SourceMotion(
        links=("Pelvis", "LeftUpperLeg"),
        positions=np.zeros((3, 2, 3)),
        orientations=np.broadcast_to(np.eye(3), (3, 2, 3, 3)),
        fps=60.0,
        source="one-legged.bvh",
    )
    with pytest.raises(
        RecordingError, match=r"one-legged\.bvh: cannot mirror, no opposite link of Left"
    ):
        mirrored(motion)


def test_mirrored_import_is_the_mirror_image_of_the_recordings(tmp_path):
    out, reports = import_recordings(
        "bvh", [WALK], tmp_path / "ds", mirror=True, noise=None, progress=False, workers=1
    )
    assert [r.file for r in reports] == ["walk_forward.bvh", "walk_forward.bvh (mirrored)"]
    assert all(r.status == "ok" for r in reports)
    manifest = schema.read_manifest(out)
    records = manifest["sequences"]
    assert [r["file"] for r in records] == [
        "0000_walk_forward.parquet",
        "0001_walk_forward_mirrored.parquet",
    ]
    assert [r["split"] for r in records] == ["train", "train"]
    assert records[0]["subject"] == records[1]["subject"]
    assert [is_mirror_image(r) for r in records] == [False, True]
    recorded, image = (pl.read_parquet(out / r["file"]) for r in records)
    for link in STORED_LINKS:
        p, R = _frames(recorded, mirror_link(link))
        p_image, R_image = _frames(image, link)
        np.testing.assert_allclose(p_image, p @ MIRROR, atol=1e-9, err_msg=link)
        np.testing.assert_allclose(R_image, MIRROR @ R @ LATERAL_FLIP, atol=1e-9, err_msg=link)
    # the walk goes on, mirrored: a real difference from the recording, not a copy
    assert np.abs(_frames(image, "LeftHand")[0] - _frames(recorded, "LeftHand")[0]).max() > 0.05


def test_the_recordings_as_read_are_unchanged_and_only_training_ones_are_mirrored(tmp_path):
    plain, _ = import_recordings("bvh", [WALK], tmp_path / "plain", progress=False, workers=1)
    both, _ = import_recordings(
        "bvh", [WALK], tmp_path / "both", mirror=True, progress=False, workers=1
    )
    name = schema.read_manifest(plain)["sequences"][0]["file"]
    assert pl.read_parquet(both / name).equals(pl.read_parquet(plain / name))  # same noise too
    held_out, _ = import_recordings(
        "bvh", [WALK], tmp_path / "val", split="val", mirror=True, progress=False, workers=1
    )
    assert len(schema.read_manifest(held_out)["sequences"]) == 1


def test_mirror_options(tmp_path, capsys):
    with pytest.raises(InputError, match="--mirror applies to BVH"):
        import_recordings("mvnx", [tmp_path / "x.mvnx"], tmp_path / "ds", mirror=True)
    assert main(["bvh", str(WALK), "--out", str(tmp_path / "cli"), "--mirror"]) == 0
    assert "2 of 2 files imported" in capsys.readouterr().out
    sources = [r["source"] for r in schema.read_manifest(tmp_path / "cli")["sequences"]]
    assert sources == ["walk_forward.bvh", "walk_forward.bvh (mirrored)"]
