"""The hardware of the wing: sensors (lift balance, pitch encoders) and the pitch actuator.

Both are part of the controller contract and the same for every controller of a case:

* :class:`Sensors`: a controller sees only ``y = [C_L, theta, theta_dot]`` at the sample
  instants ``t0 + k T`` (``T = 1 / sample_rate``), with seeded Gaussian noise. The sample rate
  is independent of the simulation grid (the closed loop adds the sample instants to it as
  integration nodes); when none is given it is :data:`DEFAULT_SAMPLE_RATE`. Continuous feedback
  (the law at every Runge-Kutta stage) only happens when asked for by name,
  ``sample_rate="continuous"``, for noise-free sensors and a controller that implements it.
* :class:`Actuator`: the command reaches the wing ``delay_samples`` whole samples after it was
  computed (zero before), rate-limited (``u_rate_max``), saturated at ``|u| <= u_max``, and
  through a first-order lag (``actuator_tau``). The closed loop applies it through one
  :class:`ActuatorLine` per run and records the applied commands; a controller learns the
  actuator at setup (``Controller.actuator_``) and reads what it applies from that same line
  (``Controller.actuator_line_``).

This module sits below the controllers and the closed loop, so both can use it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from .simulation import MAX_STEPS
from .validation import check_integer, check_range

__all__ = ["Sensors", "Actuator", "ActuatorLine", "sample_instants", "DEFAULT_SAMPLE_RATE", "CONTINUOUS",
           "MAX_DELAY_SAMPLES", "MAX_SAMPLES"]

#: Sample rate [Hz] of every sampled run that names none: 1 ms between samples, as a
#: typical wind-tunnel balance and servo loop, and independent of the simulation grid.
DEFAULT_SAMPLE_RATE = 1000.0
#: The name that asks for continuous feedback (``Sensors(sample_rate=CONTINUOUS)``).
CONTINUOUS = "continuous"
#: Longest actuator delay [samples] accepted.
MAX_DELAY_SAMPLES = 10_000
#: Most sample instants of one horizon (:func:`sample_instants`): a run integrates at least one step
#: per sample, and no run more than :data:`gustctl.simulation.MAX_STEPS`.
MAX_SAMPLES = MAX_STEPS


def sample_instants(t0: float, tf: float, period: float) -> np.ndarray:
    """The sample instants ``t0 + k T`` on ``[t0, tf)`` [s], ``T = period`` [s].

    The one definition shared by the closed loop (when it reads the sensors), the controllers
    that plan per sample (``tvlqr``) and the sampled optimal-control problem (the matched bound),
    so all three see the same instants. A sample at ``tf`` would command nothing and is left out.

    Raises
    ------
    ValueError
        When the horizon holds more than :data:`MAX_SAMPLES` periods (the count is compared as a
        float, before it becomes an array length), naming the period and the highest usable rate.
    """
    span = tf - t0
    with np.errstate(over="ignore"):
        periods = span / period + 1e-9
    if not periods <= MAX_SAMPLES:                  # also NaN, or a quotient beyond the float range
        raise ValueError(f"a sample period of {period:g} s gives {periods:.6g} samples on the {span:.6g} s horizon, "
                         f"more than the cap of {MAX_SAMPLES}; use a sample rate <= {MAX_SAMPLES / span:.6g} Hz")
    instants = t0 + period * np.arange(int(np.floor(periods)) + 1)
    return instants[instants < tf - 1e-9 * span]


@dataclass(frozen=True)
class Sensors:
    """The sensors of the wing: lift balance and pitch encoders.

    Parameters
    ----------
    noise_cl : float
        Standard deviation of the Gaussian noise on ``C_L`` [-], >= 0.
    noise_theta : float
        Standard deviation on ``theta`` [rad], >= 0.
    noise_theta_dot : float
        Standard deviation on ``theta_dot`` [rad/s], >= 0.
    sample_rate : float or "continuous"
        Sampling rate [Hz], > 0; default :data:`DEFAULT_SAMPLE_RATE` (1000 Hz), also when given
        as ``None``. ``"continuous"``: the law is evaluated at every Runge-Kutta stage; only
        noise-free and only for controllers that implement it (the closed loop refuses the
        others). A simulation also refuses a rate whose period is longer than its horizon.
    seed : int
        Seed of the noise generator (``numpy.random.default_rng``), >= 0.

    Notes
    -----
    Noise is white, independent between channels and samples: sample ``j`` of a run with seed
    ``s`` uses row ``j`` of ``default_rng(s).standard_normal((n_samples, 3))``, scaled.
    """

    noise_cl: float = 0.0
    noise_theta: float = 0.0
    noise_theta_dot: float = 0.0
    sample_rate: float | str = DEFAULT_SAMPLE_RATE
    seed: int = 0

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("noise_cl", check_range("noise_cl", self.noise_cl, ge=0))
        set_("noise_theta", check_range("noise_theta", self.noise_theta, ge=0, unit="rad"))
        set_("noise_theta_dot", check_range("noise_theta_dot", self.noise_theta_dot, ge=0, unit="rad/s"))
        rate = self.sample_rate
        if rate is None:
            rate = DEFAULT_SAMPLE_RATE
        elif isinstance(rate, str) and rate.strip().lower() == CONTINUOUS:
            rate = CONTINUOUS
        else:
            if isinstance(rate, str):
                try:
                    rate = float(rate)
                except ValueError:
                    raise ValueError(f"sample_rate must be a number > 0 Hz or {CONTINUOUS!r}, "
                                     f"got {self.sample_rate!r}") from None
            rate = check_range("sample_rate", rate, gt=0, unit="Hz")
        set_("sample_rate", rate)
        set_("seed", check_integer("seed", self.seed, ge=0))
        if rate == CONTINUOUS and self.noisy:
            raise ValueError("sample_rate = 'continuous' takes noise-free sensors: noise is drawn "
                             "per sample; give a sample rate [Hz] for noisy sensors")

    @property
    def noise_std(self) -> np.ndarray:
        """``[noise_cl, noise_theta, noise_theta_dot]``."""
        return np.array([self.noise_cl, self.noise_theta, self.noise_theta_dot])

    @property
    def noisy(self) -> bool:
        """Whether any channel has noise."""
        return bool(np.any(self.noise_std > 0))

    @property
    def continuous(self) -> bool:
        """Whether continuous feedback was asked for (``sample_rate="continuous"``)."""
        return self.sample_rate == CONTINUOUS

    @property
    def sample_period(self) -> float | None:
        """``1 / sample_rate`` [s], ``None`` in continuous mode."""
        return None if self.continuous else 1.0 / self.sample_rate

    def replace(self, **changes: Any) -> "Sensors":
        """A copy with fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings."""
        return dataclasses.asdict(self)

    def noise(self, n_samples: int, seed: int | None = None) -> np.ndarray:
        """The noise sequence of a run, shape ``(n_samples, 3)``."""
        std = self.noise_std
        if not np.any(std > 0):
            return np.zeros((n_samples, 3))
        rng = np.random.default_rng(self.seed if seed is None else seed)
        return rng.standard_normal((n_samples, 3)) * std


@dataclass(frozen=True)
class Actuator:
    """The pitch actuator: a bound, a rate limit, a delay of whole samples and a first-order lag.

    Parameters
    ----------
    u_max : float or None
        Bound ``|u| <= u_max`` on the applied command [rad/s^2], > 0; ``None`` (the default) for
        none. Commands beyond it saturate (are clipped).
    delay_samples : int
        Delay ``d`` [samples], 0 to :data:`MAX_DELAY_SAMPLES`: the command computed at sample
        ``k`` is applied from sample ``k + d`` on; before sample ``d`` the actuator applies 0
        (the wing rests at the reference). Needs a sample rate (no delay in continuous mode).
    u_rate_max : float or None
        Rate limit [rad/s^3], > 0: successive applied commands differ by at most
        ``u_rate_max T`` (``T`` the sample period; the first compares with 0). ``None``: none.
        Needs a sample rate.
    actuator_tau : float or None
        Time constant [s] of a first-order lag between the applied command ``u`` and the pitch
        acceleration the wing feels, ``a' = (u - a) / actuator_tau``, ``a(t0) = 0``
        (``theta'' = a``; the added mass feels ``a``). ``None``: no lag (``a = u``).

    Notes
    -----
    The applied command at sample ``k`` is ``u_k = clip(v_k, u_(k-1) -+ u_rate_max T, -+u_max)``
    with ``v_k`` the command computed ``d`` samples earlier (0 before): the delay, then the rate
    limit, then the bound, each a projection (the two intervals always overlap, so the result
    meets both). The simulation integrates the lag from the held ``u_k`` exactly
    (:func:`gustctl.simulation.stage_accelerations`). :meth:`line` gives the run-time state:
    the one object that applies the commands of a run and that the controller reads them from.
    """

    u_max: float | None = None
    delay_samples: int = 0
    u_rate_max: float | None = None
    actuator_tau: float | None = None

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        if self.u_max is not None:
            set_("u_max", check_range("u_max", self.u_max, gt=0, unit="rad/s^2"))
        set_("delay_samples", check_integer("delay_samples", self.delay_samples, ge=0, le=MAX_DELAY_SAMPLES))
        if self.u_rate_max is not None:
            set_("u_rate_max", check_range("u_rate_max", self.u_rate_max, gt=0, unit="rad/s^3"))
        if self.actuator_tau is not None:
            set_("actuator_tau", check_range("actuator_tau", self.actuator_tau, gt=0, unit="s"))

    @property
    def ideal(self) -> bool:
        """Whether the actuator applies every command unchanged and at once."""
        return (self.u_max is None and self.delay_samples == 0 and self.u_rate_max is None
                and self.actuator_tau is None)

    @property
    def needs_samples(self) -> bool:
        """Whether the actuator counts samples (a delay or a rate limit): no continuous mode."""
        return bool(self.delay_samples) or self.u_rate_max is not None

    @property
    def inv_tau(self) -> float:
        """``1 / actuator_tau`` [1/s]; 0 without a lag."""
        return 0.0 if self.actuator_tau is None else 1.0 / self.actuator_tau

    def saturate(self, u):
        """``u`` clipped to ``[-u_max, u_max]`` [rad/s^2] (unchanged without a bound)."""
        if self.u_max is None:
            return u
        if isinstance(u, float):
            return min(self.u_max, max(-self.u_max, u))
        return np.clip(u, -self.u_max, self.u_max)

    def apply(self, v, u_prev, period: float | None):
        """The command applied after ``u_prev`` when ``v`` arrives [rad/s^2]: rate-limited over one
        sample period ``period`` [s] (a step of the plan for an open-loop schedule), then saturated."""
        if self.u_rate_max is not None:
            step = self.u_rate_max * period
            v = np.clip(v, u_prev - step, u_prev + step)
        return self.saturate(v)

    def apply_schedule(self, u: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """A schedule of commands ``u`` [rad/s^2], each held over its step of length ``dt[k]`` [s],
        as the actuator applies it: each value rate-limited against the applied one before it
        (over the time between them, ``dt[k - 1]``; the first against 0 over ``dt[0]``, as
        :class:`~gustctl.optimal.constraints.RateLimit`) and saturated."""
        u = np.asarray(u, dtype=float)
        if self.u_rate_max is None:
            return np.asarray(self.saturate(u), float)
        dt = np.asarray(dt, dtype=float)
        between = np.r_[dt[:1], dt[:-1]].tolist()
        out = np.empty_like(u)
        prev = 0.0
        for k, v in enumerate(u.tolist()):
            prev = out[k] = float(self.apply(v, prev, between[k]))
        return out

    def line(self, n_runs: int = 1, period: float | None = None) -> "ActuatorLine":
        """A fresh run-time actuator for ``n_runs`` simultaneous runs sampled every ``period`` [s]
        (nothing in flight, at rest)."""
        return ActuatorLine(self, n_runs, period)

    def replace(self, **changes: Any) -> "Actuator":
        """A copy with fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings (``u_max`` [rad/s^2], ``delay_samples``, ``u_rate_max`` [rad/s^3],
        ``actuator_tau`` [s])."""
        return dataclasses.asdict(self)


class ActuatorLine:
    """The run-time state of an :class:`Actuator`: the one object that applies a run's commands.

    The closed loop makes one line per run (or batch of runs), pushes each computed command
    through it (:meth:`push`: delay, rate limit, bound) and hands the same line to the controller
    (``Controller.actuator_line_``), which reads from it what its actuator does:

    * :attr:`applied`: the command applied over the last sample period, shape ``(n_runs,)``
      [rad/s^2] (the one the wing's added mass and the estimator must be fed);
    * :attr:`a`: the pitch acceleration the wing feels at the current sample instant [rad/s^2]
      (the lag's output; equal to :attr:`applied` without a lag). The loop sets it from the
      integrated run before it calls the controller;
    * :meth:`in_flight`: the commands computed but not yet applied, as the actuator will apply
      them (for a controller that predicts over its delay);
    * :attr:`live`: which runs still fly, shape ``(n_runs,)`` bool: the closed loop clears a run's
      entry when it stops it (a run of a batch flagged as diverged), whose commands from then on
      are ignored (``Controller.command`` checks only the live runs' commands).

    A controller driven by hand (no loop) makes its own line at ``reset`` and pushes its
    commands itself; :attr:`a` then follows the lag's exact response to the held commands.
    """

    def __init__(self, actuator: Actuator, n_runs: int = 1, period: float | None = None) -> None:
        if actuator.u_rate_max is not None and period is None:
            raise ValueError("u_rate_max limits the change per sample period: the actuator line needs the period")
        self.actuator = actuator
        self.period = period
        d = actuator.delay_samples
        self._queue = [np.zeros(n_runs) for _ in range(d)]
        self._next = 0
        self.applied = np.zeros(n_runs)
        self.a = np.zeros(n_runs)
        self.live = np.ones(n_runs, bool)
        self.saturated = 0
        self.rate_limited = 0

    def in_flight(self) -> list:
        """The commands computed but not yet applied, in the order the actuator will apply them
        from the next :meth:`push` on (``delay_samples`` of them), each as it will be applied
        (rate-limited from the current :attr:`applied` on, saturated)."""
        q, i = self._queue, self._next
        prev, out = self.applied, []
        for m in range(len(q)):
            prev = self.actuator.apply(q[(i + m) % len(q)], prev, self.period)
            out.append(prev)
        return out

    def push(self, u):
        """Command(s) computed now [rad/s^2] -> command(s) applied from now on [rad/s^2]."""
        q = self._queue
        u = np.array(u, dtype=float).reshape(self.applied.shape)
        if q:
            i = self._next
            u, q[i] = q[i], u
            self._next = (i + 1) % len(q)
        act = self.actuator
        if act.u_rate_max is not None:
            step = act.u_rate_max * self.period
            with np.errstate(invalid="ignore"):
                self.rate_limited += int(np.count_nonzero(np.abs(u - self.applied) > step))
        if act.u_max is not None:
            with np.errstate(invalid="ignore"):
                self.saturated += int(np.count_nonzero(np.abs(u) > act.u_max))
        self.applied = np.asarray(act.apply(u, self.applied, self.period), float)
        return self.applied

    def advance(self, period: float | None = None) -> None:
        """Hold :attr:`applied` for one period [s] (default the line's): :attr:`a` follows the lag's
        exact response (for a line driven without a simulation)."""
        if self.actuator.actuator_tau is None:
            self.a = self.applied.copy()
        else:
            h = self.period if period is None else period
            decay = np.exp(-h / self.actuator.actuator_tau)
            self.a = self.applied + (self.a - self.applied) * decay
