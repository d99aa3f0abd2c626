"""The gust probe and the chord averages of the field it has seen (gustctl.preview)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

import gustctl as g
from gustctl.preview import GustProbe, hat_kernel


def _probe(plant, rate=200.0, preview=1.5, **kw):
    c, U = plant.params.chord, plant.params.speed
    t0, tf = plant.horizon
    T = 1.0 / rate
    n = int(math.floor((tf - t0) / T))
    return GustProbe(plant.gust, c, U, preview=preview, period=T, t0=t0, n_samples=n, **kw), T, n


@pytest.mark.parametrize("y_over_c", [-0.004, 0.0, 0.003, 0.2, 0.5, 0.75, 0.995, 1.0, 1.004])
def test_hat_kernel_is_the_chord_average_of_a_hat_by_quadrature(y_over_c):
    chord, delta = 0.2, 0.002
    b = chord / 2
    y = y_over_c * chord

    def avg(yy):
        hat = lambda th: max(0.0, 1.0 - abs(b * (1 - math.cos(th)) - yy) / delta)  # noqa: E731
        pts = [math.acos(min(1.0, max(-1.0, 1 - x / b))) for x in (yy - delta, yy, yy + delta) if 0 < x < chord]
        return quad(lambda th: hat(th) * (1 - math.cos(th)) / math.pi, 0.0, math.pi, points=pts or None,
                    limit=200, epsabs=1e-14)[0]

    K, dK = hat_kernel(y, delta, chord)
    assert float(K) == pytest.approx(avg(y), abs=1e-12)
    if y_over_c in (0.0, 1.0):
        return                                   # K has a kink where the hat's centre meets an edge
    h = 1e-7
    assert float(dK) == pytest.approx((avg(y + h) - avg(y - h)) / (2 * h), rel=1e-4, abs=1e-6)


def test_hat_kernels_are_a_partition_of_unity_over_the_chord():
    chord, delta = 0.2, 0.003
    y = np.arange(-5, 80) * delta + 0.37 * delta
    K, dK = hat_kernel(y, delta, chord)
    assert K.sum() == pytest.approx(1.0, abs=1e-13)
    assert abs(dK.sum()) < 1e-9 / delta


def test_a_noise_free_probe_gives_the_true_chord_averages_to_second_order():
    plant = g.case_plant(gust_ratio=1.25, gust_width=3.0)
    U = plant.params.speed
    errors = []
    for rate in (100.0, 200.0, 400.0):
        probe, T, n = _probe(plant, rate)
        m = np.arange(n)
        G, Gd = probe.averages(probe.readings(), n - 1, m)
        Gt, _ = plant.gust_averages(m * T)
        errors.append(np.abs(G - Gt).max() / U)
    assert errors[1] < 3e-5                                   # 200 Hz: 2e-5 of U
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.1)   # O(Delta^2)
    assert errors[1] / errors[2] == pytest.approx(4.0, rel=0.1)


def test_lattice_and_off_lattice_averages_agree():
    plant = g.case_plant(gust_ratio=0.75, gust_width=1.0, gust="top-hat:edge=0.3")
    probe, T, n = _probe(plant, 200.0, preview=0.5)
    rd = probe.readings()
    for k in (0, 40, n - 1):
        m = np.arange(k, n)
        for phase in (0.0, 0.5):
            G, Gd = probe.averages(rd, k, m, phase)
            Ga, Gda = probe.averages_at(rd, k, (m + phase) * T)
            assert np.allclose(G, Ga, rtol=0, atol=1e-12)
            # K' has a square-root singularity in its slope where a hat's centre is at the trailing
            # edge (the chord weight is singular there): round-off in y is amplified to ~1e-6.
            assert np.allclose(Gd, Gda, rtol=0, atol=1e-5 * np.abs(Gd).max() + 1e-12)


@pytest.mark.parametrize("beyond", ["hold", "zero"])
def test_the_probe_reveals_nothing_beyond_its_reach(beyond):
    plant = g.case_plant(gust_ratio=1.0, gust_width=3.0)
    probe, T, n = _probe(plant, 200.0, preview=1.0, beyond=beyond)
    rd = probe.readings()
    k = 150
    m = np.arange(k, n)
    G, Gd = probe.averages(rd, k, m)
    tampered = rd.copy()
    tampered[k + 1 + probe.j_back:] = 123.0                 # readings the probe has not taken yet
    G2, Gd2 = probe.averages(tampered, k, m)
    assert np.array_equal(G, G2) and np.array_equal(Gd, Gd2)
    # Far beyond the probe (the whole chord in unseen air) the assumption alone is left.
    far = m > k + (probe.lead + probe.chord) / probe.delta + 2
    last = rd[k + probe.j_back]
    assert np.allclose(G[far], last if beyond == "hold" else 0.0, atol=1e-12 * plant.params.speed)
    assert np.allclose(Gd[far], 0.0, atol=1e-9)
    # Up to the preview the estimate is the truth (to the interpolation error).
    near = (m - k) * probe.delta <= probe.lead - probe.delta
    Gt, _ = plant.gust_averages(m[near] * T)
    assert np.abs(G[near] - Gt).max() < 3e-5 * plant.params.speed
    # ... and beyond it the assumption shows.
    Gt_all, _ = plant.gust_averages(m * T)
    assert np.abs(G - Gt_all).max() > 0.01 * plant.params.speed


def test_probe_noise_is_seeded_and_of_the_stated_size():
    plant = g.case_plant(gust_ratio=0.5, gust_width=3.0)
    probe, T, n = _probe(plant, 200.0, noise=0.05)
    a = probe.readings(np.random.default_rng(1))
    b = probe.readings(np.random.default_rng(1))
    c = probe.readings(np.random.default_rng(2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.std(a - probe.truth) == pytest.approx(0.05, rel=0.1)
    assert np.array_equal(probe.readings(None), probe.truth)


def test_air_velocity_is_the_frozen_field_the_wing_meets():
    plant = g.case_plant(gust_ratio=1.0, gust_width=2.0)
    c, U = plant.params.chord, plant.params.speed
    t = np.linspace(-0.5, 3.0, 57)
    x = 0.3 * c
    assert np.allclose(plant.gust.air_velocity(U * t - x, c, U), plant.gust.velocity(x, t, U))
    turb = g.case_plant(gust_ratio=0.5, gust_width=2.0, gust="von-karman:intensity=0.1,length_scale=4,seed=3").gust
    xi = np.linspace(-c, 5 * c, 31)
    assert np.allclose(turb.air_velocity(xi, c, U),
                       turb.base.air_velocity(xi, c, U) + turb.field.velocity(xi, c, U))


def test_probe_settings_are_checked():
    plant = g.case_plant()
    c, U = plant.params.chord, plant.params.speed
    with pytest.raises(ValueError, match="preview"):
        GustProbe(plant.gust, c, U, preview=-1.0, period=0.005, t0=0.0, n_samples=10)
    with pytest.raises(ValueError, match="beyond"):
        GustProbe(plant.gust, c, U, preview=1.0, period=0.005, t0=0.0, n_samples=10, beyond="guess")
    with pytest.raises(ValueError, match="probe_noise"):
        GustProbe(plant.gust, c, U, preview=1.0, period=0.005, t0=0.0, n_samples=10, noise=-0.1)


@pytest.mark.parametrize("beyond", ["hold", "zero"])
def test_averages_at_sparse_positions_are_the_dense_correlation(beyond):
    """Only the positions asked for are correlated (any order, repeats, beyond the probe's reach):
    the values of the dense correlation of all the readings the chord sees there."""
    plant = g.case_plant(gust_ratio=1.0, gust_width=3.0)
    probe, T, n = _probe(plant, 500.0, preview=1.5, beyond=beyond, noise=0.05)
    rd = probe.readings(np.random.default_rng(3))
    k = 120
    for phase in (0.0, 0.5):
        i0, K, dK, _, _ = probe._table(phase)
        m = np.array([n - 1, k, k + 7, k + 7, k + 400, k + 1000, k + 3, n // 2])
        G, Gd = probe.averages(rd, k, m, phase)
        n_known = k + 1 + probe.j_back
        f = np.where(np.arange(rd.size) < n_known, rd, rd[n_known - 1] if beyond == "hold" else 0.0)
        lo = -i0 - (K.size - 1) + probe.j_back           # the reading index of m = 0, tap K.size - 1
        f = np.concatenate([f, np.full(K.size + 10, f[-1] if beyond == "hold" else 0.0)])
        dense = np.convolve(f[lo:], K, "valid")
        dense_dot = probe.speed * np.convolve(f[lo:], dK, "valid")
        assert np.allclose(G, dense[m], rtol=0, atol=1e-13) and np.allclose(Gd, dense_dot[m], rtol=0, atol=1e-11)


def test_an_average_reads_no_reading_after_its_reading_lag():
    """G at sample m reads no reading of a sample after m - reading_lag: a later one changes nothing
    (what lets a receding-horizon law keep the averages it has), those just before it do."""
    plant = g.case_plant(gust_ratio=1.0, gust_width=3.0)
    probe, T, n = _probe(plant, 200.0, preview=1.0)
    rd = probe.readings()
    for phase in (0.0, 0.5):
        lag = probe.reading_lag(phase)
        m = np.array([300])
        k = n - 1
        G = probe.averages(rd, k, m, phase)[0]
        later, at = rd.copy(), rd.copy()
        later[probe.j_back + m[0] - lag + 1:] += 1.0
        at[probe.j_back + m[0] - lag - 3:probe.j_back + m[0] - lag + 1] += 1.0
        assert probe.averages(later, k, m, phase)[0] == G
        assert probe.averages(at, k, m, phase)[0] != G
