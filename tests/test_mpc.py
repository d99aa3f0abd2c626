"""The gust-preview MPC: it reproduces the optimum it should, preview helps, the bound holds."""

import numpy as np
import pytest

import gustctl as g
from gustctl.controllers import MPCController, make_controller
from gustctl.optimal import Terminal
from gustctl.sensors import Actuator, Sensors
from gustctl.study.scoring import GAP_TOL       # the bound's own solver tolerance: 1e-6 of J


def _matched_bound(plant, grid, traj, rate, u_max):
    """The sampled optimum with the run's hardware and the run's end state as terminal target."""
    e = traj.terminal_error
    return g.solve_optimal(plant, grid, sample_rate=rate, u_max=u_max,
                           terminal=Terminal.target(float(e[0]), float(e[1]))).cost


def _run(plant, grid, spec, rate, u_max=None, **kw):
    return g.simulate_closed_loop(plant, spec, grid=grid, sensors=Sensors(sample_rate=rate, **kw),
                                  actuator=Actuator(u_max=u_max))


@pytest.mark.parametrize("u_max", [None, 3.0])
def test_full_preview_reproduces_the_sampled_optimum(u_max):
    plant = g.case_plant(gust_ratio=1.0, gust_width=1.0)
    grid = g.time_grid(plant, 600)
    rate = 200.0
    traj = _run(plant, grid, "mpc:preview=20", rate, u_max)
    fixed = g.solve_optimal(plant, grid, sample_rate=rate, u_max=u_max)       # the paper's end, same hardware
    bound = _matched_bound(plant, grid, traj, rate, u_max)
    assert np.all(np.abs(traj.terminal_error) < 1e-6)                        # the fixed end is enforced
    assert bound <= traj.cost * (1 + GAP_TOL)                                 # a bound bounds
    assert traj.cost == pytest.approx(fixed.cost, rel=0.01)                   # and is reproduced
    assert traj.cost == pytest.approx(bound, rel=0.01)
    if u_max is not None:
        assert np.max(np.abs(traj.u)) <= u_max * (1 + 1e-12)
        assert np.max(np.abs(fixed.trajectory.u)) == pytest.approx(u_max)     # the bound is active


def test_noisy_probe_and_sensors_are_seeded_and_bounded():
    plant = g.case_plant(gust_ratio=1.0, gust_width=1.0)
    grid = g.time_grid(plant, 300)
    rate = 100.0                                        # 10 ms: two model steps per sample
    spec = "mpc:preview=1,probe_noise=0.05"
    a = _run(plant, grid, spec, rate, noise_cl=0.01, seed=3)
    b = _run(plant, grid, spec, rate, noise_cl=0.01, seed=3)
    c = _run(plant, grid, spec, rate, noise_cl=0.01, seed=4)
    assert np.isfinite(a.cost) and a.cost == b.cost and a.cost != c.cost
    assert _matched_bound(plant, grid, a, rate, None) <= a.cost * (1 + GAP_TOL)
    clean = _run(plant, grid, "mpc:preview=1", rate)
    assert a.cost > clean.cost


def test_batch_rows_equal_single_runs_with_their_seeds():
    plant = g.case_plant(gust_ratio=1.0, gust_width=1.0)
    grid = g.time_grid(plant, 300)
    sensors = Sensors(sample_rate=100.0, noise_cl=0.01)
    spec = "mpc:preview=0.5,probe_noise=0.1"
    batch = g.simulate_batch(plant, spec, seeds=[5, 6], grid=grid, sensors=sensors)
    for i, seed in enumerate((5, 6)):
        one = g.simulate_closed_loop(plant, spec, grid=grid, sensors=sensors.replace(seed=seed))
        assert batch.cost[i] == pytest.approx(one.cost, rel=1e-9)


def test_delay_and_a_finite_horizon():
    plant = g.case_plant(gust_ratio=1.0, gust_width=1.0)
    grid = g.time_grid(plant, 300)
    rate, u_max = 100.0, 4.0
    sensors = Sensors(sample_rate=rate)
    base = _run(plant, grid, "mpc:preview=2", rate, u_max)
    late = g.simulate_closed_loop(plant, "mpc:preview=2", grid=grid, sensors=sensors,
                                  actuator=Actuator(u_max=u_max, delay_samples=2))
    assert np.isfinite(late.cost) and late.cost >= base.cost * (1 - 1e-9)
    assert _matched_bound(plant, grid, late, rate, u_max) <= late.cost * (1 + GAP_TOL)
    assert np.all(np.abs(late.terminal_error) < 1e-5)      # predicted through the commands in flight
    short = _run(plant, grid, "mpc:preview=2,horizon=1", rate, u_max)
    assert np.isfinite(short.cost) and short.cost >= _matched_bound(plant, grid, short, rate, u_max) * (1 - GAP_TOL)
    assert np.all(np.abs(short.terminal_error) < 1e-5)     # enforced once the horizon reaches t_f


def test_timing_is_reported_per_command():
    plant = g.case_plant(gust_ratio=0.5, gust_width=1.0)
    traj = _run(plant, g.time_grid(plant, 200), "mpc:preview=1", 50.0)
    t = traj.timing
    assert t["samples"] == traj.t_samples.size and 0 < t["command_median_s"] <= t["command_max_s"]


@pytest.mark.parametrize("spec, match", [
    ("mpc:preview=-1", "preview"), ("mpc:horizon=soon", "horizon"), ("mpc:horizon=0", "horizon"),
    ("mpc:probe_noise=-0.1", "probe_noise"), ("mpc:beyond=guess", "beyond"), ("mpc:max_iter=0", "max_iter"),
    ("mpc:terminal=loose", "terminal"),
])
def test_bad_settings_name_the_setting(spec, match):
    with pytest.raises(ValueError, match=match):
        make_controller(spec)


def test_settings_are_documented_with_units_and_continuous_mode_is_refused():
    rows = {r.name: r for r in MPCController.describe_settings()}
    assert rows["preview"].unit == "chords" and rows["probe_noise"].unit == "m/s"
    assert rows["horizon"].default == "to_end" and rows["terminal_tol"].unit == "rad"
    assert make_controller("mpc:horizon=to_end").horizon == "to_end"
    assert make_controller("mpc:horizon=2.5").horizon == 2.5
    plant = g.case_plant(gust_ratio=0.5, gust_width=1.0)
    with pytest.raises(ValueError, match="sampled"):
        MPCController().setup(plant, g.time_grid(plant, 100), Sensors(sample_rate="continuous"))


def test_a_free_end_costs_less_and_leaves_the_reference():
    plant = g.case_plant(gust_ratio=1.0, gust_width=1.0)
    grid = g.time_grid(plant, 200)
    fixed = _run(plant, grid, "mpc:preview=2", 50.0, 4.0)
    free = _run(plant, grid, "mpc:preview=2,terminal=free", 50.0, 4.0)
    loose = _run(plant, grid, "mpc:preview=2,terminal_tol=0.0005", 50.0, 4.0)   # the free end misses by 2e-3
    assert free.cost < loose.cost <= fixed.cost * (1 + 1e-9)
    assert abs(free.terminal_error[0]) > 1e-3 and abs(loose.terminal_error[0]) <= 0.0005 * (1 + 1e-3)
    assert np.all(np.abs(fixed.terminal_error) < 1e-5)
