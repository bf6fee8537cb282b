"""What every network of :mod:`pinkp.nets` shares: the inputs and outputs of docs/design.md §5.

Inputs are the acc and ori windows of the IMUs ``(B, M, I, 3)``, ``(B, M, I, 9)`` and the
joint-state buffers ``(B, M-1, n)`` of ``s`` and ``ṡ``; outputs are ``s`` and ``ṡ`` of the
``n`` joints for the next ``K`` steps, each ``(B, K, n)``. Inputs are normalised inside the
network with the training split's statistics (stored in the checkpoint with the weights;
standard deviations floored at physical scales, pinkp.dataset.windows.STD_FLOORS) and clipped to
±:data:`INPUT_CLIP` standard deviations, so an input the training data never showed cannot
drive the network arbitrarily far. :meth:`WindowNet.ood_score` says how much of a window lies
beyond :data:`OOD_K` standard deviations. With the buffer and ``residual`` (the paper's),
joint positions are predicted as offsets from the last buffered state; without it (the
``use_buffer=False`` ablation, or ``residual=False``) from the training mean.

Where the buffer comes from: ground truth (measured joint states, the paper's evaluation) or
the network's own closed loop (the run-time stream), whose states carry the loop's error. A
network built with ``buffer_source`` reads which one as one more input (``loop``, 1 for the
closed loop), so it can correct a drifting buffer from the IMUs and still trust a measured
one: with a measured buffer the first step (the current frame) is the buffer's last step
repeated (its linear extrapolation) and the network predicts the motion from there, all K
steps shifted by what its own first step differs from it (also for a network that predicts
from the mean, in evaluation mode: in training it learns its own first step on every window).
Without the flag, one behaviour serves both (docs/design.md §5's four inputs).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pinkp.errors import InputError
from pinkp.normalization import Normalization

#: Normalised inputs are clipped to this many standard deviations of the training data.
INPUT_CLIP = 8.0
#: A normalised input feature beyond this many standard deviations is out of distribution.
OOD_K = 4.0
#: A window is out of distribution when more than this fraction of its features are.
OOD_WINDOW = 0.05


def _extrapolated(s_buffer: torch.Tensor) -> torch.Tensor:
    """``(B, 1, n)``: the buffer's next state at its last velocity (its last difference)."""
    previous = s_buffer[:, -2:-1] if s_buffer.shape[1] > 1 else s_buffer[:, -1:]
    return 2 * s_buffer[:, -1:] - previous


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
        buffer_source: bool = False,
        residual: bool = True,
    ):
        super().__init__()
        if buffer_source and not use_buffer:
            raise InputError("buffer_source needs the joint-state buffer (use_buffer)")
        #: With the buffer, ``s`` is predicted as an offset from the last buffered state
        #: (``residual``) or, as without the buffer, from the training mean.
        self.residual = bool(residual)
        self.joints, self.window, self.horizon, self.use_buffer = (
            tuple(joints),
            window,
            horizon,
            use_buffer,
        )
        self.buffer_source = buffer_source
        #: The posture (joint -> position) in which the run-time refinement holds the joints
        #: this network does not predict: the training data's mean
        #: (:func:`pinkp.normalization.held_posture`), carried by the checkpoint.
        self.held_joints: dict[str, float] = {}
        #: Whether the run-time refinement solves those joints from that posture where they
        #: move a refinement link, instead of holding them (``[data] refine_context``).
        self.refine_context = False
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
        loop: torch.Tensor | bool | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, M, I, 3), (B, M, I, 9), (B, M-1, n), (B, M-1, n) -> s, ṡ`` each ``(B, K, n)``.
        ``loop``: whether each window's buffer is the network's own closed loop, ``(B,)`` or
        one for all (default: ground truth); read by networks built with ``buffer_source``."""
        scores = [
            x.clamp(-INPUT_CLIP, INPUT_CLIP)
            for x in self.standard_scores(acc, ori, s_buffer, sdot_buffer)
        ]
        if self.buffer_source:
            flag = torch.as_tensor(False if loop is None else loop, device=acc.device)
            flag = flag.to(acc.dtype).expand(acc.shape[0])
            scores.append(flag[:, None])
        out = self.predict(scores)
        origin = s_buffer[:, -1:] if self.use_buffer and self.residual else self.s_mean
        s = origin + out[:, :, 0] * self.s_std
        sdot = self.sdot_mean + out[:, :, 1] * self.sdot_std
        # A network predicting from the mean is trained on its own first step everywhere (the
        # current-state estimate the closed loop lives on; anchoring the truth windows in
        # training takes that signal from them, and the loop was measured worse for it).
        if self.buffer_source and (self.residual or not self.training):
            s = s - (1 - flag)[:, None, None] * (s[:, :1] - _extrapolated(s_buffer))
        return s, sdot

    def predict(self, inputs: list[torch.Tensor]) -> torch.Tensor:
        """Clipped standard scores (as :meth:`standard_scores`), with ``buffer_source`` the
        closed-loop flag ``(B, 1)`` last -> ``(B, K, 2, n)``."""
        raise NotImplementedError

    @torch.no_grad()
    def ood_score(self, acc, ori, s_buffer, sdot_buffer) -> torch.Tensor:
        """``(B,)``: the fraction of each window's input features beyond :data:`OOD_K`
        standard deviations of the training statistics (a window is out of distribution when
        it exceeds :data:`OOD_WINDOW`)."""
        scores = self.standard_scores(acc, ori, s_buffer, sdot_buffer)
        flat = torch.cat([x.flatten(1) for x in scores], -1)
        return (flat.abs() > OOD_K).float().mean(-1)
