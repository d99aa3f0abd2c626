"""What both solvers share: an evaluated iterate, its first-order optimality, the line search."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Callable

import numpy as np

from ..simulation import RK4Result
from .constraints import ActiveSet
from .problem import DEFAULT_TOL, DiscreteProblem, StepDerivatives
from .qp import StageBackend, interior_point, row_scale

__all__ = ["Iterate", "evaluate", "stopping_values", "backtrack", "converged", "record", "DENSE_ROWS"]

#: Up to this many held rows other than control bounds, the optimality test projects the gradient
#: with their dense gradients (a least-squares solve); beyond, through the banded KKT system.
DENSE_ROWS = 16


@dataclass
class Iterate:
    """One evaluated control: the forward solve, derivatives, gradient, row values and (computed when
    first asked for: the projection costs about as much as a step) the stopping values."""

    u: np.ndarray
    run: RK4Result
    d: StepDerivatives
    lam: np.ndarray
    grad: np.ndarray
    values: np.ndarray
    psi: np.ndarray
    problem: DiscreteProblem = field(repr=False)
    tol: float = DEFAULT_TOL

    @property
    def cost(self) -> float:
        return float(self.run.cost)

    @cached_property
    def stop(self) -> dict[str, Any]:
        """:func:`stopping_values` of this iterate (with its ``tol``)."""
        return stopping_values(self.problem, self.u, self.grad, self.d, self.values, self.psi, self.tol)


def evaluate(problem: DiscreteProblem, u: np.ndarray, run: RK4Result | None = None,
             tol: float = DEFAULT_TOL) -> Iterate:
    """Alg. I steps 1-2 and the stopping quantities of step 4 at the control ``u``."""
    run = problem.rollout(u) if run is None else run
    d = problem.derivatives(run)
    lam, grad = problem.costates(d)
    values = problem.row_values(u, run)
    psi = problem.psi(run)
    return Iterate(u, run, d, lam, grad, values, psi, problem, tol)


def _candidates(problem: DiscreteProblem, values: np.ndarray, tol: float) -> np.ndarray:
    """The rows on a bound: state rows within ``tol`` of it, control rows within 1e-9 of its
    magnitude (an active set meets them to round-off, an interior point to its tolerance); the
    nearer bound of a row close to both; equalities always (+1)."""
    R = problem.rows
    slack = np.where(problem.state_row, tol, 1e-9 * np.maximum(np.abs(np.where(np.isfinite(R.hi), R.hi, 0.0)),
                                                                np.abs(np.where(np.isfinite(R.lo), R.lo, 0.0))))
    up = values >= R.hi - slack
    down = values <= R.lo + slack
    s = np.where(up & down, np.where(R.hi - values <= values - R.lo, 1, -1), np.where(up, 1, np.where(down, -1, 0)))
    return np.where(problem.equality, 1, s).astype(np.int8)


def _cone_projection(problem: DiscreteProblem, p, state, d, values):
    """The projection of the gradient on the tangent cone of the rows on a bound, as a QP solved by
    the interior point on the stage form: held rows may only move inwards (a row whose multiplier
    would have the wrong sign is one the projection leaves). Returns ``(dp, held)`` or ``None``."""
    eq = problem.equality
    lb = np.where(eq | (state < 0), 0.0, -np.inf)
    ub = np.where(eq | (state > 0), 0.0, np.inf)
    stages = problem.stages
    backend = StageBackend(stages, stages.assemble(d, 0.0, metric=True), np.zeros(state.size), eq)
    scale = row_scale(problem, values)
    for warm in (problem._cone_duals, None):
        out = interior_point(backend, lb, ub, eq, scale, p.size, warm, tol=1e-10)
        if out is not None:
            dp, _, held = out
            problem._cone_duals = held.duals
            return dp, held.state
        if warm is None:
            break
    return None


def stopping_values(problem: DiscreteProblem, p: np.ndarray, grad: np.ndarray, d: StepDerivatives,
                    values: np.ndarray, psi: np.ndarray, tol: float = DEFAULT_TOL) -> dict[str, Any]:
    """First-order optimality of ``p``: the paper's stopping quantities, with every constraint row.

    With ``H_u = (dJ/dp) / w`` (``w``: the control's quadrature weight, the step or the sample
    length; discrete co-states divided by it are the continuous ones), the paper's
    ``I_JJ - I_psiJ I_psipsi^-1 I_psiJ = int (H_u + nu^T R^T f_u)^2 dt`` is the squared norm
    [s^5/rad^2] of the gradient projected on the constraints' tangent space, in the metric
    ``W = diag(w)``. Here the projection is on the *held* rows: the rows on their bound (state
    rows within ``tol``, control rows within 1e-9 of it) and the equalities; a row whose
    multiplier would have the wrong sign is released (its gradient then counts), so a zero value
    is the KKT conditions, complementarity included. Three ways to compute it, by the number of
    held rows other than control bounds: up to :data:`DENSE_ROWS`, control bounds are projected
    out by dropping their controls and the other rows' multipliers are a least-squares fit over
    their gradients (:meth:`DiscreteProblem.row_gradients`), released and refitted up to four
    times; with more, the projection on the tangent cone is a QP of its own, solved by the
    interior point on the stage form (:func:`_cone_projection`), or where the stage form cannot
    hold the rows by the banded projection system (:class:`~gustctl.optimal.kkt.KKTSystem`).

    Returns
    -------
    dict
        ``violation`` (norm of every row's distance to its bounds), ``psi_norm`` (the terminal
        set's part) [rad, rad/s], ``projected_gradient`` [s^5/rad^2], ``active_bounds`` (held
        ``|u| <= u_max`` rows) and ``active_rows`` (held inequality rows).
    """
    w = problem.weight
    state = _candidates(problem, values, tol)
    simple = problem.simple_row
    ineq = ~problem.equality
    if np.count_nonzero(state[~simple]) <= DENSE_ROWS:
        grads: dict[int, np.ndarray] = {}
        for _ in range(4):
            on = (state != 0) & simple
            sign = state * problem.simple_sign              # the side of the control itself
            on_bound = np.zeros(p.size)
            on_bound[problem.simple_control[on]] = sign[on]
            free = on_bound == 0
            act = np.flatnonzero((state != 0) & ~simple)
            nu = np.zeros(state.size)
            resid = grad.copy()
            if act.size:
                missing = [i for i in act if i not in grads]
                if missing:
                    grads.update(zip(missing, problem.row_gradients(d, np.array(missing))))
                Gr = np.array([grads[i] for i in act])                          # (n_act, n_controls)
                sw = np.sqrt(w[free])
                nu[act] = np.linalg.lstsq(Gr[:, free].T / sw[:, None], -grad[free] / sw, rcond=None)[0]
                resid = grad + Gr.T @ nu[act]
            # A held bound's multiplier is -resid there; it must have the bound's sign.
            wrong_bound = on & (sign * resid[np.maximum(problem.simple_control, 0)] > 0)
            wrong_row = ineq & (state != 0) & ~simple & (state * nu < 0)
            if not wrong_bound.any() and not wrong_row.any():
                break
            state = np.where(wrong_bound | wrong_row, 0, state).astype(np.int8)
        projected = float(np.sum(resid[free] ** 2 / w[free]))
    elif problem.stages.supported and (cone := _cone_projection(problem, p, state, d, values)) is not None:
        dp, held_state = cone
        state = np.where(problem.equality, 1, np.where(held_state != 0, state, 0)).astype(np.int8)
        projected = float(np.sum(w * dp ** 2))
    else:
        kkt = problem.kkt
        vals, rhs = kkt.values(problem, d, 1.0, gauss_newton=False)
        for _ in range(4):
            sol = kkt.solve(vals, rhs, ActiveSet(state), np.zeros(state.size))
            if sol is None:
                raise FloatingPointError("the projection system of the optimality test is singular")
            mult = kkt.multipliers(sol)
            wrong = ineq & (state != 0) & (state * mult < 0)
            if not wrong.any():
                break
            state = np.where(wrong, 0, state).astype(np.int8)
        dp = kkt.control_step(sol)
        projected = float(np.sum(w * dp ** 2))
    held = (state != 0) & ineq
    return {"violation": float(np.linalg.norm(problem.violation(values))),
            "psi_norm": float(np.linalg.norm(problem.terminal_violation(psi))),
            "projected_gradient": projected,
            "active_bounds": int(np.count_nonzero(held & (problem.row_family == problem.family_index("u_max")))),
            "active_rows": int(np.count_nonzero(held))}


def _try_rollout(problem: DiscreteProblem, u: np.ndarray) -> RK4Result | None:
    """Forward solve, or ``None`` if the trial control makes the simulation diverge."""
    try:
        return problem.rollout(u)
    except (FloatingPointError, OverflowError, ValueError):
        return None


def record(history: list, it: int, x: Iterate, **extra: Any) -> None:
    history.append({"iteration": it, "J": x.cost, "psi_norm": x.stop["psi_norm"],
                    "violation": x.stop["violation"], "projected_gradient": x.stop["projected_gradient"], **extra})


def converged(x: Iterate, tol: float) -> bool:
    """The paper's test: every row met within ``tol`` and the projected gradient below it."""
    return x.stop["violation"] <= tol and x.stop["projected_gradient"] <= tol


def merit(problem: DiscreteProblem, cost: float, values: np.ndarray, rho: float) -> float:
    """``J + rho |violation|_1``: the exact penalty function of the line search."""
    return cost + rho * float(np.sum(problem.violation(values)))


def backtrack(problem: DiscreteProblem, x: Iterate, trial: Callable[[float], np.ndarray], *, alpha: float,
              slope: float, rho: float, armijo: float = 1e-4, halvings: int = 40
              ) -> tuple[float, np.ndarray, RK4Result] | None:
    """Armijo backtracking on the merit ``J + rho |violation|_1`` (:func:`merit`), shared by both solvers.

    ``trial(alpha)`` is the control tried at step length ``alpha``; ``slope`` is the
    merit's directional derivative at ``alpha = 0`` (only its negative part is used).
    A step is accepted only if it strictly lowers the merit, so the merit decreases
    monotonically. Trial controls that make the simulation diverge count as rejected.

    Returns
    -------
    (alpha, u, run) of the accepted step, or ``None`` when halving ``halvings`` times
    found no decrease (round-off level: the iterate cannot be improved).
    """
    merit0 = merit(problem, x.cost, x.values, rho)
    for _ in range(halvings):
        u = trial(alpha)
        run = _try_rollout(problem, u)
        if run is not None:
            m = merit(problem, run.cost, problem.row_values(u, run), rho)
            if m < merit0 and m <= merit0 + armijo * alpha * min(slope, 0.0):
                return alpha, u, run
        alpha *= 0.5
    return None
