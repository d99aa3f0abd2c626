"""Gust preview: an upstream probe and the chord averages of the gust field it has seen.

A probe rides ``preview`` chords ahead of the leading edge (a boom-mounted vane, a lidar
focused ahead of the wing) and samples the vertical gust velocity at the sensors' rate. The
gust is frozen in the air (``docs/problem.md``, "Gust profiles"), so at sample ``k`` the probe
has swept every air position up to

    xi_k = U t_k + P c          [m]   (the leading edge is at xi = U t, the gust front at 0)

and a controller that reads it knows the field there and nowhere else.

**The field estimate.** The probe's readings ``f_j`` [m/s] at ``xi_j = U t_j + P c`` are
joined by straight lines (hat functions of width ``Delta = U T``, ``T`` the sample period);
beyond ``xi_k`` the estimate makes a stated assumption:

``"hold"``
    the last reading persists: the field is flat beyond ``xi_k`` (a gust seen rising is
    assumed to stay at its current level);
``"zero"`` (the default of the ``mpc`` controller)
    no gust beyond the probe: the estimate falls linearly to 0 over one probe spacing
    ``Delta`` after ``xi_k``, and is 0 after that.

Both keep the estimate continuous, so its ``G_dot`` is finite (a jump in the field would put
a singular ``G_dot`` on the chord). Readings carry independent Gaussian noise of standard
deviation ``noise`` [m/s] when asked.

**Exact chord averages of the estimate.** With ``f(xi) = sum_j f_j hat((xi - xi_j)/Delta)``
and the chord weight ``w(x) dx = (1 - cos theta0) d theta0 / pi``, ``x = b (1 - cos theta0)``,

    G(t)     = sum_j f_j K(U t - xi_j),     K(y) = int_0^c hat((x - y)/Delta) w(x) dx
    G_dot(t) = U sum_j f_j K'(U t - xi_j)

and ``K`` has a closed form through the primitives ``int_0^x w = (theta - sin theta)/pi`` and
``int_0^x x' w = (b/pi)(3 theta/2 - 2 sin theta + sin(2 theta)/4)``: the averages of the
estimate are exact, and they differ from the true ones only by the estimate's interpolation
error (``O(Delta^2)``: 1e-5 of ``GR U`` for a 3c sine-squared gust at 200 Hz). The evaluation
times of a controller on the sample lattice ``t0 + (m + phi) T`` see the kernels at fixed
offsets, so each phase ``phi`` has one kernel table and ``G`` is a correlation of the readings
with it.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .gusts import GustProfile
from .simulation import compile_on_first_call
from .validation import ceil_count, check_choice, check_integer, check_range

__all__ = ["GustProbe", "BEYOND", "hat_kernel", "MAX_READINGS"]

#: What the estimate assumes beyond the probe (module notes).
BEYOND = ("hold", "zero")
#: Most readings one probe tabulates (those before ``t0`` that cover the preview and the chord,
#: and one per sample): 16 MB per run, and more than any run of the closed loop samples.
MAX_READINGS = 2 * 10 ** 6


def _primitives(x: np.ndarray, chord: float) -> tuple[np.ndarray, np.ndarray]:
    """``int_0^x w`` [-] and ``int_0^x x' w`` [m] of the chord weight, ``x`` clipped to the chord."""
    b = 0.5 * chord
    th = np.arccos(np.clip(1.0 - np.clip(x, 0.0, chord) / b, -1.0, 1.0))
    s = np.sin(th)
    return (th - s) / math.pi, (b / math.pi) * (1.5 * th - 2.0 * s + 0.5 * s * np.cos(th))


def hat_kernel(y, delta: float, chord: float) -> tuple[np.ndarray, np.ndarray]:
    """``K(y)`` [-] and ``K'(y)`` [1/m] of the module notes: the chord average of a hat of half-width
    ``delta`` [m] centred at chord station ``y`` [m], and its derivative in ``y``."""
    y = np.asarray(y, float)
    m0a, m1a = _primitives(y - delta, chord)
    m0m, m1m = _primitives(y, chord)
    m0e, m1e = _primitives(y + delta, chord)
    left0, left1 = m0m - m0a, m1m - m1a          # hat = 1 + (x - y)/delta on [y - delta, y]
    right0, right1 = m0e - m0m, m1e - m1m        # hat = 1 - (x - y)/delta on [y, y + delta]
    K = left0 + right0 + ((left1 - y * left0) - (right1 - y * right0)) / delta
    return K, (right0 - left0) / delta


@compile_on_first_call
def _correlate_at(f: np.ndarray, K: np.ndarray, dK: np.ndarray, pos: np.ndarray, G: np.ndarray,
                  G_dot: np.ndarray) -> None:
    """``np.convolve(f, K, "valid")[pos]`` (and with ``dK``), at the positions ``pos`` alone."""
    L = K.size
    for i in range(pos.size):
        base = pos[i] + L - 1
        g = 0.0
        gd = 0.0
        for l in range(L):
            v = f[base - l]
            g += K[l] * v
            gd += dK[l] * v
        G[i] = g
        G_dot[i] = gd


class GustProbe:
    """An upstream gust probe: its readings and the gust it reveals (module notes).

    Parameters
    ----------
    gust : GustProfile
        The true gust (the probe measures its frozen field, :meth:`GustProfile.air_velocity`).
    chord : float
        Chord ``c`` [m].
    speed : float
        Surge speed ``U`` [m/s].
    preview : float
        Distance of the probe ahead of the leading edge [chords], >= 0.
    period : float
        Sample period ``T`` [s] of the probe (the sensors' rate), > 0.
    t0 : float
        First sample instant [s]; readings ``j < 0`` (before it, the wing flying steadily
        towards the gust) are available too.
    n_samples : int
        Number of sample instants ``t0 + j T``, ``j = 0 .. n_samples - 1``.
    beyond : {"hold", "zero"}
        The assumption beyond the probe.
    noise : float
        Standard deviation of the probe's reading noise [m/s], >= 0.

    Notes
    -----
    The noise-free readings are tabulated when the probe is made (the field is frozen); a
    controller receives reading ``j`` only from sample ``j`` on (:meth:`averages`).
    """

    def __init__(self, gust: GustProfile, chord: float, speed: float, *, preview: float, period: float,
                 t0: float, n_samples: int, beyond: str = "hold", noise: float = 0.0) -> None:
        self.chord = check_range("chord", chord, gt=0, unit="m")
        self.speed = check_range("speed", speed, gt=0, unit="m/s")
        self.preview = check_range("preview", preview, ge=0, unit="chords")
        self.period = check_range("period", period, gt=0, unit="s")
        self.beyond = check_choice("beyond", beyond, BEYOND)
        self.noise = check_range("probe_noise", noise, ge=0, unit="m/s")
        self.t0 = float(t0)
        n_samples = check_integer("n_samples", n_samples, ge=0, le=MAX_READINGS)
        self.delta = self.speed * self.period                     # probe spacing [m]
        self.lead = self.preview * self.chord                     # probe ahead of the LE [m]
        # Readings j = -j_back .. n_samples - 1: enough before t0 to cover the chord at t0. The
        # count is checked as a float, before the table is allocated.
        room = MAX_READINGS - n_samples - 4
        self.j_back = ceil_count(
            (self.lead + self.chord) / self.delta, room,
            lambda: f"preview = {self.preview:g} chords at a sample period of {self.period:g} s needs "
                    f"{(self.lead + self.chord) / self.delta + 4 + n_samples:.4g} probe readings, more than the cap of "
                    f"{MAX_READINGS}; use preview <= {max(0.0, room * self.delta / self.chord - 1):.4g} chords at this "
                    f"rate, or a lower sample rate", lo=0) + 4
        j = np.arange(-self.j_back, n_samples)
        self.xi = self.speed * (self.t0 + j * self.period) + self.lead
        self.truth = np.asarray(gust.air_velocity(self.xi, self.chord, self.speed), float)
        self._tables: dict[float, tuple[int, np.ndarray, np.ndarray]] = {}

    @property
    def n_readings(self) -> int:
        """Readings tabulated (``j_back`` before ``t0`` plus one per sample)."""
        return self.truth.size

    def readings(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """One run's readings [m/s], index ``j + j_back`` for sample ``j``; noisy with ``rng``."""
        if self.noise == 0.0 or rng is None:
            return self.truth.copy()
        return self.truth + self.noise * rng.standard_normal(self.truth.size)

    def _table(self, phase: float) -> tuple[int, np.ndarray, np.ndarray, float, float]:
        """Kernel table of the evaluation times ``t0 + (m + phase) T``: the weight of reading
        ``m - i`` is ``K[i - i0]`` (and ``K'`` for ``G_dot``); the sums of ``K`` and ``K'``."""
        hit = self._tables.get(phase)
        if hit is None:
            # y = U t - xi_j = (i + phase) Delta - lead, non-zero for -Delta < y < c + Delta.
            # (one spare entry at each end, so that round-off cannot drop a kernel at the margin)
            i0 = int(math.floor((self.lead - self.delta) / self.delta - phase)) - 1
            i1 = int(math.ceil((self.lead + self.chord + self.delta) / self.delta - phase)) + 1
            i = np.arange(i0, i1 + 1)
            K, dK = hat_kernel((i + phase) * self.delta - self.lead, self.delta, self.chord)
            hit = self._tables[phase] = (i0, K, dK, float(K.sum()), float(dK.sum()))
        return hit

    def reading_lag(self, phase: float = 0.0) -> int:
        """``G`` at ``t0 + (m + phase) T`` reads no reading of a sample after ``m - reading_lag(phase)``
        (an average that reads none after sample ``k`` is the same at every later sample)."""
        return self._table(float(phase))[0]

    def averages(self, readings: np.ndarray, k: int, m: np.ndarray, phase: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray]:
        """``G`` [m/s] and ``G_dot`` [m/s^2] of the estimate known at sample ``k``, at the times
        ``t0 + (m + phase) T`` (``m`` integer array, ``0 <= phase < 1``).

        Readings ``j <= k`` are used; beyond them the assumption ``beyond`` stands in.
        """
        i0, K, dK, K_sum, dK_sum = self._table(float(phase))
        m = np.asarray(m, dtype=int)
        if m.size == 0:
            return np.zeros(0), np.zeros(0)
        n_known = k + 1 + self.j_back
        f_virtual = readings[n_known - 1] if self.beyond == "hold" else 0.0
        # G[m] = sum_l K[l] f[m - i0 - l] (reading indices offset by j_back; never negative, as
        # j_back covers the chord at t0): a correlation over the readings m_lo - i1 .. m_hi - i0,
        # those after sample k replaced by the assumption. From m_virtual on, every reading the
        # chord sees is the assumption's: G = f_virtual sum(K) there, no correlation.
        m_virtual = n_known - self.j_back + i0 + K.size - 1
        G = np.full(m.size, f_virtual * K_sum)
        G_dot = np.full(m.size, self.speed * f_virtual * dK_sum)
        near = m < m_virtual
        if near.any():
            mn = m[near]
            lo = int(mn.min()) - i0 - (K.size - 1) + self.j_back
            hi = int(mn.max()) - i0 + self.j_back
            f = np.full(hi - lo + 1, f_virtual)
            real = readings[lo:min(hi + 1, n_known)]
            f[:real.size] = real
            Gn, Gdn = np.empty(mn.size), np.empty(mn.size)
            _correlate_at(f, K, dK, mn - int(mn.min()), Gn, Gdn)   # only the positions asked for
            G[near], G_dot[near] = Gn, self.speed * Gdn
        return G, G_dot

    def averages_at(self, readings: np.ndarray, k: int, t: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`averages` at arbitrary times ``t`` [s] (off the sample lattice)."""
        t = np.asarray(t, float).reshape(-1)
        n_known = k + 1 + self.j_back
        f_virtual = readings[n_known - 1] if self.beyond == "hold" else 0.0
        if t.size == 0:
            return np.zeros(0), np.zeros(0)
        # Only readings whose hat reaches the chord at some of these times: xi_j in (U t - c - Delta, U t + Delta).
        ut = self.speed * t
        j_lo = int(np.searchsorted(self.xi, ut.min() - self.chord - self.delta))
        j_hi = int(np.searchsorted(self.xi, ut.max() + self.delta, side="right"))
        if j_lo >= n_known:             # the chord beyond every reading: the assumption alone
            return np.full(t.size, float(f_virtual)), np.zeros(t.size)
        y = ut[:, None] - self.xi[None, j_lo:j_hi]                           # (times, readings)
        K, dK = hat_kernel(y, self.delta, self.chord)
        j = np.arange(j_lo, j_hi)
        f = np.where(j < n_known, readings[j_lo:j_hi], f_virtual)
        # Readings after the table's end are virtual too: their kernels sum to 1 - sum(K) (and -sum(dK)).
        G = K @ f + f_virtual * (1.0 - K.sum(axis=1))
        G_dot = self.speed * (dK @ f - f_virtual * dK.sum(axis=1))
        return G, G_dot
