"""Rotation helpers shared by the data pipeline and the demo (numpy, batched over leading
dims)."""

from __future__ import annotations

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
