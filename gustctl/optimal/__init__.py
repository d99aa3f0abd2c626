"""Optimal open-loop pitching: the discretised optimal-control problem and its solvers.

The entry point is :func:`solve_optimal`; it returns an :class:`OptimalResult`.
:data:`METHODS` maps solver names to solver functions:

``"newton"`` (:func:`~gustctl.optimal.newton.newton`, default)
    Gauss-Newton SQP (Newton where the residual is large); each step solves the
    linear-quadratic subproblem with every constraint row (:mod:`~gustctl.optimal.qp`).
``"bryson-ho"`` (:func:`~gustctl.optimal.bryson_ho.bryson_ho`)
    The paper's Alg. I (Bryson & Ho's gradient method), with the correction of
    its Eq. (23) listed in ``docs/problem.md`` (the paper's problem only: fixed end,
    no other constraint).

Constraints (:mod:`gustctl.optimal.constraints`) are linear rows on the decision variables:
the terminal set (:class:`Terminal`), the actuator bound (:class:`ControlBound`), a rate limit
(:class:`RateLimit`) and the pitch envelope (:class:`Envelope`), all met exactly.

A solver of one's own is any callable with the signature of the built-in ones::

    solver(problem: DiscreteProblem, u0: ndarray, *, tol: float, max_iter: int) -> OptimalResult

returning at least ``OptimalResult(u=..., converged=...)``; pass it as ``method``.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from ..plant import Plant
from ..simulation import (DEFAULT_STEPS, TimeGrid, check_lag_steps, lag_substeps, make_trajectory, subdivided_nodes,
                          time_grid)
from .bryson_ho import bryson_ho
from .constraints import ControlBound, Envelope, RateLimit, Terminal
from .newton import newton
from .problem import DEFAULT_TOL, DiscreteProblem, sampled_grid
from .result import OptimalResult
from .robust import Infeasible, solve_robustly

__all__ = ["solve_optimal", "OptimalResult", "DiscreteProblem", "Terminal", "Envelope", "RateLimit", "ControlBound",
           "METHODS", "DEFAULT_TOL", "Solver", "make_terminal", "make_envelope", "Infeasible"]

#: A solver: ``(problem, u0, *, tol, max_iter) -> OptimalResult``.
Solver = Callable[..., OptimalResult]

#: Solver registry: name -> solver function.
METHODS: dict[str, Solver] = {"newton": newton, "bryson-ho": bryson_ho}

_DEFAULT_MAX_ITER = {"newton": 50, "bryson-ho": 2000}


def _resolve_method(method: Any) -> tuple[str, Solver]:
    if callable(method):
        return getattr(method, "__name__", type(method).__name__), method
    key = str(method).strip().lower().replace("_", "-")
    if key not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)} or a solver function, got {method!r}")
    return key, METHODS[key]


def make_terminal(terminal: Any) -> Terminal:
    """A :class:`Terminal` from ``"fixed"``, ``"free"`` or a :class:`Terminal` (``ValueError`` otherwise)."""
    if isinstance(terminal, Terminal):
        return terminal
    if terminal in ("fixed", None):
        return Terminal.fixed()
    if terminal == "free":
        return Terminal.free()
    raise ValueError(f"terminal must be 'fixed', 'free' or a Terminal (Terminal.tolerance, Terminal.target), "
                     f"got {terminal!r}")


def make_envelope(envelope: Any) -> Envelope | None:
    """An :class:`Envelope` from ``None``, an ``Envelope`` or a mapping with ``theta_max`` [rad] and/or
    ``theta_dot_max`` [rad/s] (``ValueError`` otherwise); ``None`` for no envelope."""
    if envelope is None or isinstance(envelope, Envelope):
        return None if envelope is not None and envelope.is_empty else envelope
    if isinstance(envelope, dict):
        unknown = set(envelope) - {"theta_max", "theta_dot_max"}
        if unknown:
            raise ValueError(f"envelope: unknown key {sorted(unknown)[0]!r}; expected theta_max [rad], "
                             "theta_dot_max [rad/s]")
        env = Envelope(**envelope)
        return None if env.is_empty else env
    raise ValueError(f"envelope must be an Envelope or a dict with theta_max, theta_dot_max, got {envelope!r}")


def _refine_for_lag(plant: Plant, grid: TimeGrid, sample, u_interpolation: str, actuator_tau: float):
    """The grid with its steps split for the lag (:func:`~gustctl.simulation.lag_substeps`), and the
    control of each new step: its sample's, or (held per step) its old step's."""
    check_lag_steps(actuator_tau, grid.dt)
    counts = lag_substeps(grid.dt, actuator_tau)
    if counts.max() <= 1:
        return grid, sample
    nodes, _ = subdivided_nodes(grid.t, counts)
    old = np.repeat(np.arange(grid.n_steps), counts)
    fine = TimeGrid.from_nodes(plant, nodes)
    if u_interpolation == "previous":
        return fine, (old if sample is None else np.asarray(sample)[old])
    return fine, None


def solve_optimal(plant: Plant, grid: TimeGrid | None = None, *, n_steps: int = DEFAULT_STEPS,
                  method: str | Solver = "newton", tol: float = DEFAULT_TOL, max_iter: int | None = None,
                  u0: np.ndarray | None = None, terminal: str | Terminal = "fixed", u_max: float | None = None,
                  u_rate_max: float | None = None, envelope: Envelope | dict | None = None,
                  constraints: tuple = (), sample_rate: float | None = None, actuator_tau: float | None = None,
                  u_interpolation: str | None = None, options: dict[str, Any] | None = None,
                  fallback: bool = True) -> OptimalResult:
    """Optimal pitch acceleration for a gust encounter (``docs/problem.md``, Section IV and
    "The family of problems a bound needs").

    Parameters
    ----------
    plant : Plant
    grid : TimeGrid, optional
        The discretisation; default ``time_grid(plant, n_steps)``. With a ``sample_rate``
        it gains a node at every sample instant (:func:`~gustctl.optimal.problem.sampled_grid`).
    n_steps : int
        Steps ``N`` when ``grid`` is not given.
    terminal : "fixed", "free" or Terminal
        The terminal condition: fixed (the paper's, default), free, or
        ``Terminal.tolerance(eps_theta, eps_omega)`` / ``Terminal.target(d_theta, omega)``.
    u_max : float, optional
        Actuator bound ``|u| <= u_max`` [rad/s^2], met exactly.
    u_rate_max : float, optional
        Rate limit ``|u_j - u_(j-1)| <= u_rate_max T`` [rad/s^3] between successive samples
        (``u_(-1) = 0``; :class:`RateLimit`), met exactly.
    envelope : Envelope or dict, optional
        The pitch envelope at every node, ``|theta - theta_ref| <= theta_max`` [rad] and
        ``|theta_dot| <= theta_dot_max`` [rad/s] (:class:`Envelope`), met exactly.
    constraints : tuple of Constraint, optional
        Further constraints of one's own (:class:`~gustctl.optimal.constraints.Constraint`).
    sample_rate : float, optional
        Sample rate [Hz] of a sampled actuator: ``u`` held over each sample period
        ``[kT, (k+1)T)`` (the last cut at ``t_f``), RK4 sub-steps of the grid inside.
    actuator_tau : float, optional
        First-order actuator lag [s], ``a' = (u - a) / actuator_tau``, ``a(t0) = 0``: the wing
        feels ``a``, the control is the command ``u`` (a fourth state of the problem,
        :class:`~gustctl.optimal.problem.DiscreteProblem`). Default none. The grid's steps are
        split so that none is longer than ``LAG_STEP_FRACTION * actuator_tau`` (as the closed
        loop integrates a lag); the controls stay one per step (or sample) of the given grid.
    u_interpolation : {"linear", "previous"}, optional
        Default ``"linear"`` (piecewise linear between the nodes: the continuous-time
        yardstick), ``"previous"`` with a ``sample_rate``; ``"previous"`` without one
        holds ``u`` over each grid step.
    method : {"newton", "bryson-ho"} or callable
        A solver name (see :data:`METHODS`) or a solver function
        ``(problem, u0, *, tol, max_iter) -> OptimalResult``.
    tol : float
        Stopping tolerance on ``|psi|`` and ``I_JJ - I_psiJ I_psipsi^-1 I_psiJ``;
        the paper's 5e-8 by default.
    max_iter : int, optional
        Iteration limit; default 50 for ``newton``, 2000 for ``bryson-ho`` and a callable.
    u0 : array, optional
        Initial guess [rad/s^2], one value per control (``n_controls``: N + 1 node values
        for ``"linear"``, one per sample or step for ``"previous"``); default zero (the paper's).
    options : dict, optional
        Further keyword options of the solver (e.g. ``{"rtol": 1e-10}`` for
        :func:`~gustctl.optimal.newton.newton`), as ``scipy.optimize.minimize`` takes them.
    fallback : bool
        With ``method="newton"``: when the fast solve stops short (its ``max_iter``, or a line
        search at round-off), decide feasibility and go on with the robust method
        (:func:`~gustctl.optimal.robust.solve_robustly`: Newton with the full Hessian from the last
        iterate, then from a feasible point, :data:`~gustctl.optimal.robust.ROBUST_MAX_ITER`
        iterations each). Default ``True``; ``False`` returns the fast solve as it stopped.

    Returns
    -------
    OptimalResult
        With ``trajectory`` (the control simulated on the problem's grid, its
        ``u_interpolation`` declared; with a ``sample_rate`` also the sampled record
        ``t_samples``, ``u_samples``, ``theta_samples``, ``theta_dot_samples``), ``method``
        and ``wall_s`` set; ``fallback`` and ``stages`` say whether the robust method finished it.

    Raises
    ------
    ValueError
        On a bad argument, naming it.
    Infeasible
        (a ``ValueError``) When no control meets every row (the terminal set, the bound, the rate
        limit, the envelope together), after a fast solve that did not converge: its message
        starts ``"infeasible: "`` and names the constraint families in conflict.
    """
    if not isinstance(plant, Plant):
        raise ValueError(f"plant must be a gustctl Plant, got {type(plant).__name__}")
    name, solver = _resolve_method(method)
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        raise ValueError(f"tol must be a positive number, got {tol!r}") from None
    if not (math.isfinite(tol) and tol > 0.0):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    if max_iter is None:
        max_iter = _DEFAULT_MAX_ITER.get(name, 2000)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if grid is None:
        try:
            grid = time_grid(plant, n_steps)
        except ValueError as exc:
            raise ValueError(f"n_steps: {exc}") from None
    elif not isinstance(grid, TimeGrid):
        raise ValueError(f"grid must be a TimeGrid, got {type(grid).__name__}")
    term = make_terminal(terminal)
    if u_interpolation is None:
        u_interpolation = "linear" if sample_rate is None else "previous"
    if u_interpolation not in ("linear", "previous"):
        raise ValueError(f"u_interpolation must be 'linear' or 'previous', got {u_interpolation!r}")
    sample = None
    if sample_rate is not None:
        if u_interpolation != "previous":
            raise ValueError("a sample_rate holds u over each sample: u_interpolation must be 'previous'")
        grid, sample = sampled_grid(plant, grid, sample_rate)
    if actuator_tau is not None:
        grid, sample = _refine_for_lag(plant, grid, sample, u_interpolation, actuator_tau)
    env = make_envelope(envelope)
    extra = [*((RateLimit(u_rate_max),) if u_rate_max is not None else ()), *((env,) if env else ()),
             *constraints]
    problem = DiscreteProblem(plant, grid, u_interpolation=u_interpolation, sample=sample, terminal=term,
                              u_max=u_max, constraints=extra, actuator_tau=actuator_tau)
    n = problem.n_controls
    if u0 is None:
        u_init = np.zeros(n)
    else:
        u_init = np.asarray(u0, dtype=float)
        if u_init.shape != (n,) or not np.all(np.isfinite(u_init)):
            raise ValueError(f"u0 must be {n} finite values (one per control), got shape {u_init.shape}")
    t0 = time.perf_counter()
    res = solver(problem, u_init, tol=tol, max_iter=int(max_iter), **(options or {}))
    if (fallback and solver is newton and isinstance(res, OptimalResult) and not res.converged
            and (options or {}).get("optimality_test", True)):
        res = solve_robustly(problem, res, u_init, tol=tol, options=options)
    wall = time.perf_counter() - t0
    if not isinstance(res, OptimalResult):
        raise TypeError(f"solver {name!r} must return an OptimalResult, got {type(res).__name__}")
    res.u = np.asarray(res.u, dtype=float)
    res.method, res.wall_s = name, wall
    res.stopping = {"tol": tol, **res.stopping}
    problem_meta = {"u_interpolation": u_interpolation, "sample_rate": sample_rate, "u_max": problem.u_max,
                    "u_rate_max": u_rate_max, "actuator_tau": problem.actuator_tau,
                    "envelope": env.settings() if env else None,
                    "terminal": term.settings(), "constraints": [c.name for c in problem.constraints]}
    solver_meta = {"method": name, "iterations": int(res.iterations), "converged": bool(res.converged), "tol": tol,
                   **({"fallback": res.fallback} if res.fallback else {})}
    run = problem.rollout(res.u)
    samples = {}
    if sample is not None:         # a sampled actuator: the record of a sampled run (instants, commands, states)
        first = np.r_[0, np.flatnonzero(np.diff(sample) > 0) + 1]
        samples = {"t_samples": grid.t[first], "u_samples": res.u, "x_samples": run.x[first, :2]}
    res.trajectory = make_trajectory(plant, grid, run, meta={"controller": {"name": "optimal", "method": name},
                                                             "solver": solver_meta, "problem": problem_meta},
                                     **samples)
    return res
