"""Tests of the hardware of a run (gustctl.sensors, gustctl.closedloop): the default sample rate,
replayable sampled trajectories, the actuator bound and delay, a truth plant, and timing."""

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import gustctl as g
from gustctl.cli import main
from gustctl.closedloop import simulate_batch, simulate_closed_loop
from gustctl.controllers import Controller, LQRController
from gustctl.plant import mgk_terms
from gustctl.sensors import DEFAULT_SAMPLE_RATE, Actuator, Sensors
from gustctl.simulation import time_grid
from gustctl.trajectory import Trajectory

from test_simulation import tabulated_gust


def plant(gust_ratio=0.5, width_chords=1.0, pitch_axis=0.25, **overrides):
    p = g.xu2022(pitch_axis=pitch_axis, **overrides)
    return g.Plant(p, g.make_gust("sine-squared", gust_ratio=gust_ratio, width=width_chords * p.chord))


def replay(pl, t_switch, u_switch, t_eval, x0=None):
    """Integrate ``pl`` with DOP853 through the held commands; C_L, states and J at ``t_eval``."""
    c = pl.coefficients
    gust = tabulated_gust(pl, t_eval[0], t_eval[-1])
    edges = np.append(t_switch, t_eval[-1])
    x = np.append(pl.reference_state if x0 is None else x0, 0.0)
    cl, states = np.empty(t_eval.size), np.empty((t_eval.size, 3))
    for a, b, u in zip(edges[:-1], edges[1:], u_switch):
        def rhs(t, z, u=u):
            r = mgk_terms(c, z[0], z[1], z[2], u, *gust(t), math)
            return [r.theta_rate, u, r.q_rate, 0.5 * (r.cl - pl.cl_ref) ** 2]
        inside = (t_eval >= a) & (t_eval < b) if b < t_eval[-1] else (t_eval >= a)
        sol = solve_ivp(rhs, (a, b), x, method="DOP853", rtol=1e-11, atol=1e-13, dense_output=True)
        for i in np.flatnonzero(inside):
            z = sol.sol(t_eval[i]) if t_eval[i] < b else sol.y[:, -1]
            states[i] = z[:3]
            cl[i] = mgk_terms(c, z[0], z[1], z[2], u, *gust(t_eval[i]), math).cl
        x = sol.y[:, -1]
    return cl, states, x[3]


class Logger(Controller):
    """A law that logs the applied command it is told about and returns a known sequence."""

    name = "logger"
    description = "logs u_applied_"

    def __init__(self, *, amplitude=3.0):
        self.amplitude = amplitude

    def _reset(self, n_runs):
        self.log_ = []

    def _command(self, t, y):
        self.log_.append(self.u_applied_.copy())
        return np.full(y.shape[0], self.amplitude * math.sin(40.0 * t) + 0.01 * len(self.log_))


def test_default_sample_rate_and_continuous_only_by_name():
    assert Sensors().sample_rate == DEFAULT_SAMPLE_RATE == Sensors(sample_rate=None).sample_rate == 1000.0
    assert Sensors(sample_rate="Continuous").continuous and Sensors(sample_rate="continuous").sample_period is None
    with pytest.raises(ValueError, match="'continuous' takes noise-free sensors"):
        Sensors(noise_cl=0.01, sample_rate="continuous")
    with pytest.raises(ValueError, match="sample_rate must be a number > 0 Hz or 'continuous'"):
        Sensors(sample_rate="fast")
    for kwargs, words in (({"u_max": 0}, "u_max must be > 0 rad/s"), ({"delay_samples": -1}, "delay_samples"),
                          ({"delay_samples": 1.5}, "delay_samples must be an integer")):
        with pytest.raises(ValueError, match=words):
            Actuator(**kwargs)
    pl = plant()
    tr = simulate_closed_loop(pl, "proportional", n_steps=200)
    assert tr.meta["sensors"]["mode"] == "sampled" and tr.meta["sensors"]["sample_rate"] == 1000.0
    assert tr.meta["actuator"]["u_max"] is None and tr.meta["actuator"]["delay_samples"] == 0
    with pytest.raises(ValueError, match="'lqr' has no continuous mode"):
        simulate_closed_loop(pl, "lqr", n_steps=200, sensors=Sensors(sample_rate="continuous"))
    with pytest.raises(ValueError, match="a batch is sampled"):
        simulate_batch(pl, "proportional", 2, n_steps=200, sensors=Sensors(sample_rate="continuous"))
    with pytest.raises(ValueError, match="delay_samples counts samples"):
        simulate_closed_loop(pl, "proportional", n_steps=200, sensors=Sensors(sample_rate="continuous"),
                             actuator=Actuator(delay_samples=1))


def test_sample_instants_do_not_depend_on_the_grid_and_lqr_cost_converges_in_steps():
    pl = plant(1.25, 3.0)
    runs = {n: simulate_closed_loop(pl, "lqr", n_steps=n) for n in (1000, 3000)}
    a, b = runs[1000], runs[3000]
    k = np.arange(a.t_samples.size)
    np.testing.assert_allclose(a.t_samples, k / 1000.0, rtol=0, atol=1e-12)
    assert np.array_equal(a.t_samples, b.t_samples)
    # The check: J within 2 % between 1000 and 3000 steps (it fell as h^2 when the
    # grid step was the sample period).
    assert abs(a.cost - b.cost) < 0.02 * b.cost, (a.cost, b.cost)


def test_noisy_sampled_run_replays_with_an_independent_integrator():
    pl = plant(0.5, 1.0)
    grid = time_grid(pl, 150)                       # graded: the samples fall between its nodes
    sensors = Sensors(noise_cl=0.01, noise_theta=1e-4, noise_theta_dot=1e-3, sample_rate=150.0, seed=4)
    tr = simulate_closed_loop(pl, "lqr", grid, sensors=sensors, actuator=Actuator(u_max=4.0, delay_samples=1))
    back = Trajectory.from_dict(json.loads(json.dumps(tr.to_dict())))
    assert back.u_interpolation == "previous" and back.sampled
    t_s, u_s = back.applied_control()
    assert np.max(np.abs(u_s)) <= 4.0 and u_s[0] == 0.0
    assert not set(np.round(t_s, 9)) <= set(np.round(tr.t, 9))    # switches between the nodes
    cl, states, cost = replay(pl, t_s, u_s, tr.t)
    assert np.max(np.abs(cl - tr.cl)) < 1e-6
    assert np.max(np.abs(states - tr.states)) < 1e-7 and cost == pytest.approx(tr.cost, rel=1e-5)
    # What u on the grid alone would give (the old record): far off, so the test can fail.
    cl_grid, _, _ = replay(pl, tr.t[:-1], tr.u[:-1], tr.t)
    assert np.max(np.abs(cl_grid - tr.cl)) > 1e-4


@pytest.mark.parametrize("spec", ["proportional:gain=500", "lqr"])
def test_commands_saturate_and_the_controller_knows_the_applied_command(spec):
    pl = plant(1.0, 1.0)
    grid = time_grid(pl, 200)
    sensors = Sensors(noise_cl=0.005, sample_rate=400.0, seed=1)
    free = simulate_closed_loop(pl, spec, grid, sensors=sensors)
    u_max = 0.8 * float(np.max(np.abs(free.u_samples)))
    tr = simulate_closed_loop(pl, spec, grid, sensors=sensors, actuator=Actuator(u_max=u_max))
    assert np.max(np.abs(tr.u)) <= u_max and np.max(np.abs(tr.u_samples)) <= u_max
    assert tr.meta["actuator"]["saturated_commands"] > 0 and np.isfinite(tr.cost)
    b = simulate_batch(pl, spec, [1, 2], grid, sensors=sensors, actuator=Actuator(u_max=u_max))
    assert np.nanmax(np.abs(b.u)) <= u_max and np.max(np.abs(b.u_samples)) <= u_max
    np.testing.assert_allclose(b.u_samples[0], tr.u_samples, rtol=0, atol=1e-9)
    # The bound costs lift regulation (the wing cannot pull out of a dive as fast), but the
    # loop stays sane.
    assert free.cost < tr.cost < 100 * free.cost


def test_delay_applies_each_command_d_samples_later_and_the_law_is_told():
    pl = plant()
    grid = time_grid(pl, 100)
    d = 3
    ctrl = Logger()
    tr = simulate_closed_loop(pl, ctrl, grid, sensors=Sensors(sample_rate=50.0),
                              actuator=Actuator(u_max=2.5, delay_samples=d))
    computed = np.array([3.0 * math.sin(40.0 * t) + 0.01 * (j + 1) for j, t in enumerate(tr.t_samples)])
    expected = np.clip(np.concatenate([np.zeros(d), computed[:-d]]), -2.5, 2.5)
    np.testing.assert_allclose(tr.u_samples, expected, rtol=0, atol=1e-12)
    # At each sample the law is told the command applied over the last period.
    told = np.array([u[0] for u in ctrl.log_])
    np.testing.assert_allclose(told, np.concatenate([[0.0], expected[:-1]]), rtol=0, atol=1e-12)
    assert tr.meta["actuator"]["delay_s"] == pytest.approx(d / 50.0)


def test_lqr_estimator_is_fed_the_applied_delayed_command():
    pl = plant()
    grid = time_grid(pl, 100)

    class Probe(LQRController):
        name = "probe"

        def _command(self, t, y):
            self.log_ = getattr(self, "log_", []) + [float(self.u_applied_[0])]
            return super()._command(t, y)

    ctrl = Probe()
    tr = simulate_closed_loop(pl, ctrl, grid, sensors=Sensors(sample_rate=200.0),
                              actuator=Actuator(u_max=1.0, delay_samples=2))
    np.testing.assert_allclose(ctrl.log_[-tr.t_samples.size:], np.concatenate([[0.0], tr.u_samples[:-1]]),
                               rtol=0, atol=1e-12)
    assert np.isfinite(tr.cost) and np.max(np.abs(tr.u_samples)) <= 1.0


def test_proportional_designed_on_the_preset_matches_an_independent_run_on_the_truth():
    design = plant(0.5, 1.0)
    truth = plant(0.5, 1.0, tau1=0.30, tau2=0.14)
    grid = time_grid(design, 200)
    K, rate = 100.0, 100.0
    tr = simulate_closed_loop(design, f"proportional:gain={K}", grid, sensors=Sensors(sample_rate=rate),
                              truth=truth)
    assert tr.meta["truth"]["overrides"] == {"tau1": 0.30, "tau2": 0.14}
    assert tr.t[-1] == design.horizon[1] != truth.horizon[1]        # the design's time window
    # Independent: solve_ivp on the truth, the solved sampled law (design D, the held command).
    D, ref = design.params.added_mass_gain, design.cl_ref
    c = truth.coefficients
    gust = tabulated_gust(truth, 0.0, grid.t[-1])
    t_s = np.arange(int(np.ceil(grid.t[-1] * rate - 1e-9))) / rate
    x, u_prev, u_ref, cost = np.append(truth.reference_state, 0.0), 0.0, [], 0.0
    edges = np.append(t_s, grid.t[-1])
    for a, b in zip(edges[:-1], edges[1:]):
        cl_meas = mgk_terms(c, x[0], x[1], x[2], u_prev, *gust(a), math).cl
        u = -K * (cl_meas - D * u_prev - ref) / (1.0 + K * D)

        def rhs(t, z, u=u):
            r = mgk_terms(c, z[0], z[1], z[2], u, *gust(t), math)
            return [r.theta_rate, u, r.q_rate, 0.5 * (r.cl - ref) ** 2]
        x = solve_ivp(rhs, (a, b), x, method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1]
        u_ref.append(u)
        u_prev = u
    u_ref = np.array(u_ref)
    # The issue asks for u within 1 %, C_L within 1e-3, J within 2 %; measured: 3e-8, 6e-9, 4e-5.
    assert np.max(np.abs(tr.u_samples - u_ref)) < 1e-4 * np.max(np.abs(u_ref))
    cl_ref_run, _, cost_ref = replay(truth, t_s, u_ref, tr.t)
    assert np.max(np.abs(tr.cl - cl_ref_run)) < 1e-6
    assert tr.cost == pytest.approx(cost_ref, rel=1e-3) and cost_ref == pytest.approx(x[3], rel=1e-6)
    # The truth matters: the same law on the design model misses the truth's commands by 2 %.
    own = simulate_closed_loop(design, f"proportional:gain={K}", grid, sensors=Sensors(sample_rate=rate))
    assert np.max(np.abs(own.u_samples - u_ref)) > 0.01 * np.max(np.abs(u_ref))


def test_open_loop_plan_is_made_on_the_design_model_and_played_on_the_truth():
    design = plant(0.5, 1.0)
    truth = plant(0.5, 1.0, tau1=0.30, tau2=0.14)
    grid = time_grid(design, 120, spacing="uniform")
    on_design = simulate_closed_loop(design, "optimal", grid)
    on_truth = simulate_closed_loop(design, "optimal", grid, truth=truth)
    np.testing.assert_array_equal(on_design.u, on_truth.u)
    assert np.max(np.abs(on_truth.cl - on_design.cl)) > 1e-3 and on_truth.cost != on_design.cost
    with pytest.raises(ValueError, match="same gust"):
        simulate_closed_loop(design, "proportional", grid, truth=plant(0.75, 1.0))
    with pytest.raises(ValueError, match="cl_ref"):
        simulate_closed_loop(design, "proportional", grid, truth=plant(0.5, 1.0, cl_ref=0.5))


def test_every_run_reports_its_command_times():
    pl = plant()
    grid = time_grid(pl, 100)
    for sensors, spec in ((Sensors(sample_rate=100.0), "lqr"), (Sensors(sample_rate="continuous"), "proportional"),
                          (Sensors(), "optimal")):
        tr = simulate_closed_loop(pl, spec, grid, sensors=sensors)
        t = tr.to_dict()["timing"]
        assert 0 < t["command_median_s"] <= t["command_max_s"] < 1.0 and t["samples"] > 50, (spec, t)
    b = simulate_batch(pl, "lqr", 4, grid, sensors=Sensors(sample_rate=100.0))
    assert b.timing["runs"] == 4 and b.timing["samples"] == b.t_samples.size
    assert b.trajectory(2).timing == b.timing


def test_cli_hardware_options_reach_the_trajectory(tmp_path):
    path = tmp_path / "run.json"
    assert main(["simulate", "--steps", "150", "--gust-width", "1", "--controller", "lqr", "--noise-cl", "0.01",
                 "--sample-rate", "200", "--u-max", "3", "--delay-samples", "1", "--truth", "tau1=0.30,tau2=0.14",
                 "--json", str(path)]) == 0
    d = json.loads(path.read_text())
    assert d["meta"]["sensors"]["sample_rate"] == 200.0 and d["meta"]["actuator"]["u_max"] == 3.0
    assert d["meta"]["actuator"]["delay_samples"] == 1 and d["meta"]["truth"]["overrides"] == {"tau1": 0.3, "tau2": 0.14}
    assert d["u_interpolation"] == "previous" and "u_samples" in d["units"] and max(map(abs, d["u_samples"])) <= 3
    assert set(d["timing"]) >= {"command_median_s", "command_max_s", "samples"}


def test_lqr_compensates_an_actuator_delay_with_the_commands_in_flight():
    pl = plant(0.5, 1.0)
    grid = time_grid(pl, 100)
    delayed = Actuator(delay_samples=5)
    base = simulate_closed_loop(pl, "lqr", grid).cost
    with_prediction = simulate_closed_loop(pl, "lqr", grid, actuator=delayed).cost

    class Uncompensated(LQRController):
        name = "uncompensated"
        delay_compensation = False

    without = simulate_closed_loop(pl, Uncompensated(), grid, actuator=delayed).cost
    assert base < with_prediction < 5 * base and without > 10 * with_prediction, (base, with_prediction, without)
    line = Actuator(u_max=1.0, delay_samples=2).line(1)
    assert [float(line.push(np.array([v]))[0]) for v in (3.0, -0.5, 0.2)] == [0.0, 0.0, 1.0]
    assert [float(u[0]) for u in line.in_flight()] == [-0.5, 0.2]


def test_batch_rows_equal_single_runs_with_delay_bound_and_truth():
    design = plant(0.75, 1.0)
    truth = plant(0.75, 1.0, tau1=0.30, tau2=0.14)
    grid = time_grid(design, 100)
    sensors = Sensors(noise_cl=0.01, noise_theta=1e-4, sample_rate=250.0)
    hardware = {"actuator": Actuator(u_max=3.0, delay_samples=2), "truth": truth}
    b = simulate_batch(design, "lqr", [3, 8], grid, sensors=sensors, **hardware)
    for i, seed in enumerate([3, 8]):
        tr = simulate_closed_loop(design, "lqr", grid, sensors=sensors.replace(seed=seed), **hardware)
        np.testing.assert_allclose(b.u_samples[i], tr.u_samples, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.cl[i], tr.cl, rtol=0, atol=1e-11)
        assert b.cost[i] == pytest.approx(tr.cost, rel=1e-9)
    assert b.meta["truth"]["overrides"] == {"tau1": 0.30, "tau2": 0.14} and b.plant is truth
    assert b.trajectory(1).meta["actuator"]["delay_samples"] == 2
