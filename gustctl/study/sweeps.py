"""Proportional feedback for a sweep of gains (paper Fig. 8): a study of the closed loop.

:func:`gain_sweep` runs :class:`~gustctl.controllers.ProportionalController` at each gain through
:func:`gustctl.closedloop.simulate_closed_loop` and compares the commands with a reference
control (the optimum). It lives with the studies, a layer above the closed loop, which knows no
particular controller; ``gustctl.gain_sweep`` is the same function.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..closedloop import simulate_closed_loop
from ..controllers.proportional import ProportionalController
from ..plant import Plant
from ..sensors import CONTINUOUS, Actuator, Sensors
from ..simulation import DEFAULT_STEPS, TimeGrid, time_grid

__all__ = ["gain_sweep", "GainSweep", "step_average"]


@dataclass
class GainSweep:
    """Result of :func:`gain_sweep`.

    Attributes
    ----------
    gains : ndarray
        ``K`` values [rad/s^2].
    trajectories : list of Trajectory
    lift_rms : ndarray
        RMS of ``C_L - C_L,ref`` over the horizon, per gain [-].
    cost : ndarray
        ``J`` [s] per gain.
    u_distance : ndarray or None
        ``||u_K - u*|| / ||u*||`` per gain when ``u_ref`` was given (discrete L2 over the grid,
        ``u_K`` averaged over each step so that it compares with the held ``u*``).
    meta : dict
        The sampled-law ``mode``.
    """

    gains: np.ndarray
    trajectories: list
    lift_rms: np.ndarray
    cost: np.ndarray
    u_distance: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def converged_gain(self, tol: float = 0.05) -> float | None:
        """Smallest swept K from which every larger K has ``u_distance <= tol`` (None if none)."""
        if self.u_distance is None:
            raise ValueError("no u_ref was given to gain_sweep")
        order = np.argsort(self.gains)
        g, d = self.gains[order], self.u_distance[order]
        ok = d <= tol
        if not ok[-1]:
            return None
        i = len(ok) - 1
        while i > 0 and ok[i - 1]:
            i -= 1
        return float(g[i])

    def __repr__(self) -> str:
        gains = ", ".join(f"{k:g}" for k in self.gains)
        return (f"GainSweep({self.gains.size} gains [{gains}], lift_rms {np.min(self.lift_rms):.3g}.."
                f"{np.max(self.lift_rms):.3g}, mode {self.meta.get('mode')!r})")


def step_average(u_nodes: np.ndarray) -> np.ndarray:
    """Average of node commands over each step, shape (N,): comparable with held commands."""
    u_nodes = np.asarray(u_nodes, float)
    return 0.5 * (u_nodes[:-1] + u_nodes[1:])


def gain_sweep(plant: Plant, gains: Sequence[float], grid: TimeGrid | None = None, *,
               n_steps: int = DEFAULT_STEPS, sensors: Sensors | None = None, mode: str = "solved",
               u_ref: Sequence[float] | None = None, actuator: Actuator | None = None) -> GainSweep:
    """Proportional feedback for a sweep of gains (paper Fig. 8).

    Parameters
    ----------
    plant : Plant
    gains : sequence of float
        ``K`` values [rad/s^2].
    grid : TimeGrid, optional
        Default the plant's horizon with ``n_steps`` steps.
    sensors : Sensors, optional
        Default ``Sensors(sample_rate="continuous")``, noise-free: the paper's Fig. 8 setting,
        stated here because it differs from the closed loop's sampled default.
    mode : {"solved", "naive"}
        Sampled law of :class:`~gustctl.controllers.ProportionalController`.
    u_ref : sequence of N floats, optional
        A reference control per step (the optimal ``u*`` held per step) [rad/s^2].
    actuator : Actuator, optional
        As in :func:`simulate_closed_loop`; default none.

    Returns
    -------
    GainSweep
    """
    grid = grid if grid is not None else time_grid(plant, n_steps)
    sensors = sensors if sensors is not None else Sensors(sample_rate=CONTINUOUS)
    gains = np.asarray(gains, dtype=float)
    trajs = [simulate_closed_loop(plant, ProportionalController(gain=float(K), mode=mode), grid,
                                  sensors=sensors, actuator=actuator) for K in gains]
    lift_rms = np.array([float(np.sqrt(np.mean(tr.lift_error ** 2))) for tr in trajs])
    cost = np.array([tr.cost for tr in trajs])
    dist = None
    if u_ref is not None:
        u_ref = np.asarray(u_ref, float)
        if u_ref.shape != (grid.n_steps,):
            raise ValueError(f"u_ref must have one value per step, shape ({grid.n_steps},), got {u_ref.shape}")
        nref = float(np.linalg.norm(u_ref))
        dist = np.array([float(np.linalg.norm(step_average(tr.u) - u_ref)) / nref for tr in trajs])
    return GainSweep(gains, trajs, lift_rms, cost, dist, meta={"mode": mode})
