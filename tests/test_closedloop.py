"""Tests of gustctl.closedloop: sensors, sampled and continuous loops, accuracy, batches."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import gustctl as g
from gustctl.plant import mgk_terms
from gustctl.closedloop import ClosedLoopDiverged, Sensors, simulate_batch, simulate_closed_loop
from gustctl.controllers import Controller, ProportionalController
from gustctl.simulation import time_grid

from test_simulation import tabulated_gust

#: Continuous feedback, asked for by name (the default is sampled at 1000 Hz).
CONT = Sensors(sample_rate="continuous")


def plant(gust_ratio=0.5, width_chords=3.0, pitch_axis=0.25):
    p = g.xu2022(pitch_axis=pitch_axis)
    return g.Plant(p, g.make_gust("sine-squared", gust_ratio=gust_ratio, width=width_chords * p.chord))


class Recorder(Controller):
    """Proportional law that records what it is fed."""

    name = "recorder"
    description = "records measurements"

    def __init__(self, *, gain=5.0):
        self.gain = gain

    def _setup(self, plant, grid, sensors):
        self.log_ = []

    def _command(self, t, y):
        u = -self.gain * (y[:, 0] - 0.39) + 0.1 * np.sin(7 * t)
        self.log_.append((t, y.copy(), u.copy()))
        return u


@pytest.mark.parametrize("kwargs, words", [
    ({"noise_cl": -1}, "noise_cl must be >= 0"),
    ({"sample_rate": 0}, "sample_rate must be > 0 Hz"),
    ({"seed": 1.5}, "seed must be an integer"),
    ({"noise_theta": math.nan}, "noise_theta"),
])
def test_sensors_validate_at_construction(kwargs, words):
    with pytest.raises(ValueError, match=words):
        Sensors(**kwargs)


def test_sampled_loop_holds_commands_and_measures_lift_with_the_held_command():
    pl = plant()
    grid = time_grid(pl, 400, spacing="uniform")
    rate = 1.0 / (3.0 * (grid.t[1] - grid.t[0]))              # one sample every 3 grid steps
    c = Recorder()
    tr = simulate_closed_loop(pl, c, grid, sensors=Sensors(sample_rate=rate))
    ts = np.array([e[0] for e in c.log_])
    np.testing.assert_allclose(np.diff(ts), 1.0 / rate, rtol=1e-9)
    # zero-order hold: u only changes at the sample instants
    changes = np.flatnonzero(np.diff(tr.u[:-1]) != 0) + 1
    assert set(np.round(tr.t[changes], 9)) <= set(np.round(ts, 9))
    # the lift is measured while the previous command is held: C_L(x_k, u_{k-1})
    u_prev = 0.0
    for t, y, u in c.log_[:20]:
        k = int(np.argmin(np.abs(tr.t - t)))
        x = tr.states[k]
        assert y[0, 0] == pytest.approx(float(pl.lift(x, u_prev, t)), abs=1e-12)
        assert y[0, 1] == pytest.approx(x[0], abs=1e-14) and y[0, 2] == pytest.approx(x[1], abs=1e-14)
        u_prev = float(u[0])
    meta = tr.meta["sensors"]
    assert meta["mode"] == "sampled" and meta["sample_rate"] == pytest.approx(rate)
    assert tr.meta["controller"] == {"name": "recorder", "settings": {"gain": 5.0}, "spec": "recorder:gain=5.0",
                                     "uses_gust_foreknowledge": False}


def test_sample_instants_off_the_grid_are_added_as_nodes():
    pl = plant()
    grid = time_grid(pl, 300)                                  # graded: not commensurate with 70 Hz
    c = Recorder()
    tr = simulate_closed_loop(pl, c, grid, sensors=Sensors(sample_rate=70.0))
    ts = np.array([e[0] for e in c.log_])
    np.testing.assert_allclose(ts, np.arange(ts.size) / 70.0, atol=1e-12)
    assert tr.t.size == 301 and np.array_equal(tr.t, grid.t)
    assert tr.meta["sensors"]["integration_steps"] > 300


def reference_solution(pl, K, t_eval):
    """The continuous loop u = -K (y0 - C_L,ref)/(1 + K D), integrated by Radau at tight tolerance."""
    D = pl.params.added_mass_gain
    c = pl.coefficients
    gust = tabulated_gust(pl, t_eval[0], t_eval[-1])

    def rhs(t, x):
        G, Gd = gust(t)
        u = -K * (mgk_terms(c, x[0], x[1], x[2], 0.0, G, Gd, math).cl - pl.cl_ref) / (1.0 + K * D)
        r = mgk_terms(c, x[0], x[1], x[2], u, G, Gd, math)
        return [r.theta_rate, u, r.q_rate]

    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), pl.reference_state, method="Radau", t_eval=t_eval,
                    rtol=1e-10, atol=1e-12)
    assert sol.success
    return sol.y.T


@pytest.mark.parametrize("pitch_axis", [0.25, 0.5])
def test_high_gain_continuous_loop_matches_an_implicit_reference(pitch_axis):
    pl = plant(0.5, 3.0, pitch_axis)
    grid = time_grid(pl, 1000)
    K = 1000.0
    tr = simulate_closed_loop(pl, ProportionalController(gain=K), grid, sensors=CONT)
    ref = reference_solution(pl, K, grid.t[::20])
    err = np.max(np.abs(tr.states[::20] - ref), axis=0)
    assert np.all(err < [1e-6, 1e-5, 1e-6]), err
    # the lift, C_L = y0 + D u with u from the solved loop, is resolved far below its error (~1e-3)
    D = pl.params.added_mass_gain
    y0 = np.array([float(pl.lift(x, 0.0, t)) for x, t in zip(ref, grid.t[::20])])
    cl_ref = y0 - K * D * (y0 - pl.cl_ref) / (1 + K * D)
    assert np.max(np.abs(tr.cl[::20] - cl_ref)) < 1e-6
    if pitch_axis == 0.5:
        # D = 0: the closed-loop pole near -1900/s needs sub-steps; without them RK4 blows up
        assert tr.meta["sensors"]["integration_steps"] > 3 * grid.n_steps
        with pytest.raises(ClosedLoopDiverged):
            simulate_closed_loop(pl, ProportionalController(gain=K), grid, sensors=CONT, substeps=1)


def test_batch_equals_single_runs_with_the_same_seeds():
    pl = plant()
    grid = time_grid(pl, 300, spacing="uniform")
    sensors = Sensors(noise_cl=0.01, noise_theta=1e-4, noise_theta_dot=1e-3, sample_rate=300 / pl.horizon[1])
    for spec in ("proportional:gain=500", "lqr", "optimal"):
        b = simulate_batch(pl, spec, [4, 9], grid, sensors=sensors)
        for i, seed in enumerate([4, 9]):
            tr = simulate_closed_loop(pl, spec, grid, sensors=sensors.replace(seed=seed))
            np.testing.assert_allclose(b.cl[i], tr.cl, rtol=0, atol=1e-11, err_msg=spec)
            np.testing.assert_allclose(b.u[i], tr.u, rtol=0, atol=1e-9, err_msg=spec)
            assert b.cost[i] == pytest.approx(tr.cost, rel=1e-9)
        back = b.trajectory(1)                 # the batch keeps its grid and plant
        assert back.meta["sensors"]["seed"] == 9 and np.array_equal(back.cl, b.cl[1])
        assert np.array_equal(back.t, grid.t) and np.array_equal(back.t, b.t) and back.cost == b.cost[1]
        assert back.meta["grid"]["n_steps"] == 300 and back.meta["controller"]["name"] == spec.split(":")[0]
        # Noise reaches a feedback law, so the two seeds differ; the open-loop plan ignores it.
        assert np.array_equal(b.cl[0], b.cl[1]) == (spec == "optimal"), spec


def test_noise_is_seeded_and_reaches_the_lift():
    pl = plant()
    grid = time_grid(pl, 300, spacing="uniform")
    s = Sensors(noise_cl=0.02, sample_rate=300 / pl.horizon[1], seed=1)
    a = simulate_closed_loop(pl, "proportional:gain=500", grid, sensors=s)
    b = simulate_closed_loop(pl, "proportional:gain=500", grid, sensors=s)
    c = simulate_closed_loop(pl, "proportional:gain=500", grid, sensors=s.replace(seed=2))
    assert np.array_equal(a.cl, b.cl) and not np.array_equal(a.cl, c.cl)
    assert a.meta["sensors"]["noise_cl"] == 0.02 and a.meta["sensors"]["seed"] == 1


def test_divergence_is_raised_not_returned_as_nan():
    pl = plant()
    with pytest.warns(RuntimeWarning):
        with pytest.raises(ClosedLoopDiverged) as info:
            simulate_closed_loop(pl, "proportional:gain=100,mode=naive", n_steps=200,
                                 sensors=Sensors(sample_rate=100.0))
    assert 0 < info.value.t < 1.0


def test_results_print_in_a_few_lines_without_arrays():
    pl = plant()
    grid = time_grid(pl, 300, spacing="uniform")
    b = simulate_batch(pl, "proportional:gain=500", 3, grid, sensors=Sensors(noise_cl=0.01))
    tr = b.trajectory(0)
    for text, words in ((repr(b), ("3 runs x 301 nodes", "proportional", "0 diverged")),
                        (repr(tr), ("300 steps", f"J = {tr.cost:.6g} s", "proportional")),
                        (repr(grid), ("300 steps", "dt 0.013 s"))):
        assert len(text) < 200 and "\n" not in text and "[[" not in text and "array" not in text, text
        assert all(w in text for w in words), text


def test_sample_rates_without_a_sample_or_beyond_the_step_cap_are_refused():
    pl = plant()
    grid = time_grid(pl, 100)
    least = 1.0 / pl.horizon[1]
    for rate in (2e-10, 1e-12, 0.9 * least):
        with pytest.raises(ValueError, match=rf"sample_rate must be >= {least:.6g} Hz .*got {rate!r}"):
            simulate_closed_loop(pl, "proportional", grid, sensors=Sensors(sample_rate=rate))
        with pytest.raises(ValueError, match="sample_rate must be >="):
            simulate_batch(pl, "proportional", 2, grid, sensors=Sensors(sample_rate=rate))
    one = simulate_closed_loop(pl, "proportional", grid, sensors=Sensors(sample_rate=least))
    assert one.meta["sensors"]["n_samples"] == 1 and np.all(one.u == one.u[0]) and np.isfinite(one.cost)
    with pytest.raises(ValueError, match=r"sample_rate = 1e\+09 Hz .*cap of 1000000; use sample_rate <="):
        simulate_closed_loop(pl, "proportional", grid, sensors=Sensors(sample_rate=1e9))


def test_a_stiff_continuous_loop_beyond_the_step_cap_is_refused_naming_the_gain():
    pl = plant(pitch_axis=0.5)
    with pytest.raises(ValueError, match=r"'proportional:gain=1000000.0,mode=solved' makes the continuous loop "
                                         r"stiff.*more than the cap of 1000000; give the sensors a sample rate"):
        simulate_closed_loop(pl, "proportional:gain=1e6", n_steps=200, sensors=CONT)
    with pytest.raises(ValueError, match=r"gain=1e\+300.*needs? 7.9e\+300|gain=1e\+300.*stiff"):
        simulate_closed_loop(pl, "proportional:gain=1e300", n_steps=200, sensors=CONT)   # no overflow into a negative count
    with pytest.raises(ValueError, match=r"substeps = 10000 on 200 steps .*use substeps <= 5000"):
        simulate_closed_loop(pl, "proportional", n_steps=200, substeps=10_000)


def test_bad_initial_states_and_oversized_batches_are_refused_up_front():
    pl = plant()
    for x0 in ([0.1, 0.0], [0.1, math.nan, 0.9], "abc"):
        with pytest.raises(ValueError, match="x0 must be 3 finite numbers"):
            simulate_closed_loop(pl, "proportional", n_steps=50, x0=x0)
        with pytest.raises(ValueError, match="x0 must be 3 finite numbers"):
            g.simulate(pl, n_steps=50, x0=x0)
    with pytest.raises(ValueError, match=r"100000 runs x \d+ integration steps .*batch cap of 1e\+07 .*use at most \d+ seeds"):
        simulate_batch(pl, "proportional", 100_000, n_steps=200)


class _SlowEveryTenth(ProportionalController):
    """A law that takes longer than the sample period on every tenth call (a slow plugin)."""

    name = "slow-every-tenth"

    def _reset(self, n_runs):
        super()._reset(n_runs)
        self.calls_ = 0

    def _command(self, t, y):
        import time

        self.calls_ += 1
        if self.calls_ % 10 == 0:
            time.sleep(1.5 * self.sensors_.sample_period)
        return super()._command(t, y)


def test_deadline_misses_count_the_commands_longer_than_a_period():
    plant = g.case_plant(gust_ratio=0.5, gust_width=1.0)
    sensors = Sensors(sample_rate=400.0)
    slow = simulate_closed_loop(plant, _SlowEveryTenth(gain=10.0), sensors=sensors)
    timing = slow.timing
    assert timing["sample_period_s"] == pytest.approx(1 / 400.0)
    n = timing["samples"]
    assert timing["deadline_misses"] >= n // 10                     # every slow call misses
    assert timing["deadline_misses"] <= n // 10 + 5                 # and (nearly) nothing else does
    assert timing["command_p99_s"] >= timing["command_median_s"]
    assert timing["command_max_s"] >= 1.5 / 400.0
    fast = simulate_closed_loop(plant, ProportionalController(gain=10.0), sensors=sensors).timing
    assert fast["deadline_misses"] < timing["deadline_misses"]
    continuous = simulate_closed_loop(plant, ProportionalController(gain=10.0),
                                      sensors=Sensors(sample_rate="continuous")).timing
    assert continuous["deadline_misses"] is None and continuous["sample_period_s"] is None


class _Preparing(Controller):
    """A plugin-style law that does work off the sample path: ``prepare()`` after each command."""

    name = "preparing"
    description = "proportional feedback with a counted preparation"

    def __init__(self, *, gain: float = 100.0, budget: float | None = None):
        self.gain = gain
        self.budget = budget

    def _reset(self, n_runs):
        self.commands_ = 0
        self.prepared_ = 0
        self.applied_seen_ = []

    def _command(self, t, y):
        assert self.prepared_ == self.commands_          # each command follows the last preparation
        self.commands_ += 1
        return -self.gain * (y[:, 0] - self.plant_.cl_ref)

    def prepare(self):
        self.prepared_ += 1
        assert self.prepared_ == self.commands_          # called right after its command
        self.applied_seen_.append(float(self.u_applied_[0]))   # ... and after the actuator applied it

    @property
    def prepare_budget_s(self):
        return self.budget


def test_the_sampled_loop_calls_an_overridden_prepare_once_per_sample_and_times_it():
    pl = plant()
    grid = time_grid(pl, 200)
    ctrl = _Preparing(gain=5.0)
    tr = simulate_closed_loop(pl, ctrl, grid, sensors=Sensors(sample_rate=200.0))
    n = tr.t_samples.size
    assert ctrl.commands_ == ctrl.prepared_ == n == tr.timing["samples"]
    np.testing.assert_array_equal(ctrl.applied_seen_, tr.u_samples)   # the applied command, before integration
    t = tr.timing
    assert 0 < t["prepare_median_s"] <= t["prepare_p99_s"] <= t["prepare_max_s"] < 1.0
    assert t["prepare_deadline_misses"] is None                      # no budget
    # A law without the override: the same timing keys, no preparation statistics.
    plain = simulate_closed_loop(pl, ProportionalController(gain=5.0, mode="naive"), grid,
                                 sensors=Sensors(sample_rate=200.0))
    assert {k: plain.timing[k] for k in ("prepare_median_s", "prepare_p99_s", "prepare_max_s",
                                         "prepare_deadline_misses")} == dict.fromkeys(
        ("prepare_median_s", "prepare_p99_s", "prepare_max_s", "prepare_deadline_misses"))
    assert set(plain.timing) == set(t)
    # A budget no preparation meets counts every one; a batch prepares once per sample for all runs.
    strict = simulate_closed_loop(pl, _Preparing(gain=5.0, budget=1e-12), grid, sensors=Sensors(sample_rate=200.0))
    assert strict.timing["prepare_deadline_misses"] == n
    batch_ctrl = _Preparing(gain=5.0, budget=10.0)
    b = simulate_batch(pl, batch_ctrl, [1, 2, 3], grid, sensors=Sensors(sample_rate=200.0, noise_cl=0.01))
    assert batch_ctrl.prepared_ == n and b.timing["prepare_deadline_misses"] == 0
    assert Controller.prepare(ctrl) is None and Controller().prepare_budget_s is None
