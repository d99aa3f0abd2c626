"""Scores of a controlled encounter: the gap to its case's requirement optimum, and a ranking that holds up.

Pure functions of trajectories and score rows; no I/O. The three numbers a row is read by
(``docs/problem.md``, "Scores: the requirement and its yardstick"):

``gap = J / requirement_bound``
    ``requirement_bound`` is the optimum of the case through the row's actuator (sample rate,
    ``u_max``) on the plant that flew, subject to the study's requirement (terminal box,
    envelope). Every controller of a case and hardware divides by the same number, so the gap
    orders rows exactly as ``J`` does; a row that meets the requirement is a feasible point of
    that problem, so its gap is >= 1 (below ``1 - GAP_TOL`` is a bug: :class:`BoundBelowRun`).
``end_state_gap = J / end_state_bound``
    A diagnostic: the optimum through the same actuator that ends exactly where the run ended.
    How well the run used the end state it reached; every run has its own denominator, so it
    does not order controllers (two runs 8 urad apart at mid-chord have bounds 350x apart).
``suppression_db = 10 log10(J0 / J)``
    The gust-lift energy removed, against the uncontrolled wing.

:func:`rank_rows` ranks the rows of each case, hardware and requirement: those that meet the
requirement by ``J``, then those that miss it; over seeds (shared by every controller of a
case) one row is ahead of another only if it is better on every seed or a paired t-test says
so at 95 %, otherwise they tie.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np

from ..requirement import MISS_FIELDS, Requirement
from ..trajectory import Trajectory

__all__ = ["METRICS", "score", "aggregate", "rank_rows", "beats", "GAP_TOL", "BoundBelowRun", "SIGNIFICANCE"]

#: Relative slack of a bound: the solver stops within it of the optimum, so a run that meets the
#: requirement with ``gap < 1 - GAP_TOL`` (or any run with ``end_state_gap`` below it) is a bug.
GAP_TOL = 1e-6

#: A paired t-test over seeds ranks one row ahead of another below this p-value (two-sided).
SIGNIFICANCE = 0.05

#: The run's computation on the machine that ran it (``Trajectory.timing``): they differ between
#: two runs of one study, so compare results without them. NaN for a law with no commands timed.
TIMING_METRICS: dict[str, tuple[str, str]] = {
    "command_median_s": ("median wall time of a command on the sample path (the machine's)", "s"),
    "command_p99_s": ("99th percentile of the command time (the machine's)", "s"),
    "deadline_misses": ("commands longer than one sample period (the machine's)", "-"),
    "prepare_deadline_misses": ("preparations off the sample path longer than their budget (the machine's)", "-"),
}

#: Metric name -> (description, unit); the numeric columns of a study's table, in order.
METRICS: dict[str, tuple[str, str]] = {
    "cost": ("J = 1/2 int (C_L - C_L,ref)^2 dt", "s"),
    "gap": ("J / requirement_bound: orders the rows of a case and hardware as J does; >= 1 for every row "
            "that meets the requirement", "-"),
    "requirement_bound": ("J of the requirement optimum: the optimum through the row's actuator (sample rate, "
                          "u_max) on the plant that flew, subject to the requirement; one per case, hardware and "
                          "requirement", "s"),
    "suppression_db": ("10 log10(J0 / J): gust-lift energy removed", "dB"),
    "end_state_gap": ("J / end_state_bound: how well the run used the end state it reached (>= 1; a diagnostic, "
                      "it does not order rows)", "-"),
    "end_state_bound": ("J of the optimum through the row's actuator that ends where the run ended", "s"),
    "cost_ratio_paper": ("J / J* of the paper's problem (fixed terminal state, unbounded, continuous-time): "
                         "below 1 only by missing the terminal state", "-"),
    "efficiency": ("(J0 - J) / (J0 - J*): 1 optimal, 0 no better than no control", "-"),
    "terminal_theta_error": ("theta(tf) - theta_ref", "rad"),
    "terminal_theta_dot_error": ("theta_dot(tf)", "rad/s"),
    "peak_u": ("max |u|", "rad/s^2"),
    "peak_pitch": ("max |theta - theta_ref| (at the sample instants and tf)", "rad"),
    "peak_theta_dot": ("max |theta_dot| (at the sample instants and tf)", "rad/s"),
    "peak_lift_error": ("max |C_L - C_L,ref|", "-"),
    "rms_u": ("RMS pitch acceleration", "rad/s^2"),
    "u_distance": ("||u - u*|| / ||u*|| (L2 in time, u* the paper's optimum)", "-"),
    **{f"miss_{k}": (f"{what} (0: met)", unit) for k, (what, unit) in MISS_FIELDS.items()},
    **TIMING_METRICS,
}


class BoundBelowRun(ValueError):
    """A run scored below a bound it is feasible for: a bug (of the bound or of the run)."""


def _l2(t: np.ndarray, u: np.ndarray) -> float:
    """L2 norm in time of a held sequence: u[k] over [t[k], t[k+1])."""
    dt = np.diff(t)
    return math.sqrt(float(np.sum(dt * u[:-1] ** 2)))


#: An uncontrolled cost [s] at or below this is no gust to alleviate (a gust ratio of 0 leaves J0 at
#: round-off, ~1e-33 s; the weakest gust of the shipped studies, GR 0.25, has J0 ~ 1e-2 s): the
#: ratios to J0, J* and the bounds are then undefined (NaN), and no bound is checked.
NO_GUST_COST = 1e-20


def score(traj: Trajectory, optimum: Trajectory, baseline: Trajectory, requirement: Requirement,
          yardstick: Trajectory | None = None, end_state: Trajectory | None = None, *,
          exact_bound: bool = True) -> dict[str, Any]:
    """The metrics of :data:`METRICS` for one run, and its check against the requirement.

    Parameters
    ----------
    traj : Trajectory
        The run.
    optimum : Trajectory
        The paper's optimum of the case (``J*``; also the reference of ``u_distance``).
    baseline : Trajectory
        The uncontrolled run (``J0``).
    requirement : Requirement
        What the run must achieve.
    yardstick : Trajectory, optional
        The requirement optimum of the run's case and hardware (``requirement_bound``, ``gap``).
    end_state : Trajectory, optional
        The run's end-state bound (``end_state_bound``, ``end_state_gap``).
    exact_bound : bool
        Whether the bounds are exact for this run (a sampled run: the same held controls and
        integrator). A continuous-mode run is bounded by the piecewise-linear optimum on its grid
        only up to the discretisation error, so a gap below 1 is reported, not raised.

    Returns
    -------
    dict
        Metric name -> value; also ``meets_requirement`` (bool) and ``requirement_miss`` (the worst
        miss in words, ``""`` when met).

    Raises
    ------
    BoundBelowRun
        If a run that meets the requirement is below its requirement bound, or any run below its
        end-state bound, by more than :data:`GAP_TOL`.
    """
    same_grid = traj.t.shape == optimum.t.shape and np.allclose(traj.t, optimum.t, rtol=0, atol=1e-12)
    j, j_opt, j0 = float(traj.cost), float(optimum.cost), float(baseline.cost)
    check = requirement.check(traj)
    te = np.asarray(traj.terminal_error, float)
    j_req = float(yardstick.cost) if yardstick is not None else math.nan
    j_end = float(end_state.cost) if end_state is not None else math.nan
    gap = j / j_req if j_req > 0 else math.nan
    end_gap = j / j_end if j_end > 0 else math.nan
    if not j0 > NO_GUST_COST:          # nothing to alleviate (gust ratio 0): every ratio is round-off
        gap = end_gap = j_opt = j0 = math.nan
        exact_bound = False
    if exact_bound and check.meets and gap < 1.0 - GAP_TOL:
        raise BoundBelowRun(f"J = {j:.9g} s meets the requirement ({requirement.text()}) yet is below its "
                            f"requirement bound {j_req:.9g} s (gap {gap:.9f} < 1 - {GAP_TOL:g}): the bound or the "
                            "run is wrong")
    if exact_bound and end_gap < 1.0 - GAP_TOL:
        raise BoundBelowRun(f"J = {j:.9g} s is below its end-state bound {j_end:.9g} s (gap {end_gap:.9f} < "
                            f"1 - {GAP_TOL:g}): the bound or the run is wrong")
    u_star = _l2(optimum.t, optimum.u)
    denom = j0 - j_opt
    return {
        "cost": j,
        "gap": gap,
        "requirement_bound": j_req,
        "suppression_db": 10.0 * math.log10(j0 / j) if j > 0 and j0 > 0 else math.nan,
        "end_state_gap": end_gap,
        "end_state_bound": j_end,
        "cost_ratio_paper": j / j_opt if j_opt > 0 else math.nan,
        "efficiency": (j0 - j) / denom if denom > 0 else math.nan,
        "terminal_theta_error": float(te[0]),
        "terminal_theta_dot_error": float(te[1]),
        "peak_u": float(np.max(np.abs(traj.u))),
        "peak_pitch": check.peak_pitch,
        "peak_theta_dot": check.peak_theta_dot,
        "peak_lift_error": float(np.max(np.abs(traj.cl - traj.cl_ref))),
        "rms_u": _l2(traj.t, traj.u) / math.sqrt(traj.t[-1] - traj.t[0]),
        "u_distance": _l2(traj.t, traj.u - optimum.u) / u_star if u_star > 0 and same_grid else math.nan,
        **{f"miss_{k}": v for k, v in check.misses.items()},
        **_timing(traj),
        "meets_requirement": check.meets,
        "requirement_miss": check.worst,
    }


def _timing(traj: Trajectory) -> dict[str, float]:
    """:data:`TIMING_METRICS` of a run (NaN where its timing has no such number)."""
    t = getattr(traj, "timing", None) or {}
    out = {}
    for k in TIMING_METRICS:
        v = t.get(k)
        out[k] = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan
    return out


def aggregate(scores: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean and sample standard deviation over seeds of each metric.

    Returns ``{metric: mean, metric + "_std": std, "n_seeds": n, ...}``; a row meets the
    requirement only if every seed does, misses by the most any seed misses (``miss_*``: the
    largest, not the mean), and keeps each seed's cost (``seed_costs``) for :func:`rank_rows`.
    """
    rows = list(scores)
    if not rows:
        raise ValueError("nothing to aggregate")
    out: dict[str, Any] = {"n_seeds": len(rows)}
    for k in METRICS:
        vals = np.array([r[k] for r in rows], dtype=float)
        out[k] = float(np.max(vals)) if k.startswith("miss_") else float(np.mean(vals))
        out[k + "_std"] = float(np.std(vals, ddof=1)) if len(rows) > 1 else 0.0
    out["meets_requirement"] = all(r["meets_requirement"] for r in rows)
    worst = [r["requirement_miss"] for r in rows if r["requirement_miss"]]
    out["requirement_miss"] = max(worst, key=len) if worst else ""
    if len(worst) > 1 and len(rows) > 1:
        out["requirement_miss"] += f" ({len(worst)} of {len(rows)} seeds miss)"
    out["seed_costs"] = [float(r["cost"]) for r in rows]
    return out


def beats(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether row ``a`` is ahead of row ``b`` on ``J``: lower on every shared seed, or (two seeds or
    more) lower on average with a paired two-sided t-test below :data:`SIGNIFICANCE`. One seed:
    strictly lower (to 1e-12 of ``J``). The seeds are paired by ``seeds`` (a row whose run failed
    for a seed is compared on the seeds both have; with none in common, no row is ahead)."""
    ja, jb = np.asarray(a["seed_costs"], float), np.asarray(b["seed_costs"], float)
    sa, sb = a.get("seeds"), b.get("seeds")
    if sa is not None and sb is not None and list(sa) != list(sb):
        common = [x for x in sa if x in set(sb)]
        if not common:
            return False
        ia, ib = {x: i for i, x in enumerate(sa)}, {x: i for i, x in enumerate(sb)}
        ja, jb = ja[[ia[x] for x in common]], jb[[ib[x] for x in common]]
    if ja.shape != jb.shape:
        raise ValueError("rows compared on J must share their seeds")
    tol = 1e-12 * np.maximum(np.abs(ja), np.abs(jb))
    if np.all(ja < jb - tol):
        return True
    if ja.size < 2:
        return False
    d = ja - jb
    if not np.mean(d) < 0:
        return False
    from scipy.stats import ttest_rel

    if np.all(d == d[0]):                  # no spread: the test is undefined, the sign decides
        return bool(d[0] < 0)
    return bool(ttest_rel(ja, jb).pvalue < SIGNIFICANCE)


def rank_rows(rows: list[dict[str, Any]]) -> None:
    """Set ``rank`` on rows of one case, hardware and requirement (the controllers; references get
    none): 1 plus the number of rows ahead of it (:func:`beats`), the rows that meet the requirement
    before all that miss it. Ties share a rank; ``ties_with`` lists the rows a row ties with."""
    groups = [[r for r in rows if r["meets_requirement"]], [r for r in rows if not r["meets_requirement"]]]
    offset = 0
    for members in groups:
        for r in members:
            ahead = [o for o in members if o is not r and beats(o, r)]
            r["rank"] = offset + 1 + len(ahead)
            r["ties_with"] = [str(o["controller"]) for o in members
                              if o is not r and not beats(o, r) and not beats(r, o)]
        offset += len(members)
