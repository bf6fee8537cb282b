"""Independent formulations of the refinement program (:mod:`pinkp.runtime.refine`), the
peers its tests and ``benchmarks/runtime.py`` compare against: the same linearised cone
program assembled per step in numpy/scipy from the public kinematics API and solved by
clarabel-python (:func:`solve_clarabel_python`), and as a nonlinear program for CasADi + IPOPT,
the paper's refiner (:func:`solve_casadi_ipopt`). Both use every joint as a variable (the Rust
refiner eliminates the joints that move no refinement link and the variables no measured
component depends on), so they check that too. Their tolerances are set so that each is within
about 5e-6 of the exact optimum on the run-time benchmark's problems (clarabel-python's gap and
feasibility tolerance 1e-10, as the Rust refiner's default; IPOPT's ``tol`` 1e-12, with its
default 1e-8 relaxation of the bounds off), which a comparison to 1e-5 needs."""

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


def solve_clarabel_python(
    lin: Linearized, epsilon: Sequence[float], measured, mask, weights=None, tolerance=1e-10
) -> tuple[np.ndarray, str]:
    """The step ``x`` (2n,) and Clarabel's status, the problem built from scratch."""
    import clarabel
    from scipy import sparse

    n2 = lin.A.shape[-1]
    w = np.ones(n2) if weights is None else np.asarray(weights)
    P = sparse.diags(2 * w**2).tocsc()
    rows, b, cones = [], [], []
    finite = np.isfinite(lin.upper)
    eye = np.eye(n2)[: n2 // 2][finite]
    rows += [eye, -eye]
    b += [lin.upper[finite], -lin.lower[finite]]
    cones.append(clarabel.NonnegativeConeT(2 * int(finite.sum())))
    for i, eps in enumerate(epsilon):
        m = np.asarray(mask[i])
        rows += [np.zeros((1, n2)), -(m[:, None] * lin.A[i])]
        b += [[np.sqrt(eps)], m * (lin.g[i] - np.asarray(measured[i]))]
        cones.append(clarabel.SecondOrderConeT(7))
    A = sparse.csc_matrix(np.vstack(rows))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tolerance
    # Clarabel's defaults otherwise: this program keeps the variables that pinkp's refiner
    # solves in closed form, degenerate where a position sits on its limit, and without the
    # iterative refinement pinkp's refiner turns off the two solutions differ by 1e-4.
    solver = clarabel.DefaultSolver(P, np.zeros(n2), A, np.concatenate(b), cones, settings)
    solution = solver.solve()
    return np.asarray(solution.x), str(solution.status)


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
