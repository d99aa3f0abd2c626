"""Chord averages G, G_dot against an independent adaptive quadrature with breakpoints."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

import gustctl as g
from gustctl import gusts

C, U = 0.1, 0.2
B = C / 2


def reference_averages(gust, t):
    """scipy quad in theta0, split at the chord stations of the gust's breakpoints."""
    s_breaks = [0.0, *gust.interior_breakpoints, 1.0]
    pts = []
    for s in s_breaks:
        x = U * t - s * gust.width
        if 0 < x < C:
            pts.append(math.acos(1 - x / B))
    edges = [0.0, *sorted(pts), math.pi]

    def integrate(fun):
        total = 0.0
        for lo, hi in zip(edges[:-1], edges[1:]):
            total += quad(fun, lo, hi, epsabs=1e-14, epsrel=1e-13, limit=200)[0]
        return total

    w = lambda th: (1 - math.cos(th)) / math.pi  # noqa: E731
    G = integrate(lambda th: float(gust.velocity(B * (1 - math.cos(th)), t, U)) * w(th))
    Gd = integrate(lambda th: float(gust.velocity_rate(B * (1 - math.cos(th)), t, U)) * w(th))
    return G, Gd


GUSTS = [
    g.SineSquaredGust(1.25, 3 * C),
    g.SineSquaredGust(0.5, 1 * C),
    g.SineSquaredGust(-0.75, 0.4 * C),
    g.TopHatGust(1.0, 2 * C, edge=0.2),
    g.TabulatedGust(np.linspace(0, 1, 9), np.sin(np.pi * np.linspace(0, 1, 9)) ** 3, 0.8, 2 * C),
]


def edge_times(gust):
    """Times when a gust breakpoint lies on the chord (front, rear, interior kinks), and others."""
    ts = []
    for s in (0.0, *gust.interior_breakpoints, 1.0):
        for frac in (0.013, 0.37, 0.81):      # breakpoint at 1.3 %, 37 %, 81 % chord
            ts.append((s * gust.width + frac * C) / U)
    ts += [0.0, (gust.width + C) / U, (gust.width + C) / U + 0.1]
    return np.array(ts)


@pytest.mark.parametrize("gust", GUSTS, ids=lambda gu: f"{gu.name}-{gu.width / C:g}c")
def test_chord_averages_match_quad(gust):
    t = edge_times(gust)
    G, Gd = gust.chord_averages(t, C, U)
    scale_G = abs(gust.gust_ratio) * U
    scale_Gd = scale_G * U / gust.width * 10
    for ti, Gi, Gdi in zip(t, G, Gd):
        Gr, Gdr = reference_averages(gust, ti)
        assert abs(Gi - Gr) <= 1e-12 * scale_G, (ti, Gi, Gr)
        assert abs(Gdi - Gdr) <= 1e-12 * scale_Gd, (ti, Gdi, Gdr)


def test_g_dot_is_time_derivative_of_g():
    gust = g.SineSquaredGust(1.0, 1.5 * C)
    t = np.array([0.11, 0.3, 0.52, 0.9, 1.17])
    h = 1e-5
    Gp, _ = gust.chord_averages(t + h, C, U)
    Gm, _ = gust.chord_averages(t - h, C, U)
    _, Gd = gust.chord_averages(t, C, U)
    np.testing.assert_allclose((Gp - Gm) / (2 * h), Gd, rtol=1e-7, atol=1e-9)


def test_fully_immersed_chord_has_closed_form():
    # Whole chord in a uniform-velocity region of a top-hat: G = -V_max, G_dot = 0.
    gust = g.TopHatGust(0.6, 10 * C, edge=0.05)
    t = np.array([(0.5 * gust.width + 0.05) / U])
    G, Gd = gust.chord_averages(t, C, U)
    assert G[0] == pytest.approx(-0.6 * U, abs=1e-15)
    assert Gd[0] == pytest.approx(0.0, abs=1e-15)


def test_outside_the_gust_is_zero():
    gust = g.SineSquaredGust(1.0, 3 * C)
    G, Gd = gust.chord_averages(np.array([-0.1, 0.0, 2.0001, 5.0]), C, U)
    np.testing.assert_array_equal(G, 0.0)
    np.testing.assert_array_equal(Gd, 0.0)


def test_gust_specs_name_their_options_and_change_the_result():
    assert gusts.parse_gust_spec("top-hat:edge=0.3") == ("top-hat", {"edge": 0.3})
    t = np.linspace(0.1, 2.5, 37)
    narrow = g.make_gust("top-hat:edge=0.3", 1.0, 2 * C).chord_averages(t, C, U)
    default = g.make_gust("top-hat", 1.0, 2 * C).chord_averages(t, C, U)
    np.testing.assert_array_equal(narrow[0], g.TopHatGust(1.0, 2 * C, edge=0.3).chord_averages(t, C, U)[0])
    assert np.max(np.abs(narrow[0] - default[0])) > 1e-3
    with pytest.raises(ValueError, match="no option 'edg'; valid: edge"):
        g.make_gust("top-hat:edg=0.3", 1.0, 0.3)
    with pytest.raises(ValueError, match="sine-squared shape by identity"):
        g.make_gust("1-cosine", 1.0, 0.3)
    with pytest.raises(ValueError, match="given twice"):
        g.make_gust("top-hat:edge=0.3", 1.0, 0.3, edge=0.2)


def test_turbulent_gust_adds_the_field_to_its_discrete_base():
    t = np.linspace(0, 4, 41)
    gust = g.make_gust("dryden:intensity=0.05,length_scale=2,seed=5,base=top-hat", 0.5, 2 * C)
    G, Gd = gust.chord_averages(t, C, U)
    Gb, Gdb = g.TopHatGust(0.5, 2 * C).chord_averages(t, C, U)
    Gt, Gdt = gust.field.chord_averages(t, C, U)
    np.testing.assert_allclose(G, Gb + Gt, rtol=0, atol=1e-16)
    np.testing.assert_allclose(Gd, Gdb + Gdt, rtol=0, atol=1e-15)
    assert np.std(Gt) > 0.01 * 0.05 * U
    assert gusts.gust_spec(gust) == "dryden:intensity=0.05,length_scale=2,seed=5,cutoff=0.25,base=top-hat"
    np.testing.assert_array_equal(gust.event_times(C, U), g.TopHatGust(0.5, 2 * C).event_times(C, U))


def test_tabulated_reproduces_smooth_profile():
    s = np.linspace(0, 1, 401)
    tab = g.TabulatedGust(s, np.sin(np.pi * s) ** 2, 1.0, 3 * C)
    ref = g.SineSquaredGust(1.0, 3 * C)
    t = np.linspace(0.05, 1.95, 11)
    np.testing.assert_allclose(tab.chord_averages(t, C, U)[0], ref.chord_averages(t, C, U)[0], atol=1e-7)


def test_tabulated_validation():
    with pytest.raises(ValueError, match="0 at both gust edges"):
        g.TabulatedGust([0, 0.5, 1], [0.1, 1, 0], 1.0, 0.3)
    with pytest.raises(ValueError, match="increase strictly"):
        g.TabulatedGust([0, 0.5, 0.4, 1], [0, 1, 1, 0], 1.0, 0.3)
    with pytest.raises(ValueError, match="edge must be"):
        g.TopHatGust(1.0, 0.3, edge=0.7)
    with pytest.raises(ValueError, match="unknown gust profile"):
        g.make_gust("square", 1.0, 0.3)
