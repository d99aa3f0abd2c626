"""LQR on the linearised mGK error dynamics, with a Kalman estimator of a gust-disturbance state."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import scipy.linalg

from ..estimators import (DISTURBANCES, MEASUREMENT_NOISE_FLOOR, Estimator, ExtendedKalmanEstimator,
                          KalmanEstimator, MGKErrorModel)
from ..estimators import check_estimator as _check_estimator
from ..validation import check_choice, check_range
from .base import Controller

__all__ = ["LQRController", "ESTIMATORS"]

#: The built-in estimators of ``lqr`` and ``tvlqr`` (the ``estimator`` setting), by name.
ESTIMATORS = ("kalman", "ekf")


class LQRController(Controller):
    """Linear-quadratic regulator of lift with a Kalman filter that estimates the gust's effect.

    The design is sampled (``dlqr`` and a discrete Kalman filter at the sensors' sample period
    ``T``, zero-order hold); with no sample rate given the simulator samples at
    :data:`gustctl.sensors.DEFAULT_SAMPLE_RATE` (1000 Hz). It has no continuous mode.

    **Model.** :meth:`gustctl.plant.Plant.linearize` gives the error dynamics at the reference
    ``[theta_ref, 0, q_ref]``: states ``dx = [dtheta, dtheta_dot, dq]``, inputs
    ``[u, G, G_dot]``, outputs ``[dC_L, dtheta, dtheta_dot]``. The gust is unknown to the
    controller, so it is modelled as a disturbance ``w`` entering through the ``G`` (and
    ``G_dot``) columns, i.e. through ``alpha_eff``:

    * ``disturbance="ramp"`` (default): ``w = [G, G_dot]``, ``dG/dt = G_dot`` and ``G_dot`` a
      random walk (spectral density ``gust_intensity**2``). A smooth gust is locally a ramp, so
      the estimate leads the lift instead of lagging it;
    * ``disturbance="walk"``: ``w = G``, a random walk (intensity ``gust_intensity`` [m/s^1.5]).

    The disturbance state also absorbs what the linear model gets wrong about a large gust (the
    separation curve ``q0`` is strongly nonlinear), which is why a linear design still works.

    **Estimator.** A component of :mod:`gustctl.estimators`, chosen by ``estimator``, estimates
    the augmented state ``[dx, (a), w]`` from the measurement ``[C_L - C_L,ref - D a, dtheta,
    dtheta_dot]`` (the lift with its known added-mass part ``D a`` removed):

    * ``"kalman"`` (default): :class:`~gustctl.estimators.KalmanEstimator` on the augmented linear
      model discretised exactly (matrix exponential) over ``T``;
    * ``"ekf"``: :class:`~gustctl.estimators.ExtendedKalmanEstimator` on the nonlinear mGK model in
      the same coordinates (:class:`~gustctl.estimators.MGKErrorModel`: RK4 over the period, exact
      Jacobians). It is not told the gust either: its disturbance state is the model's gust
      ``G`` (``G_dot``), which it tracks far better than the linear filter. The regulator's gain
      on ``w`` is, however, right for the disturbance the *linear* model needs to explain the
      lift (what the linear filter estimates), not for the gust: at a large gust the two differ
      by the model's nonlinearity (the separation curve), and fed the gust itself the law loses
      the lift (``J`` about 1000 times the linear filter's at GR 1.25, as with the true state).
      So the law regulates the filter's plant states with the *equivalent* disturbance at the
      estimate (:meth:`~gustctl.estimators.MGKErrorModel.linear_equivalent`): ``G_eq`` makes the
      linear measured lift ``H_[0] z`` equal the mGK model's, ``G_dot_eq`` (``"ramp"``) is its
      rate along the mGK model. With a delay the estimate is first predicted through the
      commands in flight by the mGK model itself. ``x_est_`` is the filter's estimate,
      ``x_reg_`` what the gain multiplies;
    * an :class:`~gustctl.estimators.Estimator` object of your own, stored as given: each run
      gets its own :meth:`~gustctl.estimators.Estimator.clone`, reset to the initial estimate.

    Measurement noise covariance ``R`` from the sensors' standard deviations (floored at ``1e-4``
    on ``C_L``, ``1e-5`` rad, ``1e-4`` rad/s so that it stays positive definite without noise);
    process noise ``Q``, ``model_noise**2 T`` on the plant states plus the disturbance intensity,
    over one period. At each sample the law calls ``predict(u_applied, F=F, B=B, Q=Q)`` (not
    before the first sample) and ``update(z, H=H, R=R)``, with the linear model's matrices as
    context (``F_``, ``B_``, ``H_``, ``Q_``, ``R_``: what a user's estimator may use), and with an
    actuator lag pins the estimate's ``a`` to the actuator line's value between the two. The
    estimator is fed the command the actuator *applied* over each sample period
    (``u_applied_``: saturated at ``u_max``, delayed by ``delay_samples``), not the one the law
    computed, so a saturated or delayed command does not corrupt the estimate. It starts at the
    reference with a small covariance ``P0_`` (the wing starts in still air).

    **Regulator.** ``control.dlqr`` on the augmented model, where for the design only the
    disturbance decays with time scale ``disturbance_timescale`` (an undamped random walk is not
    stabilisable; a slow decay keeps the Riccati equation well posed and yields a feedforward
    gain on the estimated gust). Stage cost, summed over samples::

        q_cl (dC_L)^2 + q_theta dtheta^2 + q_theta_dot dtheta_dot^2 + r u^2,
        dC_L = C_cl dx + D_w w + D u   (the lift while u is held, added mass included),

    i.e. ``Q = q_cl C^T C + diag(q_theta, q_theta_dot, 0, ...)``, ``R = r + q_cl D^2`` and the
    cross term ``N = q_cl C^T D``. ``q_theta`` lets the wing hold the pitch offset that cancels a
    gust and brings it back to ``theta_ref`` afterwards. The command is ``u_k = -K [dx, w]_est``.

    **Actuator.** With a first-order lag (``actuator_.actuator_tau``) the model gains the applied
    acceleration ``a`` as a state after ``dx`` (``a' = (u - a) / tau``; the lift's added mass
    feels ``a``, so ``D`` moves from the command into the lift row and the cross term vanishes);
    the filter knows ``a`` exactly (the actuator line's ``a``), with no variance. The command then
    reaches the lift only over the period that follows, so the stage cost is the cost integrated
    over the period (Van Loan's method) rather than sampled at ``t_k``: a different discretisation
    of the same continuous cost, which the lag-free design does not use (its tuned defaults and
    documented results are on the sampled cost), so ``J`` is not continuous as the lag vanishes.
    With the integrated cost the default ``lqr`` is better (at GR 0.5, W 3c, 200 Hz: ``J`` 5.2e-7 s
    with a 0.5 ms lag against 1.5e-6 s lag-free), while ``tvlqr``'s default 0.3 s disturbance
    timescale, tuned on the sampled cost, is poor (9.6e-5 s against 1.4e-5 s). A rate limit is
    not modelled by the linear design (the actuator applies it). With a delay of ``d`` samples
    (``actuator_.delay_samples``) the command
    computed at sample ``k`` acts from sample ``k + d``; the law (class attribute
    ``delay_compensation``, true; not a setting, so subclasses keep lqr's settings) regulates
    the state predicted for then, ``x_{k+d|k}``, propagated through the ``d``
    commands already in flight (a discrete predictor; at 1000 Hz, GR 0.5, W 3c it keeps ``J``
    within 3x of the undelayed run up to 5 samples, against 100x without).

    Parameters
    ----------
    q_cl : float
        Weight on the lift error squared [1/(C_L)^2], > 0 and <= 1e12. Default 1e5.
    q_theta : float
        Weight on the pitch error squared [1/rad^2], >= 0 and <= 1e12. Default 1.
    q_theta_dot : float
        Weight on the pitch rate squared [s^2/rad^2], >= 0 and <= 1e12. Default 0.1.
    r : float
        Weight on the pitch acceleration squared [s^4/rad^2], > 0 and <= 1e8. Default 1. (The
        bounds are where the Riccati equation still has a finite solution on the preset's cases:
        q_cl 1e20 or r 1e12 against the other defaults leave none.)
    disturbance : {"ramp", "walk"}
        Gust-disturbance model of the estimator. Default ``"ramp"``.
    gust_intensity : float
        Intensity of the disturbance random walk [m/s^2.5 for "ramp", m/s^1.5 for "walk"], > 0 and
        <= 1e6:
        of ``G_dot`` for ``"ramp"``, of ``G`` for ``"walk"``. Default 0.1: the trade-off between
        following the gust (larger) and rejecting lift-sensor noise (smaller); tuned on
        GR = 0.5, W = 3c with ``noise_cl = 0.01`` (see ``studies/noise.toml``).
    model_noise : float
        Process-noise intensity on the plant states (model error) [state units/s^0.5], >= 0 and
        <= 1e6. Default 1e-4.
    disturbance_timescale : float
        Decay time [s] of the disturbance in the regulator design only, > 0 and <= 1000. Default 5.
        (Longer is an undamped random walk, which no gain stabilises: the Riccati equation has no
        finite solution from 1e4 s at 1 kHz.)
    estimator : {"kalman", "ekf"} or Estimator
        State estimator (class notes, "Estimator"): a name or a
        :class:`gustctl.estimators.Estimator` object. Default ``"kalman"``.

    Attributes
    ----------
    gain_ : ndarray, shape (n,)
        LQR gain on the augmented state.
    estimators_ : list of gustctl.estimators.Estimator
        One estimator per run of the current batch (made by ``reset``).
    estimator_ : gustctl.estimators.Estimator
        That of run 0.
    error_model_ : gustctl.estimators.MGKErrorModel or None
        With ``estimator="ekf"`` the extended filter's model (which also maps its estimate to the
        regulator's equivalent disturbance); ``None`` otherwise.
    x_reg_ : ndarray, shape (n_runs, n)
        The augmented state the gain acted on at the latest sample: the estimate, predicted over
        an actuator delay and, with ``"ekf"``, with the equivalent disturbance.
    closed_loop_poles_ : ndarray
        Discrete closed-loop eigenvalues of the regulator design.
    """

    name = "lqr"
    #: Regulate the state predicted for when the command takes effect (an actuator delay).
    delay_compensation: ClassVar[bool] = True
    description = "LQR on the linearised error dynamics + Kalman filter with a gust-disturbance state"

    def __init__(self, *, q_cl: float = 1e5, q_theta: float = 1.0, q_theta_dot: float = 0.1,
                 r: float = 1.0, disturbance: str = "ramp", gust_intensity: float = 0.1,
                 model_noise: float = 1e-4, disturbance_timescale: float = 5.0,
                 estimator: Any = "kalman") -> None:
        self.q_cl = check_range("q_cl", q_cl, gt=0, le=1e12)
        self.q_theta = check_range("q_theta", q_theta, ge=0, le=1e12)
        self.q_theta_dot = check_range("q_theta_dot", q_theta_dot, ge=0, le=1e12)
        self.r = check_range("r", r, gt=0, le=1e8)
        self.disturbance = check_choice("disturbance", disturbance, DISTURBANCES)
        self.gust_intensity = check_range("gust_intensity", gust_intensity, gt=0, le=1e6)
        self.model_noise = check_range("model_noise", model_noise, ge=0, le=1e6)
        self.disturbance_timescale = check_range("disturbance_timescale", disturbance_timescale,
                                                 gt=0, le=1000.0, unit="s")
        self.estimator = check_estimator(estimator)

    # ---- design ------------------------------------------------------------------
    @property
    def n_plant_(self) -> int:
        """States of the plant model: ``[dtheta, dtheta_dot, dq]``, with an actuator lag also the
        applied acceleration ``a`` (the disturbance states follow)."""
        return 3 if self._lag is None else 4

    @property
    def _lag(self) -> float | None:
        act = getattr(self, "actuator_", None)
        return None if act is None else act.actuator_tau

    def _augmented(self, A, B, decay: float):
        """Continuous augmented ``(A_aug, B_u_aug)`` on ``[dx, (a), w]`` with disturbance decay rate
        ``decay`` [1/s]; with an actuator lag ``tau`` the command drives ``a' = (u - a) / tau`` and
        the wing feels ``a`` (``actuator_``, stored before ``_setup``)."""
        if self.disturbance == "walk":
            Aw = np.array([[-decay]])
            Ex = B[:, [1]]
        else:
            Aw = np.array([[-decay, 1.0], [0.0, -decay]])
            Ex = B[:, 1:3]
        nw, m = Aw.shape[0], self.n_plant_
        Aa = np.zeros((m + nw, m + nw))
        Ba = np.zeros((m + nw, 1))
        Aa[:3, :3], Aa[:3, m:], Aa[m:, m:] = A, Ex, Aw
        if self._lag is None:
            Ba[:3, 0] = B[:, 0]
        else:
            Aa[:3, 3] = B[:, 0]
            Aa[3, 3] = -1.0 / self._lag
            Ba[3, 0] = 1.0 / self._lag
        return Aa, Ba

    def _stage_cost(self, plant, T: float | None = None):
        """The stage cost on the augmented state ``z = [dx, (a), w]`` (class notes, "Regulator").

        Returns ``Cz`` (the lift row on ``z``), ``Q`` (n, n), ``R`` (float) and the cross term
        ``N`` (n,): ``q_cl (Cz z + D u)^2 + q_theta dtheta^2 + q_theta_dot dtheta_dot^2 + r u^2``.
        With an actuator lag the added mass feels ``a``, a state (``D`` moves into ``Cz``), and
        the command reaches the lift only over the period that follows: the stage cost is then
        that cost integrated over the sample period ``T`` [s] under the design model with the
        command held, divided by ``T`` (Van Loan's method, as for the process noise), which
        tends to the lag-free stage cost as the lag vanishes.
        """
        _, _, C, Dm = plant.linear_matrices()
        D = float(Dm[0, 0])
        nw = 1 if self.disturbance == "walk" else 2
        lag = self._lag is not None
        Cz = np.concatenate([C[0], [D] if lag else [], Dm[0, 1:1 + nw]])
        Q = self.q_cl * np.outer(Cz, Cz)
        Q[0, 0] += self.q_theta
        Q[1, 1] += self.q_theta_dot
        if not lag:
            return Cz, Q, self.r + self.q_cl * D * D, self.q_cl * Cz * D
        A, B, _, _ = plant.linear_matrices()
        Aa, Ba = self._augmented(A, B, 1.0 / self.disturbance_timescale)
        Qd, Nd, Rd = _integrated_cost(Aa, Ba, Q, self.r, T)
        return Cz, Qd, Rd, Nd

    @staticmethod
    def _zoh(Aa, Ba, T):
        n = Aa.shape[0]
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n:] = Aa, Ba
        E = scipy.linalg.expm(M * T)
        return E[:n, :n], E[:n, n:]

    def _setup(self, plant, grid, sensors):
        import control

        T = sensors.sample_period
        if T is None:
            raise ValueError("the lqr controller is sampled: give the sensors a sample rate")
        A, B, _, _ = plant.linear_matrices()
        Cz, Q, R, N = self._stage_cost(plant, T)
        n = Cz.size
        # Regulator on the design model (slowly decaying disturbance).
        Ad_reg, Bd_reg = self._zoh(*self._augmented(A, B, 1.0 / self.disturbance_timescale), T)
        K, _, poles = control.dlqr(Ad_reg, Bd_reg, Q, np.array([[R]]), N[:, None])
        self.gain_ = np.asarray(K, float).reshape(n)
        self.closed_loop_poles_ = np.asarray(poles)
        # Estimator on the random-walk model.
        Aa, Ba = self._augmented(A, B, 0.0)
        self.F_, self.B_ = self._zoh(Aa, Ba, T)
        H = np.zeros((3, n))
        H[0] = Cz
        if self.n_plant_ == 4:
            H[0, 3] = 0.0            # the added-mass part D a is known: removed from the measurement
        H[1, 0] = H[2, 1] = 1.0
        self.H_ = H
        std = np.maximum(sensors.noise_std, MEASUREMENT_NOISE_FLOOR)
        self.R_ = np.diag(std ** 2)
        Qc = np.zeros((n, n))
        Qc[:3, :3] = np.eye(3) * self.model_noise ** 2
        Qc[n - 1, n - 1] = self.gust_intensity ** 2
        self.Q_ = _discrete_noise(Aa, Qc, T)
        # The applied acceleration a (a lag's state) is known exactly: no variance, no noise.
        self.P0_ = np.diag([0.0 if i == 3 and self.n_plant_ == 4 else 1e-8 for i in range(n)])
        self.cl_ref_ = float(plant.cl_ref)
        self.theta_ref_ = float(plant.params.theta_ref)
        self.error_model_ = None
        if self.estimator == "kalman":
            self._prototype = KalmanEstimator(self.F_, self.B_, self.H_, self.Q_, self.R_)
        elif self.estimator == "ekf":
            model = MGKErrorModel(plant, T, self.disturbance, self._lag)
            self._prototype = ExtendedKalmanEstimator(model.transition, model.measurement, self.Q_, self.R_)
            self.error_model_ = model
        else:
            self._prototype = self.estimator

    def _reset(self, n_runs):
        n = self.gain_.size
        self.estimators_ = []
        for _ in range(n_runs):
            est = self._prototype.clone()
            est.reset(np.zeros(n), self.P0_.copy())
            self.estimators_.append(est)
        self.x_est_ = np.zeros((n_runs, n))
        self._predict = False

    @property
    def estimator_(self) -> Estimator:
        """The estimator of run 0 (``estimators_[0]``)."""
        return self.estimators_[0]

    # ---- law ---------------------------------------------------------------------
    def _command(self, t, y):
        D = self.added_mass_gain_
        u_held = self.u_applied_                # applied over the last period (the actuator line)
        a_now = self.a_applied_                 # felt by the wing now: u_held seen through the lag
        z = np.empty_like(y)
        z[:, 0] = y[:, 0] - self.cl_ref_ - D * a_now    # known added-mass part removed
        z[:, 1] = y[:, 1] - self.theta_ref_
        z[:, 2] = y[:, 2]
        X = np.empty_like(self.x_est_)
        lag = self.n_plant_ == 4
        for r, est in enumerate(self.estimators_):
            if self._predict:
                # Predict over the last period with the command the actuator applied in it.
                est.predict(u_held[r], F=self.F_, B=self.B_, Q=self.Q_)
            if lag:
                x = est.x
                x[3] = a_now[r]                 # the lag's state, known exactly
                est.x = x
            est.update(z[r], H=self.H_, R=self.R_)
            X[r] = est.x
        self.x_est_ = X
        self._predict = True
        model = self.error_model_
        if model is None:
            if self.delay_compensation:
                # The command takes effect delay_samples later: regulate the state predicted for
                # then, through the commands already in flight (known to the actuator model).
                for u_next in self.actuator_line_.in_flight():
                    X = X @ self.F_.T + u_next[:, None] * self.B_[:, 0]
        else:
            # The extended filter's estimate, predicted (by its own model) for when the command
            # takes effect, then given the linear model's equivalent disturbance (class notes).
            u_last = u_held
            if self.delay_compensation:
                for u_next in self.actuator_line_.in_flight():
                    X = model.step(X, u_next)
                    u_last = u_next
            m = self.n_plant_
            X = model.linear_equivalent(X, u_last, self.H_[0, :m], self.H_[0, m])
        self.x_reg_ = X
        return -(X @ self.gain_)

    @property
    def estimate_(self) -> np.ndarray:
        """Filtered augmented state per run at the latest sample, ``[dtheta, dtheta_dot, dq, (a), w...]``
        (the estimator's own: with ``"ekf"`` ``w`` is the mGK model's gust; ``x_reg_`` is regulated)."""
        return self.x_est_.copy()


def _gramian(A: np.ndarray, Q: np.ndarray, T: float) -> np.ndarray:
    """``int_0^T exp(A s) Q exp(A^T s) ds`` (Van Loan 1978), by doubling from a step with
    ``|A| h <= 1``, so that a stiff ``A`` (a short actuator lag) does not overflow ``exp(-A h)``."""
    n = A.shape[0]
    m = max(0, int(np.ceil(np.log2(max(1.0, float(np.linalg.norm(A, 1)) * T)))))
    h = T / 2 ** m
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Q
    M[n:, n:] = A.T
    E = scipy.linalg.expm(M * h)
    Phi = E[n:, n:].T
    W = Phi @ E[:n, n:]
    for _ in range(m):
        W = W + Phi @ W @ Phi.T
        Phi = Phi @ Phi
    return 0.5 * (W + W.T)


def _integrated_cost(Ac: np.ndarray, Bc: np.ndarray, Qc: np.ndarray, r: float, T: float):
    """``(Q, N, R)`` with ``z_k^T Q z_k + 2 z_k^T N u_k + R u_k^2 = 1/T int_0^T (z^T Qc z + r u_k^2) dt``
    along ``z' = Ac z + Bc u_k`` from ``z_k`` (the cost of a held command, Van Loan 1978)."""
    n = Ac.shape[0]
    Ax = np.zeros((n + 1, n + 1))
    Ax[:n, :n], Ax[:n, n:] = Ac, Bc
    Qx = np.zeros((n + 1, n + 1))
    Qx[:n, :n], Qx[n, n] = Qc, r
    W = _gramian(Ax.T, Qx, T) / T
    return W[:n, :n], W[:n, n], float(W[n, n])


def _discrete_noise(Ac: np.ndarray, Qc: np.ndarray, T: float) -> np.ndarray:
    """Discrete process-noise covariance of ``dx = Ac x dt + dW``, ``E dW dW^T = Qc dt`` (Van Loan)."""
    return _gramian(Ac, Qc, T)


def check_estimator(value: Any) -> Any:
    """The ``estimator`` setting: a name of :data:`ESTIMATORS` or an
    :class:`~gustctl.estimators.Estimator` object (:func:`gustctl.estimators.check_estimator`)."""
    return _check_estimator(value, ESTIMATORS)
