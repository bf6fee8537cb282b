"""The trained network packed for the run-time loop: :func:`pack` hands a
:class:`pinkp.nets.PINKP`'s weights and statistics to the Rust evaluator
(``pinkp_kin::network``), which evaluates one window at a time without torch's per-module
dispatch. With float32 weights it gives the torch forward pass's outputs up to summation order;
with float16 weights (the default) or int8 ones it streams half or a quarter of the bytes per
step, at the accuracy given at :data:`PRECISIONS`. The packed network always runs in a closed
loop: a network told its buffer's source (``buffer_source``) gets its flag folded into the s
buffer layer's bias."""

from __future__ import annotations

import numpy as np
import torch

from pinkp import _pinkp_kin
from pinkp.errors import InputError
from pinkp.nets import INPUT_CLIP, OOD_K, PINKP


def _f32(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)


def _layer(block: torch.nn.Module) -> tuple[np.ndarray, np.ndarray]:
    """(weight, bias) of a ``Linear`` or of a ``Linear + ELU`` block."""
    linear = block[0] if isinstance(block, torch.nn.Sequential) else block
    return _f32(linear.weight), _f32(linear.bias)


def _closed_loop_layer(block: torch.nn.Module) -> tuple[np.ndarray, np.ndarray]:
    """(weight, bias) of the s buffer's block of a ``buffer_source`` network with its last
    input, the closed-loop flag, fixed at 1."""
    weight, bias = _layer(block)
    return np.ascontiguousarray(weight[:, :-1]), bias + weight[:, -1]


#: Weight storage of the packed network: ``"float32"`` (torch's outputs to about 5e-6),
#: ``"float16"`` (half the memory traffic per step, about half the time; on the quick
#: checkpoint the outputs move by up to 6e-4 rad and 3e-3 rad/s, a few hundredths of a degree)
#: or ``"int8"`` (a quarter of it: one byte per weight and a scale per output;
#: ``benchmarks/runtime.py`` prints each one's error against torch on the test windows).
PRECISIONS = ("float32", "float16", "int8")
#: What the run-time stream and the closed-loop evaluation use.
DEFAULT_PRECISION = "float16"


def packable(net: torch.nn.Module) -> bool:
    """Whether :func:`pack` can pack ``net``: a PINKP network reading its buffer with the
    dense blocks (the other networks run in torch)."""
    return isinstance(net, PINKP) and net.buffer_reader == "dense"


def default_backend(net: torch.nn.Module) -> str:
    """The backend that runs ``net`` at run time: ``"rust"`` where it packs, else ``"torch"``."""
    return "rust" if packable(net) else "torch"


def pack(net: PINKP, precision: str = DEFAULT_PRECISION) -> _pinkp_kin.Network:
    """The Rust copy of ``net`` (normalisation float32, weights as ``precision``)."""
    if not isinstance(net, PINKP):
        raise InputError(
            f"the Rust network packs PINKP only, not {type(net).__name__} (use backend='torch')"
        )
    if not packable(net):
        raise InputError(
            f"the Rust network packs the dense buffer reader only, not {net.buffer_reader!r} "
            "(use backend='torch')"
        )
    inputs = [_layer(net.acc_in), _layer(net.ori_in)]
    if net.use_buffer:
        s_layer = _closed_loop_layer if net.buffer_source else _layer
        inputs += [s_layer(net.s_in), _layer(net.sdot_in)]
    standardize = [
        (_f32(getattr(net, f"{k}_mean").flatten()), _f32(getattr(net, f"{k}_std").flatten()))
        for k in ("acc", "ori", "s", "sdot")
    ]
    parts = [
        (_layer(net.upper), _layer(net.upper_head), net.upper_index.tolist()),
        (_layer(net.lower), _layer(net.lower_head), net.lower_index.tolist()),
    ]
    return _pinkp_kin.Network(
        net.window, net.acc_mean.shape[0], len(net.joints), net.horizon, net.use_buffer,
        INPUT_CLIP, OOD_K, standardize, inputs, [_layer(b) for b in net.trunk],
        parts, precision, None if net.gate_head is None else _layer(net.gate_head), net.residual,
    )  # fmt: skip
