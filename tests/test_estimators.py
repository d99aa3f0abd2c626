"""Estimators as components (``gustctl.estimators``): the contract, filterpy's filters, the mGK
error model's exact Jacobians, and lqr/tvlqr's ``estimator`` setting."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import gustctl as g
from gustctl.cli import main
from gustctl.closedloop import simulate_batch, simulate_closed_loop
from gustctl.controllers import LQRController, TVLQRController, make_controller
from gustctl.estimators import Estimator, ExtendedKalmanEstimator, KalmanEstimator, MGKErrorModel
from gustctl.optimal.constraints import Terminal
from gustctl.optimal.problem import DiscreteProblem
from gustctl.sensors import Actuator, Sensors
from gustctl.simulation import TimeGrid, time_grid
from gustctl.testing import check_controller

#: J [s] of lqr and tvlqr before estimators became components (commit 604de80: filterpy kept only for
#: the covariance), GR 1.25, W 3c, x_C 0.25c, a 200-step grid, noise_cl 0.01, noise_theta 5e-4,
#: noise_theta_dot 5e-3; key controller/rate [Hz]/actuator/seed (lag: actuator_tau 0.01 s; delay: 1 sample).
BEFORE = {
    "lqr/200/ideal/0": 0.00010404752005508752,
    "lqr/200/ideal/1": 0.00010356304991776979,
    "lqr/200/ideal/2": 0.00011790249815034973,
    "lqr/200/lag/0": 9.557871626105486e-05,
    "lqr/200/lag/1": 9.268013048251736e-05,
    "lqr/200/lag/2": 0.00010792170205780226,
    "lqr/200/delay/0": 0.00015867531229627835,
    "lqr/200/delay/1": 0.00016122566888747417,
    "lqr/200/delay/2": 0.00017940873944036147,
    "lqr/1000/ideal/0": 2.9389889662634164e-05,
    "lqr/1000/ideal/1": 2.4940405430158875e-05,
    "lqr/1000/ideal/2": 2.778174713729198e-05,
    "lqr/1000/lag/0": 2.8107739411412422e-05,
    "lqr/1000/lag/1": 2.3168106061631604e-05,
    "lqr/1000/lag/2": 2.584123836467765e-05,
    "lqr/1000/delay/0": 3.315887042781517e-05,
    "lqr/1000/delay/1": 2.8345927253657694e-05,
    "lqr/1000/delay/2": 3.15050093042821e-05,
    "tvlqr/200/ideal/0": 0.00016016183523726807,
    "tvlqr/200/ideal/1": 0.00015244136631231152,
    "tvlqr/200/ideal/2": 0.00016796410575266996,
    "tvlqr/200/lag/0": 0.0009470948718720859,
    "tvlqr/200/lag/1": 0.0008566052871485382,
    "tvlqr/200/lag/2": 0.0008750980777624642,
    "tvlqr/200/delay/0": 0.00020624817264921542,
    "tvlqr/200/delay/1": 0.0001957931030370507,
    "tvlqr/200/delay/2": 0.0002173378035188243,
    "tvlqr/1000/ideal/0": 8.686632627254234e-05,
    "tvlqr/1000/ideal/1": 9.299545107516997e-05,
    "tvlqr/1000/ideal/2": 9.30285560078235e-05,
    "tvlqr/1000/lag/0": 0.00011971191004714357,
    "tvlqr/1000/lag/1": 0.00012056758890172334,
    "tvlqr/1000/lag/2": 0.00011584601998566104,
    "tvlqr/1000/delay/0": 8.943317382183037e-05,
    "tvlqr/1000/delay/1": 9.414761905466383e-05,
    "tvlqr/1000/delay/2": 9.191495608460674e-05,
}

NOISE = dict(noise_cl=0.01, noise_theta=5e-4, noise_theta_dot=5e-3)
ACTUATORS = {"ideal": Actuator(), "lag": Actuator(actuator_tau=0.01), "delay": Actuator(delay_samples=1)}


@pytest.fixture(scope="module")
def case():
    plant = g.case_plant(1.25, 3.0, 0.25)
    return plant, time_grid(plant, 200)


def run_j(case, spec, key):
    plant, grid = case
    _, rate, hw, seed = key.split("/")
    sensors = Sensors(sample_rate=float(rate), seed=int(seed), **NOISE)
    return simulate_closed_loop(plant, spec, grid, sensors=sensors, actuator=ACTUATORS[hw]).cost


# ---- the mGK error model: its Jacobians against the model ----------------------------------------
@pytest.mark.parametrize("disturbance, tau", [("ramp", None), ("walk", None), ("ramp", 0.05)])
def test_error_model_step_and_jacobian_match_the_plants_rk4_and_finite_differences(disturbance, tau):
    plant = g.case_plant(1.25, 3.0, 0.25)
    T = 0.004
    model = MGKErrorModel(plant, T, disturbance, tau)
    lag = [1.5] if tau else []
    z = np.array([0.03, -0.2, -0.1, *lag, 0.05, 0.3][:model.n])
    u = 0.7
    x_next, F = model.transition(z, u)
    # Central differences of the transition itself (F is a complex step of the whole RK4 step).
    h = 1e-6
    F_fd = np.column_stack([(model.transition(z + h * e, u)[0] - model.transition(z - h * e, u)[0]) / (2 * h)
                            for e in np.eye(model.n)])
    np.testing.assert_allclose(F, F_fd, rtol=1e-6, atol=1e-8)
    # With no gust the plant block is the optimum's RK4 step and its analytic derivative (DiscreteProblem).
    calm = z.copy()
    calm[model.n_plant:] = 0.0
    x_next, F = model.transition(calm, u)
    x0 = np.r_[plant.reference_state + calm[:3], calm[3:model.n_plant]]
    t, zero, mid = np.array([0.0, T]), np.zeros(2), np.zeros(1)
    prob = DiscreteProblem(plant, TimeGrid(t, np.diff(t), zero, zero, mid, mid), u_interpolation="previous",
                           sample=np.zeros(1, int), terminal=Terminal.free(), x0=x0, actuator_tau=tau)
    run = prob.rollout(np.array([u]))
    m = model.n_plant
    np.testing.assert_allclose(x_next[:m], prob.states(run)[-1] - np.r_[plant.reference_state, [0.0] * (m - 3)],
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(F[:m, :m], prob.derivatives(run).A[0], rtol=0, atol=1e-13)
    # The measurement: its value from the plant's lift, its Jacobian by central differences.
    y, H = model.measurement(z, u)
    G = z[m]
    G_dot = z[m + 1] if disturbance == "ramp" else 0.0
    a = z[3] if tau else u
    cl = plant.lift(plant.reference_state + z[:3], a, G=G, G_dot=G_dot)
    np.testing.assert_allclose(y, [cl - plant.cl_ref - plant.params.added_mass_gain * a, z[0], z[1]], rtol=1e-14)
    H_fd = np.column_stack([(model.measurement(z + h * e, u)[0] - model.measurement(z - h * e, u)[0]) / (2 * h)
                            for e in np.eye(model.n)])
    np.testing.assert_allclose(H, H_fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("disturbance, tau", [("ramp", None), ("walk", None), ("ramp", 0.05)])
def test_the_linear_equivalent_disturbance_reproduces_the_models_lift_and_its_rate(disturbance, tau):
    plant = g.case_plant(1.25, 3.0, 0.25)
    model = MGKErrorModel(plant, 0.004, disturbance, tau)
    m = model.n_plant
    A, B, C, Dm = plant.linear_matrices()
    row = np.r_[C[0], [0.0] * (m - 3)]                 # lqr's measured-lift row: D a removed
    gain = Dm[0, 1]
    lag = [1.5] if tau else []
    z = np.array([0.03, -0.2, -0.4, *lag, 0.2, 0.3][:model.n])     # deep in the nonlinear range
    u = 0.7
    eq = model.linear_equivalent(z, u, row, gain)
    np.testing.assert_array_equal(eq[:m], z[:m])       # the plant states are kept
    y = model.measurement(z, u)[0][0]
    assert row @ eq[:m] + gain * eq[m] == pytest.approx(y, rel=1e-12)      # the linear model's lift is the model's
    assert abs(eq[m] - z[m]) > 0.05                    # ... with a disturbance other than the gust
    if disturbance == "ramp":
        # G_dot_eq is the rate of G_eq along the model: forward differences over short steps of it
        # (Richardson-extrapolated: second order).
        def slope(h):
            later = MGKErrorModel(plant, h, disturbance, tau).step(z, u)
            return (model.linear_equivalent(later, u, row, gain)[m] - eq[m]) / h
        rate = 2.0 * slope(1e-6) - slope(2e-6)
        assert eq[m + 1] == pytest.approx(rate, rel=1e-5)
    # Vectorised over states (one per run), each row as alone.
    Z = np.stack([z, 0.5 * z])
    np.testing.assert_allclose(model.linear_equivalent(Z, np.array([u, u]), row, gain)[1],
                               model.linear_equivalent(0.5 * z, u, row, gain), rtol=1e-14, atol=0)


# ---- the linear filter against a hand-rolled recursion -------------------------------------------
def test_kalman_estimator_is_the_textbook_recursion():
    F = np.array([[1.0, 0.1], [0.0, 0.95]])
    B = np.array([[0.005], [0.1]])
    H = np.array([[1.0, 0.0]])
    Q = np.diag([1e-4, 4e-4])
    R = np.array([[0.04]])
    rng = np.random.default_rng(0)
    est = KalmanEstimator(F, B, H, Q, R)
    x, P = np.array([0.2, -0.1]), np.eye(2) * 0.5
    est.reset(x, P)
    for k in range(30):
        u, y = np.sin(0.3 * k), rng.normal(size=1)
        F_k = F * (1.0 + 0.01 * k)                       # a time-varying model, given as context
        est.predict(u, F=F_k)
        x = F_k @ x + B[:, 0] * u
        P = F_k @ P @ F_k.T + Q
        est.update(y)
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (y - H @ x)
        P = (np.eye(2) - K @ H) @ P
        np.testing.assert_allclose(est.K, K, rtol=1e-12)
        np.testing.assert_allclose(est.x, x, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(est.P, P, rtol=1e-10, atol=1e-16)   # Joseph form: the same P
    est.x = np.array([1.0, 2.0])                     # a law pins a known state
    assert est.x.tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match="no H matrix"):
        bare = KalmanEstimator()
        bare.reset([0.0], [[1.0]])
        bare.update([0.0], R=[[1.0]])


# ---- lqr and tvlqr with the linear filter: today's J ---------------------------------------------
@pytest.mark.parametrize("key", ["lqr/200/ideal/0", "lqr/200/lag/0", "lqr/200/delay/0", "tvlqr/200/ideal/0"])
def test_kalman_reproduces_the_j_recorded_before(case, key):
    assert run_j(case, key.split("/")[0], key) == pytest.approx(BEFORE[key], rel=1e-9, abs=0)


def test_kalman_reproduces_every_j_recorded_before(case):
    """Slow pass: every rate, actuator and seed."""
    worst = max(abs(run_j(case, k.split("/")[0], k) / BEFORE[k] - 1.0) for k in BEFORE)
    assert worst <= 1e-9


# ---- the extended filter behind lqr --------------------------------------------------------------
def test_ekf_behind_lqr_estimates_the_gust_far_better_than_the_linear_filter(case):
    plant, grid = case
    sensors = Sensors(sample_rate=200.0, seed=0, **NOISE)
    error, cost = {}, {}
    for name in ("kalman", "ekf"):
        ctrl = LQRController(estimator=name)
        log = []

        class Recorder(type(ctrl)):
            def _command(self, t, y):
                u = super()._command(t, y)
                log.append(self.x_est_[0, 3] - float(plant.gust_averages(t)[0]))    # G estimate error
                return u
        ctrl.__class__ = Recorder
        tr = simulate_closed_loop(plant, ctrl, grid, sensors=sensors)
        assert isinstance(ctrl.estimator_, ExtendedKalmanEstimator if name == "ekf" else KalmanEstimator)
        error[name], cost[name] = float(np.sqrt(np.mean(np.square(log)))), tr.cost
    assert np.isfinite(cost["ekf"])
    # The nonlinear model explains the lift with the true gust (rms error 3.7e-4 m/s against 1.3e-2):
    assert error["ekf"] < error["kalman"] / 10
    # ... and the linear regulator, given the linear model's equivalent disturbance, keeps the lift.
    assert cost["ekf"] <= 2 * cost["kalman"]


def test_ekf_behind_lqr_regulates_the_equivalent_disturbance_of_the_linear_model(case):
    """Fast pass: one case; the gain acts on the filter's plant states with G_eq, G_dot_eq."""
    plant, grid = case
    ctrl = LQRController(estimator="ekf")
    tr = simulate_closed_loop(plant, ctrl, grid, sensors=Sensors(sample_rate=200.0, seed=0, **NOISE))
    model = ctrl.error_model_
    assert isinstance(model, MGKErrorModel)
    x, reg = ctrl.x_est_[0], ctrl.x_reg_[0]
    np.testing.assert_array_equal(reg[:3], x[:3])               # the filter's plant states
    np.testing.assert_allclose(reg, model.linear_equivalent(x, tr.u_samples[-2], ctrl.H_[0, :3], ctrl.H_[0, 3]),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ctrl.H_[0] @ reg, model.measurement(x, tr.u_samples[-2])[0][0], rtol=1e-10)
    assert tr.cost <= 2 * BEFORE["lqr/200/ideal/0"]             # 1.15 times; fed the gust itself, 1200


def test_ekf_behind_lqr_within_twice_the_linear_filters_j(case):
    """Every noisy 200 Hz case of BEFORE (ideal, lag 0.01 s, delay 1; seeds 0-2): at most 1.18 times."""
    keys = [k for k in BEFORE if k.startswith("lqr/200/")]
    ratios = [run_j(case, "lqr:estimator=ekf", k) / BEFORE[k] for k in keys]
    assert max(ratios) <= 2.0


def test_ekf_behind_tvlqr_within_twice_the_linear_filters_j(case):
    """As lqr's, for tvlqr (at most 1.12 times)."""
    keys = [k for k in BEFORE if k.startswith("tvlqr/200/")]
    ratios = [run_j(case, "tvlqr:estimator=ekf", k) / BEFORE[k] for k in keys]
    assert max(ratios) <= 2.0


@pytest.mark.parametrize("law", ["lqr", "tvlqr"])
def test_ekf_within_twice_the_linear_filters_j_on_a_milder_gust(law):
    """GR 0.5 (nearly linear: within 1.5 %), every actuator, seed 0."""
    plant = g.case_plant(0.5, 3.0, 0.25)
    mild = (plant, time_grid(plant, 200))
    for hw in ACTUATORS:
        key = f"{law}/200/{hw}/0"
        assert run_j(mild, f"{law}:estimator=ekf", key) <= 2.0 * run_j(mild, law, key)


def test_lqr_and_tvlqr_conform_with_the_ekf():
    check_controller(LQRController, settings={"estimator": "ekf"})
    check_controller(TVLQRController, settings={"estimator": "ekf"})


# ---- a user's estimator through the API ----------------------------------------------------------
class CountingKalman(KalmanEstimator):
    """The linear filter, counting its calls."""

    def __init__(self):
        super().__init__(name="counting-kalman")
        self.predictions = self.updates = 0

    def predict(self, u, **context):
        self.predictions += 1
        super().predict(u, **context)

    def update(self, y, **context):
        self.updates += 1
        super().update(y, **context)


def test_a_users_estimator_is_cloned_per_run_used_and_recorded_by_name(tmp_path):
    plant = g.case_plant(0.5, 1.0, 0.25)
    grid = time_grid(plant, 100)
    sensors = Sensors(sample_rate=100.0, noise_cl=0.01, seed=4)
    mine = CountingKalman()
    ctrl = LQRController(estimator=mine)
    assert ctrl.get_settings()["estimator"] is mine and ctrl.clone().estimator is mine
    assert ctrl.spec().endswith("estimator=counting-kalman")
    tr = simulate_closed_loop(plant, ctrl, grid, sensors=sensors)
    used = ctrl.estimators_[0]
    assert used is not mine and mine.predictions == mine.updates == 0       # the prototype is kept as given
    samples = tr.t_samples.size
    assert (used.updates, used.predictions) == (samples, samples - 1)
    # The same filter as the built-in: the same J, to the bit.
    assert tr.cost == simulate_closed_loop(plant, "lqr", grid, sensors=sensors).cost
    tr.to_json(tmp_path / "run.json")
    meta = json.loads((tmp_path / "run.json").read_text())["meta"]["controller"]
    assert meta["settings"]["estimator"] == "counting-kalman"
    batch = simulate_batch(plant, ctrl, [4, 5], grid, sensors=sensors)
    assert [e.updates for e in ctrl.estimators_] == [samples, samples]
    assert batch.cost[0] == pytest.approx(tr.cost, rel=1e-12)


def test_the_estimator_setting_is_validated_naming_the_allowed_values(capsys):
    for bad in ("bogus", 3, None):
        with pytest.raises(ValueError, match=r"estimator must be one of kalman, ekf or a gustctl.estimators"):
            LQRController(estimator=bad)
    with pytest.raises(ValueError, match="estimator must be one of"):
        make_controller("tvlqr:estimator=bogus")
    assert main(["simulate", "--controller", "lqr:estimator=bogus"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "estimator" in err[0] and "kalman, ekf" in err[0]
    rows = {r.name: r for r in LQRController.describe_settings()}
    assert (rows["estimator"].default, rows["estimator"].allowed) == ("kalman", "kalman, ekf")
    from gustctl.margins import loop_margins         # the linear loop's margins are the linear filter's
    with pytest.raises(ValueError, match="estimator = ekf: the margins are those of the linear loop"):
        loop_margins(g.case_plant(), "lqr:estimator=ekf", sensors=Sensors(sample_rate=500.0))


# ---- batches -------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec", ["lqr", "tvlqr", "lqr:estimator=ekf"])
def test_batch_rows_equal_single_runs_with_their_seeds(spec):
    plant = g.case_plant(0.5, 1.0, 0.25)
    grid = time_grid(plant, 60)
    sensors = Sensors(sample_rate=50.0, **NOISE)
    actuator = Actuator(actuator_tau=0.02)
    batch = simulate_batch(plant, spec, [3, 8], grid, sensors=sensors, actuator=actuator)
    for i, seed in enumerate((3, 8)):
        one = simulate_closed_loop(plant, spec, grid, sensors=Sensors(sample_rate=50.0, seed=seed, **NOISE),
                                   actuator=actuator)
        assert batch.cost[i] == pytest.approx(one.cost, rel=1e-12)
        np.testing.assert_allclose(batch.u_samples[i], one.u_samples, rtol=1e-12, atol=1e-14)


# ---- the layer -----------------------------------------------------------------------------------
def test_estimators_import_no_controller_nor_loop():
    code = ("import sys, gustctl.estimators; "
            "print([m for m in sys.modules if m.startswith(('gustctl.controllers', 'gustctl.closedloop'))])")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_the_contract_is_abstract():
    with pytest.raises(TypeError):
        Estimator()
    assert str(ExtendedKalmanEstimator(lambda x, u, c: (x, np.eye(x.size)), lambda x, u, c: (x, np.eye(x.size)))) == "ekf"
