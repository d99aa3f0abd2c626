"""RK4 simulation: 4th-order convergence, agreement with an adaptive integrator, Trajectory I/O."""

import json
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

import gustctl as g
import gustctl.errors
from gustctl.simulation import rk4_run, time_grid

from conftest import paper_plant


def observed_orders(plant, ns, control=None):
    # 8x the finest step: the reference's error is 8^4 times below the finest run's.
    fine = g.simulate(plant, control, grid=time_grid(plant, 8 * ns[-1]))
    errs = []
    for n in ns:
        tr = g.simulate(plant, control, grid=time_grid(plant, n))
        errs.append(np.max(np.abs(tr.states[-1] - fine.states[-1])))
    return np.log2(np.array(errs[:-1]) / np.array(errs[1:])), errs


@pytest.mark.parametrize("gust_ratio, width, pitch_axis", [(1.25, 3.0, 0.25), (0.5, 1.0, 0.0)])
def test_rk4_converges_at_fourth_order_on_gust_problem(gust_ratio, width, pitch_axis):
    plant = paper_plant(gust_ratio, width, pitch_axis)
    orders, errs = observed_orders(plant, [250, 500, 1000])
    assert np.all(orders > 3.8), (orders, errs)


def test_uniform_grid_loses_order_at_trailing_edge_event():
    # Documented property: G_dot ~ (t_e - t)^(3/2) at the trailing-edge exit; uniform RK4 gets ~2.5.
    plant = paper_plant(1.25, 3.0)
    fine = g.simulate(plant, grid=time_grid(plant, 16000))       # graded: ~1e-16 off, far below aligned
    e = [np.max(np.abs(g.simulate(plant, grid=time_grid(plant, n, spacing="aligned")).states[-1]
                       - fine.states[-1])) for n in (500, 1000, 2000)]
    orders = np.log2(np.array(e[:-1]) / np.array(e[1:]))
    assert np.all((orders > 2.2) & (orders < 2.9)), orders


def test_feedback_law_converges_at_fourth_order():
    plant = paper_plant(1.0, 3.0)
    law = lambda t, x: -20.0 * (x[0] - plant.params.theta_ref) - 8.0 * x[1]  # noqa: E731
    orders, errs = observed_orders(plant, [250, 500, 1000], law)
    assert np.all(orders > 3.8), (orders, errs)


def tabulated_gust(plant, t0, tf):
    """``gust(t) -> (G, G_dot)`` from cubic splines between the gust events (error < 1e-10).

    Each spline spans one smooth piece, so the interpolant is as smooth as the gust there and
    an adaptive integrator takes the steps the dynamics need; the exact quadrature at each of
    its calls would cost far more than the integration.
    """
    events = plant.gust.event_times(plant.params.chord, plant.params.speed)
    edges = np.union1d([t0, tf], events[(events > t0) & (events < tf)])
    pieces = []
    tau = np.linspace(0.0, 1.0, 2001)
    for a, b in zip(edges[:-1], edges[1:]):
        t = a + (b - a) * tau * tau * (3.0 - 2.0 * tau)     # finer towards the events (G_dot ~ |t_e - t|^1.5)
        G, Gd = plant.gust_averages(t)
        pieces.append((CubicSpline(t, G), CubicSpline(t, Gd)))

    def gust(t):
        i = min(max(int(np.searchsorted(edges, t, side="right")) - 1, 0), len(pieces) - 1)
        return float(pieces[i][0](t)), float(pieces[i][1](t))

    return gust


@pytest.mark.parametrize("gust_ratio, width, pitch_axis", [(1.25, 3.0, 0.25), (0.75, 1.0, 0.5)])
def test_tabulated_gust_matches_the_quadrature(gust_ratio, width, pitch_axis):
    plant = paper_plant(gust_ratio, width, pitch_axis)
    t = np.linspace(*plant.horizon, 997)
    gust = tabulated_gust(plant, *plant.horizon)
    G, Gd = plant.gust_averages(t)
    approx = np.array([gust(x) for x in t])
    assert np.max(np.abs(approx[:, 0] - G)) < 1e-11 and np.max(np.abs(approx[:, 1] - Gd)) < 1e-10


@pytest.mark.parametrize("gust_ratio, width, pitch_axis", [(1.25, 3.0, 0.25), (0.75, 1.0, 0.5)])
def test_rk4_agrees_with_adaptive_solve_ivp(gust_ratio, width, pitch_axis):
    # 200 steps: RK4's error (~1e-8) is far above DOP853's and the tabulated gust's, and a wrong
    # stage time, held value or cost weight would show at 1e-4 or more.
    plant = paper_plant(gust_ratio, width, pitch_axis)
    grid = time_grid(plant, 200)
    u_steps = 3.0 * np.sin(2 * np.pi * grid.t[:-1] / grid.t[-1])     # a held, non-trivial control
    tr = g.simulate(plant, u_steps, grid=grid)
    ref_cl = plant.cl_ref
    gust = tabulated_gust(plant, *plant.horizon)

    def rhs(t, y, k):
        G, Gd = gust(t)
        r = plant.terms(y[:3], u_steps[k], G=G, G_dot=Gd)
        return [r.theta_rate, r.theta_dot_rate, r.q_rate, 0.5 * (r.cl - ref_cl) ** 2]

    y = np.concatenate([plant.reference_state, [0.0]])
    for k in range(grid.n_steps):          # one adaptive solve per held value
        sol = solve_ivp(rhs, (grid.t[k], grid.t[k + 1]), y, args=(k,), method="DOP853",
                        rtol=1e-12, atol=1e-14)
        y = sol.y[:, -1]
    np.testing.assert_allclose(tr.states[-1], y[:3], rtol=0, atol=2e-7)
    assert tr.cost == pytest.approx(y[3], rel=3e-7)


def test_grid_has_nodes_at_gust_events_and_right_horizon(params):
    plant = paper_plant(1.0, 3.0)
    grid = time_grid(plant, 1000)
    assert grid.t[0] == 0.0 and grid.t[-1] == pytest.approx(plant.t_exit + 5 * params.tau1)
    assert plant.t_exit == pytest.approx((0.1 + 0.3) / 0.2)
    for e in (0.5, 1.5, 2.0):                            # c/U, W/U, (c+W)/U
        assert np.min(np.abs(grid.t - e)) < 1e-12
    assert grid.n_steps == 1000 and np.all(grid.dt > 0)
    assert np.max(grid.dt) < 2.1 * (grid.t[-1] / 1000)
    with pytest.raises(AttributeError, match="piecewise uniform"):
        grid.h
    assert time_grid(plant, 100, spacing="uniform").h == pytest.approx(grid.t[-1] / 100)
    with pytest.raises(ValueError, match="spacing must be"):
        time_grid(plant, 10, spacing="log")
    with pytest.raises(ValueError, match="n_steps must be an integer >= 2"):
        time_grid(plant, 1)


def test_no_gust_no_control_stays_at_reference():
    plant = g.Plant(g.xu2022())
    tr = g.simulate(plant, n_steps=200)
    np.testing.assert_allclose(tr.states, np.tile(plant.reference_state, (201, 1)), atol=1e-15)
    assert tr.cost == pytest.approx(0.0, abs=1e-28)


def test_paper_fig2_features():
    """Open loop: overshoot in the gust, undershoot after exit, q bunching for GR >= 0.75."""
    out = {}
    for gr in (0.25, 0.5, 0.75, 1.0, 1.25):
        out[gr] = g.simulate(paper_plant(gr, 3.0), n_steps=800)
    for gr, tr in out.items():
        in_gust = tr.t < (0.1 + 0.3) / 0.2
        assert tr.cl[in_gust].max() > 0.39 + 0.5 * gr         # overshoot scales with GR
        assert tr.cl[~in_gust].min() < 0.39 - 0.02 * gr        # undershoot after exit
    late = lambda tr: tr.q[tr.t_star >= 3.0]  # noqa: E731
    spread_high = np.max(np.abs(late(out[0.75]) - late(out[1.25])))
    spread_low = np.max(np.abs(late(out[0.25]) - late(out[0.75])))
    assert spread_high < 0.5 * spread_low


def test_u_steps_validation():
    plant = paper_plant()
    grid = time_grid(plant, 50)
    with pytest.raises(ValueError, match="one value per step"):
        rk4_run(plant, grid, plant.reference_state, u_steps=np.zeros(51))
    with pytest.raises(ValueError, match="finite"):
        rk4_run(plant, grid, plant.reference_state, u_steps=np.full(50, np.nan))


def test_divergence_is_reported_not_nan():
    plant = paper_plant()
    with np.errstate(over="ignore"), pytest.raises(g.errors.SimulationDiverged, match=r"diverged at t = 0 s"):
        g.simulate(plant, lambda t, x: 1e200 * x[1] + 1e300, n_steps=50)
    # Open loop: a command that overflows the pitch angle is a divergence, not a result.
    with pytest.raises(g.errors.SimulationDiverged, match="diverged at t ="):
        g.simulate(plant, np.full(50, 1e300), n_steps=50)


def test_trajectory_json_and_npz_round_trip(tmp_path):
    tr = g.simulate(paper_plant(0.5, 1.0), n_steps=100)
    tr.to_json(tmp_path / "t.json")
    d = json.loads((tmp_path / "t.json").read_text())
    assert set(d) >= {"t", "t_star", "u", "theta", "theta_dot", "q", "cl", "alpha_eff", "cost", "cl_ref",
                      "terminal_error", "meta", "units"}
    assert d["meta"]["params"]["chord"] == 0.1 and d["meta"]["gust"]["profile"] == "sine-squared"
    back = g.Trajectory.from_json(tmp_path / "t.json")
    np.testing.assert_array_equal(back.cl, tr.cl)
    assert back.cost == tr.cost
    tr.to_npz(tmp_path / "t.npz")
    back = g.Trajectory.from_npz(tmp_path / "t.npz")
    np.testing.assert_array_equal(back.q, tr.q)
    assert back.meta["grid"]["n_steps"] == 100


def test_a_step_beyond_rk4_stability_is_refused_naming_the_steps_needed():
    # A 300-chord gust: on 200 graded steps the longest step exceeds 2.785 tau1 (RK4's limit on
    # the q equation); the message says how many steps are needed, and that many run stably.
    plant = paper_plant(0.5, 300.0)
    with pytest.raises(ValueError, match=r"beyond RK4's stability limit 2.785 tau1 = 1.06 s.*use at least (\d+) steps") as info:
        g.simulate(plant, n_steps=200)
    need = int(re.search(r"at least (\d+) steps", str(info.value)).group(1))
    assert 200 < need < 400
    coarse, fine = g.simulate(plant, n_steps=need), g.simulate(plant, n_steps=1000)
    assert coarse.cost == pytest.approx(fine.cost, rel=0.05)
    assert np.all((coarse.q > 0) & (coarse.q <= 1))


def test_non_finite_cost_raises_instead_of_returning():
    with pytest.raises(g.errors.SimulationDiverged, match="cost J = inf"):
        g.simulate(paper_plant(1e300, 3.0), n_steps=100)
    with pytest.raises(g.errors.SimulationDiverged, match="q must stay within"):
        rk4_run(paper_plant(), time_grid(paper_plant(), 100), [0.1, 0.0, 5.0])


@pytest.mark.parametrize("n_steps", [1_000_000_000, 12345678901234567890123, 2.5, True, "many"])
def test_step_counts_are_capped_and_checked_up_front(n_steps):
    with pytest.raises(ValueError, match=r"n_steps must be an integer >= 2 and <= 1e\+06"):
        time_grid(paper_plant(), n_steps)
