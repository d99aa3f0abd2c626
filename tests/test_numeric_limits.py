"""Counts taken from floats, envelopes the optimum must not give up on, settings a law can run, and
one check of a law's commands (issue 32, "Reliability, fourth layer", items 3, 4, 5 and 7)."""

import json
import warnings

import numpy as np
import pytest

import gustctl as g
from gustctl.cli import main
from gustctl.controllers import registry
from gustctl.controllers.base import ControllerError
from gustctl.controllers.proportional import ProportionalController
from gustctl.optimal import Infeasible, Terminal, solve_optimal
from gustctl.optimal.robust import FALLBACK_CONTINUED
from gustctl.simulation import MAX_STEPS, lag_substeps
from gustctl.study import StudyError, parse_study, run_study
from gustctl.validation import MAX_INT, ceil_count, ceil_counts, check_integer

SMALL = {"name": "limits", "steps": 100, "sample_rate": 100.0,
         "controllers": [{"name": "proportional", "label": "P", "gain": 10.0}],
         "cases": [{"gust_ratios": [0.5]}]}


def study(**changes):
    return parse_study({**SMALL, **changes}, source="mem.toml")


@pytest.fixture(scope="module")
def case():
    plant = g.case_plant(1.25, 3.0, 0.25)
    return plant, g.time_grid(plant, 200)


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


# ---- 3. every count from a float is checked before it is cast ---------------------------------
@pytest.mark.parametrize("tau", [1e-30, 1e-20, 1e-7, 1e-300])
def test_a_lag_of_any_length_is_refused_by_its_count_never_cast(case, tau):
    plant, grid = case
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # no "invalid value encountered in cast"
        with pytest.raises(ValueError, match=rf"actuator_tau = {tau:g} s needs .*more than the cap of "
                                             rf"{MAX_STEPS}; use actuator_tau >= 1.56e-05 s on these 200 steps"):
            lag_substeps(grid.dt, tau)
        for run in (lambda: g.simulate_closed_loop(plant, "proportional:gain=100", grid,
                                                   sensors=g.Sensors(sample_rate=200.0),
                                                   actuator=g.Actuator(actuator_tau=tau)),
                    lambda: g.simulate(plant, grid=grid, actuator_tau=tau),
                    lambda: solve_optimal(plant, grid, sample_rate=200.0, actuator_tau=tau)):
            with pytest.raises(ValueError, match=rf"actuator_tau = {tau:g} s needs"):
                run()


def test_the_command_line_and_a_study_name_the_lag(capsys):
    argv = ["simulate", "--steps", "200", "--sample-rate", "200", "--controller", "proportional:gain=100"]
    for tau in ("1e-30", "1e-20"):
        assert main([*argv, "--actuator-tau", tau]) == 2
        err = _one_line(capsys)
        assert err.startswith(f"gustctl simulate: error: --actuator-tau: actuator_tau = {tau} s needs") and \
            "cap of 1000000" in err, err
    with pytest.raises(StudyError, match=r"cases\[0\]\.actuator_tau: actuator_tau = 1e-30 s needs .*cap of 1000000"):
        study(cases=[{"gust_ratios": [0.5], "actuator_tau": 1e-30}])


def test_sample_counts_are_compared_before_they_become_lengths(case):
    from gustctl.optimal.problem import sampled_grid
    from gustctl.sensors import sample_instants
    from gustctl.validation import check_sample_count

    plant, grid = case
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"gives 3\.91\d*e\+30 samples .*cap of 1000000; use a sample rate <="):
            sample_instants(0.0, 3.91, 1e-30)
        with pytest.raises(ValueError, match=r"sample_rate 1e\+30 Hz gives .* at most 200000 \(use sample_rate <="):
            sampled_grid(plant, grid, 1e30)
        with pytest.raises(ValueError, match=r"sample_rate = 1e\+300 Hz gives 3\.9\d*e\+300 samples"):
            check_sample_count("sample_rate", 1e300, 3.91, 200, MAX_STEPS)
        with pytest.raises(ValueError, match="sample_rate must be >="):
            check_sample_count("sample_rate", float("nan"), 3.91, 200, MAX_STEPS)
    assert sample_instants(0.0, 1.0, 0.25).tolist() == [0.0, 0.25, 0.5, 0.75]


def test_ceil_count_casts_only_a_number_within_its_cap():
    assert ceil_count(2.000000001, 10, "no") == 3 and ceil_count(-5.0, 10, "no") == 1
    assert ceil_count(0.0, 9, "", lo=0) == 0
    for x in (float("nan"), float("inf"), 1e300, 11.0):
        with pytest.raises(ValueError, match="^too many$"):
            ceil_count(x, 10, lambda: "too many")
    assert ceil_counts([0.5, 2.2, -np.inf], 10, "no").tolist() == [1, 3, 1]
    for x in ([np.nan], [np.inf], [6.0, 6.0]):
        with pytest.raises(ValueError, match="total"):
            ceil_counts(x, 10, lambda total: f"total {total}")


def test_integers_are_taken_exactly_and_a_refusal_says_why(capsys):
    above = "above the largest accepted integer, 2**53 = 9007199254740992"
    for value in ("9007199254740993", 9007199254740993, np.int64(2 ** 53 + 1), np.uint64(2 ** 63)):
        with pytest.raises(ValueError, match=rf"seed must be an integer >= 0, got .*: {above.replace('*', '[*]')}"):
            check_integer("seed", value, ge=0)
    assert check_integer("seed", np.int64(MAX_INT), ge=0) == 2 ** 53          # exactly, not through a float
    assert check_integer("n", np.int64(2 ** 53 - 1)) == 2 ** 53 - 1 and check_integer("n", "-7") == -7
    for bad in (np.bool_(True), True, 2.5, "x", 1e300):
        with pytest.raises(ValueError, match="n must be an integer"):
            check_integer("n", bad)
    assert main(["simulate", "--steps", "100", "--seed", "9007199254740993"]) == 2
    assert _one_line(capsys).endswith(f"got '9007199254740993': {above}")
    assert g.Sensors(seed=2 ** 53).seed == 2 ** 53


def test_a_probe_buffer_beyond_its_cap_is_refused_naming_the_preview(case):
    from gustctl.preview import MAX_READINGS, GustProbe

    plant, _ = case
    p = plant.params
    with pytest.raises(ValueError, match=rf"preview = 1000 chords at a sample period of 1e-05 s needs .* probe "
                                         rf"readings, more than the cap of {MAX_READINGS}; use preview <="):
        GustProbe(plant.gust, p.chord, p.speed, preview=1000.0, period=1e-5, t0=0.0, n_samples=1000)
    probe = GustProbe(plant.gust, p.chord, p.speed, preview=1.0, period=1e-3, t0=0.0, n_samples=10)
    assert probe.j_back == int(np.ceil(2 * p.chord / (p.speed * 1e-3))) + 4


# ---- 4. the optimum converges on every feasible member of the family, or says it is infeasible --
TIGHT = [pytest.param(200, 0.05, id="200-steps-0.05"), pytest.param(200, 0.3, id="200-steps-0.3"),
         pytest.param(1000, 0.05, id="1000-steps-0.05", marks=pytest.mark.slow),
         pytest.param(1000, 0.3, id="1000-steps-0.3", marks=pytest.mark.slow)]


def _tight(plant, steps, theta_dot_max):
    return solve_optimal(plant, g.time_grid(plant, steps), sample_rate=200.0,
                         envelope={"theta_dot_max": theta_dot_max})


@pytest.mark.parametrize("steps, theta_dot_max", TIGHT)
def test_a_tight_rate_envelope_at_200_hz_converges_and_holds(case, steps, theta_dot_max):
    plant, _ = case
    res = _tight(plant, steps, theta_dot_max)
    assert res.converged, res.solver_info()
    tr = res.trajectory
    assert np.max(np.abs(tr.theta_dot_samples)) <= theta_dot_max * (1 + 1e-9)     # at every sample instant ...
    assert abs(tr.theta_dot[-1]) <= 1e-9 and abs(tr.terminal_error[0]) <= 1e-9   # ... and the fixed end
    info = res.solver_info()
    if res.fallback:            # the fast solve stopped at its limit and the robust one finished
        assert info["fallback"] == res.fallback and [s["method"] for s in info["stages"]][0] == "newton"
        assert not info["stages"][0]["converged"] and info["stages"][-1]["converged"]
        assert info["iterations"] == sum(s["iterations"] for s in info["stages"])
        assert tr.meta["solver"]["fallback"] == res.fallback
    else:
        assert info["fallback"] is None and "stages" not in info


def _slsqp(problem, u_start, maxiter):
    """SLSQP (its own QP, line search and quasi-Newton Hessian) on the same discrete problem: every row
    (affine in the controls, so its Jacobian is a constant) as a constraint."""
    from scipy.optimize import minimize

    from gustctl.optimal.iterate import evaluate

    R, rows = problem.rows, np.arange(problem.rows.size)
    x0 = evaluate(problem, u_start)
    G = problem.row_gradients(x0.d, rows)
    base = problem.row_values(u_start, x0.run) - G @ u_start
    eq, up, lo = problem.equality, np.isfinite(R.hi) & ~problem.equality, np.isfinite(R.lo) & ~problem.equality
    scale = 1.0 / x0.cost
    sol = minimize(lambda p: (lambda x: (x.cost * scale, x.grad * scale))(evaluate(problem, p)), u_start, jac=True,
                   method="SLSQP", options={"maxiter": maxiter, "ftol": 1e-12},
                   constraints=[{"type": "ineq", "fun": lambda p: (R.hi - base - G @ p)[up], "jac": lambda p: -G[up]},
                                {"type": "ineq", "fun": lambda p: (base + G @ p - R.lo)[lo], "jac": lambda p: G[lo]},
                                {"type": "eq", "fun": lambda p: (base + G @ p - R.lo)[eq], "jac": lambda p: G[eq]}])
    return sol.fun / scale, float(np.max(problem.violation(problem.row_values(sol.x, problem.rollout(sol.x)))))


def _problem(plant, steps, theta_dot_max, rate=200.0):
    from gustctl.optimal import DiscreteProblem, Envelope
    from gustctl.optimal.problem import sampled_grid

    grid, sample = sampled_grid(plant, g.time_grid(plant, steps), rate)
    return DiscreteProblem(plant, grid, u_interpolation="previous", sample=sample, terminal=Terminal.fixed(),
                           constraints=[Envelope(theta_dot_max=theta_dot_max)])


@pytest.mark.slow
@pytest.mark.parametrize("steps, theta_dot_max", [(200, 0.05), (200, 0.3), (1000, 0.05), (1000, 0.3)])
def test_an_independent_optimiser_finds_no_lower_j_from_the_optimum(case, steps, theta_dot_max):
    """SLSQP started at gustctl's optimum lowers J by at most 2e-5 of it (the stopping tolerance's
    size), within the rows: it is a local optimum of the same discrete problem."""
    plant, _ = case
    res = _tight(plant, steps, theta_dot_max)
    J, violation = _slsqp(_problem(plant, steps, theta_dot_max), res.u, maxiter=60)
    assert violation < 1e-9
    assert J == pytest.approx(res.cost, rel=2e-5) and J >= res.cost * (1 - 2e-5)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="with a tight envelope the discrete problem is not convex: SLSQP from "
                                       "u = 0 finds another local optimum, 3.7 % lower (0.933 s against 0.969 s)")
def test_the_optimum_is_the_lowest_local_one_with_a_tight_envelope(case):
    plant, _ = case
    problem = _problem(plant, 200, 0.3, rate=50.0)
    res = solve_optimal(plant, g.time_grid(plant, 200), sample_rate=50.0, envelope={"theta_dot_max": 0.3})
    J, violation = _slsqp(problem, np.zeros(problem.n_controls), maxiter=3000)
    assert violation < 1e-9 and res.cost <= J * (1 + 1e-4)


def test_the_command_line_reports_the_fallback_it_took(tmp_path, capsys):
    path = tmp_path / "opt.json"
    argv = ["optimize", "--steps", "200", "--theta-dot-max", "0.05", "--sample-rate", "200", "--json", str(path)]
    assert main(argv) == 0
    solver = json.loads(path.read_text())["solver"]
    assert solver["converged"] and solver["method"] == "newton" and solver["fallback"] == FALLBACK_CONTINUED
    assert [s["method"] for s in solver["stages"]] == ["newton", FALLBACK_CONTINUED]
    assert solver["stages"][0]["message"] == "iteration limit 50 reached"
    assert main(argv[:-2]) == 0 and f"newton, then {FALLBACK_CONTINUED}: 110 iterations, converged" in \
        capsys.readouterr().out


def test_a_study_whose_requirement_binds_the_envelope_scores_its_rows(tmp_path):
    s = parse_study({"name": "envelope", "steps": 200, "sample_rate": 200.0, "requirement": {"theta_dot_max": 0.3},
                     "controllers": [{"name": "proportional", "label": "P"}],
                     "cases": [{"gust_ratios": [1.25], "gust_widths": [3.0]}]}, source="mem.toml")
    res = run_study(s, tmp_path / "out", jobs=1, progress=False)
    assert not res.failures, res.failures
    assert {r["controller"] for r in res.rows} >= {"none", "optimal", "P"}


def test_an_infeasible_problem_says_infeasible_not_unconverged(case, capsys):
    plant, grid = case
    with pytest.raises(Infeasible, match=r"^infeasible: no control meets the terminal target .*= \[0\.5, 0\] .*and "
                                         r"u_max = 0\.001 rad/s\^2 together") as info:
        solve_optimal(plant, grid, u_max=1e-3, terminal=Terminal.target(0.5, 0.0))
    assert info.value.families == ("terminal",) and info.value.violation == pytest.approx(0.5 - 1e-3 * 3.91 ** 2 / 4,
                                                                                          rel=0.05)
    with pytest.raises(Infeasible, match=r"the terminal target .* and theta_max = 0\.1 rad together"):
        solve_optimal(plant, grid, envelope={"theta_max": 0.1}, terminal=Terminal.target(0.5, 0.0))
    assert main(["optimize", "--steps", "200", "--u-max", "1e-3", "--terminal-target", "0.5,0"]) == 2
    assert _one_line(capsys).startswith("gustctl optimize: error: infeasible: no control meets")


def test_without_the_fallback_the_fast_solve_is_returned_as_it_stopped(case):
    plant, grid = case
    res = solve_optimal(plant, grid, sample_rate=200.0, envelope={"theta_dot_max": 0.05}, fallback=False)
    assert not res.converged and res.iterations == 50 and res.fallback == "" and res.stages == []
    assert res.solver_info()["fallback"] is None


# ---- 5. a setting a law accepts is one it can run ----------------------------------------------
def test_a_plan_rate_below_one_plan_per_encounter_is_one_plan_for_it(case, capsys):
    plant, grid = case
    runs = {rate: g.simulate_closed_loop(plant, f"mpc:plan_rate={rate}", grid, sensors=g.Sensors(sample_rate=200.0))
            for rate in (1e-3, 1e-30)}
    a, b = runs[1e-3], runs[1e-30]
    assert np.isfinite(a.cost) and a.cost == b.cost and np.array_equal(a.u, b.u)
    c = g.make_controller("mpc:plan_rate=1e-30").setup(plant, grid, g.Sensors(sample_rate=200.0))
    assert c.plan_samples_ == c.n_samples_ + c.probe_.j_back and c.iterations_[0] >= 1
    assert main(["simulate", "--steps", "200", "--sample-rate", "200", "--controller", "mpc:plan_rate=1e-30"]) == 0
    capsys.readouterr()


def test_a_horizon_beyond_the_run_is_the_run(case):
    plant, grid = case
    s = g.Sensors(sample_rate=200.0)
    far = g.simulate_closed_loop(plant, "mpc:horizon=1e30", grid, sensors=s)
    assert far.cost == g.simulate_closed_loop(plant, "mpc", grid, sensors=s).cost


def test_mpc_counts_the_probe_in_its_work_and_a_study_runs_a_tiny_plan_rate(tmp_path):
    from gustctl.controllers.mpc import MAX_MODEL_WORK, _model_work

    # 250 kHz on the 3.91 s horizon: 977500 samples, the chord 125000 probe spacings long (measured:
    # 7 min for the run, the estimate's 1.2e8 model steps at 3.5 us each); beyond the cap (5 min).
    work = _model_work(977500, 977500, 1250, 1, 1, 125000.0)
    assert MAX_MODEL_WORK < 1.1e8 < work < 1.3e8
    plant = g.case_plant(1.25, 3.0, 0.25)
    with pytest.raises(ValueError, match=r"mpc: sample_rate = 250000 Hz .* more than the cap of 1e\+08"):
        g.simulate_closed_loop(plant, "mpc", g.time_grid(plant, 200), sensors=g.Sensors(sample_rate=2.5e5))
    assert _model_work(3910, 3910, 5, 1, 1, 500.0) == pytest.approx(3910 * 3911 / 2 / 25 + 3910 * 61.25, rel=1e-3)
    with pytest.raises(StudyError, match=r"controllers\[0\]: invalid settings for .mpc.: "
                                         r"probe_noise must be >= 0 and <= 1e\+06 m/s"):
        study(controllers=[{"name": "mpc", "probe_noise": 1e7}])       # a filter singular in every task: refused
    s = study(controllers=[{"name": "mpc", "label": "M", "plan_rate": 1e-30}], sample_rate=200.0)
    res = run_study(s, tmp_path / "out", jobs=1, progress=False)
    assert not res.failures and any(r["controller"] == "M" for r in res.rows)


def test_a_sample_rate_beyond_the_step_cap_is_refused_for_mpc_before_any_design(case, capsys):
    plant, grid = case
    with pytest.raises(ValueError, match=r"sample_rate = 300000 Hz gives .*cap of 1000000; use sample_rate <= "):
        g.simulate_closed_loop(plant, "mpc", grid, sensors=g.Sensors(sample_rate=3e5))
    assert main(["simulate", "--steps", "200", "--sample-rate", "3e5", "--controller", "mpc"]) == 2
    assert _one_line(capsys).startswith("gustctl simulate: error: --sample-rate: sample_rate = 300000 Hz")
    with pytest.raises(StudyError, match=r"sample_rate = 300000 Hz gives .*cap of 1000000"):
        study(controllers=[{"name": "mpc", "label": "M"}], sample_rate=3e5)


# ---- 7. one check of a law's commands, whoever drives it ----------------------------------------
class _ComplexLaw(ProportionalController):
    name = "complex-law-test"
    description = "proportional, with an imaginary part (test plugin)"

    def _command(self, t, y):
        return super()._command(t, y) + 1e-3j


class _NanLaw(ProportionalController):
    name = "nan-law-test"
    description = "NaN from the third sample on (test plugin)"

    def _command(self, t, y):
        u = super()._command(t, y)
        return u * np.nan if t > 0.0175 else u


class _TextLaw(ProportionalController):
    name = "text-law-test"
    description = "returns text (test plugin)"

    def _command(self, t, y):
        return np.array(["0.1"] * len(y))


class _BlowsUp(ProportionalController):
    name = "blows-up-test"
    description = "the naive law, NaN after a run has passed 1e5 (test plugin)"

    def _reset(self, n_runs):
        self.gone_ = np.zeros(n_runs, bool)

    def _command(self, t, y):
        u = np.where(self.gone_, np.nan, super()._command(t, y))
        self.gone_ |= ~(np.abs(u) <= 1e5)         # from the next sample on, once the loop has stopped the run
        return u


@pytest.mark.parametrize("cls, words", [
    (_ComplexLaw, "returned a complex command at sample 0 (t = 0 s): ("),
    (_NanLaw, "returned a non-finite command at sample 4 (t = 0.02 s): nan"),
    (_TextLaw, "returned a value of type <U3, not real numbers at sample 0 (t = 0 s)")])
def test_simulate_and_run_apply_one_check_to_a_laws_commands(monkeypatch, tmp_path, capsys, cls, words):
    monkeypatch.setitem(registry._registered, cls.name, cls)
    assert main(["simulate", "--controller", cls.name, "--steps", "100", "--sample-rate", "200"]) == 3
    err = _one_line(capsys)
    assert f"controller plugin {cls.name!r}" in err and f"controller {cls.name!r} {words}" in err, err
    res = run_study(study(controllers=[{"name": cls.name}], sample_rate=200.0), tmp_path / "out", jobs=1,
                    progress=False)
    assert [f["controller"] for f in res.failures] == [cls.name]
    assert f"ControllerError: controller {cls.name!r} {words}" in res.failures[0]["error"]
    plant = g.case_plant(0.5)
    with pytest.raises(ControllerError, match=rf"controller {cls.name!r} returned"):
        g.simulate_closed_loop(plant, cls(), n_steps=100, sensors=g.Sensors(sample_rate=200.0))
    by_hand = cls().setup(plant, g.time_grid(plant, 100), g.Sensors(sample_rate=200.0))
    by_hand.reset(1)
    with pytest.raises(ControllerError, match=r"returned .* at sample"):
        for k in range(10):
            by_hand.command(k / 200.0, [plant.cl_ref + 0.01, plant.params.theta_ref, 0.0])


def test_a_run_stopped_in_a_flagged_batch_is_not_held_to_the_check():
    plant = g.case_plant()
    law = _BlowsUp(gain=20.0, mode="naive")                     # K D = 1.96: diverges
    with pytest.warns(RuntimeWarning):
        b = g.simulate_batch(plant, law, 2, n_steps=200, sensors=g.Sensors(sample_rate=200.0), on_divergence="flag")
    assert b.diverged.all() and np.isnan(b.cost).all() and law.gone_.all()     # NaN commands once stopped


def test_a_continuous_or_planned_command_meets_the_same_check(case):
    plant, grid = case

    class Continuous(ProportionalController):
        name = "continuous-complex-test"

        def _command_continuous(self, t, cl_free, theta, theta_dot):
            return np.complex128(super()._command_continuous(t, cl_free, theta, theta_dot) + 1j)

    with pytest.raises(ControllerError, match=r"returned a complex command at t = 0 s: "):
        g.simulate_closed_loop(plant, Continuous(), grid, sensors=g.Sensors(sample_rate="continuous"))
    from gustctl.controllers.open_loop import OptimalController

    class Plan(OptimalController):
        name = "complex-plan-test"

        def _plan(self):
            return super()._plan() * (1 + 1j)

    with pytest.raises(ControllerError, match=r"returned a complex command in its plan at step \d+"):
        g.simulate_closed_loop(plant, Plan(), grid)


def test_lqr_weights_beyond_what_the_riccati_equation_solves_are_refused_with_their_range():
    """q_cl 1e20 or r 1e12 (against the other defaults), a disturbance timescale of 1e4 s, a gust
    intensity of 1e30 failed in every task's design; their limits are where the design still runs."""
    from gustctl.controllers import LQRController, TVLQRController

    for cls in (LQRController, TVLQRController):
        for key, bad, words in (("q_cl", 1e20, "<= 1e\\+12"), ("r", 1e12, "<= 1e\\+08"),
                                ("disturbance_timescale", 1e4, "<= 1000"), ("gust_intensity", 1e30, "<= 1e\\+06"),
                                ("q_theta_dot", 1e30, "<= 1e\\+12")):
            with pytest.raises(ValueError, match=f"{key}.*{words}"):
                cls(**{key: bad})
    plant = g.case_plant(1.25, 3.0, 0.25)
    grid = g.time_grid(plant, 200)
    for spec in ("lqr:q_cl=1e12", "tvlqr:r=1e8", "lqr:disturbance_timescale=1000", "tvlqr:gust_intensity=1e6"):
        traj = g.simulate_closed_loop(plant, spec, grid, sensors=g.Sensors(sample_rate=1000.0))
        assert np.isfinite(traj.cost), spec            # at its limit the design still runs
