"""The PINKP network (docs/design.md §5).

Four inputs — the acc and ori windows of the IMUs and the s and ṡ buffers, time flattened — each
go through their own ``Linear(-> 256) + ELU``; the concatenation goes through a shared trunk
``Linear(512) + ELU -> Linear(512) + ELU``, then through two parallel blocks of the same shape,
one for the upper and one for the lower body, each with linear heads giving s and ṡ of its
joints for all K steps. Which block a joint belongs to comes from :func:`pinkp.body.body_part`.
Normalisation, clipping and output decoding: :class:`pinkp.nets.base.WindowNet`. With
``buffer_source``, the closed-loop flag is one more input of the s buffer's layer.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pinkp.body import body_part
from pinkp.errors import InputError
from pinkp.nets.base import WindowNet
from pinkp.normalization import Normalization

#: The gate head's initial bias (sigmoid 0.95).
GATE_OPEN = 3.0


def _block(inputs: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, outputs), nn.ELU())


class PINKP(WindowNet):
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
        buffer_source: bool = False,
        motion_gate: bool = False,
        residual: bool = True,
    ):
        super().__init__(
            joints, normalization, window, horizon, use_buffer, buffer_source, residual
        )
        if motion_gate and not (use_buffer and residual):
            raise InputError(
                "motion_gate gates offsets from the joint-state buffer (use_buffer, residual)"
            )
        n = len(self.joints)
        parts = [body_part(j) for j in self.joints]
        self.register_buffer(
            "upper_index", torch.tensor([i for i, p in enumerate(parts) if p == "upper"])
        )
        self.register_buffer(
            "lower_index", torch.tensor([i for i, p in enumerate(parts) if p == "lower"])
        )
        self.acc_in = _block(window * imus * 3, hidden)
        self.ori_in = _block(window * imus * 9, hidden)
        inputs = 2
        if use_buffer:
            self.s_in = _block((window - 1) * n + int(buffer_source), hidden)
            self.sdot_in = _block((window - 1) * n, hidden)
            inputs = 4
        self.trunk = nn.Sequential(_block(inputs * hidden, trunk), _block(trunk, trunk))
        self.upper = _block(trunk, trunk)
        self.lower = _block(trunk, trunk)
        self.upper_head = nn.Linear(trunk, horizon * 2 * len(self.upper_index))
        self.lower_head = nn.Linear(trunk, horizon * 2 * len(self.lower_index))
        self.gate_head = nn.Linear(trunk, n) if motion_gate else None
        if motion_gate:  # open at the start: the ungated network's behaviour
            nn.init.constant_(self.gate_head.bias, GATE_OPEN)

    def predict(self, inputs: list[torch.Tensor]) -> torch.Tensor:
        batch = inputs[0].shape[0]
        if self.buffer_source:  # the flag joins the s buffer
            inputs = [*inputs[:2], torch.cat([inputs[2].flatten(1), inputs[4]], -1), inputs[3]]
        layers = [self.acc_in, self.ori_in] + ([self.s_in, self.sdot_in] if self.use_buffer else [])
        features = [layer(x.flatten(1)) for layer, x in zip(layers, inputs, strict=True)]
        z = self.trunk(torch.cat(features, -1))
        out = inputs[0].new_zeros(batch, self.horizon, 2, len(self.joints))
        out[..., self.upper_index] = self.upper_head(self.upper(z)).view(batch, self.horizon, 2, -1)
        out[..., self.lower_index] = self.lower_head(self.lower(z)).view(batch, self.horizon, 2, -1)
        if self.gate_head is not None:
            gate = torch.sigmoid(self.gate_head(z))[:, None]  # (B, 1, n)
            out = torch.stack([out[:, :, 0] * gate, out[:, :, 1]], 2)
        return out
