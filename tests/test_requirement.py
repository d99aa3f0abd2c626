"""The requirement, its yardstick (the requirement optimum) and the ranking (issue #15)."""

import math
import textwrap

import numpy as np
import pytest

import gustctl as g
from gustctl.requirement import DEFAULT_TERMINAL_TOL, Requirement
from gustctl.study import StudyError, parse_study, run_study, store
from gustctl.study.scoring import GAP_TOL, beats, rank_rows

import tomllib

STUDY = """
name = "requirement"
steps = 150
sample_rate = 50.0

[requirement]
terminal_tol = [1e-3, 1e-2]

[[controllers]]
name = "lqr"
label = "LQR"

[[controllers]]
name = "tvlqr"
label = "TVLQR"

[[controllers]]
name = "proportional"
label = "P"
gain = 500.0

[[controllers]]
name = "proportional"                 # the same law under another label: a tie on every seed
label = "P again"
gain = 500.0

[[cases]]
label = "tight"                       # LQR ends a few mrad off theta_ref: it misses, TVLQR wins
gust_ratios = [1.0]
gust_widths = [3.0]

[[cases]]
label = "loose"                       # lift alone: LQR's lower J wins
gust_ratios = [1.0]
gust_widths = [3.0]
requirement = { terminal_tol = "free" }

[[cases]]
label = "envelope"                    # a pitch-rate envelope below the free optimum's peak binds
gust_ratios = [1.0]
gust_widths = [3.0]
requirement = { theta_dot_max = 0.5 }

[[cases]]
label = "noisy"
gust_ratios = [1.0]
gust_widths = [3.0]
requirement = { terminal_tol = "free" }
noise_cl = 0.01
noise_theta = 0.0005
noise_theta_dot = 0.005
seeds = [0, 1, 2]
"""


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    study = parse_study(tomllib.loads(textwrap.dedent(STUDY)), source="mem")
    out = tmp_path_factory.mktemp("req") / "out"
    res = run_study(study, out, jobs=2)
    assert res.ok, res.failures
    return study, res, out


def _group(res, label):
    return {r["controller"]: r for r in res.rows if r["group"] == label}


def test_requirement_values_are_checked_and_merged():
    r = Requirement.from_mapping({"theta_dot_max": 0.8})
    assert r.terminal_tol == DEFAULT_TERMINAL_TOL and r.theta_dot_max == 0.8 and r.theta_max is None
    free = Requirement.from_mapping({"terminal_tol": "free", "theta_max": 0.3}, r)
    assert free.terminal_tol is None and free.theta_max == 0.3 and free.theta_dot_max == 0.8
    assert Requirement.from_mapping({"theta_dot_max": "none"}, free).theta_dot_max is None
    assert Requirement.from_mapping(r.to_dict()) == r                     # the stored form reads back
    for table, words in [({"theta_max": -1.0}, "theta_max must be > 0 rad"),
                         ({"terminal_tol": [1e-3]}, "terminal_tol must be"),
                         ({"terminal_tol": 1e-3}, "terminal_tol must be"),
                         ({"terminal_tol": [1e-3, -1.0]}, "EPS_OMEGA"),
                         ({"theta": 0.1}, "theta: unknown key")]:
        with pytest.raises(ValueError, match=words):
            Requirement.from_mapping(table)
    raw = tomllib.loads(textwrap.dedent(STUDY))
    raw["cases"][0]["requirement"] = {"theta_dot_max": 0}
    with pytest.raises(StudyError, match=r"cases\[0\]\.requirement: theta_dot_max must be > 0 rad/s"):
        parse_study(raw, source="mem")


def test_one_yardstick_per_case_and_hardware_and_every_row_that_meets_it_is_above(done):
    study, res, out = done
    for group in ("tight", "loose", "envelope", "noisy"):
        rows = _group(res, group)
        ctrl = [r for lab, r in rows.items() if lab not in ("none", "optimal")]
        assert len({r["requirement_bound"] for r in ctrl}) == 1, group
        assert rows["optimal"]["cost"] == ctrl[0]["requirement_bound"] and rows["optimal"]["gap"] == 1.0
        for r in ctrl:
            if r["meets_requirement"]:
                assert r["gap"] >= 1 - GAP_TOL, (group, r["controller"], r["gap"])
        # Ranks follow J among the rows that meet the requirement, and those rank before the rest.
        meeting = sorted((r for r in ctrl if r["meets_requirement"]), key=lambda r: r["cost"])
        missing = [r for r in ctrl if not r["meets_requirement"]]
        assert [r["rank"] for r in meeting] == sorted(r["rank"] for r in meeting)
        assert all(m["rank"] > len(meeting) for m in missing)
    # The looser the requirement, the lower its optimum.
    assert _group(res, "loose")["optimal"]["cost"] < _group(res, "tight")["optimal"]["cost"] < \
        _group(res, "envelope")["optimal"]["cost"]


def test_a_loose_requirement_lets_lqr_win_and_a_tight_one_does_not(done):
    study, res, out = done
    loose, tight = _group(res, "loose"), _group(res, "tight")
    assert loose["LQR"]["rank"] == 1 and loose["LQR"]["cost"] < loose["TVLQR"]["cost"]
    assert not tight["LQR"]["meets_requirement"] and tight["TVLQR"]["meets_requirement"]
    assert tight["TVLQR"]["rank"] < tight["LQR"]["rank"]
    # judged at the noise-free rig's resolution, 1 % of the limit: the miss is beyond 1.01 mrad
    assert tight["LQR"]["miss_terminal_theta"] == pytest.approx(abs(tight["LQR"]["terminal_theta_error"]) - 1.01e-3)
    assert "|θ(tf) − θref|" in tight["LQR"]["requirement_miss"]


def test_meets_requirement_agrees_with_the_terminal_errors_and_peaks(done):
    study, res, out = done
    for r in res.rows:
        req = Requirement.from_mapping(r["requirement_settings"])
        te = (abs(r["terminal_theta_error"]), abs(r["terminal_theta_dot_error"]))
        ok = True
        judged = req.judged_limits()                     # each limit plus the resolution of its quantity
        if req.terminal_tol is not None and r["n_seeds"] == 1:
            ok &= te[0] <= judged["terminal_theta"] * (1 + 1e-9) and te[1] <= judged["terminal_theta_dot"] * (1 + 1e-9)
        if req.theta_dot_max is not None:
            ok &= r["peak_theta_dot"] <= judged["theta_dot_max"] * (1 + 1e-9) or r["n_seeds"] > 1
        if r["n_seeds"] == 1:
            assert ok == r["meets_requirement"], r["controller"]
        assert (r["requirement_miss"] == "") == r["meets_requirement"]


def test_an_envelope_that_binds_is_met_by_the_yardstick_and_missed_by_the_runs_beyond_it(done):
    study, res, out = done
    rows = _group(res, "envelope")
    opt = rows["optimal"]
    limit = 0.5 * 1.01                               # judged at 1 % of the limit on a noise-free rig
    assert opt["peak_theta_dot"] <= limit * (1 + 1e-9) and opt["meets_requirement"]
    traj = store.read_trajectory(out, opt["trajectories"][0])
    assert np.max(np.abs(traj.theta_dot_samples)) <= limit * (1 + 1e-9)
    assert np.max(np.abs(traj.theta_dot_samples)) >= limit * (1 - 1e-6)         # it binds
    for r in rows.values():
        if r["controller"] not in ("none", "optimal") and r["peak_theta_dot"] > limit * (1 + 1e-9):
            assert not r["meets_requirement"] and r["miss_theta_dot_max"] == pytest.approx(r["peak_theta_dot"] - limit)


def test_the_yardstick_agrees_with_an_independent_optimum_of_the_same_problem(done):
    """SLSQP (its own QP and line search) on the same discrete problem, envelope rows as constraints."""
    from scipy.optimize import minimize

    from gustctl.optimal import DiscreteProblem, Envelope
    from gustctl.optimal.iterate import evaluate
    from gustctl.optimal.problem import sampled_grid

    study, res, out = done
    opt = _group(res, "envelope")["optimal"]
    plant = g.case_plant(1.0, 3.0, 0.25)
    grid, sample = sampled_grid(plant, g.time_grid(plant, study.steps), study.sample_rate)
    req = Requirement(theta_dot_max=0.5)
    P = DiscreteProblem(plant, grid, u_interpolation="previous", sample=sample, terminal=req.terminal(),
                        constraints=[Envelope(theta_dot_max=0.5 * 1.01)])     # widened by its resolution
    R, rows = P.rows, np.arange(P.rows.size)
    scale = 1.0 / opt["cost"]
    fun = lambda p: (lambda x: (x.cost * scale, x.grad * scale))(evaluate(P, p))  # noqa: E731
    vals = lambda p: P.row_values(p, P.rollout(p))  # noqa: E731
    jac = lambda p: P.row_gradients(P.derivatives(P.rollout(p)), rows)  # noqa: E731
    up, lo = np.isfinite(R.hi), np.isfinite(R.lo)
    sol = minimize(fun, np.zeros(P.n_controls), jac=True, method="SLSQP", options={"maxiter": 500, "ftol": 1e-12},
                   constraints=[{"type": "ineq", "fun": lambda p: R.hi[up] - vals(p)[up], "jac": lambda p: -jac(p)[up]},
                                {"type": "ineq", "fun": lambda p: vals(p)[lo] - R.lo[lo], "jac": lambda p: jac(p)[lo]}])
    assert np.max(P.violation(vals(sol.x))) < 1e-8
    assert sol.fun / scale == pytest.approx(opt["cost"], rel=5e-3)            # the 0.5 %
    assert sol.fun / scale >= opt["cost"] * (1 - 1e-6)                         # and Newton's is the optimum


def test_the_seeds_declare_a_tie_where_they_do_not_separate_two_controllers(done):
    study, res, out = done
    noisy = _group(res, "noisy")
    assert noisy["P"]["n_seeds"] == 3 and noisy["P"]["seed_costs"] == noisy["P again"]["seed_costs"]
    assert noisy["P"]["rank"] == noisy["P again"]["rank"]
    assert "P again" in noisy["P"]["ties_with"] and "P" in noisy["P again"]["ties_with"]
    # Rank by hand: a paired near-tie (better on two seeds of three, not significant) ties ...
    rows = [{"controller": "A", "meets_requirement": True, "seed_costs": [6.60, 6.95, 6.87]},
            {"controller": "B", "meets_requirement": True, "seed_costs": [6.62, 6.90, 6.93]},
            {"controller": "C", "meets_requirement": True, "seed_costs": [9.0, 9.5, 9.2]},
            {"controller": "D", "meets_requirement": False, "seed_costs": [1.0, 1.0, 1.0]}]
    rank_rows(rows)
    assert [r["rank"] for r in rows] == [1, 1, 3, 4] and rows[0]["ties_with"] == ["B"]
    # ... while one that is better on every seed is ahead, and a paired test can separate the rest.
    assert beats(rows[0], rows[2]) and not beats(rows[2], rows[0])
    a = {"seed_costs": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]}
    b = {"seed_costs": [1.1, 2.2, 2.95, 4.3, 5.2, 6.4]}           # worse on 5 of 6, consistently
    assert beats(a, b) and not beats(b, a)
    assert not math.isnan(rows[2]["rank"])


def test_rows_with_a_failed_seed_are_ranked_on_the_seeds_they_share():
    from gustctl.study.scoring import beats

    a = {"seeds": [0, 1, 2], "seed_costs": [1.0, 2.0, 3.0]}
    b = {"seeds": [0, 2], "seed_costs": [1.5, 3.5]}           # seed 1 failed for b
    assert not beats(a, b) and not beats(b, a)                 # two seeds, log-ratios 0.41 and 0.15: p = 0.27
    b = {"seeds": [0, 2], "seed_costs": [2.0, 6.0]}           # the same log-ratio on both shared seeds
    assert beats(a, b) and not beats(b, a)
    assert not beats({"seeds": [3], "seed_costs": [0.1]}, b)    # nothing in common: no row ahead


def test_every_ratio_of_a_row_is_recomputed_from_its_own_columns(done):
    """results.csv as written: each ratio from the row's own means (issue #27: one consistent row),
    J the mean of the row's seed costs, and a 95 % interval around it over seeds."""
    import csv

    study, res, out = done
    with (out / "results.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["status"] == "ok"]
    by_key = {(r["group"], r["case"], r["controller"]): r for r in res.rows}
    f = lambda r, k: float(r[k]) if r[k] not in ("", "nan") else math.nan  # noqa: E731
    checked = 0
    for r in rows:
        j, jreq, j0, jstar = f(r, "cost"), f(r, "requirement_bound"), f(r, "baseline_cost"), f(r, "paper_optimum_cost")
        assert j == pytest.approx(np.mean(by_key[(r["group"], r["case"], r["controller"])]["seed_costs"]), rel=1e-12)
        assert f(r, "suppression_db") == pytest.approx(10 * math.log10(j0 / j), rel=1e-12)
        assert f(r, "cost_ratio_paper") == pytest.approx(j / jstar, rel=1e-12)
        assert f(r, "efficiency") == pytest.approx((j0 - j) / (j0 - jstar), rel=1e-9)
        if math.isfinite(jreq):
            assert f(r, "gap") == pytest.approx(j / jreq, rel=1e-12)
            checked += 1
        if math.isfinite(f(r, "end_state_bound")):
            assert f(r, "end_state_gap") == pytest.approx(j / f(r, "end_state_bound"), rel=1e-12)
        if int(r["n_seeds"]) > 1:
            assert f(r, "cost_ci_lo") < j < f(r, "cost_ci_hi") and f(r, "gap_ci_lo") < f(r, "gap") < f(r, "gap_ci_hi")
        else:
            assert math.isnan(f(r, "cost_ci_lo"))
    assert checked >= 10 and any(int(r["n_seeds"]) == 3 for r in rows)
