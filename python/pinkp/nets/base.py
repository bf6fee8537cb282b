"""What every network of :mod:`pinkp.nets` shares: the inputs and outputs of DESIGN §5.

Inputs are the acc and ori windows of the IMUs ``(B, M, I, 3)``, ``(B, M, I, 9)`` and the
joint-state buffers ``(B, M-1, n)`` of ``s`` and ``ṡ``; outputs are ``s`` and ``ṡ`` of the
``n`` joints for the next ``K`` steps, each ``(B, K, n)``. Inputs are normalised inside the
network with the training split's statistics (stored in the checkpoint with the weights;
standard deviations floored at physical scales, pinkp.data.windows.STD_FLOORS) and clipped to
±:data:`INPUT_CLIP` standard deviations, so an input the training data never showed cannot
drive the network arbitrarily far. :meth:`WindowNet.ood_score` says how much of a window lies
beyond :data:`OOD_K` standard deviations.

Outputs are decoded against a prior (``prior``): with ``"constant_velocity"`` (the default)
step ``k`` of ``s`` is an offset from the last buffered state extrapolated with the last
buffered velocity over ``k`` frames, and ``ṡ`` an offset from the last buffered velocity; with
``"hold"`` (checkpoints before it) ``s`` is an offset from the last buffered state and ``ṡ``
absolute. With ``step_scale`` the position offset of step ``k`` is scaled by
``min(s_std, k · dt · ṡ_std)`` rather than by ``s_std``: a joint moves about ``k · dt · ṡ``
in ``k`` frames, so the first steps — which the closed loop feeds back into the buffer — are
resolved as finely as the later ones (without it the first step's error was 10–40x that of
constant-velocity extrapolation, 1.2 against 0.03–0.13 degrees). Without the buffer (the
``use_buffer=False`` ablation) ``s`` and ``ṡ`` are absolute.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pinkp.data.windows import Normalization
from pinkp.errors import InputError

#: The frame rate of every dataset (DESIGN §4).
FPS = 60.0
#: The output priors.
PRIORS = ("constant_velocity", "hold")

#: Normalised inputs are clipped to this many standard deviations of the training data.
INPUT_CLIP = 8.0
#: A normalised input feature beyond this many standard deviations is out of distribution.
OOD_K = 4.0
#: A window is out of distribution when more than this fraction of its features are.
OOD_WINDOW = 0.05


class WindowNet(nn.Module):
    """Normalisation, out-of-distribution score and output decoding; subclasses map the
    normalised inputs to ``(B, K, 2, n)`` (standardised ``s`` offsets and ``ṡ``)."""

    def __init__(
        self,
        joints: Sequence[str],
        normalization: Normalization,
        window: int,
        horizon: int,
        use_buffer: bool,
        prior: str = "constant_velocity",
        step_scale: bool = True,
    ):
        super().__init__()
        if prior not in PRIORS:
            raise InputError(f"[model] prior must be one of {', '.join(PRIORS)}, got {prior!r}")
        self.joints, self.window, self.horizon, self.use_buffer = (
            tuple(joints),
            window,
            horizon,
            use_buffer,
        )
        self.prior, self.step_scale = prior, step_scale
        for name, (mean, std) in vars(normalization).items():
            self.register_buffer(f"{name}_mean", torch.as_tensor(mean, dtype=torch.float32))
            self.register_buffer(f"{name}_std", torch.as_tensor(std, dtype=torch.float32))

    def standard_scores(self, acc, ori, s_buffer, sdot_buffer) -> list[torch.Tensor]:
        """The inputs the network reads, in training standard deviations and in their input
        shapes (acc, ori, and with the buffer s and ṡ), before clipping."""
        scores = [(acc - self.acc_mean) / self.acc_std, (ori - self.ori_mean) / self.ori_std]
        if self.use_buffer:
            scores.append((s_buffer - self.s_mean) / self.s_std)
            scores.append((sdot_buffer - self.sdot_mean) / self.sdot_std)
        return scores

    def forward(
        self,
        acc: torch.Tensor,
        ori: torch.Tensor,
        s_buffer: torch.Tensor,
        sdot_buffer: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, M, I, 3), (B, M, I, 9), (B, M-1, n), (B, M-1, n) -> s, ṡ`` each ``(B, K, n)``."""
        scores = self.standard_scores(acc, ori, s_buffer, sdot_buffer)
        out = self.predict([x.clamp(-INPUT_CLIP, INPUT_CLIP) for x in scores])
        s_origin, sdot_origin = self.s_mean, self.sdot_mean
        if self.use_buffer:
            s_origin = s_buffer[:, -1:]
            if self.velocity_dt is not None:
                sdot_origin = sdot_buffer[:, -1:]
                ahead = torch.arange(1, self.horizon + 1, device=acc.device) * self.velocity_dt
                s_origin = s_origin + ahead[:, None].to(acc) * sdot_origin
        s = s_origin + out[:, :, 0] * self.output_scale()
        sdot = sdot_origin + out[:, :, 1] * self.sdot_std
        return s, sdot

    @property
    def velocity_dt(self) -> float | None:
        """The frame period of the constant-velocity prior, or None (no such prior)."""
        return 1.0 / FPS if self.use_buffer and self.prior == "constant_velocity" else None

    def output_scale(self) -> torch.Tensor:
        """``(K, n)``: the standard deviation each step's position output is scaled by."""
        scale = self.s_std.expand(self.horizon, -1)
        if self.use_buffer and self.step_scale:
            steps = torch.arange(1, self.horizon + 1, device=scale.device)[:, None] / FPS
            scale = torch.minimum(scale, steps.to(scale) * self.sdot_std)
        return scale

    def predict(self, inputs: list[torch.Tensor]) -> torch.Tensor:
        """Clipped standard scores (as :meth:`standard_scores`) -> ``(B, K, 2, n)``."""
        raise NotImplementedError

    @torch.no_grad()
    def ood_score(self, acc, ori, s_buffer, sdot_buffer) -> torch.Tensor:
        """``(B,)``: the fraction of each window's input features beyond :data:`OOD_K`
        standard deviations of the training statistics (a window is out of distribution when
        it exceeds :data:`OOD_WINDOW`)."""
        scores = self.standard_scores(acc, ori, s_buffer, sdot_buffer)
        flat = torch.cat([x.flatten(1) for x in scores], -1)
        return (flat.abs() > OOD_K).float().mean(-1)
