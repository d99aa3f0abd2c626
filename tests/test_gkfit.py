import numpy as np
import pytest

from gustctl.gkfit import fit_gk, steady_lift


def test_fit_recovers_known_parameters_from_synthetic_data(rng):
    truth = dict(a1=4.6, a2=1.2, alpha0=np.radians(-5), sigma=np.radians(20))
    alpha = np.radians(np.linspace(0, 60, 61))
    clean = steady_lift(alpha, **truth)
    fit = fit_gk(alpha, clean)
    for k, v in truth.items():
        assert getattr(fit, k) == pytest.approx(v, rel=1e-7), k
    noisy = clean + rng.normal(0, 0.005, alpha.size)
    fit = fit_gk(alpha, noisy)
    assert fit.a1 == pytest.approx(4.6, rel=0.03)
    assert fit.a2 == pytest.approx(1.2, rel=0.05)
    assert fit.sigma == pytest.approx(np.radians(20), rel=0.03)
    assert fit.rms == pytest.approx(0.005, rel=0.3)


def test_fit_feeds_the_preset():
    import gustctl as g
    alpha = np.radians(np.linspace(0, 50, 30))
    fit = fit_gk(alpha, steady_lift(alpha, 5.0, 1.0, -0.1, 0.3))
    p = g.xu2022(**fit.overrides())
    assert p.a1 == pytest.approx(5.0) and p.provenance["a1"] == "user override"


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="same length"):
        fit_gk([0, 1, 2], [0, 1])
    with pytest.raises(ValueError, match="at least 6"):
        fit_gk([0, 0.1, 0.2], [0, 0.4, 0.8])
    with pytest.raises(ValueError, match="finite"):
        fit_gk(np.linspace(0, 1, 8), [0, np.nan, 1, 1, 1, 1, 1, 1])
