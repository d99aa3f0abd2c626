"""The hardware of the wing: sensors (lift balance, pitch encoders) and the pitch actuator.

Both are part of the controller contract and the same for every controller of a case:

* :class:`Sensors`: a controller sees only ``y = [C_L, theta, theta_dot]`` at the sample
  instants ``t0 + k T`` (``T = 1 / sample_rate``), with seeded Gaussian noise. The sample rate
  is independent of the simulation grid (the closed loop adds the sample instants to it as
  integration nodes); when none is given it is :data:`DEFAULT_SAMPLE_RATE`. Continuous feedback
  (the law at every Runge-Kutta stage) only happens when asked for by name,
  ``sample_rate="continuous"``, for noise-free sensors and a controller that implements it.
* :class:`Actuator`: the command saturates at ``|u| <= u_max`` and reaches the wing
  ``delay_samples`` whole samples after it was computed (zero before). The closed loop applies
  both and records the applied command; a controller learns the actuator at setup
  (``Controller.actuator_``) and knows the command its actuator applies (``u_applied_``).

This module sits below the controllers and the closed loop, so both can use it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from .validation import check_integer, check_range

__all__ = ["Sensors", "Actuator", "ActuatorLine", "sample_instants", "DEFAULT_SAMPLE_RATE", "CONTINUOUS",
           "MAX_DELAY_SAMPLES"]

#: Sample rate [Hz] of every sampled run that names none: 1 ms between samples, as a
#: typical wind-tunnel balance and servo loop, and independent of the simulation grid.
DEFAULT_SAMPLE_RATE = 1000.0
#: The name that asks for continuous feedback (``Sensors(sample_rate=CONTINUOUS)``).
CONTINUOUS = "continuous"
#: Longest actuator delay [samples] accepted.
MAX_DELAY_SAMPLES = 10_000


def sample_instants(t0: float, tf: float, period: float) -> np.ndarray:
    """The sample instants ``t0 + k T`` on ``[t0, tf)`` [s], ``T = period`` [s].

    The one definition shared by the closed loop (when it reads the sensors), the controllers
    that plan per sample (``tvlqr``) and the sampled optimal-control problem (the matched bound),
    so all three see the same instants. A sample at ``tf`` would command nothing and is left out.
    """
    span = tf - t0
    instants = t0 + period * np.arange(int(np.floor(span / period + 1e-9)) + 1)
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
    """The pitch actuator: a bound on the command and a delay of whole samples.

    Parameters
    ----------
    u_max : float or None
        Bound ``|u| <= u_max`` on the applied pitch acceleration [rad/s^2], > 0; ``None`` (the
        default) for none. Commands beyond it saturate (are clipped).
    delay_samples : int
        Delay ``d`` [samples], 0 to :data:`MAX_DELAY_SAMPLES`: the command computed at sample
        ``k`` is applied from sample ``k + d`` on; before sample ``d`` the actuator applies 0
        (the wing rests at the reference). Needs a sample rate (no delay in continuous mode).

    Notes
    -----
    The applied command at sample ``k`` is ``clip(u_{k-d}, -u_max, u_max)``: saturation and a
    pure delay commute. :meth:`line` gives the run-time state (the commands still in flight).
    """

    u_max: float | None = None
    delay_samples: int = 0

    def __post_init__(self) -> None:
        if self.u_max is not None:
            object.__setattr__(self, "u_max", check_range("u_max", self.u_max, gt=0, unit="rad/s^2"))
        object.__setattr__(self, "delay_samples",
                           check_integer("delay_samples", self.delay_samples, ge=0, le=MAX_DELAY_SAMPLES))

    @property
    def ideal(self) -> bool:
        """Whether the actuator applies every command unchanged and at once."""
        return self.u_max is None and self.delay_samples == 0

    def saturate(self, u):
        """``u`` clipped to ``[-u_max, u_max]`` [rad/s^2] (unchanged without a bound)."""
        if self.u_max is None:
            return u
        if isinstance(u, float):
            return min(self.u_max, max(-self.u_max, u))
        return np.clip(u, -self.u_max, self.u_max)

    def line(self, n_runs: int = 1) -> "ActuatorLine":
        """A fresh run-time actuator for ``n_runs`` simultaneous runs (nothing in flight)."""
        return ActuatorLine(self, n_runs)

    def replace(self, **changes: Any) -> "Actuator":
        """A copy with fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings (``u_max`` [rad/s^2], ``delay_samples``)."""
        return dataclasses.asdict(self)


class ActuatorLine:
    """The run-time state of an :class:`Actuator`: the commands computed but not yet applied.

    :meth:`push` takes the command(s) computed at a sample and returns the command(s) applied
    from that sample on, saturated. The closed loop runs one line (the physical actuator); a
    controller runs its own copy (its model of the actuator), so that its estimator and its
    added-mass correction see the command actually applied.
    """

    def __init__(self, actuator: Actuator, n_runs: int = 1) -> None:
        self.actuator = actuator
        d = actuator.delay_samples
        self._queue = [np.zeros(n_runs) for _ in range(d)]
        self._next = 0

    def in_flight(self) -> list:
        """The commands computed but not yet applied, saturated, in the order the actuator
        will apply them from the next :meth:`push` on (``delay_samples`` of them)."""
        q, i = self._queue, self._next
        return [self.actuator.saturate(q[(i + m) % len(q)]) for m in range(len(q))]

    def push(self, u):
        """Command(s) computed now [rad/s^2] -> command(s) applied from now on [rad/s^2]."""
        q = self._queue
        if q:
            i = self._next
            u, q[i] = q[i], np.array(u, dtype=float)
            self._next = (i + 1) % len(q)
        return self.actuator.saturate(u)
