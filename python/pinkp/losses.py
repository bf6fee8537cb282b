"""Data-fit and physics-informed losses (DESIGN.md §5), each averaged over the batch.

``L_pos = 1/(2K) Σ_t ||s̃_t - s_t||²`` and ``L_vel`` likewise (so ``L_data = L_pos + L_vel``);
``L_FK = 1/(DK) Σ_i Σ_t (||F_p(q̃_t) - p_t||² + ||F_R(q̃_t) - R_t||²)`` with the rotation
difference taken on the flattened matrices; ``L_DK = 1/(DK) Σ_i Σ_t ||G(q̃_t, ν̃_t) - v_t||²``,
with ``q̃ = (true base pose, predicted s)`` and ``ν̃ = (true base twist, predicted ṡ)``, over the
D links selected per sample (lower legs for locomotion tasks, plus forearms for whole-body
tasks). Each subject is evaluated on its own kinematic model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from pinkp.data.motion import LOCOMOTION_TASKS
from pinkp.kinematics import KinematicModel, physics_loss

LOWER_LEGS = ("LeftLowerLeg", "RightLowerLeg")


@dataclass(frozen=True)
class LossWeights:
    """λ1..λ4 of ``L_total``; a zero weight switches its term off (and skips computing it)."""

    pos: float = 1.0
    vel: float = 1.0
    fk: float = 1.0
    dk: float = 1.0


def data_losses(s_pred, sdot_pred, s, sdot) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L_pos, L_vel)``."""
    horizon = s.shape[-2]
    l_pos = (s_pred - s).square().sum((-1, -2)).mean() / (2 * horizon)
    l_vel = (sdot_pred - sdot).square().sum((-1, -2)).mean() / (2 * horizon)
    return l_pos, l_vel


def link_mask(tasks: Sequence[str], task_index: torch.Tensor, links: Sequence[str]) -> torch.Tensor:
    """``(B, L)`` 1 where link l counts for the sample's task: lower legs always, the other
    links (the forearms) for whole-body tasks only."""
    whole_body = torch.tensor([t not in LOCOMOTION_TASKS for t in tasks])[task_index]
    always = torch.tensor([link in LOWER_LEGS for link in links])
    return (always[None, :] | whole_body[:, None]).to(torch.get_default_dtype())


class PhysicsLoss:
    """``L_FK`` and ``L_DK`` over the links ``links``, with one kinematic model per subject.

    Uses :func:`pinkp.kinematics.physics_loss`: value and gradient in one Rust pass.
    """

    def __init__(
        self, models: Mapping[int, KinematicModel], links: Sequence[str], tasks: Sequence[str]
    ):
        self.models, self.links, self.tasks = dict(models), list(links), tuple(tasks)

    def __call__(
        self, batch: Mapping[str, torch.Tensor], s_pred, sdot_pred, fk: bool = True, dk: bool = True
    ):
        mask = link_mask(self.tasks, batch["task"], self.links).to(s_pred)
        batch_size, horizon = s_pred.shape[:2]
        # 1/(D K) per sample (D = its active links), then the batch mean.
        weight = (mask / mask.sum(-1, keepdim=True))[:, None, :].expand(-1, horizon, -1) / (
            horizon * batch_size
        )
        subjects = sorted(self.models)
        index = torch.searchsorted(torch.tensor(subjects), batch["subject"].cpu())
        return physics_loss(
            [self.models[k] for k in subjects],
            self.links,
            batch["base_pose"],
            batch["base_twist"],
            s_pred,
            sdot_pred,
            batch["link_p"],
            batch["link_R"],
            batch["link_v"] if dk else None,
            weight if fk else torch.zeros_like(weight),
            weight if dk else None,
            model_index=index[:, None].expand(-1, horizon),
        )
