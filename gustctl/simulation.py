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

Every held-command run (an open-loop control, a sampled closed loop of one run or a batch) is
integrated by :class:`HeldRun`, ``M`` runs advanced sample by sample in one compiled kernel (numba,
on the first simulation; :func:`make_kernel`); :func:`rk4_sampled` plays a control sequence on it.
:func:`rk4_run` adds the continuous-feedback loop (Python floats: it calls the law at every stage).
Every loop runs the one RK4 step of :func:`make_step`, on the equations of
:func:`gustctl.plant.make_equations`; the compiled callees are passed to their factories, never
bound behind the code's back. Both refuse a grid step beyond RK4's stability limit
(:func:`check_stable_step`) and raise :class:`~gustctl.errors.SimulationDiverged` rather than return
a blown-up run.
"""

from __future__ import annotations

import functools
import hashlib
import marshal
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Callable, Sequence

import numpy as np

from .errors import SimulationDiverged
from .plant import MGKTerms, Plant, equations_in, make_equations, mgk_equations, mgk_terms
from .trajectory import Trajectory
from .validation import ceil_counts, check_choice, check_integer, check_range

__all__ = ["TimeGrid", "time_grid", "simulate", "rk4_run", "rk4_sampled", "rk4_held_step", "rk4_linear_step",
           "HeldRun", "make_step", "held_step", "held_input", "make_stage_accelerations", "stage_accelerations",
           "make_kernel",
           "RK4Result", "make_trajectory", "run_meta", "check_steps", "check_stable_step", "check_state",
           "DEFAULT_STEPS", "MAX_STEPS", "RK4_STABILITY", "Q_LIMITS", "U_INTERPOLATIONS"]

DEFAULT_STEPS = 1000
#: Most steps of one integration grid (caller's grid or a closed loop's refined one): beyond it a
#: run takes minutes and gigabytes, and is a mistake (a typo, or a stiff loop to be sampled).
MAX_STEPS = 10 ** 6
#: With an actuator lag, no integration step is longer than this fraction of its time constant:
#: RK4 is 4th order in ``h / actuator_tau`` for the lag's exponential (C_L within ~5e-8 of scipy's
#: DOP853 at 1/4 on the preset, 8e-7 at 1/2; ``tests/test_actuator.py``).
LAG_STEP_FRACTION = 0.25
#: Real-axis stability limit of classical RK4: ``|R(z)| <= 1`` for real ``z`` in ``[-2.785, 0]``.
RK4_STABILITY = 2.785
#: A separation variable ``q`` outside this range is a blown-up run: the model keeps ``q``
#: between its initial value and ``q0`` in ``(0, 1]``.
Q_LIMITS = (-1.0, 2.0)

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

    @classmethod
    def from_nodes(cls, plant: Plant, nodes: Any) -> "TimeGrid":
        """The grid with the given nodes [s] (strictly increasing, at least two, at most
        :data:`MAX_STEPS` steps), with ``plant``'s gust averages tabulated; arrays read-only."""
        t = np.array(nodes, dtype=float).reshape(-1)
        if t.size < 2 or t.size - 1 > MAX_STEPS:
            raise ValueError(f"a time grid needs 2 to {MAX_STEPS + 1} nodes, got {t.size}")
        if not np.all(np.isfinite(t)):
            raise ValueError("time grid nodes must be finite")
        dt = np.diff(t)
        if not np.all(dt > 0):
            raise ValueError(f"time grid nodes must increase strictly; step {int(np.argmin(dt))} is {dt.min():g} s")
        G, Gd = plant.gust_averages(t)
        Gm, Gdm = plant.gust_averages(0.5 * (t[:-1] + t[1:]))
        arrays = [np.array(a, dtype=float) for a in (t, dt, G, Gd, Gm, Gdm)]
        for a in arrays:
            a.flags.writeable = False
        return cls(*arrays)

    @property
    def n_steps(self) -> int:
        """Number of steps ``N``."""
        return self.t.size - 1

    @cached_property
    def max_step(self) -> float:
        """The longest step [s]."""
        return float(np.max(self.dt))

    def __repr__(self) -> str:
        lo, hi = float(np.min(self.dt)), self.max_step
        steps = f"dt {lo:.3g} s" if hi - lo <= 1e-12 * hi else f"dt {lo:.3g}..{hi:.3g} s"
        return f"TimeGrid({self.n_steps} steps on [{self.t[0]:g}, {self.t[-1]:g}] s, {steps})"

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


def check_steps(n_steps: Any, name: str = "n_steps") -> int:
    """Validate a step count: an integer from 2 to :data:`MAX_STEPS`."""
    return check_integer(name, n_steps, ge=2, le=MAX_STEPS)


def check_stable_step(plant: Plant, grid: TimeGrid) -> None:
    """Refuse a grid whose longest step is beyond RK4's stability limit for the plant.

    With the command given, the only state the right-hand side feeds back is ``q``:
    ``dq/dt = (q0(alpha_eff - tau2 alpha_eff_dot) - q) / tau1``, and neither ``alpha_eff`` nor
    ``alpha_eff_dot`` (the ``tau2`` term: ``theta_dot``, ``G``, ``G_dot`` and ``u``) depends on
    ``q``. The Jacobian is lower triangular with eigenvalues ``0, 0, -1/tau1``, so RK4 is stable
    for ``h <= 2.785 tau1`` (:data:`RK4_STABILITY`; 1.06 s for the preset), whatever ``tau2``.
    Beyond it ``q`` grows without bound and the cost with it.

    Raises
    ------
    ValueError
        Naming the longest step, the limit and the number of steps needed.
    """
    tau1 = plant.params.tau1
    limit = RK4_STABILITY * tau1
    h = grid.max_step
    if h > limit:
        head = (f"n_steps = {grid.n_steps} gives steps up to {h:.3g} s on this {grid.t[-1] - grid.t[0]:.4g} s "
                f"horizon, beyond RK4's stability limit 2.785 tau1 = {limit:.3g} s (tau1 = {tau1:g} s)")
        need = grid.n_steps * h / limit * 1.01
        if not need <= MAX_STEPS:          # also inf or nan (an extreme tau1)
            raise ValueError(f"{head}: no step count within the cap of {MAX_STEPS} is stable")
        raise ValueError(f"{head}: use at least {int(math.ceil(need))} steps")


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
        Number of steps ``N``, 2 to :data:`MAX_STEPS`.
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
    check_choice("spacing", spacing, GRIDS)
    n = check_steps(n_steps)
    h0, h1 = plant.horizon
    t0 = h0 if t0 is None else check_range("t0", t0)
    tf = h1 if tf is None else check_range("tf", tf, gt=t0)
    span = tf - t0
    if not math.isfinite(span):
        raise ValueError(f"the horizon [t0, tf] = [{t0:g}, {tf:g}] s is longer than a float can hold")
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
    return TimeGrid.from_nodes(plant, np.concatenate([*pieces, [tf]]))


@dataclass
class RK4Result:
    """Raw output of :func:`rk4_run` and :func:`rk4_sampled`.

    ``x`` (N+1, 3) states; ``u`` (N+1,) node commands; ``cl``, ``alpha_eff``
    (N+1,) at the nodes; ``cost`` [s]; ``stages`` (N, 4, 3) stage states and
    ``stage_u`` (N, 4) the pitch acceleration applied at the stages when requested;
    ``u_interpolation`` how ``u`` is played between the nodes (:data:`U_INTERPOLATIONS`); ``a``
    (N+1,) the acceleration the actuator applied at the nodes when it has a lag (``None``: the
    command itself). Runs on arrays (``xp=numpy``) have one more trailing axis, the run: ``x``
    (N+1, M, 3), ``u`` (N+1, M), ``cost`` (M,).
    """

    x: np.ndarray
    u: np.ndarray
    cl: np.ndarray
    alpha_eff: np.ndarray
    cost: Any
    stages: np.ndarray | None = None
    stage_u: np.ndarray | None = None
    u_interpolation: str = "previous"
    a: np.ndarray | None = None

    def __repr__(self) -> str:
        cost = f"{self.cost:.6g}" if np.ndim(self.cost) == 0 else f"array of {np.size(self.cost)}"
        return f"RK4Result(x {self.x.shape}, cost {cost} s, stages {'kept' if self.stages is not None else 'not kept'})"


# ---- the RK4 step: one formula for every loop --------------------------------------------
def make_stage_accelerations(xp):
    """``stage_accelerations(u0, u1, a, h, inv_tau)`` on the math namespace ``xp``: the pitch
    acceleration applied over one step, at its start, midpoint and end.

    The command is linear from ``u0`` to ``u1`` over the step of length ``h`` [s] (held:
    ``u0 = u1``). Without an actuator lag (``inv_tau = 0``) the wing feels the command itself:
    ``(u0, (u0 + u1) / 2, u1)``. With a first-order lag ``a' = (u - a) / tau`` (``inv_tau =
    1 / tau`` [1/s]) from ``a`` at the start, its exact solution ``a(s) = u0 + m s - tau m +
    (a - u0 + tau m) exp(-s / tau)``, ``m = (u1 - u0) / h``: the lag is integrated exactly, the
    plant by RK4 with these values at its stages.
    """
    def stage_accelerations(u0, u1, a, h, inv_tau):
        if inv_tau == 0.0:
            return u0, 0.5 * (u0 + u1), u1
        tau = 1.0 / inv_tau
        m = (u1 - u0) / h
        e1 = xp.exp(-0.5 * h * inv_tau)
        free = a - u0 + tau * m
        return a, u0 + 0.5 * h * m - tau * m + free * e1, u1 - tau * m + free * e1 * e1

    return stage_accelerations


#: :func:`make_stage_accelerations` on NumPy (floats or arrays).
stage_accelerations = make_stage_accelerations(np)


def held_input(i, t, theta, theta_dot, q, s):
    """The stage input of a held or linear command (with or without a lag): stage ``i`` of the
    step sees ``s = (s0, sm, s1)`` from :func:`stage_accelerations`, ``sm`` at both midpoint stages."""
    if i == 0:
        return s[0]
    if i == 3:
        return s[2]
    return s[1]


def make_step(equations, stage_input=held_input):
    """The classical RK4 step on the model ``equations`` (:func:`gustctl.plant.make_equations`).

    ``stage_input(i, t, theta, theta_dot, q, s) -> u`` gives the pitch acceleration at stage ``i``
    (0 to 3) from its time and state: :func:`held_input` for a held or linear command (``s`` its
    stage values), a feedback law evaluated at every stage for continuous feedback
    (:func:`rk4_run`). The one RK4 formula of gustctl: the compiled kernel (:func:`make_kernel`),
    the continuous loop, NumPy arrays of runs and the optimum's derivatives all run it.

    Returns
    -------
    step : callable
        ``step(c, t0, t1, theta, theta_dot, q, s, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref)`` over
        ``[t0, t1 = t0 + h]`` with the gust averages at the start, midpoint and end; returns
        ``(theta, theta_dot, q)`` after the step, the cost increment ``h/12 (e1^2 + 2 e2^2 + 2 e3^2
        + e4^2)`` (``e_i = C_L - C_L,ref`` at the stages), the model terms at the start (a tuple,
        :class:`~gustctl.plant.MGKTerms` order), the four stage states and the four stage inputs.
    """
    def rk4_step(c, t0, t1, th, thd, q, s, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref):
        half = 0.5 * h
        u1 = stage_input(0, t0, th, thd, q, s)
        r1 = equations(c, th, thd, q, u1, G0, Gd0)
        a2, b2, c2 = th + half * r1[0], thd + half * u1, q + half * r1[2]
        u2 = stage_input(1, t0 + half, a2, b2, c2, s)
        r2 = equations(c, a2, b2, c2, u2, Gm, Gdm)
        a3, b3, c3 = th + half * r2[0], thd + half * u2, q + half * r2[2]
        u3 = stage_input(2, t0 + half, a3, b3, c3, s)
        r3 = equations(c, a3, b3, c3, u3, Gm, Gdm)
        a4, b4, c4 = th + h * r3[0], thd + h * u3, q + h * r3[2]
        u4 = stage_input(3, t1, a4, b4, c4, s)
        r4 = equations(c, a4, b4, c4, u4, G1, Gd1)
        e1, e2, e3, e4 = r1[3] - cl_ref, r2[3] - cl_ref, r3[3] - cl_ref, r4[3] - cl_ref
        dcost = h / 12.0 * (e1 * e1 + 2.0 * (e2 * e2 + e3 * e3) + e4 * e4)
        sixth = h / 6.0
        th_new = th + sixth * (r1[0] + 2.0 * (r2[0] + r3[0]) + r4[0])
        # RK4 on theta_dot' = u: h/6 (u1 + 2 u2 + 2 u3 + u4), written so that it is h u2 to the bit
        # for a linear command (u2 = u3 and u1 + u4 - 2 u2 is then exactly 0).
        thd_new = thd + h * u2 + sixth * (u1 + u4 - 2.0 * u2) + (h / 3.0) * (u3 - u2)
        q_new = q + sixth * (r1[2] + 2.0 * (r2[2] + r3[2]) + r4[2])
        return (th_new, thd_new, q_new, dcost, r1, ((th, thd, q), (a2, b2, c2), (a3, b3, c3), (a4, b4, c4)),
                (u1, u2, u3, u4))

    return rk4_step


_HELD_STEPS: dict[int, Callable] = {}


def held_step(xp) -> Callable:
    """:func:`make_step` with :func:`held_input` on the math namespace ``xp``, made once per namespace."""
    step = _HELD_STEPS.get(id(xp))
    if step is None:
        step = _HELD_STEPS[id(xp)] = make_step(equations_in(xp), held_input)
    return step


def rk4_held_step(c, th, thd, q, u, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref, xp=math):
    """One classical RK4 step of length ``h`` [s] with the command ``u`` held.

    Works on Python floats (``xp=math``) and on NumPy arrays (``xp=numpy``: many runs at once).
    ``G0``, ``Gm``, ``G1`` (and the ``Gd``) are the gust averages at the start, midpoint and end
    of the step. Returns what :func:`rk4_linear_step` returns.
    """
    return rk4_linear_step(c, th, thd, q, u, u, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref, xp)


def rk4_linear_step(c, th, thd, q, u0, u1, h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref, xp=math):
    """One classical RK4 step of length ``h`` [s] with ``u`` linear from ``u0`` to ``u1``.

    The stages see ``u0``, the mean ``(u0 + u1)/2`` twice, and ``u1``, so the pitch kinematics
    (``theta_dot' = u``) are integrated exactly; ``u0 = u1`` is the held step (:func:`make_step`).

    Returns
    -------
    theta, theta_dot, q : the state after the step
    cost_increment : ``h/12 (e1^2 + 2 e2^2 + 2 e3^2 + e4^2)``, ``e_i = C_L - C_L,ref`` at the stages
    first : :class:`~gustctl.plant.MGKTerms` at the start of the step
    stages : the four stage states ``((theta, theta_dot, q), ...)``
    """
    th_new, thd_new, q_new, dcost, r1, stages, _ = held_step(xp)(
        c, 0.0, h, th, thd, q, (u0, 0.5 * (u0 + u1), u1), h, G0, Gd0, Gm, Gdm, G1, Gd1, cl_ref)
    return th_new, thd_new, q_new, dcost, MGKTerms(*r1), stages


def lag_substeps(dt: np.ndarray, actuator_tau: float | None) -> np.ndarray:
    """Equal sub-steps per step of length ``dt`` [s] so that none is longer than
    :data:`LAG_STEP_FRACTION` of the lag ``actuator_tau`` [s] (ones without a lag).

    Raises
    ------
    ValueError
        When the sub-steps together exceed :data:`MAX_STEPS` (:func:`check_lag_steps`' message, with
        the shortest lag the grid can take): the counts are compared as floats before they are cast,
        so a lag of any length is refused by its count, never wrapped into a small one.
    """
    dt = np.asarray(dt, dtype=float)
    if actuator_tau is None:
        return np.ones(dt.size, dtype=int)
    tau = check_range("actuator_tau", actuator_tau, gt=0, unit="s")
    with np.errstate(over="ignore"):            # a quotient beyond the float range is a count beyond the cap
        need = dt / (LAG_STEP_FRACTION * tau) - 1e-9
    return ceil_counts(need, MAX_STEPS, lambda total: _lag_refusal(tau, dt, total))


def _lag_refusal(actuator_tau: float, dt: np.ndarray, total: float) -> str:
    """Why a lag needs too many integration steps on steps ``dt`` [s], and the shortest it may be:
    ``sum ceil(dt / (f tau)) <= span / (f tau) + N``, so ``tau >= span / (f (MAX_STEPS - N))`` fits."""
    span, n = float(np.sum(dt)), dt.size
    least = span / (LAG_STEP_FRACTION * (MAX_STEPS - n)) if n < MAX_STEPS else math.inf
    return (f"actuator_tau = {actuator_tau:g} s needs integration steps of at most {LAG_STEP_FRACTION:g} tau: "
            f"{total:.6g} on this {span:.4g} s horizon, more than the cap of {MAX_STEPS}; use actuator_tau >= "
            f"{least:.3g} s on these {n} steps, or leave the lag out (one this short against the grid step "
            "is no lag)")


def check_lag_steps(actuator_tau: float, dt: np.ndarray) -> int:
    """The integration steps a lag ``actuator_tau`` [s] needs on steps ``dt`` [s] (:func:`lag_substeps`);
    ``ValueError`` naming it, the cap :data:`MAX_STEPS` and the shortest usable lag when they exceed the
    cap (the closed loop and the optimum refuse such a lag; a study refuses it on load)."""
    return int(lag_substeps(dt, actuator_tau).sum())


def subdivided_nodes(t: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nodes ``t`` with step ``k`` split into ``counts[k]`` equal steps, and the index of each
    old node among them (old nodes bitwise unchanged). The one refinement of the closed loop and
    of the optimum with a lag, so that both integrate on the same nodes."""
    t = np.asarray(t, dtype=float)
    counts = np.asarray(counts, dtype=int)
    n = t.size - 1
    start = np.concatenate([[0], np.cumsum(counts)])
    step = np.repeat(np.arange(n), counts)
    frac = (np.arange(start[-1]) - start[step]) / counts[step]
    dt = np.diff(t)
    nodes = np.concatenate([t[step] + dt[step] * frac, t[-1:]])
    nodes[start] = t
    return nodes, start



# ---- compiled kernel ----------------------------------------------------------------------
def code_hash(*functions: Callable) -> str:
    """A hash of the functions' code (the cache key of a compiled kernel that calls them)."""
    return hashlib.sha256(b"".join(marshal.dumps(f.__code__) for f in functions)).hexdigest()


def compile_on_first_call(fn: Callable) -> Callable:
    """``fn`` (a loop on floats and arrays, calling no other Python function) compiled by numba with
    ``cache=True`` when first called, so that importing gustctl does not import numba."""
    jitted: list = []

    @functools.wraps(fn)
    def call(*args):
        if not jitted:
            from numba import njit

            jitted.append(njit(cache=True)(fn))
        return jitted[0](*args)

    call.py_func = fn
    return call


_JITABLE: set[int] = set()


def jitable(fn: Callable) -> Callable:
    """``fn`` itself, made callable from numba-compiled code (``numba.extending.register_jitable``,
    once per function): a compiled kernel calls the same Python functions the float and array
    loops call, passed to its factory."""
    if id(fn) not in _JITABLE:
        from numba.extending import register_jitable

        register_jitable(fn)
        _JITABLE.add(id(fn))
    return fn


def make_kernel(equations, step, stage, stamp: str) -> Callable:
    """The loop of :class:`HeldRun`, to be compiled: ``M`` runs over steps ``k0 .. k1 - 1``.

    ``equations``, ``step`` and ``stage`` are :func:`~gustctl.plant.make_equations`,
    :func:`make_step` and :func:`make_stage_accelerations` on NumPy, made callable from compiled
    code (:func:`jitable`); ``stamp`` is a hash of their code (:func:`code_hash`). Numba keys its
    on-disk cache on the kernel's own code and closure, so the stamp, a closure cell, makes an
    edit of the callees compile afresh instead of loading stale code.

    The kernel ``kernel(c, state, ua, ub, k0, k1, steps, G, Gd, Gm, Gdm, cl_ref, inv_tau, X, CL,
    AL, AA, S, SU, end)``: run ``m`` starts from ``state[m] = (theta, theta_dot, q, a, cost)``
    (``a`` the applied acceleration, the lag's output) and takes the command from ``ua[k, m]`` to
    ``ub[k, m]`` over step ``k``; it records the start node of each step in ``X`` (N+1, M, 3),
    ``CL``, ``AL``, the applied acceleration in ``AA`` (N+1, M) and the stages in ``S`` (N, 4, 3),
    ``SU`` (N, 4) (one run's), leaves the state after step ``k1 - 1`` in ``state[m]`` and ``C_L``,
    ``alpha_eff`` at node ``k1`` with the acceleration applied there in ``end[m]``: the lift the
    balance measures at that instant, the command still held.
    """
    def held_steps(c, state, ua, ub, k0, k1, steps, G, Gd, Gm, Gdm, cl_ref, inv_tau, X, CL, AL, AA, S, SU, end):
        stamp  # noqa: B018  (a closure cell: numba's cache key)
        for m in range(state.shape[0]):
            th, thd, q, a, cost = state[m, 0], state[m, 1], state[m, 2], state[m, 3], state[m, 4]
            for k in range(k0, k1):
                h = steps[k]
                s = stage(ua[k, m], ub[k, m], a, h, inv_tau)
                th1, thd1, q1, dcost, r1, st, su = step(c, 0.0, h, th, thd, q, s, h, G[k], Gd[k], Gm[k], Gdm[k],
                                                        G[k + 1], Gd[k + 1], cl_ref)
                X[k, m, 0] = th
                X[k, m, 1] = thd
                X[k, m, 2] = q
                CL[k, m] = r1[3]
                AL[k, m] = r1[4]
                AA[k, m] = su[0]
                for i in range(4):
                    S[k, i, 0] = st[i][0]
                    S[k, i, 1] = st[i][1]
                    S[k, i, 2] = st[i][2]
                    SU[k, i] = su[i]
                cost += dcost
                th, thd, q, a = th1, thd1, q1, s[2]
            state[m, 0], state[m, 1], state[m, 2], state[m, 3], state[m, 4] = th, thd, q, a, cost
            r = equations(c, th, thd, q, a, G[k1], Gd[k1])
            end[m, 0] = r[3]
            end[m, 1] = r[4]

    return held_steps


_KERNEL: list = []


def _kernel() -> Callable:
    """:func:`make_kernel` compiled by numba (``cache=True``) on first use: not at import, so
    ``import numba`` and the compile, or the load from numba's on-disk cache (its user cache
    directory when the package's is read-only), are paid by the first simulation."""
    if not _KERNEL:
        from numba import njit

        equations = jitable(mgk_equations)
        stage = jitable(stage_accelerations)
        step = jitable(make_step(equations, jitable(held_input)))
        stamp = code_hash(make_equations, make_stage_accelerations, held_input, make_step, make_kernel)
        _KERNEL.append(njit(cache=True)(make_kernel(equations, step, stage, stamp)))
    return _KERNEL[0]


class HeldRun:
    """``M`` runs of the plant under held (or linear) commands, integrated by RK4 sample by sample.

    The one integration of every held-command run: an open-loop control (:func:`rk4_sampled`), a
    sampled closed loop of one run or of a batch (:mod:`gustctl.closedloop`). The steps run in
    the compiled kernel (:func:`make_kernel`), one call per :meth:`advance`.

    Parameters
    ----------
    plant : Plant
    grid : TimeGrid
        Integration grid, ``N`` steps (refused beyond RK4's stability limit,
        :func:`check_stable_step`).
    x0 : array_like, shape (3,) or (M, 3)
        Initial ``[theta, theta_dot, q]``: one run (the result has no run axis) or ``M``.
    actuator_tau : float, optional
        Time constant [s] of a first-order actuator lag ``a' = (u - a) / tau`` between the command
        and the pitch acceleration the wing feels (``theta'' = a``; the added mass feels ``a``),
        integrated exactly (:func:`stage_accelerations`); ``None``: no lag.
    a0 : float
        The applied acceleration at ``t0`` with a lag [rad/s^2] (the wing at rest: 0).
    store_stages : bool
        Keep the stage states and accelerations (one run only; the optimum's derivatives).

    Attributes
    ----------
    k : int
        The node the runs have reached.
    state : ndarray, shape (M, 5)
        Per run ``theta``, ``theta_dot``, ``q``, the applied acceleration ``a`` and the cost so far
        at node ``k`` (writable: a batch restarts a diverged run there).
    lift : ndarray, shape (M,)
        ``C_L`` at node ``k`` with ``a`` applied: what the balance measures there.
    """

    def __init__(self, plant: Plant, grid: TimeGrid, x0: Any, *, actuator_tau: float | None = None,
                 a0: float = 0.0, store_stages: bool = False) -> None:
        check_stable_step(plant, grid)
        x = np.array(x0, dtype=float)
        self.single = x.ndim == 1
        x = np.atleast_2d(x)
        m, n = x.shape[0], grid.n_steps
        if store_stages and m != 1:
            raise ValueError("store_stages keeps the stages of one run")
        self.plant, self.grid, self.n = plant, grid, n
        self.inv_tau = 0.0 if actuator_tau is None else 1.0 / check_range("actuator_tau", actuator_tau, gt=0,
                                                                           unit="s")
        self.state = np.zeros((m, 5))
        self.state[:, :3] = x
        if self.inv_tau:
            self.state[:, 3] = float(a0)
        self.ua = np.zeros((n, m))
        self.ub = self.ua
        self.X, self.CL, self.AL, self.AA = (np.empty((n + 1, m, 3)), np.empty((n + 1, m)), np.empty((n + 1, m)),
                                             np.empty((n + 1, m)))
        if store_stages:
            self.S, self.SU = np.empty((n, 4, 3)), np.empty((n, 4))
        else:       # nobody asks for the stages: every step writes them into one scratch row (stride 0)
            self.S = np.lib.stride_tricks.as_strided(np.empty((4, 3)), shape=(n, 4, 3), strides=(0, 24, 8))
            self.SU = np.lib.stride_tricks.as_strided(np.empty(4), shape=(n, 4), strides=(0, 8))
        self.store_stages = store_stages
        self._end = np.empty((m, 2))
        self._args = (grid.dt, grid.G, grid.G_dot, grid.G_mid, grid.G_dot_mid, plant.cl_ref, self.inv_tau)
        self.k = 0
        self._steps(0, 0)                 # the lift at t0

    @property
    def lift(self) -> np.ndarray:
        return self._end[:, 0]

    def _steps(self, k0: int, k1: int) -> None:
        _kernel()(self.plant.coefficients, self.state, self.ua, self.ub, k0, k1, *self._args,
                  self.X, self.CL, self.AL, self.AA, self.S, self.SU, self._end)

    def advance(self, k1: int, u: Any) -> None:
        """Hold the command ``u`` [rad/s^2] (one per run) from node :attr:`k` to node ``k1``."""
        self.ua[self.k:k1] = u
        self._steps(self.k, k1)
        self.k = k1

    def play(self, ua: np.ndarray, ub: np.ndarray | None = None) -> None:
        """Every step at once: the command from ``ua[k]`` to ``ub[k]`` over step ``k`` (held: ``ub``
        omitted), shape (N,) or (N, M)."""
        shape = self.ua.shape          # writable copies: one compiled signature for every run
        self.ua = np.array(np.broadcast_to(np.reshape(ua, (self.n, -1)), shape), dtype=float, order="C")
        self.ub = self.ua if ub is None else np.array(np.broadcast_to(np.reshape(ub, (self.n, -1)), shape),
                                                      dtype=float, order="C")
        self._steps(0, self.n)
        self.k = self.n

    def result(self, keep: Sequence[bool] | None = None, u_interpolation: str = "previous") -> RK4Result:
        """The runs recorded at the nodes ``keep`` (default all; the last always is), as an
        :class:`RK4Result`: ``u[k]`` the command held (or played) from node ``k``, the last node
        repeating the last; with a lag ``a`` the applied acceleration."""
        if self.k != self.n:
            raise ValueError(f"the runs reached node {self.k} of {self.n}")
        n = self.n
        X, CL, AL, AA = self.X, self.CL, self.AL, self.AA
        X[n] = self.state[:, :3]
        CL[n], AL[n] = self._end[:, 0], self._end[:, 1]
        AA[n] = self.state[:, 3]
        U = np.concatenate([self.ua, self.ub[-1:]])
        if keep is not None:
            nodes = np.flatnonzero(np.append(np.asarray(keep, dtype=bool)[:n], True))
            X, U, CL, AL, AA = X[nodes], U[nodes], CL[nodes], AL[nodes], AA[nodes]
        cost = self.state[:, 4].copy()
        if self.single:
            X, U, CL, AL, AA, cost = X[:, 0], U[:, 0], CL[:, 0], AL[:, 0], AA[:, 0], float(cost[0])
        run = RK4Result(X, U, CL, AL, cost, u_interpolation=u_interpolation, a=AA if self.inv_tau else None)
        if self.store_stages:
            run.stages, run.stage_u = self.S, self.SU
        return run


def check_state(x0: Any, name: str = "x0") -> np.ndarray:
    """Validate an initial state: three finite numbers ``[theta, theta_dot, q]``."""
    try:
        x = np.asarray(x0, dtype=float) if not isinstance(x0, (str, bytes)) else np.array([])
    except (TypeError, ValueError):
        x = np.array([])
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be 3 finite numbers [theta, theta_dot, q], got {x0!r}")
    return x



def _diverged(t: float, why: str) -> SimulationDiverged:
    return SimulationDiverged(f"simulation diverged at t = {t:.6g} s: {why}", t)


def _check_finite_run(t: np.ndarray, run: RK4Result) -> None:
    """Raise :class:`SimulationDiverged` at the first node whose state or lift is non-finite or whose
    ``q`` is outside :data:`Q_LIMITS`, or if the cost is not finite (one vectorised pass)."""
    x = run.x
    q = x[:, 2]
    bad = ~(np.isfinite(x).all(axis=1) & np.isfinite(run.cl) & (q >= Q_LIMITS[0]) & (q <= Q_LIMITS[1]))
    if bad.any():
        k = int(np.argmax(bad))
        raise _diverged(float(t[k]), f"state [theta, theta_dot, q] = {np.array2string(x[k], precision=4)} "
                        f"at node {k} of {x.shape[0] - 1} (q must stay within {Q_LIMITS})")
    if not math.isfinite(float(run.cost)):
        raise _diverged(float(t[-1]), f"the cost J = {run.cost} is not finite")


def rk4_sampled(plant: Plant, grid: TimeGrid, x0: Sequence[float], starts: Sequence[int] | None,
                commands: Sequence[float], *, keep: Sequence[bool] | None = None, store_stages: bool = False,
                u_interpolation: str = "previous", actuator_tau: float | None = None, a0: float = 0.0
                ) -> RK4Result:
    """Integrate one run with classical RK4 on ``grid``, the command held from each sample to the
    next (or, with ``u_interpolation="linear"``, linear between node values).

    The playback of a control sequence (an open-loop control, a plan), on :class:`HeldRun`, the
    integration every held-command run shares.

    Parameters
    ----------
    plant : Plant
    grid : TimeGrid
        Integration grid, ``N`` steps.
    x0 : sequence of 3 floats
        Initial ``[theta, theta_dot, q]``.
    starts : sequence of int or None
        Node index where each held command starts, increasing, ``starts[0] == 0``; the last is
        held to ``t_N``. ``None``: a command per step (``range(N)``, without building it).
    commands : sequence of float
        The commands [rad/s^2], one per sample (``"linear"``: one per node).
    keep : sequence of N+1 bool, optional
        The nodes to record (default all; the last node always is): a run integrated on a
        refined grid records only the caller's nodes.
    store_stages : bool
        Keep the stage states and the applied accelerations at the stages (for the
        optimal-control derivatives).
    u_interpolation : {"previous", "linear"}
        ``"linear"``: ``commands`` holds N + 1 node values, ``starts`` one per step, and ``u`` is
        linear over each step (:func:`rk4_linear_step`).
    actuator_tau : float, optional
        First-order actuator lag [s] (:class:`HeldRun`); ``None``: no lag.
    a0 : float
        The applied acceleration at ``t0`` with a lag [rad/s^2] (the wing at rest: 0).

    Returns
    -------
    RK4Result
        At the recorded nodes; ``u[k]`` is the command held from node ``k`` (the last repeats
        the last held value); with a lag ``a[k]`` the acceleration applied at node ``k``.

    Raises
    ------
    SimulationDiverged
        If a state, the lift or the cost becomes non-finite, or ``q`` leaves :data:`Q_LIMITS`.
    """
    n = grid.n_steps
    if starts is None:
        n_samples = n
    else:
        s_arr = np.asarray(starts, dtype=int).reshape(-1)
        if not s_arr.size or s_arr[0] != 0 or np.any(np.diff(s_arr) <= 0) or s_arr[-1] >= n:
            raise ValueError(f"starts must increase from 0 and stay below the {n} steps of the grid")
        n_samples = s_arr.size
    linear = check_choice("u_interpolation", u_interpolation, U_INTERPOLATIONS) == "linear"
    seq = np.asarray(commands, dtype=float).reshape(-1)
    if linear and n_samples != n:
        raise ValueError("a linear control is a sequence of node values with one sample per step")
    if seq.size != n_samples + linear:
        raise ValueError(f"command must have one value per {'node' if linear else 'sample'} "
                         f"({n_samples + linear}), got {seq.size}")
    run = HeldRun(plant, grid, check_state(x0), actuator_tau=actuator_tau, a0=a0, store_stages=store_stages)
    if linear:
        run.play(seq[:-1], seq[1:])
    else:
        run.play(seq if starts is None else np.repeat(seq, np.diff(np.append(s_arr, n))))
    result = run.result(keep, u_interpolation)
    t_rec = grid.t if keep is None else grid.t[np.append(np.asarray(keep, dtype=bool)[:n], True)]
    _check_finite_run(t_rec, result)
    return result


def rk4_run(plant: Plant, grid: TimeGrid, x0: Sequence[float], u_steps: Sequence[float] | None = None,
            law: ControlLaw | None = None, store_stages: bool = False, *,
            u_interpolation: str = "previous", actuator_tau: float | None = None, a0: float = 0.0) -> RK4Result:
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
        Continuous feedback evaluated at every stage; excludes ``u_steps``. The one continuous
        loop of gustctl (Python floats; the RK4 step is :func:`make_step`'s, the law its stage input).
    store_stages : bool
        Keep the stage states (for derivative computations of the solvers).
    u_interpolation : {"previous", "linear"}
        How ``u_steps`` is played: ``"previous"``, N values held over their steps;
        ``"linear"``, N + 1 node values, linear in between (:func:`rk4_linear_step`).
    actuator_tau : float, optional
        First-order actuator lag [s] between ``u_steps`` and the acceleration the wing feels
        (:class:`HeldRun`); not with a continuous ``law``.
    a0 : float
        The applied acceleration at ``t0`` with a lag [rad/s^2].

    Returns
    -------
    RK4Result

    Raises
    ------
    ValueError
        If a step is beyond RK4's stability limit (:func:`check_stable_step`), or ``u_steps``
        has the wrong shape or non-finite values.
    SimulationDiverged
        If a state, the lift or the cost becomes non-finite, or ``q`` leaves :data:`Q_LIMITS`.
    """
    n = grid.n_steps
    if u_interpolation not in U_INTERPOLATIONS:
        raise ValueError(f"u_interpolation must be one of {', '.join(U_INTERPOLATIONS)}, got {u_interpolation!r}")
    linear = u_interpolation == "linear"
    if law is not None and u_steps is not None:
        raise ValueError("give either u_steps or law, not both")
    x0 = tuple(check_state(x0).tolist())
    if law is None:
        if u_steps is None:
            u_arr = np.zeros(n + linear)
        else:
            u_arr = np.asarray(u_steps, dtype=float)
            if u_arr.shape != (n + linear,):
                raise ValueError(f"u_steps must have one value per {'node' if linear else 'step'}, "
                                 f"shape ({n + linear},), got {u_arr.shape}")
            if not np.all(np.isfinite(u_arr)):
                raise ValueError("u_steps must be finite")
        return rk4_sampled(plant, grid, x0, None, u_arr, store_stages=store_stages,
                           u_interpolation=u_interpolation, actuator_tau=actuator_tau, a0=a0)
    if actuator_tau is not None:
        raise ValueError("an actuator lag needs held or linear commands: a continuous law evaluated at every "
                         "stage has no command to lag (give the sensors a sample rate)")
    check_stable_step(plant, grid)
    c = plant.coefficients

    def law_input(i, t, th, thd, q, s):
        return float(law(t, np.array((th, thd, q))))

    step = make_step(equations_in(math), law_input)
    Gn, Gdn = grid.G.tolist(), grid.G_dot.tolist()
    Gm, Gdm = grid.G_mid.tolist(), grid.G_dot_mid.tolist()
    tt = grid.t.tolist()
    steps = grid.dt.tolist()
    ref = plant.cl_ref
    TH, THD, Q, U, CL, AL = [], [], [], [], [], []
    stages: list | None = [] if store_stages else None
    stage_u: list | None = [] if store_stages else None
    th, thd, q = x0
    cost = 0.0
    k = 0
    try:
        for k in range(n):
            th1, thd1, q1, dcost, r1, stage, stage_cmd = step(c, tt[k], tt[k + 1], th, thd, q, None, steps[k],
                                                              Gn[k], Gdn[k], Gm[k], Gdm[k], Gn[k + 1], Gdn[k + 1], ref)
            TH.append(th)
            THD.append(thd)
            Q.append(q)
            U.append(stage_cmd[0])
            CL.append(r1[3])
            AL.append(r1[4])
            if stages is not None:
                stages.append(stage)
                stage_u.append(stage_cmd)
            cost += dcost
            th, thd, q = th1, thd1, q1
        u_last = float(law(tt[n], np.array((th, thd, q))))
        rN = mgk_terms(c, th, thd, q, u_last, Gn[n], Gdn[n], math)
    except (OverflowError, ValueError) as exc:   # math.exp/sin of inf or nan
        raise _diverged(tt[k], f"step {k + 1} of {n}: {exc}") from None
    TH.append(th)
    THD.append(thd)
    Q.append(q)
    U.append(u_last)
    CL.append(rN.cl)
    AL.append(rN.alpha_eff)
    run = RK4Result(np.column_stack([TH, THD, Q]), np.array(U), np.array(CL), np.array(AL), cost)
    if store_stages:
        run.stages = np.array(stages, dtype=float)
        run.stage_u = np.array(stage_u, dtype=float)
    _check_finite_run(grid.t, run)
    return run


def run_meta(plant: Plant, grid: TimeGrid) -> dict[str, Any]:
    """The ``meta`` every trajectory (and batch) records: model, provenance, gust, grid, key times."""
    return {"params": plant.params.to_dict(), "provenance": dict(plant.params.provenance),
            "gust": plant.gust.settings(), "grid": {"t0": float(grid.t[0]), "tf": float(grid.t[-1]),
                                                    "n_steps": grid.n_steps, "scheme": "rk4"},
            "t_exit": plant.t_exit, "convective_time_s": plant.params.convective_time}


def make_trajectory(plant: Plant, grid: TimeGrid, run: RK4Result, meta: dict[str, Any] | None = None,
                    *, t_samples: np.ndarray | None = None, u_samples: np.ndarray | None = None,
                    x_samples: np.ndarray | None = None, timing: dict[str, Any] | None = None) -> Trajectory:
    """Wrap an :class:`RK4Result` on ``grid`` as a :class:`~gustctl.trajectory.Trajectory`.

    ``t_samples`` [s] and ``u_samples`` [rad/s^2] record a sampled run's applied commands
    (held from each instant to the next), ``x_samples`` (S, 2) its ``[theta, theta_dot]`` at the
    instants, ``timing`` the controller's command times; see :class:`~gustctl.trajectory.Trajectory`.
    """
    x = run.x
    if x.shape != (grid.n_steps + 1, 3):
        raise ValueError(f"run has states of shape {x.shape}, the grid needs ({grid.n_steps + 1}, 3)")
    target = plant.terminal_target
    info = run_meta(plant, grid)
    if meta:
        info.update(meta)
    return Trajectory(t=grid.t.copy(), t_star=plant.t_star(grid.t), u=run.u, theta=x[:, 0].copy(),
                      theta_dot=x[:, 1].copy(), q=x[:, 2].copy(), cl=run.cl, alpha_eff=run.alpha_eff,
                      cost=run.cost, cl_ref=plant.cl_ref,
                      terminal_error=np.array([x[-1, 0] - target[0], x[-1, 1] - target[1]]), meta=info,
                      u_interpolation=run.u_interpolation,
                      t_samples=None if t_samples is None else np.asarray(t_samples, float),
                      u_samples=None if u_samples is None else np.asarray(u_samples, float), timing=timing,
                      theta_samples=None if x_samples is None else np.asarray(x_samples, float)[:, 0].copy(),
                      theta_dot_samples=None if x_samples is None else np.asarray(x_samples, float)[:, 1].copy(),
                      a=None if run.a is None else np.asarray(run.a, float).copy())


def simulate(plant: Plant, control: Sequence[float] | ControlLaw | None = None, *,
             n_steps: int = DEFAULT_STEPS, grid: TimeGrid | None = None,
             x0: Sequence[float] | None = None, meta: dict[str, Any] | None = None,
             u_interpolation: str = "previous", actuator_tau: float | None = None) -> Trajectory:
    """Simulate a gust encounter from the reference state.

    Parameters
    ----------
    plant : Plant
    control : None, array of N floats, or callable ``law(t, x) -> u``
        ``None``: no pitching (``u = 0``). An array: held pitch acceleration per
        step [rad/s^2]. A callable: continuous state feedback, evaluated at every
        Runge-Kutta stage. A :class:`TimeGrid` here is taken as ``grid`` (no pitching).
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
    actuator_tau : float, optional
        First-order actuator lag [s] between an array ``control`` (the command) and the pitch
        acceleration the wing feels (recorded as the trajectory's ``a``). The steps of ``grid``
        are split so that none is longer than :data:`LAG_STEP_FRACTION` of it (the run is
        recorded on ``grid``'s nodes).

    Returns
    -------
    Trajectory

    Raises
    ------
    ValueError
        For a bad input, or a grid step beyond RK4's stability limit (:func:`check_stable_step`).
    SimulationDiverged
        If the state, the lift or the cost becomes non-finite or runs away (``q`` outside
        :data:`Q_LIMITS`): a diverged run is never returned.
    """
    if isinstance(control, TimeGrid):      # simulate(plant, grid): the grid given in the control's place
        if grid is not None:
            raise ValueError("simulate: two grids given (the second argument is the control); pass grid= once")
        grid, control = control, None
    grid = grid if grid is not None else time_grid(plant, n_steps)
    x0 = plant.reference_state if x0 is None else check_state(x0)
    if callable(control):
        run = rk4_run(plant, grid, x0, law=control)
    elif actuator_tau is not None and lag_substeps(grid.dt, actuator_tau).max() > 1:
        run = _run_resolving_lag(plant, grid, x0, control, u_interpolation, actuator_tau)
    else:
        run = rk4_run(plant, grid, x0, u_steps=control, u_interpolation=u_interpolation,
                      actuator_tau=actuator_tau)
    return make_trajectory(plant, grid, run, meta)


def _run_resolving_lag(plant: Plant, grid: TimeGrid, x0, control, u_interpolation: str, actuator_tau: float
                       ) -> RK4Result:
    """:func:`rk4_run` of ``control`` on ``grid`` with its steps split for the lag
    (:func:`lag_substeps`), recorded on ``grid``'s nodes."""
    check_range("actuator_tau", actuator_tau, gt=0, unit="s")
    check_choice("u_interpolation", u_interpolation, U_INTERPOLATIONS)
    linear = u_interpolation == "linear"
    n = grid.n_steps
    u = np.zeros(n + linear) if control is None else np.asarray(control, dtype=float)
    if u.shape != (n + linear,) or not np.all(np.isfinite(u)):
        raise ValueError(f"control must be {n + linear} finite values (one per {'node' if linear else 'step'}), "
                         f"got shape {u.shape}")
    check_lag_steps(actuator_tau, grid.dt)
    counts = lag_substeps(grid.dt, actuator_tau)
    nodes, start = subdivided_nodes(grid.t, counts)
    fine = TimeGrid.from_nodes(plant, nodes)
    keep = np.zeros(fine.n_steps + 1, dtype=bool)
    keep[start] = True
    x0 = tuple(check_state(x0).tolist())
    if linear:           # the same piecewise-linear command, at the finer nodes
        return rk4_sampled(plant, fine, x0, None, np.interp(nodes, grid.t, u).tolist(),
                           keep=keep, u_interpolation="linear", actuator_tau=actuator_tau)
    return rk4_sampled(plant, fine, x0, start[:-1].tolist(), u.tolist(), keep=keep, actuator_tau=actuator_tau)
