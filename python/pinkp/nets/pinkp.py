"""The PINKP network (docs/design.md §5).

Four inputs — the acc and ori windows of the IMUs and the s and ṡ buffers, time flattened — each
go through their own ``Linear(-> 256) + ELU``; the concatenation goes through a shared trunk
``Linear(512) + ELU -> Linear(512) + ELU``, then through two parallel blocks of the same shape,
one for the upper and one for the lower body, each with linear heads giving s and ṡ of its
joints for all K steps. Which block a joint belongs to comes from :func:`pinkp.body.body_part`.
Normalisation, clipping and output decoding: :class:`pinkp.nets.base.WindowNet`. With
``buffer_source``, the closed-loop flag is one more input of the s buffer's layer.

``buffer_reader`` says how the buffer is read: ``"dense"`` (the paper's: s and ṡ each
time-flattened into their own dense block) or ``"gru"``: one GRU layer of ``hidden`` units runs
over the ``M-1`` buffered steps (each step's s and ṡ, and the closed-loop flag), and its last
state is the buffer's feature, so the network reads the buffer as a trajectory whose newest
steps it can weigh apart from the older ones (TIP's sequence reading, docs/training.md). The
Rust run-time network packs the dense reader only; a GRU network runs in torch
(:func:`pinkp.runtime.network.packable`).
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
#: How the joint-state buffer is read (``buffer_reader``).
BUFFER_READERS = ("dense", "gru")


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
        buffer_reader: str = "dense",
    ):
        super().__init__(
            joints, normalization, window, horizon, use_buffer, buffer_source, residual
        )
        if motion_gate and not (use_buffer and residual):
            raise InputError(
                "motion_gate gates offsets from the joint-state buffer (use_buffer, residual)"
            )
        if buffer_reader not in BUFFER_READERS:
            raise InputError(
                f"buffer_reader must be one of {', '.join(BUFFER_READERS)}, got {buffer_reader!r}"
            )
        self.buffer_reader = buffer_reader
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
        if use_buffer and buffer_reader == "gru":
            self.buffer_in = nn.GRU(2 * n + int(buffer_source), hidden, batch_first=True)
            inputs = 3
        elif use_buffer:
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
        features = [self.acc_in(inputs[0].flatten(1)), self.ori_in(inputs[1].flatten(1))]
        if self.use_buffer:
            features += self._read_buffer(*inputs[2:])
        z = self.trunk(torch.cat(features, -1))
        out = inputs[0].new_zeros(batch, self.horizon, 2, len(self.joints))
        out[..., self.upper_index] = self.upper_head(self.upper(z)).view(batch, self.horizon, 2, -1)
        out[..., self.lower_index] = self.lower_head(self.lower(z)).view(batch, self.horizon, 2, -1)
        if self.gate_head is not None:
            gate = torch.sigmoid(self.gate_head(z))[:, None]  # (B, 1, n)
            out = torch.stack([out[:, :, 0] * gate, out[:, :, 1]], 2)
        return out

    def _read_buffer(
        self, s: torch.Tensor, sdot: torch.Tensor, flag: torch.Tensor | None = None
    ) -> list[torch.Tensor]:
        """The buffer's features: ``(B, M-1, n)`` standard scores of s and ṡ and, with
        ``buffer_source``, the flag ``(B, 1)``."""
        if self.buffer_reader == "gru":
            steps = [s, sdot]
            if flag is not None:  # the same flag on every step
                steps.append(flag[:, None].expand(-1, s.shape[1], 1))
            return [self.buffer_in(torch.cat(steps, -1))[1][-1]]
        s_flat = s.flatten(1) if flag is None else torch.cat([s.flatten(1), flag], -1)
        return [self.s_in(s_flat), self.sdot_in(sdot.flatten(1))]
