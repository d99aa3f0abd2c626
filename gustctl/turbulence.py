"""Frozen atmospheric turbulence: seeded realisations of the von Karman and Dryden spectra.

The vertical velocity ``w(xi)`` [m/s] is a stationary Gaussian random field of the air-mass
coordinate ``xi = U t - x`` [m] (the wing at chord station ``x`` meets, at time ``t``, the air
that was at the leading edge's start position plus ``xi``; Taylor's frozen-turbulence
hypothesis). It enters the plant like a discrete gust, through the chord-weighted averages
(``docs/problem.md``, "Gust")::

    G(t)     = (1/pi) int_0^pi w(U t - x(theta0))   (1 - cos theta0) dtheta0           [m/s]
    G_dot(t) = (U/pi) int_0^pi w'(U t - x(theta0))  (1 - cos theta0) dtheta0           [m/s^2]

Spectra (one-sided, in spatial frequency ``Omega`` [rad/m], integrating to ``sigma_w^2``; the
forms of MIL-F-8785C for the vertical component):

* von Karman: ``Phi(Omega) = sigma^2 (L/pi) (1 + 8/3 (1.339 L Omega)^2) / (1 + (1.339 L Omega)^2)^(11/6)``
* Dryden:     ``Phi(Omega) = sigma^2 (L/pi) (1 + 3 (L Omega)^2) / (1 + (L Omega)^2)^2``

Realisation
-----------
Spectral synthesis on a periodic domain of length ``P`` (at least 256 ``L`` and 64 chords, so
that the lowest resolved wavenumber leaves about 1 % of the variance out), with independent
Gaussian cosine and sine amplitudes ``A_j, B_j`` of variance ``Phi(Omega_j) dOmega`` for every
mode up to a cut-off wavelength ``lambda_min`` (default a quarter chord: shorter eddies are
averaged out by the chord, and without a cut-off the von Karman field is not differentiable,
so ``G_dot`` would not exist)::

    w(xi) = sum_j A_j cos(Omega_j xi) + B_j sin(Omega_j xi)

Its chord averages are exact, mode by mode (``x = b (1 - cos theta0)``, ``J0``, ``J1`` Bessel
functions; the wing's own Sears-like filter)::

    G(t)     = Re sum_j (A_j - i B_j) exp(i Omega_j (U t - b)) (J0(Omega_j b) - i J1(Omega_j b))
    G_dot(t) = Re sum_j (A_j - i B_j) i Omega_j U exp(i Omega_j (U t - b)) (J0(Omega_j b) - i J1(Omega_j b))

Both are tabulated exactly by FFT every ``lambda_min / 32`` and interpolated by quintic splines,
which agree with the mode sums to about 1e-10 of ``sigma_w`` (``G``) and of the RMS of ``G_dot``
(tested, together with Gauss-Legendre quadrature of ``w`` over the chord and finite differences
of ``G``). The variance of a realisation is that of
the resolved band, :meth:`FrozenTurbulence.band_variance` (e.g. 0.96 ``sigma_w^2`` for von
Karman with ``L = 4`` chords and ``lambda_min = c/4``).

The same seed and settings give the same field bit for bit; another seed an independent one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .validation import check_choice, check_integer, check_range

__all__ = ["FrozenTurbulence", "von_karman_spectrum", "dryden_spectrum", "SPECTRA"]

#: von Karman's constant in the vertical spectrum (``1.339 = a`` with ``Gamma`` ratios).
_VK_A = 1.339


def von_karman_spectrum(omega, sigma: float, length: float):
    """One-sided von Karman vertical-gust PSD ``Phi(Omega)`` [(m/s)^2 / (rad/m)].

    ``omega`` spatial frequency [rad/m], ``sigma`` RMS vertical velocity [m/s], ``length``
    the scale ``L`` [m]. ``int_0^inf Phi dOmega = sigma^2``.
    """
    y = (_VK_A * length * np.asarray(omega, float)) ** 2
    return sigma ** 2 * (length / math.pi) * (1.0 + (8.0 / 3.0) * y) / (1.0 + y) ** (11.0 / 6.0)


def dryden_spectrum(omega, sigma: float, length: float):
    """One-sided Dryden vertical-gust PSD ``Phi(Omega)`` [(m/s)^2 / (rad/m)]; see
    :func:`von_karman_spectrum` for the arguments."""
    y = (length * np.asarray(omega, float)) ** 2
    return sigma ** 2 * (length / math.pi) * (1.0 + 3.0 * y) / (1.0 + y) ** 2


SPECTRA: dict[str, Callable] = {"von-karman": von_karman_spectrum, "dryden": dryden_spectrum}


#: Tabulation points per cut-off wavelength (quintic splines between them).
_OVERSAMPLE = 32


@dataclass
class _Realisation:
    period: float                 # [m]
    dx: float                     # [m] spacing of the tables
    omega: np.ndarray             # mode wavenumbers [rad/m]
    amplitude: np.ndarray         # A_j - i B_j [m/s]
    chord_filter: np.ndarray      # J0(Omega_j b) - i J1(Omega_j b) [-]
    G: np.ndarray                 # G at xi0 = k dx [m/s] (exact, by FFT)
    G_dot: np.ndarray             # G_dot at xi0 = k dx [m/s^2]
    splines: tuple | None = None  # (first index, last index, spline of G, spline of G_dot)


@dataclass(frozen=True)
class FrozenTurbulence:
    """A seeded frozen-turbulence field of vertical velocity (module notes).

    Parameters
    ----------
    spectrum : {"von-karman", "dryden"}
    intensity : float
        ``sigma_w / U`` [-], >= 0 (RMS vertical velocity over the flight speed).
    length_scale : float
        Turbulence length scale ``L`` in **chords**, in (0, 100].
    seed : int
        Seed of the realisation (``numpy.random.default_rng``), >= 0.
    cutoff : float
        Shortest resolved wavelength ``lambda_min`` in **chords**, in [0.05, 2]. Default 0.25.
    """

    spectrum: str = "von-karman"
    intensity: float = 0.1
    length_scale: float = 4.0
    seed: int = 0
    cutoff: float = 0.25
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("spectrum", check_choice("spectrum", self.spectrum, SPECTRA))
        set_("intensity", check_range("intensity", self.intensity, ge=0, le=10, unit="(sigma_w / U)"))
        set_("length_scale", check_range("length_scale", self.length_scale, gt=0, le=100, unit="chords"))
        set_("seed", check_integer("seed", self.seed, ge=0))
        set_("cutoff", check_range("cutoff", self.cutoff, ge=0.05, le=2.0, unit="chords"))

    def settings(self) -> dict[str, Any]:
        """JSON-ready settings (chords, and ``sigma_w / U``)."""
        return {"spectrum": self.spectrum, "intensity": self.intensity,
                "length_scale_chords": self.length_scale, "seed": self.seed, "cutoff_chords": self.cutoff}

    def psd(self, omega, chord: float, speed: float):
        """The target one-sided spectrum ``Phi(Omega)`` [(m/s)^2/(rad/m)] at ``omega`` [rad/m]."""
        return SPECTRA[self.spectrum](omega, self.intensity * speed, self.length_scale * chord)

    def band_variance(self, chord: float, speed: float) -> float:
        """Variance [(m/s)^2] of the target spectrum between the domain's lowest wavenumber and
        the cut-off: what a realisation's variance estimates."""
        from scipy.integrate import quad

        r = self.realise(chord, speed)
        lo, hi = r.omega[0] - 0.5 * (r.omega[1] - r.omega[0]), r.omega[-1]
        f = lambda w: float(self.psd(w, chord, speed))  # noqa: E731
        pieces = np.geomspace(lo, hi, 12)
        return float(sum(quad(f, a, b, limit=200)[0] for a, b in zip(pieces[:-1], pieces[1:])))

    # ---- realisation ---------------------------------------------------------------
    def realise(self, chord: float, speed: float) -> _Realisation:
        """The realisation for a wing of ``chord`` [m] at ``speed`` [m/s] (cached)."""
        key = (float(chord), float(speed))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        from scipy.special import j0, j1

        lam = self.cutoff * chord
        dx = lam / _OVERSAMPLE
        span = max(256.0 * self.length_scale * chord, 64.0 * chord)
        n = 1 << int(math.ceil(math.log2(span / dx)))
        period = n * dx
        d_omega = 2.0 * math.pi / period
        n_modes = int(math.floor((2.0 * math.pi / lam) / d_omega))
        omega = d_omega * np.arange(1, n_modes + 1)
        std = np.sqrt(self.psd(omega, chord, speed) * d_omega)
        cos_amp, sin_amp = np.random.default_rng(self.seed).standard_normal((2, n_modes)) * std
        z = 0.5 * chord * omega
        amplitude, chord_filter = cos_amp - 1j * sin_amp, j0(z) - 1j * j1(z)
        filtered = amplitude * chord_filter
        G, G_dot = (_synthesise(coef, n) for coef in (filtered, 1j * speed * omega * filtered))
        real = _Realisation(period, dx, omega, amplitude, chord_filter, G, G_dot)
        self._cache.clear()                              # one wing at a time is the common case
        self._cache[key] = real
        return real

    def velocity(self, xi, chord: float, speed: float) -> np.ndarray:
        """Vertical velocity ``w`` [m/s] at air-mass coordinates ``xi`` [m], summed mode by mode."""
        r = self.realise(chord, speed)
        xi = np.asarray(xi, float)
        return _mode_sum(r.amplitude, r.omega, xi.ravel()).reshape(xi.shape)

    def sample_grid(self, chord: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """The whole periodic field on its uniform table grid (by FFT): ``xi`` [m] and ``w`` [m/s]."""
        r = self.realise(chord, speed)
        n = r.G.size
        return r.dx * np.arange(n), _synthesise(r.amplitude, n)

    def chord_averages(self, t, chord: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """``G(t)`` [m/s] and ``G_dot(t)`` [m/s^2] of the field (module notes), shape of ``t``."""
        t = np.asarray(t, dtype=float)
        if self.intensity == 0.0 or t.size == 0:
            z = np.zeros(t.shape)
            return z, z.copy()
        r = self.realise(chord, speed)
        xi0 = speed * t.ravel() - 0.5 * chord
        xi0 = xi0 - r.period * math.floor(float(xi0.min()) / r.period)   # a period lies far beyond a window
        spline_G, spline_G_dot = _splines(r, float(xi0.min()), float(xi0.max()))
        return spline_G(xi0).reshape(t.shape), spline_G_dot(xi0).reshape(t.shape)

    def chord_averages_exact(self, t, chord: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """``G``, ``G_dot`` by the mode sums themselves (slow: the reference for tests)."""
        t = np.asarray(t, dtype=float)
        r = self.realise(chord, speed)
        xi0 = speed * t.ravel() - 0.5 * chord
        filtered = r.amplitude * r.chord_filter
        G = _mode_sum(filtered, r.omega, xi0)
        G_dot = _mode_sum(1j * speed * r.omega * filtered, r.omega, xi0)
        return G.reshape(t.shape), G_dot.reshape(t.shape)


def _synthesise(coef: np.ndarray, n: int) -> np.ndarray:
    """``Re sum_j coef_j exp(i Omega_j xi_k)`` on the ``n``-point periodic grid, by inverse FFT."""
    spectrum = np.zeros(n // 2 + 1, dtype=complex)
    spectrum[1:coef.size + 1] = 0.5 * coef
    return n * np.fft.irfft(spectrum, n=n)


def _splines(r: _Realisation, lo: float, hi: float):
    """Quintic splines of the tables covering ``[lo, hi]`` [m] (rebuilt only to widen them)."""
    from scipy.interpolate import make_interp_spline

    margin = 8
    i0 = max(0, int(math.floor(lo / r.dx)) - margin)
    i1 = int(math.ceil(hi / r.dx)) + margin
    if r.splines is not None and r.splines[0] <= i0 and i1 <= r.splines[1]:
        return r.splines[2], r.splines[3]
    if r.splines is not None:
        i0, i1 = min(i0, r.splines[0]), max(i1, r.splines[1])
    idx = np.arange(i0, i1 + 1)
    xi = r.dx * idx
    # Wrap-around: the last table point continues periodically into the first.
    spl = tuple(make_interp_spline(xi, table[idx % table.size], k=5) for table in (r.G, r.G_dot))
    r.splines = (i0, i1, *spl)
    return spl


def _mode_sum(coef: np.ndarray, omega: np.ndarray, xi: np.ndarray, chunk: int = 512) -> np.ndarray:
    """``Re sum_j coef_j exp(i omega_j xi)`` for each ``xi``, in chunks to bound memory."""
    out = np.empty(xi.size)
    for i in range(0, xi.size, chunk):
        phase = np.exp(1j * np.multiply.outer(xi[i:i + chunk], omega))
        out[i:i + chunk] = (phase @ coef).real
    return out
