"""Closed-loop evaluation (the paper's protocol): each test sequence runs through the run-time
stream from its start, the joint-state buffer fed with the network's own first steps
(``"predicted"``) or with the refined ones (``"refined"``), after starting from the ground
truth of the first ``M-1`` frames. The sequences go through the Rust stream core in parallel
(``pinkp._pinkp_kin.closed_loop_sequences``), the same code as :class:`pinkp.runtime.Stream`,
and the predictions are returned for the windows of a :class:`pinkp.data.WindowDataset`, in
its order, so the metrics of :mod:`pinkp.evaluate` apply unchanged.

Measurements come from the IMUs alone (:mod:`pinkp.runtime.measure`), as in a live stream; the
refinement links are those of the physics losses: the lower legs, plus the forearms for
whole-body tasks. Each subject is refined with its own model.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from pinkp import _pinkp_kin
from pinkp.body import task_links
from pinkp.data.windows import WindowDataset
from pinkp.errors import InputError
from pinkp.kinematics import KinematicModel
from pinkp.nets import PINKP
from pinkp.runtime.measure import Measurer
from pinkp.runtime.network import DEFAULT_PRECISION, pack
from pinkp.runtime.refine import refine_options
from pinkp.runtime.stream import DEFAULT_EPSILON, read_replay

MODES = ("predicted", "refined")


def closed_loop_predictions(
    net: PINKP,
    dataset: WindowDataset,
    mode: str,
    steps: Sequence[int],
    epsilon: float = DEFAULT_EPSILON,
    precision: str = DEFAULT_PRECISION,
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """``(s, sdot, fallbacks)``: predictions ``(windows, len(steps), n)`` at the 1-based
    horizon ``steps`` for every window of ``dataset``, and the number of steps whose
    refinement fell back to the prediction."""
    if mode not in MODES:
        raise InputError(f"mode must be one of {MODES}, got {mode!r}")
    packed = pack(net, precision)  # copies the weights to host memory; net stays put
    keep = [step - 1 for step in steps]
    m, k = dataset.window, dataset.horizon
    models: dict[str, KinematicModel] = {}
    results: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    fallbacks = 0
    groups: dict[tuple[str, tuple[str, ...]], list[int]] = {}
    for index, (_, key, record) in enumerate(dataset.records):
        links = task_links(record["task"], dataset.locomotion_tasks)
        groups.setdefault((key, links), []).append(index)
    for (key, links), indices in groups.items():
        if key not in models:
            urdf = dataset.subject_urdfs[dataset.subjects.index(key)]
            models[key] = KinematicModel.from_urdf(urdf, joints=dataset.joints)
        model = models[key]
        measure = Measurer(model, dataset.imu_links, links)
        sequences = []
        for index in indices:
            folder, _, record = dataset.records[index]
            f = read_replay(folder / record["file"], dataset.imu_links, dataset.joints)
            arrays = [f["acc"], f["ori"], f["s"][: m - 1], f["sdot"][: m - 1]]
            if mode == "refined":
                x = measure(f["ori"], f["gyro"])
                arrays += [x.base_pose, x.base_twist, x.link_velocity, x.mask]
            else:
                arrays += [np.zeros(0)] * 4
            sequences.append([np.ascontiguousarray(a, dtype=np.float64).ravel() for a in arrays])
        spec = refine_options(links, epsilon) if mode == "refined" else None
        runs = _pinkp_kin.closed_loop_sequences(model._rust, packed, sequences, keep, spec)
        for index, (s, sdot, fell_back) in zip(indices, runs, strict=True):
            results[index] = (s, sdot)
            fallbacks += fell_back
    n = len(dataset.joints)
    s_all, sdot_all = [], []
    for index in range(len(dataset.records)):
        s, sdot = (a.reshape(-1, len(keep), n) for a in results[index])
        frames = len(s) + m - 1
        rows = np.arange(m - 1, frames - k + 1, dataset.stride) - (m - 1)
        s_all.append(s[rows])
        sdot_all.append(sdot[rows])
    to_torch = [torch.from_numpy(np.concatenate(a)).float() for a in (s_all, sdot_all)]
    return to_torch[0], to_torch[1], fallbacks
