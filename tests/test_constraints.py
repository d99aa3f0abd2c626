"""Tests of gustctl.optimal's constraint rows, its two linear-algebra paths and constrained optima."""

import numpy as np
import pytest
from scipy.optimize import minimize

import gustctl as g
from gustctl.optimal import DiscreteProblem, Envelope, RateLimit, Terminal, solve_optimal
from gustctl.optimal.iterate import evaluate
from gustctl.optimal.problem import sampled_grid
from gustctl.optimal.riccati import StageForm

ALL = dict(terminal=Terminal.fixed(), u_max=3.0, constraints=[Envelope(0.5, 0.8), RateLimit(100.0)])


def problem(kind, n=40, rate=12.0, gust_ratio=1.25, **kw):
    plant = g.case_plant(gust_ratio=gust_ratio, gust_width=3.0)
    grid = g.time_grid(plant, n)
    if kind == "linear":
        return DiscreteProblem(plant, grid, **kw)
    grid, sample = sampled_grid(plant, grid, rate)
    return DiscreteProblem(plant, grid, u_interpolation="previous", sample=sample, **kw)


@pytest.mark.parametrize("kind", ["linear", "held"])
def test_rows_are_what_they_say(kind):
    P = problem(kind, **ALL)
    u = 0.3 * np.sin(np.linspace(0, 9, P.n_controls))
    run = P.rollout(u)
    values = P.row_values(u, run)
    fam = lambda name: values[P.row_family == P.family_index(name)]  # noqa: E731
    nodes = P.check_nodes
    theta_ref = P.plant.params.theta_ref
    inner = nodes[nodes < P.n]          # at t_f the fixed terminal state bounds both more tightly
    assert np.allclose(fam("theta_max"), run.x[inner, 0])
    assert np.allclose(fam("theta_dot_max"), run.x[inner, 1])
    assert np.allclose(fam("u_max"), u)
    rate = fam("u_rate_max")
    assert np.allclose(rate, np.diff(np.r_[0.0, u]))                          # u_(-1) = 0
    assert np.allclose(fam("terminal"), run.x[-1, :2])
    lo = P.rows.lo[P.row_family == P.family_index("theta_max")]
    assert np.allclose(lo, theta_ref - 0.5)
    if kind == "held":                       # held: the rows sit at the sample instants and t_f
        assert np.all(np.diff(P.j0)[nodes[:-1] - 1] == 1)


@pytest.mark.parametrize("kind", ["linear", "held"])
def test_row_gradients_match_finite_differences(kind, rng):
    P = problem(kind, **ALL)
    u = 0.3 * rng.normal(size=P.n_controls)
    x = evaluate(P, u)
    rows = np.arange(P.rows.size)
    G = P.row_gradients(x.d, rows)
    e = 1e-6
    fd = np.empty_like(G)
    for j in range(P.n_controls):
        up, dn = u.copy(), u.copy()
        up[j] += e
        dn[j] -= e
        fd[:, j] = (P.row_values(up, P.rollout(up)) - P.row_values(dn, P.rollout(dn))) / (2 * e)
    assert np.max(np.abs(G - fd)) < 1e-7 * max(1.0, np.max(np.abs(G)))
    assert np.allclose(G[:2].T, P.influence(x.d), rtol=1e-12, atol=1e-15)     # the terminal rows


@pytest.mark.parametrize("kind, n, rate", [("linear", 40, None), ("held", 40, 12.0), ("held", 300, 100.0)])
def test_riccati_banded_and_dense_solve_the_same_barrier_subproblem(kind, n, rate, rng):
    """The stage-wise Riccati recursion, the banded KKT system and a dense KKT solve agree."""
    P = problem(kind, n=n, rate=rate or 12.0, **ALL)
    u = 0.3 * np.sin(np.linspace(0, 9, P.n_controls))
    x = evaluate(P, u)
    mu = 1e-6
    eq = P.equality
    barrier = np.where(eq, 0.0, rng.uniform(0.1, 10, P.rows.size) * (rng.random(P.rows.size) < 0.3))
    target = rng.normal(size=P.rows.size) * 0.01
    gap = np.where(eq, P.rows.lo - x.values, 0.0)
    kkt = P.kkt
    vals, rhs = kkt.values(P, x.d, mu)
    fac = kkt.factor(vals, eq | (barrier > 0), np.where(eq, 0.0, -1.0 / np.where(barrier > 0, barrier, 1.0)))
    banded = kkt.control_step(kkt.substitute(fac, rhs, np.where(eq, gap, target)))
    sf = StageForm(P)
    assert sf.supported
    data = sf.assemble(x.d, mu)
    X, v, nu = sf.solve(data, sf.factor(data, barrier), target, gap[sf.eq])
    riccati = sf.controls(X, v)
    # Dense: the QP in the controls, min 1/2 |r + J dp|^2 + mu/2 w dp^2 + barrier/2 |G dp - c|^2, E dp = e.
    m = P.n_controls
    J = np.column_stack([P.linear_response(x.d, col).ravel() for col in np.eye(m)])
    Gr = P.row_gradients(x.d, np.arange(P.rows.size))
    H = J.T @ J + mu * np.diag(P.weight) + Gr.T @ (barrier[:, None] * Gr)
    grad = J.T @ x.d.r.ravel() - Gr.T @ (barrier * target)
    E = Gr[eq]
    K = np.block([[H, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
    dense = np.linalg.solve(K, np.r_[-grad, gap[eq]])[:m]
    scale = np.max(np.abs(dense))
    assert np.max(np.abs(banded - dense)) < 1e-9 * scale
    assert np.max(np.abs(riccati - dense)) < 1e-9 * scale
    assert np.allclose(sf.row_values(X, v), kkt.row_change(kkt.substitute(fac, rhs, np.where(eq, gap, target))),
                       atol=1e-9 * scale)


def _slsqp(P, u0):
    """SLSQP (scipy's own QP and line search) on the same discrete problem, every row as a constraint."""
    R = P.rows
    rows = np.arange(R.size)
    scale = 1.0 / max(evaluate(P, u0).cost, 1e-12)

    def fun(p):
        x = evaluate(P, p)
        return x.cost * scale, x.grad * scale

    def values(p):
        return P.row_values(p, P.rollout(p))

    def jac(p):
        return P.row_gradients(P.derivatives(P.rollout(p)), rows)

    eq, up, lo = P.equality, np.isfinite(R.hi) & ~P.equality, np.isfinite(R.lo) & ~P.equality
    cons = [{"type": "eq", "fun": lambda p: values(p)[eq] - R.lo[eq], "jac": lambda p: jac(p)[eq]},
            {"type": "ineq", "fun": lambda p: R.hi[up] - values(p)[up], "jac": lambda p: -jac(p)[up]},
            {"type": "ineq", "fun": lambda p: values(p)[lo] - R.lo[lo], "jac": lambda p: jac(p)[lo]}]
    sol = minimize(fun, u0, jac=True, method="SLSQP", constraints=cons, options={"maxiter": 400, "ftol": 1e-12})
    return sol.x, sol.fun / scale


@pytest.mark.parametrize("kind", ["linear", "held"])
@pytest.mark.parametrize("constraints", [[Envelope(theta_dot_max=0.6)], [Envelope(theta_max=0.3)],
                                         [RateLimit(20.0)]], ids=["theta_dot", "theta", "rate"])
def test_constrained_optimum_agrees_with_slsqp_and_meets_every_row(kind, constraints):
    P = problem(kind, n=60, rate=15.0, terminal=Terminal.tolerance(1e-3, 1e-2), u_max=4.0, constraints=constraints)
    plant, grid = P.plant, P.grid
    if kind == "linear":
        res = solve_optimal(plant, g.time_grid(plant, 60), terminal=P.terminal, u_max=4.0, constraints=constraints)
    else:
        res = solve_optimal(plant, g.time_grid(plant, 60), sample_rate=15.0, terminal=P.terminal, u_max=4.0,
                            constraints=constraints)
    assert res.converged
    assert res.trajectory.t.shape == grid.t.shape
    values = P.row_values(res.u, P.rollout(res.u))
    assert np.max(P.violation(values)) <= 1e-10
    assert res.stopping["active_rows"] > 0                         # the constraint binds
    p_ref, j_ref = _slsqp(P, np.zeros(P.n_controls))
    assert np.max(P.violation(P.row_values(p_ref, P.rollout(p_ref)))) < 1e-8
    assert res.cost == pytest.approx(j_ref, rel=1e-4)
    assert res.cost <= j_ref * (1 + 1e-6)                            # Newton's is the optimum


def test_the_envelope_binds_and_costs_what_it_must():
    """Tighter envelopes cost more; a loose one changes nothing; the rows hold at the check nodes."""
    plant = g.case_plant(gust_ratio=1.25, gust_width=3.0)
    grid = g.time_grid(plant, 200)
    free = solve_optimal(plant, grid, sample_rate=100.0)
    peak = float(np.max(np.abs(free.trajectory.theta_dot)))
    loose = solve_optimal(plant, grid, sample_rate=100.0, envelope={"theta_dot_max": 2 * peak})
    assert loose.cost == pytest.approx(free.cost, rel=1e-9)
    costs = []
    for frac in (0.9, 0.7, 0.5):
        res = solve_optimal(plant, grid, sample_rate=100.0, envelope={"theta_dot_max": frac * peak})
        assert res.converged
        assert np.max(np.abs(res.trajectory.theta_dot)) <= frac * peak * (1 + 1e-9)   # linear between instants
        costs.append(res.cost)
    assert free.cost < costs[0] < costs[1] < costs[2]


def test_bad_constraints_are_refused_naming_them():
    plant = g.case_plant()
    with pytest.raises(ValueError, match="theta_max"):
        Envelope(theta_max=-1.0)
    with pytest.raises(ValueError, match="u_rate_max"):
        RateLimit(0.0)
    with pytest.raises(ValueError, match="envelope: unknown key 'theta'"):
        solve_optimal(plant, n_steps=50, envelope={"theta": 0.1})
    with pytest.raises(ValueError, match="bryson-ho.*envelope"):
        solve_optimal(plant, n_steps=50, method="bryson-ho", envelope={"theta_max": 0.1})
    with pytest.raises(ValueError, match="a constraint must have a name and rows"):
        DiscreteProblem(plant, g.time_grid(plant, 20), constraints=[object()])


def test_cli_optimize_holds_the_envelope(tmp_path, capsys):
    import json

    from gustctl.cli import main

    out = tmp_path / "opt.json"
    assert main(["optimize", "--steps", "150", "--sample-rate", "50", "--theta-dot-max", "0.6",
                 "--terminal-tol", "1e-3,1e-2", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["solver"]["converged"] and d["meta"]["problem"]["envelope"] == {"theta_max": None, "theta_dot_max": 0.6}
    assert max(abs(v) for v in d["theta_dot_samples"]) <= 0.6 * (1 + 1e-9)
    assert max(abs(v) for v in d["theta_dot_samples"]) >= 0.6 * (1 - 1e-6)     # it binds
    assert main(["optimize", "--theta-max", "-1"]) == 2
    assert "--theta-max" in capsys.readouterr().err


def test_a_moved_problem_is_the_problem_built_on_its_grid():
    """DiscreteProblem.moved keeps the structure and takes another grid's gust and another initial
    state: the same runs, derivatives and rows as the problem built there."""
    from gustctl.simulation import TimeGrid

    plant = g.case_plant(gust_ratio=1.25, gust_width=3.0)
    other = g.case_plant(gust_ratio=0.6, gust_width=2.0)
    grid, sample = sampled_grid(plant, g.time_grid(plant, 120), 50.0)
    t = grid.t + 0.01                                     # other times, the same steps, another gust
    grid2 = TimeGrid(t, grid.dt, *other.gust_averages(t), *other.gust_averages(0.5 * (t[:-1] + t[1:])))
    kw = dict(u_interpolation="previous", sample=sample, terminal=Terminal.tolerance(1e-3), u_max=2.0,
              constraints=[RateLimit(100.0, 0.2)])
    x0 = np.asarray(plant.reference_state) + [0.01, -0.02, 0.003]
    P = DiscreteProblem(plant, grid, **kw)
    P.stages                                              # built, and not shared with the move
    Q = P.moved(grid2, x0)
    R = DiscreteProblem(plant, grid2, x0=x0, **kw)
    u = 0.5 * np.sin(np.linspace(0, 5, P.n_controls))
    a, b = evaluate(Q, u), evaluate(R, u)
    assert a.cost == b.cost and np.array_equal(a.run.x, b.run.x) and np.array_equal(a.grad, b.grad)
    assert np.array_equal(a.d.A, b.d.A) and np.array_equal(a.values, b.values)
    assert Q.stages is not P.stages and Q.stages.settled is None
    assert evaluate(P, u).cost != a.cost                  # the original keeps its own gust and state
    with pytest.raises(ValueError, match="steps differ"):
        P.moved(g.time_grid(plant, 200), x0)
    with pytest.raises(ValueError, match="x0"):
        P.moved(grid2, [0.0, np.nan, 0.0])


def test_a_problem_is_freed_without_the_garbage_collector():
    """No reference cycle through the stage form: a receding-horizon law makes a problem per plan,
    and cycles left to the collector made its slowest preparations (a collection pause)."""
    import gc
    import weakref

    enabled = gc.isenabled()
    gc.disable()
    try:
        P = problem("held", n=60, rate=20.0, u_max=1.0)
        x = evaluate(P, np.zeros(P.n_controls))
        P.stages.assemble(x.d, 1e-8)
        ref = weakref.ref(P)
        del P, x
        assert ref() is None
    finally:
        if enabled:
            gc.enable()


def test_a_real_time_iteration_takes_the_tested_iterations_step():
    """newton(optimality_test=False) takes the step newton takes from the same iterate, and none
    from an optimum."""
    from gustctl.optimal.newton import newton

    P = problem("held", n=120, rate=40.0, terminal=Terminal.fixed(), u_max=0.8)
    u0 = 0.1 * np.cos(np.linspace(0, 3, P.n_controls))
    tested = newton(P, u0, max_iter=1, evaluate_last=False, hessian="gauss-newton")
    fast = newton(P, u0, max_iter=1, evaluate_last=False, hessian="gauss-newton", optimality_test=False)
    assert np.array_equal(tested.u, fast.u) and not np.array_equal(fast.u, u0)
    assert fast.stopping == {"tol": fast.stopping["tol"]} and not fast.converged
    opt = newton(P, u0, tol=1e-12, rtol=1e-14, max_iter=60)
    again = newton(P, opt.u, max_iter=1, evaluate_last=False, optimality_test=False, tol=1e-10)
    assert np.abs(again.u - opt.u).max() < 1e-9 * np.abs(opt.u).max()


def test_a_refactorisation_from_the_last_changed_stage_is_the_whole_sweep():
    """StageForm.factor(previous=...) keeps the sweep above the last stage whose fixed control
    changed (an active set's next pass): the same factorisation and solution as the whole sweep."""
    P = problem("held", n=200, rate=50.0, terminal=Terminal.fixed(), u_max=0.5)
    x = evaluate(P, 0.2 * np.sin(np.linspace(0, 4, P.n_controls)))
    sf = P.stages
    data = sf.assemble(x.d, 1e-8)
    M, n = sf.M, sf.n
    zero = np.zeros(P.rows.size)
    fixed_a = np.zeros(M, bool)
    fixed_a[[3, 4, 40]] = True
    fixed_b = fixed_a.copy()
    fixed_b[[10, 11]] = True
    fixed_b[4] = False
    L = np.zeros((M, n))
    first = sf.factor(data, zero, fixed_a, L.copy())
    whole = sf.factor(data, zero, fixed_b, L.copy())
    kept = sf.factor(data, zero, fixed_b, L.copy(), previous=first)
    for key in ("K", "Hvv", "Hbx", "gpi", "Acl", "kap", "P0", "Pi0", "S", "Ps", "Pis"):
        assert np.array_equal(whole[key], kept[key]), key
    c = np.where(fixed_b, 0.01, 0.0)
    e = np.zeros(sf.Et.shape[1])
    Xw, vw, nuw = sf.solve(data, whole, zero, e, c)
    Xk, vk, nuk = sf.solve(data, kept, zero, e, c)
    assert np.array_equal(vw, vk) and np.array_equal(nuw, nuk)
    # A change of the terminal rows starts the sweep over.
    again = sf.factor(data, zero, fixed_b, L.copy(), Et=sf.Et[:, :1], previous=first)
    assert np.array_equal(again["K"], sf.factor(data, zero, fixed_b, L.copy(), Et=sf.Et[:, :1])["K"])
