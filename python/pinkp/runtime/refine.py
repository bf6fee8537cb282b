"""The run-time refinement (docs/design.md §5, "Inference") for Python callers: :class:`Refiner`
solves one step's cone program in Rust (``pinkp_kin::refine``: Clarabel, one solver updated in
place), :func:`refine_states` many independent ones in parallel. The program:

``min |W_s (s - s̃)|² + |W_v (ṡ - ṡ̃)|² + w Σ σ_i²  s.t.  |M_i (G_i(s, ṡ) - v_i)|² <= ε_i,
|m_i log(R_i(s) R̂_iᵀ)| <= √ε_R,i + σ_i,  σ_i >= 0,  lower <= s <= upper``

with the MIXED twists ``G_i`` and world rotations ``R_i`` of the refinement links (measured
``v_i``, ``R̂_i``; a rotation only where its weight ``m_i`` is given and > 0, which the paper's
refinement leaves out) linearised at the prediction (and, with
``relinearizations``, again at each solution); ``tolerance`` is Clarabel's gap and feasibility
tolerance, by default ``DEFAULT_TOLERANCE`` (1e-10, tighter than Clarabel's 1e-8: the error of
the step goes as the square root of the gap where a constraint is weakly active; see
``pinkp_kin::refine``).

What became of a step is a :class:`RefineStatus`: a :class:`RefineKind` (solved, skipped,
fallback), the reason and notes; ``str()`` of it is the text for logs and files."""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pinkp import _pinkp_kin
from pinkp.kinematics import KinematicModel

DEFAULT_TOLERANCE = _pinkp_kin.DEFAULT_TOLERANCE
#: ``ε_R`` of a measured link rotation, rad²: (3 deg)² (``pinkp_kin::refine``).
DEFAULT_ROTATION_EPSILON = _pinkp_kin.DEFAULT_ROTATION_EPSILON
#: ``w`` of a rotation cone's slack ``σ`` (``|r| <= √ε_R + σ``, ``w σ²`` in the objective):
#: the cone is soft, so an orientation the joints cannot reach bends the solution instead of
#: making the program infeasible.
ROTATION_SLACK_WEIGHT = _pinkp_kin.ROTATION_SLACK_WEIGHT


class RefineKind(enum.Enum):
    """What the refinement did with a step's first predicted state."""

    #: Replaced by the solution of the cone program.
    SOLVED = "solved"
    #: Not refined: no refiner, or nothing measured (the reason says which).
    SKIPPED = "skipped"
    #: Left as predicted because the solver did not solve (the reason is its status).
    FALLBACK = "fallback"


@dataclass(frozen=True)
class RefineStatus:
    """A step's refinement outcome: ``kind``, ``reason`` (why it was skipped, or the solver's
    status on a fallback; empty when solved) and ``notes`` (bridged frames, out of
    distribution). ``str(status)`` is ``"solved"``, ``"skipped: <reason>"`` or ``"fallback:
    <solver status>"``, then the notes, joined by ``"; "``."""

    kind: RefineKind
    reason: str = ""
    notes: tuple[str, ...] = ()

    @property
    def headline(self) -> str:
        """The kind and reason, without the notes (what a summary counts)."""
        return f"{self.kind.value}: {self.reason}" if self.reason else self.kind.value

    def __str__(self) -> str:
        return "; ".join([self.headline, *self.notes])


#: The Rust core's step kinds; ``Predicted`` (nothing refined) is :data:`RefineKind.SKIPPED`.
_KINDS = {
    _pinkp_kin.StepKind.Predicted: RefineKind.SKIPPED,
    _pinkp_kin.StepKind.Solved: RefineKind.SOLVED,
    _pinkp_kin.StepKind.Fallback: RefineKind.FALLBACK,
}


def refine_status(core: tuple, notes: Sequence[str] = ()) -> RefineStatus:
    """The :class:`RefineStatus` of the Rust core's ``(StepKind, reason)``."""
    kind, reason = core
    return RefineStatus(_KINDS[kind], reason, tuple(notes))


def _flat(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).ravel()


def _rotation(link_rotation, rotation_mask) -> dict[str, np.ndarray]:
    """The optional rotation arrays as the Rust core's keyword arguments (both or neither:
    the core says so when only one is given)."""
    given = {"link_rotation": link_rotation, "rotation_mask": rotation_mask}
    return {k: _flat(v) for k, v in given.items() if v is not None}


def refine_options(
    links: Sequence[str],
    epsilon: float | Sequence[float],
    rotation_epsilon: float | Sequence[float] = DEFAULT_ROTATION_EPSILON,
    position_weight: Sequence[float] | None = None,
    velocity_weight: Sequence[float] | None = None,
    relinearizations: int = 0,
    tolerance: float = DEFAULT_TOLERANCE,
    context_prior: Sequence[float] = (),
) -> dict:
    """The refinement's specification as the Rust core takes it: the twists of ``links``,
    ``epsilon`` (one or per link, squared twist units), ``rotation_epsilon`` (one or per link,
    rad², for the links' rotations where they are measured), ``W_s`` / ``W_v`` (default 1),
    ``relinearizations`` (0..3), Clarabel's ``tolerance`` and ``context_prior``, the prior
    positions of the model's last degrees of freedom, joints the caller does not give that the
    refinement solves from there and drops (:func:`pinkp.kinematics.refinement_model`'s
    ``context_links``)."""
    weights = [
        None if w is None else [float(x) for x in w] for w in (position_weight, velocity_weight)
    ]

    def per_link(value) -> list[float]:
        return np.broadcast_to(np.asarray(value, dtype=np.float64), (len(links),)).tolist()

    return {
        "frames": list(links),
        "epsilon": per_link(epsilon),
        "rotation_epsilon": per_link(rotation_epsilon),
        "position_weight": weights[0],
        "velocity_weight": weights[1],
        "relinearizations": int(relinearizations),
        "tolerance": float(tolerance),
        "context_prior": [float(x) for x in context_prior],
    }


class Refiner:
    """One refinement problem for ``model`` and the twists of ``links``, built once; the
    options are :func:`refine_options`'."""

    def __init__(self, model: KinematicModel, links: Sequence[str], epsilon, **options):
        self.model, self.links = model, tuple(links)
        self._rust = _pinkp_kin.Refiner(model._rust, refine_options(links, epsilon, **options))

    def refine(
        self, base_pose, base_twist, s, sdot, link_velocity, mask, link_rotation=None,
        rotation_mask=None,
    ):  # fmt: skip
        """``(s, sdot, status)``: ``base_pose (4, 4)``, ``base_twist (6,)``, the prediction
        ``s``, ``sdot`` ``(n,)``, measured ``link_velocity (D, 6)`` and its ``mask (D, 6)``
        (1 measured, 0 not), optionally the links' measured world rotations ``link_rotation
        (D, 3, 3)`` with their weights ``rotation_mask (D,)``; status a :class:`RefineStatus`,
        solved or a fallback (then the prediction is returned unchanged, the reason is
        Clarabel's status)."""
        arrays = map(_flat, (base_pose, base_twist, s, sdot, link_velocity, mask))
        out_s, out_sdot, status = self._rust.refine(
            *arrays, **_rotation(link_rotation, rotation_mask)
        )
        return out_s, out_sdot, refine_status(status)

    @property
    def iterations(self) -> int:
        """Clarabel's interior-point iterations in the last :meth:`refine` (0 when nothing
        was measured)."""
        return self._rust.iterations


def refine_states(
    model: KinematicModel,
    links: Sequence[str],
    epsilon,
    base_pose,
    base_twist,
    s,
    sdot,
    link_velocity,
    mask,
    link_rotation=None,
    rotation_mask=None,
    **options,
) -> tuple[np.ndarray, np.ndarray, list[RefineStatus]]:
    """:meth:`Refiner.refine` for N states at once (``(N, ...)`` arrays), in parallel."""
    s = np.asarray(s, dtype=np.float64)
    out_s, out_sdot, status = _pinkp_kin.refine_states(
        model._rust, refine_options(links, epsilon, **options),
        *map(_flat, (base_pose, base_twist, s, sdot, link_velocity, mask)),
        **_rotation(link_rotation, rotation_mask),
    )  # fmt: skip
    return out_s.reshape(s.shape), out_sdot.reshape(s.shape), [refine_status(x) for x in status]
