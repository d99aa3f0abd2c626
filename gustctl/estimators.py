"""State estimators as components: one small contract, implementations on filterpy.

A feedback law that cannot see the state (``lqr``, ``tvlqr``; ``mpc``'s extended filter is meant
to move here) asks an :class:`Estimator` for it. The contract is that of one run: the law resets
it at the start of the run, and at every sample *predicts* over the last sample period with the
command the actuator applied in it, then *updates* with the new measurement, and reads the
estimate ``x`` and its covariance ``P``. Whatever the law knows of the model at that step travels
as keyword *context* (filterpy's own convention: ``predict(u, F=, B=, Q=)``, ``update(z, H=,
R=)``), so a time-varying model is given step by step and a user's estimator needs no set-up
hook. A law running ``n_runs`` runs at once keeps one estimator per run, each a :meth:`clone
<Estimator.clone>` of the one it was given.

Built in:

* :class:`KalmanEstimator`, the linear discrete filter (:class:`filterpy.kalman.KalmanFilter`);
* :class:`ExtendedKalmanEstimator`, the extended filter
  (:class:`filterpy.kalman.ExtendedKalmanFilter`, Joseph-form update) on callables that return
  the prediction or the measurement with its exact Jacobian;
* :class:`MGKErrorModel`, those callables for the mGK model in the error coordinates of ``lqr``
  (deviations from the reference, an actuator lag's output, a random-walk gust disturbance), and
  the map of its estimate to the equivalent disturbance of ``lqr``'s linear model.

This module sits below the controllers: it imports NumPy, filterpy and the model
(:mod:`gustctl.plant`, the lag's exact response from :mod:`gustctl.simulation`), nothing that
drives a loop.
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from typing import Any, Callable

import numpy as np

from .plant import Plant
from .simulation import lag_substeps, stage_accelerations
from .validation import check_choice, check_range

__all__ = ["Estimator", "KalmanEstimator", "ExtendedKalmanEstimator", "MGKErrorModel", "DISTURBANCES",
           "check_estimator"]

#: The gust-disturbance models of :class:`MGKErrorModel` (and of ``lqr``'s ``disturbance``).
DISTURBANCES = ("ramp", "walk")
#: Longest RK4 step of :class:`MGKErrorModel` and of ``mpc``'s prediction model [s].
MAX_MODEL_STEP = 0.005
#: Measurement-noise floor of the laws' filters (``lqr``, ``tvlqr``, ``mpc``): C_L [-], theta [rad],
#: theta_dot [rad/s]; a noise-free sensor still gets this much variance, so the update stays regular.
MEASUREMENT_NOISE_FLOOR = np.array([1e-4, 1e-5, 1e-4])
#: Imaginary step of the complex-step derivatives: exact to round-off for an analytic model.
_COMPLEX_STEP = 1e-30


class Estimator(ABC):
    """The contract of a state estimator for one run (a sampled Kalman-type filter).

    A law calls, at the start of a run, :meth:`reset` with the initial estimate and covariance;
    then at each sample :meth:`predict` over the last sample period (not before the first
    sample) and :meth:`update` with the measurement, and reads :attr:`x` (and :attr:`P`).

    An implementation provides:

    1. ``name``: a short lower-case name (``str(estimator)``; how a controller's ``spec()`` and
       its record show an estimator object).
    2. :meth:`reset`, :meth:`predict`, :meth:`update` and the properties :attr:`x` (writable: a
       law pins a state it knows exactly, such as an actuator lag's output, by assigning it) and
       :attr:`P`.
    3. Optionally :meth:`clone`: an independent copy that a law resets for another run (default
       :func:`copy.deepcopy`).

    Keyword *context* is what the law knows of the model for this step; an estimator uses the
    keys it understands and ignores the others. The keys a law passes are in its documentation
    (``lqr``: ``F``, ``B``, ``Q`` to ``predict`` and ``H``, ``R`` to ``update``).
    """

    #: Short name (shown by ``str()`` and in a controller's spec).
    name: str = ""

    @abstractmethod
    def reset(self, x0, P0) -> None:
        """Start a run from the estimate ``x0`` (shape ``(n,)``) with covariance ``P0`` (``(n, n)``).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial state estimate (in the law's coordinates and units).
        P0 : array_like, shape (n, n)
            Its covariance (units of ``x0`` squared).
        """

    @abstractmethod
    def predict(self, u, **context: Any) -> None:
        """Propagate the estimate over one sample period under the applied command ``u``.

        Parameters
        ----------
        u : float or array_like
            The command the actuator applied over the period (the law's input units:
            [rad/s^2] for gustctl's laws).
        **context
            What the law knows of the model for this step (keys documented by the law).
        """

    @abstractmethod
    def update(self, y, **context: Any) -> None:
        """Correct the estimate with the measurement ``y``.

        Parameters
        ----------
        y : array_like, shape (m,)
            The measurement, in the law's measurement coordinates.
        **context
            What the law knows of the measurement model for this step.
        """

    @property
    @abstractmethod
    def x(self) -> np.ndarray:
        """The state estimate, shape ``(n,)``; assigning replaces it."""

    @x.setter
    @abstractmethod
    def x(self, value) -> None: ...

    @property
    @abstractmethod
    def P(self) -> np.ndarray:
        """The covariance of :attr:`x`, shape ``(n, n)``."""

    def clone(self) -> "Estimator":
        """An independent copy with the same configuration (a law resets it before use)."""
        return copy.deepcopy(self)

    def __str__(self) -> str:
        return self.name or type(self).__name__

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={str(self)!r})"

    def __json__(self) -> str:
        """How a record (a trajectory's ``meta``, written by :func:`gustctl.fileio.jsonable`) shows it."""
        return str(self)


def check_estimator(value: Any, names: tuple[str, ...]) -> Any:
    """A law's ``estimator`` setting: one of its built-in ``names`` or an :class:`Estimator` object
    (kept as given); ``ValueError`` naming both otherwise."""
    if isinstance(value, Estimator) or (isinstance(value, str) and value in names):
        return value
    choice = f"'{names[0]}'" if len(names) == 1 else f"one of {', '.join(names)}"
    raise ValueError(f"estimator must be {choice} or a gustctl.estimators.Estimator object, got {value!r}")


def _column(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.ndim > 1 and v.shape[-1] != 1:
        raise ValueError(f"{name} must be a vector, got shape {v.shape}")
    return v.reshape(-1, 1)


def _matrix(value, name: str) -> np.ndarray | None:
    if value is None:
        return None
    m = np.asarray(value, dtype=float)
    if m.ndim != 2:
        raise ValueError(f"{name} must be a matrix, got shape {m.shape}")
    return m


class _FilterpyEstimator(Estimator):
    """What the filterpy-backed estimators share: the filter of the current run (``filter_``, made by
    ``reset``) and the estimate, covariance and gain read from it."""

    filter_ = None

    def _filter(self):
        if self.filter_ is None:
            raise RuntimeError(f"estimator {self}: reset(x0, P0) first")
        return self.filter_

    @property
    def x(self) -> np.ndarray:
        return self._filter().x[:, 0].copy()

    @x.setter
    def x(self, value) -> None:
        self._filter().x = _column(value, "x").copy()

    @property
    def P(self) -> np.ndarray:
        return self._filter().P

    @property
    def K(self) -> np.ndarray:
        """The Kalman gain of the latest update, shape ``(n, m)``."""
        return self._filter().K


class KalmanEstimator(_FilterpyEstimator):
    """Linear discrete Kalman filter on :class:`filterpy.kalman.KalmanFilter`.

    ``x_k = F x_{k-1} + B u + noise (covariance Q)``, ``y_k = H x_k + noise (covariance R)``;
    filterpy's predict and its Joseph-form update. Each matrix is the one given at construction
    unless the law passes another in the step's context (``predict(u, F=, B=, Q=)``,
    ``update(y, H=, R=)``): a time-varying model is given step by step that way.

    Parameters
    ----------
    F, B, H, Q, R : array_like, optional
        Transition ``(n, n)``, input ``(n, p)``, measurement ``(m, n)``, process-noise ``(n, n)``
        and measurement-noise ``(m, m)`` matrices; those not given must come in the context.
    name : str
        Default ``"kalman"``.

    Attributes
    ----------
    filter_ : filterpy.kalman.KalmanFilter
        The filter of the current run (made by :meth:`reset`).
    """

    def __init__(self, F=None, B=None, H=None, Q=None, R=None, *, name: str = "kalman") -> None:
        self.F, self.B, self.H = _matrix(F, "F"), _matrix(B, "B"), _matrix(H, "H")
        self.Q, self.R = _matrix(Q, "Q"), _matrix(R, "R")
        self.name = name
        self.filter_ = None

    def reset(self, x0, P0) -> None:
        from filterpy.kalman import KalmanFilter

        x0 = _column(x0, "x0")
        n = x0.shape[0]
        m = self.H.shape[0] if self.H is not None else (self.R.shape[0] if self.R is not None else 1)
        kf = KalmanFilter(dim_x=n, dim_z=m, dim_u=1 if self.B is None else self.B.shape[1])
        for key in ("F", "B", "H", "Q", "R"):
            if getattr(self, key) is not None:
                setattr(kf, key, getattr(self, key))
        kf.x = x0
        kf.P = np.array(P0, dtype=float).reshape(n, n)
        self.filter_ = kf

    def _given(self, key: str, context: dict[str, Any]) -> np.ndarray:
        value = context.get(key)
        if value is None:
            value = getattr(self, key)
        if value is None:
            raise ValueError(f"estimator {self}: no {key} matrix; give it at construction or in the context")
        return value

    def predict(self, u, **context: Any) -> None:
        kf = self._filter()
        F, B, Q = (self._given(k, context) for k in ("F", "B", "Q"))
        kf.predict(u=_column(u, "u"), B=B, F=F, Q=Q)

    def update(self, y, **context: Any) -> None:
        kf = self._filter()
        H, R = self._given("H", context), self._given("R", context)
        kf.update(_column(y, "y"), R=R, H=H)


def _extended_filter_class():
    """:class:`filterpy.kalman.ExtendedKalmanFilter` whose state prediction is the model's own
    (filterpy: "if you need to compute the next state yourself, override ``predict_x``")."""
    from filterpy.kalman import ExtendedKalmanFilter

    class _ModelEKF(ExtendedKalmanFilter):
        transition: Callable = None
        context: dict = {}

        def predict_x(self, u=0):
            x_next, F = self.transition(self.x[:, 0].copy(), u, self.context)
            self.x = _column(x_next, "x_next")
            self.F = np.asarray(F, dtype=float)

    return _ModelEKF


class ExtendedKalmanEstimator(_FilterpyEstimator):
    """Extended Kalman filter on :class:`filterpy.kalman.ExtendedKalmanFilter`.

    The model is two callables of the estimate ``x`` (shape ``(n,)``), the command ``u`` and
    the step's context (a dict):

    * ``transition(x, u, context) -> (x_next, F)``: the state one sample period later and the
      exact Jacobian ``F = d x_next / d x`` (shape ``(n, n)``);
    * ``measurement(x, u, context) -> (y_pred, H)``: the predicted measurement and its exact
      Jacobian ``H = d y_pred / d x`` (``(m, n)``). Here ``u`` is the command of the latest
      :meth:`predict` (0 before the first), the one held while the sensors were read.

    filterpy's predict (``P = F P F^T + Q``) and its Joseph-form update. ``Q`` and ``R`` are
    those given here unless the context carries others (keys ``Q`` in ``predict``, ``R`` in
    ``update``); the remaining context goes to the callables.

    Parameters
    ----------
    transition, measurement : callable
        The model, as above.
    Q : array_like, optional
        Process-noise covariance over one period ``(n, n)``.
    R : array_like, optional
        Measurement-noise covariance ``(m, m)``.
    name : str
        Default ``"ekf"``.

    Attributes
    ----------
    filter_ : filterpy.kalman.ExtendedKalmanFilter
        The filter of the current run (made by :meth:`reset`).
    """

    def __init__(self, transition: Callable, measurement: Callable, Q=None, R=None, *,
                 name: str = "ekf") -> None:
        if not (callable(transition) and callable(measurement)):
            raise TypeError("ExtendedKalmanEstimator: transition and measurement must be callables")
        self.transition, self.measurement = transition, measurement
        self.Q, self.R = _matrix(Q, "Q"), _matrix(R, "R")
        self.name = name
        self.filter_ = None

    def clone(self) -> "ExtendedKalmanEstimator":
        """A new filter on the same model callables (shared, not copied) and noise matrices."""
        return type(self)(self.transition, self.measurement, self.Q, self.R, name=self.name)

    def reset(self, x0, P0) -> None:
        x0 = _column(x0, "x0")
        n = x0.shape[0]
        m = self.R.shape[0] if self.R is not None else 1
        ekf = _extended_filter_class()(dim_x=n, dim_z=m)
        ekf.transition = self.transition
        ekf.x = x0
        ekf.P = np.array(P0, dtype=float).reshape(n, n)
        if self.Q is not None:
            ekf.Q = self.Q
        if self.R is not None:
            ekf.R = self.R
        self.filter_ = ekf
        self.u_ = 0.0

    def predict(self, u, **context: Any) -> None:
        ekf = self._filter()
        Q = context.pop("Q", None)
        context.pop("F", None)           # a linear model's matrices: the callables know better
        context.pop("B", None)
        if Q is not None:
            ekf.Q = _matrix(Q, "Q")
        ekf.context = context
        ekf.predict(u=u)
        self.u_ = u

    def update(self, y, **context: Any) -> None:
        ekf = self._filter()
        R = context.pop("R", None)
        context.pop("H", None)
        y_pred, H = self.measurement(self.x, self.u_, context)
        y_pred = _column(y_pred, "y_pred")
        H = np.asarray(H, dtype=float)
        ekf.update(_column(y, "y"), HJacobian=lambda _x: H, Hx=lambda _x: y_pred,
                   R=None if R is None else _matrix(R, "R"))


class MGKErrorModel:
    """The mGK model in ``lqr``'s error coordinates, with an unknown gust as a disturbance state.

    State ``z = [dtheta, dtheta_dot, dq, (a), w]``: deviations from the reference
    ``[theta_ref, 0, q_ref]`` [rad, rad/s, -], with an actuator lag the acceleration the wing
    feels ``a`` [rad/s^2], and the disturbance ``w`` [m/s, m/s^2], a random walk (constant over a
    period but for its process noise): ``"ramp"``, ``w = [G, G_dot]`` with ``G`` growing at
    ``G_dot`` over the period; ``"walk"``, ``w = [G]``, ``G_dot = 0``. It is the nonlinear
    counterpart of ``lqr``'s linear filter, in its coordinates and with its measurement: the mGK
    model is not told the gust (the design model's gust is not read, its prior is no gust); the
    disturbance state is the model's gust input ``G``, ``G_dot``, so an estimate of ``w`` is an
    estimate of the chord-averaged gust.

    * :meth:`transition`: RK4 over the sample period ``period`` (equal steps of at most
      :data:`MAX_MODEL_STEP` and of a quarter of the lag, as the simulation resolves it) with
      the command held, the lag integrated exactly
      (:func:`gustctl.simulation.stage_accelerations`), ``G = w_0 + w_1 s`` over the period.
    * :meth:`measurement`: ``[C_L - C_L,ref - D a, dtheta, dtheta_dot]``, the lift without its
      added-mass part (``lqr`` removes the known ``D a`` from the measured lift).
    * :meth:`linear_equivalent`: the state with its disturbance replaced by the one a *linear*
      lift model needs to explain this model's lift (and its rate) there, which is what a
      regulator designed on that linear model acts on (``lqr``'s ``estimator="ekf"``).

    The equations are :meth:`gustctl.plant.Plant.terms` (the model's one copy) and the Jacobians
    exact: the transition's by complex step of the whole RK4 step (all ``n`` directions in one
    vectorised evaluation; for an analytic map the complex step is exact to round-off), the
    measurement's from :meth:`gustctl.plant.Plant.jacobians`.

    Parameters
    ----------
    plant : gustctl.plant.Plant
        The design model (its gust is not read).
    period : float
        Sample period [s], > 0.
    disturbance : {"ramp", "walk"}
        Disturbance model. Default ``"ramp"``.
    actuator_tau : float, optional
        First-order actuator lag [s], > 0; ``None`` for none.
    """

    def __init__(self, plant: Plant, period: float, disturbance: str = "ramp",
                 actuator_tau: float | None = None) -> None:
        if not isinstance(plant, Plant):
            raise TypeError(f"plant must be a gustctl.plant.Plant, got {type(plant).__name__}")
        self.plant = plant
        self.period = check_range("period", period, gt=0, unit="s")
        self.disturbance = check_choice("disturbance", disturbance, DISTURBANCES)
        self.actuator_tau = None if actuator_tau is None else check_range("actuator_tau", actuator_tau,
                                                                          gt=0, unit="s")
        self.n_plant = 3 if actuator_tau is None else 4
        self.n = self.n_plant + (2 if disturbance == "ramp" else 1)
        steps = max(1, int(math.ceil(self.period / MAX_MODEL_STEP - 1e-9)))
        self.substeps = max(steps, int(lag_substeps(np.array([self.period]), self.actuator_tau)[0]))
        self.x_ref = plant.reference_state
        self.cl_ref = float(plant.cl_ref)
        self.added_mass_gain = float(plant.params.added_mass_gain)

    def _split(self, z):
        """``(theta, theta_dot, q, a, G, G_dot)`` of the state(s) ``z`` (last axis): the mGK state
        absolute, ``a`` (``None`` without a lag) and the disturbance ``w`` as ``G``, ``G_dot``."""
        m = self.n_plant
        a = z[..., 3] if m == 4 else None
        G = z[..., m]
        G_dot = z[..., m + 1] if self.disturbance == "ramp" else 0.0 * G
        return (self.x_ref[0] + z[..., 0], z[..., 1], self.x_ref[2] + z[..., 2], a, G, G_dot)

    def step(self, z, u: float):
        """The state(s) ``z`` (last axis; real or complex) one period later under the held ``u``
        (a float, or an array of one command per state)."""
        th, thd, q, a, G, G_dot = self._split(z)
        plant, S = self.plant, self.substeps
        h = self.period / S
        inv_tau = 0.0 if self.actuator_tau is None else 1.0 / self.actuator_tau
        half, sixth = 0.5 * h, h / 6.0
        for _ in range(S):
            s0, sm, s1 = stage_accelerations(u, u, a if a is not None else u, h, inv_tau)
            Gm, G1 = G + half * G_dot, G + h * G_dot

            def rate(th_, thd_, q_, s, G_):
                r = plant.terms(np.stack(np.broadcast_arrays(th_, thd_, q_), axis=-1), s, G=G_, G_dot=G_dot)
                return r.theta_rate, r.q_rate

            # Eqs. (10)-(12) by classical RK4 (the stages as gustctl.simulation takes them).
            k1 = rate(th, thd, q, s0, G)
            k2 = rate(th + half * k1[0], thd + half * s0, q + half * k1[1], sm, Gm)
            k3 = rate(th + half * k2[0], thd + half * sm, q + half * k2[1], sm, Gm)
            k4 = rate(th + h * k3[0], thd + h * sm, q + h * k3[1], s1, G1)
            th = th + sixth * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            thd = thd + h * sm + sixth * (s0 + s1 - 2.0 * sm)
            q = q + sixth * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            if a is not None:
                a = s1                    # the lag's exact response at the step's end
            G = G1
        parts = [th - self.x_ref[0], thd, q - self.x_ref[2]]
        if a is not None:
            parts.append(a)
        parts.append(G)
        if self.disturbance == "ramp":
            parts.append(G_dot)
        return np.stack(np.broadcast_arrays(*parts), axis=-1)

    def transition(self, x, u, context=None):
        """``(x_next, F)``: :meth:`step` and its exact Jacobian ``d x_next / d x`` (complex step)."""
        x = np.asarray(x, dtype=float)
        u = float(np.ravel(u)[0]) if np.ndim(u) else float(u)
        Z = x[None, :] + (1j * _COMPLEX_STEP) * np.eye(x.size)
        out = self.step(Z, u)
        return out[0].real.copy(), out.imag.T / _COMPLEX_STEP

    def _measured_lift(self, z, u):
        """The measured lift ``C_L - C_L,ref - D a`` of the state(s) ``z`` (last axis; real or
        complex) and the separation rate ``q_dot``, with ``u`` held (read only without a lag)."""
        th, thd, q, a, G, G_dot = self._split(z)
        s = a if a is not None else u
        r = self.plant.terms(np.stack(np.broadcast_arrays(th, thd, q), axis=-1), s, G=G, G_dot=G_dot)
        return r.cl - self.cl_ref - self.added_mass_gain * s, r.q_rate

    def linear_equivalent(self, z, u, lift_row, gust_gain: float) -> np.ndarray:
        """The state(s) ``z`` with the disturbance replaced by a linear model's *equivalent* one.

        A linear model of the lift, ``lift_row . dx + gust_gain G`` (``dx`` the plant states
        ``[dtheta, dtheta_dot, dq, (a)]``; ``lqr``'s measured-lift row ``H_[0]``), explains a large
        gust with a disturbance other than the gust: the separation curve is far from linear. The
        equivalent disturbance is the one that makes that linear model's measured lift (and, for
        ``"ramp"``, its rate) equal this model's at ``z``, the plant states left as they are:

        * ``G_eq = (y(z) - lift_row . dx) / gust_gain``, ``y`` the measured lift
          ``C_L - C_L,ref - D a`` of this model (:meth:`measurement`'s first row);
        * ``"ramp"``: ``G_dot_eq = dG_eq/dt`` along this model (``dtheta' = theta_dot``,
          ``dtheta_dot' = u``, ``q' = q_dot``, ``G' = G_dot``; the measured lift does not depend on
          ``a``), i.e. the rate of the linear lift equals the model's lift rate. The directional
          derivative is a complex step, exact to round-off.

        Parameters
        ----------
        z : array_like, shape (..., n)
            State(s) of this model (an estimate).
        u : float or array_like, shape (...)
            The command held [rad/s^2] (read only without a lag: the wing then feels it).
        lift_row : array_like, shape (n_plant,)
            The linear model's measured-lift row on the plant states.
        gust_gain : float
            The linear model's ``dC_L/dG`` [s/m], nonzero.

        Returns
        -------
        ndarray, shape (..., n)
            ``z`` with ``w`` replaced by ``[G_eq, (G_dot_eq)]``.
        """
        z = np.asarray(z, dtype=float)
        u = np.asarray(u, dtype=float)
        m = self.n_plant
        row = np.asarray(lift_row, dtype=float)
        y, q_rate = self._measured_lift(z, u)
        out = z.copy()
        out[..., m] = (y - z[..., :m] @ row) / gust_gain
        if self.disturbance == "ramp":
            th, thd, q, a, G, G_dot = self._split(z)
            s = a if a is not None else u + 0.0 * thd
            v = np.zeros_like(z)
            v[..., 0], v[..., 1], v[..., 2], v[..., m] = thd, s, q_rate, G_dot
            y_dot = np.imag(self._measured_lift(z + (1j * _COMPLEX_STEP) * v, u)[0]) / _COMPLEX_STEP
            out[..., m + 1] = (y_dot - v[..., :m] @ row) / gust_gain
        return out

    def measurement(self, x, u=0.0, context=None):
        """``(y_pred, H)``: ``[C_L - C_L,ref - D a, dtheta, dtheta_dot]`` and its exact Jacobian."""
        x = np.asarray(x, dtype=float)
        th, thd, q, a, G, G_dot = self._split(x)
        s = float(a) if a is not None else float(np.ravel(u)[0])
        state = np.array([th, thd, q])
        plant = self.plant
        cl = float(plant.terms(state, s, G=G, G_dot=G_dot).cl)
        jac = plant.jacobians(state, s, G=G, G_dot=G_dot)
        H = np.zeros((3, x.size))
        H[0, :3] = jac.cl_x               # the added mass D a is removed: no a column
        # dC_L/dG by complex step of the model (as Plant.linear_matrices takes it); C_L has no G_dot.
        H[0, self.n_plant] = np.imag(plant.terms(state, s, G=G + 1j * _COMPLEX_STEP, G_dot=G_dot).cl) / _COMPLEX_STEP
        H[1, 0] = H[2, 1] = 1.0
        y = np.array([cl - self.cl_ref - self.added_mass_gain * s, x[0], x[1]])
        return y, H
