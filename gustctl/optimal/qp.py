"""The subproblem of a Gauss-Newton step: a convex QP with linear rows.

::

    minimise   sum_k 1/2 |r_k + Cx_k dx_k + Cu_k dp|^2 + mu w dp^2 / 2   (+ 1/2 dz^T Q dz, a Newton step)
    subject to dx_{k+1} = A_k dx_k + B_k dp,  dx_0 = 0,
               lo <= rows(x + dx, p + dp) <= hi       (every constraint row)

Two methods:

* a **primal-dual active set** (Hintermueller, Ito & Kunisch 2002) on the banded KKT system of
  :mod:`gustctl.optimal.kkt`, warm-started from the previous step's set: solve the equality
  problem with the held rows at their bounds, then hold the violated free rows and release the
  held ones with a wrong-signed multiplier, until the set repeats. Near a solution, and for
  bounds on the control alone, it settles in one to three solves. Where a state constraint (the
  pitch envelope) binds over an arc it can need a pass per row of the arc (each pass releases
  the rows at the arc's ends; for the pitch, a second-order state constraint, the multipliers
  along the arc even alternate in sign), so after :data:`PDAS_PASSES` passes it hands over to
* a **primal-dual interior point** (Mehrotra's predictor-corrector, :func:`interior_point`),
  the rows' barrier ``Sigma a a^T`` added to the stage Hessians: one Riccati factorisation and
  two sweeps per iteration (:class:`StageBackend`, :mod:`gustctl.optimal.riccati`; the banded
  system, :class:`BandedBackend`, for rows the stage form cannot hold), 5 to 20 iterations
  whatever the number of rows that bind, warm-started from the previous subproblem's duals.
  Its rows are met to its tolerance (1e-12 of their width), not to round-off.

A Newton step (the subproblem with the second-order term ``Q``, :meth:`DiscreteProblem.curvature`)
is taken only through the interior point on the stage form, whose Riccati pivots prove the
subproblem convex; where they do not, :func:`solve_subproblem` returns ``None`` and the caller
takes the Gauss-Newton step.
"""

from __future__ import annotations

import numpy as np

from .constraints import ActiveSet
from .problem import DiscreteProblem, StepDerivatives

__all__ = ["solve_subproblem", "interior_point", "row_scale", "StageBackend", "BandedBackend", "PDAS_PASSES",
           "IPM_ITERATIONS"]

#: Active-set passes before the interior point takes over.
PDAS_PASSES = 6
#: Iteration limit of the interior point.
IPM_ITERATIONS = 60


def _pdas(problem: DiscreteProblem, kkt, vals, rhs, values, active: ActiveSet, passes: int):
    """Up to ``passes`` active-set passes from ``active``; returns ``(sol, active, settled)``
    (``sol`` None when the system was singular)."""
    lo, hi = problem.rows.lo, problem.rows.hi
    sol = None
    for _ in range(passes):
        with np.errstate(invalid="ignore"):
            gap = np.where(active.state > 0, hi - values, np.where(active.state < 0, lo - values, 0.0))
        sol = kkt.solve(vals, rhs, active, np.where(active.state != 0, gap, 0.0))
        if sol is None:
            return None, active, False
        new = active.update(values + kkt.row_change(sol), kkt.multipliers(sol), problem)
        if new == active:
            return sol, active, True
        active = new
    return sol, active, False


def stage_pdas_supported(problem: DiscreteProblem, stages) -> bool:
    """Whether the active set can run on the stage form (:func:`_pdas_stages`): a held control, every
    inequality row on one stage's control (``b != 0``: the bound, the rate limit) or on the terminal
    state (the box), the equalities terminal."""
    if not stages.supported or stages.linear:
        return False
    ineq = ~problem.equality
    on_control = (stages.stage < stages.M) & (stages.coef[:, stages.n] != 0)
    on_end = (stages.stage == stages.M)
    return bool(np.all(on_control[ineq] | on_end[ineq]))


def _pdas_stages(problem: DiscreteProblem, stages, data, values, active: ActiveSet, passes: int):
    """The active set of :func:`_pdas` by Riccati recursion: a held control row fixes its stage's control
    (``v_j = (bound - a . X_j) / b``), a held terminal row joins the terminal equalities. ``O(M)`` per
    pass with small dense blocks, no banded system. Returns ``(dp, mult, active, settled)``, ``dp``
    None when a stage holds two rows or a pass is singular (the caller takes the banded system)."""
    lo, hi = problem.rows.lo, problem.rows.hi
    eq = problem.equality
    st, M, n = stages, stages.M, stages.n
    b = st.coef[:, n]
    fac = None
    for _ in range(passes):
        held = active.state != 0
        with np.errstate(invalid="ignore"):
            gap = np.where(active.state > 0, hi - values, np.where(active.state < 0, lo - values, 0.0))
        gap = np.where(eq, lo - values, gap)
        ctrl = np.flatnonzero(held & ~eq & (st.stage < M))
        end = np.flatnonzero((held | eq) & (st.stage == M))
        j = st.stage[ctrl]
        js = np.sort(j)
        if np.any(js[1:] == js[:-1]):                   # a stage holding two rows
            return None, None, active, False
        fixed = np.zeros(M, np.bool_)
        L, c = np.zeros((M, n)), np.zeros(M)
        fixed[j] = True
        L[j] = -st.coef[ctrl, :n] / b[ctrl, None]
        c[j] = gap[ctrl] / b[ctrl]
        Et = np.ascontiguousarray(st.coef[end, :n].T)
        fac = st.factor(data, np.zeros(values.size), fixed, L, Et, previous=fac)   # the sweep above the changes kept
        if fac is None:
            return None, None, active, False
        try:
            X, v, nu = st.solve(data, fac, np.zeros(values.size), gap[end], c)
        except np.linalg.LinAlgError:
            return None, None, active, False
        mult = np.zeros(values.size)
        mult[end] = nu
        mult[ctrl] = -st.stage_gradient(fac, X, v, nu)[j] / b[ctrl]
        change = st.row_values(X, v)
        new = active.update(values + change, mult, problem)
        if new == active:
            st.settled = (active, data, fac)      # a caller's feedback gain reuses the factorisation
            return st.controls(X, v), mult, active, True
        active = new
    return st.controls(X, v), mult, active, False


class BandedBackend:
    """The interior point's linear algebra on the banded KKT system (any rows)."""

    def __init__(self, problem, vals, rhs, gap_eq):
        self.kkt, self.vals, self.rhs, self.gap_eq = problem.kkt, vals, rhs, gap_eq
        self.eq = problem.equality
        self.included = self.eq | np.isfinite(problem.rows.lo) | np.isfinite(problem.rows.hi)

    def factor(self, barrier):
        diag = np.where(self.eq, 0.0, -1.0 / np.where(barrier > 0, barrier, 1.0))
        return self.kkt.factor(self.vals, self.included, diag)

    def solve(self, fac, target):
        x = self.kkt.substitute(fac, self.rhs, np.where(self.eq, self.gap_eq, target))
        return self.kkt.row_change(x), self.kkt.control_step(x), self.kkt.multipliers(x)[self.eq]


class StageBackend:
    """The interior point's linear algebra by Riccati recursion (:mod:`gustctl.optimal.riccati`)."""

    def __init__(self, stages, data, gap_eq, eq):
        self.stages, self.data = stages, data
        self.e = gap_eq[stages.eq]
        self.eq = eq

    def factor(self, barrier):
        return self.stages.factor(self.data, np.where(self.eq, 0.0, barrier))

    def solve(self, fac, target):
        X, v, nu = self.stages.solve(self.data, fac, target, self.e)
        return self.stages.row_values(X, v), self.stages.controls(X, v), nu


def row_scale(problem: DiscreteProblem, values: np.ndarray) -> np.ndarray:
    """``S = 2 / (hi - lo)`` per row (``2 / (2 |bound - value|)`` for a one-sided row, 1 for an
    equality), so that scaled slacks and barrier parameters are comparable across units (rad,
    rad/s, rad/s^2)."""
    lo, hi = problem.rows.lo, problem.rows.hi
    has_l, has_u = np.isfinite(lo), np.isfinite(hi)
    one = np.where(has_l, values - lo, hi - values)
    width = np.where(has_l & has_u, hi - lo, 2.0 * np.maximum(np.abs(np.where(has_l | has_u, one, 1.0)), 1e-6))
    return np.where(problem.equality | ~(has_l | has_u), 1.0, 2.0 / np.where(width > 0, width, 1.0))


def interior_point(backend, lb: np.ndarray, ub: np.ndarray, eq: np.ndarray, S: np.ndarray, n_controls: int,
                   warm: tuple | None = None, tol: float = 1e-12):
    """:func:`_interior_point`, with an overflow or a division by zero on the way (a barrier system
    that blew up: slacks or multipliers at the ends of the float range) or a singular system (the
    terminal equalities with every control held at a bound that cannot reach them) a failure to
    converge, ``None``, not a floating-point warning or a ``LinAlgError``."""
    try:
        with np.errstate(over="raise", divide="raise", invalid="raise"):
            return _interior_point(backend, lb, ub, eq, S, n_controls, warm, tol)
    except (FloatingPointError, np.linalg.LinAlgError):
        return None


def _interior_point(backend, lb: np.ndarray, ub: np.ndarray, eq: np.ndarray, S: np.ndarray, n_controls: int,
                    warm: tuple | None = None, tol: float = 1e-12):
    """Mehrotra's predictor-corrector on a QP whose rows' *change* must lie in ``[lb, ub]``.

    ``backend`` solves the barrier system (:class:`StageBackend`, or :class:`BandedBackend` for rows the
    stage form cannot hold); ``eq`` marks the equality rows (``lb = ub``, held by multipliers),
    ``S`` the rows' scale (:func:`row_scale`). ``warm``: the multipliers ``(lam_l, lam_u)`` of a
    previous interior point, to start from (each at least 1e-4), instead of 1. It stops when the
    mean complementarity is below ``tol / 10`` and the primal and stationarity residuals below
    ``tol`` (scaled units).

    Returns ``(dp, mult, held_guess)`` (``held_guess``: the rows whose multiplier exceeds their
    slack, with the duals for a warm start), or ``None`` if it did not converge."""
    has_l = np.isfinite(lb) & ~eq
    has_u = np.isfinite(ub) & ~eq
    ineq = has_l | has_u
    lb = np.where(has_l, S * lb, -np.inf)
    ub = np.where(has_u, S * ub, np.inf)
    if not ineq.any():
        return None
    if warm is not None and warm[0].shape == lb.shape:
        lam_l = np.where(has_l, np.maximum(warm[0], 1e-4), 0.0)
        lam_u = np.where(has_u, np.maximum(warm[1], 1e-4), 0.0)
        sl = np.where(has_l, np.maximum(-lb, 1e-3), 1.0)
        su = np.where(has_u, np.maximum(ub, 1e-3), 1.0)
    else:          # the current iterate (dz = 0), slacks its own, at least 0.1 of the scaled width
        lam_l = np.where(has_l, 1.0, 0.0)
        lam_u = np.where(has_u, 1.0, 0.0)
        sl = np.where(has_l, np.maximum(-lb, 0.1), 1.0)
        su = np.where(has_u, np.maximum(ub, 0.1), 1.0)
    n_sides = int(np.count_nonzero(has_l) + np.count_nonzero(has_u))
    dp = np.zeros(n_controls)
    nu = np.zeros(int(np.count_nonzero(eq)))
    r = np.zeros(lb.size)
    stationarity = 1.0                # the stationarity residual, relative to the start's
    zl = lambda v: np.where(has_l, v, 0.0)  # noqa: E731
    zu = lambda v: np.where(has_u, v, 0.0)  # noqa: E731
    for it in range(IPM_ITERATIONS):
        mu_c = (float(zl(sl * lam_l).sum()) + float(zu(su * lam_u).sum())) / n_sides
        rl = zl(r - sl - lb)
        ru = zu(r + su - ub)
        if mu_c < 0.1 * tol and max(np.max(np.abs(rl)), np.max(np.abs(ru))) < tol and stationarity < tol:
            break
        Sigma = np.where(ineq, zl(lam_l / sl) + zu(lam_u / su), 1.0)
        fac = backend.factor(np.where(ineq, Sigma * S * S, 0.0))
        if fac is None:
            return None
        y = lam_u - lam_l

        def direction(rcl, rcu):
            q = zu((-rcu + lam_u * ru) / su) + zl((rcl + lam_l * rl) / sl)
            rows, dp_new, nu_new = backend.solve(fac, np.where(ineq, (r - (y + q) / Sigma) / S, 0.0))
            dr = S * rows - r
            dsl = zl(dr + rl)
            dsu = zu(-dr - ru)
            return dp_new, nu_new, dr, dsl, dsu, zl((-rcl - lam_l * dsl) / sl), zu((-rcu - lam_u * dsu) / su)

        def longest(ds, d_lam):
            steps = [1.0]
            for v, dv in ((sl, ds[0]), (su, ds[1]), (lam_l, d_lam[0]), (lam_u, d_lam[1])):
                neg = dv < 0
                if neg.any():
                    steps.append(float(np.min(-v[neg] / dv[neg])))
            return min(steps)

        _, _, _, dsl, dsu, dll, dlu = direction(zl(sl * lam_l), zu(su * lam_u))        # predictor
        a_aff = longest((dsl, dsu), (dll, dlu))
        mu_aff = (float(zl((sl + a_aff * dsl) * (lam_l + a_aff * dll)).sum())
                  + float(zu((su + a_aff * dsu) * (lam_u + a_aff * dlu)).sum())) / n_sides
        target = (mu_aff / mu_c) ** 3 * mu_c
        dp_new, nu_new, dr, dsl, dsu, dll, dlu = direction(zl(sl * lam_l + dsl * dll - target),   # corrector
                                                           zu(su * lam_u + dsu * dlu - target))
        alpha = min(1.0, 0.995 * longest((dsl, dsu), (dll, dlu)))
        dp += alpha * (dp_new - dp)
        nu += alpha * (nu_new - nu)
        r += alpha * dr
        sl = np.where(has_l, sl + alpha * dsl, 1.0)
        su = np.where(has_u, su + alpha * dsu, 1.0)
        lam_l = lam_l + alpha * dll
        lam_u = lam_u + alpha * dlu
        stationarity *= 1.0 - alpha
    else:
        return None
    held = np.where(has_u & (lam_u > su), 1, np.where(has_l & (lam_l > sl), -1, 0))
    mult = S * (lam_u - lam_l)
    mult[eq] = nu
    return dp, mult, ActiveSet(np.where(eq, 1, held).astype(np.int8), duals=(lam_l, lam_u))


def solve_subproblem(problem: DiscreteProblem, d: StepDerivatives, p: np.ndarray, values: np.ndarray, mu: float,
                     active: ActiveSet, curvature: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, ActiveSet, float]:
    """The step of one Gauss-Newton SQP iteration, every row included (module docstring).

    Parameters
    ----------
    problem : DiscreteProblem
    d : StepDerivatives
        At the current control ``p``.
    p : ndarray
        The current control [rad/s^2].
    values : ndarray
        The rows' values at ``p``.
    mu : float
        Levenberg weight [s^4/rad^2] on ``w dp^2``.
    active : ActiveSet
        The first active set to try (the previous step's).
    curvature : ndarray, optional
        The second-order term of the Hessian (:meth:`DiscreteProblem.curvature`): a Newton step
        instead of a Gauss-Newton one.

    Returns
    -------
    dp : ndarray or None
        Control step [rad/s^2] (NaN if the system was singular; ``None`` if the ``curvature``
        made the subproblem non-convex, or the stage form cannot hold the rows: take a
        Gauss-Newton step instead).
    mult : ndarray
        The rows' multipliers (convention ``grad + rows^T mult = 0``; 0 for free rows).
    active : ActiveSet
        The final active set.
    mu : float
        The Levenberg weight used.
    """
    eq = problem.equality
    gap_eq = np.where(eq, problem.rows.lo - values, 0.0)
    stages = problem.stages
    if curvature is not None:
        # A Newton step only where the Riccati pivots prove the subproblem convex.
        if not stages.supported:
            return None, np.zeros(values.size), active, mu
        backend = StageBackend(stages, stages.assemble(d, mu, curvature=curvature), gap_eq, eq)
        if not np.any(np.isfinite(problem.rows.lo[~eq]) | np.isfinite(problem.rows.hi[~eq])):
            fac = backend.factor(np.zeros(values.size))
            if fac is None:
                return None, np.zeros(values.size), active, mu
            _, dp, nu = backend.solve(fac, np.zeros(values.size))
            mult = np.zeros(values.size)
            mult[eq] = nu
            return problem.clip(p + dp) - p, mult, ActiveSet.empty(problem), mu
        out = interior_point(backend, problem.rows.lo - values, problem.rows.hi - values, eq,
                             row_scale(problem, values), p.size, active.duals)
        if out is None:
            return None, np.zeros(values.size), active, mu
        dp, mult, active = out
        return problem.clip(p + dp) - p, mult, active, mu
    warm = active.duals
    if warm is None and stage_pdas_supported(problem, stages):
        data = stages.assemble(d, mu)
        dp, mult, new, settled = _pdas_stages(problem, stages, data, values, active, PDAS_PASSES)
        if settled:
            return problem.clip(p + dp) - p, mult, new, mu
    kkt = problem.kkt
    vals, rhs = kkt.values(problem, d, mu)
    if warm is None:                # the active set first, unless it needed the interior point last time
        sol, new, settled = _pdas(problem, kkt, vals, rhs, values, active, PDAS_PASSES)
        if settled:
            return problem.clip(p + kkt.control_step(sol)) - p, kkt.multipliers(sol), new, mu
    backend = (StageBackend(stages, stages.assemble(d, mu), gap_eq, eq) if stages.supported
               else BandedBackend(problem, vals, rhs, gap_eq))
    out = interior_point(backend, problem.rows.lo - values, problem.rows.hi - values, eq,
                         row_scale(problem, values), p.size, warm)
    if out is None:
        return np.full(p.size, np.nan), np.zeros(values.size), ActiveSet.empty(problem), mu
    dp, mult, active = out
    return problem.clip(p + dp) - p, mult, active, mu
