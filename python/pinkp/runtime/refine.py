"""The run-time refinement (DESIGN §5, "Inference") for Python callers: :class:`Refiner` solves
one step's cone program in Rust (``pinkp_kin::refine``: Clarabel, one solver updated in
place), :func:`refine_states` many independent ones in parallel. The program:

``min |W_s (s - s̃)|² + |W_v (ṡ - ṡ̃)|²  s.t.  |M_i (G_i(s, ṡ) - v_i)|² <= ε_i,  lower <= s <= upper``

with the MIXED twists ``G_i`` of the refinement links linearised at the prediction (and, with
``relinearizations``, again at each solution); ``tolerance`` is Clarabel's gap and feasibility
tolerance."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pinkp import _pinkp_kin
from pinkp.kinematics import KinematicModel


def _flat(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).ravel()


class Refiner:
    """One refinement problem for ``model`` and the twists of ``links``, built once."""

    def __init__(
        self,
        model: KinematicModel,
        links: Sequence[str],
        epsilon: float | Sequence[float],
        position_weight: Sequence[float] | None = None,
        velocity_weight: Sequence[float] | None = None,
        relinearizations: int = 0,
        tolerance: float = 1e-8,
    ):
        self.model, self.links = model, tuple(links)
        eps = np.broadcast_to(np.asarray(epsilon, dtype=np.float64), (len(self.links),))
        weights = [
            None if w is None else list(map(float, w)) for w in (position_weight, velocity_weight)
        ]
        self._rust = _pinkp_kin.Refiner(
            model._rust, list(self.links), eps.tolist(), *weights, relinearizations, tolerance
        )

    def refine(self, base_pose, base_twist, s, sdot, link_velocity, mask):
        """``(s, sdot, status)``: ``base_pose (4, 4)``, ``base_twist (6,)``, the prediction
        ``s``, ``sdot`` ``(n,)``, measured ``link_velocity (D, 6)`` and its ``mask (D, 6)``
        (1 measured, 0 not); status ``"solved"`` or ``"fallback: <Clarabel status>"`` (then
        the prediction is returned unchanged)."""
        return self._rust.refine(*map(_flat, (base_pose, base_twist, s, sdot, link_velocity, mask)))


def refine_states(
    model: KinematicModel,
    links: Sequence[str],
    epsilon: float | Sequence[float],
    base_pose,
    base_twist,
    s,
    sdot,
    link_velocity,
    mask,
    position_weight: Sequence[float] | None = None,
    velocity_weight: Sequence[float] | None = None,
    relinearizations: int = 0,
    tolerance: float = 1e-8,
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """:meth:`Refiner.refine` for N states at once (``(N, ...)`` arrays), in parallel."""
    s = np.asarray(s, dtype=np.float64)
    eps = np.broadcast_to(np.asarray(epsilon, dtype=np.float64), (len(links),)).tolist()
    weights = [
        None if w is None else list(map(float, w)) for w in (position_weight, velocity_weight)
    ]
    out_s, out_sdot, status = _pinkp_kin.refine_states(
        model._rust, list(links), eps, *weights, relinearizations, tolerance,
        *map(_flat, (base_pose, base_twist, s, sdot, link_velocity, mask)),
    )  # fmt: skip
    return out_s.reshape(s.shape), out_sdot.reshape(s.shape), status
