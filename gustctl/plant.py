"""The modified Goman-Khrabrov (mGK) plant: a pitching wing in a transverse gust.

State ``x = [theta, theta_dot, q]`` (rad, rad/s, -), input ``u = theta_ddot``
(rad/s^2), output ``C_L`` (docs/problem.md, Eqs. 8-12)::

    alpha_eff     = ( U sin(theta) - G cos(theta) + k theta_dot ) / U
    alpha_eff_dot = ( U theta_dot cos(theta) + G theta_dot sin(theta) - G_dot cos(theta) + k u ) / U
    d(theta)/dt     = theta_dot
    d(theta_dot)/dt = u
    d(q)/dt         = ( -q + q0(alpha_eff - tau2 alpha_eff_dot) ) / tau1
    C_L = a1 alpha_eff q + a2 (alpha_eff - alpha0)(1 - q) + (pi b/U)(theta_dot - (a b/U) u)

The gust enters only through the chord averages ``G(t)``, ``G_dot(t)``
(:mod:`gustctl.gusts`). The equations are written once, in :func:`mgk_equations`
(:func:`mgk_terms` names its values), made by :func:`make_equations` for a math
namespace: Python floats (``math``), NumPy arrays, complex steps and CasADi alike, and
compiled from the same code for the simulation kernel (:mod:`gustctl.simulation`); the
analytic Jacobians (:func:`make_jacobian_entries`, :func:`mgk_jacobians`) are checked against
them by complex step in the tests.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .gusts import GustProfile, NoGust, make_gust
from .params import TASK_PARAMETERS, MGKParams, preset

__all__ = ["Plant", "case_plant", "MGKTerms", "MGKJacobians", "mgk_terms", "mgk_jacobians"]


class MGKTerms(NamedTuple):
    """Model values at one point (or arrays of points)."""

    theta_rate: Any      #: d(theta)/dt [rad/s]
    theta_dot_rate: Any  #: d(theta_dot)/dt [rad/s^2]
    q_rate: Any          #: dq/dt [1/s]
    cl: Any              #: lift coefficient [-]
    alpha_eff: Any       #: effective angle of attack [rad]
    alpha_eff_dot: Any   #: its rate [rad/s]


class MGKJacobians(NamedTuple):
    """Analytic derivatives; array-valued entries broadcast over points."""

    f_x: np.ndarray   #: df/dx, shape (..., 3, 3)
    f_u: np.ndarray   #: df/du, shape (..., 3)
    cl_x: np.ndarray  #: dC_L/dx, shape (..., 3)
    cl_u: Any         #: dC_L/du (the added-mass feed-through D)


class _Coefficients(NamedTuple):
    """Constants of the equations, computed once from the parameters (a tuple of floats, so the
    compiled simulation kernel takes it as it is)."""

    U: float
    k_over_U: float
    inv_tau1: float
    tau2: float
    a1: float
    a2: float
    alpha0: float
    inv_sigma2: float
    rate_gain: float      # pi b / U        [s/rad]
    D: float              # -pi a b^2/U^2   [s^2/rad]

    @classmethod
    def from_params(cls, p: MGKParams) -> "_Coefficients":
        b = p.semichord
        return cls(U=p.speed, k_over_U=p.k / p.speed, inv_tau1=1.0 / p.tau1, tau2=p.tau2,
                   a1=p.a1, a2=p.a2, alpha0=p.alpha0, inv_sigma2=1.0 / p.sigma ** 2,
                   rate_gain=math.pi * b / p.speed, D=p.added_mass_gain)


def make_equations(xp):
    """The model equations on the math namespace ``xp`` (docs/problem.md, Eqs. 8-12), the one copy.

    Returns ``equations(c, theta, theta_dot, q, u, G, G_dot)``, :func:`mgk_terms` as a plain tuple
    ``(theta_rate, theta_dot_rate, q_rate, cl, alpha_eff, alpha_eff_dot)``. ``xp`` is ``math``
    (Python floats), ``numpy`` (arrays, complex steps, and what numba compiles for the simulation
    kernels), or any module with ``sin``, ``cos``, ``exp`` (CasADi).
    """
    def equations(c, theta, theta_dot, q, u, G, G_dot):
        st, ct = xp.sin(theta), xp.cos(theta)
        inv_U = 1.0 / c.U
        alpha = st - G * ct * inv_U + c.k_over_U * theta_dot                              # Eq. (8)
        alpha_dot = theta_dot * ct + (G * theta_dot * st - G_dot * ct) * inv_U + c.k_over_U * u  # Eq. (9)
        xi = alpha - c.tau2 * alpha_dot
        q0 = xp.exp(-xi * xi * c.inv_sigma2)
        q_rate = (q0 - q) * c.inv_tau1                                                    # Eq. (10)
        cl = (c.a1 * alpha * q + c.a2 * (alpha - c.alpha0) * (1.0 - q)
              + c.rate_gain * theta_dot + c.D * u)                                        # Eq. (10), added mass
        return theta_dot, u, q_rate, cl, alpha, alpha_dot

    return equations


#: The model equations on NumPy (:func:`make_equations`).
mgk_equations = make_equations(np)

_NAMESPACED: dict[int, Any] = {id(np): mgk_equations}


def equations_in(xp):
    """:func:`make_equations` for ``xp``, made once per namespace."""
    eqs = _NAMESPACED.get(id(xp))
    if eqs is None:
        eqs = _NAMESPACED[id(xp)] = make_equations(xp)
    return eqs


def mgk_terms(c: _Coefficients, theta, theta_dot, q, u, G, G_dot, xp=np) -> MGKTerms:
    """Right-hand side, lift and effective angle of attack (docs/problem.md, Eqs. 8-12).

    ``xp`` is the math namespace: ``math`` for Python floats, ``numpy`` (or any
    module with ``sin``, ``cos``, ``exp`` that accepts complex numbers) for arrays.
    The equations are :func:`mgk_equations`.
    """
    return MGKTerms(*equations_in(xp)(c, theta, theta_dot, q, u, G, G_dot))


def make_jacobian_entries(equations, xp):
    """The entries of :func:`mgk_jacobians` that are not constant, on ``equations`` (from
    :func:`make_equations`) and the math namespace ``xp``.

    Returns ``entries(c, theta, theta_dot, q, u, G, G_dot)``, the tuple
    ``(df2/dtheta, df2/dtheta_dot, df2/du, dC_L/dtheta, dC_L/dtheta_dot, dC_L/dq)``
    (``f2 = dq/dt``; the Appendix with the typos listed in docs/problem.md corrected); the
    solvers' derivative kernel compiles it (:mod:`gustctl.optimal.problem`).
    """
    def entries(c, theta, theta_dot, q, u, G, G_dot):
        alpha, alpha_dot = equations(c, theta, theta_dot, q, u, G, G_dot)[4:]
        xi = alpha - c.tau2 * alpha_dot
        dq0 = -2.0 * xi * c.inv_sigma2 * xp.exp(-xi * xi * c.inv_sigma2)  # q0'(xi), at alpha - tau2 alpha_dot
        st, ct = xp.sin(theta), xp.cos(theta)
        inv_U = 1.0 / c.U
        # Partial derivatives of alpha_eff and alpha_eff_dot.
        da_dth = ct + G * st * inv_U
        da_dthd = c.k_over_U
        dad_dth = -theta_dot * st + (G * theta_dot * ct + G_dot * st) * inv_U   # typo 3: theta_dot kept
        dad_dthd = ct + G * st * inv_U
        dad_du = c.k_over_U
        slope = c.a1 * q + c.a2 * (1.0 - q)                      # typo 4: the slopes a1, a2
        return (c.inv_tau1 * dq0 * (da_dth - c.tau2 * dad_dth),
                c.inv_tau1 * dq0 * (da_dthd - c.tau2 * dad_dthd),
                -c.inv_tau1 * c.tau2 * dq0 * dad_du,
                slope * da_dth,
                slope * da_dthd + c.rate_gain,
                c.a1 * alpha - c.a2 * (alpha - c.alpha0))         # m1(alpha) - m2(alpha)

    return entries


#: The Jacobian entries on NumPy (:func:`make_jacobian_entries`).
mgk_jacobian_entries = make_jacobian_entries(mgk_equations, np)

_ENTRIES: dict[int, Any] = {id(np): mgk_jacobian_entries}


def jacobian_entries_in(xp):
    """:func:`make_jacobian_entries` for the namespace ``xp`` (``math``: Python floats, a few
    microseconds a point, for a law evaluating the model at one state per sample), made once."""
    ent = _ENTRIES.get(id(xp))
    if ent is None:
        ent = _ENTRIES[id(xp)] = make_jacobian_entries(equations_in(xp), xp)
    return ent


def mgk_jacobians(c: _Coefficients, theta, theta_dot, q, u, G, G_dot) -> MGKJacobians:
    """Analytic df/dx, df/du, dC_L/dx, dC_L/du (:func:`mgk_jacobian_entries` and the constant entries)."""
    theta, theta_dot, q, u, G, G_dot = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (theta, theta_dot, q, u, G, G_dot)))
    f20, f21, fu2, cl0, cl1, cl2 = mgk_jacobian_entries(c, theta, theta_dot, q, u, G, G_dot)
    shape = theta.shape
    f_x = np.zeros(shape + (3, 3))
    f_x[..., 0, 1] = 1.0
    f_x[..., 2, 0] = f20
    f_x[..., 2, 1] = f21
    f_x[..., 2, 2] = -c.inv_tau1
    f_u = np.zeros(shape + (3,))
    f_u[..., 1] = 1.0
    f_u[..., 2] = fu2
    cl_x = np.empty(shape + (3,))
    cl_x[..., 0] = cl0
    cl_x[..., 1] = cl1
    cl_x[..., 2] = cl2
    cl_u = np.full(shape, c.D)
    return MGKJacobians(f_x, f_u, cl_x, cl_u)


class Plant:
    """A wing with mGK aerodynamics flying through a gust.

    Parameters
    ----------
    params : MGKParams
        Wing and model parameters (e.g. :func:`gustctl.params.xu2022`).
    gust : GustProfile, optional
        The gust; default no gust (uniform flow).

    Notes
    -----
    Methods taking ``x`` accept an array whose last axis is the state
    ``[theta, theta_dot, q]``; ``t`` is time in seconds. Gust averages are
    evaluated at ``t`` unless given explicitly as ``G``, ``G_dot``.
    """

    def __init__(self, params: MGKParams, gust: GustProfile | None = None) -> None:
        if not isinstance(params, MGKParams):
            raise TypeError(f"params must be MGKParams, got {type(params).__name__}")
        self.params = params
        self.gust = gust if gust is not None else NoGust()
        if not isinstance(self.gust, GustProfile):
            raise TypeError(f"gust must be a GustProfile, got {type(self.gust).__name__}")
        self.coefficients = _Coefficients.from_params(params)

    def __repr__(self) -> str:
        return f"Plant({self.params!r}, {self.gust!r})"

    def with_model(self, **changes: Any) -> "Plant":
        """The same gust on a wing whose model parameters differ (a *truth* plant for model
        mismatch, ``docs/problem.md``, "Hardware and model mismatch"); names from
        :data:`gustctl.params.TRUTH_PARAMETERS`, SI units. Raises ``ValueError`` naming a bad
        value or a task parameter (``cl_ref``, ``theta_ref``)."""
        task = sorted(set(changes) & set(TASK_PARAMETERS))
        if task:
            raise ValueError(f"a truth keeps the design's {', '.join(task)} (the task, not the physics)")
        return Plant(self.params.replace(**changes), self.gust)

    # ---- time horizon -------------------------------------------------------
    @property
    def t_exit(self) -> float:
        """Trailing-edge exit time ``(c + W)/U`` [s]."""
        return (self.params.chord + self.gust.width) / self.params.speed

    @property
    def horizon(self) -> tuple[float, float]:
        """``(t0, tf) = (0, t_exit + 5 tau1)`` [s] (docs/problem.md, Section IV)."""
        return 0.0, self.t_exit + 5.0 * self.params.tau1

    def t_star(self, t):
        """Convective time ``t* = U t / c`` [chords] for ``t`` [s]."""
        return np.asarray(t) * (self.params.speed / self.params.chord)

    # ---- reference ----------------------------------------------------------
    @property
    def reference_state(self) -> np.ndarray:
        """``x_ref = [theta_ref, 0, q_ref]`` (docs/problem.md, Eq. 24)."""
        p = self.params
        return np.array([p.theta_ref, 0.0, p.q_ref])

    @property
    def cl_ref(self) -> float:
        """Reference lift coefficient ``C_L,ref``."""
        return self.params.cl_ref

    @property
    def terminal_target(self) -> np.ndarray:
        """Constrained terminal values ``[theta_ref, 0]`` (docs/problem.md, Eq. 27)."""
        return np.array([self.params.theta_ref, 0.0])

    # ---- model ----------------------------------------------------------------
    def gust_averages(self, t) -> tuple[np.ndarray, np.ndarray]:
        """``G(t)`` [m/s] and ``G_dot(t)`` [m/s^2]."""
        return self.gust.chord_averages(t, self.params.chord, self.params.speed)

    def _split(self, x, u, t, G, G_dot):
        x = np.asarray(x)
        if x.shape[-1] != 3:
            raise ValueError(f"state must have 3 components [theta, theta_dot, q], got shape {x.shape}")
        if G is None or G_dot is None:
            G, G_dot = self.gust_averages(0.0 if t is None else t)
        return x[..., 0], x[..., 1], x[..., 2], u, G, G_dot

    def terms(self, x, u=0.0, t=None, *, G=None, G_dot=None) -> MGKTerms:
        """All model values at ``(x, u, t)``; see :class:`MGKTerms`. Accepts complex input."""
        return mgk_terms(self.coefficients, *self._split(x, u, t, G, G_dot), xp=np)

    def dynamics(self, x, u=0.0, t=None, *, G=None, G_dot=None) -> np.ndarray:
        """State derivative ``f(x, u, t)``, shape like ``x``."""
        r = self.terms(x, u, t, G=G, G_dot=G_dot)
        return np.stack(np.broadcast_arrays(r.theta_rate, r.theta_dot_rate, r.q_rate), axis=-1)

    def lift(self, x, u=0.0, t=None, *, G=None, G_dot=None):
        """Lift coefficient ``C_L(x, u, t)`` including added mass."""
        return self.terms(x, u, t, G=G, G_dot=G_dot).cl

    def alpha_eff(self, x, t=None, *, G=None, G_dot=None):
        """Effective angle of attack [rad] (docs/problem.md, Eq. 8)."""
        return self.terms(x, 0.0, t, G=G, G_dot=G_dot).alpha_eff

    def alpha_eff_dot(self, x, u=0.0, t=None, *, G=None, G_dot=None):
        """Rate of the effective angle of attack [rad/s] (docs/problem.md, Eq. 9)."""
        return self.terms(x, u, t, G=G, G_dot=G_dot).alpha_eff_dot

    def jacobians(self, x, u=0.0, t=None, *, G=None, G_dot=None) -> MGKJacobians:
        """Analytic ``df/dx``, ``df/du``, ``dC_L/dx``, ``dC_L/du``; see :class:`MGKJacobians`."""
        return mgk_jacobians(self.coefficients, *self._split(x, u, t, G, G_dot))

    # ---- linearisation --------------------------------------------------------
    def linearize(self):
        """Linearised error dynamics at the reference, as a ``control.StateSpace``.

        States are deviations ``[dtheta, dtheta_dot, dq]`` from :attr:`reference_state`;
        inputs ``[u, G, G_dot]`` (pitch acceleration [rad/s^2] and the gust's chord
        averages [m/s], [m/s^2], zero at the reference, the disturbance channels);
        outputs ``[dC_L, dtheta, dtheta_dot]`` (the sensors). Derivatives with respect
        to ``G`` and ``G_dot`` are taken by complex step of the model itself.
        """
        import control

        A, B, C, Dm = self.linear_matrices()
        return control.ss(A, B, C, Dm, inputs=["u", "G", "G_dot"],
                          outputs=["cl", "theta", "theta_dot"],
                          states=["theta", "theta_dot", "q"], name="mgk_linear")

    def linear_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C, D)`` of :meth:`linearize` as arrays."""
        x0 = self.reference_state
        jac = self.jacobians(x0, 0.0, G=0.0, G_dot=0.0)
        h = 1e-30
        cols_f, cols_y = [], []
        for dG, dGd in ((h, 0.0), (0.0, h)):
            r = mgk_terms(self.coefficients, x0[0], x0[1], x0[2], 0.0, 1j * dG, 1j * dGd, xp=np)
            cols_f.append(np.array([r.theta_rate, r.theta_dot_rate, r.q_rate]).imag / h)
            cols_y.append(np.imag(r.cl) / h)
        A = jac.f_x
        B = np.column_stack([jac.f_u, *cols_f])
        C = np.vstack([jac.cl_x, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        Dm = np.zeros((3, 3))
        Dm[0] = [float(jac.cl_u), cols_y[0], cols_y[1]]
        return A, B, C, Dm

    def as_nonlinear_iosystem(self, name: str = "mgk"):
        """The plant as a ``control.NonlinearIOSystem``.

        Input ``u`` [rad/s^2]; states ``theta, theta_dot, q``; outputs
        ``cl, theta, theta_dot``. The gust is a known function of time and is
        evaluated inside the update function.
        """
        import control

        def updfcn(t, x, u, params):
            G, Gd = self.gust_averages(t)
            return self.dynamics(np.asarray(x, float), float(np.ravel(u)[0]), G=float(G), G_dot=float(Gd))

        def outfcn(t, x, u, params):
            G, Gd = self.gust_averages(t)
            cl = self.lift(np.asarray(x, float), float(np.ravel(u)[0]), G=float(G), G_dot=float(Gd))
            return np.array([cl, x[0], x[1]])

        return control.nlsys(updfcn, outfcn, inputs=["u"], outputs=["cl", "theta", "theta_dot"],
                             states=["theta", "theta_dot", "q"], name=name)


def case_plant(gust_ratio: float = 1.25, gust_width: float = 3.0, pitch_axis: float = 0.25,
               gust: str = "sine-squared", *, preset_name: str = "xu2022",
               overrides: dict[str, Any] | None = None, **gust_options: Any) -> Plant:
    """A plant for a case given the way papers and studies state it.

    Parameters
    ----------
    gust_ratio : float
        ``GR = V_max / U`` [-].
    gust_width : float
        Gust width in **chords**.
    pitch_axis : float
        Pitch-axis position in **chords** from the leading edge.
    gust : str
        Profile name (see :data:`gustctl.gusts.GUSTS`).
    preset_name : str
        Parameter preset; ``overrides`` are applied to it.
    **gust_options
        Profile options (``edge`` for ``top-hat``).

    Raises
    ------
    ValueError
        For a bad value, naming it (widths are checked in metres by the gust).
    """
    params = preset(preset_name, **{**(overrides or {}), "pitch_axis": pitch_axis})
    return Plant(params, make_gust(gust, gust_ratio=gust_ratio, width=gust_width * params.chord, **gust_options))
