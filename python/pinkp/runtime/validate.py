"""Input checks of the run time, shared by :mod:`pinkp.runtime.stream` and
:mod:`pinkp.runtime.calibration`: every array a user hands in goes through :func:`real_array`
(and :func:`rotations` for orientations) once, at the boundary.

Any real array converts: any memory layout (a row of a column-major ``polars`` or ``pandas``
export), float32, integers, nested lists. The result is a C-contiguous float64 array, which is
what the Rust core reads. What cannot be converted, has the wrong shape or holds a NaN or an
infinity raises :class:`~pinkp.errors.InputError` naming the argument, before anything changes.
"""

from __future__ import annotations

import numpy as np

from pinkp.errors import InputError

#: A matrix is a rotation if ``max |RᵀR - I| <= ROTATION_TOLERANCE`` and ``det R > 0``: loose
#: enough for float32 sensors and quaternion conversions (about 1e-7 to 1e-6), tight enough to
#: catch a scaled or garbled matrix (a 0.1 % scale error already exceeds it).
ROTATION_TOLERANCE = 1e-3
_EYE = np.eye(3)


def real_array(name: str, value, shape: tuple[int, ...], batch: bool = False) -> np.ndarray:
    """``value`` as a C-contiguous float64 array of shape ``shape`` (with ``batch``: of shape
    ``(..., *shape)``), all finite."""
    want = "(" + ", ".join(["...", *map(str, shape)] if batch else map(str, shape)) + ")"
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a real numeric array of shape {want}") from None
    if a.dtype.kind not in "fiu":
        raise InputError(
            f"{name} must be a real numeric array of shape {want}, got dtype {a.dtype}"
        )
    k = len(shape)
    if a.ndim < k or a.shape[a.ndim - k :] != shape or (not batch and a.ndim != k):
        raise InputError(f"{name} must have shape {want}, got {a.shape}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        raise InputError(f"{name} has non-finite values (NaN or infinity)")
    return a


def rotations(name: str, value, count: tuple[int, ...] = (), batch: bool = False) -> np.ndarray:
    """``value`` as float64 rotation matrices of shape ``(*count, 3, 3)`` (with ``batch``:
    ``(..., *count, 3, 3)``), each orthonormal to :data:`ROTATION_TOLERANCE` with determinant
    +1; the error names the first one that is not."""
    a = real_array(name, value, (*count, 3, 3), batch)
    gram = np.einsum("...ki,...kj->...ij", a, a)
    gram -= _EYE
    error = np.abs(gram).max(axis=(-2, -1))
    # det R = r0 · (r1 × r2): the determinant without a LAPACK call per step.
    det = np.einsum("...i,...i->...", a[..., 0, :], np.cross(a[..., 1, :], a[..., 2, :]))
    bad = (error > ROTATION_TOLERANCE) | (det <= 0)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        where = str(list(index)) if index else ""
        raise InputError(
            f"{name}{where} is not a rotation matrix (max |RᵀR - I| = "
            f"{error[index]:.2g}, det = {np.linalg.det(a[index]):.3g}; tolerance "
            f"{ROTATION_TOLERANCE:g})"
        )
    return a


def rigid_transform(name: str, value) -> np.ndarray:
    """``value`` as a float64 4x4 homogeneous transform: a rotation block (:func:`rotations`)
    and the last row ``(0, 0, 0, 1)``."""
    a = real_array(name, value, (4, 4))
    rotations(f"{name}[:3, :3]", a[:3, :3])
    if np.abs(a[3] - (0, 0, 0, 1)).max() > ROTATION_TOLERANCE:
        raise InputError(f"{name} is not rigid: its last row must be (0, 0, 0, 1)")
    return a
