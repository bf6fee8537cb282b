"""Rotation helpers shared by the data pipeline, the importers, the calibration and the demo
(numpy, batched over leading dims)."""

from __future__ import annotations

import math

import numpy as np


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


def rot_z(yaw: np.ndarray) -> np.ndarray:
    """Rotations ``(..., 3, 3)`` about z by the angles ``yaw (...)`` (radians)."""
    yaw = np.asarray(yaw, dtype=float)
    c, s, z, o = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*yaw.shape, 3, 3)


def nearest_rotation_about_z(m: np.ndarray) -> np.ndarray:
    """The nearest rotations about z (Frobenius) to ``(..., 3, 3)`` matrices:
    ``argmax_ψ tr(R_z(ψ)ᵀ m)``."""
    return rot_z(np.arctan2(m[..., 1, 0] - m[..., 0, 1], m[..., 0, 0] + m[..., 1, 1]))


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """Rotation angles of ``(..., 3, 3)`` rotations, accurate near 0:
    ``||R - I||_F = 2√2 sin(θ/2)``."""
    chord = np.linalg.norm(r - np.eye(3), axis=(-2, -1)) / (2 * math.sqrt(2))
    return 2 * np.arcsin(np.clip(chord, 0.0, 1.0))
