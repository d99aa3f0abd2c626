"""Tests of gustctl.optimal: the discrete optimal-control problem and its two solvers."""

import json

import numpy as np
import pytest

import gustctl as g
from gustctl import cli
from gustctl.optimal import METHODS, DiscreteProblem, OptimalResult, solve_optimal
from gustctl.simulation import simulate, time_grid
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


def test_optimum_converges_under_grid_refinement():
    pl = plant(1.25, 3.0, 0.25)
    # J* of the held (zero-order-hold) control converges at second order in the step.
    J = [solve_optimal(pl, n_steps=n, tol=1e-10, u_interpolation="previous").cost for n in (250, 500, 1000, 2000)]
    diffs = np.abs(np.diff(J))
    assert np.all(diffs[1:] < 0.35 * diffs[:-1])
    assert diffs[-1] < 0.1 * J[-1]
    assert np.all(np.diff(J) < 0)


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
        ctrl.setup(pl, time_grid(pl, 60))
    assert isinstance(exc.value.result, OptimalResult) and not exc.value.result.converged
