"""The finite-horizon, time-varying LQR (``tvlqr``): terminal tolerance, J against J*, gains, batches."""

import numpy as np
import pytest

import gustctl as g
from gustctl.closedloop import simulate_batch, simulate_closed_loop
from gustctl.controllers import BUILTINS, LQRController, TVLQRController, make_controller
from gustctl.optimal import Terminal
from gustctl.sensors import Sensors
from gustctl.simulation import time_grid
from gustctl.testing import check_controller

#: Paper cases (docs/problem.md, "The paper's cases"): GR, W [chords], sample rate [Hz]; x_C = 0.25c.
CASES = [(0.25, 1.0, 1000.0), (1.25, 1.0, 200.0), (0.75, 3.0, 200.0), (1.25, 5.0, 200.0)]


def paper_case(gust_ratio, width, rate):
    """Plant, a uniform grid with one step per sample period, and noise-free sampled sensors.

    One step per sample makes the law's held command a control of the discrete problem that
    ``solve_optimal`` solves on the same grid, so ``J >= J*`` holds up to the terminal slack.
    """
    plant = g.case_plant(gust_ratio, width, 0.25)
    tf = plant.horizon[1]
    n = int(round(tf * rate))
    return plant, time_grid(plant, n, spacing="uniform"), Sensors(sample_rate=n / tf)


def terminal_error(plant, traj):
    return abs(traj.theta[-1] - plant.params.theta_ref), abs(traj.theta_dot[-1])


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"GR{c[0]}-W{c[1]:g}c-{c[2]:g}Hz")
def run(request):
    plant, grid, sensors = paper_case(*request.param)
    ctrl = TVLQRController()
    tv = simulate_closed_loop(plant, ctrl, grid, sensors=sensors)
    lqr = simulate_closed_loop(plant, "lqr", grid, sensors=sensors)
    # J* converged far below the paper's 5e-8 stopping tolerance: at 5e-8 it is up to 5e-4 of
    # J* too high on these cases, more than the terminal slack measured below.
    # The matched problem: the control held over each step (one step per sample period here).
    opt = g.solve_optimal(plant, grid, tol=1e-11, u_interpolation="previous")
    return plant, grid, ctrl, tv, lqr, opt


def test_tvlqr_conforms_and_is_registered():
    check_controller(TVLQRController)
    assert BUILTINS["tvlqr"] is TVLQRController
    c = make_controller("tvlqr:terminal_tol=1e-5,terminal_rate_tol=2e-4")
    assert (c.terminal_tol, c.terminal_rate_tol) == (1e-5, 2e-4)
    rows = {r.name: r for r in TVLQRController.describe_settings()}
    assert set(LQRController.setting_names()) < set(rows)           # lqr's stage cost, same names
    assert (rows["terminal_tol"].unit, rows["terminal_tol"].allowed) == ("rad", "> 0")
    assert (rows["terminal_rate_tol"].unit, rows["terminal_rate_tol"].allowed) == ("rad/s", "> 0")
    for r in rows.values():
        assert r.description and r.allowed and (r.unit or r.name in ("disturbance", "estimator")), r
    for bad in ("terminal_tol=0", "terminal_rate_tol=-1", "terminal_margin=0.5", "max_doublings=1.5"):
        with pytest.raises(ValueError, match=bad.split("=")[0]):
            make_controller(f"tvlqr:{bad}")


def test_terminal_tolerance_met_where_infinite_horizon_lqr_misses_it(run):
    plant, _, ctrl, tv, lqr, _ = run
    tol = np.array([ctrl.terminal_tol, ctrl.terminal_rate_tol])
    assert np.all(terminal_error(plant, tv) <= tol)
    # Even within tol / terminal_margin, the share the design keeps for the nonlinear plant.
    assert np.all(terminal_error(plant, tv) <= tol / ctrl.terminal_margin)
    # The test has teeth: the infinite-horizon lqr ends mrad away (0.6-2.5 mrad on these cases).
    assert abs(lqr.theta[-1] - plant.params.theta_ref) > 5 * ctrl.terminal_tol


def test_cost_is_not_below_the_fixed_terminal_optimum(run):
    plant, grid, _, tv, lqr, opt = run
    j_star = opt.cost
    # The matched bound: the optimum on the same grid ending where the tvlqr run ended. The
    # held command is one of its controls, so J >= J_matched up to the solver's tolerance.
    end = Terminal.target(tv.theta[-1] - plant.params.theta_ref, tv.theta_dot[-1])
    matched = g.solve_optimal(plant, grid, tol=1e-11, u_interpolation="previous", terminal=end, u0=opt.u)
    j_matched = matched.cost
    assert matched.converged
    assert tv.cost >= j_matched * (1 - 1e-9)
    # The slack of ending within the tolerance instead of exactly at theta_ref: measured at most
    # 2e-5 of J* on these cases (terminal errors ~1e-8 rad, ~1e-7 rad/s), so J/J* >= 1 - 1e-4
    # is what "not below the optimum" means here. The full tolerance box would allow far more
    # (dJ*/dtheta_f ~ 0.03 s/rad: 1e-4 rad is ~10 % of J* at GR 0.75, W 3c).
    assert abs(j_star - j_matched) <= 1e-4 * j_star
    ratio = tv.cost / j_star
    assert 1 - 1e-4 <= ratio < 1.7
    # The unfair comparison this law fixes: lqr misses tf's terminal state and scores below J*.
    assert lqr.cost < j_star


def test_gains_vary_near_tf_and_converge_to_lqr_far_from_it(run):
    plant, grid, ctrl, *_ = run
    lqr = lqr_of(ctrl).setup(plant, grid, ctrl.sensors_)
    np.testing.assert_allclose(ctrl.gain_infinite_, lqr.gain_, rtol=0, atol=0)
    scale = np.abs(lqr.gain_).max()
    assert np.abs(ctrl.gains_[0] - lqr.gain_).max() < 1e-4 * scale
    assert ctrl.gains_.shape == (ctrl.sample_times_.size, lqr.gain_.size)
    # Within a convective time of tf the terminal weights take over the pitch gains.
    assert np.abs(ctrl.gains_[-2, :2]).max() > 10 * np.abs(lqr.gain_[:2]).max()


def lqr_of(ctrl):
    """The infinite-horizon lqr with the same stage cost, model and estimator settings."""
    shared = LQRController.setting_names()
    return LQRController(**{k: v for k, v in ctrl.get_settings().items() if k in shared})


def test_command_uses_the_gain_of_its_sample():
    plant, grid, sensors = paper_case(0.5, 1.0, 200.0)
    ctrl = TVLQRController().setup(plant, grid, sensors)
    lqr = lqr_of(ctrl).setup(plant, grid, sensors)
    y = np.array([[plant.cl_ref + 0.01, plant.params.theta_ref + 1e-3, 0.0]])
    commands = []
    for k in (0, 300, ctrl.sample_times_.size - 3):
        ctrl.reset(1)
        u = ctrl.command(ctrl.sample_times_[k], y)
        assert np.array_equal(ctrl.gain_, ctrl.gains_[k])
        # lqr's estimator step with this sample's gain gives the same command.
        lqr.reset(1)
        lqr.gain_ = ctrl.gains_[k]
        assert np.array_equal(u, lqr.command(ctrl.sample_times_[k], y))
        commands.append(float(u[0]))
    assert abs(commands[2]) > 10 * abs(commands[0])       # near tf the terminal weights dominate


def test_tighter_tolerance_weights_the_terminal_state_more_and_an_unmeetable_one_is_refused():
    plant, grid, sensors = paper_case(0.5, 1.0, 100.0)
    loose, tight = (TVLQRController(terminal_tol=tol, terminal_rate_tol=10 * tol).setup(plant, grid, sensors)
                    for tol in (1e-3, 1e-6))
    assert np.all(tight.terminal_weights_ > 100 * loose.terminal_weights_)
    assert np.all(tight.predicted_miss_ <= np.array([1e-6, 1e-5]) / tight.terminal_margin)
    with pytest.raises(ValueError, match="terminal tolerance .* not met"):
        TVLQRController(max_doublings=0).setup(plant, grid, sensors)


def test_batch_runs_equal_single_runs():
    plant, grid, sensors = paper_case(1.0, 1.0, 100.0)
    noisy = Sensors(noise_cl=0.005, noise_theta=1e-4, noise_theta_dot=1e-3, sample_rate=sensors.sample_rate)
    seeds = [4, 11]
    batch = simulate_batch(plant, "tvlqr", seeds, grid, sensors=noisy)
    for i, seed in enumerate(seeds):
        single = simulate_closed_loop(plant, "tvlqr", grid, sensors=noisy.replace(seed=seed))
        np.testing.assert_allclose(batch.u[i], single.u, rtol=1e-12, atol=1e-12)
        assert batch.cost[i] == pytest.approx(single.cost, rel=1e-12)
    assert not np.allclose(batch.u[0], batch.u[1])
