"""The sensors of the wing (lift balance, pitch encoders): part of the controller contract.

A controller sees only what :class:`Sensors` describe: ``y = [C_L, theta, theta_dot]`` at the
sample rate, with seeded Gaussian noise. This module sits below the controllers and the closed
loop, so both can use it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from .validation import check_integer, check_range

__all__ = ["Sensors"]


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
    sample_rate : float or None
        Sampling rate [Hz], > 0. ``None``: continuous when possible (no noise and a controller
        that supports it), otherwise one sample per grid step. A simulation also refuses a rate
        whose period is longer than its horizon (no second sample could happen).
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
    sample_rate: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("noise_cl", check_range("noise_cl", self.noise_cl, ge=0))
        set_("noise_theta", check_range("noise_theta", self.noise_theta, ge=0, unit="rad"))
        set_("noise_theta_dot", check_range("noise_theta_dot", self.noise_theta_dot, ge=0, unit="rad/s"))
        if self.sample_rate is not None:
            set_("sample_rate", check_range("sample_rate", self.sample_rate, gt=0, unit="Hz"))
        set_("seed", check_integer("seed", self.seed, ge=0))

    @property
    def noise_std(self) -> np.ndarray:
        """``[noise_cl, noise_theta, noise_theta_dot]``."""
        return np.array([self.noise_cl, self.noise_theta, self.noise_theta_dot])

    @property
    def noisy(self) -> bool:
        """Whether any channel has noise."""
        return bool(np.any(self.noise_std > 0))

    @property
    def sample_period(self) -> float | None:
        """``1 / sample_rate`` [s], ``None`` in continuous mode."""
        return None if self.sample_rate is None else 1.0 / self.sample_rate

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
