"""pinkp.runtime.Stream: the packed network against torch, replay against the batched closed-loop
evaluation, timestamps and gaps, and bad input that must neither crash nor touch the state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import IMU_LINKS, PAPER_JOINTS

from pinkp.body import task_links
from pinkp.closed_loop import closed_loop_buffers, closed_loop_predictions
from pinkp.dataset.windows import WindowDataset
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel, refinement_model
from pinkp.nets import PINKP
from pinkp.normalization import Normalization
from pinkp.resources import default_urdf, sample_dataset
from pinkp.runtime import RefineKind, Stream
from pinkp.runtime.network import pack
from pinkp.runtime.replay import read_replay

SAMPLE = "S02_forward_walking_normal.parquet"


@pytest.fixture(scope="module")
def stats():
    n, i = len(PAPER_JOINTS), len(IMU_LINKS)
    rng = np.random.default_rng(0)
    return Normalization(
        acc=(rng.normal(size=(i, 3)), rng.uniform(0.5, 2, (i, 3))),
        ori=(rng.normal(size=(i, 9)) * 0.1, rng.uniform(0.1, 1, (i, 9))),
        s=(rng.normal(size=n) * 0.1, rng.uniform(0.1, 1, n)),
        sdot=(rng.normal(size=n), rng.uniform(1, 3, n)),
    )


@pytest.fixture(scope="module")
def net(stats):
    torch.manual_seed(0)
    return PINKP(PAPER_JOINTS, stats, hidden=32, trunk=64).eval()


@pytest.fixture(scope="module")
def model():
    return KinematicModel.from_urdf(default_urdf(), joints=PAPER_JOINTS)


@pytest.mark.parametrize("precision, atol", [("float32", 1e-5), ("float16", 5e-3), ("int8", 5e-2)])
def test_packed_network_matches_torch(net, precision, atol):
    """float32 weights: torch's outputs up to summation order; float16: within the rounding
    of the weights (2^-11 relative), int8 within theirs (half a step of 1/127 of each output's
    largest weight), measured on this network's outputs of size ~1-10."""
    rng = np.random.default_rng(1)
    packed = pack(net, precision)
    for scale in (1.0, 30.0):  # 30: far beyond the clip, and out of distribution
        x = [rng.normal(size=s) * scale for s in ((10, 5, 3), (10, 5, 9), (9, 31), (9, 31))]
        s, sdot, ood = packed.forward(*(a.ravel() for a in x))
        inputs = [torch.tensor(a, dtype=torch.float32)[None] for a in x]
        with torch.no_grad():
            ts, tv = net(*inputs)
        np.testing.assert_allclose(s.reshape(60, 31), ts[0].numpy(), atol=atol)
        np.testing.assert_allclose(sdot.reshape(60, 31), tv[0].numpy(), atol=atol)
        assert ood == pytest.approx(float(net.ood_score(*inputs)[0]), abs=1e-6)


def test_packed_motion_gate_matches_torch_and_a_shut_gate_holds(stats):
    """A network with the motion gate: the packed copy gives torch's outputs; with every gate
    shut (a bias of -50: a sigmoid of 2e-22) both predict every joint to stay at the buffer's
    last state for all K steps, while the velocities are untouched."""
    torch.manual_seed(3)
    gated = PINKP(PAPER_JOINTS, stats, hidden=32, trunk=64, motion_gate=True).eval()
    rng = np.random.default_rng(4)
    x = [rng.normal(size=s) for s in ((10, 5, 3), (10, 5, 9), (9, 31), (9, 31))]
    inputs = [torch.tensor(a, dtype=torch.float32)[None] for a in x]
    outputs = []
    for bias in (None, -50.0):
        if bias is not None:
            torch.nn.init.constant_(gated.gate_head.bias, bias)
        s, sdot, _ = pack(gated, "float32").forward(*(a.ravel() for a in x))
        with torch.no_grad():
            ts, tv = gated(*inputs)
        np.testing.assert_allclose(s.reshape(60, 31), ts[0].numpy(), atol=1e-5)
        np.testing.assert_allclose(sdot.reshape(60, 31), tv[0].numpy(), atol=1e-5)
        outputs.append((s.reshape(60, 31), sdot))
    (open_s, open_sdot), (shut_s, shut_sdot) = outputs
    np.testing.assert_allclose(shut_s, np.broadcast_to(x[2][-1], (60, 31)), atol=1e-6)
    assert np.abs(open_s - shut_s).max() > 1e-2
    np.testing.assert_array_equal(open_sdot, shut_sdot)


def test_packed_network_reads_its_buffer_as_the_closed_loop(stats):
    """A network told its buffer's source: the packed copy (flag folded into a bias) gives
    torch's outputs for a closed-loop buffer, which differ from those for a measured one; a
    batch may mix both, row by row; a measured buffer anchors the first step."""
    torch.manual_seed(1)
    told = PINKP(PAPER_JOINTS, stats, hidden=32, trunk=64, buffer_source=True)
    told.eval()
    rng = np.random.default_rng(2)
    x = [rng.normal(size=s) for s in ((10, 5, 3), (10, 5, 9), (9, 31), (9, 31))]
    s, sdot, _ = pack(told, "float32").forward(*(a.ravel() for a in x))
    inputs = [torch.tensor(a, dtype=torch.float32)[None] for a in x]
    with torch.no_grad():
        loop_s, loop_sdot = told(*inputs, loop=True)
        truth_s, _ = told(*inputs)
        both_s, _ = told(*(torch.cat([a, a]) for a in inputs), loop=torch.tensor([0.0, 1.0]))
    np.testing.assert_allclose(s.reshape(60, 31), loop_s[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(sdot.reshape(60, 31), loop_sdot[0].numpy(), atol=1e-5)
    assert float((loop_s - truth_s).abs().max()) > 1e-3
    torch.testing.assert_close(both_s, torch.cat([truth_s, loop_s]))
    # A measured buffer's first step is its extrapolation at the last velocity; the closed
    # loop's first step is the network's own.
    s_buffer = inputs[2][0]
    extrapolated = 2 * s_buffer[-1] - s_buffer[-2]
    torch.testing.assert_close(truth_s[0, 0], extrapolated, rtol=0, atol=1e-6)
    assert float((loop_s[0, 0] - extrapolated).abs().max()) > 1e-3


@pytest.fixture
def context_net(net):
    """``net`` with the refinement's context joints solved, as ``[data] refine_context``."""
    net.refine_context = True
    yield net
    net.refine_context = False


@pytest.mark.parametrize("refine", [None, "clarabel", "context"])
def test_replay_equals_the_closed_loop_evaluation(net, refine, request):
    """Replaying a test sequence through Stream gives the batched closed-loop evaluation's
    predictions (the same Rust code, so to rounding); with the context joints solved too
    (a model with the held joints that move the refined links after the network's), which
    changes them."""
    folder = sample_dataset()
    ds = WindowDataset(
        folder, "test", PAPER_JOINTS, IMU_LINKS, stride=1, tasks=["forward_walking_normal"]
    )
    links = task_links("forward_walking_normal", ds.locomotion_tasks)
    context = refine == "context"
    if context:
        net = request.getfixturevalue("context_net")
    model_of_subject = refinement_model(
        ds.subject_urdfs[0], PAPER_JOINTS, {}, links if context else ()
    )
    assert model_of_subject.dofs == len(PAPER_JOINTS) + 2 * context  # the knees' third axes
    stream = Stream(net, IMU_LINKS, model_of_subject, refine=refine and "clarabel",
                    refine_links=links)  # fmt: skip
    preds = list(stream.replay(folder / SAMPLE))
    mode = "refined" if refine else "predicted"
    s, sdot, fallbacks = closed_loop_predictions(net, ds, mode, (1, 30, 60))
    if context:
        net.refine_context = False
        held = closed_loop_predictions(net, ds, mode, (1, 30, 60))[0]
        assert float((held - s).abs().max()) > 1e-3
    assert fallbacks == 0
    assert len(s) == len(ds) == len(preds) - 59
    for w in (0, len(ds) // 2, len(ds) - 1):
        for j, step in enumerate((1, 30, 60)):
            np.testing.assert_allclose(preds[w].s[step - 1], s[w, j].numpy(), atol=1e-5)
            np.testing.assert_allclose(preds[w].sdot[step - 1], sdot[w, j].numpy(), atol=1e-4)
    statuses = {(p.status.kind, p.status.reason) for p in preds}  # notes: the OOD windows
    if refine:
        assert statuses == {(RefineKind.SOLVED, "")} and all(p.refined for p in preds)
    else:
        assert statuses == {(RefineKind.SKIPPED, "refine=None")}
        assert {p.status.headline for p in preds} == {"skipped: refine=None"}
    noted = next(p.status for p in preds if p.status.notes)
    assert str(noted) == "; ".join([noted.headline, *noted.notes])


def test_a_loop_from_rest_replays_as_the_closed_loop_evaluation_from_rest(net):
    """``start="rest"``: Stream.replay and the batched closed loop both start from zeros with
    the recording's IMU history and agree (to rounding); the start changes the predictions,
    most at the start, and the training buffers hold zeros where the loop started."""
    folder = sample_dataset()
    ds = WindowDataset(
        folder, "test", PAPER_JOINTS, IMU_LINKS, stride=1, tasks=["forward_walking_normal"]
    )
    links = task_links("forward_walking_normal", ds.locomotion_tasks)
    model_of_subject = refinement_model(ds.subject_urdfs[0], PAPER_JOINTS, {}, ())
    stream = Stream(net, IMU_LINKS, model_of_subject, refine="clarabel", refine_links=links)
    preds = list(stream.replay(folder / SAMPLE, start="rest"))
    s, sdot, _ = closed_loop_predictions(net, ds, "refined", (1, 30), start="rest")
    truth_start = closed_loop_predictions(net, ds, "refined", (1, 30))[0]
    assert len(s) == len(preds) - 59
    for w in (0, len(ds) // 2, len(ds) - 1):
        for j, step in enumerate((1, 30)):
            np.testing.assert_allclose(preds[w].s[step - 1], s[w, j].numpy(), atol=1e-5)
            np.testing.assert_allclose(preds[w].sdot[step - 1], sdot[w, j].numpy(), atol=1e-4)
    first = float((s[0] - truth_start[0]).abs().max())
    assert first > 1e-3
    recording = read_replay(folder / SAMPLE, IMU_LINKS, PAPER_JOINTS)
    assert float(np.abs(recording["s"][: ds.window - 1]).max()) > 1e-3  # not a rest start
    buffers = closed_loop_buffers(net, ds, "refined", [0], start="rest")[0]
    assert not buffers[0][: ds.window - 1].any() and not buffers[1][: ds.window - 1].any()
    with pytest.raises(InputError, match="start must be one of"):
        closed_loop_predictions(net, ds, "refined", (1,), start="calibration")
    with pytest.raises(InputError, match="start must be one of"):
        next(stream.replay(folder / SAMPLE, start="calibration"))


def test_packed_network_without_residual_predicts_from_the_mean(stats):
    """``residual=False``: the packed copy gives torch's outputs, and neither starts from the
    buffer: shifting the whole s buffer by a constant changes the prediction by far less than
    the shift (a residual network's moves with it)."""
    torch.manual_seed(5)
    rng = np.random.default_rng(6)
    x = [rng.normal(size=s) for s in ((10, 5, 3), (10, 5, 9), (9, 31), (9, 31))]
    shifted = [*x[:2], x[2] + 1e-3, x[3]]
    moved = {}
    for residual in (True, False):
        net = PINKP(PAPER_JOINTS, stats, hidden=32, trunk=64, residual=residual).eval()
        packed = pack(net, "float32")
        s, sdot, _ = packed.forward(*(a.ravel() for a in x))
        with torch.no_grad():
            ts, tv = net(*(torch.tensor(a, dtype=torch.float32)[None] for a in x))
        np.testing.assert_allclose(s.reshape(60, 31), ts[0].numpy(), atol=1e-5)
        np.testing.assert_allclose(sdot.reshape(60, 31), tv[0].numpy(), atol=1e-5)
        s2, _, _ = packed.forward(*(a.ravel() for a in shifted))
        moved[residual] = float(np.median(s2 - s))
    assert moved[True] == pytest.approx(1e-3, rel=0.2) and abs(moved[False]) < 2e-4
    with pytest.raises(InputError, match="motion_gate"):
        PINKP(PAPER_JOINTS, stats, motion_gate=True, residual=False)


@pytest.mark.parametrize("mode", ["predicted", "refined", "refined_paper", "clik", "context"])
def test_torch_closed_loop_equals_rust(net, mode, request):
    """The batched torch closed loop (the baselines' path) gives the Rust one's predictions
    (float32 weights: the same network up to summation order). Over a whole sequence the
    refined loop amplifies those 1e-6 differences (each solve is sensitive to its input and
    feeds the next), so there the first windows agree tightly and the rest on the whole."""
    ds = WindowDataset(sample_dataset(), "test", PAPER_JOINTS, IMU_LINKS, stride=7)
    if mode == "context":  # refined, the context joints solved too
        net, mode = request.getfixturevalue("context_net"), "refined"
    rust = closed_loop_predictions(net, ds, mode, (1, 30, 60), precision="float32")
    torch_ = closed_loop_predictions(net, ds, mode, (1, 30, 60), backend="torch")
    for a, b in zip(rust[:2], torch_[:2], strict=True):
        torch.testing.assert_close(a[:10], b[:10], rtol=0, atol=1e-3)
        assert (a - b).abs().median() < 1e-4
        if mode == "predicted":
            torch.testing.assert_close(a, b, rtol=0, atol=1e-3)
    assert rust[2] == torch_[2] == 0
    with pytest.raises(InputError, match="backend must be"):
        closed_loop_predictions(net, ds, mode, (1,), backend="cuda")


def test_torch_backend_equals_rust(net, model):
    frames = read_replay(sample_dataset() / SAMPLE, IMU_LINKS, PAPER_JOINTS)
    a, b = (
        Stream(net, IMU_LINKS, model, backend=k, precision="float32") for k in ("rust", "torch")
    )
    for k in range(20):
        x = frames["acc"][k], frames["ori"][k], frames["gyro"][k]
        pa, pb = a.step(*x), b.step(*x)
        np.testing.assert_allclose(pa.s, pb.s, atol=1e-4)
        assert pa.status == pb.status and pa.ood == pytest.approx(pb.ood, abs=1e-6)


def _frames(count):
    f = read_replay(sample_dataset() / SAMPLE, IMU_LINKS, PAPER_JOINTS)
    return [(f["acc"][k], f["ori"][k], f["gyro"][k]) for k in range(count)]


def test_bad_input_raises_and_leaves_the_state(net, model):
    frames = _frames(6)
    stream, clean = (Stream(net, IMU_LINKS, model) for _ in range(2))
    for k, (acc, ori, gyro) in enumerate(frames[:3]):
        stream.step(acc, ori, gyro, t=k / 60)
        clean.step(acc, ori, gyro, t=k / 60)
    acc, ori, gyro = frames[3]
    tilted = ori.copy()
    tilted[0] *= 1.01
    bad = [
        dict(acc=acc[:4]),  # shape
        dict(acc=acc * np.nan),
        dict(ori=tilted),  # not orthonormal
        dict(ori=-ori),  # a reflection
        dict(gyro=np.full((5, 3), np.inf)),
        dict(base_pose=np.eye(4) * 2),
        dict(base_twist=np.zeros(5)),
        dict(link_velocity=np.zeros((4, 6))),  # without the base state
        dict(t=2 / 60),  # out of order
        dict(t=2.2 / 60),  # repeated (less than half a period later)
        dict(t=2 / 60 + 61 / 60),  # a gap too long to bridge
        dict(t=float("nan")),
    ]
    for change in bad:
        args = dict(acc=acc, ori=ori, gyro=gyro, t=3 / 60) | change
        with pytest.raises(InputError):
            stream.step(**args)
    a, b = stream.step(acc, ori, gyro, t=3 / 60), clean.step(acc, ori, gyro, t=3 / 60)
    np.testing.assert_array_equal(a.s, b.s)
    np.testing.assert_array_equal(a.sdot, b.sdot)


def test_gaps_are_bridged_with_predictions(net, model):
    frames = _frames(8)
    stream = Stream(net, IMU_LINKS, model, refine=None)
    last = None
    for k in range(3):
        last = stream.step(*frames[k], t=k / 60)
    jumped = stream.step(*frames[5], t=5 / 60)
    assert jumped.bridged == 2 and jumped.status.notes == ("bridged 2 missing frames",)
    # What the stream pushed for frames 3 and 4 are steps 2 and 3 of the last prediction.
    reference = Stream(net, IMU_LINKS, model, refine=None)
    for k in range(3):
        reference.step(*frames[k], t=k / 60)
    reference._core.bridge(2)
    expected = reference._core.advance(imu=tuple(np.ravel(x) for x in frames[5][:2]))
    np.testing.assert_allclose(jumped.s.ravel(), expected[0])
    assert last.s.shape == (60, 31)


def test_reset(net, model):
    frames = _frames(12)
    stream = Stream(net, IMU_LINKS, model, refine=None)
    first = stream.step(*frames[0])
    stream.step(*frames[1])
    stream.reset()
    again = stream.step(*frames[0])
    np.testing.assert_array_equal(first.s, again.s)
    with pytest.raises(InputError):
        stream.reset(s=np.zeros(30))
    with pytest.raises(InputError):
        Stream(net, IMU_LINKS, model, refine="ipopt")


def test_replay_report(net, model, tmp_path):
    from pinkp.runtime.__main__ import main, replay_report

    report = replay_report(Stream(net, IMU_LINKS, model), sample_dataset() / SAMPLE)
    assert report["steps"] == 240 - 9 and report["status"] == {"solved": 231}
    assert set(report["pMAE"]) == {"1", "30", "60"}
    assert all(np.isfinite(v) for v in report["pMAE"].values())
    assert report["latency_us"]["p50"] <= report["latency_us"]["p99"]
    assert main(["replay", "--checkpoint", str(tmp_path / "none.pt"), "--data", "x.parquet"]) == 2


def test_link_velocity_measures_every_component(net, model):
    """With the base state and link velocities all six components are refined against: the
    twists the links would have within the joint limits at other joint velocities are
    reachable, and the refined first step moves to them. (One frame fills the whole window, a
    window without motion: the still gate is off here.)"""
    acc, ori, gyro = _frames(1)[0]
    base = dict(base_pose=np.eye(4), base_twist=np.zeros(6))
    plain = Stream(net, IMU_LINKS, model, refine=None, still=False).step(acc, ori, gyro, **base)
    stream = Stream(net, IMU_LINKS, model, still=False)
    inside = np.clip(plain.s[0], *model.joint_limits.T)
    faster = plain.sdot[0] + 0.5
    twists = model.link_twist(stream.refine_links, np.eye(4), np.zeros(6), inside, faster)
    pred = stream.step(acc, ori, gyro, link_velocity=twists, **base)
    assert pred.status.kind is RefineKind.SOLVED and pred.refined
    assert np.abs(pred.sdot[0] - plain.sdot[0]).max() > 1e-2
    np.testing.assert_array_equal(pred.s[1:], plain.s[1:])


def test_closed_loop_leaves_a_sequence_shorter_than_the_window_true(net, tmp_path):
    """A sequence too short for one window (imported clips can be) has no windows and no
    loop: its frames stay ground truth in closed_loop_states, and the others run as
    without it."""
    import json
    import shutil

    from pinkp.closed_loop import closed_loop_states
    from pinkp.dataset import schema

    folder = tmp_path / "ds"
    shutil.copytree(sample_dataset(), folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    test = [r for r in manifest["sequences"] if r["split"] == "test"]
    short = dict(test[0], file="short.parquet", frames=5)
    path = folder / test[0]["file"]
    frame = schema.read_sequence(path).head(5)
    schema.write_sequence(
        folder / "short.parquet",
        {c: frame[c].to_numpy() for c in frame.columns},
        schema.read_metadata(path),
    )
    manifest["sequences"].insert(manifest["sequences"].index(test[0]), short)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with_short = WindowDataset(folder, "test", PAPER_JOINTS, IMU_LINKS, stride=7)
    plain = WindowDataset(sample_dataset(), "test", PAPER_JOINTS, IMU_LINKS, stride=7)
    assert len(with_short) == len(plain)
    s, _ = closed_loop_states(net, with_short, "refined")
    s0, _ = closed_loop_states(net, plain, "refined")
    np.testing.assert_array_equal(s[:5].numpy(), with_short.frames("s")[:5].numpy())
    torch.testing.assert_close(s[5:], s0, rtol=0, atol=1e-5)
    p, _, _ = closed_loop_predictions(net, with_short, "predicted", (1, 30))
    q, _, _ = closed_loop_predictions(net, plain, "predicted", (1, 30))
    torch.testing.assert_close(p, q)


def test_any_real_array_converts_once_at_the_boundary(net, model):
    """Columns read with polars (``df.select(...).to_numpy()`` is column-major, so each row is
    a strided view), float32 and nested lists give the predictions of C-contiguous float64
    arrays; what is not a real array raises the project's InputError, not a bare ValueError."""
    import polars as pl

    from pinkp.columns import base_columns, imu_columns, link_columns

    frame = pl.read_parquet(sample_dataset() / SAMPLE)
    links = ("LeftForeArm", "RightForeArm", "LeftLowerLeg", "RightLowerLeg")

    def select(names):
        values = frame.select(names).to_numpy()
        assert not values.flags.c_contiguous  # what a user gets from polars
        return values

    acc = select([c for link in IMU_LINKS for c in imu_columns(link)["acc"]])
    ori = select([c for link in IMU_LINKS for c in imu_columns(link)["R"]])
    base = base_columns()
    twist = select([*base["v"], *base["w"]])
    position, rotation = select(base["p"]), select(base["R"])
    velocity = select([c for link in links for k in ("v", "w") for c in link_columns(link)[k]])

    def inputs(k, convert):
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rotation[k].reshape(3, 3), position[k]
        return dict(
            acc=convert(acc[k].reshape(5, 3)), ori=convert(ori[k].reshape(5, 3, 3)),
            base_pose=convert(pose), base_twist=convert(twist[k]),
            link_velocity=convert(velocity[k].reshape(4, 6)), t=k / 60,
        )  # fmt: skip

    conversions = {
        "contiguous": np.ascontiguousarray,
        "column-major rows": lambda a: a,
        "lists": lambda a: np.asarray(a).tolist(),
        "float32": lambda a: np.asarray(a, dtype=np.float32),
    }
    predictions = {}
    for name, convert in conversions.items():
        stream = Stream(net, IMU_LINKS, model, refine_links=links)
        predictions[name] = [stream.step(**inputs(k, convert)) for k in range(12)]
    reference = predictions.pop("contiguous")
    assert all(p.refined for p in reference), [str(p.status) for p in reference]
    for name, preds in predictions.items():
        for a, b in zip(reference, preds, strict=True):
            if name == "float32":
                np.testing.assert_allclose(b.s, a.s, atol=1e-3, err_msg=name)
            else:
                np.testing.assert_array_equal(b.s, a.s, err_msg=name)
    stream = Stream(net, IMU_LINKS, model)
    good = inputs(0, np.ascontiguousarray)
    for bad in (dict(base_twist="fast"), dict(acc=[[1, 2, 3]] * 4 + [[1, 2]]), dict(gyro=object())):
        with pytest.raises(InputError):
            stream.step(**(good | bad))


def test_still_means_still(net, model):
    """IMUs that do not move (the same orientations, no free acceleration) for a whole window:
    the stream's prediction holds the refined current state for all K steps at zero velocity;
    without the gate the network predicts motion of its own; a moving window is not held."""
    rng = np.random.default_rng(8)
    ori = np.stack([np.eye(3)] * len(IMU_LINKS))
    acc, gyro = np.zeros((len(IMU_LINKS), 3)), np.zeros((len(IMU_LINKS), 3))
    held = {}
    for still in (True, False):
        stream = Stream(net, IMU_LINKS, model, still=still)
        stream.reset(s=rng.normal(scale=0.1, size=len(PAPER_JOINTS)))
        for k in range(12):
            pred = stream.step(acc, ori, gyro, t=k / 60)
        held[still] = pred
    np.testing.assert_array_equal(
        held[True].s, np.broadcast_to(held[True].s[0], held[True].s.shape)
    )
    np.testing.assert_array_equal(held[True].sdot, 0.0)
    assert np.abs(held[False].s - held[False].s[0]).max() > 1e-3
    stream = Stream(net, IMU_LINKS, model)
    for k in range(12):  # every sensor accelerating: not still
        pred = stream.step(acc + 2.0, ori, gyro, t=k / 60)
    assert np.abs(pred.s - pred.s[0]).max() > 1e-3


@pytest.mark.parametrize("case", ["all still", "forearms turning", "pelvis accelerating"])
def test_the_gate_outside_a_stream_holds_what_the_stream_holds(net, model, case):
    """``held_joints`` on a stream's IMU window flags exactly the joints the stream's gate
    holds (zero velocity, the first step's position at every step), and ``hold_still`` makes a
    prediction made outside the stream what the stream makes of it."""
    from pinkp.body import body_part
    from pinkp.rotations import rot_z
    from pinkp.runtime.still import held_joints, hold_still, still_gate

    m, k = net.window, net.horizon
    forearms = [i for i, link in enumerate(IMU_LINKS) if "ForeArm" in link]
    stream = Stream(net, IMU_LINKS, model, refine=None)
    stream.reset(s=np.random.default_rng(2).normal(scale=0.1, size=len(PAPER_JOINTS)))
    accs, oris = [], []
    for t in range(m):
        acc = np.zeros((len(IMU_LINKS), 3))
        ori = np.stack([np.eye(3)] * len(IMU_LINKS))
        if case == "forearms turning":  # 3 rad/s
            ori[forearms] = rot_z(np.array(0.05 * t))
        if case == "pelvis accelerating":
            acc[IMU_LINKS.index("Pelvis")] = [1.0, 0.0, 0.0]
        pred = stream.step(acc, ori, np.zeros((len(IMU_LINKS), 3)), t=t / 60)
        accs.append(acc)
        oris.append(ori.reshape(-1, 9))
    window = [torch.from_numpy(np.stack(a))[None] for a in (accs, oris)]
    held = held_joints(*window, still_gate(IMU_LINKS, PAPER_JOINTS), len(PAPER_JOINTS))[0]
    expected = {
        "all still": [True] * len(PAPER_JOINTS),
        "forearms turning": [body_part(j) == "lower" for j in PAPER_JOINTS],
        "pelvis accelerating": [False] * len(PAPER_JOINTS),
    }[case]
    assert held.tolist() == expected
    in_stream = (pred.sdot == 0).all(0) & (pred.s == pred.s[:1]).all(0)
    assert in_stream.tolist() == expected
    rng = np.random.default_rng(3)
    s, sdot = (torch.from_numpy(rng.normal(size=(1, k, len(PAPER_JOINTS)))) for _ in range(2))
    gated_s, gated_sdot = hold_still(s, sdot, held[None])
    torch.testing.assert_close(gated_s[0][:, held], s[0, :1, held].expand(k, -1))
    torch.testing.assert_close(gated_s[0][:, ~held], s[0][:, ~held])
    assert (gated_sdot[0][:, held] == 0).all()
    torch.testing.assert_close(gated_sdot[0][:, ~held], sdot[0][:, ~held])
