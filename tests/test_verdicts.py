"""Verdicts that survive their resolution (issue #27): misses judged at the rig's resolution, resolved
yardsticks, one consistent row over seeds, significance that means 95 %, and the tolerance at which a
verdict changes."""

import math

import numpy as np
import pytest

import gustctl as g
from gustctl.hardware import Hardware
from gustctl.requirement import RESOLUTION_FRACTION, Requirement
from gustctl.study.plan import RESOLVE_TOL, requirement_task
from gustctl.study.scoring import (AVERAGED, METRICS, aggregate, beats, compare_rows, rank_rows, score, seeds_needed,
                                   verdict_tolerance)
from gustctl.trajectory import Trajectory


# ---- the requirement at the rig's resolution ------------------------------------------------------
def _ending(theta_error: float, theta_dot: float = 0.0) -> Trajectory:
    """A trajectory that holds theta_ref and ends ``theta_error`` [rad] off, at ``theta_dot`` [rad/s]."""
    t = np.linspace(0.0, 1.0, 5)
    theta = np.full(5, 0.1)
    theta[-1] += theta_error
    rate = np.zeros(5)
    rate[-1] = theta_dot
    return Trajectory(t=t, t_star=2 * t, u=np.zeros(5), theta=theta, theta_dot=rate, q=np.full(5, 0.9), cl=np.full(5, 0.39),
                      alpha_eff=np.zeros(5), cl_ref=0.39, cost=1.0, terminal_error=np.array([theta_error, theta_dot]),
                      meta={"params": {"theta_ref": 0.1}})


def test_a_miss_smaller_than_the_rigs_resolution_is_no_miss():
    req = Requirement()                                            # 1 mrad, 10 mrad/s
    noisy = req.at_resolution(Hardware(noise_theta=5e-4, noise_theta_dot=5e-3))
    assert noisy.resolution == (5e-4, 5e-3) and req.at_resolution(Hardware()).resolution is None
    # noise-free: 1 % of each limit; 0.79 urad beyond the box is no miss, 11 urad is
    assert req.check(_ending(1e-3 + 0.79e-6)).meets
    miss = req.check(_ending(1e-3 + 11e-6))
    assert not miss.meets and miss.misses["terminal_theta"] == pytest.approx(1e-6)
    assert miss.violation == pytest.approx(1e-3) and "+ 1e-05 (resolution)" in miss.worst
    # at an encoder's 0.5 mrad noise, 1.4 mrad meets and 1.6 mrad misses by 0.1 mrad
    assert noisy.check(_ending(1.4e-3)).meets
    far = noisy.check(_ending(-1.6e-3))
    assert not far.meets and far.misses["terminal_theta"] == pytest.approx(1e-4)
    # the yardstick solves the widened box: every run judged to meet it is feasible for it
    assert noisy.terminal().hi == pytest.approx((1.5e-3, 1.5e-2))
    assert req.terminal().hi == pytest.approx((1e-3 * (1 + RESOLUTION_FRACTION), 1e-2 * (1 + RESOLUTION_FRACTION)))
    env = Requirement(theta_dot_max=0.5).envelope()
    assert env.theta_dot_max == pytest.approx(0.5 * (1 + RESOLUTION_FRACTION))
    # the tolerance a run would need, at each resolution
    assert noisy.limit_to_meet("terminal_theta", 2.0e-3) == pytest.approx(1.5e-3)
    assert req.limit_to_meet("terminal_theta", 1.07e-3) * (1 + RESOLUTION_FRACTION) == pytest.approx(1.07e-3)


def test_a_stated_resolution_is_kept_checked_and_stored():
    r = Requirement.from_mapping({"resolution": [1e-4, "default"]})
    assert r.resolution == (1e-4, None)
    kept = r.at_resolution(Hardware(noise_theta=5e-4, noise_theta_dot=5e-3))
    assert kept.resolution == (1e-4, 5e-3)                          # stated wins; the unstated one from the noise
    assert Requirement.from_mapping(kept.to_dict()) == kept and kept.key != r.key
    assert "resolution 0.0001 rad, 0.005 rad/s" in kept.text()
    for bad, words in (([1e-4], "resolution must be"), ([-1.0, 0.0], "R_THETA"), ("fine", "resolution must be")):
        with pytest.raises(ValueError, match=words):
            Requirement.from_mapping({"resolution": bad})


# ---- ranking ------------------------------------------------------------------------------------
def _row(label, costs, meets=True, violation=0.0, resolution=0.0, seeds=None, **extra):
    return {"controller": label, "meets_requirement": meets, "seed_costs": list(costs), "violation": violation,
            "violation_resolution": resolution, "cost": float(np.mean(costs)),
            "seeds": list(range(len(costs))) if seeds is None else seeds, **extra}


def test_misses_rank_by_how_far_they_miss_then_by_j():
    rows = [_row("big miss, low J", [1.0], meets=False, violation=1.3, resolution=0.01),
            _row("tiny miss", [5.0], meets=False, violation=3e-4, resolution=0.01),
            _row("tiny miss, lower J", [4.0], meets=False, violation=2e-4, resolution=0.01),
            _row("meets", [9.0])]
    rank_rows(rows)
    assert [r["rank"] for r in rows] == [4, 3, 2, 1]


def test_our_paired_t_test_is_scipys():
    from scipy.stats import ttest_rel

    rng = np.random.default_rng(3)
    a, b = np.exp(rng.normal(0, 0.1, 8)), np.exp(rng.normal(0.05, 0.1, 8))
    pairs = compare_rows([_row("A", a), _row("B", b)])
    assert pairs[(0, 1)]["p"] == pytest.approx(ttest_rel(np.log(a), np.log(b)).pvalue, rel=1e-12)


def test_three_seeds_do_not_separate_what_a_valid_test_does_not():
    # Better on every one of three seeds, but by a ratio that wanders: a sign test's p is 0.25 and the
    # paired t-test on log J (p = 0.11) does not reject either: a tie, whatever "every seed" says.
    a = _row("A", [1.00, 1.30, 0.90])
    b = _row("B", [1.02, 1.60, 0.92])
    rank_rows([a, b])
    assert a["rank"] == b["rank"] == 1 and a["ties_with"] == ["B"]
    comp = a["comparisons"][0]
    assert comp["seeds"] == 3 and comp["p_holm"] > 0.05 and comp["seeds_needed"] > 3
    # The same mean and spread of the log-ratio over as many seeds as the estimate says separates them.
    n = comp["seeds_needed"]
    d = np.log(b["seed_costs"]) - np.log(a["seed_costs"])
    z = np.random.default_rng(0).normal(size=n)
    z = (z - z.mean()) / z.std(ddof=1)
    base = np.exp(np.random.default_rng(1).normal(0.0, 0.3, n))
    an, bn = _row("A", base), _row("B", base * np.exp(d.mean() + d.std(ddof=1) * z))
    rank_rows([an, bn])
    assert (an["rank"], bn["rank"]) == (1, 2) and bn["comparisons"][0]["separated"]
    assert seeds_needed(d.mean(), d.std(ddof=1), 1) == n


def test_holm_corrects_over_the_tables_pairs():
    # A and B differ with p = 0.018 alone; with two more rows that separate from nothing, it is the
    # smallest of six p-values, multiplied by 6 by Holm's correction: no longer separated.
    rng = np.random.default_rng(1)
    noise = np.exp(rng.normal(0, 0.05, 5))
    a, b = _row("A", noise), _row("B", noise * np.exp([0.05, 0.01, 0.06, 0.02, 0.04]))
    alone = compare_rows([a, b])[(0, 1)]
    assert 0.0 < alone["p"] < 0.05 and alone["separated"]
    spread = [_row(k, noise * np.exp(rng.normal(0.03, 0.5, 5))) for k in "CD"]
    table = compare_rows([a, b, *spread])
    assert min(p["p"] for p in table.values()) == alone["p"]
    assert table[(0, 1)]["p_holm"] == pytest.approx(6 * alone["p"]) and not table[(0, 1)]["separated"]


def test_ranks_are_tiers_and_letters_state_a_row_tied_with_two_separated_rows():
    # A is ahead of C; B sits between and is separated from neither (the LQR 1, MPC 1, P 2)
    rng = np.random.default_rng(2)
    base = np.exp(rng.normal(0, 0.2, 6))
    a = _row("A", base)
    b = _row("B", base * np.exp([0.30, -0.25, 0.35, -0.2, 0.3, -0.1]))
    c = _row("C", base * np.exp([0.31, 0.30, 0.29, 0.32, 0.30, 0.31]))
    rows = [a, b, c]
    rank_rows(rows)
    assert (a["rank"], b["rank"], c["rank"]) == (1, 1, 3)
    assert "C" in a["ahead_of"] and not b["ahead_of"] and (a["letters"], b["letters"], c["letters"]) == ("a", "ab", "b")
    # ranks are transitive: rows of one rank form a tier, and a lower rank is never ahead of a higher one
    for r in rows:
        for o in rows:
            if o["rank"] > r["rank"]:
                assert r["controller"] not in o["ahead_of"]


def test_deterministic_rows_tie_within_the_discretisation_floor():
    a, b = _row("A", [1.0e-13]), _row("B", [1.2e-13])
    rank_rows([a, b], floor=4e-13)
    assert a["rank"] == b["rank"] == 1
    rank_rows([a, b], floor=1e-15)
    assert (a["rank"], b["rank"]) == (1, 2)
    assert beats(a, b) and not beats(b, a) and not beats(a, b, floor=4e-13)


def test_seeds_needed_is_the_smallest_count_that_separates():
    from scipy.stats import t as student

    n = seeds_needed(0.1, 0.2, 3)
    assert n is not None and n > 3
    q = 1 - 0.05 / 6
    assert student.ppf(q, n - 1) * 0.2 / math.sqrt(n) < 0.1 <= student.ppf(q, n - 2) * 0.2 / math.sqrt(n - 1)
    assert seeds_needed(0.0, 0.2, 1) is None and seeds_needed(0.1, 0.0, 1) is None


def test_the_tolerance_at_which_the_winner_changes():
    miss = {"miss_terminal_theta": 7e-5, "miss_terminal_theta_dot": 0.0, "miss_theta_max": 0.0, "miss_theta_dot_max": 0.0}
    met = {k: 0.0 for k in miss}
    rows = [_row("TVLQR", [5.4e-5], **met, needs_tol_theta=2e-8),
            _row("LQR", [1.1e-6], meets=False, violation=1.39, resolution=0.01, **miss, needs_tol_theta=2.38e-3),
            _row("P", [2.2e-5], meets=False, violation=1.35, resolution=0.01, **miss, needs_tol_theta=2.34e-3),
            _row("worse", [9e-5], meets=False, violation=0.2, resolution=0.01, **miss, needs_tol_theta=1.2e-3)]
    rank_rows(rows)
    verdict_tolerance(rows)
    # P is the first law with lower J than TVLQR that a looser box admits; 'worse' has higher J
    assert rows[0]["verdict_tol_theta"] == pytest.approx(2.34e-3) and rows[0]["verdict_flip_to"] == "P"
    assert all(r["verdict_tol_theta"] == rows[0]["verdict_tol_theta"] for r in rows)
    # a law that also misses another part does not flip the verdict by the theta tolerance alone
    rows[2]["miss_terminal_theta_dot"] = 1e-3
    verdict_tolerance(rows)
    assert rows[0]["verdict_flip_to"] == "LQR"


# ---- one consistent row --------------------------------------------------------------------------
def _seed(cost, bound, j0=1.0, j_opt=0.5, end=None, meets=True):
    s = {k: math.nan for k in METRICS}
    s.update(cost=cost, requirement_bound=bound, baseline_cost=j0, paper_optimum_cost=j_opt,
             end_state_bound=end if end is not None else 0.5 * cost, violation=0.0, requirement_bound_error=1e-6,
             discretisation_floor=1e-12, meets_requirement=meets, requirement_miss="", resolved=True)
    for k in ("miss_terminal_theta", "miss_terminal_theta_dot", "miss_theta_max", "miss_theta_dot_max"):
        s[k] = 0.0
    return s


def test_a_seeded_row_is_one_consistent_set_of_numbers():
    from scipy.stats import t as student

    costs, bounds, j0 = [1.0, 3.0, 2.0], [0.5, 0.6, 0.4], [10.0, 14.0, 12.0]
    row = aggregate([_seed(c, b, j) for c, b, j in zip(costs, bounds, j0)])
    assert row["cost"] == pytest.approx(2.0) and row["requirement_bound"] == pytest.approx(0.5)
    assert row["gap"] == pytest.approx(row["cost"] / row["requirement_bound"])                   # 4, not the mean of 2, 5, 5
    assert row["suppression_db"] == pytest.approx(10 * math.log10(row["baseline_cost"] / row["cost"]))
    assert row["cost_ratio_paper"] == pytest.approx(row["cost"] / row["paper_optimum_cost"])
    assert row["efficiency"] == pytest.approx((12.0 - 2.0) / (12.0 - 0.5))
    half = student.ppf(0.975, 2) * np.std(costs, ddof=1) / math.sqrt(3)
    assert (row["cost_ci_lo"], row["cost_ci_hi"]) == pytest.approx((2.0 - half, 2.0 + half))
    assert row["gap_ci_lo"] < row["gap"] < row["gap_ci_hi"] and row["seed_costs"] == costs
    # with one bound for every seed the gap's interval is J's over the bound
    same = aggregate([_seed(c, 0.5) for c in costs])
    assert (same["gap_ci_lo"], same["gap_ci_hi"]) == pytest.approx((same["cost_ci_lo"] / 0.5, same["cost_ci_hi"] / 0.5))
    assert all(k + "_std" in row for k in AVERAGED) and math.isnan(row["gap_std"])
    one = aggregate([_seed(1.0, 0.5)])
    assert math.isnan(one["cost_ci_lo"]) and one["gap"] == 2.0


# ---- every yardstick resolved --------------------------------------------------------------------
@pytest.fixture(scope="module")
def mid_chord():
    """The requirement optimum at mid-chord (GR 0.5, x_C = 0.5c, 1 kHz, 1000 steps), resolved."""
    from gustctl.study.compute import execute_task
    from gustctl.study.spec import StudyCase

    hw = Hardware(sample_rate=1000.0)
    case = StudyCase(group="g", gust_ratio=0.5, gust_width=3.0, pitch_axis=0.5, gust="sine-squared", seed=0,
                     controllers=("x",), hardware=hw, requirement=Requirement().at_resolution(hw))
    plant = {"preset": "xu2022", "overrides": {}, "steps": 1000, "gust_ratio": 0.5, "gust_width_chords": 3.0,
             "pitch_axis_chords": 0.5, "gust": "sine-squared", "truth": {}}
    task = requirement_task(plant, case, {"method": "newton", "tol": 5e-8})
    res = execute_task(task.kind, task.payload)
    assert res["ok"], res.get("error")
    return res["trajectory"]


def test_a_yardstick_below_the_discretisation_floor_is_refined_until_resolved(mid_chord):
    info = mid_chord.meta["yardstick"]
    costs = np.array(info["costs"])
    assert info["resolved"] and info["error"] <= RESOLVE_TOL and len(costs) >= 3
    # the study grid's value is several times the converged one: the bound reported is the refined one
    assert costs[0] > 5 * info["bound"] and info["bound"] == costs[-1] and info["floor"] == pytest.approx(costs[0] - costs[-1])
    assert info["steps"] == [info["steps"][0] * 2 ** k for k in range(len(costs))]
    # RK4 converges at order 4 once resolved: the last changes fall by about 16 per halving, and the
    # error estimate (the last change) is at least the error against the Richardson extrapolation
    d = np.abs(np.diff(costs))
    assert 8 < d[-2] / d[-1] < 32
    richardson = costs[-1] + (costs[-1] - costs[-2]) / 15
    assert abs(info["bound"] - richardson) / richardson <= info["error"]


def test_a_resolved_study_grid_is_its_own_bound():
    from gustctl.study.compute import execute_task
    from gustctl.study.spec import StudyCase

    hw = Hardware(sample_rate=500.0)
    case = StudyCase(group="g", gust_ratio=1.25, gust_width=3.0, pitch_axis=0.25, gust="sine-squared", seed=0,
                     controllers=("x",), hardware=hw, requirement=Requirement().at_resolution(hw))
    plant = {"preset": "xu2022", "overrides": {}, "steps": 300, "gust_ratio": 1.25, "gust_width_chords": 3.0,
             "pitch_axis_chords": 0.25, "gust": "sine-squared", "truth": {}}
    res = execute_task(*(lambda t: (t.kind, t.payload))(requirement_task(plant, case, {"method": "newton", "tol": 5e-8})))
    info = res["trajectory"].meta["yardstick"]
    assert info["resolved"] and len(info["costs"]) == 2 and info["bound"] == res["trajectory"].cost
    assert info["error"] < 1e-4


def test_a_row_near_the_floor_is_not_resolved(mid_chord):
    base = g.simulate(g.case_plant(0.5, 3.0, 0.5), grid=g.time_grid(g.case_plant(0.5, 3.0, 0.5), 1000))
    req = Requirement()
    s = score(mid_chord, mid_chord, base, req, yardstick=mid_chord)
    floor = mid_chord.meta["yardstick"]["floor"]
    assert s["resolved"] is False and s["discretisation_floor"] == floor          # J within 100x the floor
    assert s["requirement_bound"] == mid_chord.meta["yardstick"]["bound"] and s["gap"] > 5


# ---- laws that plan a box plan inside it -----------------------------------------------------------
@pytest.mark.slow
def test_mpc_lands_inside_the_box_it_was_given_through_a_model_mismatch():
    """``robustness``' tau1 = 1.2 x case: planning to the box itself, MPC lands a fraction of a
    micro-radian outside it; the default inner box (1 % backoff) lands inside."""
    plant = g.case_plant(1.25, 3.0, 0.25)
    grid = g.time_grid(plant, 400)
    truth = g.case_plant(1.25, 3.0, 0.25, overrides={"tau1": 0.4584})
    hw = Hardware(sample_rate=200.0, u_max=3.0)
    ends = {}
    for backoff in (0.0, 0.01):
        spec = f"mpc:preview=1.5,terminal_tol=1e-3,terminal_rate_tol=1e-2,terminal_backoff={backoff}"
        traj = g.simulate_closed_loop(plant, spec, grid, sensors=hw.sensors(0), actuator=hw.actuator, truth=truth)
        ends[backoff] = np.abs(traj.terminal_error)
    assert ends[0.0][0] > 0.999e-3                       # at the box: any mismatch puts it outside or on it
    assert ends[0.01][0] <= 1e-3 and ends[0.01][1] <= 1e-2
    assert ends[0.01][0] == pytest.approx(0.99e-3, rel=2e-3)
