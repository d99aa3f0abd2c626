"""Gauss-Newton SQP with a banded KKT solve."""

from __future__ import annotations

from typing import Any

import numpy as np

from .problem import DEFAULT_TOL, DiscreteProblem, backtrack, converged, evaluate, record
from .result import OptimalResult

__all__ = ["newton"]


def newton(problem: DiscreteProblem, u0: np.ndarray, *, tol: float = DEFAULT_TOL, max_iter: int = 50,
           mu0: float = 1e-8, mu_min: float = 1e-12, mu_max: float = 1e6, armijo: float = 1e-4
           ) -> OptimalResult:
    """Gauss-Newton SQP with Levenberg regularisation and a banded KKT solve.

    Why this method: the cost is a sum of squares of the stage lift errors,
    ``J = 1/2 |r(u)|^2``, and at the optimum those residuals are small (the
    optimal manoeuvre holds ``C_L`` nearly at ``C_L,ref``), so the Gauss-Newton
    Hessian ``(dr/du)^T (dr/du)`` is nearly the exact one and the iteration
    converges nearly quadratically (4-6 iterations here) without the second
    derivatives of the model, which :mod:`gustctl.plant` does not provide.
    The terminal constraint is affine in ``u``, so the linearised constraint is
    exact and every full step is feasible.

    Why a banded solve: each step is an equality-constrained LQ problem over
    the states and controls of all stages (:meth:`DiscreteProblem.gauss_newton_step`).
    Kept in stage-wise form (``x`` not eliminated), its KKT matrix has
    bandwidth 6, and one LU with partial pivoting of the ``(7N + 2)``-square
    banded matrix costs ``O(N)`` flops *inside LAPACK*, vectorised assembly
    included (about 2-3 ms at N = 1000). A Riccati recursion does the same
    ``O(N)`` work but as a Python loop over 3x3 blocks with the terminal
    constraint carried by extra influence columns -- several times slower
    here -- and the condensed (dense ``N x N``) Gauss-Newton system costs
    ``O(N^3)``.

    Robustness: the control Hessian is ``Cu^T Cu + mu dt`` per step. With the
    pitch axis at mid-chord the added-mass feed-through ``D`` vanishes and
    ``Cu`` is only what the RK4 stages give (``O(dt^2)``), so the problem is
    nearly singular (the continuous problem's infimum needs impulsive pitch
    acceleration at ``t_f``). The Levenberg term ``mu dt`` (``mu`` [s^4/rad^2],
    adapted: divided by 10 after a full step, multiplied by 10 after a
    backtracked one) and an Armijo line search on ``J + rho |psi|_1`` (``rho``
    above the multipliers) keep every step a descent step.

    Parameters
    ----------
    problem : DiscreteProblem
    u0 : ndarray, shape (N,)
        Initial guess [rad/s^2].
    tol : float
        Tolerance on ``|psi|`` and on the projected-gradient norm (same test as :func:`bryson_ho`).
    max_iter : int
    mu0, mu_min, mu_max : float
        Initial, smallest and largest Levenberg weight.
    armijo : float
        Sufficient-decrease constant.

    Returns
    -------
    OptimalResult
        As :func:`~gustctl.optimal.bryson_ho.bryson_ho`; ``history`` also has ``mu``.
    """
    x = evaluate(problem, np.array(u0, dtype=float))
    history: list[dict[str, Any]] = []
    mu = mu0
    done = False
    message = f"iteration limit {max_iter} reached"
    for it in range(max_iter + 1):
        if converged(x, tol):
            done, message = True, "stopping test met"
            record(history, it, x, step=0.0, mu=mu)
            break
        if it == max_iter:
            record(history, it, x, step=0.0, mu=mu)
            break
        step = None
        for _attempt in range(8):
            du, _, nu = problem.gauss_newton_step(x.d, x.psi, mu)
            if not np.all(np.isfinite(du)):
                mu = min(mu * 100.0, mu_max)
                continue
            rho = 2.0 * float(np.max(np.abs(nu))) + 1.0
            # Directional derivative of the l1 merit along the full step (psi is affine in u).
            slope = float(x.grad @ du) - rho * float(np.sum(np.abs(x.psi)))
            u_cur = x.u
            step = backtrack(problem, x, lambda a: u_cur + a * du, alpha=1.0, slope=slope, rho=rho,
                             armijo=armijo, halvings=30)
            if step is not None:
                break
            mu = min(mu * 100.0, mu_max)
        record(history, it, x, step=step[0] if step is not None else 0.0, mu=mu)
        if step is None:
            message = "line search found no decrease (round-off level)"
            break
        mu = max(mu / 10.0, mu_min) if step[0] == 1.0 else min(mu * 10.0, mu_max)
        x = evaluate(problem, step[1], step[2])
    return OptimalResult(u=x.u, converged=done, iterations=len(history) - 1, history=history,
                         message=message, stopping={**x.stop, "tol": tol})
