"""Scores of a controlled encounter against the case's optimum and the uncontrolled wing.

Pure functions of trajectories; no I/O.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np

from ..trajectory import Trajectory

__all__ = ["METRICS", "score", "aggregate", "TERMINAL_TOL", "GAP_TOL", "BoundBelowRun"]

#: Terminal errors below these count as meeting the constraints [rad, rad/s].
TERMINAL_TOL = (1e-6, 1e-6)

#: Relative slack of a matched bound: the solver stops within it of the optimum, so a run
#: with ``optimality_gap < 1 - GAP_TOL`` has a bound above its own cost, which is a bug.
GAP_TOL = 1e-6

#: Metric name -> (description, unit); the columns of a study's table, in order.
METRICS: dict[str, tuple[str, str]] = {
    "cost": ("J = 1/2 int (C_L - C_L,ref)^2 dt", "s"),
    "bound_cost": ("J of the matched bound: the optimum through the run's actuator (sample rate, u_max) "
                   "ending where the run ended", "s"),
    "optimality_gap": ("J / matched bound: >= 1, 1 = nothing left to gain with this actuator and end state",
                       "-"),
    "suppression_db": ("10 log10(J0 / J): gust-lift energy removed", "dB"),
    "cost_ratio_paper": ("J / J* of the paper's problem (fixed terminal state, unbounded, continuous-time): "
                         "below 1 only by missing the terminal state", "-"),
    "efficiency": ("(J0 - J) / (J0 - J*): 1 optimal, 0 no better than no control", "-"),
    "peak_lift_error": ("max |C_L - C_L,ref|", "-"),
    "rms_u": ("RMS pitch acceleration", "rad/s^2"),
    "peak_u": ("max |u|", "rad/s^2"),
    "peak_pitch": ("max |theta - theta_ref|", "rad"),
    "terminal_theta_error": ("theta(tf) - theta_ref", "rad"),
    "terminal_theta_dot_error": ("theta_dot(tf)", "rad/s"),
    "u_distance": ("||u - u*|| / ||u*|| (L2 in time)", "-"),
}


class BoundBelowRun(ValueError):
    """A run scored below its own matched bound (``optimality_gap < 1 - GAP_TOL``): a bug."""


#: Metrics where smaller magnitude is better (the rest: efficiency, larger is better).
LOWER_IS_BETTER = {k for k in METRICS if k not in ("efficiency", "suppression_db")}


def _l2(t: np.ndarray, u: np.ndarray) -> float:
    """L2 norm in time of a held sequence: u[k] over [t[k], t[k+1])."""
    dt = np.diff(t)
    return math.sqrt(float(np.sum(dt * u[:-1] ** 2)))


def score(traj: Trajectory, optimum: Trajectory, baseline: Trajectory,
          bound: Trajectory | None = None, *, exact_bound: bool = True) -> dict[str, float]:
    """The metrics of :data:`METRICS` for one run.

    Parameters
    ----------
    traj : Trajectory
        The controlled run.
    optimum : Trajectory
        The case's optimal manoeuvre (cost ``J*``).
    baseline : Trajectory
        The uncontrolled run (cost ``J0``).
    bound : Trajectory, optional
        The run's matched bound (``bound_cost``, ``optimality_gap``; NaN without one).
    exact_bound : bool
        Whether the bound is exact for this run (a sampled run: same held controls, same
        integrator). A continuous-mode run is bounded by the piecewise-linear optimum on its
        grid only up to the discretisation error, so a gap below 1 is reported, not raised.

    Returns
    -------
    dict
        Metric name -> value; also ``meets_terminal_constraints`` (bool) and
        ``below_optimum_by_constraint_violation`` (bool: ``J < J*`` only because the
        terminal constraints are not met, never an improvement on the optimum).

    Raises
    ------
    BoundBelowRun
        If ``J`` is below an exact matched bound by more than :data:`GAP_TOL`.
    """
    if traj.t.shape != optimum.t.shape or not np.allclose(traj.t, optimum.t, rtol=0, atol=1e-12):
        raise ValueError("trajectory and optimum must share the time grid")
    j, j_opt, j0 = float(traj.cost), float(optimum.cost), float(baseline.cost)
    theta_ref = float(traj.theta[0])          # every run starts at the reference state
    u_star = _l2(optimum.t, optimum.u)
    te = np.asarray(traj.terminal_error, float)
    meets = bool(abs(te[0]) <= TERMINAL_TOL[0] and abs(te[1]) <= TERMINAL_TOL[1])
    denom = j0 - j_opt
    j_bound = float(bound.cost) if bound is not None else math.nan
    gap = j / j_bound if j_bound > 0 else math.nan
    if exact_bound and gap < 1.0 - GAP_TOL:
        raise BoundBelowRun(f"J = {j:.9g} s is below its matched bound {j_bound:.9g} s (gap {gap:.9f} < "
                            f"1 - {GAP_TOL:g}): the bound or the run is wrong")
    return {
        "cost": j,
        "bound_cost": j_bound,
        "optimality_gap": gap,
        "suppression_db": 10.0 * math.log10(j0 / j) if j > 0 and j0 > 0 else math.nan,
        "cost_ratio_paper": j / j_opt if j_opt > 0 else math.nan,
        "efficiency": (j0 - j) / denom if denom > 0 else math.nan,
        "peak_lift_error": float(np.max(np.abs(traj.cl - traj.cl_ref))),
        "rms_u": _l2(traj.t, traj.u) / math.sqrt(traj.t[-1] - traj.t[0]),
        "peak_u": float(np.max(np.abs(traj.u))),
        "peak_pitch": float(np.max(np.abs(traj.theta - theta_ref))),
        "terminal_theta_error": float(te[0]),
        "terminal_theta_dot_error": float(te[1]),
        "u_distance": _l2(traj.t, traj.u - optimum.u) / u_star if u_star > 0 else math.nan,
        "meets_terminal_constraints": meets,
        "below_optimum_by_constraint_violation": bool(j < j_opt and not meets),
    }


def aggregate(scores: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean and sample standard deviation over seeds of each metric.

    Returns ``{metric: mean, metric + "_std": std, "n_seeds": n, ...}``; boolean flags
    are combined with ``all`` (meets constraints) and ``any`` (below optimum).
    """
    rows = list(scores)
    if not rows:
        raise ValueError("nothing to aggregate")
    out: dict[str, Any] = {"n_seeds": len(rows)}
    for k in METRICS:
        vals = np.array([r[k] for r in rows], dtype=float)
        out[k] = float(np.mean(vals))
        out[k + "_std"] = float(np.std(vals, ddof=1)) if len(rows) > 1 else 0.0
    out["meets_terminal_constraints"] = all(r["meets_terminal_constraints"] for r in rows)
    out["below_optimum_by_constraint_violation"] = any(r["below_optimum_by_constraint_violation"] for r in rows)
    return out
