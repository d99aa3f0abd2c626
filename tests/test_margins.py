"""Margins of the linear loops (gustctl.margins) against python-control on loops built by hand."""

import math
import warnings

import control
import numpy as np
import pytest

import gustctl as g
from gustctl.margins import LINEAR_CONTROLLERS, loop_margins, loop_transfer

RATE = 500.0
T = 1.0 / RATE


@pytest.fixture(scope="module")
def plant():
    return g.case_plant(gust_ratio=1.25, gust_width=3.0, pitch_axis=0.25)


def _measured_plant_by_hand(plant, delay=0):
    """u -> [C_L, theta, theta_dot] sampled while the previous command is held: c2d of the plant without
    its feed-through, plus D z^-1 on the lift, behind z^-d."""
    A, B, C, Dm = plant.linear_matrices()
    Pd = control.c2d(control.ss(A, B[:, [0]], C, np.zeros((3, 1))), T, method="zoh")
    feed = control.ss([[0.0]], [[1.0]], [[Dm[0, 0]], [0.0], [0.0]], np.zeros((3, 1)), T)     # D z^-1 on C_L
    P = Pd + feed
    if delay:
        z = control.tf([1, 0], [1], T)
        P = P * control.ss(1 / z ** delay)
    return P


def _margins(L):
    gm, pm, _, wpc, wgc, _ = control.stability_margins(L)
    return gm, pm, wgc


def _frd_margins(L):
    """python-control's margins of the loop's frequency response on a dense grid (its method="frd")."""
    w = np.logspace(math.log10(2 * math.pi * 1e-4), math.log10(math.pi / T * (1 - 1e-6)), 6000)
    return control.stability_margins(control.frd(L, w), returnall=True)


def _stable(L):
    return bool(np.all(np.abs(control.poles(control.feedback(L, 1))) < 1.0))


def test_proportional_margins_match_python_control_on_the_loop_built_by_hand(plant):
    """P K=500 at 500 Hz: the solved law u_k = -K (C_L,k - D u_{k-1}) / (1 + K D), i.e. the controller
    K_c(z) = -(K/(1+KD)) / (1 - (KD/(1+KD)) z^-1) on the lift, broken at the actuator input."""
    K, D = 500.0, plant.params.added_mass_gain
    assert K * D == pytest.approx(49.09, abs=0.01)
    gmix = K * D / (1 + K * D)
    Kc = control.tf([-K / (1 + K * D), 0.0], [1.0, -gmix], T)
    L_hand = -(control.ss(Kc) * _measured_plant_by_hand(plant)[0, 0])
    gm, pm, wgc = _margins(L_hand)                  # python-control's polynomial method holds here
    m = loop_margins(plant, "proportional:gain=500", sensors=g.Sensors(sample_rate=RATE))
    assert m.stable and m.sample_period_s == T
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-6)
    assert m.gain_crossover_hz == pytest.approx(wgc / (2 * math.pi), rel=1e-6)
    assert m.delay_margin_s == pytest.approx(math.radians(pm) / wgc, rel=1e-6)
    assert m.delay_margin_samples == pytest.approx(m.delay_margin_s / T)
    # The gain margin sits at the Nyquist frequency, where L(-1) is real (python-control's roots miss
    # it): a factor on the loop just below it is stable, just above it is not.
    assert m.gain_margin == m.gain_margin_upper == pytest.approx(-1 / float(np.real(L_hand(-1.0))), rel=1e-9)
    assert 1.5 < m.gain_margin < 3
    assert _stable(0.99 * m.gain_margin * L_hand) and not _stable(1.01 * m.gain_margin * L_hand)
    # The naive reading the issue quotes: the gain times the lift channel has K D = 49 of feed-through,
    # so |L| never crosses 1 and python-control finds no margins at all.
    naive = control.margin(K * plant.linearize()["cl", "u"])
    assert all(not math.isfinite(float(v)) for v in naive[:2])
    # The loop closed is the loop the law runs: x_{k+1} = (Ad - Bd g C_cl) x_k.
    A, B, C, _ = plant.linear_matrices()
    sampled = control.c2d(control.ss(A, B[:, [0]], C[[0]], 0), T)
    Ad, Bd = np.asarray(sampled.A), np.asarray(sampled.B)
    expected = np.linalg.eigvals(Ad - (K / (1 + K * D)) * Bd @ C[[0]])
    poles = control.poles(control.feedback(m.loop, 1))
    assert all(np.min(np.abs(poles - p)) < 1e-6 for p in expected)


def _model_commands(Kc, ys):
    A, B, C, Dm = (np.asarray(M, float) for M in (Kc.A, Kc.B, Kc.C, Kc.D))
    s, out = np.zeros(A.shape[0]), []
    for y in ys:
        out.append(float((C @ s + Dm @ y)[0]))
        s = A @ s + B @ y
    return np.array(out)


@pytest.mark.parametrize("name,delay", [("lqr", 0), ("lqr", 2), ("tvlqr", 0), ("proportional", 1)])
def test_the_controller_model_in_the_loop_is_the_controller(plant, name, delay):
    """K_c of the loop reproduces the controller's own commands on arbitrary measurements (after the
    Kalman covariance has settled; tvlqr with its gains frozen at the loop's instant)."""
    from gustctl.controllers import make_controller

    sensors, actuator = g.Sensors(sample_rate=RATE, noise_cl=0.01), g.Actuator(delay_samples=delay)
    ctrl = make_controller(name).setup(plant, g.time_grid(plant, 200), sensors, actuator)
    _, Kc, info = loop_transfer(plant, ctrl, instant=0.5)
    if name == "tvlqr":
        k = int(round((info["instant"] - ctrl.sample_times_[0]) / T))
        ctrl.gains_[:] = ctrl.gains_[k]
    ctrl.reset()
    ref = np.array([plant.cl_ref, plant.params.theta_ref, 0.0])
    n_warm, n = 600, 300
    for i in range(n_warm):                                  # at the reference: the estimate stays zero
        ctrl.command(i * T, ref)
    ys = np.random.default_rng(1).normal(scale=[0.02, 0.01, 0.1], size=(n, 3))
    real = np.array([float(ctrl.command((n_warm + i) * T, ref + y)[0]) for i, y in enumerate(ys)])
    model = _model_commands(Kc, ys)
    assert np.max(np.abs(real - model)) < 1e-8 * np.max(np.abs(real)) + 1e-12


@pytest.mark.parametrize("name,rate", [("lqr", 500.0), ("tvlqr", 500.0), ("lqr", 1000.0)])
def test_lqr_margins_match_python_control_on_the_loop_built_by_hand(plant, name, rate):
    """LQR and TVLQR (frozen at t = 1 s): the API's crossovers are python-control's on the frequency
    response of -K_c P, P discretised by hand and K_c the verified controller model; the gain margins
    and the delay margin flip the closed loop's stability where they say."""
    global T
    T_saved, T = T, 1.0 / rate
    try:
        sensors = g.Sensors(sample_rate=rate)
        _, Kc, _ = loop_transfer(plant, name, sensors=sensors, instant=1.0)
        L_hand = -(Kc * _measured_plant_by_hand(plant))
        gms, pms, _, wpcs, wgcs, _ = (np.atleast_1d(v) for v in _frd_margins(L_hand))
        m = loop_margins(plant, name, sensors=sensors, instant=1.0)
        assert m.stable and m.phase_margin_deg == pytest.approx(min(pms), abs=0.05)
        assert m.gain_crossover_hz == pytest.approx(wgcs[np.argmin(pms)] / (2 * math.pi), rel=1e-3)
        assert m.gain_margin_lower == pytest.approx(max(x for x in gms if x < 1), rel=1e-3)
        for factor in (m.gain_margin_lower, m.gain_margin_upper):
            assert _stable(factor * (1.02 if factor < 1 else 0.98) * L_hand)
            assert not _stable(factor * (0.98 if factor < 1 else 1.02) * L_hand)
        z = control.tf([1, 0], [1], T)
        d = m.delay_margin_samples
        assert 0.5 < d < 5 and _stable(L_hand * control.ss(1 / z ** math.floor(d)))
        assert not _stable(L_hand * control.ss(1 / z ** math.ceil(d)))
        assert 1.0 < m.peak_sensitivity < 5
        if name == "tvlqr":
            assert m.instant_s == pytest.approx(1.0, abs=T)
    finally:
        T = T_saved


def test_an_actuator_delay_is_in_the_loop(plant):
    """Two samples of actuator delay: the loop is -K_c z^-2 P (the same system as built by hand: equal
    responses and closed-loop poles; python-control's root finding may order its crossovers differently
    on this 11-state loop, so the margins are compared on its frequency response)."""
    sensors = g.Sensors(sample_rate=RATE)
    m0 = loop_margins(plant, "lqr", sensors=sensors)
    m2 = loop_margins(plant, "lqr", sensors=sensors, actuator=g.Actuator(delay_samples=2))
    L2, Kc2, _ = loop_transfer(plant, "lqr", sensors=sensors, actuator=g.Actuator(delay_samples=2))
    L_hand = -(Kc2 * _measured_plant_by_hand(plant, delay=2))
    z = np.exp(2j * math.pi * m2.frequency_hz * T)
    np.testing.assert_allclose(np.asarray(L_hand(z)).ravel(), m2.loop_response, rtol=1e-7)
    p_api = np.sort_complex(control.poles(control.feedback(L2, 1)))
    p_hand = np.sort_complex(control.poles(control.feedback(L_hand, 1)))
    np.testing.assert_allclose(np.abs(p_api).max(), np.abs(p_hand).max(), rtol=1e-9)
    assert m2.phase_margin_deg == pytest.approx(min(np.atleast_1d(_frd_margins(L2)[1])), abs=0.05)
    assert m2.delay_samples == 2 and m2.phase_margin_deg < m0.phase_margin_deg
    assert m2.delay_margin_s < m0.delay_margin_s


def test_continuous_proportional_loop_and_gust_sensitivity(plant):
    K, D = 500.0, plant.params.added_mass_gain
    A, B, C, _ = plant.linear_matrices()
    L_hand = (K / (1 + K * D)) * control.ss(A, B[:, [0]], C[[0]], 0)
    m = loop_margins(plant, "proportional:gain=500", sensors=g.Sensors(sample_rate="continuous"))
    assert m.sample_period_s is None and m.delay_margin_samples is None
    assert m.phase_margin_deg == pytest.approx(_margins(L_hand)[1], rel=1e-6)
    assert m.delay_margin_s == pytest.approx(math.radians(m.phase_margin_deg) / (2 * math.pi * m.gain_crossover_hz))
    # Gust to C_L: the solved law scales the uncontrolled response by (1 - g D) / (1 + L) exactly.
    g_eff = K / (1 + K * D)
    expect = m.gust_open * (1 - g_eff * D) / (1 + m.loop_response)
    np.testing.assert_allclose(m.gust_closed, expect, rtol=1e-6)
    assert m.gust_sensitivity_low < 1e-3, "the pitch-acceleration loop removes quasi-steady gust lift"


def test_only_linear_laws_have_a_loop(plant):
    assert LINEAR_CONTROLLERS == ("proportional", "lqr", "tvlqr")
    for spec in ("mpc", "optimal", "none"):
        with pytest.raises(ValueError, match="no linear loop"):
            loop_margins(plant, spec)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # the naive law warns that it diverges
        naive = loop_margins(plant, "proportional:gain=500,mode=naive", sensors=g.Sensors(sample_rate=RATE))
    assert not naive.stable, "K D = 49 > 1: the unsolved sampled law is unstable, and the loop says so"
