"""Computing one task of a study (what a worker runs).

:func:`execute_task` is a pure function of the task's payload and never raises for
a failing case: a plugin raising anything, even ``SystemExit``, or a solver not
converging, comes back as a failed result naming the error (on one line), so that the
rest of the study completes. A NumPy floating-point warning in a task (an overflow, an
invalid value) is its numerical failure, not a line on stderr. Only ``KeyboardInterrupt``
passes through (the executors run plugin code where one cannot end the run).
"""

from __future__ import annotations

import time
import traceback
import warnings
from typing import Any

from ..errors import NotConverged, NumericalError
from .plan import Task
from .store import trajectory_text

__all__ = ["execute_task", "failed_result"]


#: Most characters of a failure's message kept (a plugin may raise with a book as its message).
MAX_ERROR_CHARS = 1000


def failed_result(error: str, *, numerical: bool = False, tb: str = "", wall_s: float = 0.0) -> dict[str, Any]:
    """A task result saying the task failed with ``error`` (``"Type: message"``, made one line)."""
    text = " ".join(str(error).split())
    if len(text) > MAX_ERROR_CHARS:
        text = text[:MAX_ERROR_CHARS - 3] + "..."
    return {"ok": False, "error": text, "numerical": numerical, "traceback": tb, "wall_s": wall_s}


def _build_plant(p: dict[str, Any]):
    from ..plant import case_plant

    return case_plant(p["gust_ratio"], p["gust_width_chords"], p["pitch_axis_chords"], p["gust"],
                      preset_name=p["preset"], overrides=p["overrides"])


def _build_truth(plant, grid, p: dict[str, Any]):
    """The plant that flies and its grid: the truth of ``p["truth"]`` (the design plant's gust
    and grid nodes, other model parameters; :mod:`.plan` module notes), or the design plant."""
    from ..simulation import TimeGrid

    changes = p.get("truth") or {}
    if not changes:
        return plant, grid
    truth = plant.with_model(**changes)
    return truth, TimeGrid.from_nodes(truth, grid.t)


def _truth_meta(plant, truth) -> dict[str, Any]:
    from ..closedloop import truth_overrides

    return {} if truth is plant else {"truth": {"overrides": truth_overrides(plant, truth),
                                                "params": truth.params.to_dict()}}


def _compute(kind: str, payload: dict[str, Any]):
    from ..simulation import simulate, time_grid

    plant = _build_plant(payload)
    grid = time_grid(plant, payload["steps"])
    meta = {"task": {"kind": kind, **{k: v for k, v in payload.items() if not k.startswith("_")}}}
    # The optimum J* is the design model's; every other task flies the truth (if any).
    truth, truth_grid = (plant, grid) if kind == "optimal" else _build_truth(plant, grid, payload)
    if kind == "optimal":
        from ..optimal import solve_optimal

        opt = payload["optimal"]
        res = solve_optimal(plant, grid, method=opt["method"], tol=opt["tol"], max_iter=opt.get("max_iter"))
        if not res.converged:
            raise NotConverged(f"optimal control ({res.method}) did not converge in "
                               f"{res.iterations} iterations: {res.stopping}", res)
        traj = res.trajectory
        traj.meta.update(meta)
        traj.meta["solver"] = {"method": res.method, "iterations": res.iterations,
                               "converged": res.converged, "wall_s": res.wall_s, "stopping": res.stopping}
        return traj
    if kind == "none":
        return simulate(truth, grid=truth_grid, meta={**meta, "controller": {"name": "none"},
                                                      **_truth_meta(plant, truth)})
    if kind == "controller":
        from ..closedloop import simulate_closed_loop
        from ..controllers.registry import make_controller
        from ..hardware import Hardware

        ctrl = make_controller(payload["controller"], **payload["settings"])
        hw = Hardware.from_dict(payload["hardware"])
        return simulate_closed_loop(plant, ctrl, grid, sensors=hw.sensors(payload["seed"]), actuator=hw.actuator,
                                    meta=meta, truth=None if truth is plant else truth)
    if kind == "requirement":
        from ..requirement import Requirement

        req = Requirement.from_mapping(payload["requirement"])
        env = req.envelope()
        solve = {**payload, "optimal": {**payload["optimal"], "method": "newton"}}
        res = _solve(truth, truth_grid, solve, req.terminal(), "requirement optimum", full=True,
                     constraints=(env,) if env else (), options={"rtol": payload["rtol"]})
        traj = res.trajectory
        traj.meta["yardstick"] = _resolve(truth, truth_grid, solve, res, req, payload)
        traj.meta.update({**meta, **_truth_meta(plant, truth)})
        return traj
    if kind == "bound":
        from ..optimal import Terminal

        d_theta, omega = payload["target"]
        traj = _solve(truth, truth_grid, payload, Terminal.target(d_theta, omega), "end-state bound",
                      _start(payload.get("_u0"), truth, truth_grid, payload))
        traj.meta.update({**meta, **_truth_meta(plant, truth)})
        return traj
    if kind == "frontier":
        return _frontier(truth, truth_grid, payload, {**meta, **_truth_meta(plant, truth)})
    raise ValueError(f"unknown task kind {kind!r}")


def _solve(plant, grid, payload: dict[str, Any], terminal, what: str, u0=None, *, full: bool = False,
           constraints: tuple = (), options: dict[str, Any] | None = None):
    """The optimum through the payload's hardware (its constraints: the sample rate, held ``u``,
    piecewise linear in continuous mode; the bound, the rate limit, the lag), with this terminal
    condition and further ``constraints``; raises NotConverged."""
    from ..hardware import Hardware
    from ..optimal import solve_optimal

    opt = payload["optimal"]
    res = solve_optimal(plant, grid, method=opt["method"], tol=opt["tol"], max_iter=opt.get("max_iter"),
                        terminal=terminal, u0=u0, constraints=constraints, options=options,
                        **Hardware.from_dict(payload["hardware"]).optimum_kwargs())
    if not res.converged:
        raise NotConverged(f"{what} ({res.method}) did not converge in {res.iterations} iterations: "
                           f"{res.stopping}", res)
    res.trajectory.meta["solver"].update(wall_s=res.wall_s, stopping=res.stopping)
    return res if full else res.trajectory


def _resolve(plant, grid, payload: dict[str, Any], first, requirement, task: dict[str, Any]) -> dict[str, Any]:
    """The yardstick's discretisation error, and its value on a grid that resolves it (:mod:`.plan`
    module notes, "Every yardstick resolved").

    The same problem on the grid the solver integrates (the study's grid with a node at every
    sample instant) with every step halved, again and again, each solve started from the last
    one's control: while two successive values differ by more than :data:`~.plan.RESOLVE_TOL` of
    the finer, the grid is halved again, up to :data:`~.plan.MAX_REFINEMENTS` halvings and
    :data:`~.plan.MAX_RESOLVE_STEPS` steps. The value reported is the study grid's own if its
    first halving moves it by at most that (it is then the exact bound of the runs, which share
    its grid), else the finest; its error estimate is the last change, relative to it (for a
    method of order 4 about 15 times the actual error of the finer value, so conservative).

    Returns
    -------
    dict
        ``steps`` (the integration steps of each solve), ``costs`` [s], ``bound`` [s] (the value a
        gap divides by), ``error`` (its relative error estimate), ``resolved`` (``error`` within
        the tolerance), ``tolerance``, ``floor`` [s] (``|J - bound|`` of the study grid's value
        against the finest: the discretisation's absolute floor).
    """
    import math

    import numpy as np

    from ..hardware import Hardware
    from ..optimal.problem import sampled_grid
    from ..simulation import TimeGrid
    from .plan import MAX_REFINEMENTS, MAX_RESOLVE_STEPS, RESOLVE_TOL
    from .scoring import NO_GUST_COST

    rate = Hardware.from_dict(payload["hardware"]).optimum_kwargs()["sample_rate"]
    effective = sampled_grid(plant, grid, rate)[0] if rate is not None else grid
    steps, costs = [effective.n_steps], [float(first.trajectory.cost)]
    out = {"steps": steps, "costs": costs, "bound": costs[0], "error": math.nan, "resolved": False,
           "tolerance": RESOLVE_TOL, "floor": math.nan}
    if not costs[0] > NO_GUST_COST:            # no gust to alleviate: every value is round-off
        return out
    env = requirement.envelope()
    u, nodes = first.u, effective.t
    for level in range(1, MAX_REFINEMENTS + 1):
        if 2 * (nodes.size - 1) > MAX_RESOLVE_STEPS:
            break
        fine = np.sort(np.concatenate([nodes, 0.5 * (nodes[:-1] + nodes[1:])]))
        refined = TimeGrid.from_nodes(plant, fine)
        # A sampled control is one value per sample whatever the grid; a piecewise-linear one is
        # interpolated onto the new nodes (a start the solver refuses is dropped).
        u0 = u if rate is not None else np.interp(fine, nodes, u) if np.size(u) == nodes.size else None
        try:
            res = _solve(plant, refined, payload, requirement.terminal(), f"requirement optimum ({refined.n_steps} "
                         "steps, resolving it)", u0, full=True, constraints=(env,) if env else (),
                         options={"rtol": task["rtol"]})
        except ValueError:
            if u0 is None:
                raise
            res = _solve(plant, refined, payload, requirement.terminal(), f"requirement optimum ({refined.n_steps} "
                         "steps, resolving it)", full=True, constraints=(env,) if env else (),
                         options={"rtol": task["rtol"]})
        steps.append(refined.n_steps)
        costs.append(float(res.trajectory.cost))
        change = abs(costs[-2] - costs[-1]) / costs[-1] if costs[-1] > 0 else math.inf
        u, nodes = res.u, fine
        if change <= RESOLVE_TOL:
            bound = costs[0] if level == 1 else costs[-1]
            out.update(bound=bound, error=change, resolved=True)
            break
        out.update(bound=costs[-1], error=change)
    out["floor"] = abs(costs[0] - costs[-1])
    return out


def _start(u0, plant, grid, payload: dict[str, Any]):
    """The hinted start of a solve if it has one value per control of the problem, else None."""
    import numpy as np

    from ..optimal.problem import sampled_grid

    if u0 is None:
        return None
    hw = payload["hardware"]
    rate = hw["sample_rate"]
    if rate == "continuous":
        n = grid.n_steps + 1
        if hw.get("actuator_tau") is not None:        # more nodes, one control per node
            return None
    else:
        n = sampled_grid(plant, grid, rate)[1][-1] + 1
    u0 = np.asarray(u0, float)
    if u0.shape != (n,):
        return None
    u_max = hw["u_max"]
    return u0 if u_max is None else np.clip(u0, -u_max, u_max)


def _frontier(plant, grid, payload: dict[str, Any], meta: dict[str, Any]):
    """J*(eps) of the tolerance family, from eps = 0 (fixed end) to the free end's error.

    Returns the eps = 0 optimum's trajectory, the frontier in ``meta["frontier"]``. Each
    point starts from its looser neighbour's control (a continuation from the free end:
    one or two Newton steps each).
    """
    import numpy as np

    from ..optimal import Terminal

    free = _solve(plant, grid, payload, Terminal.free(), "frontier (free end)", full=True)
    e_free = abs(float(free.trajectory.terminal_error[0]))
    n = int(payload["points"])
    eps = [0.0] + ([float(e) for e in np.geomspace(e_free * 1e-3, e_free, n - 1)] if e_free > 0 else [])
    costs, errors, first, u0 = [0.0] * len(eps), [0.0] * len(eps), free.trajectory, free.u
    # The free optimum meets |theta(tf) - theta_ref| <= e_free, so it is that point's optimum.
    costs[-1], errors[-1] = float(free.trajectory.cost), e_free
    for i in reversed(range(len(eps) - 1)):      # down from the free end, each from its neighbour
        res = _solve(plant, grid, payload, Terminal.tolerance(eps[i]),
                     f"frontier (eps_theta = {eps[i]:.3g} rad)", u0, full=True)
        costs[i] = float(res.trajectory.cost)
        errors[i] = abs(float(res.trajectory.terminal_error[0]))
        u0, first = res.u, res.trajectory
    first.meta.update(meta)
    first.meta["frontier"] = {"eps_theta": eps, "cost": costs, "theta_error": errors,
                              "free_theta_error": e_free, "free_cost": float(free.trajectory.cost)}
    return first


def execute_task(kind: str, payload: dict[str, Any]) -> dict[str, Any]:
    """Compute one task. Never raises for a failing case.

    Returns
    -------
    dict
        ``{"ok": True, "trajectory": Trajectory, "text": its stored form, "wall_s": s}`` or
        ``{"ok": False, "error": "Type: message", "numerical": bool, "traceback": str,
        "wall_s": s}``; ``numerical`` says whether it was a :class:`~gustctl.errors.NumericalError`.
    """
    from ..controllers.registry import PluginLoadWarning

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)      # an overflow is the task's failure
            warnings.filterwarnings("ignore", category=PluginLoadWarning)   # the command said so, once
            traj = _compute(kind, payload)
        wall = time.perf_counter() - t0
        return {"ok": True, "trajectory": traj, "wall_s": wall,
                "text": trajectory_text(traj, Task(kind, payload).key, task_wall_s=wall)}
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - recorded per case, the study goes on
        return failed_result(f"{type(exc).__name__}: {exc}", numerical=isinstance(exc, _NUMERICAL),
                             tb=traceback.format_exc(), wall_s=time.perf_counter() - t0)


#: Failures that are numerical (the inputs were valid, the numbers went wrong).
_NUMERICAL = (NumericalError, OverflowError, ZeroDivisionError, RuntimeWarning)
