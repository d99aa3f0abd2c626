"""The plant: equilibrium, limits, and every Jacobian entry against complex step of the model."""

import math

import numpy as np
import pytest

import gustctl as g
from gustctl.plant import mgk_terms

from conftest import paper_plant

H = 1e-30   # complex-step size


def complex_step(plant, x, u, G, Gd):
    """df/dx, df/du, dC_L/dx, dC_L/du of the model itself by complex step."""
    c = plant.coefficients

    def evaluate(xc, uc):
        r = mgk_terms(c, xc[0], xc[1], xc[2], uc, G, Gd, xp=np)
        return np.array([r.theta_rate, r.theta_dot_rate, r.q_rate], dtype=complex), r.cl

    f_x = np.empty((3, 3))
    cl_x = np.empty(3)
    for j in range(3):
        xc = np.array(x, dtype=complex)
        xc[j] += 1j * H
        f, cl = evaluate(xc, complex(u))
        f_x[:, j] = f.imag / H
        cl_x[j] = np.imag(cl) / H
    f, cl = evaluate(np.array(x, dtype=complex), u + 1j * H)
    return f_x, f.imag / H, cl_x, np.imag(cl) / H


def random_points(plant, rng, n):
    t_exit = plant.t_exit
    ts = np.concatenate([rng.uniform(0.02, t_exit - 0.02, n), rng.uniform(t_exit + 0.01, t_exit + 2, n // 2),
                         [-0.5]])
    for t in ts:
        x = np.array([plant.params.theta_ref + rng.normal(0, 0.3), rng.normal(0, 2.0), rng.uniform(0.05, 1.0)])
        yield t, x, rng.normal(0, 30.0)


@pytest.mark.parametrize("pitch_axis", [0.0, 0.25, 0.5])
@pytest.mark.parametrize("gust_ratio, width", [(1.25, 3.0), (0.5, 1.0)])
def test_jacobians_match_complex_step(pitch_axis, gust_ratio, width, rng):
    plant = paper_plant(gust_ratio, width, pitch_axis)
    worst = 0.0
    inside = 0
    for t, x, u in random_points(plant, rng, 12):
        G, Gd = (float(v) for v in plant.gust_averages(t))
        inside += G != 0.0
        jac = plant.jacobians(x, u, G=G, G_dot=Gd)
        ref = complex_step(plant, x, u, G, Gd)
        for a, b in zip(jac, ref):
            a, b = np.asarray(a, float), np.asarray(b, float)
            err = np.max(np.abs(a - b) / (1.0 + np.abs(b)))
            worst = max(worst, err)
            assert err < 1e-13, (t, x, u, a, b)
    assert inside >= 10        # most points really are in the gust
    assert 0.0 <= worst < 1e-13 and np.isfinite(worst)


def test_jacobians_vectorised_match_pointwise(rng):
    plant = paper_plant(1.0, 3.0, 0.25)
    t = rng.uniform(0, plant.t_exit, 7)
    X = np.column_stack([rng.normal(0.1, 0.2, 7), rng.normal(0, 1, 7), rng.uniform(0.2, 1, 7)])
    U = rng.normal(0, 10, 7)
    J = plant.jacobians(X, U, t)
    for i in range(7):
        Ji = plant.jacobians(X[i], U[i], t[i])
        for a, b in zip(J, Ji):
            np.testing.assert_allclose(np.asarray(a)[i], b, rtol=1e-15, atol=0)


def test_reference_is_equilibrium_with_paper_values():
    plant = paper_plant(1.25, 3.0)
    x = plant.reference_state
    f = plant.dynamics(x, 0.0, G=0.0, G_dot=0.0)
    np.testing.assert_allclose(f, 0.0, atol=1e-15)
    assert plant.lift(x, 0.0, G=0.0, G_dot=0.0) == pytest.approx(0.39, abs=1e-15)
    assert x[2] == 0.94
    assert x[0] == pytest.approx(math.radians(5))
    # Before the gust arrives the model is at rest at the reference.
    assert plant.lift(x, 0.0, t=-1.0) == pytest.approx(0.39, abs=1e-15)


@pytest.mark.parametrize("pitch_axis", [0.0, 0.25, 0.5, 0.8])
def test_alpha_eff_reduces_to_quasi_steady_in_uniform_flow(pitch_axis):
    p = g.xu2022(pitch_axis=pitch_axis)
    plant = g.Plant(p)
    b, a, U = p.semichord, p.a, p.speed
    for theta, theta_dot in [(1e-3, 2e-3), (1e-4, -5e-4), (2e-5, 1e-5)]:
        alpha = plant.alpha_eff(np.array([theta, theta_dot, 0.9]), G=0.0, G_dot=0.0)
        classical = theta + b * (0.5 - a) * theta_dot / U         # paper Eq. (4)
        # agreement to first order: the difference is O(theta^3)
        assert abs(alpha - classical) <= theta ** 3


def test_gust_raises_alpha_eff_for_positive_ratio():
    up, down = paper_plant(1.0, 3.0), paper_plant(-1.0, 3.0)
    x = up.reference_state
    t = 0.5 * up.t_exit
    assert up.alpha_eff(x, t) > math.sin(x[0]) > down.alpha_eff(x, t)


def test_added_mass_feed_through():
    plant = paper_plant(0.5, 3.0, 0.25)
    x = plant.reference_state
    d = plant.lift(x, 1.0, G=0.0, G_dot=0.0) - plant.lift(x, 0.0, G=0.0, G_dot=0.0)
    assert d == pytest.approx(plant.params.added_mass_gain, rel=1e-12)
    assert plant.params.added_mass_gain == pytest.approx(-math.pi * -0.5 * 0.05 ** 2 / 0.2 ** 2)


def test_linearisation_matches_model():
    plant = paper_plant(1.25, 3.0)
    sys = plant.linearize()
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    jac = plant.jacobians(plant.reference_state, 0.0, G=0.0, G_dot=0.0)
    np.testing.assert_allclose(A, jac.f_x)
    np.testing.assert_allclose(B[:, 0], jac.f_u)
    # The disturbance channels agree with central differences of the model in G and G_dot.
    x0 = plant.reference_state
    for col, (dG, dGd) in ((1, (1e-6, 0)), (2, (0, 1e-6))):
        fp = plant.dynamics(x0, 0.0, G=dG, G_dot=dGd)
        fm = plant.dynamics(x0, 0.0, G=-dG, G_dot=-dGd)
        np.testing.assert_allclose(B[:, col], (fp - fm) / 2e-6, rtol=1e-7, atol=1e-12)
        yp = plant.lift(x0, 0.0, G=dG, G_dot=dGd)
        ym = plant.lift(x0, 0.0, G=-dG, G_dot=-dGd)
        assert D[0, col] == pytest.approx((yp - ym) / 2e-6, rel=1e-7, abs=1e-12)
    assert D[0, 0] == pytest.approx(plant.params.added_mass_gain)
    assert list(sys.input_labels) == ["u", "G", "G_dot"]
    assert list(sys.output_labels) == ["cl", "theta", "theta_dot"]


def test_linear_model_predicts_small_gust_response():
    plant = paper_plant(0.01, 3.0)
    traj = g.simulate(plant, grid=g.time_grid(plant, 800, spacing="uniform"))
    A, B, C, D = plant.linear_matrices()
    G, Gd = plant.gust_averages(traj.t)
    import control
    lin = control.ss(A, B, C, D)
    resp = control.forced_response(lin, traj.t, np.vstack([np.zeros_like(G), G, Gd]))
    dcl = traj.cl - traj.cl_ref
    err = np.max(np.abs(resp.outputs[0] - dcl))
    assert err < 0.02 * np.max(np.abs(dcl))        # nonlinearity is small at GR = 0.01


def test_nonlinear_iosystem_adapter_matches_simulation():
    import control
    plant = paper_plant(0.5, 3.0)
    traj = g.simulate(plant, grid=g.time_grid(plant, 400, spacing="uniform"))
    io = plant.as_nonlinear_iosystem()
    resp = control.input_output_response(io, traj.t, np.zeros_like(traj.t), X0=plant.reference_state,
                                         solve_ivp_kwargs=dict(rtol=1e-9, atol=1e-11))
    np.testing.assert_allclose(resp.outputs[0], traj.cl, atol=1e-6)


def test_state_shape_is_checked():
    plant = paper_plant()
    with pytest.raises(ValueError, match="3 components"):
        plant.dynamics(np.zeros(2))
