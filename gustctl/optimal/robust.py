"""When the fast solve stalls: the robust method, and the proof that a problem is infeasible.

:func:`~gustctl.optimal.newton.newton`'s hybrid (Gauss-Newton, turning to Newton where the residual
is large) converges in 5 to 30 iterations on most members of the family (``docs/problem.md``, "The
family of problems a bound needs"). Where a tight pitch envelope binds over long arcs, the held rows
change by a few per iteration and the iterates walk along the polyhedron's faces with full steps
for a hundred iterations or more (``theta_dot_max = 0.05`` rad/s at GR 1.25 and 200 Hz: 110) before
the stopping test holds: the iteration limit of the fast method (50) is not a failure of the
problem. :func:`solve_robustly` is what :func:`~gustctl.optimal.solve_optimal` does then:

1. **Feasibility.** Every row of the problem is affine in the controls (the terminal set, the bound,
   the rate limit, the envelope: :mod:`~gustctl.optimal.constraints`), so whether any control meets
   them all is a linear programme: the least total violation ``min sum_i s_i`` subject to
   ``lo - s <= v(p) <= hi + s``, ``s >= 0`` (HiGHS, :func:`scipy.optimize.linprog`). Above the
   tolerance, no control meets the rows and :class:`Infeasible` says which families conflict
   (a target the bound cannot reach, an envelope the terminal state lies outside of), instead of an
   unconverged optimum. Below it, the programme's point is a feasible start.
2. **Newton, continued.** From the fast solve's last iterate (when it meets every row; otherwise
   from the feasible point of step 1), with the full Newton Hessian from the first step
   (``hessian="exact"``: the second-order term of the residuals, which Gauss-Newton leaves out and
   which is large where the envelope holds the lift far from its reference) and
   :data:`ROBUST_MAX_ITER` iterations. Every row is linear, so from a feasible start every iterate
   stays feasible.
3. **Restart.** If that too stops short, once more from a feasible start of its own: ``u = 0``
   when it meets the rows (the wing at rest is feasible for a fixed end and any envelope), the
   programme's point otherwise.

The result names the method that produced it (:attr:`~gustctl.optimal.OptimalResult.fallback`)
and keeps every stage's iterations and message (:attr:`~gustctl.optimal.OptimalResult.stages`).

A caveat the fallback does not lift: with a tight envelope the discrete problem is not convex
(the optimum chatters between the envelope's bounds over the first arc, sample by sample), and any
local method, this one or SLSQP, converges to *a* local optimum. Which one depends on the path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .newton import newton
from .problem import DiscreteProblem
from .result import OptimalResult

__all__ = ["Infeasible", "solve_robustly", "feasible_point", "ROBUST_MAX_ITER", "MAX_LP_ENTRIES", "INFEASIBLE_SLACK",
           "FALLBACK_CONTINUED", "FALLBACK_RESTARTED"]

#: Iteration limit of each robust stage (the fast stage's is the caller's ``max_iter``, 50).
ROBUST_MAX_ITER = 400
#: Largest dense row Jacobian (rows x controls) the feasibility programme is built on (80 MB):
#: beyond it feasibility is not decided and an unconverged solve stays unconverged.
MAX_LP_ENTRIES = 10 ** 7
#: Least total violation per row [the rows' units] below which the feasibility programme's answer
#: is taken as feasible (its own tolerances are 1e-10): a problem is reported infeasible only
#: beyond it and beyond the solve's ``tol``.
INFEASIBLE_SLACK = 1e-9
#: :attr:`OptimalResult.fallback` of a solve that Newton, continued, finished.
FALLBACK_CONTINUED = "newton-exact (continued from the last iterate)"
#: :attr:`OptimalResult.fallback` of a solve that Newton, restarted from a feasible point, finished.
FALLBACK_RESTARTED = "newton-exact (restarted from a feasible point)"


class Infeasible(ValueError):
    """No control meets every row of the problem (the least total violation is above the tolerance).

    A ``ValueError``: the values given contradict each other (``gustctl optimize`` exits with
    status 2, naming them). Attributes ``violation`` (the least total violation, in the rows'
    units) and ``families`` (the constraint families a least-violation control still violates).
    """

    def __init__(self, message: str, violation: float, families: tuple[str, ...]) -> None:
        super().__init__(message)
        self.violation = violation
        self.families = families


def _stage(name: str, res: OptimalResult) -> dict[str, Any]:
    return {"method": name, "iterations": int(res.iterations), "converged": bool(res.converged),
            "message": res.message}


def _affine(problem: DiscreteProblem) -> bool:
    """Whether every row is affine in the controls: no row reads ``q`` (the built-in ones never do)."""
    return not np.any(problem.rows.cx[:, 2] != 0.0)


def feasible_point(problem: DiscreteProblem, u: np.ndarray, tol: float) -> np.ndarray | None:
    """A control that meets every row (the least-violation programme of the module notes, from the
    rows' values and Jacobian at ``u``), or ``None`` where feasibility cannot be decided (rows that
    are not affine, a Jacobian above :data:`MAX_LP_ENTRIES`, the programme's own failure).

    Raises
    ------
    Infeasible
        When the least total violation exceeds ``tol`` (and :data:`INFEASIBLE_SLACK` per row),
        naming the families in the problem and those still violated.
    """
    from scipy.optimize import linprog
    from scipy.sparse import csr_matrix, hstack, identity, vstack

    R = problem.rows
    m, n = R.size, problem.n_controls
    if m * n > MAX_LP_ENTRIES or not _affine(problem):
        return None
    run = problem.rollout(u)
    G = problem.row_gradients(problem.derivatives(run), np.arange(m))
    base = problem.row_values(u, run) - G @ u                  # v(p) = base + G p (exactly: affine rows)
    up, lo = np.isfinite(R.hi), np.isfinite(R.lo)
    # Variables [p, s]: G p - s <= hi - base (rows with an upper bound), -G p - s <= base - lo.
    Gs = csr_matrix(G)
    eye = identity(m, format="csr")
    A = hstack([Gs[up], -eye[up]]).tocsr()
    B = hstack([-Gs[lo], -eye[lo]]).tocsr()
    A_ub = vstack([A, B]).tocsr()
    b_ub = np.concatenate([(R.hi - base)[up], (base - R.lo)[lo]])
    bounds = [(None, None)] * n + [(0.0, None)] * m
    if problem.u_max is not None:                # the bound's rows are in R too; as variable bounds it is exact
        bounds[:n] = [(-problem.u_max, problem.u_max)] * n
    cost = np.concatenate([np.zeros(n), np.ones(m)])
    out = linprog(cost, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs",
                  options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    if out.status != 0 or out.x is None:
        return None
    p, s = out.x[:n], out.x[n:]
    least = float(np.sum(s))
    # Infeasible only beyond what the programme's own tolerances could leave on a feasible one.
    if least > max(tol, INFEASIBLE_SLACK * m):
        fams = tuple(dict.fromkeys(problem.families[i] for i in problem.row_family[s > 1e-3 * least]))
        raise Infeasible(f"infeasible: no control meets {_listing(problem, problem.families)} together (the least "
                         f"total violation is {least:.3g}, in the rows' units, on {_listing(problem, fams)})",
                         least, fams)
    return p


def _describe(problem: DiscreteProblem, family: str) -> str:
    """A constraint family with its values, for a message: ``"u_max = 0.001 rad/s^2"``."""
    if family == "terminal":
        t = problem.terminal.settings()
        pair = lambda v: f"[{', '.join('free' if x is None else f'{x:g}' for x in v)}]"  # noqa: E731
        if t["lo"] == t["hi"]:
            return f"the terminal {t['kind']} [theta(tf) - theta_ref, theta_dot(tf)] = {pair(t['lo'])} [rad, rad/s]"
        return f"the terminal {t['kind']} {pair(t['lo'])} <= [theta(tf) - theta_ref, theta_dot(tf)] <= {pair(t['hi'])}"
    for c in problem.constraints:
        value = getattr(c, family, None)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            unit = {"u_max": "rad/s^2", "u_rate_max": "rad/s^3", "theta_max": "rad", "theta_dot_max": "rad/s"}
            return f"{family} = {value:g} {unit.get(family, '')}".rstrip()
    return family


def _listing(problem: DiscreteProblem, names) -> str:
    names = [_describe(problem, n) for n in names]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def solve_robustly(problem: DiscreteProblem, fast: OptimalResult, u0: np.ndarray, *, tol: float,
                   options: dict[str, Any] | None = None) -> OptimalResult:
    """The robust stages of the module notes after the fast solve ``fast`` (started from ``u0``) stopped
    short; returns the first that converges (or the last, unconverged), with :attr:`~OptimalResult.stages`
    listing every stage and :attr:`~OptimalResult.fallback` the one that produced it.

    Raises
    ------
    Infeasible
        When no control meets the rows (:func:`feasible_point`).
    """
    opts = {k: v for k, v in (options or {}).items() if k not in ("hessian", "active0", "start")}
    stages = [_stage("newton", fast)]
    met = fast.stopping.get("violation", np.inf) <= tol
    feasible = None if met else feasible_point(problem, fast.u, tol)     # raises Infeasible
    zero = np.zeros(problem.n_controls)
    at_rest = np.linalg.norm(problem.violation(problem.row_values(zero, problem.rollout(zero)))) <= tol
    starts = [(FALLBACK_CONTINUED, fast.u if met else feasible, fast.active_set if met else None),
              (FALLBACK_RESTARTED, zero if at_rest else feasible, None)]
    res, tried = fast, []
    for name, start, active in starts:
        if start is None or any(np.array_equal(start, t) for t in tried):
            continue
        tried.append(start)
        res = newton(problem, start, tol=tol, max_iter=ROBUST_MAX_ITER, hessian="exact", active0=active, **opts)
        stages.append(_stage(name, res))
        if res.converged:
            res.fallback = name
            break
    res.stages = stages
    res.iterations = sum(st["iterations"] for st in stages)
    return res
