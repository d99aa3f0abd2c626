"""Tests of gustctl.optimal: the discrete optimal-control problem and its two solvers."""

import json

import numpy as np
import pytest

import gustctl as g
from gustctl import cli
from gustctl.optimal import METHODS, DiscreteProblem, OptimalResult, solve_optimal
from gustctl.simulation import TimeGrid, simulate, time_grid
from gustctl.trajectory import Trajectory


def plant(gust_ratio=1.25, width_chords=3.0, pitch_axis=0.25):
    p = g.xu2022(pitch_axis=pitch_axis)
    return g.Plant(p, g.make_gust("sine-squared", gust_ratio=gust_ratio, width=width_chords * p.chord))


# Cases: narrow/wide gust, weak/strong, leading-edge / quarter / mid-chord axis.
CASES = [(0.25, 1.0, 0.25), (1.25, 5.0, 0.25), (1.25, 1.0, 0.0), (0.25, 5.0, 0.5), (1.25, 3.0, 0.5)]


@pytest.fixture(scope="module")
def solved():
    """Both solvers on every case at N = 300 (shared by several tests)."""
    out = {}
    for case in CASES:
        pl = plant(*case)
        grid = time_grid(pl, 300)
        out[case] = {m: solve_optimal(pl, grid, method=m) for m in METHODS}
        out[case]["uncontrolled"] = simulate(pl, grid=grid).cost
        out[case]["plant"], out[case]["grid"] = pl, grid
    return out


# ---- derivatives of the discrete map ------------------------------------------
PROBLEMS = {"linear": {"u_interpolation": "linear"}, "held": {"u_interpolation": "previous"}}


def sampled_problem(pl, n, rate):
    from gustctl.optimal.problem import sampled_grid
    grid, sample = sampled_grid(pl, time_grid(pl, n), rate)
    return DiscreteProblem(pl, grid, u_interpolation="previous", sample=sample)


@pytest.mark.parametrize("kind, pitch_axis", [("linear", 0.0), ("linear", 0.25), ("linear", 0.5),
                                              ("held", 0.25), ("sampled", 0.25)])
def test_gradient_and_influence_match_finite_differences(kind, pitch_axis, rng):
    pl = plant(1.0, 1.0, pitch_axis)
    P = sampled_problem(pl, 30, 6.0) if kind == "sampled" else DiscreteProblem(pl, time_grid(pl, 30), **PROBLEMS[kind])
    m = P.n_controls
    u = 0.5 * rng.normal(size=m)
    run = P.rollout(u)
    d = P.derivatives(run)
    assert np.isclose(0.5 * np.sum(d.r ** 2), run.cost, rtol=1e-13)
    _, grad = P.costates(d)
    psi_u = P.influence(d)
    e = 1e-6
    fd_J = np.empty(m)
    fd_psi = np.empty((m, 2))
    for k in range(m):
        du = np.zeros(m)
        du[k] = e
        rp, rm = P.rollout(u + du), P.rollout(u - du)
        fd_J[k] = (rp.cost - rm.cost) / (2 * e)
        fd_psi[k] = (P.psi(rp) - P.psi(rm)) / (2 * e)
    assert np.max(np.abs(fd_J - grad)) < 1e-7 * np.max(np.abs(grad))
    assert np.max(np.abs(fd_psi - psi_u)) < 1e-7 * np.max(np.abs(psi_u))
    # The linearised forward map (used by the line search and the KKT step).
    v = rng.normal(size=m)
    dr = (P.derivatives(P.rollout(u + e * v)).r - P.derivatives(P.rollout(u - e * v)).r) / (2 * e)
    assert np.max(np.abs(dr - P.linear_response(d, v))) < 1e-7 * np.max(np.abs(dr))


def test_step_jacobians_match_finite_differences(rng):
    pl = plant(1.25, 3.0, 0.25)
    P = DiscreteProblem(pl, time_grid(pl, 20))
    u = rng.normal(size=21)
    run = P.rollout(u)
    d = P.derivatives(run)
    # Perturb the initial state of a one-step problem through the public integrator.
    from gustctl.simulation import rk4_run
    k, e = 7, 1e-6
    sub = type(P.grid)(*(getattr(P.grid, f)[k:k + 2] if f in ("t", "G", "G_dot") else getattr(P.grid, f)[k:k + 1]
                         for f in P.grid.__dataclass_fields__))
    step = lambda x, uu: rk4_run(pl, sub, x, u_steps=uu, u_interpolation="linear").x[-1]  # noqa: E731
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = e
        fd = (step(run.x[k] + dx, u[k:k + 2]) - step(run.x[k] - dx, u[k:k + 2])) / (2 * e)
        assert np.allclose(fd, d.A[k][:, j], rtol=1e-6, atol=1e-9)
    for i in range(2):
        du = np.zeros(2)
        du[i] = e
        fd = (step(run.x[k], u[k:k + 2] + du) - step(run.x[k], u[k:k + 2] - du)) / (2 * e)
        assert np.allclose(fd, d.B[k, i], rtol=1e-6, atol=1e-9)


# ---- the solvers ------------------------------------------------------------------
@pytest.mark.parametrize("case", CASES)
def test_both_solvers_converge_with_terminal_constraints(solved, case):
    for m in METHODS:
        r = solved[case][m]
        assert isinstance(r, OptimalResult)
        assert r.converged, (case, m, r.stopping)
        assert r.u.shape == (301,) and r.trajectory.u_interpolation == "linear"
        assert r.stopping["psi_norm"] < 1e-8
        assert np.all(np.abs(r.trajectory.terminal_error) < 1e-8)
        assert r.trajectory.meta["controller"] == {"name": "optimal", "method": m}
        assert len(r.history) == r.iterations + 1
    assert solved[case]["newton"].iterations <= 12


@pytest.mark.parametrize("case", CASES)
def test_optimum_far_below_uncontrolled(solved, case):
    # The paper: the optimal manoeuvre holds C_L nearly at C_L,ref.
    r = solved[case]["newton"]
    assert r.cost < 1e-3 * solved[case]["uncontrolled"]


@pytest.mark.parametrize("case", CASES)
def test_optimal_control_replays_its_cost(solved, case):
    r = solved[case]["newton"]
    tr = simulate(solved[case]["plant"], r.u, grid=solved[case]["grid"], u_interpolation="linear")
    assert tr.cost == pytest.approx(r.cost, rel=1e-12)
    assert np.array_equal(tr.u, r.trajectory.u)


@pytest.mark.parametrize("case", CASES)
def test_bryson_ho_cost_decreases_monotonically(solved, case):
    J = np.array([h["J"] for h in solved[case]["bryson-ho"].history])
    assert np.all(np.diff(J) < 0)
    Jn = np.array([h["J"] for h in solved[case]["newton"].history])
    assert np.all(np.diff(Jn) < 0)


@pytest.mark.parametrize("case", [c for c in CASES if c[2] != 0.5])
def test_tight_bryson_ho_reaches_the_newton_optimum(solved, case):
    pl, grid = solved[case]["plant"], solved[case]["grid"]
    tight = solve_optimal(pl, grid, method="bryson-ho", tol=1e-11)
    assert tight.converged
    assert tight.cost == pytest.approx(solved[case]["newton"].cost, rel=1e-2)


def test_mid_chord_axis_is_nearly_singular_but_both_solvers_agree(solved):
    # x_C = 0.5c: no added mass, C_L does not see u directly; the discrete optimum ends in a
    # near-impulse that the gradient method approaches slowly. Both agree within a few %.
    case = (1.25, 3.0, 0.5)
    pl, grid = solved[case]["plant"], solved[case]["grid"]
    tight = solve_optimal(pl, grid, method="bryson-ho", tol=1e-11)
    newton = solve_optimal(pl, grid, method="newton", tol=1e-11, max_iter=30)
    assert tight.cost == pytest.approx(newton.cost, rel=5e-2)


def test_piecewise_linear_optimum_is_the_continuous_one_held_is_biased_high():
    pl = plant(0.5, 1.0, 0.25)      # W = 1c: where the held control's added-mass ripple costs most
    J1000 = solve_optimal(pl, n_steps=1000, tol=1e-10).cost
    J8000 = solve_optimal(pl, n_steps=8000, tol=1e-10).cost
    assert abs(J1000 / J8000 - 1) < 2e-4
    held = [solve_optimal(pl, n_steps=n, tol=1e-10, u_interpolation="previous").cost for n in (500, 1000)]
    assert held[1] > 1.05 * J8000                       # the held optimum is a biased bound ...
    assert (held[0] - J8000) > 3.0 * (held[1] - J8000)  # ... converging only about as h^2


def test_features_of_the_paper(solved):
    # Optimal u: negative first (pitch down), positive later; scales with GR.
    r = solved[(1.25, 5.0, 0.25)]["newton"]
    u = r.u
    t = r.trajectory.t
    first = np.flatnonzero(np.abs(u) > 0.05 * np.abs(u).max())[0]
    assert u[first] < 0
    assert u.max() > 0.2 * np.abs(u).max()
    assert np.max(np.abs(r.trajectory.cl - r.trajectory.cl_ref)) < 0.1
    assert t[np.argmin(r.trajectory.theta)] > 0


def test_u0_and_max_iter(solved):
    pl, grid = solved[CASES[0]]["plant"], solved[CASES[0]]["grid"]
    r = solve_optimal(pl, grid, method="bryson-ho", max_iter=1)
    assert not r.converged and r.iterations == 1
    warm = solve_optimal(pl, grid, u0=solved[CASES[0]]["newton"].u)
    assert warm.converged and warm.iterations <= 1


@pytest.mark.parametrize("kwargs, name", [
    ({"method": "simplex"}, "method"), ({"tol": 0}, "tol"), ({"tol": "x"}, "tol"),
    ({"max_iter": 0}, "max_iter"), ({"max_iter": 2.5}, "max_iter"), ({"n_steps": 1}, "n_steps"),
    ({"u0": np.zeros(3)}, "u0"), ({"grid": "fine"}, "grid"),
])
def test_bad_arguments_raise_value_error_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        solve_optimal(plant(), **kwargs)


def test_method_names():
    assert set(METHODS) == {"bryson-ho", "newton"}
    r = solve_optimal(plant(0.5, 3.0), n_steps=60, method="Bryson_Ho")
    assert r.method == "bryson-ho"


# ---- CLI -----------------------------------------------------------------------------
def test_cli_optimize_json(tmp_path, capsys):
    path = tmp_path / "opt.json"
    rc = cli.main(["optimize", "--steps", "200", "--gust-width", "1", "--json", str(path)])
    assert rc == 0
    d = json.loads(path.read_text())
    assert d["solver"]["method"] == "newton" and d["solver"]["converged"] is True
    for key in ("iterations", "wall_s", "psi_norm", "projected_gradient"):
        assert key in d["solver"]
    tr = Trajectory.from_dict(d)
    assert tr.meta["controller"]["name"] == "optimal"
    assert np.all(np.abs(tr.terminal_error) < 1e-8)


def test_cli_optimize_summary(capsys):
    rc = cli.main(["optimize", "--steps", "100", "--method", "bryson-ho", "--gust-ratio", "0.5"])
    out = capsys.readouterr().out
    assert rc == 0 and "bryson-ho" in out and "converged" in out


def test_cli_not_converged_writes_json_and_exits_3(tmp_path, capsys):
    path = tmp_path / "nc.json"
    rc = cli.main(["optimize", "--steps", "100", "--method", "bryson-ho", "--max-iter", "1",
                   "--json", str(path)])
    assert rc == cli.EXIT_NOT_CONVERGED == 3
    assert json.loads(path.read_text())["solver"]["converged"] is False
    assert "did not converge" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--tol", "-1"], ["--tol", "abc"], ["--max-iter", "0"],
                                  ["--method", "simplex"], ["--gust-width", "0"]])
def test_cli_bad_values_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        rc = cli.main(["optimize", "--steps", "50", *argv])
        raise SystemExit(rc)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


# ---- the solver contract ---------------------------------------------------------------
def test_a_user_solver_with_the_documented_signature_works():
    calls = {}

    def zero_solver(problem, u0, *, tol, max_iter):
        calls["n"] = problem.n_controls
        return OptimalResult(u=np.zeros_like(u0), converged=False, message="did nothing")

    pl = plant(0.5, 3.0)
    r = solve_optimal(pl, n_steps=50, method=zero_solver)
    assert calls["n"] == r.u.size and r.method == "zero_solver" and not r.converged
    assert r.cost == pytest.approx(simulate(pl, n_steps=50).cost)
    assert "zero_solver" in repr(r) and "NOT converged" in repr(r) and len(repr(r)) < 120


def test_optimal_controller_refuses_an_unconverged_solve():
    from gustctl.controllers.open_loop import OptimalController
    from gustctl.errors import NotConverged

    pl = plant(1.25, 3.0)
    ctrl = OptimalController(method="newton", tol=1e-300)
    with pytest.raises(NotConverged) as exc:
        ctrl.setup(pl, time_grid(pl, 20))
    assert isinstance(exc.value.result, OptimalResult) and not exc.value.result.converged


def test_cli_problem_options(tmp_path):
    path = tmp_path / "box.json"
    rc = cli.main(["optimize", "--steps", "150", "--terminal-tol", "1e-3,2e-3", "--u-max", "2.5",
                   "--sample-rate", "40", "--json", str(path)])
    assert rc == 0
    d = json.loads(path.read_text())
    assert d["u_interpolation"] == "previous" and "held" in d["units"]["u"]
    assert d["solver"]["converged"] is True and d["solver"]["active_bounds"] > 0
    assert max(abs(v) for v in d["u"]) <= 2.5 + 1e-12
    assert abs(d["terminal_error"][0]) <= 1e-3 + 1e-9 and abs(d["terminal_error"][1]) <= 2e-3 + 1e-9
    tr = Trajectory.from_dict(d)
    # Every switching instant is a node: replayed held per step on the stored nodes, the cost is the same.
    replay = simulate(plant(), tr.u[:-1], grid=TimeGrid.from_nodes(plant(), tr.t))
    assert replay.cost == pytest.approx(tr.cost, rel=1e-12)
    assert cli.main(["optimize", "--steps", "100", "--terminal-target", "0.01,0", "--json", str(path)]) == 0
    assert json.loads(path.read_text())["terminal_error"] == pytest.approx([0.01, 0.0], abs=1e-9)


@pytest.mark.parametrize("argv", [["--terminal", "free", "--terminal-tol", "1e-3"], ["--terminal-tol", "a"],
                                  ["--terminal-tol", "-1"], ["--terminal-target", "1"], ["--u-max", "0"],
                                  ["--sample-rate", "-5"], ["--method", "bryson-ho", "--u-max", "1"],
                                  ["--method", "bryson-ho", "--terminal", "free"]])
def test_cli_bad_problem_options_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(cli.main(["optimize", "--steps", "50", *argv]))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "error" in err and err.count("\n") == 1


# ---- the problem family: terminal sets and actuator bounds ----------------------------------
@pytest.fixture(scope="module")
def family():
    pl = plant(1.25, 3.0, 0.25)
    grid = time_grid(pl, 200)
    fixed = solve_optimal(pl, grid)
    free = solve_optimal(pl, grid, terminal="free")
    return pl, grid, fixed, free


def test_terminal_tolerance_interpolates_between_fixed_and_free(family):
    from gustctl.optimal import Terminal
    pl, grid, fixed, free = family
    eps = [0.0, 1e-4, 1e-3, 1e-2, 10.0]
    J = []
    for e in eps:
        r = solve_optimal(pl, grid, terminal=Terminal.tolerance(e, e))
        assert r.converged
        assert np.all(np.abs(r.trajectory.terminal_error) <= e + 1e-9)
        J.append(r.cost)
    assert np.all(np.diff(J) <= 1e-8 * np.array(J[1:]))
    assert J[0] == pytest.approx(fixed.cost, rel=1e-9)
    assert J[-1] == pytest.approx(free.cost, rel=1e-6)
    assert free.cost < 0.05 * fixed.cost      # at N = 200; about 5e-5 of it at N = 1000
    target = solve_optimal(pl, grid, terminal=Terminal.target(*free.trajectory.terminal_error))
    assert target.cost == pytest.approx(free.cost, rel=1e-6)   # the free end, imposed, is optimal


def test_actuator_bound_is_met_exactly_and_costs_more_as_it_shrinks(family):
    pl, grid, fixed, _ = family
    peak = np.abs(fixed.u).max()
    J = [fixed.cost]
    for frac in (0.9, 0.7, 0.5):
        r = solve_optimal(pl, grid, u_max=frac * peak)
        assert r.converged, r.message
        assert np.abs(r.u).max() <= frac * peak * (1 + 1e-12)
        assert np.all(np.abs(r.trajectory.terminal_error) < 1e-9)
        on = np.abs(r.u) >= frac * peak * (1 - 1e-9)          # on the bound: within 1e-9 of it
        assert r.stopping["active_bounds"] == on.sum() > 0
        assert on[np.argmax(np.abs(fixed.u))]                       # active where the unbounded u peaks
        J.append(r.cost)
    assert np.all(np.diff(J) > 0)


def test_kkt_conditions_hold_at_a_bounded_tolerance_optimum(family):
    # Independently of the solver's own test: exact gradient (checked against finite differences
    # above), least-squares multipliers, complementarity and multiplier signs.
    from gustctl.optimal import Terminal
    pl, grid, fixed, _ = family
    u_max = 0.7 * np.abs(fixed.u).max()
    term = Terminal.tolerance(2e-3, 1e-3)
    r = solve_optimal(pl, grid, u_max=u_max, terminal=term, tol=1e-12)
    P = DiscreteProblem(pl, grid, terminal=term, u_max=u_max)
    run = P.rollout(r.u)
    d = P.derivatives(run)
    _, grad = P.costates(d)
    G = P.influence(d)
    psi = P.psi(run)
    upper, lower = r.u >= u_max * (1 - 1e-12), r.u <= -u_max * (1 - 1e-12)
    free = ~(upper | lower)
    t_act = np.flatnonzero(np.abs(np.abs(psi) - np.array([2e-3, 1e-3])) < 1e-10)
    nu = np.zeros(2)
    nu[t_act] = np.linalg.lstsq(G[free][:, t_act], -grad[free], rcond=None)[0]
    stat = grad + G @ nu                                        # = -bound multipliers
    # sum w (H_u + nu R^T f_u)^2 with H_u = grad / w: the paper's projected-gradient norm, on the free controls
    assert np.sum(stat[free] ** 2 / P.weight[free]) < 1e-11 < np.sum(grad ** 2 / P.weight)
    assert np.all(-stat[upper] >= 0) and np.all(-stat[lower] <= 0)          # dual feasibility
    assert np.all(np.sign(psi[t_act]) * nu[t_act] >= 0)
    inactive = np.setdiff1d([0, 1], t_act)
    assert np.all(np.abs(psi[inactive]) < np.array([2e-3, 1e-3])[inactive])  # complementarity
    assert r.stopping["projected_gradient"] < 1e-12


def test_sampled_optimum_replays_exactly_and_lies_above_the_continuous_one(family):
    pl, grid, fixed, _ = family
    r = solve_optimal(pl, grid, sample_rate=25.0)
    assert r.converged and r.trajectory.u_interpolation == "previous"
    t = r.trajectory.t
    instants = np.arange(0, t[-1], 1 / 25.0)
    assert np.all(np.min(np.abs(t[:, None] - instants[None, :]), axis=0) < 1e-12)
    switches = t[:-1][np.r_[True, np.diff(r.trajectory.u[:-1]) != 0]]
    assert np.all(np.min(np.abs(switches[:, None] - instants[None, :]), axis=1) < 1e-12)
    assert r.u.size == instants.size
    assert r.cost > fixed.cost


def test_bryson_ho_refuses_what_alg_1_does_not_cover(family):
    pl, grid, _, _ = family
    for kw in ({"terminal": "free"}, {"u_max": 1.0}):
        with pytest.raises(ValueError, match="bryson-ho"):
            solve_optimal(pl, grid, method="bryson-ho", **kw)
    r = solve_optimal(pl, grid, method="bryson-ho", sample_rate=25.0, tol=1e-11)
    assert r.cost == pytest.approx(solve_optimal(pl, grid, sample_rate=25.0).cost, rel=1e-3)


def test_trajectory_json_declares_the_interpolation(tmp_path, family):
    _, _, fixed, _ = family
    d = fixed.trajectory.to_dict()
    assert d["u_interpolation"] == "linear" and "linear" in d["units"]["u"]
    back = Trajectory.from_dict(json.loads(json.dumps(d)))
    assert back.u_interpolation == "linear"
    with pytest.raises(ValueError, match="u_interpolation"):
        Trajectory.from_dict({**d, "u_interpolation": "cubic"})
