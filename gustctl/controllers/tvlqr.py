"""Finite-horizon, time-varying LQR that ends the run at the paper's terminal state, within a tolerance."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..sensors import sample_instants
from ..validation import check_integer, check_range
from .lqr import LQRController

__all__ = ["TVLQRController"]


class TVLQRController(LQRController):
    """Time-varying LQR over the run's horizon with terminal weights on ``dtheta`` and ``dtheta_dot``.

    The paper's optimum ends at ``theta(tf) = theta_ref``, ``theta_dot(tf) = 0`` with
    ``tf = t_exit + 5 tau1`` (``docs/problem.md``, "The optimal-control problem"). The
    infinite-horizon ``lqr`` does not know ``tf`` and ends mrad away from ``theta_ref``, so its
    ``J`` is below the fixed-terminal optimum ``J*`` and ``J/J*`` compares different problems
    ("The family of problems a bound needs"). This law solves the finite-horizon problem on the
    samples of the run and meets a stated terminal tolerance, so its ``J/J*`` means what it says.

    **Model, estimator, stage cost.** Those of :class:`~gustctl.controllers.lqr.LQRController`,
    with the same settings meaning the same: the linearised error model augmented with the
    gust-disturbance state and discretised with a zero-order hold, the per-sample stage cost
    ``q_cl dC_L^2 + q_theta dtheta^2 + q_theta_dot dtheta_dot^2 + r u^2`` (added-mass cross term
    included) and the same estimator (``estimator``), fed the command actually applied. The
    estimator's model does not vary with the sample (the regulator's does): the law passes it
    ``lqr``'s ``F_``, ``B_``, ``Q_``, ``H_``, ``R_`` at every step as context, where a
    time-varying model would pass that step's matrices. With ``estimator="ekf"`` each sample's
    gain acts, as ``lqr``'s, on the extended filter's plant states with the linear model's
    equivalent disturbance (``lqr``'s class notes, "Estimator"). Only one default
    differs: ``disturbance_timescale`` is 0.3 s (about ``tau1``), not 5 s. A finite-horizon law
    acts on the disturbance its model predicts *at tf*; with a 5 s decay the estimated gust ramp
    is predicted to persist past ``tf`` and the law gives up lift in the gust to prepare a return
    against it (``J/J*`` of about 20 to 140 on the paper's gust grid at 200 Hz, 1.0 to 1.6 with 0.3 s).
    With an actuator lag the stage cost is integrated over the period (``lqr``'s class notes), on
    which this 0.3 s default is poorly tuned: ``J/J_req`` of 50 to 90 on the shipped ``actuator``
    study against 3.4 without a lag.
    The short decay suits the quarter-chord axis of that grid; about mid-chord, where ``D = 0``
    and the lift needs the gust-ramp feedforward of a persistent disturbance model, neither
    decay gives a law near the optimum (``J/J*`` in the hundreds with 0.3 s, about 50 with 5 s).

    **Regulator.** The samples are those the simulator takes (:mod:`gustctl.closedloop`):
    ``t_k = t0 + k T`` for ``t_k < tf``, ``T`` the sensors' sample period (the 1000 Hz default,
    :data:`gustctl.sensors.DEFAULT_SAMPLE_RATE`, when none is given), the last one held to ``tf``. The backward Riccati recursion from ``P_N =
    diag(w_theta, w_theta_dot, 0, ...)`` at ``tf`` gives one gain ``K_k`` per sample, and the
    command at ``t_k`` is ``u_k = -K_k [dx, w]_est``. Far from ``tf`` the gains are those of
    ``lqr`` with the same settings.

    **Terminal weights from the tolerance.** ``w_theta = s / terminal_tol^2`` and
    ``w_theta_dot = s / terminal_rate_tol^2``. The scale ``s`` is raised from 1 (by the factor of
    the miss, at least doubled) until the linear prediction meets ``tol / terminal_margin`` on
    both: the design model in closed loop with the exact state, started one convective time
    ``c/U`` before ``tf`` from the *design excursion* (:meth:`excursion`, sizes chosen without
    reading the gust). The terminal error is linear in that state, so the test bounds it for
    every excursion up to that size. A design that still misses after ``max_doublings`` raises
    ``ValueError``.

    Parameters
    ----------
    q_cl : float
        Weight on the lift error squared [1/(C_L)^2], > 0 and <= 1e12 (as ``lqr``). Default 1e5.
    q_theta : float
        Weight on the pitch error squared [1/rad^2], >= 0 and <= 1e12. Default 1.
    q_theta_dot : float
        Weight on the pitch rate squared [s^2/rad^2], >= 0 and <= 1e12. Default 0.1.
    r : float
        Weight on the pitch acceleration squared [s^4/rad^2], > 0 and <= 1e8. Default 1.
    disturbance : {"ramp", "walk"}
        Gust-disturbance model of the estimator (as ``lqr``). Default ``"ramp"``.
    gust_intensity : float
        Intensity of the disturbance random walk [m/s^2.5 for "ramp", m/s^1.5 for "walk"], > 0 and
        <= 1e6 (as ``lqr``). Default 0.1.
    model_noise : float
        Process-noise intensity on the plant states [state units/s^0.5], >= 0 and <= 1e6 (as
        ``lqr``). Default 1e-4.
    disturbance_timescale : float
        Decay time [s] of the disturbance in the regulator design only, > 0 and <= 1000 (as
        ``lqr``). Default 0.3.
    terminal_tol : float
        Tolerance on the terminal pitch error ``|theta(tf) - theta_ref|`` [rad], > 0. Default 1e-4.
    terminal_rate_tol : float
        Tolerance on the terminal pitch rate ``|theta_dot(tf)|`` [rad/s], > 0. Default 1e-3.
    terminal_margin : float
        Safety factor of the design test [-], >= 1: the linear prediction must meet
        ``tol / terminal_margin``, leaving the rest for the nonlinear plant and the estimator.
        Default 10.
    max_doublings : int
        Most raises (each at least a doubling) of the terminal-weight scale [-], >= 0 and <= 200.
        Default 60.
    estimator : {"kalman", "ekf"} or Estimator
        State estimator, as ``lqr``'s: a name or a :class:`gustctl.estimators.Estimator` object.
        Default ``"kalman"``.

    Attributes
    ----------
    gains_ : ndarray, shape (n_samples, n)
        Gain ``K_k`` of each sample on the augmented state.
    sample_times_ : ndarray, shape (n_samples,)
        The sample instants ``t_k`` [s] the gains belong to.
    gain_infinite_ : ndarray, shape (n,)
        The infinite-horizon ``lqr`` gain of the same settings.
    gain_ : ndarray, shape (n,)
        The gain in use: that of the latest sample (``gains_[0]`` after a reset); the
        estimator step of ``lqr`` applies it.
    terminal_weights_ : ndarray, shape (2,)
        ``[w_theta, w_theta_dot]`` chosen [1/rad^2, s^2/rad^2].
    predicted_miss_ : ndarray, shape (2,)
        Linear-prediction terminal ``[|dtheta|, |dtheta_dot|]`` of the design excursion [rad, rad/s].
    """

    name = "tvlqr"
    description = "finite-horizon time-varying LQR + Kalman filter, meets a terminal tolerance at tf"

    def __init__(self, *, q_cl: float = 1e5, q_theta: float = 1.0, q_theta_dot: float = 0.1,
                 r: float = 1.0, disturbance: str = "ramp", gust_intensity: float = 0.1,
                 model_noise: float = 1e-4, disturbance_timescale: float = 0.3,
                 terminal_tol: float = 1e-4, terminal_rate_tol: float = 1e-3,
                 terminal_margin: float = 10.0, max_doublings: int = 60, estimator: Any = "kalman") -> None:
        super().__init__(q_cl=q_cl, q_theta=q_theta, q_theta_dot=q_theta_dot, r=r,
                         disturbance=disturbance, gust_intensity=gust_intensity,
                         model_noise=model_noise, disturbance_timescale=disturbance_timescale,
                         estimator=estimator)
        self.terminal_tol = check_range("terminal_tol", terminal_tol, gt=0, unit="rad")
        self.terminal_rate_tol = check_range("terminal_rate_tol", terminal_rate_tol, gt=0, unit="rad/s")
        self.terminal_margin = check_range("terminal_margin", terminal_margin, ge=1)
        self.max_doublings = check_integer("max_doublings", max_doublings, ge=0, le=200)

    # ---- design ------------------------------------------------------------------
    def _setup(self, plant, grid, sensors):
        super()._setup(plant, grid, sensors)          # estimator and the infinite-horizon gain
        self.gain_infinite_ = self.gain_.copy()
        T = sensors.sample_period
        t0, tf = float(grid.t[0]), float(grid.t[-1])
        times = sample_instants(t0, tf, T)                     # the simulator's own instants
        self.sample_times_ = times
        self.sample_period_ = T
        periods = np.diff(np.append(times, tf))
        A, B, _, _ = plant.linear_matrices()
        Aa, Ba = self._augmented(A, B, 1.0 / self.disturbance_timescale)
        full = self._zoh(Aa, Ba, T)
        last = self._zoh(Aa, Ba, periods[-1])
        Ad = np.repeat(full[0][None], times.size, axis=0)
        Bd = np.repeat(full[1][None], times.size, axis=0)
        Ad[-1], Bd[-1] = last
        n = Aa.shape[0]
        _, Q, R, N = self._stage_cost(plant, T)                # lqr's stage cost, the same weights
        excursion = self.excursion(plant)[:n]
        # The design test starts one convective time before tf.
        start = int(np.clip(np.searchsorted(times, tf - plant.params.chord / plant.params.speed),
                            0, times.size - 1))
        goal = np.array([self.terminal_tol, self.terminal_rate_tol]) / self.terminal_margin
        scale = 1.0
        for _ in range(self.max_doublings + 1):
            # The miss from the window's start depends only on the gains inside the window.
            weights = scale / np.array([self.terminal_tol, self.terminal_rate_tol]) ** 2
            window = _riccati_gains(Ad[start:], Bd[start:], Q, R, N, weights)
            miss = _terminal_miss(Ad[start:], Bd[start:], window) @ excursion
            if np.all(miss <= goal):
                break
            # Once the terminal weights dominate, the miss falls as 1/scale: jump by its ratio.
            scale *= max(2.0, float(np.max(miss / goal)))
        else:
            raise ValueError(
                f"tvlqr: the terminal tolerance ({self.terminal_tol:g} rad, {self.terminal_rate_tol:g} "
                f"rad/s) is not met by the linear prediction after {self.max_doublings} raises of "
                f"the terminal weights (miss {miss[0]:.3g} rad, {miss[1]:.3g} rad/s); loosen it or allow "
                f"more raises")
        gains = _riccati_gains(Ad, Bd, Q, R, N, weights)
        self.gains_ = gains
        self.terminal_weights_ = weights
        self.predicted_miss_ = miss
        self.gain_ = gains[0].copy()

    def excursion(self, plant) -> np.ndarray:
        """Design excursion ``[dtheta, dtheta_dot, dq, (a), G, G_dot]`` [rad, rad/s, -, (rad/s^2),
        m/s, m/s^2].

        The largest augmented state the terminal design guards against, from the model alone
        (the gust is not read): pitch error and rate of the order of the reference pitch
        (``theta_ref``, ``theta_ref U / c``), the whole separation range (``|dq| = 1``), with an
        actuator lag an applied acceleration ``theta_ref (U / c)^2``, and a gust as fast as the
        flight speed (``|G| = U``, ``|G_dot| = U^2 / c``). The ``walk`` model leaves out ``G_dot``.
        """
        p = plant.params
        rate = p.speed / p.chord
        lag = [p.theta_ref * rate * rate] if self.n_plant_ == 4 else []
        return np.array([p.theta_ref, p.theta_ref * rate, 1.0, *lag, p.speed, p.speed * rate])

    # ---- law ---------------------------------------------------------------------
    def _reset(self, n_runs):
        super()._reset(n_runs)
        self.gain_ = self.gains_[0].copy()

    def _command(self, t, y):
        k = round((t - self.sample_times_[0]) / self.sample_period_)
        k = min(max(k, 0), self.gains_.shape[0] - 1)
        self.gain_ = self.gains_[k]          # lqr's estimator step, with this sample's gain
        return super()._command(t, y)


def _riccati_gains(Ad, Bd, Q, R, N, weights) -> np.ndarray:
    """Gains ``K_k`` of the backward Riccati recursion (stage cost with cross term ``N``)."""
    steps, n = Ad.shape[0], Ad.shape[1]
    P = np.zeros((n, n))
    P[0, 0], P[1, 1] = weights
    gains = np.empty((steps, n))
    for k in range(steps - 1, -1, -1):
        A, b = Ad[k], Bd[k][:, 0]
        Pb = P @ b
        K = (b @ P @ A + N) / (R + b @ Pb)
        Acl = A - np.outer(b, K)
        P = A.T @ P @ Acl + Q - np.outer(N, K)
        P = 0.5 * (P + P.T)
        gains[k] = K
    return gains


def _terminal_miss(Ad, Bd, gains) -> np.ndarray:
    """``|S Phi(N, 0)|``: terminal ``[dtheta, dtheta_dot]`` per unit of each state at sample 0."""
    M = np.eye(Ad.shape[1])
    for k in range(Ad.shape[0]):
        M = (Ad[k] - np.outer(Bd[k][:, 0], gains[k])) @ M
    return np.abs(M[:2])
