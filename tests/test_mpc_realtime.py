"""The MPC in two phases (issue 21): a feedback on the sample path, a preparation off it."""

import numpy as np
import pytest

import gustctl as g
from gustctl.controllers.mpc import MPCController, _feedback_gains
from gustctl.estimators import Estimator, ExtendedKalmanEstimator
from gustctl.optimal import DiscreteProblem, Terminal
from gustctl.optimal.iterate import evaluate
from gustctl.optimal.newton import newton
from gustctl.optimal.problem import sampled_grid
from gustctl.sensors import Actuator, Sensors


@pytest.mark.parametrize("terminal, u_max", [(Terminal.fixed(), None), (Terminal.free(), None),
                                             (Terminal.tolerance(1e-3, 1e-2), None), (Terminal.fixed(), 0.3)])
def test_the_feedback_gain_is_the_plans_response_to_its_initial_state(terminal, u_max):
    """The Riccati gain (rows held at the plan stiff, the terminal multipliers' response) against
    central differences of the converged plan's first control in the initial state."""
    plant = g.case_plant(0.5, 1.0)
    grid, sample = sampled_grid(plant, g.time_grid(plant, 200), 50.0)
    x_ref = np.asarray(plant.reference_state, float)

    def solve(x0):
        P = DiscreteProblem(plant, grid, u_interpolation="previous", sample=sample, terminal=terminal,
                            u_max=u_max, x0=x0)
        return P, newton(P, np.zeros(P.n_controls), tol=1e-12, rtol=1e-14, max_iter=100)

    x0 = x_ref + np.array([0.01, 0.05, 0.0])
    P, res = solve(x0)
    K = _feedback_gains(P, evaluate(P, res.u).d, res.active_set, 2)[0, :3]
    fd = np.zeros(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-6
        fd[i] = (solve(x0 + e)[1].u[0] - solve(x0 - e)[1].u[0]) / 2e-6
    if u_max is not None:                   # saturated there: no response
        assert res.u[0] == pytest.approx(-u_max) and np.all(np.abs(K) < 1e-6) and np.all(fd == 0)
    else:                                   # Gauss-Newton's gain, differences of the exact optimum
        assert np.abs(K - fd).max() < 1e-3 * np.abs(fd).max()


def _run(spec, rate=250.0, **sensors):
    plant = g.case_plant(1.0, 1.0)
    return g.simulate_closed_loop(plant, spec, grid=g.time_grid(plant, 300),
                                  sensors=Sensors(sample_rate=rate, **sensors), actuator=Actuator(u_max=2.0))


def test_a_plan_every_few_samples_costs_what_a_plan_every_sample_does():
    every = _run("mpc:preview=1,plan_rate=250")
    fifth = _run("mpc:preview=1,plan_rate=50")
    assert fifth.cost == pytest.approx(every.cost, rel=1e-4)
    t = fifth.timing
    # The preparation is timed apart, with a budget of M periods; the command is the sample path.
    assert t["samples"] == every.timing["samples"] and t["prepare_median_s"] is not None
    assert t["prepare_mean_s"] >= t["prepare_median_s"] > 0 and isinstance(t["prepare_deadline_misses"], int)
    ctrl = MPCController(preview=1.0, plan_rate=50.0)
    plant = g.case_plant(1.0, 1.0)
    ctrl.setup(plant, g.time_grid(plant, 300), Sensors(sample_rate=250.0), Actuator(u_max=2.0))
    assert ctrl.plan_samples_ == 5 and ctrl.prepare_budget_s == pytest.approx(5 / 250.0)


def test_commands_without_prepare_calls_are_caught_up():
    """A caller that never calls prepare() (and skips samples) gets what the closed loop's calls give."""
    plant = g.case_plant(1.0, 1.0)
    grid = g.time_grid(plant, 300)
    sensors, actuator = Sensors(sample_rate=250.0), Actuator(u_max=2.0)
    a = MPCController(preview=1.0).setup(plant, grid, sensors, actuator)
    b = MPCController(preview=1.0).setup(plant, grid, sensors, actuator)
    y = np.array([[plant.cl_ref + 0.01, plant.params.theta_ref, 0.0]])
    a.reset(1)
    b.reset(1)
    T = sensors.sample_period
    for k in range(6):
        ua = a.command(k * T, y)
        a.prepare()
        ub = b.command(k * T, y)
        assert ua == pytest.approx(ub, rel=1e-12, abs=1e-15)
    assert np.array_equal(b.command(5 * T, y), ub)      # again within the sample: its command


class Counting(Estimator):
    """A user's estimator: the built-in model of the law (``context["model"]``), counted."""

    name = "counting"

    def __init__(self):
        self.predicts = self.updates = 0
        self.inner = None

    def clone(self):
        return Counting()

    def reset(self, x0, P0):
        self._x0, self._P0 = np.array(x0, float), np.array(P0, float)

    def _filter(self, context):
        if self.inner is None:
            m = context["model"]
            self.inner = ExtendedKalmanEstimator(m.transition, m.measurement, m.Q_, m.R_)
            self.inner.reset(self._x0, self._P0)
        return self.inner

    def predict(self, u, **context):
        self.predicts += 1
        self._filter(context).predict(u, **context)

    def update(self, y, **context):
        self.updates += 1
        self._filter(context).update(y, **context)

    @property
    def x(self):
        return self._x0 if self.inner is None else self.inner.x

    @x.setter
    def x(self, value):
        if self.inner is None:
            self._x0 = np.array(value, float)
        else:
            self.inner.x = value

    @property
    def P(self):
        return self._P0 if self.inner is None else self.inner.P


def test_a_user_estimator_is_used_and_the_built_in_one_is_its_model():
    noise = dict(noise_cl=0.01, noise_theta=5e-4, noise_theta_dot=5e-3, seed=3)
    ctrl = MPCController(preview=1.0, estimator=Counting())
    user = _run(ctrl, **noise)
    est = ctrl.estimators_[0]
    n = user.timing["samples"]
    assert est.updates == n and est.predicts == n - 1
    assert user.cost == pytest.approx(_run("mpc:preview=1", **noise).cost, rel=1e-12)
    assert "counting" in ctrl.spec()
    with pytest.raises(ValueError, match="estimator must be 'ekf' or a gustctl.estimators.Estimator"):
        MPCController(estimator="kalman")


def test_a_plans_stages_are_never_shorter_than_the_plan_rate_allows():
    """M = ceil(sample_rate / plan_rate): at 500 Hz a plan every 3 samples (6 ms: a plan costs what
    one at 200 Hz does, and has at least its 5 ms), at 200 Hz and below every sample."""
    plant = g.case_plant(1.0, 1.0)
    grid = g.time_grid(plant, 300)
    for rate, M in ((500.0, 3), (1000.0, 5), (200.0, 1), (100.0, 1), (250.0, 2)):
        ctrl = MPCController(preview=1.0).setup(plant, grid, Sensors(sample_rate=rate), Actuator(u_max=2.0))
        assert ctrl.plan_samples_ == M and ctrl.prepare_budget_s == pytest.approx(M / rate)


def test_the_measurement_model_reads_the_gust_the_probe_knows():
    """The EKF's measurement takes G at sample k from the plans' table when it is final there: the
    probe's own average of the readings known at k, to round-off."""
    plant = g.case_plant(1.0, 2.0)
    grid = g.time_grid(plant, 300)
    ctrl = MPCController(preview=1.5).setup(plant, grid, Sensors(sample_rate=250.0), Actuator(u_max=2.0))
    ctrl.reset(1)
    y = np.array([[plant.cl_ref, plant.params.theta_ref, 0.0]])
    T = ctrl.period_
    hits = 0
    for k in range(40):
        ctrl.command(k * T, y)
        ctrl.prepare()
        cache = ctrl._gust_cache[0].get(0.0)
        hits += bool(cache is not None and cache[2][k])
        G, Gd = ctrl.probe_.averages(ctrl.readings_[0], k, np.array([k]))
        assert ctrl._sample_gust(0, k) == pytest.approx((G[0], Gd[0]), rel=1e-12, abs=1e-15)
    assert hits >= 39                                    # the table held them
