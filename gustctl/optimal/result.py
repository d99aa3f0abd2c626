"""The result object every optimal-control solver returns."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..trajectory import Trajectory

__all__ = ["OptimalResult"]


@dataclass
class OptimalResult:
    """An optimal open-loop manoeuvre and how it was found (cf. ``scipy.optimize.OptimizeResult``).

    A solver (built in or a user's, see :func:`gustctl.optimal.solve_optimal`) fills
    ``u``, ``converged``, ``iterations``, ``history``, ``message`` and ``stopping``;
    :func:`~gustctl.optimal.solve_optimal` then adds ``trajectory``, ``method`` and ``wall_s``.

    Attributes
    ----------
    u : ndarray
        The control [rad/s^2] in the problem's parametrisation
        (:attr:`gustctl.optimal.DiscreteProblem.u_interpolation`).
    converged : bool
        Whether the solver's stopping test was met.
    iterations : int
        Control updates performed.
    history : list of dict
        Per iteration at least ``iteration`` and ``J``.
    message : str
        Why the solver stopped, in words.
    stopping : dict
        Final stopping values (``psi_norm``, ``projected_gradient``, ... and ``tol``).
    trajectory : Trajectory or None
        The manoeuvre simulated on the problem's grid; ``trajectory.cost`` is ``J`` [s].
    method : str
        Solver name (a callable's ``__name__``).
    wall_s : float
        Wall-clock time of the solve [s].
    active_set : ActiveSet or None
        The last subproblem's active set, for warm starts (``newton`` only).
    fallback : str
        The robust method that produced ``u`` when the fast one stopped short
        (:mod:`gustctl.optimal.robust`: ``"newton-exact (continued from the last iterate)"`` or
        ``"... (restarted from a feasible point)"``); ``""`` when the solver named by ``method``
        did (the common case).
    stages : list of dict
        With a fallback, every stage tried in order: ``method``, ``iterations``, ``converged``,
        ``message`` (the fast stage first); empty otherwise. ``iterations`` counts every stage's.
    """

    u: np.ndarray
    converged: bool
    iterations: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    message: str = ""
    stopping: dict[str, float] = field(default_factory=dict)
    trajectory: Trajectory | None = None
    method: str = ""
    wall_s: float = math.nan
    active_set: Any = None
    fallback: str = ""
    stages: list[dict[str, Any]] = field(default_factory=list)

    @property
    def cost(self) -> float:
        """``J*`` [s] of :attr:`trajectory`."""
        return float(self.trajectory.cost) if self.trajectory is not None else math.nan

    @property
    def u_steps(self) -> np.ndarray:
        """The control as one value per grid step [rad/s^2], for consumers that hold a command over
        each step: the held value, or the step mean of a piecewise-linear ``u``."""
        u = np.asarray(self.trajectory.u, dtype=float)
        return 0.5 * (u[:-1] + u[1:]) if self.trajectory.u_interpolation == "linear" else u[:-1]

    def solver_info(self) -> dict[str, Any]:
        """JSON-ready summary: method, ``fallback`` (the robust method that produced the result, or
        ``None``), iterations, converged, message, wall_s, cost, stopping values, and with a fallback
        ``stages`` (each stage's method, iterations, convergence and message)."""
        return {"method": self.method, "fallback": self.fallback or None, "iterations": int(self.iterations),
                "converged": bool(self.converged), "message": self.message, "wall_s": float(self.wall_s),
                "cost": self.cost,
                **{k: (int(v) if isinstance(v, (int, np.integer)) else float(v)) for k, v in self.stopping.items()},
                **({"stages": [dict(s) for s in self.stages]} if self.stages else {})}

    def __repr__(self) -> str:
        state = "converged" if self.converged else "NOT converged"
        via = f" via {self.fallback.split(' (')[0]}" if self.fallback else ""
        return (f"OptimalResult({self.method or '?'}{via}: J = {self.cost:.6e} s, {state} in "
                f"{self.iterations} iterations, {self.u.size} controls)")
