import math

import numpy as np
import pytest

import gustctl as g


def test_preset_values_and_derivations(params):
    p = params
    assert p.theta_ref == pytest.approx(math.radians(5))
    assert (p.q_ref, p.cl_ref, p.tau1, p.tau2, p.chord, p.speed, p.a2) == (0.94, 0.39, 0.382, 0.107, 0.1, 0.2, 1.2)
    assert p.alpha0 == pytest.approx(math.radians(-5))
    assert p.pitch_axis == 0.25 and p.a == pytest.approx(-0.5)
    # Derived so that the reference is exact at alpha_ref = sin(theta_ref).
    alpha_ref = math.sin(p.theta_ref)
    assert math.exp(-(alpha_ref / p.sigma) ** 2) == pytest.approx(0.94, abs=1e-15)
    assert math.degrees(p.sigma) == pytest.approx(20.075, abs=1e-3)
    assert p.a1 == pytest.approx(4.6071, abs=1e-4)
    assert p.added_mass_gain == pytest.approx(0.098175, abs=1e-6)    # spec: about 0.098
    assert g.xu2022(pitch_axis=0.0).added_mass_gain == pytest.approx(0.19635, abs=1e-5)
    assert g.xu2022(pitch_axis=0.5).added_mass_gain == 0.0
    assert set(p.provenance) >= {"sigma", "a1", "chord", "speed", "tau1"}


def test_overrides_recompute_derived_and_mark_provenance():
    p = g.xu2022(q_ref=0.9)
    assert math.exp(-(math.sin(p.theta_ref) / p.sigma) ** 2) == pytest.approx(0.9)
    assert p.provenance["q_ref"] == "user override"
    assert g.xu2022(a1=5.0).a1 == 5.0
    q = g.xu2022().replace(tau1=0.5)
    assert q.tau1 == 0.5 and q.provenance["tau1"] == "user override"
    with pytest.raises(ValueError, match="unknown parameter"):
        g.xu2022(chrd=1)


def test_parameters_are_immutable(params):
    with pytest.raises(Exception):
        params.chord = 1.0


@pytest.mark.parametrize("field, value, words", [
    ("chord", 0.0, "chord must be > 0"), ("speed", -1.0, "speed must be > 0"),
    ("tau1", 0.0, "tau1 must be > 0"), ("tau2", -0.1, "tau2 must be >= 0"),
    ("sigma", 0.0, "sigma must be > 0"), ("chord", float("nan"), "chord must be a finite"),
    ("a1", float("inf"), "a1 must be a finite"), ("pitch_axis", "x", "pitch_axis must be a finite"),
])
def test_bad_values_name_the_field_and_range(field, value, words):
    with pytest.raises(ValueError, match=words):
        g.xu2022(**{field: value})


def test_gust_validation():
    with pytest.raises(ValueError, match="gust_width must be > 0"):
        g.SineSquaredGust(1.0, 0.0)
    with pytest.raises(ValueError, match="gust_ratio must be a finite"):
        g.SineSquaredGust(float("nan"), 0.3)
    assert g.SineSquaredGust(-0.5, 0.3).gust_ratio == -0.5      # downward gust allowed
    G, Gd = g.SineSquaredGust(0.0, 0.3).chord_averages(np.linspace(0, 2, 5), 0.1, 0.2)
    assert np.all(G == 0) and np.all(Gd == 0)


def test_params_dict_round_trip(params):
    assert g.MGKParams.from_dict(params.to_dict()) == params
