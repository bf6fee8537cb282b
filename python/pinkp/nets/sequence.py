"""The paper's learned baselines: an LSTM, a causal TCN and a TIP-style transformer (causal
self-attention over the window; Jiang et al. 2022), with exactly PINKP's inputs and outputs
(:class:`pinkp.nets.base.WindowNet`).

Each reads the window as a sequence of ``M`` tokens, one per frame: that frame's IMU
accelerations and orientations and — for the ``M-1`` frames the buffer covers — its joint
state, with a flag that is 1 on the newest frame, whose state is what is being predicted.
A linear layer embeds each token (``width``), the sequence model runs causally over the
tokens (:meth:`SequenceNet.features`: the feature of token ``t`` depends on tokens ``<= t``
only), and one head maps the newest token's feature to all ``K`` steps of ``s`` and ``ṡ``.
Sizes (``width``, ``layers``, ``heads`` of ``[model]``) are documented in docs/training.md; the
defaults keep each within 2x of PINKP's parameter count.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pinkp.nets.base import WindowNet
from pinkp.normalization import Normalization


class SequenceNet(WindowNet):
    """Tokens, embedding and head; subclasses provide the causal sequence model
    :meth:`encode` ``(B, M, width) -> (B, M, width)``."""

    def __init__(
        self,
        joints: Sequence[str],
        normalization: Normalization,
        imus: int = 5,
        window: int = 10,
        horizon: int = 60,
        width: int = 256,
        use_buffer: bool = True,
    ):
        super().__init__(joints, normalization, window, horizon, use_buffer)
        n = len(self.joints)
        token = imus * 12 + (2 * n + 1 if use_buffer else 0)
        self.embed = nn.Sequential(nn.Linear(token, width), nn.ELU())
        self.head = nn.Sequential(
            nn.Linear(width, 2 * width), nn.ELU(), nn.Linear(2 * width, horizon * 2 * n)
        )

    def tokens(self, inputs: list[torch.Tensor]) -> torch.Tensor:
        """Clipped standard scores -> ``(B, M, token)``."""
        acc, ori = inputs[0], inputs[1]
        parts = [acc.flatten(2), ori.flatten(2)]
        if self.use_buffer:
            batch = acc.shape[0]
            state = torch.cat(inputs[2:], -1)  # (B, M-1, 2n)
            state = torch.cat([state, state.new_zeros(batch, 1, state.shape[-1])], 1)
            newest = state.new_zeros(batch, self.window, 1)
            newest[:, -1] = 1.0
            parts += [state, newest]
        return torch.cat(parts, -1)

    def features(self, inputs: list[torch.Tensor]) -> torch.Tensor:
        """``(B, M, width)``: the causal feature of every token."""
        return self.encode(self.embed(self.tokens(inputs)))

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def predict(self, inputs: list[torch.Tensor]) -> torch.Tensor:
        z = self.features(inputs)[:, -1]
        return self.head(z).view(z.shape[0], self.horizon, 2, len(self.joints))


class LSTMNet(SequenceNet):
    """``layers`` stacked LSTM layers of ``width`` units."""

    def __init__(self, *args, layers: int = 2, **kwargs):
        super().__init__(*args, **kwargs)
        width = self.embed[0].out_features
        self.lstm = nn.LSTM(width, width, num_layers=layers, batch_first=True)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.lstm(x)[0]


class _CausalConv(nn.Module):
    """A residual dilated convolution that sees only the present and the past (left padding)."""

    def __init__(self, width: int, kernel: int, dilation: int):
        super().__init__()
        self.pad = (kernel - 1) * dilation
        self.conv = nn.Conv1d(width, width, kernel, dilation=dilation)
        self.act = nn.ELU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, width, M)
        return x + self.act(self.conv(nn.functional.pad(x, (self.pad, 0))))


class TCNNet(SequenceNet):
    """``layers`` residual causal convolutions (kernel 3, dilations 1, 2, 4, ...: the receptive
    field of 4 layers is 31 frames, more than the window)."""

    def __init__(self, *args, layers: int = 4, kernel: int = 3, **kwargs):
        super().__init__(*args, **kwargs)
        width = self.embed[0].out_features
        self.convs = nn.Sequential(*(_CausalConv(width, kernel, 2**i) for i in range(layers)))

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.convs(x.transpose(1, 2)).transpose(1, 2)


class TIPNet(SequenceNet):
    """A TIP-style transformer: learned positions, ``layers`` pre-norm encoder layers of
    ``heads`` heads with a causal attention mask."""

    def __init__(self, *args, layers: int = 2, heads: int = 4, **kwargs):
        super().__init__(*args, **kwargs)
        width = self.embed[0].out_features
        self.position = nn.Parameter(torch.zeros(1, self.window, width))
        nn.init.normal_(self.position, std=0.02)
        layer = nn.TransformerEncoderLayer(
            width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True,
            norm_first=True,
        )  # fmt: skip
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.register_buffer(
            "mask", nn.Transformer.generate_square_subsequent_mask(self.window), persistent=False
        )

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x + self.position, mask=self.mask, is_causal=True)
