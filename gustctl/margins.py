"""Stability margins of the linear feedback loops, broken at the actuator input.

The proportional law, ``lqr`` and ``tvlqr`` (frozen at an instant) are linear maps from the
sensors ``y = [C_L - C_L,ref, theta - theta_ref, theta_dot]`` to the command; on the linearised
plant (:meth:`gustctl.plant.Plant.linearize`) they close a linear loop. This module builds that
loop as python-control systems and states its margins.

Why the actuator input
----------------------
The lift contains the added-mass term ``D u`` (``D = plant.params.added_mass_gain``, 0.098
s^2/rad at the quarter chord): the plant from ``u`` to ``C_L`` has a feed-through. Breaking the
loop at the lift sensor and multiplying by the gain, ``control.margin(500 * lin["cl", "u"])``,
gives a loop gain that never falls below ``K D = 49``: no crossover, margins inf/inf, and a
closed loop that is not the one the controllers run. Each controller handles ``D`` itself: the
sampled proportional law removes ``D u_{k-1}`` (the command held while the lift was measured)
and divides by ``1 + K D``; LQR's Kalman filter removes ``D u_applied`` before its update. So
the loop is broken where the command enters the actuator, with the controller's own handling of
``D`` inside it::

    L(z) = -K_c(z) P(z),        P: command -> sensors (3 outputs),  K_c: sensors -> command

with python-control's sign convention (closed loop ``L / (1 + L)``, negative feedback).

The sampled loop (a sample period ``T``)
----------------------------------------
``P(z)`` is the zero-order-hold discretisation of the linearised plant, the measurement at
``t_k`` taken while ``u_{k-1}`` is held (``y_k = C x_k + D u_{k-1}``: the feed-through becomes
a one-sample delay), behind the actuator's delay of ``d`` samples (``z^-d``). ``K_c(z)`` is the
controller exactly as it runs after its first sample: the proportional law with its memory of
its own last commands; ``lqr`` and ``tvlqr`` with the Kalman filter at its steady gain (the
covariance recursion is data-free and converges within a few samples), the predictor through
the commands in flight, and the regulator gain (``tvlqr``: the gain of the sample at
``instant``). The actuator's bound is not in the loop (margins are small-signal).

Continuous proportional feedback (``sample_rate="continuous"``) solves the added-mass loop
exactly, ``u = -K/(1 + K D) C_L,free``: ``L(s) = K/(1 + K D) C (sI - A)^-1 B`` (no feed-through).

What is stated
--------------
Every crossing is found on python-control's frequency response of ``L`` and refined
(:func:`crossovers`); python-control's polynomial root finding is not used, as it loses the
crossovers of these finely sampled, lightly damped loops.

* gain margin (factor and dB) and the phase-crossover frequency where it is measured (a sampled
  loop's upper gain margin is often at the Nyquist frequency, where ``L(-1)`` is real), and the
  range of factors on the loop gain that keep it stable;
* phase margin and the gain-crossover frequency;
* delay margin: the smallest extra delay at the actuator input that puts ``L`` on -1, over the gain
  crossovers: (phase margin modulo 360 deg) / crossover frequency [s] (and in samples). A stable
  loop may cross with a negative phase margin (an ``L`` that is itself unstable, as ``tvlqr``'s near
  the end, or the pitch-acceleration loop's double integrator at a low gain): its delay then has to
  turn the phase the rest of the way round;
* peak sensitivity ``max |1 / (1 + L)|`` (the inverse of the stability margin);
* the gust-to-C_L sensitivity: the closed loop's response of ``C_L`` to the gust's chord
  average ``G`` (``G_dot = j omega G``) over the uncontrolled wing's, ``|T_cl / T_ol|``, at the
  lowest frequency of the grid (the quasi-steady attenuation) and at its peak. For a sampled loop
  the controller acts through the hold, ``(1 - e^{-j omega T}) / (j omega T)``, on the samples
  of a gust response (the fundamental, alias-free approximation: the gust's content lies far
  below the Nyquist frequency).

Frequencies are in Hz (python-control's are rad/s; both are given where it matters).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["LoopMargins", "loop_margins", "loop_transfer", "crossovers", "LINEAR_CONTROLLERS"]

#: Controllers whose law is linear (registry names): the loops this module builds.
LINEAR_CONTROLLERS = ("proportional", "lqr", "tvlqr")


@dataclass(frozen=True)
class LoopMargins:
    """The margins of one loop, broken at the actuator input (module notes).

    Attributes
    ----------
    controller : str
        The controller's spec (``name:settings``).
    sample_period_s : float or None
        ``T`` [s]; None for the continuous loop.
    delay_samples : int
        Actuator delay in the loop [samples].
    instant_s : float or None
        ``tvlqr``: the time [s] whose gain the loop is frozen at; None for time-invariant laws.
    gain_margin : float
        The gain margin [-] (python-control's convention): of the factors on the loop gain that make
        it unstable, the one nearest 1 (below 1: a *reduction* by that factor does; inf: no phase
        crossover).
    gain_margin_db : float
        ``20 log10(gain_margin)`` [dB].
    gain_margin_lower, gain_margin_upper : float
        The stable range of a factor on the loop gain: ``(lower, upper)``, ``lower = 0`` and
        ``upper = inf`` where no phase crossover bounds it [-].
    phase_crossover_hz : float
        Where ``arg L = -180 deg``, the gain margin's frequency [Hz] (NaN if none).
    phase_margin_deg : float
        [deg] (inf when ``|L|`` never crosses 1).
    gain_crossover_hz : float
        Where ``|L| = 1``, the phase margin's frequency [Hz] (NaN if none).
    delay_margin_s : float
        The extra delay at the actuator input the loop tolerates: the smallest (phase margin modulo
        360 deg) / crossover frequency over every gain crossover [s].
    delay_margin_samples : float or None
        ``delay_margin_s / T`` [samples] (None for the continuous loop).
    peak_sensitivity : float
        ``max |1 / (1 + L)|`` over the frequency grid [-].
    gust_sensitivity_low : float
        ``|T_cl / T_ol|`` of the gust-to-C_L response at the lowest frequency [-].
    gust_sensitivity_peak : float
        Its maximum over the grid [-].
    gust_sensitivity_peak_hz : float
        Where that maximum is [Hz].
    stable : bool
        Whether the closed loop is stable (every pole inside the unit circle, or left half plane).
    unstable_loop_poles : int
        Poles of ``L`` itself outside the unit circle (right half plane): with any, the loop is stable
        only by encircling -1 (Nyquist), and a crossover may show a negative phase margin.
    frequency_hz : ndarray
        The frequency grid [Hz] of the responses below.
    loop_response : ndarray of complex
        ``L`` on the grid.
    gust_open, gust_closed : ndarray of complex
        ``C_L / G`` of the uncontrolled and the controlled wing on the grid [1/(m/s)].
    loop : control.StateSpace or control.TransferFunction
        ``L`` itself, for any further analysis with python-control.
    """

    controller: str
    sample_period_s: float | None
    delay_samples: int
    instant_s: float | None
    gain_margin: float
    gain_margin_db: float
    gain_margin_lower: float
    gain_margin_upper: float
    phase_crossover_hz: float
    phase_margin_deg: float
    gain_crossover_hz: float
    delay_margin_s: float
    delay_margin_samples: float | None
    peak_sensitivity: float
    gust_sensitivity_low: float
    gust_sensitivity_peak: float
    gust_sensitivity_peak_hz: float
    stable: bool
    unstable_loop_poles: int
    frequency_hz: np.ndarray = field(repr=False)
    loop_response: np.ndarray = field(repr=False)
    gust_open: np.ndarray = field(repr=False)
    gust_closed: np.ndarray = field(repr=False)
    loop: Any = field(repr=False, default=None)

    def to_dict(self) -> dict[str, Any]:
        """The scalar margins, JSON-ready (non-finite as None)."""
        out = {}
        for k in ("controller", "sample_period_s", "delay_samples", "instant_s", "gain_margin", "gain_margin_db",
                  "gain_margin_lower", "gain_margin_upper", "phase_crossover_hz", "phase_margin_deg",
                  "gain_crossover_hz", "delay_margin_s",
                  "delay_margin_samples", "peak_sensitivity", "gust_sensitivity_low", "gust_sensitivity_peak",
                  "gust_sensitivity_peak_hz", "stable", "unstable_loop_poles"):
            v = getattr(self, k)
            out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
        return out


# ---- the plant -----------------------------------------------------------------------------------
def _zoh(A: np.ndarray, B: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    import scipy.linalg

    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * T)
    return E[:n, :n], E[:n, n:]


def _sampled_plant(plant, T: float, delay: int):
    """``P(z)``: command -> the three sensors at the sample instants (module notes), as matrices.

    State ``[x (3), u_p,k-1, u_{k-1}, ..., u_{k-d}]``: the plant, the command held over the last
    period (its added mass is in the measured lift), and the commands still in the actuator's line.
    """
    A, B, C, Dm = plant.linear_matrices()
    Ad, Bd = _zoh(A, B[:, [0]], T)
    D = float(Dm[0, 0])
    n = 3 + 1 + delay
    Ap, Bp, Cp = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((3, n))
    Ap[:3, :3] = Ad
    Cp[:, :3] = C
    Cp[0, 3] = D
    # u_p,k = u_{k-d}: the plant and the held-command state take the oldest command in flight.
    src = None if delay == 0 else 4 + delay - 1          # index of u_{k-d} in the state
    if src is None:
        Bp[:3, 0] = Bd[:, 0]
        Bp[3, 0] = 1.0
    else:
        Ap[:3, src] = Bd[:, 0]
        Ap[3, src] = 1.0
        Bp[4, 0] = 1.0                                  # u_{k-1} <- u_k
        for i in range(1, delay):
            Ap[4 + i, 4 + i - 1] = 1.0                   # shift the line
    return Ap, Bp, Cp, np.zeros((3, 1))


# ---- the controllers -----------------------------------------------------------------------------
def _shift(m: int) -> np.ndarray:
    """Shift register of ``m`` past commands: ``h' = [new, h_0, ..., h_{m-2}]`` (the new one added apart)."""
    S = np.zeros((m, m))
    for i in range(1, m):
        S[i, i - 1] = 1.0
    return S


def _proportional_sampled(ctrl, delay: int):
    """The sampled proportional law as ``(A, B, C, D)``: sensors -> command (module notes).

    ``mode="solved"``: ``u_k = -g (y_cl - D u_held)``, ``g = K / (1 + K D)``, ``u_held = u_{k-1-d}``
    (the controller's own record of the applied command); ``mode="naive"``: ``u_k = -K y_cl``.
    State: the last ``d + 1`` commands.
    """
    K, D = float(ctrl.gain), float(ctrl.added_mass_gain_)
    m = delay + 1
    Dc = np.zeros((1, 3))
    Cc = np.zeros((1, m))
    if ctrl.mode == "naive":
        Dc[0, 0] = -K
    else:
        g = K / (1.0 + K * D)
        Dc[0, 0] = -g
        Cc[0, m - 1] = g * D
    e0 = np.zeros((m, 1))
    e0[0, 0] = 1.0
    return _shift(m) + e0 @ Cc, e0 @ Dc, Cc, Dc


def _steady_kalman_gain(ctrl) -> np.ndarray:
    """The Kalman gain the filter of ``lqr`` converges to (its covariance recursion is data-free)."""
    import scipy.linalg

    F, H, Q, R = ctrl.F_, ctrl.H_, ctrl.Q_, ctrl.R_
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)       # the prior covariance after predict
    return P @ H.T @ np.linalg.inv(H @ P @ H.T + R)


def _lqr_sampled(ctrl, delay: int, gain: np.ndarray):
    """``lqr``/``tvlqr`` (regulator ``gain``) as ``(A, B, C, D)``: sensors -> command (module notes).

    State ``[X_{k-1}, u_{k-1}, ..., u_{k-1-d}]``: the previous estimate and the controller's own
    last ``d + 1`` commands (``u_{k-1-d}`` was held over the last period; the rest are in flight).
    """
    F, Bf, H = ctrl.F_, ctrl.B_[:, 0], ctrl.H_
    D = float(ctrl.added_mass_gain_)
    n, m = F.shape[0], delay + 1
    Kf = _steady_kalman_gain(ctrl)
    I_KH = np.eye(n) - Kf @ H
    Mx = I_KH @ F
    Mh = np.zeros((n, m))
    Mh[:, m - 1] = I_KH @ Bf - Kf[:, 0] * D                 # predict with, and remove the added mass of, u_held
    predict = getattr(ctrl, "delay_compensation", True) and delay > 0
    Fd = np.linalg.matrix_power(F, delay) if predict else np.eye(n)
    Ph = np.zeros((n, m))
    if predict:
        for j in range(delay):                             # in flight: u_{k-d+j} = h[d-1-j]
            Ph[:, delay - 1 - j] = np.linalg.matrix_power(F, delay - 1 - j) @ Bf
    Kg = np.asarray(gain, float).reshape(1, n)
    Cc = np.hstack([-Kg @ Fd @ Mx, -Kg @ Fd @ Mh - Kg @ Ph])
    Dc = -Kg @ Fd @ Kf
    A = np.zeros((n + m, n + m))
    A[:n, :n], A[:n, n:] = Mx, Mh
    A[n, :] = Cc[0]
    A[n:, n:] += _shift(m)
    B = np.zeros((n + m, 3))
    B[:n] = Kf
    B[n] = Dc[0]
    return A, B, Cc, Dc


# ---- the loop ------------------------------------------------------------------------------------
def _prepare(plant, controller, grid, sensors, actuator):
    from .controllers import make_controller
    from .sensors import Actuator, Sensors
    from .simulation import time_grid

    ctrl = make_controller(controller)
    if ctrl.name not in LINEAR_CONTROLLERS:
        raise ValueError(f"controller {ctrl.name!r} has no linear loop to analyse (linear laws: "
                         f"{', '.join(LINEAR_CONTROLLERS)})")
    sensors = sensors if sensors is not None else getattr(ctrl, "sensors_", None) or Sensors()
    actuator = actuator if actuator is not None else getattr(ctrl, "actuator_", None) or Actuator()
    if actuator.actuator_tau is not None:
        raise ValueError(f"actuator_tau = {actuator.actuator_tau:g} s: the margins of a loop through a lagging "
                         "actuator are not modelled here (only its delay is)")
    if getattr(ctrl, "estimator", "kalman") != "kalman":
        raise ValueError(f"estimator = {ctrl.estimator}: the margins are those of the linear loop, with lqr's "
                         "linear Kalman filter (estimator=kalman)")
    if not ctrl.is_setup:
        ctrl.setup(plant, grid if grid is not None else time_grid(plant), sensors, actuator)
    return ctrl, ctrl.sensors_, ctrl.actuator_


def _tvlqr_gain(ctrl, instant: float | None) -> tuple[np.ndarray, float]:
    times = ctrl.sample_times_
    t = float(times[0]) if instant is None else float(instant)
    k = int(np.clip(round((t - times[0]) / ctrl.sample_period_), 0, len(times) - 1))
    return ctrl.gains_[k], float(times[k])


def loop_transfer(plant, controller, *, grid=None, sensors=None, actuator=None, instant: float | None = None):
    """The loop ``L`` broken at the actuator input, and the controller ``K_c``, as python-control systems.

    Parameters
    ----------
    plant : gustctl.plant.Plant
        The plant the loop is closed on (linearised at its reference). For a controller not yet
        set up, also the design model.
    controller : str or Controller
        ``proportional``, ``lqr`` or ``tvlqr``: a spec or an instance (set up on ``plant`` here
        unless it already is).
    grid : gustctl.simulation.TimeGrid, optional
        The run's grid, for the setup (``tvlqr``'s horizon); default :func:`gustctl.time_grid`.
    sensors : gustctl.sensors.Sensors, optional
        Sample rate and noise (LQR's Kalman gain depends on the noise); default the controller's,
        else ``Sensors()`` (1000 Hz, noise-free).
    actuator : gustctl.sensors.Actuator, optional
        Its ``delay_samples`` enter the loop; default the controller's, else none.
    instant : float, optional
        ``tvlqr``: the time [s] whose gain the loop is frozen at (default the first sample).

    Returns
    -------
    loop : control.StateSpace
        ``L`` (negative-feedback convention), discrete with ``dt = T`` or continuous.
    controller_ss : control.StateSpace
        ``K_c``: sensors ``[C_L - C_L,ref, theta - theta_ref, theta_dot]`` -> command [rad/s^2].
    info : dict
        ``controller`` (spec), ``T`` [s] or None, ``delay`` [samples], ``instant`` [s] or None.

    Raises
    ------
    ValueError
        For a controller that is not linear (``mpc``, ``optimal``, plugins) or an unsupported mode.
    """
    import control

    ctrl, sensors, actuator = _prepare(plant, controller, grid, sensors, actuator)
    A, B, C, Dm = plant.linear_matrices()
    T = sensors.sample_period
    delay = int(actuator.delay_samples)
    info = {"controller": ctrl.spec(), "T": T, "delay": delay, "instant": None}
    if T is None:
        if ctrl.name != "proportional":
            raise ValueError(f"controller {ctrl.name!r} is sampled: give the sensors a sample rate")
        g = ctrl.gain / (1.0 + ctrl.gain * ctrl.added_mass_gain_)
        Kc = control.ss(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((1, 0)), [[-g, 0.0, 0.0]])
        free = control.ss(A, B[:, [0]], C, np.zeros((3, 1)))   # the law sees C_L without its added mass
        return -(Kc * free), Kc, info
    if ctrl.name == "proportional":
        Kc = control.ss(*_proportional_sampled(ctrl, delay), dt=T)
    else:
        if ctrl.name == "tvlqr":
            gain, info["instant"] = _tvlqr_gain(ctrl, instant)
        else:
            gain = ctrl.gain_
        Kc = control.ss(*_lqr_sampled(ctrl, delay, gain), dt=T)
    Pd = control.ss(*_sampled_plant(plant, T, delay), dt=T)
    return -(Kc * Pd), Kc, info


def _frequency_grid(T: float | None, n: int = 400) -> np.ndarray:
    top = 0.45 / T if T else 200.0                        # just below Nyquist
    return np.logspace(-3, math.log10(top), n)


def _gust_responses(plant, Kc, L_resp, f_hz, T, delay):
    """``C_L / G`` of the uncontrolled and the controlled wing on ``f_hz`` (module notes)."""
    import control

    A, B, C, Dm = plant.linear_matrices()
    w = 2 * math.pi * f_hz
    n = A.shape[0]
    Pg = np.empty((f_hz.size, 3), complex)                # gust G (with G_dot = jw G) -> sensors
    Pu = np.empty(f_hz.size, complex)                     # command -> C_L, added mass included
    Pu_free = np.empty(f_hz.size, complex)
    for i, wi in enumerate(w):
        R = np.linalg.solve(1j * wi * np.eye(n) - A, np.column_stack([B[:, 0], B[:, 1] + 1j * wi * B[:, 2]]))
        Pg[i] = C @ R[:, 1] + Dm[:, 1] + 1j * wi * Dm[:, 2]
        Pu_free[i] = C[0] @ R[:, 0]
        Pu[i] = Pu_free[i] + Dm[0, 0]
    open_ = Pg[:, 0]
    if T is None:                                          # u = -g C_L,free, exactly
        K = -np.asarray(Kc.D, float)[0, 0]
        u = -K * open_ / (1 + L_resp)
        return open_, open_ + Pu * u
    z = np.exp(1j * w * T)
    Kz = np.asarray(control.frequency_response(Kc, w).complex, complex).reshape(3, -1).T   # K_c(e^{jwT})
    u = np.einsum("ij,ij->i", Kz, Pg) / (1 + L_resp)     # command samples per unit gust
    hold = (1 - np.exp(-1j * w * T)) / (1j * w * T) * np.exp(-1j * w * T * delay)
    return open_, open_ + Pu * hold * u


def _evaluator(L):
    """``L`` at one frequency [rad/s] (``z = e^{j w T}`` for a discrete loop), from its matrices."""
    A, B, C, D = (np.asarray(M, float) for M in (L.A, L.B, L.C, L.D))
    n, T = A.shape[0], L.dt if L.isdtime(strict=True) else None
    eye = np.eye(n)

    def at(w: float) -> complex:
        s = np.exp(1j * w * T) if T else 1j * w
        return complex((C @ np.linalg.solve(s * eye - A, B) + D)[0, 0]) if n else complex(D[0, 0])

    return at


def crossovers(L, *, points: int = 2400) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """Every gain crossover and phase crossover of a SISO loop ``L`` (python-control system).

    Found on ``points`` log-spaced frequencies (python-control's frequency response) from 1e-4 Hz to
    the Nyquist frequency (1e4 Hz for a continuous loop) and refined to round-off (Brent's method on
    ``log |L|`` and on ``Im L``). python-control's polynomial margins lose these crossovers on
    lightly damped, finely sampled loops (at 1 kHz its root finding returns crossovers where
    ``|L|`` is nowhere near 1), which is why they are found here on the frequency response.

    Returns
    -------
    gains : list of (w [rad/s], phase margin [deg])
        Where ``|L| = 1``; phase margin ``180 + arg L`` in (-180, 180].
    phases : list of (w [rad/s], gain margin [-])
        Where ``L`` crosses the negative real axis (for a sampled loop also at the Nyquist frequency,
        where ``L(-1)`` is real); gain margin ``1 / |L|``.
    """
    import control
    from scipy.optimize import brentq

    T = L.dt if L.isdtime(strict=True) else None
    top = (math.pi / T) * (1 - 1e-6) if T else 2 * math.pi * 1e4
    w = np.logspace(math.log10(2 * math.pi * 1e-4), math.log10(top), points)
    resp = np.asarray(control.frequency_response(L, w).complex, complex).reshape(-1)
    at = _evaluator(L)
    gains, phases = [], []
    logmag = np.log(np.abs(resp))
    for i in np.flatnonzero(np.sign(logmag[:-1]) * np.sign(logmag[1:]) < 0):
        wc = brentq(lambda x: math.log(abs(at(x))), w[i], w[i + 1], xtol=1e-12 * w[i])
        pm = 180.0 + math.degrees(np.angle(at(wc)))
        gains.append((float(wc), float(pm - 360.0 if pm > 180.0 else pm)))
    im = resp.imag
    for i in np.flatnonzero((np.sign(im[:-1]) * np.sign(im[1:]) < 0) & (resp.real[:-1] + resp.real[1:] < 0)):
        wc = brentq(lambda x: at(x).imag, w[i], w[i + 1], xtol=1e-12 * w[i])
        value = at(wc)
        if value.real < 0:
            phases.append((float(wc), float(-1.0 / value.real)))
    if T:                              # at the Nyquist frequency a sampled loop is real: on the axis
        value = at(math.pi / T)
        if value.real < 0 and abs(value.imag) <= 1e-9 * abs(value):
            phases.append((math.pi / T, float(-1.0 / value.real)))
    return gains, phases


def loop_margins(plant, controller, *, grid=None, sensors=None, actuator=None, instant: float | None = None,
                 frequency_hz=None) -> LoopMargins:
    """Gain, phase and delay margins, peak sensitivity and gust-to-C_L sensitivity of a linear loop.

    The loop is broken at the actuator input (module notes). The margins are read from
    python-control's frequency response of :func:`loop_transfer`'s ``L`` at every crossover
    (:func:`crossovers`), with python-control's conventions: the gain margin nearest 1, the
    smallest phase margin; :func:`control.stability_margins` of ``L`` agrees where its polynomial
    root finding holds (below about 500 Hz here).

    Parameters
    ----------
    plant, controller, grid, sensors, actuator, instant
        As :func:`loop_transfer`.
    frequency_hz : array_like, optional
        Frequencies [Hz] of the responses and of the sensitivity peaks; default 400 log-spaced
        from 1 mHz to 0.45 of the sample rate (200 Hz for a continuous loop).

    Returns
    -------
    LoopMargins

    Examples
    --------
    >>> import gustctl as g
    >>> from gustctl.margins import loop_margins
    >>> m = loop_margins(g.case_plant(), "proportional:gain=500", sensors=g.Sensors(sample_rate=500))
    >>> m.gain_margin_db, m.phase_margin_deg, m.delay_margin_s     # doctest: +SKIP
    """
    import control

    L, Kc, info = loop_transfer(plant, controller, grid=grid, sensors=sensors, actuator=actuator, instant=instant)
    T = info["T"]
    gains, phases = crossovers(L)
    gms = [g for _, g in phases]
    lower = float(max((x for x in gms if 0 < x < 1), default=0.0))
    upper = float(min((x for x in gms if x > 1), default=math.inf))
    # python-control's choice: the gain margin nearest 1 (in dB), the smallest phase margin.
    gm, wpc = min(((g, w) for w, g in phases if g > 0), key=lambda p: abs(math.log(p[0])),
                  default=(math.inf, math.nan))
    pm, wgc = min(((p, w) for w, p in gains), default=(math.inf, math.nan))
    # The phase lag a delay must add at a crossover to bring L onto -1 is its phase margin, taken
    # modulo a whole turn (a stable loop may cross with a "negative" margin: it then needs pm + 360).
    delays = [math.radians(p % 360.0) / w for w, p in gains if w > 0]
    delay_margin = float(min(delays, default=math.inf))
    f = np.asarray(frequency_hz if frequency_hz is not None else _frequency_grid(T), float)
    resp = np.asarray(L(np.exp(2j * math.pi * f * T)) if T else L(2j * math.pi * f)).reshape(-1)
    open_, closed = _gust_responses(plant, Kc, resp, f, T, info["delay"])
    ratio = np.abs(closed) / np.abs(open_)
    poles = control.poles(control.feedback(L, 1))
    stable = bool(np.all(np.abs(poles) < 1.0)) if T else bool(np.all(np.real(poles) < 0.0))
    own = control.poles(L)
    unstable_own = int(np.sum(np.abs(own) > 1.0 + 1e-9)) if T else int(np.sum(np.real(own) > 1e-9))
    k = int(np.argmax(ratio))
    return LoopMargins(
        controller=info["controller"], sample_period_s=T, delay_samples=info["delay"], instant_s=info["instant"],
        gain_margin=gm, gain_margin_db=20 * math.log10(gm) if math.isfinite(gm) else math.inf,
        gain_margin_lower=lower, gain_margin_upper=upper,
        phase_crossover_hz=wpc / (2 * math.pi) if math.isfinite(wpc) else math.nan,
        phase_margin_deg=pm, gain_crossover_hz=wgc / (2 * math.pi) if math.isfinite(wgc) else math.nan,
        delay_margin_s=delay_margin, delay_margin_samples=None if T is None else delay_margin / T,
        peak_sensitivity=float(np.max(1.0 / np.abs(1.0 + resp))), gust_sensitivity_low=float(ratio[0]),
        gust_sensitivity_peak=float(ratio[k]), gust_sensitivity_peak_hz=float(f[k]), stable=stable,
        unstable_loop_poles=unstable_own,
        frequency_hz=f, loop_response=resp, gust_open=open_, gust_closed=closed, loop=L)
