"""Rotation helpers shared by the synthesiser, the importers, the calibration and the demo
(batched over leading dims): the one family of rotation builders (:func:`rot_x`, :func:`rot_y`,
:func:`rot_z`, numpy or torch), Rodrigues' formula, projections and averages (numpy)."""

from __future__ import annotations

import math

import numpy as np
import torch


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)``."""
    theta = np.linalg.norm(w, axis=-1, keepdims=True)[..., None]
    k = np.zeros((*w.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    small = theta < 1e-12
    a = np.where(small, 1.0, np.sin(theta) / np.where(small, 1.0, theta))
    b = np.where(small, 0.5, (1 - np.cos(theta)) / np.where(small, 1.0, theta**2))
    return np.eye(3) + a * k + b * (k @ k)


def vee(m: np.ndarray) -> np.ndarray:
    """The axial vector of the skew part of ``(..., 3, 3)`` matrices."""
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
    )


def nearest_rotation(m: np.ndarray) -> np.ndarray:
    """The nearest rotations (Frobenius) to ``(..., 3, 3)`` matrices."""
    u, _, vt = np.linalg.svd(m)
    d = np.ones(m.shape[:-1])
    d[..., -1] = np.sign(np.linalg.det(u @ vt))
    return (u * d[..., None, :]) @ vt


def chordal_median(rotations: np.ndarray, iterations: int = 20) -> np.ndarray:
    """``(T, ..., 3, 3) -> (..., 3, 3)``: argmin over SO(3) of ``Σ_t ||R_t - M||_F`` (Weiszfeld
    iterations from the projected mean): a robust average of rotations over the first axis."""
    median = nearest_rotation(rotations.mean(axis=0))
    for _ in range(iterations):
        distance = np.linalg.norm(rotations - median, axis=(-2, -1))
        weights = 1.0 / np.maximum(distance, 1e-12)
        median = nearest_rotation(np.einsum("t...,t...ij->...ij", weights, rotations))
    return median


def _about_axis(angle, axis: int):
    """Rotations ``(..., 3, 3)`` about the principal ``axis`` (0 x, 1 y, 2 z) by ``angle (...)``
    radians. A torch tensor gives a torch tensor (differentiable, forward mode included: the
    synthesiser takes exact time derivatives through it); anything else a numpy array."""
    if isinstance(angle, torch.Tensor):
        c, s, stack = torch.cos(angle), torch.sin(angle), torch.stack
        o, z = torch.ones_like(angle), torch.zeros_like(angle)
    else:
        angle = np.asarray(angle, dtype=float)
        c, s, stack = np.cos(angle), np.sin(angle), np.stack
        o, z = np.ones_like(angle), np.zeros_like(angle)
    entries = (
        (o, z, z, z, c, -s, z, s, c),
        (c, z, s, z, o, z, -s, z, c),
        (c, -s, z, s, c, z, z, z, o),
    )[axis]
    return stack(entries, -1).reshape(*angle.shape, 3, 3)


def rot_x(angle):
    """Rotations ``(..., 3, 3)`` about x by ``angle (...)`` (radians; numpy or torch)."""
    return _about_axis(angle, 0)


def rot_y(angle):
    """Rotations ``(..., 3, 3)`` about y by ``angle (...)`` (radians; numpy or torch)."""
    return _about_axis(angle, 1)


def rot_z(angle):
    """Rotations ``(..., 3, 3)`` about z by ``angle (...)`` (radians; numpy or torch)."""
    return _about_axis(angle, 2)


def nearest_rotation_about_z(m: np.ndarray) -> np.ndarray:
    """The nearest rotations about z (Frobenius) to ``(..., 3, 3)`` matrices:
    ``argmax_ψ tr(R_z(ψ)ᵀ m)``."""
    return rot_z(np.arctan2(m[..., 1, 0] - m[..., 0, 1], m[..., 0, 0] + m[..., 1, 1]))


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """Rotation angles of ``(..., 3, 3)`` rotations, accurate near 0:
    ``||R - I||_F = 2√2 sin(θ/2)``."""
    chord = np.linalg.norm(r - np.eye(3), axis=(-2, -1)) / (2 * math.sqrt(2))
    return 2 * np.arcsin(np.clip(chord, 0.0, 1.0))
