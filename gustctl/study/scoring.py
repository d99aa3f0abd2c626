"""Scores of a controlled encounter: the gap to its case's requirement optimum, and a ranking that holds up.

Pure functions of trajectories and score rows; no I/O. The three numbers a row is read by
(``docs/problem.md``, "Scores: the requirement and its yardstick"):

``gap = J / requirement_bound``
    ``requirement_bound`` is the optimum of the case through the row's actuator (sample rate,
    ``u_max``) on the plant that flew, subject to the study's requirement (terminal box,
    envelope) judged at its resolution, resolved in the discretisation (``plan`` module notes).
    Every controller of a case and hardware divides by the same number, so the gap orders rows
    exactly as ``J`` does; a row that meets the requirement is a feasible point of that problem,
    so its gap is >= 1 (below ``1 - GAP_TOL`` against the bound on its own grid is a bug:
    :class:`BoundBelowRun`).
``end_state_gap = J / end_state_bound``
    A diagnostic: the optimum through the same actuator that ends exactly where the run ended.
    How well the run used the end state it reached; every run has its own denominator, so it
    does not order controllers (two runs 8 urad apart at mid-chord have bounds 350x apart).
``suppression_db = 10 log10(J0 / J)``
    The gust-lift energy removed, against the uncontrolled wing.

Over seeds a row is one consistent set of numbers (:func:`aggregate`): ``J`` the mean over
seeds, and every ratio formed from means (``gap = J / requirement_bound``, ``suppression_db =
10 log10(J0 / J)``, ...), with a 95 % confidence interval for ``J`` and the gap.

:func:`rank_rows` ranks the rows of each case, hardware and requirement (``docs/problem.md``,
"A verdict survives its resolution"): those that meet the requirement by ``J``, then those that
miss it by how far they miss, then by ``J``. Over seeds (shared by every controller of a case)
one row is ahead of another only where a paired t-test on ``log J`` rejects equality at 5 %
after Holm's correction over the table's pairs; one seed (deterministic rows) separates two
rows whose ``J`` differ by more than the discretisation floor. Ties form tiers (ranks are
transitive), and letters state a row tied with two rows that are separated.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np

from ..requirement import MISS_FIELDS, Requirement
from ..trajectory import Trajectory

__all__ = ["METRICS", "AVERAGED", "TIMING_METRICS", "score", "aggregate", "run_timing", "aggregate_timing",
           "rank_rows", "beats", "compare_rows", "verdict_tolerance", "GAP_TOL", "BoundBelowRun", "SIGNIFICANCE",
           "FLOOR_FACTOR", "seeds_needed"]

#: Relative slack of a bound: the solver stops within it of the optimum, so a run that meets the
#: requirement with ``gap < 1 - GAP_TOL`` (or any run with ``end_state_gap`` below it) is a bug.
GAP_TOL = 1e-6

#: The family-wise level of the paired tests over seeds: one row is ahead of another where the
#: Holm-corrected two-sided p-value of the paired t-test on ``log J`` is below it.
SIGNIFICANCE = 0.05

#: A row whose ``J`` is within this factor of its yardstick's discretisation floor is not resolved
#: (``resolved`` false): its own ``J`` is as uncertain as the floor.
FLOOR_FACTOR = 100.0

#: The run's computation on the machine that ran it (``Trajectory.timing``): they differ between
#: two runs of one study, so they are no metric of the score rows (:data:`METRICS`) but the columns
#: of ``timing.csv`` (:func:`run_timing`, :func:`aggregate_timing`; :mod:`gustctl.study.store`),
#: each a mean over seeds with its ``_std``. NaN for a law with no commands timed.
TIMING_METRICS: dict[str, tuple[str, str]] = {
    "command_median_s": ("median wall time of a command on the sample path (the machine's)", "s"),
    "command_p99_s": ("99th percentile of the command time (the machine's)", "s"),
    "deadline_misses": ("commands longer than one sample period (the machine's)", "-"),
    "prepare_deadline_misses": ("preparations off the sample path longer than their budget (the machine's)", "-"),
}

#: Metric name -> (description, unit); the numeric columns of a study's table, in order. Over seeds
#: (:func:`aggregate`) the metrics of :data:`AVERAGED` are means (with ``_std``), the ratios are
#: formed from those means, ``*_ci_lo``/``*_ci_hi`` are 95 % confidence limits, and the misses,
#: violations, error estimates and the tolerances a row needs are the largest over seeds.
METRICS: dict[str, tuple[str, str]] = {
    "cost": ("J = 1/2 int (C_L - C_L,ref)^2 dt; over seeds the mean", "s"),
    "cost_ci_lo": ("lower 95 % confidence limit of the mean J over seeds (Student t; null for one seed)", "s"),
    "cost_ci_hi": ("upper 95 % confidence limit of the mean J over seeds", "s"),
    "gap": ("cost / requirement_bound (both means over seeds): orders the rows of a case and hardware as J "
            "does; >= 1 for every row that meets the requirement", "-"),
    "gap_ci_lo": ("lower 95 % confidence limit of the gap over seeds (t interval of the ratio of means, "
                  "delta method; null for one seed)", "-"),
    "gap_ci_hi": ("upper 95 % confidence limit of the gap over seeds", "-"),
    "requirement_bound": ("J of the requirement optimum, J_req: the optimum through the row's actuator (sample "
                          "rate, u_max, rate limit, lag) on the plant that flew, subject to the requirement widened "
                          "by its resolution, on a grid that resolves it; one per case, hardware and requirement; "
                          "over seeds the mean", "s"),
    "requirement_bound_error": ("relative discretisation-error estimate of requirement_bound (the change of the "
                                "last halving of its grid; the largest over seeds)", "-"),
    "discretisation_floor": ("|J_req on the study's grid - J_req resolved|: the discretisation's absolute floor "
                             "(the largest over seeds); a J within 100 times it is not resolved", "s"),
    "suppression_db": ("10 log10(baseline_cost / cost) (both means over seeds): gust-lift energy removed", "dB"),
    "end_state_gap": ("cost / end_state_bound (both means over seeds): how well the run used the end state it "
                      "reached (>= 1; a diagnostic, it does not order rows)", "-"),
    "end_state_bound": ("J of the optimum through the row's actuator that ends where the run ended; over seeds "
                        "the mean", "s"),
    "baseline_cost": ("J0: J of the uncontrolled wing on the plant that flew; over seeds the mean", "s"),
    "paper_optimum_cost": ("J*: J of the paper's optimum (fixed terminal state, unbounded, continuous-time) on "
                           "the design model; over seeds the mean", "s"),
    "cost_ratio_paper": ("cost / paper_optimum_cost, J / J*: below 1 only by not ending at the fixed end (every "
                         "requirement optimum with a box does)", "-"),
    "efficiency": ("(J0 - J) / (J0 - J*) with the means: 1 matches the paper's optimum J*, 0 no better than no "
                   "control; above 1 only by not ending at the fixed end", "-"),
    "terminal_theta_error": ("theta(tf) - theta_ref; over seeds the mean", "rad"),
    "terminal_theta_dot_error": ("theta_dot(tf); over seeds the mean", "rad/s"),
    "peak_u": ("max |u|; over seeds the mean", "rad/s^2"),
    "peak_pitch": ("max |theta - theta_ref| (at the sample instants and tf); over seeds the mean", "rad"),
    "peak_theta_dot": ("max |theta_dot| (at the sample instants and tf); over seeds the mean", "rad/s"),
    "peak_lift_error": ("max |C_L - C_L,ref|; over seeds the mean", "-"),
    "rms_u": ("RMS pitch acceleration; over seeds the mean", "rad/s^2"),
    "u_distance": ("||u - u*|| / ||u*|| (L2 in time, u* the paper's optimum); over seeds the mean", "-"),
    **{f"miss_{k}": (f"{what} (0: met; the largest over seeds)", unit) for k, (what, unit) in MISS_FIELDS.items()},
    "violation": ("the worst miss as a fraction of its limit (0: met; the largest over seeds): misses rank by it",
                  "-"),
    "needs_tol_theta": ("the smallest tolerance on |theta(tf) - theta_ref| this row would meet at the "
                        "requirement's resolution (the largest over seeds; null for a free end)", "rad"),
    "needs_tol_theta_dot": ("the smallest tolerance on |theta_dot(tf)| this row would meet (as needs_tol_theta)",
                            "rad/s"),
    "verdict_tol_theta": ("the tolerance on |theta(tf) - theta_ref| from which the winner of this row's case, "
                          "hardware and requirement would change (verdict_flip_to, with a lower J, would lead); null "
                          "if none would", "rad"),
}

#: The metrics that are means over seeds (each with its ``_std``, the sample standard deviation).
AVERAGED = ("cost", "requirement_bound", "end_state_bound", "baseline_cost", "paper_optimum_cost",
            "terminal_theta_error", "terminal_theta_dot_error", "peak_u", "peak_pitch", "peak_theta_dot",
            "peak_lift_error", "rms_u", "u_distance")

#: The metrics that are the largest over seeds (the worst seed decides).
_LARGEST = ("requirement_bound_error", "discretisation_floor", *(f"miss_{k}" for k in MISS_FIELDS), "violation",
            "needs_tol_theta", "needs_tol_theta_dot")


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
        The requirement optimum of the run's case and hardware on the run's grid (the exact bound
        of the check), its ``meta["yardstick"]`` the resolved value (``requirement_bound``, ``gap``)
        and its error estimate.
    end_state : Trajectory, optional
        The run's end-state bound (``end_state_bound``, ``end_state_gap``).
    exact_bound : bool
        Whether the bounds are exact for this run (a sampled run: the same held controls and
        integrator). A continuous-mode run is bounded by the piecewise-linear optimum on its grid
        only up to the discretisation error, so a gap below 1 is reported, not raised.

    Returns
    -------
    dict
        Metric name -> value; also ``meets_requirement`` (bool), ``requirement_miss`` (the worst
        miss in words, ``""`` when met), ``violation_resolution`` (the resolution of the worst
        missed part, as a fraction of its limit) and ``resolved`` (whether the yardstick is resolved
        and ``J`` is above :data:`FLOOR_FACTOR` times its floor; None without a yardstick).

    Raises
    ------
    BoundBelowRun
        If a run that meets the requirement is below its requirement bound on its own grid, or any
        run below its end-state bound, by more than :data:`GAP_TOL`.
    """
    same_grid = traj.t.shape == optimum.t.shape and np.allclose(traj.t, optimum.t, rtol=0, atol=1e-12)
    j, j_opt, j0 = float(traj.cost), float(optimum.cost), float(baseline.cost)
    check = requirement.check(traj)
    te = np.asarray(traj.terminal_error, float)
    # The yardstick on the run's own grid bounds the run exactly; the gap divides by its resolved
    # value (the same number unless the grid does not resolve it: plan module notes).
    j_grid = float(yardstick.cost) if yardstick is not None else math.nan
    info = (yardstick.meta.get("yardstick") or {}) if yardstick is not None else {}
    j_req = float(info.get("bound", j_grid))
    j_req_error = float(info.get("error", math.nan)) if yardstick is not None else math.nan
    floor = float(info.get("floor", math.nan)) if yardstick is not None else math.nan
    j_end = float(end_state.cost) if end_state is not None else math.nan
    gap = j / j_req if j_req > 0 else math.nan
    end_gap = j / j_end if j_end > 0 else math.nan
    if not j0 > NO_GUST_COST:          # nothing to alleviate (gust ratio 0): every ratio is round-off
        gap = end_gap = j_opt = j0 = j_req = math.nan
        exact_bound = False
    resolved = None
    if yardstick is not None:
        resolved = bool(info.get("resolved", True)) and not j <= FLOOR_FACTOR * floor
    if exact_bound and check.meets and j < j_grid * (1.0 - GAP_TOL):
        raise BoundBelowRun(f"J = {j:.9g} s meets the requirement ({requirement.text()}) yet is below its "
                            f"requirement bound {j_grid:.9g} s on the same grid (J / bound {j / j_grid:.9f} < 1 - "
                            f"{GAP_TOL:g}): the bound or the run is wrong")
    if exact_bound and end_gap < 1.0 - GAP_TOL:
        raise BoundBelowRun(f"J = {j:.9g} s is below its end-state bound {j_end:.9g} s (gap {end_gap:.9f} < "
                            f"1 - {GAP_TOL:g}): the bound or the run is wrong")
    u_star = _l2(optimum.t, optimum.u)
    denom = j0 - j_opt
    limits = requirement.limits()
    needs = {part: requirement.limit_to_meet(part, check.values[part]) if limits[part] is not None else math.nan
             for part in ("terminal_theta", "terminal_theta_dot")}
    return {
        "cost": j,
        "cost_ci_lo": math.nan,
        "cost_ci_hi": math.nan,
        "gap": gap,
        "gap_ci_lo": math.nan,
        "gap_ci_hi": math.nan,
        "requirement_bound": j_req,
        "requirement_bound_error": j_req_error,
        "discretisation_floor": floor,
        "suppression_db": 10.0 * math.log10(j0 / j) if j > 0 and j0 > 0 else math.nan,
        "end_state_gap": end_gap,
        "end_state_bound": j_end,
        "baseline_cost": j0,
        "paper_optimum_cost": j_opt,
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
        "violation": check.violation,
        "needs_tol_theta": needs["terminal_theta"],
        "needs_tol_theta_dot": needs["terminal_theta_dot"],
        "verdict_tol_theta": math.nan,
        "meets_requirement": check.meets,
        "requirement_miss": check.worst,
        "violation_resolution": _violation_resolution(requirement, check),
        "resolved": resolved,
    }


def _violation_resolution(requirement: Requirement, check) -> float:
    """The resolution of a row's worst missed part as a fraction of its limit: two misses closer
    than this are the same miss (0 when met)."""
    if check.meets:
        return 0.0
    limits = requirement.limits()
    worst = max((k for k, v in check.misses.items() if v), key=lambda k: check.misses[k] / (limits[k] or 1.0))
    limit = limits[worst]
    return requirement.slack(worst, limit) / limit if limit else 0.0


def run_timing(traj: Trajectory) -> dict[str, float]:
    """:data:`TIMING_METRICS` of a run, from its ``timing`` [s, commands] (NaN where it has no such
    number: a reference run, a continuous loop's deadline misses)."""
    t = getattr(traj, "timing", None) or {}
    out = {}
    for k in TIMING_METRICS:
        v = t.get(k)
        out[k] = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan
    return out


def _mean_and_std(out: dict[str, Any], key: str, vals: np.ndarray) -> None:
    """``out[key]``, the mean of ``vals`` over seeds, and ``out[key + "_std"]``, their sample
    standard deviation (0 for one seed)."""
    n = vals.size
    out[key] = float(np.mean(vals))
    out[key + "_std"] = float(np.std(vals, ddof=1)) if n > 1 else 0.0


def aggregate_timing(timings: Iterable[Mapping[str, Any]]) -> dict[str, float]:
    """One row's timing from its seeds' (:func:`run_timing`): the mean over seeds of each metric of
    :data:`TIMING_METRICS` and its ``_std``, as :func:`aggregate` does for :data:`AVERAGED`."""
    rows = list(timings)
    if not rows:
        raise ValueError("nothing to aggregate")
    out: dict[str, float] = {}
    for k in TIMING_METRICS:
        _mean_and_std(out, k, np.array([r.get(k, math.nan) for r in rows], dtype=float))
    return out


def _t_quantile(n: int) -> float:
    """The two-sided 95 % Student t quantile with ``n - 1`` degrees of freedom."""
    from scipy.stats import t as student

    return float(student.ppf(0.975, n - 1))


def aggregate(scores: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """One row from the scores of its seeds (module notes): one consistent set of numbers.

    The metrics of :data:`AVERAGED` are means over seeds (``_std``: the sample standard deviation;
    0 for one seed); ``gap``, ``suppression_db``, ``end_state_gap``, ``cost_ratio_paper`` and
    ``efficiency`` are formed from those means (``gap = cost / requirement_bound``, ...), so that
    every ratio can be recomputed from the row's own columns (their ``_std`` is NaN: a spread of a
    ratio of means is its confidence interval); ``cost_ci_*`` and ``gap_ci_*`` are 95 % confidence
    limits (Student t; for the gap the delta method on the ratio of means, which is the t interval
    of ``J`` divided by the bound when the bound is one number); misses, violations, error
    estimates and needed tolerances are the largest over seeds. A row meets the requirement only if
    every seed does, and is resolved only if every seed is. ``seed_costs`` keeps each seed's ``J``
    for :func:`rank_rows`.
    """
    rows = list(scores)
    if not rows:
        raise ValueError("nothing to aggregate")
    n = len(rows)
    out: dict[str, Any] = {"n_seeds": n}
    col = {k: np.array([r.get(k, math.nan) for r in rows], dtype=float) for k in METRICS}
    for k in METRICS:
        vals = col[k]
        if k in AVERAGED:
            _mean_and_std(out, k, vals)
        elif k in _LARGEST:
            finite = vals[~np.isnan(vals)]
            out[k] = float(np.max(finite)) if finite.size else math.nan
            out[k + "_std"] = math.nan
        else:
            out[k] = math.nan
            out[k + "_std"] = math.nan
    j, j_req, j_end = out["cost"], out["requirement_bound"], out["end_state_bound"]
    j0, j_opt = out["baseline_cost"], out["paper_optimum_cost"]
    out["gap"] = j / j_req if j_req > 0 else math.nan
    out["end_state_gap"] = j / j_end if j_end > 0 else math.nan
    out["suppression_db"] = 10.0 * math.log10(j0 / j) if j > 0 and j0 > 0 else math.nan
    out["cost_ratio_paper"] = j / j_opt if j_opt > 0 else math.nan
    out["efficiency"] = (j0 - j) / (j0 - j_opt) if j0 - j_opt > 0 else math.nan
    if n > 1:
        t = _t_quantile(n)
        half = t * float(np.std(col["cost"], ddof=1)) / math.sqrt(n)
        out["cost_ci_lo"], out["cost_ci_hi"] = j - half, j + half
        if j_req > 0:
            # delta method: the ratio R = mean J / mean B has the spread of J_i - R B_i over mean B
            resid = col["cost"] - out["gap"] * col["requirement_bound"]
            half_gap = t * float(np.std(resid, ddof=1)) / (math.sqrt(n) * j_req)
            out["gap_ci_lo"], out["gap_ci_hi"] = out["gap"] - half_gap, out["gap"] + half_gap
    out["meets_requirement"] = all(r["meets_requirement"] for r in rows)
    flags = [r.get("resolved") for r in rows]
    out["resolved"] = None if all(f is None for f in flags) else all(f is not False for f in flags)
    out["violation_resolution"] = max(float(r.get("violation_resolution") or 0.0) for r in rows)
    worst = [r for r in rows if r["requirement_miss"]]
    out["requirement_miss"] = max(worst, key=lambda r: r.get("violation", 0.0))["requirement_miss"] if worst else ""
    if len(worst) > 1 and n > 1:
        out["requirement_miss"] += f" ({len(worst)} of {n} seeds miss)"
    out["seed_costs"] = [float(r["cost"]) for r in rows]
    return out


# ---- comparing rows over seeds -----------------------------------------------------------------
def _paired(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The two rows' ``J`` on the seeds they share (``seeds`` pairs them; without it, in order)."""
    ja, jb = np.asarray(a["seed_costs"], float), np.asarray(b["seed_costs"], float)
    sa, sb = a.get("seeds"), b.get("seeds")
    if sa is not None and sb is not None and list(sa) != list(sb):
        common = [x for x in sa if x in set(sb)]
        ia, ib = {x: i for i, x in enumerate(sa)}, {x: i for i, x in enumerate(sb)}
        ja, jb = ja[[ia[x] for x in common]], jb[[ib[x] for x in common]]
    if ja.shape != jb.shape:
        raise ValueError("rows compared on J must share their seeds")
    return ja, jb


def _log(j: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(j, 1e-300))


def _pair(a: Mapping[str, Any], b: Mapping[str, Any], floor: float) -> dict[str, Any]:
    """One comparison: ``n`` shared seeds, the direction (``a_lower``), and ``p`` (the two-sided
    p-value of the paired t-test on ``log J``; None for one seed, where ``separated`` is decided by
    the floor alone, and 1 where the difference is within the floor)."""
    ja, jb = _paired(a, b)
    n = int(ja.size)
    if n == 0:
        return {"n": 0, "a_lower": False, "p": None, "separated": False, "d_mean": 0.0, "d_sd": 0.0}
    d = _log(ja) - _log(jb)
    gap = abs(float(np.mean(ja)) - float(np.mean(jb)))
    within = gap <= max(floor, 1e-12 * max(float(np.max(ja)), float(np.max(jb))))
    out = {"n": n, "a_lower": bool(np.mean(d) < 0), "d_mean": float(np.mean(d)),
           "d_sd": float(np.std(d, ddof=1)) if n > 1 else 0.0}
    if n == 1:
        return {**out, "p": None, "separated": not within}
    if within or np.all(d == 0):
        return {**out, "p": 1.0, "separated": False}
    if out["d_sd"] <= 1e-12 * abs(out["d_mean"]):     # the same log-ratio on every seed: the test's limit
        return {**out, "p": 0.0, "separated": False}
    from scipy.stats import t as student

    t_stat = out["d_mean"] / (out["d_sd"] / math.sqrt(n))     # the paired t statistic (ttest_rel's)
    return {**out, "p": float(2.0 * student.sf(abs(t_stat), n - 1)), "separated": False}


def compare_rows(rows: list[Mapping[str, Any]], *, floor: float = 0.0) -> dict[tuple[int, int], dict[str, Any]]:
    """Every pair of ``rows`` compared on ``J`` (module notes): ``(i, j) -> {"separated", "a_lower",
    "p", "p_holm", "n", ...}`` for ``i < j``.

    One shared seed: separated when the ``J`` differ by more than ``floor`` [s] (the
    discretisation floor of their yardstick). Two or more: separated when the paired t-test on
    ``log J`` rejects equality at :data:`SIGNIFICANCE` after Holm's step-down correction over all
    the pairs tested here (``p_holm``, the adjusted p-value), and the mean ``J`` differ by more
    than ``floor``.
    """
    pairs = {(i, j): _pair(rows[i], rows[j], floor) for i in range(len(rows)) for j in range(i + 1, len(rows))}
    tested = sorted((p["p"], k) for k, p in pairs.items() if p["p"] is not None)
    m, running = len(tested), 0.0
    for rank, (p, k) in enumerate(tested):
        running = max(running, min(1.0, (m - rank) * p))      # Holm's adjusted p-values, monotone
        pairs[k]["p_holm"] = running
        pairs[k]["separated"] = running < SIGNIFICANCE
        pairs[k]["tests"] = m
    for p in pairs.values():
        p.setdefault("p_holm", None)
        p.setdefault("tests", m)
    return pairs


def seeds_needed(d_mean: float, d_sd: float, tests: int, *, cap: int = 10_000) -> int | None:
    """Seeds a paired t-test on ``log J`` would need to separate two rows at :data:`SIGNIFICANCE`
    (Bonferroni over ``tests`` pairs, which Holm never needs more than), if the mean and spread of
    their log-ratio stayed as seen: the smallest ``n`` with ``t(1 - alpha / (2 tests), n - 1) sd /
    sqrt(n) < |mean|``; None without a spread or above ``cap``."""
    from scipy.stats import t as student

    if not (d_sd > 0 and abs(d_mean) > 0):
        return None
    q = 1.0 - SIGNIFICANCE / (2 * max(tests, 1))
    lo = 2
    if student.ppf(q, cap - 1) * d_sd / math.sqrt(cap) >= abs(d_mean):
        return None
    hi = cap
    while lo < hi:                            # the condition is monotone in n
        mid = (lo + hi) // 2
        if student.ppf(q, mid - 1) * d_sd / math.sqrt(mid) < abs(d_mean):
            hi = mid
        else:
            lo = mid + 1
    return lo


def beats(a: Mapping[str, Any], b: Mapping[str, Any], *, floor: float = 0.0, tests: int = 1) -> bool:
    """Whether row ``a`` is ahead of row ``b`` on ``J`` by one comparison (:func:`compare_rows` for
    the pair alone; ``tests`` pairs in its Holm family, of which this one is the smallest p-value:
    a Bonferroni factor). One shared seed: lower by more than ``floor``; none: never."""
    p = _pair(a, b, floor)
    if p["n"] == 0 or not p["a_lower"]:
        return False
    if p["p"] is None:
        return p["separated"]
    return min(1.0, tests * p["p"]) < SIGNIFICANCE and not p["p"] == 1.0


def _letters(order: list[int], separated: set[frozenset]) -> dict[int, str]:
    """Compact letter display (Piepho 2004, insert-absorb): rows that share a letter are not
    separated; every pair that is not separated shares one. Letters follow ``order``."""
    groups = [set(order)]
    for pair in separated:
        i, j = tuple(pair)
        new = []
        for g in groups:
            if i in g and j in g:
                new += [g - {i}, g - {j}]
            else:
                new.append(g)
        uniq = []
        for g in new:
            if g and g not in uniq:
                uniq.append(g)
        groups = [g for g in uniq if not any(g < h for h in uniq)]
    pos = {r: k for k, r in enumerate(order)}
    groups.sort(key=lambda g: sorted(pos[r] for r in g))
    names = "abcdefghijklmnopqrstuvwxyz"
    out = {r: "" for r in order}
    for k, g in enumerate(groups):
        for r in g:
            out[r] += names[k % len(names)]
    return {r: "".join(sorted(v)) for r, v in out.items()}


def rank_rows(rows: list[dict[str, Any]], *, floor: float | None = None) -> None:
    """Set ``rank``, ``ties_with``, ``comparisons``, ``letters`` and ``ahead_of`` on the rows of one case,
    hardware and requirement (the controllers; references get none).

    Rows that meet the requirement come first, in tiers by ``J``: sorted by the geometric mean of
    ``J`` over seeds, a row joins the tier of the row before it unless the tier's first row is
    ahead of it (:func:`compare_rows`). Then the rows that miss, by how far they miss: in bands by
    ``violation`` (a row whose violation is within the resolution of the band's smallest,
    ``violation_resolution``, misses as much), each band in tiers by ``J`` as above. Each tier
    shares one rank (1 plus the rows in the tiers before it), so ranks are
    transitive. ``ahead_of`` lists the rows each is ahead of on ``J`` (separated and lower, whether
    or not either meets the requirement); ``ties_with`` lists the other rows of the tier; ``ties``
    says for each why (the
    shared seeds, the Holm-adjusted p-value, the seeds that would separate them); ``letters``
    (rows that meet) is the compact letter display of the comparisons on ``J``, which states a
    row tied with two rows that are separated. ``floor`` [s]: the discretisation floor of the
    table's yardstick (default the largest ``discretisation_floor`` of the rows).
    """
    if floor is None:
        floors = [float(r.get("discretisation_floor", math.nan)) for r in rows]
        floors = [f for f in floors if math.isfinite(f)]
        floor = max(floors) if floors else 0.0
    pairs = compare_rows(rows, floor=floor)

    def pair(i: int, j: int) -> dict[str, Any]:
        p = pairs[(min(i, j), max(i, j))]
        return p if i < j else {**p, "a_lower": not p["a_lower"]}

    def ahead(i: int, j: int) -> bool:
        p = pair(i, j)
        return bool(p["separated"] and p["a_lower"])

    geo = [float(np.mean(_log(np.asarray(r["seed_costs"], float)))) for r in rows]
    meets = sorted((i for i, r in enumerate(rows) if r["meets_requirement"]), key=lambda i: geo[i])
    misses = sorted((i for i, r in enumerate(rows) if not r["meets_requirement"]),
                    key=lambda i: (float(rows[i].get("violation", math.inf)), geo[i]))

    def same_miss(i: int, j: int) -> bool:
        vi, vj = float(rows[i].get("violation", math.inf)), float(rows[j].get("violation", math.inf))
        res = max(float(rows[i].get("violation_resolution") or 0.0), float(rows[j].get("violation_resolution") or 0.0))
        return math.isfinite(vi) and math.isfinite(vj) and abs(vi - vj) <= res

    # The misses in bands of one miss (within the resolution of the band's smallest), each band by J.
    bands: list[list[int]] = []
    for i in misses:
        if bands and same_miss(bands[-1][0], i):
            bands[-1].append(i)
        else:
            bands.append([i])
    tiers: list[list[int]] = []
    for group in [meets, *(sorted(b, key=lambda i: geo[i]) for b in bands)]:
        start = len(tiers)
        for i in group:
            if len(tiers) > start and not ahead(tiers[-1][0], i):
                tiers[-1].append(i)
            else:
                tiers.append([i])
    offset = 0
    for tier in tiers:
        for i in tier:
            rows[i]["rank"] = offset + 1
            mates = [j for j in tier if j != i]
            rows[i]["ties_with"] = [str(rows[j]["controller"]) for j in mates]
            rows[i]["comparisons"] = [_comparison(rows[j], pair(i, j)) for j in range(len(rows)) if j != i]
        offset += len(tier)
    for i, r in enumerate(rows):
        r["ahead_of"] = [str(rows[j]["controller"]) for j in range(len(rows)) if j != i and ahead(i, j)]
    separated = {frozenset((i, j)) for i in meets for j in meets if i < j and pair(i, j)["separated"]}
    letters = _letters(meets, separated) if meets else {}
    for i, r in enumerate(rows):
        r["letters"] = letters.get(i, "")


def _comparison(other: Mapping[str, Any], p: Mapping[str, Any]) -> dict[str, Any]:
    """A row against ``other`` on ``J``: ``{"with", "seeds", "lower", "separated", "p_holm",
    "seeds_needed"}`` (``lower``: this row's ``J`` is the lower; ``seeds_needed``: for a pair the seeds
    do not separate, how many would at the spread seen, :func:`seeds_needed`)."""
    needed = None
    if p["n"] > 1 and p.get("p_holm") is not None and not p["separated"]:
        needed = seeds_needed(p["d_mean"], p["d_sd"], p.get("tests", 1))
    return {"with": str(other["controller"]), "seeds": p["n"], "lower": bool(p["a_lower"]),
            "separated": bool(p["separated"]), "p_holm": p.get("p_holm"), "seeds_needed": needed}


def verdict_tolerance(rows: list[dict[str, Any]]) -> None:
    """Set ``verdict_tol_theta`` [rad], ``verdict_flip_to`` and ``verdict_flip_ahead`` on the ranked
    rows of one table: the smallest tolerance on ``|theta(tf) - theta_ref|`` from which another row
    would lead, that row (NaN and ``""`` if none would), and whether it would be ahead of every
    winner or only tie with them (the seeds not separating them).

    From the rows' own terminal errors (``needs_tol_theta``, at the requirement's resolution): a
    row that misses only its terminal pitch and has a lower ``J`` than every winner would lead
    once the tolerance admits it (``ahead_of``, from :func:`rank_rows`'s comparisons, says whether
    by a margin the seeds and the discretisation resolve); the first such tolerance is where the
    verdict changes. Without a winner (no row meets), the tolerance from which the first row would
    meet, and that row.
    """
    ranked = [r for r in rows if r.get("rank") is not None]
    winners = [r for r in ranked if r["rank"] == 1 and r["meets_requirement"]]
    others_met = [r for r in ranked if not r["meets_requirement"]
                  and all(not r.get(f"miss_{k}") for k in MISS_FIELDS if k != "terminal_theta")
                  and math.isfinite(float(r.get("needs_tol_theta", math.nan)))]
    # A row with a lower J than every winner takes the lead (or ties for it, where the seeds do not
    # separate them: verdict_flip_ahead false) once the tolerance admits it.
    candidates = [r for r in others_met if all(float(r["cost"]) < float(w["cost"]) for w in winners)]
    tol, to, ahead = math.nan, "", False
    if candidates:
        best = min(candidates, key=lambda r: (float(r["needs_tol_theta"]), float(r["cost"])))
        tol, to = float(best["needs_tol_theta"]), str(best["controller"])
        ahead = all(str(w["controller"]) in best.get("ahead_of", ()) for w in winners)
    for r in ranked:
        r["verdict_tol_theta"], r["verdict_flip_to"], r["verdict_flip_ahead"] = tol, to, ahead
