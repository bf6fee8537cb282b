"""Independent formulations of the refinement program (:mod:`pinkp.runtime.refine`), the
peers its tests and ``benchmarks/runtime.py`` compare against: the same linearised cone
program assembled per step in numpy/scipy from the public kinematics API and solved by
clarabel-python (:func:`solve_clarabel_python`), and as a nonlinear program for CasADi + IPOPT,
the paper's refiner (:func:`solve_casadi_ipopt`). Both use every joint as a variable (the Rust
refiner eliminates the joints that move no refinement link and the variables no measured
component depends on), so they check that too. Their tolerances are set so that each is within
about 5e-6 of the exact optimum on the run-time benchmark's problems (clarabel-python's gap and
feasibility tolerance 1e-10, as the Rust refiner's default; IPOPT's ``tol`` 1e-12, with its
default 1e-8 relaxation of the bounds off), which a comparison to 1e-5 needs.

Measured link rotations (:func:`rotation_terms`) enter the clarabel-python program with their
residual ``log(R Rₘᵀ)`` from scipy and their Jacobian by central differences of the forward
kinematics, not from the twist derivatives the Rust refiner uses."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pinkp.kinematics import KinematicModel


@dataclass(frozen=True)
class Linearized:
    """The program at the prediction: ``G(x̃ + x) ≈ g + A x`` with ``x = (Δs, Δṡ)``."""

    g: np.ndarray  # (D, 6) twists at the prediction
    A: np.ndarray  # (D, 6, 2n)
    lower: np.ndarray  # (n,) limits minus the prediction (-inf without)
    upper: np.ndarray


def linearize(model: KinematicModel, links: Sequence[str], base_pose, base_twist, s, sdot):
    g = model.link_twist(links, base_pose, base_twist, s, sdot)
    dv_ds, dv_dsdot = model.twist_derivatives(links, base_pose, base_twist, s, sdot)
    limits = model.joint_limits
    return Linearized(
        g=g, A=np.concatenate([dv_ds, dv_dsdot], axis=-1), lower=limits[:, 0] - s,
        upper=limits[:, 1] - s,
    )  # fmt: skip


@dataclass(frozen=True)
class RotationTerms:
    """Measured link rotations at the prediction: ``log(R(s̃ + Δs) Rₘᵀ) ≈ error + J Δs``."""

    error: np.ndarray  # (D, 3) world-frame rotation vectors
    J: np.ndarray  # (D, 3, n)


def rotation_terms(
    model: KinematicModel, links: Sequence[str], base_pose, s, measured, step: float = 1e-6
) -> RotationTerms:
    """The rotation residuals of ``links`` at ``s`` against the measured world rotations
    ``measured (D, 3, 3)`` and their Jacobian, by central differences of
    :meth:`KinematicModel.forward_kinematics` (``step`` rad)."""
    from scipy.spatial.transform import Rotation

    s = np.asarray(s, dtype=np.float64)
    measured = np.asarray(measured, dtype=np.float64)
    rot = model.forward_kinematics(links, base_pose, s)[:, :3, :3]
    error = Rotation.from_matrix(rot @ np.swapaxes(measured, -1, -2)).as_rotvec()
    n = len(s)
    shifted = s + step * np.concatenate([np.eye(n), -np.eye(n)])  # (2n, n)
    poses = model.forward_kinematics(links, base_pose, shifted)[..., :3, :3]  # (2n, D, 3, 3)
    plus, minus = poses[:n], poses[n:]
    # Turning by δ in the world frame: R(s ± h eⱼ) ≈ exp(±h Jⱼ) R(s).
    turn = (
        Rotation.from_matrix((plus @ np.swapaxes(minus, -1, -2)).reshape(-1, 3, 3))
        .as_rotvec()
        .reshape(n, len(links), 3)
    )
    return RotationTerms(error=error, J=np.moveaxis(turn / (2 * step), 0, -1))


def solve_clarabel_python(
    lin: Linearized,
    epsilon: Sequence[float],
    measured,
    mask,
    weights=None,
    tolerance=1e-10,
    rotation: RotationTerms | None = None,
    rotation_epsilon: Sequence[float] | None = None,
) -> tuple[np.ndarray, str]:
    """The step ``x`` (2n,) and Clarabel's status, the problem built from scratch; with
    ``rotation`` and ``rotation_epsilon``, a soft rotation cone per link too (its slack an
    explicit variable with its own non-negativity row)."""
    import clarabel
    from scipy import sparse

    from pinkp.runtime.refine import ROTATION_SLACK_WEIGHT

    n2 = lin.A.shape[-1]
    w = np.ones(n2) if weights is None else np.asarray(weights)
    # The variables: Δs, Δṡ, then one slack per rotation cone (its cone's bound grows by it).
    slacks = 0 if rotation is None else len(epsilon)
    width = n2 + slacks
    P = sparse.diags(np.r_[2 * w**2, 2 * ROTATION_SLACK_WEIGHT * np.ones(slacks)]).tocsc()
    rows, b, cones = [], [], []
    finite = np.isfinite(lin.upper)
    eye = np.eye(width)[: n2 // 2][finite]
    rows += [eye, -eye]
    b += [lin.upper[finite], -lin.lower[finite]]
    cones.append(clarabel.NonnegativeConeT(2 * int(finite.sum())))
    for i, eps in enumerate(epsilon):
        m = np.asarray(mask[i])
        twist = np.zeros((6, width))
        twist[:, :n2] = m[:, None] * lin.A[i]
        rows += [np.zeros((1, width)), -twist]
        b += [[np.sqrt(eps)], m * (lin.g[i] - np.asarray(measured[i]))]
        cones.append(clarabel.SecondOrderConeT(7))
        if rotation is not None:
            bound, turn = np.zeros((1, width)), np.zeros((3, width))
            bound[0, n2 + i] = -1.0  # the bound is √ε_R + σ_i
            turn[:, : n2 // 2] = rotation.J[i]
            rows += [bound, -turn]
            b += [[np.sqrt(rotation_epsilon[i])], rotation.error[i]]
            cones.append(clarabel.SecondOrderConeT(4))
    if slacks:
        rows.append(-np.eye(width)[n2:])  # σ >= 0
        b.append(np.zeros(slacks))
        cones.append(clarabel.NonnegativeConeT(slacks))
    A = sparse.csc_matrix(np.vstack(rows))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tolerance
    # Clarabel's defaults otherwise: this program keeps the variables that pinkp's refiner
    # solves in closed form, degenerate where a position sits on its limit, and without the
    # iterative refinement pinkp's refiner turns off the two solutions differ by 1e-4.
    solver = clarabel.DefaultSolver(P, np.zeros(width), A, np.concatenate(b), cones, settings)
    solution = solver.solve()
    return np.asarray(solution.x)[:n2], str(solution.status)


def solve_casadi_ipopt(
    lin: Linearized, epsilon: Sequence[float], measured, mask, weights=None
) -> tuple[np.ndarray, str]:
    """The same program for IPOPT: quadratic constraints ``|M (g + A x - v)|² <= ε``."""
    import casadi

    n2 = lin.A.shape[-1]
    w = np.ones(n2) if weights is None else np.asarray(weights)
    x = casadi.SX.sym("x", n2)
    constraints = []
    for i in range(len(epsilon)):
        r = np.asarray(mask[i]) * 1.0
        residual = casadi.diag(casadi.DM(r)) @ (
            casadi.DM(lin.g[i] - measured[i]) + casadi.DM(lin.A[i]) @ x
        )
        constraints.append(casadi.sumsqr(residual))
    nlp = {"x": x, "f": casadi.sumsqr(casadi.DM(w) * x), "g": casadi.vertcat(*constraints)}
    ipopt = {"print_level": 0, "sb": "yes", "tol": 1e-12, "bound_relax_factor": 0.0}
    options = {"print_time": False, "ipopt": ipopt}
    solver = casadi.nlpsol("refine", "ipopt", nlp, options)
    half = n2 // 2
    lbx = np.r_[np.where(np.isfinite(lin.lower), lin.lower, -np.inf), -np.inf * np.ones(half)]
    ubx = np.r_[np.where(np.isfinite(lin.upper), lin.upper, np.inf), np.inf * np.ones(half)]
    result = solver(x0=np.zeros(n2), lbx=lbx, ubx=ubx, lbg=-np.inf, ubg=np.asarray(epsilon))
    return np.asarray(result["x"]).ravel(), solver.stats()["return_status"]
