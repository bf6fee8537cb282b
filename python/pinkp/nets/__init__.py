"""The networks, one kind each, all with PINKP's inputs and outputs
(:class:`pinkp.nets.base.WindowNet`):

- ``pinkp`` — :class:`PINKP`, the paper's network (:mod:`pinkp.nets.pinkp`)
- ``lstm``, ``tcn``, ``tip`` — the paper's learned baselines (:mod:`pinkp.nets.sequence`)

``[model] kind`` in the config picks one; :func:`build_network` builds it from a config.
"""

from __future__ import annotations

from collections.abc import Sequence

from pinkp.config import Config
from pinkp.errors import InputError
from pinkp.nets.base import INPUT_CLIP, OOD_K, OOD_WINDOW, WindowNet
from pinkp.nets.pinkp import PINKP
from pinkp.nets.sequence import LSTMNet, SequenceNet, TCNNet, TIPNet
from pinkp.normalization import Normalization

#: The network kinds of ``[model] kind``.
KINDS = ("pinkp", "lstm", "tcn", "tip")


def build_network(
    config: Config, joints: Sequence[str], normalization: Normalization, imus: int
) -> WindowNet:
    """The (untrained) network ``config`` describes, for ``joints`` and ``imus`` IMUs."""
    m, d = config.model, config.data
    common = dict(imus=imus, window=d.window, horizon=d.horizon, use_buffer=m.use_buffer)
    if m.kind == "pinkp":
        return PINKP(
            joints, normalization, hidden=m.hidden, trunk=m.trunk,
            buffer_source=m.buffer_source and m.use_buffer,
            motion_gate=m.motion_gate and m.use_buffer and m.residual, residual=m.residual,
            buffer_reader=m.buffer_reader,
            **common,
        )  # fmt: skip
    sequence = {"lstm": LSTMNet, "tcn": TCNNet, "tip": TIPNet}.get(m.kind)
    if sequence is not None:
        sizes = {"width": m.width} | ({"layers": m.layers} if m.layers else {})
        if m.kind == "tip":
            sizes["heads"] = m.heads
        return sequence(joints, normalization, **sizes, **common)
    raise InputError(f"[model] kind must be one of {', '.join(KINDS)}, got {m.kind!r}")


def parameter_count(net) -> int:
    """Trainable parameters of ``net``."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


__all__ = [
    "INPUT_CLIP",
    "KINDS",
    "OOD_K",
    "OOD_WINDOW",
    "PINKP",
    "LSTMNet",
    "SequenceNet",
    "TCNNet",
    "TIPNet",
    "WindowNet",
    "build_network",
    "parameter_count",
]  # fmt: skip
