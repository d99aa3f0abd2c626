"""The actuator's two effects, a first-order lag and a rate limit, through every layer that models it.

The simulation against scipy's adaptive integrator (commands replayed through an independent
plant with the stated actuator), the actuator line's order of effects, the optimum's derivatives
with the lag's fourth state against finite differences, the optimum against the independent
CasADi + IPOPT reference quoted in issue 19 (``benchmarks/bench_constraints.py`` reproduces it),
and the controllers' models of the lag.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import gustctl as g
from gustctl.closedloop import simulate_closed_loop
from gustctl.optimal import DiscreteProblem, RateLimit, solve_optimal
from gustctl.optimal.problem import sampled_grid
from gustctl.plant import mgk_terms
from gustctl.sensors import Actuator, Sensors
from gustctl.trajectory import Trajectory


@pytest.fixture(scope="module")
def case():
    plant = g.case_plant(0.5, 3.0)
    return plant, g.time_grid(plant, 300)


def replay_lift(plant, tr, tau):
    """C_L at the trajectory's nodes from its recorded commands (``u_samples``, held), through the
    lag ``a' = (u - a) / tau`` (``None``: none), integrated by ``solve_ivp`` (DOP853, rtol 1e-12)."""
    c = plant.coefficients
    edges = np.r_[tr.t_samples, tr.t[-1]]

    def rhs(t, x, u):
        G, Gd = plant.gust_averages(t)
        a = u if tau is None else x[3]
        r = mgk_terms(c, x[0], x[1], x[2], a, float(G), float(Gd), np)
        return [r.theta_rate, a, r.q_rate, 0.0 if tau is None else (u - a) / tau]

    x = np.r_[plant.reference_state, 0.0]
    cl = np.full(tr.t.size, np.nan)
    for j, u in enumerate(tr.u_samples):
        sol = solve_ivp(rhs, (edges[j], edges[j + 1]), x, args=(u,), method="DOP853", rtol=1e-12, atol=1e-14,
                        dense_output=True)
        at = np.flatnonzero((tr.t >= edges[j]) & (tr.t < edges[j + 1]))
        for k in at:
            X = sol.sol(tr.t[k])
            G, Gd = plant.gust_averages(tr.t[k])
            cl[k] = mgk_terms(c, *X[:3], u if tau is None else X[3], float(G), float(Gd), np).cl
        x = sol.y[:, -1]
    G, Gd = plant.gust_averages(tr.t[-1])
    cl[-1] = mgk_terms(c, *x[:3], tr.u_samples[-1] if tau is None else x[3], float(G), float(Gd), np).cl
    return cl


HARDWARE = Actuator(u_max=1.5, delay_samples=1, u_rate_max=8.0, actuator_tau=0.02)


@pytest.mark.parametrize("name", ["proportional", "lqr", "tvlqr"])
def test_recorded_commands_replayed_through_an_independent_plant_give_the_lift(case, name):
    plant, grid = case
    rate = 100.0
    tr = simulate_closed_loop(plant, name, grid, sensors=Sensors(sample_rate=rate), actuator=HARDWARE)
    cl = replay_lift(plant, tr, HARDWARE.actuator_tau)
    assert np.max(np.abs(cl - tr.cl)) < 1e-6
    u = tr.u_samples
    T = 1.0 / rate
    assert np.max(np.abs(u)) <= HARDWARE.u_max * (1 + 1e-15)
    assert np.max(np.abs(np.diff(np.r_[0.0, u]))) <= HARDWARE.u_rate_max * T * (1 + 1e-12)
    assert tr.meta["actuator"]["rate_limited_commands"] > 0          # the limit was exercised
    assert np.all(u[:1] == 0.0)                                       # one sample of delay: 0 first
    assert tr.a is not None and tr.a[0] == 0.0                        # the lag starts at rest


def test_the_simulation_integrates_the_lag_as_scipy_does(case):
    plant, _ = case
    grid = g.time_grid(plant, 40)               # long steps: the simulation splits them for the lag
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, grid.n_steps)
    tau = 0.03
    run = g.simulate(plant, u, grid=grid, actuator_tau=tau)
    c = plant.coefficients

    def rhs(t, x):
        k = min(np.searchsorted(grid.t, t, side="right") - 1, grid.n_steps - 1)
        G, Gd = plant.gust_averages(t)
        r = mgk_terms(c, x[0], x[1], x[2], x[3], float(G), float(Gd), np)
        return [r.theta_rate, x[3], r.q_rate, (u[k] - x[3]) / tau]

    x = np.r_[plant.reference_state, 0.0]
    err = 0.0
    for k in range(grid.n_steps):
        x = solve_ivp(rhs, (grid.t[k], grid.t[k + 1]), x, method="DOP853", rtol=1e-11, atol=1e-13).y[:, -1]
        err = max(err, abs(x[3] - run.a[k + 1]), abs(x[0] - run.theta[k + 1]))
    assert err < 2e-7           # RK4 at h <= tau / 4 (LAG_STEP_FRACTION)


def test_the_actuator_line_delays_then_limits_the_rate_then_saturates():
    act = Actuator(u_max=1.0, delay_samples=2, u_rate_max=10.0)
    line = act.line(1, period=0.05)                      # at most 0.5 per sample
    pushed = [3.0, -3.0, 0.2, 0.2, 0.2, 0.2]
    applied, predicted = [], []
    for v in pushed:
        predicted.append([float(w[0]) for w in line.in_flight()])
        applied.append(float(line.push([v])[0]))
    assert applied == [0.0, 0.0, 0.5, 0.0, 0.2, 0.2]
    # in_flight() is what the actuator then applies, in order
    assert predicted[2] == [0.5, 0.0] and predicted[3] == [0.0, 0.2]
    assert line.rate_limited == 2 and line.saturated == 2
    with pytest.raises(ValueError, match="u_rate_max must be > 0 rad/s\\^3"):
        Actuator(u_rate_max=0.0)
    with pytest.raises(ValueError, match="actuator_tau must be > 0 s"):
        Actuator(actuator_tau=-1.0)
    with pytest.raises(ValueError, match="needs the period"):
        act.line(1)


@pytest.mark.parametrize("interp", ["previous", "linear"])
def test_lag_state_derivatives_match_finite_differences(case, interp):
    plant, grid = case
    if interp == "previous":
        grid, sample = sampled_grid(plant, grid, 100.0)
    else:
        sample = None
    P = DiscreteProblem(plant, grid, u_interpolation=interp, sample=sample, actuator_tau=0.02)
    assert P.nx == 4
    rng = np.random.default_rng(1)
    p = rng.standard_normal(P.n_controls)
    d = P.derivatives(P.rollout(p))
    _, grad = P.costates(d)
    infl = P.influence(d)
    for j in rng.choice(P.n_controls, 5, replace=False):
        e = np.zeros(P.n_controls)
        e[j] = 1e-4

        def central(h):
            return ((P.rollout(p + h * e / 1e-4).cost - P.rollout(p - h * e / 1e-4).cost) / (2 * h),
                    (P.psi(P.rollout(p + h * e / 1e-4)) - P.psi(P.rollout(p - h * e / 1e-4))) / (2 * h))

        (j1, s1), (j2, s2) = central(1e-4), central(2e-4)
        assert abs((4 * j1 - j2) / 3 - grad[j]) <= 1e-7 * np.max(np.abs(grad))
        assert np.max(np.abs(s1 - infl[j])) < 1e-9          # psi is affine in p: exact
    # x0 with the applied acceleration, refused with the wrong size
    with pytest.raises(ValueError, match=r"x0 must be 4 finite values"):
        DiscreteProblem(plant, grid, u_interpolation=interp, sample=sample, actuator_tau=0.02, x0=[0.0, 0.0])


def test_the_optimum_with_a_lag_matches_the_independent_reference():
    """Issue 19's CasADi + IPOPT figures (GR 1.25, W 3c, held at 500 Hz): 5.2817e-5 s with a
    0.02 s lag, 9.880e-2 s with it and |u| <= 2 (bench_constraints.py: 5.281672e-5, 9.879601e-2)."""
    plant = g.case_plant(1.25, 3.0)
    grid = g.time_grid(plant, 400)
    lag = solve_optimal(plant, grid, sample_rate=500.0, actuator_tau=0.02)
    free = solve_optimal(plant, grid, sample_rate=500.0)
    bound = solve_optimal(plant, grid, sample_rate=500.0, actuator_tau=0.02, u_max=2.0)
    assert lag.converged and bound.converged
    assert abs(lag.cost / 5.281672e-5 - 1) < 1e-6
    assert abs(bound.cost / 9.879601e-2 - 1) < 1e-6
    assert lag.cost < free.cost                     # the lag smooths the held command's ripple
    assert np.max(np.abs(bound.u)) <= 2.0 * (1 + 1e-12)
    # the lag vanishes: the lag-free optimum, the gap halving with the lag (at 50 Hz, where a lag
    # of a few percent of the period already smooths the held command's ripple by 5 to 10 %)
    coarse = g.time_grid(plant, 200)
    base = solve_optimal(plant, coarse, sample_rate=50.0).cost
    gaps = [solve_optimal(plant, coarse, sample_rate=50.0, actuator_tau=tau).cost / base - 1 for tau in (1e-3, 5e-4)]
    assert -0.06 < gaps[1] < 0 and 1.6 < gaps[0] / gaps[1] < 2.2, gaps
    assert lag.trajectory.a is not None and lag.trajectory.meta["problem"]["actuator_tau"] == 0.02


def test_a_binding_rate_limit_is_met_exactly_and_costs(case):
    plant, grid = case
    free = solve_optimal(plant, grid, sample_rate=100.0)
    limited = solve_optimal(plant, grid, sample_rate=100.0, u_rate_max=2.0)
    du = np.abs(np.diff(np.r_[0.0, limited.u])) * 100.0
    assert limited.converged and du.max() <= 2.0 * (1 + 1e-9) and du.max() > 2.0 * (1 - 1e-9)
    assert limited.cost > free.cost
    # from a command already applied: the first row compares with it
    P = DiscreteProblem(plant, sampled_grid(plant, grid, 100.0)[0], u_interpolation="previous",
                        sample=sampled_grid(plant, grid, 100.0)[1], constraints=[RateLimit(2.0, u_prev=0.5)])
    fam = P.family_index("u_rate_max")
    rows = np.flatnonzero(P.row_family == fam)
    assert P.rows.lo[rows[0]] == pytest.approx(0.5 - 0.02) and P.rows.hi[rows[0]] == pytest.approx(0.5 + 0.02)


def test_the_optimal_planner_meets_the_actuator_so_it_applies_the_plan_unchanged(case):
    plant, grid = case
    act = Actuator(u_max=1.0, u_rate_max=5.0, actuator_tau=0.02)
    tr = simulate_closed_loop(plant, "optimal", grid, actuator=act)
    assert tr.meta["actuator"]["saturated_commands"] == 0
    assert tr.meta["actuator"]["rate_limited_commands"] == 0
    direct = solve_optimal(plant, grid, u_interpolation="previous", u_max=1.0, u_rate_max=5.0, actuator_tau=0.02)
    assert tr.cost == pytest.approx(direct.cost, rel=1e-12)


def test_a_vanishing_lag_gives_the_lag_free_proportional_loop(case):
    plant, grid = case
    base = simulate_closed_loop(plant, "proportional", grid, sensors=Sensors(sample_rate=100.0)).cost
    gaps = [simulate_closed_loop(plant, "proportional", grid, sensors=Sensors(sample_rate=100.0),
                                 actuator=Actuator(actuator_tau=tau)).cost / base - 1 for tau in (4e-4, 2e-4)]
    assert abs(gaps[1]) < 0.03 and 1.6 < gaps[0] / gaps[1] < 2.4, gaps


def test_lqr_designs_a_lag_on_the_integrated_stage_cost_continuously_in_tau(case):
    """With a lag the stage cost is integrated over the period (``_integrated_cost``); it does not
    overflow for a lag far shorter than the period, and the design tends to a limit as tau -> 0."""
    from gustctl.controllers.lqr import LQRController

    plant, grid = case
    gains = []
    for tau in (1e-3, 1e-5, 1e-7):
        c = LQRController().setup(plant, grid, Sensors(sample_rate=100.0), Actuator(actuator_tau=tau))
        assert np.all(np.isfinite(c.gain_)) and np.all(np.abs(c.closed_loop_poles_) < 1)
        gains.append(np.delete(c.gain_, 3))
    assert np.max(np.abs(gains[2] - gains[1])) < 1e-2 * np.max(np.abs(gains[2]))
    with pytest.raises(ValueError, match="actuator_tau = 1e-07 s needs integration steps"):
        simulate_closed_loop(plant, "lqr", grid, sensors=Sensors(sample_rate=100.0),
                             actuator=Actuator(actuator_tau=1e-7))


def test_the_trajectory_records_commands_and_the_applied_acceleration(case, tmp_path):
    plant, grid = case
    tr = simulate_closed_loop(plant, "proportional", grid, sensors=Sensors(sample_rate=100.0),
                              actuator=Actuator(actuator_tau=0.02))
    d = tr.to_dict()
    assert "a" in d and "u_samples" in d
    assert "lag" in d["units"]["a"] and "lag" in d["units"]["u_samples"]
    path = tmp_path / "t.json"
    tr.to_json(path)
    back = Trajectory.from_dict(json.loads(path.read_text()))
    assert np.array_equal(back.a, tr.a) and np.array_equal(back.u_samples, tr.u_samples)
    assert not np.allclose(tr.a, tr.u)         # the wing feels the lagged command
