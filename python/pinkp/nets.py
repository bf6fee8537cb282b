"""The PINKP network (DESIGN.md §5).

Four inputs — the acc and ori windows of the IMUs and the s and ṡ buffers, time flattened — each
go through their own ``Linear(-> 256) + ELU``; the concatenation goes through a shared trunk
``Linear(512) + ELU -> Linear(512) + ELU``, then through two parallel blocks of the same shape,
one for the upper and one for the lower body, each with linear heads giving s and ṡ of its
joints for all K steps. Which block a joint belongs to comes from :func:`pinkp.body.body_part`.

Inputs are normalised inside the network with the training split's statistics (stored in the
checkpoint with the weights; standard deviations floored at physical scales,
pinkp.data.windows.STD_FLOORS) and clipped to ±:data:`INPUT_CLIP` standard deviations, so an
input the training data never showed cannot drive the network arbitrarily far.
:meth:`PINKP.ood_score` says how much of a window lies beyond :data:`OOD_K` standard
deviations. With the buffer, joint positions are predicted as offsets from the last buffered
state; without it (the ``use_buffer=False`` ablation) absolutely.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pinkp.body import body_part
from pinkp.data.windows import Normalization

#: Normalised inputs are clipped to this many standard deviations of the training data.
INPUT_CLIP = 8.0
#: A normalised input feature beyond this many standard deviations is out of distribution.
OOD_K = 4.0
#: A window is out of distribution when more than this fraction of its features are.
OOD_WINDOW = 0.05


def _block(inputs: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, outputs), nn.ELU())


class PINKP(nn.Module):
    def __init__(
        self,
        joints: Sequence[str],
        normalization: Normalization,
        imus: int = 5,
        window: int = 10,
        horizon: int = 60,
        hidden: int = 256,
        trunk: int = 512,
        use_buffer: bool = True,
    ):
        super().__init__()
        self.joints, self.window, self.horizon, self.use_buffer = (
            tuple(joints),
            window,
            horizon,
            use_buffer,
        )
        n = len(self.joints)
        parts = [body_part(j) for j in self.joints]
        self.register_buffer(
            "upper_index", torch.tensor([i for i, p in enumerate(parts) if p == "upper"])
        )
        self.register_buffer(
            "lower_index", torch.tensor([i for i, p in enumerate(parts) if p == "lower"])
        )
        for name, (mean, std) in vars(normalization).items():
            self.register_buffer(f"{name}_mean", torch.as_tensor(mean, dtype=torch.float32))
            self.register_buffer(f"{name}_std", torch.as_tensor(std, dtype=torch.float32))
        self.acc_in = _block(window * imus * 3, hidden)
        self.ori_in = _block(window * imus * 9, hidden)
        inputs = 2
        if use_buffer:
            self.s_in = _block((window - 1) * n, hidden)
            self.sdot_in = _block((window - 1) * n, hidden)
            inputs = 4
        self.trunk = nn.Sequential(_block(inputs * hidden, trunk), _block(trunk, trunk))
        self.upper = _block(trunk, trunk)
        self.lower = _block(trunk, trunk)
        self.upper_head = nn.Linear(trunk, horizon * 2 * len(self.upper_index))
        self.lower_head = nn.Linear(trunk, horizon * 2 * len(self.lower_index))

    def forward(
        self,
        acc: torch.Tensor,
        ori: torch.Tensor,
        s_buffer: torch.Tensor,
        sdot_buffer: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, M, I, 3), (B, M, I, 9), (B, M-1, n), (B, M-1, n) -> s, ṡ`` each ``(B, K, n)``."""
        batch = acc.shape[0]
        layers = [self.acc_in, self.ori_in] + ([self.s_in, self.sdot_in] if self.use_buffer else [])
        scores = self.standard_scores(acc, ori, s_buffer, sdot_buffer)
        features = [
            layer(x.clamp(-INPUT_CLIP, INPUT_CLIP)) for layer, x in zip(layers, scores, strict=True)
        ]
        z = self.trunk(torch.cat(features, -1))
        out = acc.new_zeros(batch, self.horizon, 2, len(self.joints))
        out[..., self.upper_index] = self.upper_head(self.upper(z)).view(batch, self.horizon, 2, -1)
        out[..., self.lower_index] = self.lower_head(self.lower(z)).view(batch, self.horizon, 2, -1)
        origin = s_buffer[:, -1:] if self.use_buffer else self.s_mean
        s = origin + out[:, :, 0] * self.s_std
        sdot = self.sdot_mean + out[:, :, 1] * self.sdot_std
        return s, sdot

    def standard_scores(self, acc, ori, s_buffer, sdot_buffer) -> list[torch.Tensor]:
        """The inputs the network reads, in training standard deviations, ``(B, features)``
        each (acc, ori, and with the buffer s and ṡ), before clipping."""
        scores = [
            ((acc - self.acc_mean) / self.acc_std).flatten(1),
            ((ori - self.ori_mean) / self.ori_std).flatten(1),
        ]
        if self.use_buffer:
            scores.append(((s_buffer - self.s_mean) / self.s_std).flatten(1))
            scores.append(((sdot_buffer - self.sdot_mean) / self.sdot_std).flatten(1))
        return scores

    @torch.no_grad()
    def ood_score(self, acc, ori, s_buffer, sdot_buffer) -> torch.Tensor:
        """``(B,)``: the fraction of each window's input features beyond :data:`OOD_K`
        standard deviations of the training statistics (a window is out of distribution when
        it exceeds :data:`OOD_WINDOW`)."""
        scores = torch.cat(self.standard_scores(acc, ori, s_buffer, sdot_buffer), -1)
        return (scores.abs() > OOD_K).float().mean(-1)
