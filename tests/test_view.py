"""pinkp.view: the skeleton drawn from the URDF tree, the rerun recording read back from its
.rrd file, the filmstrip PNG, and ``python -m pinkp.evaluate --filmstrip`` on the shipped
sample with a tiny untrained checkpoint."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch
from conftest import IMU_LINKS, PAPER_JOINTS, URDF_66, random_base_pose

from pinkp.checkpoint import describe, save_checkpoint
from pinkp.config import Config
from pinkp.dataset.windows import WindowDataset, urdf_hashes
from pinkp.errors import InputError, UnknownNameError
from pinkp.kinematics import KinematicModel
from pinkp.nets import build_network
from pinkp.resources import default_urdf, sample_dataset
from pinkp.runtime import RefineKind, RefineStatus
from pinkp.runtime.stream import Prediction
from pinkp.view import RerunView, Skeleton, check_target, filmstrip
from pinkp.view.filmstrip import DPI, PANEL_SIZE

#: One panel's size in pixels (width, height).
PIXELS = (round(PANEL_SIZE[0] * DPI), round(PANEL_SIZE[1] * DPI))

needs_rerun = pytest.mark.skipif(
    importlib.util.find_spec("rerun") is None, reason="needs rerun-sdk (the test extra)"
)
N = len(PAPER_JOINTS)
FEET = ("LeftFoot", "RightFoot", "LeftToe:tip", "RightToe:tip")


@pytest.fixture(scope="module")
def skeleton():
    return Skeleton(default_urdf(), PAPER_JOINTS)


def _standing(count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` upright base poses: a heading, the pelvis about 1 m above the ground."""
    poses = np.tile(np.eye(4), (count, 1, 1))
    yaw = rng.uniform(-np.pi, np.pi, count)
    poses[:, 0, 0], poses[:, 0, 1] = np.cos(yaw), -np.sin(yaw)
    poses[:, 1, 0], poses[:, 1, 1] = np.sin(yaw), np.cos(yaw)
    poses[:, :3, 3] = np.c_[rng.normal(size=(count, 2)), np.full(count, 0.95)]
    return poses


# -- the skeleton ---------------------------------------------------------------------------------


def test_skeleton_is_the_urdf_tree_without_zero_length_segments(skeleton):
    """Every drawn segment joins a link to its parent in the URDF (its f1/f2 links merged) and
    has a length; the head and toes end at their tips; it stands head over feet."""
    names = skeleton.point_names
    assert "L5_f1" not in names and {"Pelvis", "L5", "Head", "Head:tip", "LeftHand"} <= set(names)
    assert sorted(skeleton.point_names[c[-1]] for c in skeleton.chains) == sorted(
        ["Head:tip", "LeftToe:tip", "RightToe:tip", "LeftHandCOM", "RightHandCOM"]
    )
    assert skeleton.index("LeftLowerLeg_f2") == skeleton.index("LeftLowerLeg")
    p = skeleton.points(np.eye(4), np.zeros(N))
    lengths = [np.linalg.norm(np.diff(p[c], axis=0), axis=1) for c in skeleton.chains]
    assert min(x.min() for x in lengths) > 0.02
    # Upright: the head's tip about 1.7 m above the toes, the pelvis between them.
    head, pelvis = p[skeleton.index("Head:tip"), 2], p[skeleton.index("Pelvis"), 2]
    feet = [p[skeleton.index(f), 2] for f in FEET]
    assert 1.5 < head - min(feet) < 2.0 and max(feet) < pelvis < head
    # Any batch, one FK call; a KinematicModel takes its tree from the shipped URDF.
    rng = np.random.default_rng(0)
    base, s = random_base_pose(rng, (2, 3)), rng.normal(size=(2, 3, N)) * 0.3
    batch = skeleton.points(base, s)
    assert batch.shape == (2, 3, len(names), 3)
    np.testing.assert_allclose(batch[1, 2], skeleton.points(base[1, 2], s[1, 2]), atol=1e-12)
    model = KinematicModel.from_urdf(default_urdf(), PAPER_JOINTS)
    np.testing.assert_allclose(Skeleton(model).points(base, s), batch, atol=1e-12)


def test_skeleton_of_the_paper_urdf_and_bad_input(skeleton):
    paper = Skeleton(URDF_66, PAPER_JOINTS)
    p = paper.points(np.eye(4), np.zeros(N))
    assert p[paper.index("Head:tip"), 2] - p[paper.index("LeftToe:tip"), 2] > 1.4
    # A model with the shipped URDF's links takes its tree from there: the same joints, the
    # tips (from the shipped person's shapes, scaled) within a few centimetres; another tree
    # needs its own URDF.
    same = Skeleton(KinematicModel.from_urdf(URDF_66, PAPER_JOINTS)).points(np.eye(4), np.zeros(N))
    tips = [i for i, name in enumerate(paper.point_names) if name.endswith(":tip")]
    joints = [i for i in range(len(p)) if i not in tips]
    np.testing.assert_allclose(same[joints], p[joints], atol=1e-12)
    np.testing.assert_allclose(same[tips], p[tips], atol=0.05)
    other = default_urdf().with_name("human_48dof.urdf")
    with pytest.raises(InputError, match="links of the model"):
        Skeleton(KinematicModel.from_urdf(other))
    assert len(Skeleton(KinematicModel.from_urdf(other), urdf=other).chains) == 5
    with pytest.raises(UnknownNameError):
        Skeleton(default_urdf(), ["jNoSuchJoint"])
    with pytest.raises(InputError, match=r"s must have shape"):
        skeleton.points(np.eye(4), np.zeros(N - 1))
    with pytest.raises(InputError, match="non-finite"):
        skeleton.points(np.eye(4), np.full(N, np.nan))
    with pytest.raises(InputError):
        Skeleton(3.0)


# -- the rerun view -------------------------------------------------------------------------------


def _prediction(rng, kind=RefineKind.SOLVED, ood=0.02) -> Prediction:
    s = rng.normal(size=(60, N)) * 0.2
    status = RefineStatus(kind, "" if kind is RefineKind.SOLVED else "why", ())
    return Prediction(s, np.zeros_like(s), kind is RefineKind.SOLVED, status, ood, 1e-3)


def _chunks(path):
    """``{entity: [record batches]}`` of the recording's temporal chunks, and the entities
    with static data."""
    from rerun.chunk import RrdReader

    batches, static = {}, set()
    for chunk in RrdReader(path).store().stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
        else:
            batches.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return batches, static


def _rows(batches, timeline="frame") -> list[int]:
    """The values of ``timeline`` (integers: frames, or nanoseconds) in ``batches``."""
    values = [b[timeline].cast("int64").to_pylist() for b in batches if timeline in b.schema.names]
    return sorted(v for column in values for v in column)


@needs_rerun
def test_rerun_recording_reads_back(tmp_path):
    """Every frame's bodies, IMU series, status and OOD share are in the .rrd on both
    timelines; the truth only where it was given."""
    rng = np.random.default_rng(1)
    frames, path = 12, tmp_path / "out" / "run.rrd"
    poses = _standing(frames, rng)
    with RerunView(default_urdf(), PAPER_JOINTS, path) as view:
        for k in range(frames):
            kind = (RefineKind.SOLVED, RefineKind.FALLBACK, RefineKind.SKIPPED)[k % 3]
            view.log(
                k, k / 60, poses[k], None, _prediction(rng, kind, ood=k / 100),
                truth_s=rng.normal(size=N) * 0.1 if k < frames - 2 else None,
                acc=rng.normal(size=(5, 3)), gyro=rng.normal(size=(5, 3)),
            )  # fmt: skip
        assert view.frames == frames
    assert path.is_file()
    batches, static = _chunks(path)
    bodies = [f"/world/body/{b}" for b in ("estimate", "ahead_30", "ahead_60", "truth")]
    series = ["/imu/acc", "/imu/gyro", "/status/refine", "/status/ood", "/status/latency_ms"]
    for entity in [*bodies, *series, "/status/log"]:
        assert entity in batches, entity
        # Truth: 10 frames with it, then one empty frame that hides it.
        want = list(range(frames - 1)) if entity.endswith("truth") else list(range(frames))
        assert _rows(batches[entity]) == want, entity
        seconds = _rows(batches[entity], "time")
        np.testing.assert_allclose(np.asarray(seconds) / 1e9, np.asarray(want) / 60, atol=1e-6)
    assert {"/world", *bodies} <= static  # the z-up view, the bodies' colours
    refine = [v for b in batches["/status/refine"] for v in b["Scalars:scalars"].to_pylist()]
    assert [int(v[0]) for v in refine] == [(0, 2, 1)[k % 3] for k in range(frames)]
    acc = [v for b in batches["/imu/acc"] for v in b["Scalars:scalars"].to_pylist()]
    assert all(len(v) == 3 * len(IMU_LINKS) for v in acc)
    strips = [
        v for b in batches["/world/body/estimate"] for v in b["LineStrips3D:strips"].to_pylist()
    ]
    assert all(len(v) == 5 for v in strips)  # spine and head, two legs, two arms


@needs_rerun
def test_rerun_view_takes_arrays_and_checks_shapes(tmp_path, skeleton):
    rng = np.random.default_rng(2)
    model = KinematicModel.from_urdf(default_urdf(), PAPER_JOINTS)
    path = tmp_path / "arrays.rrd"
    view = RerunView(model, PAPER_JOINTS, str(path), horizons=(30,))
    ahead = rng.normal(size=(30, N)) * 0.1
    good = dict(frame=0, t=0.0, base_pose=np.eye(4), s_now=np.zeros(N), predictions=ahead)
    view.log(**good)
    bad = [
        ({"predictions": ahead[:20]}, "K >= 30"),
        ({"predictions": ahead[:, :-1]}, "predictions must have shape"),
        ({"s_now": np.zeros(N + 1)}, "s_now must have shape"),
        ({"base_pose": np.ones((4, 4))}, "base_pose"),
        ({"truth_s": np.zeros(3)}, "truth_s must have shape"),
        ({"truth_base_pose": np.eye(4)}, "needs truth_s"),
        ({"acc": np.zeros((4, 3))}, r"acc must have shape \(5, 3\)"),
        ({"gyro": np.full((5, 3), np.inf)}, "non-finite"),
        ({"status": "solved"}, "RefineStatus"),
        ({"ood": float("nan")}, "finite"),
        ({"frame": 1.5}, "integer"),
        ({"t": "now"}, "real number"),
    ]
    for change, message in bad:
        with pytest.raises(InputError, match=message):
            view.log(**(good | change))
    view.log(**(good | {"frame": 1, "t": 1 / 60}))
    assert view.frames == 2
    view.close()
    view.close()
    with pytest.raises(InputError, match="closed"):
        view.log(**good)
    batches, _ = _chunks(path)
    assert _rows(batches["/world/body/ahead_30"]) == [0, 1]
    assert "/world/body/ahead_60" not in batches and "/world/body/truth" not in batches


@pytest.mark.parametrize("target", ["out.txt", "", "spawn2", 3, "http://localhost:9876", ".rrd"])
def test_bad_targets_are_refused(target):
    with pytest.raises(InputError, match="target"):
        check_target(target)


@needs_rerun
def test_targets_and_horizons():
    assert check_target("spawn") == "spawn"
    url = "rerun+http://127.0.0.1:9876/proxy"
    assert check_target(url) == url
    assert str(check_target("a/b.rrd")) == "a/b.rrd"
    with pytest.raises(InputError, match="cannot open the rerun target"):
        RerunView(default_urdf(), PAPER_JOINTS, "rerun+http://bad host/proxy")
    for horizons in [(), (0,), (30, 60, 90), (1.5,)]:
        with pytest.raises(InputError, match="horizons"):
            RerunView(default_urdf(), PAPER_JOINTS, "x.rrd", horizons=horizons)


# -- the filmstrip --------------------------------------------------------------------------------


def test_filmstrip_png(tmp_path):
    """One panel per second (a frame every 0.5 s over 3.5 s: 4 panels), three upright bodies
    per panel, a PNG of 4 panels' size, no partial file left."""
    rng = np.random.default_rng(3)
    count = 8
    poses = _standing(count, rng)
    s = [rng.normal(size=(count, N)) * 0.15 for _ in range(3)]
    path = tmp_path / "figs" / "strip.png"
    fig = filmstrip(default_urdf(), PAPER_JOINTS, poses, *s, np.arange(count) * 0.5, path)
    assert path.is_file() and not list(path.parent.glob("*.partial"))
    assert len(fig.axes) == 4
    import matplotlib.image

    image = matplotlib.image.imread(path)
    assert image.shape[:2] == (PIXELS[1], 4 * PIXELS[0])
    for ax in fig.axes:
        for body in ("now", "truth", "prediction"):
            lines = [line for line in ax.get_lines() if line.get_gid() == body]
            assert len(lines) == 5
            heights = np.concatenate([line.get_ydata() for line in lines])
            assert 1.5 < heights.max() - heights.min() < 2.3  # head high above the feet
            head = max(lines, key=lambda line: line.get_ydata().max())
            assert head.get_ydata()[-1] == heights.max()  # the spine's chain ends at the head
    with pytest.raises(InputError, match="png"):
        filmstrip(default_urdf(), PAPER_JOINTS, poses, *s, np.arange(count), tmp_path / "x.jpg")
    with pytest.raises(InputError, match="s_pred_ahead"):
        filmstrip(default_urdf(), PAPER_JOINTS, poses, *s[:2], s[2][:, :3], np.arange(count),
                  path)  # fmt: skip
    with pytest.raises(InputError, match="increase"):
        filmstrip(default_urdf(), PAPER_JOINTS, poses, *s, np.zeros(count), path)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A tiny untrained PINKP checkpoint of the shipped sample dataset."""
    folder = sample_dataset()
    config = Config.from_dict({"model": {"hidden": 16, "trunk": 32}})
    train = WindowDataset(folder, "train", stride=10)
    torch.manual_seed(0)
    net = build_network(config, train.joints, train.normalization, len(train.imu_links))
    state = describe(config, train, [folder], urdf_hashes([folder])) | {"weights": net.state_dict()}
    path = tmp_path_factory.mktemp("checkpoint") / "tiny.pt"
    save_checkpoint(path, state)
    return path


def test_evaluate_writes_a_filmstrip(checkpoint, tmp_path, capsys):
    from pinkp.evaluate import main

    out = tmp_path / "strip.png"
    assert main(["--checkpoint", str(checkpoint), "--device", "cpu", "--filmstrip", str(out)]) == 0
    assert out.is_file() and f"wrote {out}" in capsys.readouterr().out
    import matplotlib.image

    # The first test sequence of the waving task: 240 frames, windows ending at 9 .. 180, one
    # a second: 3 panels.
    assert matplotlib.image.imread(out).shape[:2] == (PIXELS[1], 3 * PIXELS[0])
    other = tmp_path / "walk.png"
    args = ["--checkpoint", str(checkpoint), "--device", "cpu", "--filmstrip", str(other)]
    assert main([*args, "--filmstrip-task", "forward_walking_normal"]) == 0
    assert other.is_file()
    assert main([*args, "--filmstrip-task", "juggling"]) == 2
    assert "no task 'juggling'" in capsys.readouterr().err
