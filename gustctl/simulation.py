"""Fixed-step 4th-order Runge-Kutta simulation of the mGK plant.

This is the one integrator of gustctl: the optimal-control solvers discretise
the problem with the same scheme (:func:`rk4_run` with ``store_stages=True``),
so a control found by them reproduces its cost exactly when simulated.

Discretisation
--------------
The grid has ``N`` steps on ``[t0, tf]``, piecewise uniform with nodes at the gust
events (see :class:`TimeGrid`). An open-loop control is either a
sequence of ``N`` values held constant over each step (zero-order hold, the
natural input of a sampled actuator), or ``N + 1`` node values played piecewise
linearly (``u_interpolation="linear"``: the stages see the node values and their
mean, which removes the added-mass ripple a held control puts into C_L). A feedback
law ``u = law(t, x)`` is evaluated at every Runge-Kutta stage (continuous
feedback), which keeps the scheme 4th-order for smooth closed loops. The cost
``J = 1/2 int (C_L - C_L,ref)^2 dt`` is integrated as an extra state by the same
stages, so it is 4th-order accurate for the held control too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from .errors import SimulationDiverged
from .plant import Plant, mgk_terms
from .trajectory import Trajectory
from .validation import check_range

__all__ = ["TimeGrid", "time_grid", "simulate", "rk4_run", "rk4_held_step", "rk4_linear_step", "RK4Result",
           "DEFAULT_STEPS", "U_INTERPOLATIONS"]

DEFAULT_STEPS = 1000

ControlLaw = Callable[[float, np.ndarray], float]

#: How an open-loop control array is played (the ``scipy.interpolate.interp1d`` kinds):
#: ``"previous"``, N values each held over its step; ``"linear"``, N + 1 node values,
#: piecewise linear in between.
U_INTERPOLATIONS = ("previous", "linear")


@dataclass(frozen=True)
class TimeGrid:
    """A time grid with the gust averages tabulated where RK4 needs them.

    The grid is piecewise uniform: its nodes include every gust event inside
    the horizon (the instants a gust breakpoint crosses the leading or trailing
    edge, :meth:`GustProfile.event_times`), where ``G`` and ``G_dot`` are not
    smooth, and the ``N`` steps are shared among the pieces in proportion to
    their length. Without this, RK4 steps straddling those instants lose two
    orders of accuracy.

    Attributes
    ----------
    t : ndarray, shape (N + 1,)
        Nodes [s].
    dt : ndarray, shape (N,)
        Step lengths ``t[k+1] - t[k]`` [s].
    G, G_dot : ndarray, shape (N + 1,)
        Gust averages at the nodes [m/s], [m/s^2].
    G_mid, G_dot_mid : ndarray, shape (N,)
        Gust averages at the step midpoints.
    """

    t: np.ndarray
    dt: np.ndarray
    G: np.ndarray
    G_dot: np.ndarray
    G_mid: np.ndarray
    G_dot_mid: np.ndarray

    @property
    def n_steps(self) -> int:
        """Number of steps ``N``."""
        return self.t.size - 1

    @property
    def t_mid(self) -> np.ndarray:
        """Step midpoints [s]."""
        return 0.5 * (self.t[:-1] + self.t[1:])

    @property
    def h(self) -> float:
        """The step length [s], for a uniform grid only (see :attr:`dt`)."""
        if np.ptp(self.dt) > 1e-12 * self.dt[0]:
            raise AttributeError("TimeGrid.h: this grid is piecewise uniform (nodes at the gust events); "
                                 "use TimeGrid.dt, the per-step lengths")
        return float(self.dt[0])


def check_steps(n_steps: Any) -> int:
    """Validate a step count: an integer >= 2."""
    if isinstance(n_steps, bool) or not float(n_steps).is_integer():
        raise ValueError(f"n_steps must be an integer >= 2, got {n_steps!r}")
    n = int(n_steps)
    if n < 2:
        raise ValueError(f"n_steps must be an integer >= 2, got {n_steps!r}")
    return n


def _share_steps(lengths: np.ndarray, n: int) -> np.ndarray:
    """Split ``n`` steps among pieces of the given lengths: at least one each,
    proportional otherwise (largest remainders), so that steps are near-equal."""
    ideal = n * lengths / lengths.sum()
    counts = np.maximum(1, np.floor(ideal).astype(int))
    while counts.sum() < n:
        counts[np.argmax(ideal - counts)] += 1
    while counts.sum() > n:
        ok = np.flatnonzero(counts > 1)
        counts[ok[np.argmin((ideal - counts)[ok])]] -= 1
    return counts


GRIDS = ("graded", "aligned", "uniform")


def _grade(tau: np.ndarray, at_start: bool, at_end: bool) -> np.ndarray:
    """Map uniform ``tau`` in [0, 1] so that steps shrink like ``tau`` (quadratic grading)
    towards the ends that are gust events: smoothstep ``3 tau^2 - 2 tau^3`` for both ends,
    ``tau^2`` or ``tau (2 - tau)`` for one."""
    if at_start and at_end:
        return tau * tau * (3.0 - 2.0 * tau)
    if at_start:
        return tau * tau
    if at_end:
        return tau * (2.0 - tau)
    return tau


def time_grid(plant: Plant, n_steps: int = DEFAULT_STEPS, t0: float | None = None,
              tf: float | None = None, *, spacing: str = "graded") -> TimeGrid:
    """The grid of ``N`` steps on the plant's horizon ``[0, t_exit + 5 tau1]`` (or ``[t0, tf]``).

    Parameters
    ----------
    plant : Plant
    n_steps : int
        Number of steps ``N`` (>= 2).
    t0, tf : float, optional
        Horizon [s]; default :attr:`Plant.horizon`.
    spacing : {"graded", "aligned", "uniform"}
        ``"graded"`` (default): nodes at the gust events and, within each piece
        between events, steps graded quadratically towards the ends that are events
        (``t = a + L g(tau)`` for uniform ``tau`` with ``g = 3 tau^2 - 2 tau^3``, or
        ``tau^2`` / ``tau (2 - tau)`` when only one end is an event: the step next to an
        event is about ``3 L / m^2`` for ``m`` steps in the piece, the largest 1.5 to 2
        times the uniform step); ``"aligned"``: nodes at the events, uniform within
        pieces; ``"uniform"``: equal steps. If ``N`` is smaller than the number of
        pieces the grid is uniform.

    Notes
    -----
    Where a gust edge leaves the trailing edge, ``G_dot`` behaves like
    ``(t_e - t)^(3/2)`` (the chord measure ``d theta0 = dx / (b sin theta0)`` is
    singular there), a property of the model, not of the quadrature. RK4 on a
    uniform or merely aligned grid then converges at order 2.5; quadratic grading
    (mesh exponent 2, the smallest that suits a ``t^(3/2)`` singularity for a
    4th-order method) restores 4th order (``tests/test_simulation.py``).
    """
    if spacing not in GRIDS:
        raise ValueError(f"spacing must be one of {', '.join(GRIDS)}, got {spacing!r}")
    n = check_steps(n_steps)
    h0, h1 = plant.horizon
    t0 = h0 if t0 is None else check_range("t0", t0)
    tf = h1 if tf is None else check_range("tf", tf, gt=t0)
    span = tf - t0
    events = (plant.gust.event_times(plant.params.chord, plant.params.speed) if spacing != "uniform"
              else np.empty(0))
    inner = [e for e in np.sort(events) if t0 + 1e-9 * span < e < tf - 1e-9 * span]
    edges = np.array([t0, *inner, tf])
    lengths = np.diff(edges)
    if lengths.size > n:
        edges, lengths = np.array([t0, tf]), np.array([span])
    counts = _share_steps(lengths, n)
    graded = spacing == "graded" and lengths.size < n
    is_event = lambda t: bool(np.any(np.abs(events - t) <= 1e-9 * span))  # noqa: E731
    pieces = []
    for a, b, m in zip(edges[:-1], edges[1:], counts):
        tau = np.linspace(0.0, 1.0, m + 1)[:-1]
        if graded:
            tau = _grade(tau, is_event(a), is_event(b))
        pieces.append(a + (b - a) * tau)
    t = np.concatenate([*pieces, [tf]])
    dt = np.diff(t)
    G, Gd = plant.gust_averages(t)
    t_mid = 0.5 * (t[:-1] + t[1:])
    Gm, Gdm = plant.gust_averages(t_mid)
    for a in (t, dt, G, Gd, Gm, Gdm):
        a.flags.writeable = False
    return TimeGrid(t, dt, G, Gd, Gm, Gdm)


@dataclass
class RK4Result:
    """Raw output of :func:`rk4_run`.

    ``x`` (N+1, 3) states; ``u`` (N+1,) node commands; ``cl``, ``alpha_eff``
    (N+1,) at the nodes; ``cost`` [s]; ``stages`` (N, 4, 3) stage states and
    ``stage_u`` (N, 4) stage commands when requested; ``u_interpolation`` how
    ``u`` is played between the nodes (:data:`U_INTERPOLATIONS`).
    """

    x: np.ndarray
    u: np.ndarray
    cl: np.ndarray
    alpha_eff: np.ndarray
    cost: float
    stages: np.ndarray | None = None
    stage_u: np.ndarray | None = None
    u_interpolation: str = "previous"


def rk4_held_step(c, th, thd, q, u, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref, xp=math):
    """One classical RK4 step of length ``h`` [s] with the command ``u`` held.

    Works on Python floats (``xp=math``, the fast path of :func:`rk4_run`) and on
    NumPy arrays (``xp=numpy``: many runs at once, as in batch simulations). ``G0``,
    ``Gm``, ``G1`` (and the ``Gd``) are the gust averages at the start, midpoint
    and end of the step. Returns what :func:`rk4_linear_step` returns.
    """
    return rk4_linear_step(c, th, thd, q, u, u, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref, xp)


def rk4_linear_step(c, th, thd, q, u0, u1, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref, xp=math):
    """One classical RK4 step of length ``h`` [s] with ``u`` linear from ``u0`` to ``u1``.

    The stages see ``u0``, the mean ``(u0 + u1)/2`` twice, and ``u1``, so the
    pitch kinematics (``theta_dot' = u``) are integrated exactly; ``u0 = u1`` is
    the held step.

    Returns
    -------
    theta, theta_dot, q : the state after the step
    cost_increment : ``h/12 (e1^2 + 2 e2^2 + 2 e3^2 + e4^2)``, ``e_i = C_L - C_L,ref`` at the stages
    first : :class:`~gustctl.plant.MGKTerms` at the start of the step
    stages : the four stage states ``((theta, theta_dot, q), ...)``
    """
    half = 0.5 * h
    um = 0.5 * (u0 + u1)
    r1 = mgk_terms(c, th, thd, q, u0, G0, Gd0, xp)
    a2, b2, c2 = th + half * r1.theta_rate, thd + half * u0, q + half * r1.q_rate
    r2 = mgk_terms(c, a2, b2, c2, um, Gm, Gdm, xp)
    a3, b3, c3 = th + half * r2.theta_rate, thd + half * um, q + half * r2.q_rate
    r3 = mgk_terms(c, a3, b3, c3, um, Gm, Gdm, xp)
    a4, b4, c4 = th + h * r3.theta_rate, thd + h * um, q + h * r3.q_rate
    r4 = mgk_terms(c, a4, b4, c4, u1, G1, Gd1, xp)
    e1, e2, e3, e4 = r1.cl - cl_ref, r2.cl - cl_ref, r3.cl - cl_ref, r4.cl - cl_ref
    dcost = h / 12.0 * (e1 * e1 + 2.0 * (e2 * e2 + e3 * e3) + e4 * e4)
    sixth = h / 6.0
    th_new = th + sixth * (r1.theta_rate + 2.0 * (r2.theta_rate + r3.theta_rate) + r4.theta_rate)
    thd_new = thd + h * um
    q_new = q + sixth * (r1.q_rate + 2.0 * (r2.q_rate + r3.q_rate) + r4.q_rate)
    return th_new, thd_new, q_new, dcost, r1, ((th, thd, q), (a2, b2, c2), (a3, b3, c3), (a4, b4, c4))


def _rk4_law_step(c, law, t0, t1, th, thd, q, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref):
    """One RK4 step from ``t0`` to ``t1 = t0 + h`` [s] with the feedback ``law(t, x)`` evaluated at
    every stage (Python floats; the stage times are ``t0``, ``t0 + h/2`` twice and ``t1`` exactly)."""
    half = 0.5 * h
    u1 = float(law(t0, np.array((th, thd, q))))
    r1 = mgk_terms(c, th, thd, q, u1, G0, Gd0, math)
    a2, b2, c2 = th + half * r1.theta_rate, thd + half * u1, q + half * r1.q_rate
    u2 = float(law(t0 + half, np.array((a2, b2, c2))))
    r2 = mgk_terms(c, a2, b2, c2, u2, Gm, Gdm, math)
    a3, b3, c3 = th + half * r2.theta_rate, thd + half * u2, q + half * r2.q_rate
    u3 = float(law(t0 + half, np.array((a3, b3, c3))))
    r3 = mgk_terms(c, a3, b3, c3, u3, Gm, Gdm, math)
    a4, b4, c4 = th + h * r3.theta_rate, thd + h * u3, q + h * r3.q_rate
    u4 = float(law(t1, np.array((a4, b4, c4))))
    r4 = mgk_terms(c, a4, b4, c4, u4, G1, Gd1, math)
    e1, e2, e3, e4 = r1.cl - cl_ref, r2.cl - cl_ref, r3.cl - cl_ref, r4.cl - cl_ref
    dcost = h / 12.0 * (e1 * e1 + 2.0 * (e2 * e2 + e3 * e3) + e4 * e4)
    sixth = h / 6.0
    th_new = th + sixth * (r1.theta_rate + 2.0 * (r2.theta_rate + r3.theta_rate) + r4.theta_rate)
    thd_new = thd + sixth * (u1 + 2.0 * (u2 + u3) + u4)
    q_new = q + sixth * (r1.q_rate + 2.0 * (r2.q_rate + r3.q_rate) + r4.q_rate)
    stages = ((th, thd, q), (a2, b2, c2), (a3, b3, c3), (a4, b4, c4))
    return th_new, thd_new, q_new, dcost, r1, stages, (u1, u2, u3, u4)


def rk4_run(plant: Plant, grid: TimeGrid, x0: Sequence[float], u_steps: Sequence[float] | None = None,
            law: ControlLaw | None = None, store_stages: bool = False, *,
            u_interpolation: str = "previous") -> RK4Result:
    """Integrate the plant with classical RK4 on ``grid``.

    Parameters
    ----------
    plant : Plant
    grid : TimeGrid
    x0 : sequence of 3 floats
        Initial state ``[theta, theta_dot, q]``.
    u_steps : sequence of N floats, optional
        Held pitch acceleration per step [rad/s^2]. Default zero.
    law : callable ``law(t, x) -> u``, optional
        Continuous feedback evaluated at every stage; excludes ``u_steps``.
    store_stages : bool
        Keep the stage states (for derivative computations of the solvers).
    u_interpolation : {"previous", "linear"}
        How ``u_steps`` is played: ``"previous"``, N values held over their steps;
        ``"linear"``, N + 1 node values, linear in between (:func:`rk4_linear_step`).

    Returns
    -------
    RK4Result
    """
    c = plant.coefficients
    n = grid.n_steps
    if u_interpolation not in U_INTERPOLATIONS:
        raise ValueError(f"u_interpolation must be one of {', '.join(U_INTERPOLATIONS)}, got {u_interpolation!r}")
    linear = u_interpolation == "linear"
    if law is not None and u_steps is not None:
        raise ValueError("give either u_steps or law, not both")
    if u_steps is None:
        u_seq = [0.0] * (n + linear)
    else:
        u_arr = np.asarray(u_steps, dtype=float)
        if u_arr.shape != (n + linear,):
            raise ValueError(f"u_steps must have one value per {'node' if linear else 'step'}, "
                             f"shape ({n + linear},), got {u_arr.shape}")
        if not np.all(np.isfinite(u_arr)):
            raise ValueError("u_steps must be finite")
        u_seq = u_arr.tolist()
    Gn, Gdn = grid.G.tolist(), grid.G_dot.tolist()
    Gm, Gdm = grid.G_mid.tolist(), grid.G_dot_mid.tolist()
    tt = grid.t.tolist()
    steps = grid.dt.tolist()
    ref = plant.cl_ref
    X = np.empty((n + 1, 3))
    U = np.empty(n + 1)
    CL = np.empty(n + 1)
    AL = np.empty(n + 1)
    stages = np.empty((n, 4, 3)) if store_stages else None
    stage_u = np.empty((n, 4)) if store_stages else None
    th, thd, q = (float(v) for v in x0)
    X[0] = (th, thd, q)
    cost = 0.0
    k = 0
    try:
        for k in range(n):
            h = steps[k]
            if law is None:
                u = u_seq[k]
                u1 = u_seq[k + 1] if linear else u
                th1, thd1, q1, dcost, r1, stage = rk4_linear_step(
                    c, th, thd, q, u, u1, h, Gn[k], Gdn[k], Gm[k], Gdm[k], Gn[k + 1], Gdn[k + 1], ref, math)
                stage_cmd = (u, 0.5 * (u + u1), 0.5 * (u + u1), u1)
            else:
                th1, thd1, q1, dcost, r1, stage, stage_cmd = _rk4_law_step(
                    c, law, tt[k], tt[k + 1], th, thd, q, h, Gn[k], Gdn[k], Gm[k], Gdm[k], Gn[k + 1], Gdn[k + 1], ref)
            U[k], CL[k], AL[k] = stage_cmd[0], r1.cl, r1.alpha_eff
            cost += dcost
            if store_stages:
                stages[k] = stage
                stage_u[k] = stage_cmd
            th, thd, q = th1, thd1, q1
            if not (math.isfinite(th) and math.isfinite(thd) and math.isfinite(q)):
                raise SimulationDiverged(f"simulation diverged at t = {tt[k + 1]:.6g} s (step {k + 1} of {n})", tt[k + 1])
            X[k + 1] = (th, thd, q)
    except (OverflowError, ValueError) as exc:   # math.exp/sin of inf or nan
        raise SimulationDiverged(f"simulation diverged at t = {tt[k]:.6g} s (step {k + 1} of {n}): {exc}", tt[k]) from None
    u_last = u_seq[-1] if law is None else float(law(tt[n], X[n].copy()))
    rN = mgk_terms(c, th, thd, q, u_last, Gn[n], Gdn[n], math)
    U[n], CL[n], AL[n] = u_last, rN.cl, rN.alpha_eff
    return RK4Result(X, U, CL, AL, cost, stages, stage_u, u_interpolation if law is None else "previous")


def make_trajectory(plant: Plant, grid: TimeGrid, run: RK4Result, meta: dict[str, Any] | None = None
                    ) -> Trajectory:
    """Wrap an :class:`RK4Result` as a :class:`~gustctl.trajectory.Trajectory`."""
    x = run.x
    target = plant.terminal_target
    info = {"params": plant.params.to_dict(), "provenance": dict(plant.params.provenance),
            "gust": plant.gust.settings(), "grid": {"t0": float(grid.t[0]), "tf": float(grid.t[-1]),
                                                    "n_steps": grid.n_steps, "scheme": "rk4"},
            "t_exit": plant.t_exit, "convective_time_s": plant.params.convective_time}
    if meta:
        info.update(meta)
    return Trajectory(t=grid.t.copy(), t_star=plant.t_star(grid.t), u=run.u, theta=x[:, 0].copy(),
                      theta_dot=x[:, 1].copy(), q=x[:, 2].copy(), cl=run.cl, alpha_eff=run.alpha_eff,
                      cost=run.cost, cl_ref=plant.cl_ref,
                      terminal_error=np.array([x[-1, 0] - target[0], x[-1, 1] - target[1]]), meta=info,
                      u_interpolation=run.u_interpolation)


def simulate(plant: Plant, control: Sequence[float] | ControlLaw | None = None, *,
             n_steps: int = DEFAULT_STEPS, grid: TimeGrid | None = None,
             x0: Sequence[float] | None = None, meta: dict[str, Any] | None = None,
             u_interpolation: str = "previous") -> Trajectory:
    """Simulate a gust encounter from the reference state.

    Parameters
    ----------
    plant : Plant
    control : None, array of N floats, or callable ``law(t, x) -> u``
        ``None``: no pitching (``u = 0``). An array: held pitch acceleration per
        step [rad/s^2]. A callable: continuous state feedback, evaluated at every
        Runge-Kutta stage.
    n_steps : int
        Steps on the horizon ``[0, t_exit + 5 tau1]`` (ignored if ``grid`` given).
    grid : TimeGrid, optional
        A precomputed grid (reuse it across runs of the same case).
    x0 : sequence of 3 floats, optional
        Initial state; default the reference state.
    meta : dict, optional
        Extra entries for the trajectory's ``meta`` (e.g. the controller).
    u_interpolation : {"previous", "linear"}
        For an array ``control``: held per step (N values) or piecewise linear
        between the nodes (N + 1 values); see :func:`rk4_run`.

    Returns
    -------
    Trajectory
    """
    grid = grid if grid is not None else time_grid(plant, n_steps)
    x0 = plant.reference_state if x0 is None else np.asarray(x0, float)
    if callable(control):
        run = rk4_run(plant, grid, x0, law=control)
    else:
        run = rk4_run(plant, grid, x0, u_steps=control, u_interpolation=u_interpolation)
    return make_trajectory(plant, grid, run, meta)
