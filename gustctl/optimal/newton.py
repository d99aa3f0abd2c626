"""Gauss-Newton SQP with an active-set subproblem solver on the banded KKT system."""

from __future__ import annotations

import numpy as np

from .constraints import ActiveSet
from .iterate import Iterate, backtrack, converged, evaluate, record
from .problem import DEFAULT_TOL, DiscreteProblem
from .qp import solve_subproblem
from .result import OptimalResult

__all__ = ["newton"]


def newton(problem: DiscreteProblem, u0: np.ndarray, *, tol: float = DEFAULT_TOL, max_iter: int = 50,
           rtol: float = 1e-6, extra_iter: int = 5, mu0: float = 1e-8, mu_min: float = 1e-12, mu_max: float = 1e6,
           armijo: float = 1e-4, active0: ActiveSet | None = None, evaluate_last: bool = True,
           hessian: str = "auto", start: Iterate | None = None, optimality_test: bool = True) -> OptimalResult:
    """Gauss-Newton SQP with Levenberg regularisation, turning to Newton where the residual is large.

    Why this method: the cost is a sum of squares of the stage lift errors,
    ``J = 1/2 |r(u)|^2``, and at the optimum those residuals are small (the
    optimal manoeuvre holds ``C_L`` nearly at ``C_L,ref``), so the Gauss-Newton
    Hessian ``(dr/du)^T (dr/du)`` is nearly the exact one and the iteration
    converges in a handful of iterations without the second derivatives of the
    model. Where a constraint keeps the lift far from ``C_L,ref`` (a binding pitch
    envelope) the residuals are not small and Gauss-Newton converges only
    linearly (a factor 0.93 per iteration seen); there the Hessian gains its
    second-order term (:meth:`DiscreteProblem.curvature`), a Newton step, as in
    Fletcher and Xu's hybrid method: once an accepted step lowers ``J`` by less
    than 20 % before the stopping test holds, or the test holds but the next step
    would still lower ``J`` by more than ``rtol J``. Every constraint (terminal set, actuator bound, rate limit, pitch
    envelope: :mod:`gustctl.optimal.constraints`) is linear in the control, so the
    subproblem's constraints are exact: each step solves the linear-quadratic
    subproblem with its inequalities (:func:`~gustctl.optimal.qp.solve_subproblem`: an
    active set on the banded KKT system, warm-started from the previous step's set, or
    an interior point on the stage-wise Riccati form where many state rows bind), and a
    full step is feasible.

    Robustness: the control Hessian is ``Cu^T Cu + mu w`` per control. With the
    pitch axis at mid-chord the added-mass feed-through vanishes and the problem
    is nearly singular (the continuous problem's infimum needs impulsive pitch
    acceleration at ``t_f``). The Levenberg weight ``mu`` [s^4/rad^2] (divided by
    10 after a full step, multiplied by 10 after a backtracked one) and an Armijo
    line search on ``J + rho |violation|_1`` (``rho`` above the multipliers) keep
    every step a descent step.

    Parameters
    ----------
    problem : DiscreteProblem
    u0 : ndarray, shape (n_controls,)
        Initial guess [rad/s^2]; clipped to the actuator bound.
    tol : float
        Tolerance on the terminal violation and on the projected-gradient norm
        (:meth:`DiscreteProblem.stopping_values`).
    rtol : float
        Also required to stop: the next step's predicted decrease of the merit is at most
        ``rtol J``. The paper's absolute test alone stops early when ``J*`` is small
        (GR 0.25, or a mid-chord axis: ``J*`` 1e-6 to 1e-5 s, a few 1e-4 above the optimum).
    extra_iter : int
        At most this many iterations after the paper's test first holds. With the pitch
        axis at mid-chord the problem is nearly singular and the steps crawl along a
        flat valley (45 more iterations lower ``J`` by 0.6 % at N = 1000).
    max_iter : int
    mu0, mu_min, mu_max : float
        Initial, smallest and largest Levenberg weight.
    armijo : float
        Sufficient-decrease constant.
    active0 : ActiveSet, optional
        The subproblem's first active set (a warm start: e.g. the previous solve's
        ``active_set``, shifted); default empty.
    hessian : {"auto", "gauss-newton", "exact"}
        The subproblem's Hessian: Gauss-Newton, Gauss-Newton plus the second-order term
        (``"exact"``, from the first step on), or the hybrid above (default).
    start : Iterate, optional
        The first iterate, already evaluated (:func:`~gustctl.optimal.iterate.evaluate` at ``u0``
        clipped, with this ``tol``): a caller that needed its derivatives anyway (a receding-horizon
        controller's feedback gain) saves the second evaluation.
    optimality_test : bool
        Whether to test the iterates for optimality (:func:`~gustctl.optimal.iterate.stopping_values`,
        a projection of the gradient that costs about as much as a step). ``False``, for a real-time
        iteration (a few steps from a warm start, with ``evaluate_last=False``), takes every allowed
        step unless the iterate meets every row within ``tol`` and the step would lower the merit by at
        most ``rtol J`` or is at round-off; a step the line search rejects is tried once more with a
        larger Levenberg weight, then the iterate stands. ``converged`` is then ``False`` and the
        history has no stopping values.
    evaluate_last : bool
        Whether to evaluate the iterate the last allowed step reaches (its derivatives and
        stopping values). A real-time iteration (``max_iter=1``, a receding-horizon
        controller) needs only the control: ``False`` skips that work, and ``stopping`` and
        ``history`` then describe the iterate before the last step.

    Returns
    -------
    OptimalResult
        ``history`` entries have ``iteration``, ``J``, ``psi_norm``, ``projected_gradient``,
        ``step``, ``mu`` and ``active_bounds``; ``active_set`` is the last subproblem's
        active set (to warm-start a neighbouring solve).
    """
    if hessian not in ("auto", "gauss-newton", "exact"):
        raise ValueError(f"hessian must be 'auto', 'gauss-newton' or 'exact', got {hessian!r}")
    exact = hessian == "exact"
    u = problem.clip(np.array(u0, dtype=float))
    x = evaluate(problem, u, tol=tol) if start is None else start
    history: list[dict] = []
    mu = mu0
    active = ActiveSet.empty(problem) if active0 is None else active0
    done = False
    met_since = None
    message = f"iteration limit {max_iter} reached"
    if not optimality_test:
        return _real_time(problem, x, mu, active, tol=tol, max_iter=max_iter, rtol=rtol, mu_min=mu_min,
                          mu_max=mu_max, armijo=armijo, evaluate_last=evaluate_last)
    for it in range(max_iter + 1):
        if it == max_iter and not converged(x, tol):
            record(history, it, x, step=0.0, mu=mu, active_bounds=x.stop["active_bounds"])
            break
        step = None
        Q = problem.curvature(x.run, x.d, x.lam) if exact else None
        for _attempt in range(8):
            du, mult, active, mu = solve_subproblem(problem, x.d, x.u, x.values, mu, active, curvature=Q)
            if du is None:               # not convex with the second-order term: Gauss-Newton here
                Q = None
                continue
            if not np.all(np.isfinite(du)):
                mu = min(mu * 100.0, mu_max)
                active = ActiveSet.empty(problem)
                continue
            rho, slope = _merit_slope(problem, x, du, mult)
            if converged(x, tol):
                met_since = it if met_since is None else met_since
                if -slope <= rtol * x.cost or it - met_since >= extra_iter:
                    break                # KKT met and the next step would not change J (or is crawling)
                if hessian == "auto" and not exact:       # Gauss-Newton would crawl from here
                    exact, Q = True, problem.curvature(x.run, x.d, x.lam)
                    continue
            step = _line_search(problem, x, du, slope, rho, armijo, halvings=30)
            if step is not None:
                break
            mu = min(mu * 100.0, mu_max)
        if step is None and converged(x, tol):
            done, message = True, "stopping test met"
            record(history, it, x, step=0.0, mu=mu, active_bounds=x.stop["active_bounds"])
            break
        record(history, it, x, step=step[0] if step is not None else 0.0, mu=mu,
               active_bounds=x.stop["active_bounds"])
        if step is None:
            if x.stop["violation"] <= tol and _no_feasible_gain(problem, x, rtol):
                done, message = True, ("no control within the bounds can lower J by more than rtol J "
                                       "(the bound is at round-off)")
            else:
                message = "line search found no decrease (round-off level)"
            break
        mu = _next_mu(mu, step[0], mu_min, mu_max)
        if hessian == "auto" and not exact and x.cost - step[2].cost < 0.2 * x.cost and not converged(x, tol):
            exact = True                 # Gauss-Newton's progress is linear and slow: a large residual
        if not evaluate_last and it + 1 == max_iter:
            return OptimalResult(u=step[1], converged=False, iterations=len(history), history=history,
                                 message=f"iteration limit {max_iter} reached (last iterate not evaluated)",
                                 stopping={**x.stop, "tol": tol}, active_set=active)
        x = evaluate(problem, step[1], step[2], tol=tol)
    return OptimalResult(u=x.u, converged=done, iterations=len(history) - 1, history=history,
                         message=message, stopping={**x.stop, "tol": tol}, active_set=active)


def _real_time(problem: DiscreteProblem, x: Iterate, mu: float, active: ActiveSet, *, tol: float, max_iter: int,
               rtol: float, mu_min: float, mu_max: float, armijo: float, evaluate_last: bool
               ) -> OptimalResult:
    """:func:`newton` without the optimality test: up to ``max_iter`` Gauss-Newton steps, each taken
    unless the rows are met and it would lower the merit by at most ``rtol J`` (or is at round-off);
    a step the line search cannot take is tried once more with a larger Levenberg weight, then the
    iterate stands (a real-time iteration has no time for more)."""
    history: list[dict] = []
    message = f"iteration limit {max_iter} reached (no optimality test)"
    for it in range(max_iter):
        step = None
        for _attempt in range(2):
            du, mult, active, mu = solve_subproblem(problem, x.d, x.u, x.values, mu, active)
            if du is None or not np.all(np.isfinite(du)):
                mu = min(mu * 100.0, mu_max)
                active = ActiveSet.empty(problem)
                continue
            rho, slope = _merit_slope(problem, x, du, mult)
            small = float(np.max(np.abs(du), initial=0.0)) <= 1e-12 * max(1.0, float(np.max(np.abs(x.u), initial=0.0)))
            if np.linalg.norm(problem.violation(x.values)) <= tol and (-slope <= rtol * x.cost or small):
                message = "the step would not change J (rows met)"
                break
            step = _line_search(problem, x, du, slope, rho, armijo, halvings=12)
            if step is not None:
                break
            mu = min(mu * 100.0, mu_max)
        history.append({"iteration": it, "J": x.cost, "step": step[0] if step is not None else 0.0, "mu": mu})
        if step is None:
            break
        mu = _next_mu(mu, step[0], mu_min, mu_max)
        if not evaluate_last and it + 1 == max_iter:
            return OptimalResult(u=step[1], converged=False, iterations=len(history), history=history,
                                 message=message + ", last iterate not evaluated", stopping={"tol": tol},
                                 active_set=active)
        x = evaluate(problem, step[1], step[2], tol=tol)
    return OptimalResult(u=x.u, converged=False, iterations=len(history), history=history, message=message,
                         stopping={"tol": tol}, active_set=active)


def _merit_slope(problem: DiscreteProblem, x: Iterate, du: np.ndarray, mult: np.ndarray) -> tuple[float, float]:
    """The merit's penalty weight ``rho`` (above the multipliers) and its directional derivative along the
    step ``du`` (the constraints are linear in u: the violation goes with the step)."""
    rho = 2.0 * float(np.max(np.abs(mult), initial=0.0)) + 1.0
    return rho, float(x.grad @ du) - rho * float(np.sum(problem.violation(x.values)))


def _line_search(problem: DiscreteProblem, x: Iterate, du: np.ndarray, slope: float, rho: float, armijo: float,
                 halvings: int):
    """Armijo backtracking along ``du`` from ``x`` (:func:`~gustctl.optimal.iterate.backtrack`), full step first."""
    return backtrack(problem, x, lambda a: x.u + a * du, alpha=1.0, slope=slope, rho=rho, armijo=armijo,
                     halvings=halvings)


def _next_mu(mu: float, alpha: float, mu_min: float, mu_max: float) -> float:
    """The Levenberg weight after a step of length ``alpha``: divided by 10 after a full step,
    multiplied by 10 after a backtracked one."""
    return max(mu / 10.0, mu_min) if alpha == 1.0 else min(mu * 10.0, mu_max)


def _no_feasible_gain(problem: DiscreteProblem, x, rtol: float) -> bool:
    """Whether no control within the actuator bound can lower ``J`` by more than ``rtol J`` to first
    order: ``sum_j |dJ/du_j| 2 u_max <= rtol J``. Where the bound is so tight that the steps are
    at round-off (``u_max = 1e-12``), the line search finds no decrease and this says why that is
    the optimum (every control is bounded, the rows are met)."""
    if problem.u_max is None:
        return False
    return float(np.sum(np.abs(x.grad))) * 2.0 * problem.u_max <= rtol * max(x.cost, 0.0)
