"""Fit the Goman-Khrabrov curves to a wing's steady C_L-alpha data.

In steady flow ``q = q0(alpha)`` and the mGK lift is::

    C_L(alpha) = a1 alpha q0(alpha) + a2 (alpha - alpha0) (1 - q0(alpha)),
    q0(alpha)  = exp(-(alpha / sigma)^2)

(``docs/problem.md``, "The mGK model"; paper Eqs. 2-3, Fig. 1). :func:`fit_gk` estimates
``a1, a2, alpha0, sigma`` by nonlinear least squares, started from the
attached slope at small angles and a line through the separated data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GKFit", "fit_gk", "steady_lift"]


def steady_lift(alpha, a1: float, a2: float, alpha0: float, sigma: float) -> np.ndarray:
    """Steady mGK lift curve ``C_L(alpha)`` [-] for ``alpha`` [rad]."""
    alpha = np.asarray(alpha, dtype=float)
    q0 = np.exp(-(alpha / sigma) ** 2)
    return a1 * alpha * q0 + a2 * (alpha - alpha0) * (1.0 - q0)


@dataclass(frozen=True)
class GKFit:
    """Result of :func:`fit_gk`.

    Attributes
    ----------
    a1, a2 : float
        Attached and separated slopes [1/rad].
    alpha0 : float
        Zero-lift angle of the separated line [rad].
    sigma : float
        Gaussian width of ``q0`` [rad].
    rms : float
        RMS residual of ``C_L`` [-].
    """

    a1: float
    a2: float
    alpha0: float
    sigma: float
    rms: float

    def overrides(self) -> dict[str, float]:
        """Keyword overrides for :func:`gustctl.params.xu2022` (or ``MGKParams.replace``)."""
        return {"a1": self.a1, "a2": self.a2, "alpha0": self.alpha0, "sigma": self.sigma}

    def q0(self, alpha) -> np.ndarray:
        """Fitted steady separation curve ``q0(alpha)``."""
        return np.exp(-(np.asarray(alpha, float) / self.sigma) ** 2)

    def lift(self, alpha) -> np.ndarray:
        """Fitted steady lift curve."""
        return steady_lift(alpha, self.a1, self.a2, self.alpha0, self.sigma)


def fit_gk(alpha, cl, *, attached_limit: float | None = None) -> GKFit:
    """Fit ``a1, a2, alpha0, sigma`` to steady lift data.

    Parameters
    ----------
    alpha : array_like
        Angles of attack [rad], at least 6 distinct values, spanning attached
        and separated flow (say 0 to 40 deg or more).
    cl : array_like
        Steady lift coefficients at ``alpha``.
    attached_limit : float, optional
        Largest ``|alpha|`` [rad] used for the initial attached slope; default
        the smallest quarter of the data's range.

    Returns
    -------
    GKFit

    Raises
    ------
    ValueError
        If the arrays differ in shape, hold non-finite values or too few points.
    """
    from scipy.optimize import least_squares

    a = np.asarray(alpha, dtype=float).ravel()
    y = np.asarray(cl, dtype=float).ravel()
    if a.shape != y.shape:
        raise ValueError(f"alpha and cl must have the same length, got {a.size} and {y.size}")
    if a.size < 6 or np.unique(a).size < 6:
        raise ValueError(f"need at least 6 distinct angles to fit 4 parameters, got {np.unique(a).size}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(y))):
        raise ValueError("alpha and cl must be finite")
    span = np.max(np.abs(a))
    lim = 0.25 * span if attached_limit is None else float(attached_limit)
    small = np.abs(a) <= lim
    if small.sum() >= 2:
        a1_0 = float(np.polyfit(a[small], y[small], 1)[0])
    else:
        a1_0 = 2.0 * math.pi
    large = np.abs(a) >= 0.6 * span
    if large.sum() >= 2:
        slope, icpt = np.polyfit(a[large], y[large], 1)
        a2_0 = float(slope) if slope != 0 else 1.0
        alpha0_0 = float(-icpt / a2_0)
    else:
        a2_0, alpha0_0 = 1.0, 0.0
    # Initial sigma: where the data leave the attached line by half way to the separated one.
    sigma_0 = 0.35 * span
    x0 = np.array([a1_0, a2_0, alpha0_0, math.log(sigma_0)])

    def residual(p):
        return steady_lift(a, p[0], p[1], p[2], math.exp(p[3])) - y

    sol = least_squares(residual, x0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=20000)
    a1, a2, alpha0, log_sigma = sol.x
    rms = float(np.sqrt(np.mean(sol.fun ** 2)))
    return GKFit(float(a1), float(a2), float(alpha0), float(math.exp(log_sigma)), rms)
