"""C2-smooth building blocks for synthetic motion, written in torch so that exact time
derivatives come from forward-mode autodiff (:func:`time_derivatives`), never from finite
differences."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

TAU = 2 * math.pi


def smoothstep(x: torch.Tensor) -> torch.Tensor:
    """Quintic 0 -> 1 on [0, 1]; first and second derivatives vanish at both ends (C2)."""
    u = x.clamp(0.0, 1.0)
    return u**3 * (10 + u * (-15 + 6 * u))


def smoothstep_integral(x: torch.Tensor) -> torch.Tensor:
    """``∫_{-∞}^x smoothstep``: a polynomial on [0, 1], then ``x - 1/2``."""
    u = x.clamp(0.0, 1.0)
    return u**4 * (2.5 + u * (-3 + u)) + torch.relu(x - 1.0)


def ramps(t: torch.Tensor, starts, durations, steps) -> tuple[torch.Tensor, torch.Tensor]:
    """A sum of smooth steps and its time integral.

    Step k rises by ``steps[k]`` over ``[starts[k], starts[k] + durations[k]]``. Returns
    ``(e(t), ∫_0^t e)`` for an envelope that is 0 before the first step.
    """
    start = torch.as_tensor(starts, dtype=t.dtype)
    duration = torch.as_tensor(durations, dtype=t.dtype)
    step = torch.as_tensor(steps, dtype=t.dtype)
    x = (t[:, None] - start) / duration
    value = (step * smoothstep(x)).sum(-1)
    integral = (step * duration * smoothstep_integral(x)).sum(-1)
    return value, integral


def bump(phase: torch.Tensor, centre: float, sharpness: float) -> torch.Tensor:
    """A periodic (period 1) von Mises bump, 1 at ``centre``, smooth everywhere."""
    return torch.exp(sharpness * (torch.cos(TAU * (phase - centre)) - 1))


def time_derivatives(
    fn: Callable[[torch.Tensor], tuple[torch.Tensor, ...]], t: torch.Tensor
) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]:
    """Values, first and second time derivatives of ``fn(t)``.

    ``fn`` maps times ``(T,)`` to a tuple of arrays whose row i depends on ``t[i]`` alone, so a
    forward-mode derivative along a tangent of ones is the per-frame time derivative, exactly.
    """
    ones = torch.ones_like(t)

    def first(x):
        return torch.func.jvp(fn, (x,), (ones,))

    (value, d1), (_, d2) = torch.func.jvp(first, (t,), (ones,))
    return value, d1, d2
