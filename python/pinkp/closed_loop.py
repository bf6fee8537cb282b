"""Closed-loop evaluation (the paper's protocol): each test sequence runs through the run-time
stream from its start, the joint-state buffer fed with the network's own first steps
(``"predicted"``) or with the refined ones. The loop starts from the ground truth of the first
``M-1`` frames (``start="truth"``, the paper's protocol) or from the rest state a stream starts
from without it (``start="rest"``: zeros, :meth:`pinkp.runtime.Stream.reset`'s default, where a
user without a motion-capture system starts). ``"refined"`` refines against the IMUs' angular
velocities and orientations (the run time's default, :class:`pinkp.runtime.Stream`),
``"refined_paper"`` against the angular velocities alone (the paper's refinement). ``"clik"`` is
the paper's CLIK buffer: closed-loop inverse kinematics on the IMUs (the last buffered state
moved on by its velocity, then refined against the angular velocities and orientations), the
network's predictions never fed back. The sequences go through the Rust stream core in parallel
(``pinkp._pinkp_kin.closed_loop_sequences``), the same code as :class:`pinkp.runtime.Stream`,
and the predictions are returned for the windows of a
:class:`~pinkp.dataset.windows.WindowDataset`, in its order, so the metrics of
:mod:`pinkp.evaluate` apply unchanged. Networks the Rust network does not pack (the baselines of
:mod:`pinkp.nets.sequence`) run in torch, one batch over all sequences per frame, with the same
Rust stream cores holding window, buffer and refinement (as ``Stream(backend="torch")``).

Measurements come from the IMUs alone (:mod:`pinkp.runtime.measure`), as in a live stream; the
refinement links are those of the physics losses: the lower legs, plus the forearms for
whole-body tasks. Each subject is refined with its own model.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from pinkp import _pinkp_kin
from pinkp.body import FPS, LOSS_LINKS, task_links
from pinkp.dataset.windows import WindowDataset
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel, context_prior, refinement_model
from pinkp.nets import WindowNet
from pinkp.runtime.measure import Measurer
from pinkp.runtime.network import DEFAULT_PRECISION, default_backend, pack
from pinkp.runtime.refine import RefineKind, refine_options, refine_status
from pinkp.runtime.replay import read_replay
from pinkp.runtime.still import still_gate
from pinkp.runtime.stream import DEFAULT_EPSILON, start_states

MODES = ("predicted", "refined", "refined_paper", "clik")
#: The modes that refine, and whether they measure the links' orientations.
REFINED = {"refined": True, "refined_paper": False, "clik": True}


def closed_loop_predictions(
    net: WindowNet,
    dataset: WindowDataset,
    mode: str,
    steps: Sequence[int],
    epsilon: float = DEFAULT_EPSILON,
    precision: str = DEFAULT_PRECISION,
    backend: str | None = None,
    still: bool = True,
    start: str = "truth",
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """``(s, sdot, fallbacks)``: predictions ``(windows, len(steps), n)`` at the 1-based
    horizon ``steps`` for every window of ``dataset``, and the number of steps whose
    refinement fell back to the prediction. ``backend``: ``"rust"`` (the packed network, for
    the dense PINKP network; its default), ``"torch"`` (any network; the default for others).
    ``still``: the run time's still gate (:mod:`pinkp.runtime.still`), as ``Stream``.
    ``start``: one of :data:`pinkp.runtime.stream.STARTS`."""
    keep = [step - 1 for step in steps]
    runs, fallbacks = _run(net, dataset, mode, keep, epsilon, precision, backend, still, start)
    m, k, n = dataset.window, dataset.horizon, len(dataset.joints)
    s_all, sdot_all = [], []
    for s, sdot, _ in runs:
        s, sdot = (a.reshape(-1, len(keep), n) for a in (s, sdot))
        frames = len(s) + m - 1
        rows = np.arange(m - 1, frames - k + 1, dataset.stride) - (m - 1)
        s_all.append(s[rows])
        sdot_all.append(sdot[rows])
    to_torch = [torch.from_numpy(np.concatenate(a)).float() for a in (s_all, sdot_all)]
    return to_torch[0], to_torch[1], fallbacks


def closed_loop_states(
    net: WindowNet,
    dataset: WindowDataset,
    mode: str,
    epsilon: float = DEFAULT_EPSILON,
    precision: str = DEFAULT_PRECISION,
    backend: str | None = None,
    still: bool = True,
    start: str = "truth",
) -> tuple[torch.Tensor, torch.Tensor]:
    """What the closed loop's buffer holds at every frame of every sequence of ``dataset``:
    ``s`` and ``sdot``, each ``(frames, n)`` float32, the sequences one after another in the
    dataset's order; the first ``M-1`` frames of a sequence are where the loop starts (its
    ground truth, or zeros for ``start="rest"``), the others the first step the loop buffered
    there (refined for ``"refined"``). Training on these buffers (``[data]
    closed_loop_fraction``) shows the network the states its own loop feeds it."""
    runs = closed_loop_buffers(net, dataset, mode, None, epsilon, precision, backend, still, start)
    return concatenate_buffers(runs)


def closed_loop_buffers(
    net: WindowNet,
    dataset: WindowDataset,
    mode: str,
    sequences: Sequence[int] | None = None,
    epsilon: float = DEFAULT_EPSILON,
    precision: str = DEFAULT_PRECISION,
    backend: str | None = None,
    still: bool = True,
    start: str = "truth",
) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`closed_loop_states` of the sequences ``sequences`` (indices into
    ``dataset.records``; all when None), one ``(s, sdot)`` pair of ``(frames, n)`` float64
    arrays per sequence, in the order given: the part of the loop one process of a
    distributed training runs (:mod:`pinkp.distributed`)."""
    runs, _ = _run(net, dataset, mode, [0], epsilon, precision, backend, still, start, sequences)
    n = len(dataset.joints)
    return [
        (
            np.concatenate([first[0], s.reshape(-1, n)]),
            np.concatenate([first[1], sdot.reshape(-1, n)]),
        )
        for s, sdot, first in runs
    ]


def concatenate_buffers(
    runs: Sequence[tuple[np.ndarray, np.ndarray]],
) -> tuple[torch.Tensor, torch.Tensor]:
    """The per-sequence buffers of :func:`closed_loop_buffers`, in the dataset's order, as
    two ``(frames, n)`` float32 tensors."""
    return tuple(torch.from_numpy(np.concatenate([run[k] for run in runs])).float() for k in (0, 1))


def _run(
    net: WindowNet,
    dataset: WindowDataset,
    mode: str,
    keep: list[int],
    epsilon: float,
    precision: str,
    backend: str | None,
    still: bool,
    start: str,
    subset: Sequence[int] | None = None,
) -> tuple[list[tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]], int]:
    """Runs the sequences ``subset`` of ``dataset`` (indices into its records; all when
    None) in closed loop: per sequence (in that order) the flat predictions at the 0-based
    steps ``keep`` of every frame from ``M-1`` on, and the start ``(s, sdot)`` of its first
    ``M-1`` frames (``start``: their ground truth, or zeros); and the number of refinement
    fallbacks."""
    if mode not in MODES:
        raise InputError(f"mode must be one of {MODES}, got {mode!r}")
    # The packed Rust network where it packs (weights copied to host memory; net stays put),
    # torch for the other networks.
    if backend not in (None, "rust", "torch"):
        raise InputError(f"backend must be 'rust' or 'torch', got {backend!r}")
    if backend is None:
        backend = default_backend(net)
    packed = pack(net, precision) if backend == "rust" else None
    m = dataset.window
    gate = still_gate(dataset.imu_links, dataset.joints) if still else None
    models: dict[str, KinematicModel] = {}
    results: dict[int, tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]] = {}
    fallbacks = 0
    groups: dict[tuple[str, tuple[str, ...]], list[int]] = {}
    chosen = range(len(dataset.records)) if subset is None else list(subset)
    for index in chosen:
        _, key, record = dataset.records[index]
        links = task_links(record["task"], dataset.locomotion_tasks)
        groups.setdefault((key, links), []).append(index)
    for (key, links), indices in groups.items():
        if key not in models:
            urdf = dataset.subject_urdfs[dataset.subjects.index(key)]
            context = LOSS_LINKS if net.refine_context and mode in REFINED else ()
            models[key] = refinement_model(urdf, dataset.joints, net.held_joints, context)
        model = models[key]
        measure = Measurer(model, dataset.imu_links, links, orientation=REFINED.get(mode, False))
        running, sequences, starts = [], [], []
        for index in indices:
            folder, _, record = dataset.records[index]
            f = read_replay(folder / record["file"], dataset.imu_links, dataset.joints)
            if len(f["s"]) < m:  # too short for one window: no loop, its frames stay true
                results[index] = (np.zeros(0), np.zeros(0), (f["s"], f["sdot"]))
                continue
            running.append(index)
            starts.append(start_states(start, f["s"][: m - 1], f["sdot"][: m - 1]))
            arrays = [f["acc"], f["ori"], *starts[-1]]
            if mode in REFINED:
                x = measure(f["ori"], f["gyro"])
                arrays += [x.base_pose, x.base_twist, x.link_velocity, x.mask]
                rotation = x.rotation_arrays()
                arrays += [rotation["link_rotation"], rotation["rotation_mask"]]
            else:
                arrays += [np.zeros(0)] * 6
            sequences.append([np.ascontiguousarray(a, dtype=np.float64).ravel() for a in arrays])
        if not running:
            continue
        spec = None
        if mode in REFINED:
            prior = context_prior(model, dataset.joints, net.held_joints)
            spec = refine_options(links, epsilon, context_prior=prior)
        clik_dt = 1.0 / FPS if mode == "clik" else None
        if packed is not None:
            runs = _pinkp_kin.closed_loop_sequences(
                model._rust, packed, sequences, keep, spec, clik_dt, gate
            )
        else:
            runs = _torch_closed_loop(
                net, model, sequences, keep, spec, len(dataset.imu_links), clik_dt, gate
            )
        for index, (s, sdot, fell_back), first in zip(running, runs, starts, strict=True):
            results[index] = (s, sdot, first)
            fallbacks += fell_back
    return [results[index] for index in chosen], fallbacks


@torch.no_grad()
def _torch_closed_loop(
    net: WindowNet,
    model: KinematicModel,
    sequences: list,
    keep: list[int],
    spec,
    imus: int,
    clik_dt: float | None,
    gate: dict | None,
) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """What ``closed_loop_sequences`` returns, with the network in torch: per frame, the
    windows of all running sequences in one batch; each sequence's stream core refines and
    buffers its first step exactly as in the Rust loop."""
    m, n, k = net.window, len(net.joints), net.horizon
    device = next(net.parameters()).device
    cores, lengths = [], []
    for arrays in sequences:
        core = _pinkp_kin.StreamCore(model._rust, None, m, imus, n, k, spec, clik_dt, gate)
        core.reset(arrays[2], arrays[3])
        cores.append(core)
        lengths.append(len(arrays[0]) // (3 * imus))
    kept: list[tuple[list, list]] = [([], []) for _ in sequences]
    fallbacks = [0] * len(sequences)
    shapes = ((m, imus, 3), (m, imus, 9), (m - 1, n), (m - 1, n))
    d = len(spec["frames"]) if spec else 0
    for t in range(max(lengths)):
        running = [i for i, length in enumerate(lengths) if t < length]
        for i in running:
            acc, ori = sequences[i][0], sequences[i][1]
            cores[i].push_imu(
                acc[3 * imus * t : 3 * imus * (t + 1)], ori[9 * imus * t : 9 * imus * (t + 1)]
            )
        if t + 1 < m:
            continue
        windows = [cores[i].window() for i in running]
        inputs = [
            torch.from_numpy(np.stack([w[j] for w in windows]).reshape(-1, *shape))
            .float()
            .to(device)
            for j, shape in enumerate(shapes)
        ]
        s, sdot = (x.double().cpu().numpy() for x in net(*inputs, loop=True))
        for row, i in enumerate(running):
            measured = {}
            if spec:
                pose, twist, link, mask, rotation, rotation_mask = sequences[i][4:]
                measured = dict(
                    base_pose=pose[16 * t : 16 * (t + 1)], base_twist=twist[6 * t : 6 * (t + 1)],
                    link_velocity=link[6 * d * t : 6 * d * (t + 1)],
                    mask=mask[6 * d * t : 6 * d * (t + 1)],
                )  # fmt: skip
                if len(rotation):
                    measured["link_rotation"] = rotation[9 * d * t : 9 * d * (t + 1)]
                    measured["rotation_mask"] = rotation_mask[d * t : d * (t + 1)]
            prediction = (s[row].ravel(), sdot[row].ravel())
            out_s, out_sdot, status, _ = cores[i].advance(prediction=prediction, **measured)
            fallbacks[i] += refine_status(status).kind is RefineKind.FALLBACK
            kept[i][0].append(out_s.reshape(k, n)[keep])
            kept[i][1].append(out_sdot.reshape(k, n)[keep])
    return [
        (np.concatenate(a).ravel(), np.concatenate(b).ravel(), f)
        for (a, b), f in zip(kept, fallbacks, strict=True)
    ]
