"""Frozen turbulence: spectra, realisations and their chord averages against independent references."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.signal import welch

from gustctl.turbulence import FrozenTurbulence, dryden_spectrum, von_karman_spectrum

CHORD, SPEED = 0.1, 0.2


@pytest.mark.parametrize("psd", [von_karman_spectrum, dryden_spectrum])
def test_spectra_integrate_to_the_variance(psd):
    total = sum(quad(lambda w: float(psd(w, 0.3, 0.4)), a, b, limit=200)[0]
                for a, b in [(0, 1), (1, 100), (100, 1e4), (1e4, np.inf)])
    assert total == pytest.approx(0.09, rel=1e-4)


def test_same_seed_same_field_other_seed_another():
    t = np.linspace(0, 4, 301)
    a = FrozenTurbulence("von-karman", 0.1, 4.0, seed=3).chord_averages(t, CHORD, SPEED)
    b = FrozenTurbulence("von-karman", 0.1, 4.0, seed=3).chord_averages(t, CHORD, SPEED)
    c = FrozenTurbulence("von-karman", 0.1, 4.0, seed=4).chord_averages(t, CHORD, SPEED)
    np.testing.assert_array_equal(a[0], b[0])
    assert np.max(np.abs(a[0] - c[0])) > 0.1 * np.std(a[0])


@pytest.mark.parametrize("spectrum", ["von-karman", "dryden"])
def test_chord_averages_match_mode_sums_quadrature_and_finite_differences(spectrum):
    field = FrozenTurbulence(spectrum, 0.1, 2.0, seed=7)
    sigma = 0.1 * SPEED
    t = np.linspace(-0.3, 4.0, 23)
    G, G_dot = field.chord_averages(t, CHORD, SPEED)
    G_ex, G_dot_ex = field.chord_averages_exact(t, CHORD, SPEED)
    assert np.max(np.abs(G - G_ex)) < 1e-8 * sigma
    assert np.max(np.abs(G_dot - G_dot_ex)) < 1e-7 * np.std(G_dot_ex)
    # Independent of the Bessel closed form: Gauss-Legendre over theta0 of the field itself.
    nodes, weights = np.polynomial.legendre.leggauss(300)
    theta0 = 0.5 * math.pi * (nodes + 1.0)
    weight = 0.5 * weights * (1.0 - np.cos(theta0))
    x = 0.5 * CHORD * (1.0 - np.cos(theta0))
    G_quad = np.array([field.velocity(SPEED * tk - x, CHORD, SPEED) @ weight for tk in t])
    assert np.max(np.abs(G_ex - G_quad)) < 1e-12 * sigma
    h = 1e-6
    fd = (field.chord_averages_exact(t + h, CHORD, SPEED)[0] - field.chord_averages_exact(t - h, CHORD, SPEED)[0]) / (2 * h)
    assert np.max(np.abs(fd - G_dot_ex)) < 1e-6 * np.std(G_dot_ex)


@pytest.mark.parametrize("spectrum", ["von-karman", "dryden"])
def test_realisations_have_the_target_spectrum_and_variance(spectrum):
    """Fixed seeds: Welch estimates of the realised field within 15 % of the target PSD in every
    log band between 4 domain wavenumbers and half the cut-off, and the mean variance within 10 % of the
    resolved band's."""
    ratios, variances = [], []
    for seed in range(16):
        field = FrozenTurbulence(spectrum, 0.1, 4.0, seed=seed)
        xi, w = field.sample_grid(CHORD, SPEED)
        dx = xi[1] - xi[0]
        f, S = welch(w, fs=1.0 / dx, nperseg=8192)
        omega, phi = 2 * np.pi * f, S / (2 * np.pi)               # per rad/m, one-sided
        ratios.append(phi / np.where(omega > 0, field.psd(omega, CHORD, SPEED), np.inf))
        variances.append(w.var() / field.band_variance(CHORD, SPEED))
        omega_cut = 2 * np.pi / (field.cutoff * CHORD)
    ratio = np.mean(ratios, axis=0)
    edges = np.geomspace(4 * omega[1], 0.5 * omega_cut, 9)
    for lo, hi in zip(edges[:-1], edges[1:]):
        band = (omega >= lo) & (omega < hi)
        assert abs(np.mean(ratio[band]) - 1) < 0.15, (lo, hi, np.mean(ratio[band]))
    assert abs(np.mean(variances) - 1) < 0.1       # one realisation: about 12 % spread


def test_zero_intensity_is_still_air_and_bad_settings_name_themselves():
    G, G_dot = FrozenTurbulence(intensity=0.0).chord_averages(np.linspace(0, 1, 5), CHORD, SPEED)
    assert not G.any() and not G_dot.any()
    with pytest.raises(ValueError, match="spectrum must be one of von-karman, dryden"):
        FrozenTurbulence("kolmogorov")
    with pytest.raises(ValueError, match="length_scale must be > 0"):
        FrozenTurbulence(length_scale=-1)
    with pytest.raises(ValueError, match="seed must be an integer"):
        FrozenTurbulence(seed=1.5)
