"""The closed loop: sensors, a controller, an actuator and the mGK plant.

A controller (:class:`gustctl.controllers.Controller`) sees only the time and the sensor
measurements ``y = [C_L, theta, theta_dot]`` (lift from a balance, pitch angle and rate from
encoders), never the gust or the true state. The hardware (:mod:`gustctl.sensors`) is explicit
and the same for every controller of a case:

* **sampled** (the default, :data:`~gustctl.sensors.DEFAULT_SAMPLE_RATE` = 1000 Hz when no rate
  is given): at the sample instants ``t0 + k T`` (``T = 1 / sample_rate``, independent of the
  grid) the sensors are read while the previous command is still held, so the measured ``C_L``
  contains its added-mass term ``D u_{k-1}``; seeded Gaussian noise is added; the controller's
  command goes through the :class:`~gustctl.sensors.Actuator` (saturated at ``u_max``, applied
  ``delay_samples`` samples later, zero before) and is held until the next sample. The plant is
  integrated by :func:`gustctl.simulation.rk4_sampled`, the one held-command RK4 loop.
* **continuous** (asked for by name, ``Sensors(sample_rate="continuous")``: noise-free, no
  delay, and only for controllers that ``supports_continuous``; others are refused): the law is
  evaluated at every Runge-Kutta stage and closes the added-mass algebraic loop exactly
  (saturated at ``u_max``). High gains make the loop stiff (at ``x_C = 0.5c``, ``K = 1000`` puts
  a closed-loop pole near ``-1900 /s``, beyond RK4's stability limit at ``h = 4 ms``), so the
  step is sub-divided automatically until ``h |lambda| <= 1`` for the fastest closed-loop
  eigenvalue the controller reports (:meth:`~gustctl.controllers.Controller.closed_loop_rate`).
* **open loop** (the controller has a plan, e.g. ``optimal``): the plan, saturated at ``u_max``,
  is played with a zero-order hold on the grid it was designed on, which reproduces an optimum
  exactly. A plan is a schedule made with foreknowledge, so the actuator delay does not move it.

Sample instants are integration nodes: where the caller's grid has no node there, one is added
(so a sample period shorter than the grid step sub-divides it); the trajectory is recorded on the
caller's nodes and, for a sampled run, the applied command of every sample is stored as arrays of
their own (``Trajectory.t_samples``, ``u_samples``: replaying them, held, reproduces ``C_L``).
Every run reports the wall time of its controller's command calls (``Trajectory.timing``).
The sample rate must give one sample period within the horizon, and no run integrates more
than :data:`~gustctl.simulation.MAX_STEPS` steps.

**Design model and truth.** The controller is set up on ``plant`` (the design model); a run may
integrate another plant, ``truth`` (same gust and task, other model parameters), on the design
plant's time window; an open-loop plan is made on the design model and played on the truth.

:func:`simulate_batch` runs many noisy runs (different seeds) at once, vectorised across runs
with NumPy: the same loop (:func:`~gustctl.simulation.rk4_sampled`), the same model equations
(:func:`gustctl.plant.mgk_terms` on arrays) and the same RK4 formula, one run per array
element; a run with seed ``s`` equals ``simulate_closed_loop`` with ``Sensors(seed=s)`` to
round-off (tested).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .controllers.base import Controller
from .controllers.proportional import ProportionalController
from .controllers.registry import make_controller
from .errors import ClosedLoopDiverged
from .params import TASK_PARAMETERS
from .plant import Plant, mgk_terms
from .sensors import CONTINUOUS, DEFAULT_SAMPLE_RATE, Actuator, Sensors, sample_instants
from .simulation import (DEFAULT_STEPS, MAX_STEPS, Q_LIMITS, RK4Result, TimeGrid, check_state,
                         check_lag_steps, lag_substeps, make_trajectory, rk4_run, rk4_sampled, run_meta, subdivided_nodes, time_grid)
from .trajectory import Trajectory
from .validation import check_choice, check_integer, check_sample_count

__all__ = ["Sensors", "Actuator", "simulate_closed_loop", "truth_overrides", "simulate_batch", "BatchResult", "ClosedLoopDiverged",
           "gain_sweep", "GainSweep", "step_average", "U_LIMIT", "THETA_LIMIT", "MAX_BATCH_NODES"]

#: A command beyond this magnitude [rad/s^2] is a divergence (the optimum needs ~10).
U_LIMIT = 1e5
#: A pitch excursion beyond this from theta_ref [rad] is a divergence (the wing has flipped).
THETA_LIMIT = 0.5 * math.pi
#: Most runs x integration nodes of one batch (its arrays take about 80 bytes each).
MAX_BATCH_NODES = 10 ** 7
#: Continuous mode sub-steps RK4 until h * (fastest closed-loop rate) <= this.
STIFF_STEP = 1.0


# ---- run planning ----------------------------------------------------------------------
@dataclass
class _RunPlan:
    mode: str                   # "continuous" | "sampled" | "open-loop"
    grid: TimeGrid              # integration grid (on the run plant): the caller's, refined and/or with sample nodes
    out: np.ndarray             # integration-node index of each caller-grid node
    samples: np.ndarray         # integration-node index of each sample instant
    instants: np.ndarray        # the sample instants t0 + k T [s] (sampled mode)
    sample_period: float | None
    sensors: Sensors
    actuator: Actuator
    run_plant: Plant            # the plant integrated: the truth, or the design plant
    run_grid: TimeGrid          # the caller's grid tabulated on run_plant

    @property
    def keep(self) -> np.ndarray:
        """Which integration nodes are caller-grid nodes."""
        keep = np.zeros(self.grid.n_steps + 1, bool)
        keep[self.out] = True
        return keep

    def meta(self) -> dict[str, Any]:
        return {**self.sensors.to_dict(), "mode": self.mode, "sample_period_s": self.sample_period,
                "n_samples": int(self.samples.size) if self.mode == "sampled" else 0,
                "integration_steps": int(self.grid.n_steps)}


def _mean_step(grid: TimeGrid) -> float:
    return float(grid.t[-1] - grid.t[0]) / grid.n_steps


_REFINED: dict[tuple, tuple] = {}     # recent integration grids: the gust quadrature is the costly part


def _internal_grid(plant: Plant, grid: TimeGrid, n_sub=1, extra: np.ndarray | None = None
                   ) -> tuple[TimeGrid, np.ndarray]:
    """Sub-divide step ``k`` of ``grid`` into ``n_sub[k]`` equal steps and add ``extra`` nodes.

    Returns the integration grid (gust averages of ``plant``) and the index of each node of
    ``grid`` in it.
    """
    n = grid.n_steps
    counts = np.broadcast_to(np.asarray(n_sub, dtype=int), (n,))
    if np.all(counts == 1) and (extra is None or extra.size == 0):
        return grid, np.arange(n + 1)
    key = (id(plant), id(grid), counts.tobytes(), None if extra is None else extra.tobytes())
    hit = _REFINED.get(key)
    if hit is not None and hit[0] is plant and hit[1] is grid:
        return hit[2], hit[3]
    nodes, _ = subdivided_nodes(grid.t, counts)    # caller nodes bitwise unchanged
    if extra is not None and extra.size:
        tol = 1e-9 * float(np.min(np.diff(nodes)))
        pos = np.clip(np.searchsorted(nodes, extra), 1, nodes.size - 1)
        near = np.minimum(np.abs(nodes[pos] - extra), np.abs(nodes[pos - 1] - extra))
        nodes = np.union1d(nodes, extra[near > tol])
    fine, out = TimeGrid.from_nodes(plant, nodes), np.searchsorted(nodes, grid.t)
    if len(_REFINED) >= 8:
        _REFINED.pop(next(iter(_REFINED)))
    _REFINED[key] = (plant, grid, fine, out)
    return fine, out


_TRUTH_GRIDS: dict[tuple, tuple] = {}


def _truth_grid(truth: Plant, grid: TimeGrid) -> TimeGrid:
    """The caller's nodes with the truth plant's gust averages (its chord or speed may differ)."""
    key = (id(truth), id(grid))
    hit = _TRUTH_GRIDS.get(key)
    if hit is not None and hit[0] is truth and hit[1] is grid:
        return hit[2]
    out = TimeGrid.from_nodes(truth, grid.t)
    if len(_TRUTH_GRIDS) >= 8:
        _TRUTH_GRIDS.pop(next(iter(_TRUTH_GRIDS)))
    _TRUTH_GRIDS[key] = (truth, grid, out)
    return out


def _check_truth(plant: Plant, truth: Plant | None) -> Plant:
    """The plant to integrate: ``truth`` (same gust and task as the design plant) or ``plant``."""
    if truth is None or truth is plant:
        return plant
    if not isinstance(truth, Plant):
        raise ValueError(f"truth must be a gustctl Plant, got {type(truth).__name__}")
    if truth.gust.settings() != plant.gust.settings():
        raise ValueError("truth must fly through the same gust as the design plant: "
                         f"{truth.gust.settings()} != {plant.gust.settings()}")
    for name in TASK_PARAMETERS:
        a, b = getattr(plant.params, name), getattr(truth.params, name)
        if a != b:
            raise ValueError(f"truth must keep the design plant's {name} (the task, not the physics): "
                             f"{b!r} != {a!r}")
    return truth


def truth_overrides(plant: Plant, truth: Plant) -> dict[str, float]:
    """The model parameters in which ``truth`` differs from ``plant``: ``{name: truth value}``."""
    a, b = plant.params.to_dict(), truth.params.to_dict()
    return {k: b[k] for k in a if a[k] != b[k]}


def _plan_run(plant: Plant, controller: Controller, grid: TimeGrid, sensors: Sensors, actuator: Actuator,
              substeps: int | None, *, batch: bool = False, truth: Plant | None = None) -> _RunPlan:
    run_plant = _check_truth(plant, truth)
    run_grid = grid if run_plant is plant else _truth_grid(run_plant, grid)
    if controller.open_loop:
        mode = "open-loop"
    elif sensors.continuous:
        if batch:
            raise ValueError("a batch is sampled: give the sensors a sample rate [Hz], not 'continuous'")
        if not controller.supports_continuous:
            raise ValueError(f"controller {controller.name!r} has no continuous mode; give the sensors a "
                             f"sample rate [Hz] (default {DEFAULT_SAMPLE_RATE:g} Hz)")
        if actuator.delay_samples:
            raise ValueError("delay_samples counts samples: a continuous loop has none; give a sample rate")
        if actuator.u_rate_max is not None:
            raise ValueError("u_rate_max limits the change between samples: a continuous loop has none; "
                             "give a sample rate")
        if actuator.actuator_tau is not None:
            raise ValueError("actuator_tau: the lag is integrated from held commands; a continuous loop "
                             "has none, give a sample rate")
        mode = "continuous"
    else:
        mode = "sampled"
    n = grid.n_steps
    t0, tf = float(grid.t[0]), float(grid.t[-1])
    span = tf - t0
    if substeps is not None and n * substeps > MAX_STEPS:
        raise ValueError(f"substeps = {substeps} on {n} steps makes {n * substeps} integration steps, "
                         f"more than the cap of {MAX_STEPS}; use substeps <= {max(1, MAX_STEPS // n)}")
    if mode == "sampled":              # the one statement of these limits (a study applies it at load)
        check_sample_count("sample_rate", sensors.sample_rate, span, n, MAX_STEPS, substeps or 1)
    if not (controller.is_setup and controller.plant_ is plant and controller.grid_ is grid
            and controller.sensors_ == sensors and getattr(controller, "actuator_", None) == actuator):
        t_setup = time.perf_counter()
        controller.setup(plant, grid, sensors, actuator)
        controller.setup_wall_s_ = time.perf_counter() - t_setup
    none = np.array([0])
    if actuator.actuator_tau is not None:
        check_lag_steps(actuator.actuator_tau, grid.dt)
    lag = lag_substeps(grid.dt, actuator.actuator_tau)
    if mode == "open-loop":
        fine, out = _internal_grid(run_plant, run_grid, lag)
        return _RunPlan(mode, fine, out, out[:-1], fine.t[out[:-1]], None, sensors, actuator, run_plant, run_grid)
    if mode == "continuous":
        if substeps is None:
            rate = float(controller.closed_loop_rate() or 0.0)
            with np.errstate(all="ignore"):
                need = np.maximum(1.0, np.ceil(grid.dt * rate / STIFF_STEP - 1e-9))
            total = float(np.sum(need))
            if not total <= MAX_STEPS:          # also NaN or inf
                raise ValueError(
                    f"controller {controller.spec()!r} makes the continuous loop stiff (fastest closed-loop "
                    f"rate {rate:.3g} /s): RK4 would need {total:.3g} integration steps, more than "
                    f"the cap of {MAX_STEPS}; give the sensors a sample rate (e.g. sample_rate = "
                    f"{DEFAULT_SAMPLE_RATE:g} Hz) or lower the gain")
            n_sub = need.astype(int)
        else:
            n_sub = substeps
        fine, out = _internal_grid(run_plant, run_grid, n_sub)
        return _RunPlan(mode, fine, out, none, np.array([t0]), None, sensors, actuator, run_plant, run_grid)
    period = sensors.sample_period
    # Sample instants exactly t0 + k T, whatever the grid; a sample at tf commands nothing.
    instants = sample_instants(t0, tf, period)
    fine, out = _internal_grid(run_plant, run_grid, np.maximum(1 if substeps is None else substeps, lag), instants)
    pos = np.clip(np.searchsorted(fine.t, instants), 1, fine.n_steps)
    samples = np.where(np.abs(fine.t[pos - 1] - instants) <= np.abs(fine.t[pos] - instants), pos - 1, pos)
    return _RunPlan(mode, fine, out, samples, fine.t[samples], period, sensors, actuator, run_plant, run_grid)


def _check_substeps(substeps: Any) -> int | None:
    return None if substeps is None else check_integer("substeps", substeps, ge=1, le=MAX_STEPS)


def _controller_meta(controller: Controller) -> dict[str, Any]:
    return {"name": controller.name, "settings": controller.get_settings(), "spec": controller.spec(),
            "uses_gust_foreknowledge": controller.uses_gust_foreknowledge}


def _diverged(name: str, t: float, why: str, runs=(0,)) -> ClosedLoopDiverged:
    return ClosedLoopDiverged(f"closed loop with controller {name!r} diverged at t = {t:.6g} s: {why}",
                              t, runs)


def _timing(durations: Sequence[float], controller: Controller, period: float | None, **extra: Any
            ) -> dict[str, Any]:
    """``timing`` of a run: median, 99th percentile and max wall time of one command call [s],
    calls measured, and ``deadline_misses``: calls that took longer than one sample period
    ``period`` [s] (``None`` when there is no period: continuous feedback, an open-loop plan)."""
    d = np.asarray(durations, float)
    stat = lambda f: float(f(d)) if d.size else None  # noqa: E731
    return {"command_median_s": stat(np.median), "command_p99_s": stat(lambda v: np.percentile(v, 99)),
            "command_max_s": stat(np.max), "samples": int(d.size),
            "sample_period_s": period,
            "deadline_misses": None if period is None else int(np.count_nonzero(d > period)),
            "setup_s": getattr(controller, "setup_wall_s_", None), **_prepare_timing(controller), **extra}


def _prepare_timing(controller: Controller) -> dict[str, Any]:
    """``prepare_*`` of :func:`_timing`: the preparations off the sample path (None without any)."""
    p = getattr(controller, "prepare_durations_", None)
    if p is None or not len(p):
        return {"prepare_median_s": None, "prepare_p99_s": None, "prepare_max_s": None,
                "prepare_budget_s": None, "prepare_deadline_misses": None}
    budget = controller.prepare_budget_s
    return {"prepare_median_s": float(np.median(p)), "prepare_p99_s": float(np.percentile(p, 99)),
            "prepare_max_s": float(np.max(p)), "prepare_budget_s": budget,
            "prepare_deadline_misses": None if budget is None else int(np.count_nonzero(p > budget))}


def _n_cut(computed: np.ndarray, u_max: float | None) -> int:
    if u_max is None:
        return 0
    with np.errstate(invalid="ignore"):
        return int(np.sum(np.abs(computed) > u_max))


def _n_rate_limited(computed: np.ndarray, applied: np.ndarray, actuator: Actuator) -> int:
    """Commands of a schedule the rate limit changed (beyond what the bound alone does)."""
    if actuator.u_rate_max is None:
        return 0
    return int(np.count_nonzero(applied != np.asarray(actuator.saturate(np.asarray(computed, float)))))


def _actuator_meta(plan: _RunPlan, cut: int, limited: int = 0) -> dict[str, Any]:
    """``meta["actuator"]``: the settings and how many commands the bound and the rate limit cut."""
    return {**plan.actuator.to_dict(), "saturated_commands": int(cut), "rate_limited_commands": int(limited),
            "delay_s": (plan.actuator.delay_samples * plan.sample_period) if plan.sample_period else 0.0,
            "applies_to": "plan" if plan.mode == "open-loop" else plan.mode}


def _run_info(plant: Plant, plan: _RunPlan, controller: Controller) -> dict[str, Any]:
    info = {"controller": _controller_meta(controller), "sensors": plan.meta()}
    if plan.run_plant is not plant:
        info["truth"] = {"overrides": truth_overrides(plant, plan.run_plant),
                         "params": plan.run_plant.params.to_dict()}
    return info


# ---- single run ------------------------------------------------------------------------
def simulate_closed_loop(plant: Plant, controller: Controller | str, grid: TimeGrid | None = None, *,
                         n_steps: int = DEFAULT_STEPS, sensors: Sensors | None = None,
                         actuator: Actuator | None = None, truth: Plant | None = None,
                         x0: Sequence[float] | None = None, substeps: int | None = None,
                         meta: dict[str, Any] | None = None) -> Trajectory:
    """Simulate a gust encounter under a controller.

    Parameters
    ----------
    plant : Plant
        The design model: the controller is set up on it, and the time window is its horizon.
    controller : Controller or str
        A controller instance, or a spec for :func:`gustctl.controllers.make_controller`
        (``"proportional:gain=500"``). It is set up for this case unless it already is, for this
        plant, grid, sensors and actuator.
    grid : TimeGrid, optional
        Output (and design) grid; default the plant's horizon with ``n_steps`` steps.
    sensors : Sensors, optional
        Default ``Sensors()``: noise-free, sampled at
        :data:`~gustctl.sensors.DEFAULT_SAMPLE_RATE` (1000 Hz).
        ``Sensors(sample_rate="continuous")`` asks for continuous feedback (controllers that
        implement it only; ``ValueError`` otherwise).
    actuator : Actuator, optional
        Bound ``u_max`` [rad/s^2] and delay ``delay_samples``; default none. The loop
        saturates and delays the commands and records the applied ones; an open-loop plan is
        saturated (a plan is a schedule: its latency is compensated when it is made, so the
        delay does not move it).
    truth : Plant, optional
        The plant the run integrates (same gust, same ``cl_ref`` and ``theta_ref``, other model
        parameters allowed); default ``plant``. ``meta["truth"]`` records how it differs.
    x0 : sequence of 3 floats, optional
        Initial state; default the reference state.
    substeps : int, optional
        Integration steps per grid step; default automatic (module notes).
    meta : dict, optional
        Extra ``meta`` entries.

    Returns
    -------
    Trajectory
        On ``grid``; ``u[k]`` is the applied command at ``t[k]``. A sampled run also holds
        ``t_samples`` [s] and ``u_samples`` [rad/s^2], the applied command from each sample
        instant (the record to replay, ``u_interpolation = "previous"``). ``timing`` has the
        wall time of the ``command()`` calls. ``meta["controller"]``, ``meta["sensors"]``,
        ``meta["actuator"]`` (and ``meta["truth"]``) record the settings.

    Raises
    ------
    ValueError
        For a bad input, and when the run would need more than :data:`~gustctl.simulation.MAX_STEPS`
        integration steps (a stiff continuous loop, a very high sample rate) or a sample rate
        gives no sample period within the horizon.
    ClosedLoopDiverged
        If a command exceeds :data:`U_LIMIT`, the pitch leaves ``theta_ref +- THETA_LIMIT``, or a
        value becomes non-finite (e.g. the naive sampled law with ``K D > 1``).
    """
    controller = make_controller(controller)
    grid = grid if grid is not None else time_grid(plant, n_steps)
    sensors = sensors if sensors is not None else Sensors()
    actuator = _check_actuator(actuator)
    plan = _plan_run(plant, controller, grid, sensors, actuator, _check_substeps(substeps), truth=truth)
    run_plant = plan.run_plant
    x0 = run_plant.reference_state if x0 is None else check_state(x0)
    samples: dict[str, np.ndarray] = {}
    if plan.mode == "open-loop":
        run, timing, applied, cut, limited = _run_open_loop(run_plant, controller, plan, x0)
    elif plan.mode == "continuous":
        run, timing, applied, cut = _run_continuous(run_plant, controller, plan, x0)
        limited = 0
        if plan.grid is not plan.run_grid:
            o = plan.out
            run = RK4Result(run.x[o], run.u[o], run.cl[o], run.alpha_eff[o], run.cost)
    else:
        run, timing, applied, cut, limited, at_samples = _run_sampled(run_plant, controller, plan, x0,
                                                             sensors.noise(plan.samples.size))
        samples = {"t_samples": plan.instants, "u_samples": applied, "x_samples": at_samples}
    info = _run_info(plant, plan, controller)
    info["actuator"] = _actuator_meta(plan, cut, limited)
    if meta:
        info.update(meta)
    return make_trajectory(run_plant, plan.run_grid, run, info, timing=_timing(timing, controller, plan.sample_period), **samples)


def _check_actuator(actuator: Any) -> Actuator:
    if actuator is None:
        return Actuator()
    if not isinstance(actuator, Actuator):
        raise ValueError(f"actuator must be a gustctl.sensors.Actuator, got {type(actuator).__name__}")
    return actuator


def _run_open_loop(plant: Plant, controller: Controller, plan: _RunPlan, x0):
    """The plan, saturated, held over each step of the grid it was made on."""
    computed = controller.plan()
    applied = plan.actuator.apply_schedule(computed, plan.run_grid.dt)
    table = applied.tolist()
    durations = []
    clock = time.perf_counter
    tt = plan.grid.t.tolist()

    def command(j, k, th, thd, q, u_prev, a):
        start = clock()
        u = table[j]                           # playing a plan: one look-up per step
        durations.append(clock() - start)
        if not abs(u) <= U_LIMIT:              # as for feedback: no actuator delivers this
            raise _diverged(controller.name, tt[k], f"planned u = {u:.3g} rad/s^2 beyond {U_LIMIT:g}")
        return u, th, thd, q

    run = rk4_sampled(plant, plan.grid, tuple(float(v) for v in x0), plan.samples.tolist(), command,
                      keep=plan.keep, actuator_tau=plan.actuator.actuator_tau)
    return (run, durations, applied, _n_cut(computed, plan.actuator.u_max),
            _n_rate_limited(computed, applied, plan.actuator))


def _run_continuous(plant: Plant, controller: Controller, plan: _RunPlan, x0):
    g = plan.grid
    c = plant.coefficients
    # Gust averages at the stage times, keyed exactly as rk4_run forms them (t, t + dt/2).
    tt, steps = g.t.tolist(), g.dt.tolist()
    table = dict(zip(tt, zip(g.G.tolist(), g.G_dot.tolist())))
    table.update(zip([a + 0.5 * h for a, h in zip(tt, steps)], zip(g.G_mid.tolist(), g.G_dot_mid.tolist())))

    command = controller._command_continuous     # hot path: checks were done by setup
    name, theta_ref = controller.name, plant.params.theta_ref
    terms = mgk_terms
    u_max = plan.actuator.u_max
    durations: list[float] = []
    cut = [0]
    clock = time.perf_counter

    def law(t, x):
        th, thd, q = x.tolist()
        try:
            G, Gd = table[t]
        except KeyError:                     # not a stage time of this grid: evaluate
            G, Gd = (float(v) for v in plant.gust_averages(t))
        cl_free = terms(c, th, thd, q, 0.0, G, Gd, math).cl
        start = clock()
        u = command(t, cl_free, th, thd)
        durations.append(clock() - start)
        if not (-U_LIMIT <= u <= U_LIMIT and -THETA_LIMIT <= th - theta_ref <= THETA_LIMIT):
            raise _diverged(name, t, f"u = {u:.3g} rad/s^2, theta = {th:.3g} rad")
        if u_max is not None and abs(u) > u_max:
            # The solved loop, saturated: C_L = cl_free + D u is monotone in u (1 + K D > 0), so
            # the clipped solution is the saturated law's own fixed point.
            cut[0] += 1
            u = math.copysign(u_max, u)
        return u

    controller.reset(1)
    try:
        run = rk4_run(plant, g, x0, law=law)
    except ClosedLoopDiverged:
        raise
    except FloatingPointError as exc:
        raise _diverged(name, getattr(exc, "t", math.nan), str(exc)) from None
    return run, durations, run.u, cut[0]


def _run_sampled(plant: Plant, controller: Controller, plan: _RunPlan, x0, noise):
    """The sampled loop on the integration grid, recorded on the caller's nodes."""
    g = plan.grid
    c = plant.coefficients
    theta_ref = plant.params.theta_ref
    G, Gd, tt = g.G.tolist(), g.G_dot.tolist(), g.t.tolist()
    n_samples = plan.samples.size
    name = controller.name
    line = plan.actuator.line(1, plan.sample_period)      # the one actuator of the run
    controller.reset(1, line=line)
    y = np.empty((1, 3))
    computed = np.empty(n_samples)
    applied = np.empty(n_samples)
    at_samples = np.empty((n_samples, 2))
    durations = np.empty(n_samples)
    prepares = type(controller).prepare is not Controller.prepare
    prep = np.zeros(n_samples if prepares else 0)
    clock = time.perf_counter
    call = controller.command

    def command(j, k, th, thd, q, u_prev, a):
        at_samples[j, 0], at_samples[j, 1] = th, thd
        # C_L is measured while the previous applied command is still held: the added mass feels
        # the acceleration the actuator applies now (D a; a = u_prev without a lag).
        line.a[0] = a
        y[0] = (mgk_terms(c, th, thd, q, a, G[k], Gd[k], math).cl, th, thd)
        y[0] += noise[j]
        start = clock()
        u_new = call(tt[k], y)
        durations[j] = clock() - start
        u = float(u_new[0])
        if not (abs(u) <= U_LIMIT and abs(th - theta_ref) <= THETA_LIMIT and math.isfinite(q)):
            raise _diverged(name, tt[k], f"u = {u:.3g} rad/s^2, theta = {th:.3g} rad, q = {q:.3g} "
                            f"(sample {j + 1} of {n_samples})")
        u_app = float(line.push(u_new)[0])      # the actuator: delayed, rate-limited, saturated
        computed[j], applied[j] = u, u_app
        if prepares:
            start = clock()
            controller.prepare()
            prep[j] = clock() - start
        return u_app, th, thd, q

    run = rk4_sampled(plant, g, tuple(float(v) for v in x0), plan.samples.tolist(), command,
                      keep=plan.keep, diverged=lambda t, why: _diverged(name, t, why),
                      actuator_tau=plan.actuator.actuator_tau)
    controller.prepare_durations_ = prep if prepares else None
    return run, durations, applied, line.saturated, line.rate_limited, at_samples


# ---- many runs -------------------------------------------------------------------------
@dataclass
class BatchResult:
    """Many closed-loop runs of one case, one row per run (seed).

    Attributes
    ----------
    t, t_star : ndarray, shape (N + 1,)
        Time [s] and convective time [chords].
    theta, theta_dot, q, u, cl, alpha_eff : ndarray, shape (M, N + 1)
        As in :class:`~gustctl.trajectory.Trajectory`, per run.
    cost : ndarray, shape (M,)
        ``J`` [s] per run.
    seeds : ndarray, shape (M,)
    diverged : ndarray of bool, shape (M,)
        Runs flagged as diverged (``on_divergence="flag"``); their rows are NaN from the
        divergence on and their cost is NaN.
    cl_ref : float
    meta : dict
    grid : TimeGrid
        The caller's grid the runs are recorded on (gust averages of the integrated plant).
    plant : Plant
        The plant the runs integrated (the truth when one was given).
    t_samples : ndarray, shape (S,) or None
        Sample instants [s] of a sampled batch.
    u_samples : ndarray, shape (M, S) or None
        Command applied from each sample instant, per run [rad/s^2] (held to the next).
    x_samples : ndarray, shape (M, S, 2) or None
        ``[theta, theta_dot]`` [rad, rad/s] at each sample instant, per run (the true state).
    timing : dict or None
        Wall time of one call of the vectorised ``command()`` (all ``M`` runs at once):
        ``command_median_s``, ``command_max_s`` [s], ``samples`` (calls), ``runs``.
    a : ndarray, shape (M, N + 1) or None
        The pitch acceleration the wing felt [rad/s^2] with an actuator lag (``u`` is the
        command); ``None`` without one.
    """

    t: np.ndarray
    t_star: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    q: np.ndarray
    u: np.ndarray
    cl: np.ndarray
    alpha_eff: np.ndarray
    cost: np.ndarray
    seeds: np.ndarray
    diverged: np.ndarray
    cl_ref: float
    meta: dict[str, Any] = field(default_factory=dict)
    grid: TimeGrid | None = None
    plant: Plant | None = None
    t_samples: np.ndarray | None = None
    u_samples: np.ndarray | None = None
    timing: dict[str, Any] | None = None
    x_samples: np.ndarray | None = None
    a: np.ndarray | None = None

    @property
    def n_runs(self) -> int:
        """Number of runs ``M``."""
        return int(self.seeds.size)

    def lift_rms(self) -> np.ndarray:
        """RMS of ``C_L - C_L,ref`` over the grid, per run."""
        return np.sqrt(np.mean((self.cl - self.cl_ref) ** 2, axis=1))

    def trajectory(self, i: int, plant: Plant | None = None) -> Trajectory:
        """Run ``i`` as a :class:`~gustctl.trajectory.Trajectory`, on the batch's own grid.

        ``plant`` defaults to the batch's; a diverged run is refused (``ValueError``).
        """
        i = check_integer("i", i, ge=-self.n_runs, le=self.n_runs - 1)
        plant = plant if plant is not None else self.plant
        if plant is None or self.grid is None:
            raise ValueError("this BatchResult has no plant or grid; pass plant= ")
        if self.diverged[i]:
            raise ValueError(f"run {i} (seed {int(self.seeds[i])}) diverged; it has no trajectory")
        x = np.column_stack([self.theta[i], self.theta_dot[i], self.q[i]])
        run = RK4Result(x, self.u[i].copy(), self.cl[i].copy(), self.alpha_eff[i].copy(),
                        float(self.cost[i]), a=None if self.a is None else self.a[i].copy())
        meta = {k: v for k, v in self.meta.items() if k in ("controller", "sensors", "actuator", "truth")}
        meta["sensors"] = {**meta["sensors"], "seed": int(self.seeds[i])}
        samples = ({} if self.t_samples is None
                   else {"t_samples": self.t_samples.copy(), "u_samples": self.u_samples[i].copy(),
                         **({} if self.x_samples is None else {"x_samples": self.x_samples[i].copy()})})
        return make_trajectory(plant, self.grid, run, meta, timing=self.timing, **samples)

    def __repr__(self) -> str:
        ctrl = self.meta.get("controller", {}).get("spec", "?")
        mode = self.meta.get("sensors", {}).get("mode", "?")
        ok = self.cost[~self.diverged]
        cost = (f"J {np.mean(ok):.4g} s (min {np.min(ok):.4g}, max {np.max(ok):.4g})" if ok.size
                else "no finite J")
        return (f"BatchResult({self.n_runs} runs x {self.t.size} nodes on [{self.t[0]:g}, {self.t[-1]:g}] s, "
                f"controller {ctrl!r}, {mode}, {cost}, {int(self.diverged.sum())} diverged)")


def simulate_batch(plant: Plant, controller: Controller | str, seeds: Sequence[int] | int,
                   grid: TimeGrid | None = None, *, n_steps: int = DEFAULT_STEPS,
                   sensors: Sensors | None = None, actuator: Actuator | None = None,
                   truth: Plant | None = None, x0: Sequence[float] | None = None,
                   substeps: int | None = None, on_divergence: str = "raise") -> BatchResult:
    """Many noisy closed-loop runs of one case at once, one per seed, vectorised across runs.

    Parameters
    ----------
    plant : Plant
        The design model (see :func:`simulate_closed_loop`).
    controller : Controller or str
        Its law must handle ``n_runs`` rows at once (the :class:`Controller` contract).
    seeds : sequence of int, or int
        One seed per run (an int ``M`` means ``range(M)``). ``sensors.seed`` is ignored. Runs
        times integration steps may not exceed :data:`MAX_BATCH_NODES` (``ValueError``).
    grid, n_steps, sensors, actuator, truth, x0, substeps
        As in :func:`simulate_closed_loop`. A batch is always sampled (default
        :data:`~gustctl.sensors.DEFAULT_SAMPLE_RATE`); ``"continuous"`` is refused.
    on_divergence : {"raise", "flag"}
        ``"raise"``: :class:`ClosedLoopDiverged` naming the runs. ``"flag"``: the runs are
        marked in ``diverged`` and stop (NaN rows from then on); the others go on.

    Returns
    -------
    BatchResult
        With the applied commands per sample (``t_samples``, ``u_samples``) and ``timing`` of
        the vectorised command calls.
    """
    check_choice("on_divergence", on_divergence, ("raise", "flag"))
    if np.ndim(seeds) == 0:
        seeds = np.arange(check_integer("seeds", seeds, ge=1, le=MAX_STEPS))
    else:
        seeds = np.array([check_integer("seed", s, ge=0) for s in np.ravel(seeds)], dtype=int)
    M = int(seeds.size)
    if M < 1:
        raise ValueError("seeds must hold at least one seed")
    controller = make_controller(controller)
    grid = grid if grid is not None else time_grid(plant, n_steps)
    sensors = sensors if sensors is not None else Sensors()
    actuator = _check_actuator(actuator)
    plan = _plan_run(plant, controller, grid, sensors, actuator, _check_substeps(substeps), batch=True,
                     truth=truth)
    run_plant = plan.run_plant
    g = plan.grid
    if M * (g.n_steps + 1) > MAX_BATCH_NODES:
        raise ValueError(f"{M} runs x {g.n_steps} integration steps is more than the batch cap of "
                         f"{MAX_BATCH_NODES:.0e} run-steps (memory); use at most "
                         f"{max(1, MAX_BATCH_NODES // (g.n_steps + 1))} seeds per batch")
    c = run_plant.coefficients
    x_init = run_plant.reference_state if x0 is None else check_state(x0)
    alive = np.ones(M, bool)
    dead_from = np.full(M, grid.n_steps + 1)
    theta_ref = run_plant.params.theta_ref
    G, Gd, tt = g.G.tolist(), g.G_dot.tolist(), g.t.tolist()
    name = controller.name
    open_loop = plan.mode == "open-loop"
    if open_loop:
        u_computed = controller.plan()                # open loop: integrated on the caller's grid
        u_plan = actuator.apply_schedule(u_computed, plan.run_grid.dt).tolist()
        samples = plan.samples
    else:
        samples = plan.samples
        noise = np.stack([sensors.noise(samples.size, int(sd)) for sd in seeds], axis=1)
        line = actuator.line(M, plan.sample_period)      # the one actuator of the runs
        controller.reset(M, seeds=seeds, line=line)
        u_computed = np.zeros((samples.size, M))
        u_applied = np.zeros((samples.size, M))
        at_samples = np.zeros((samples.size, M, 2))
    durations = np.zeros(samples.size)
    prepares = not open_loop and type(controller).prepare is not Controller.prepare
    prep = np.zeros(samples.size if prepares else 0)
    clock = time.perf_counter
    y = np.empty((M, 3))

    def flag(bad: np.ndarray, k: int, t: float) -> None:
        if on_divergence == "raise":
            raise _diverged(name, t, f"{int(bad.sum())} of {M} runs (first: seed {int(seeds[bad][0])})",
                            np.flatnonzero(bad))
        alive[bad] = False
        dead_from[bad] = np.minimum(dead_from[bad], int(np.searchsorted(plan.out, k)))

    def command(j, k, th, thd, q, u_prev, a):
        if open_loop:
            start = clock()
            u = np.full(M, u_plan[j])
            durations[j] = clock() - start
        else:
            line.a[:] = a
            y[:, 0] = mgk_terms(c, th, thd, q, a, G[k], Gd[k], np).cl
            y[:, 1], y[:, 2] = th, thd
            y[:] += noise[j]
            start = clock()
            u = controller.command(tt[k], y)
            durations[j] = clock() - start
        bad = alive & ~((np.abs(u) <= U_LIMIT) & (np.abs(th - theta_ref) <= THETA_LIMIT)
                        & np.isfinite(q) & np.isfinite(thd))
        if bad.any():
            flag(bad, k, tt[k])
            th, thd, q = (np.where(bad, x_init[m], v) for m, v in enumerate((th, thd, q)))
        if not open_loop:
            at_samples[j, :, 0], at_samples[j, :, 1] = th, thd
            u_computed[j] = u
            u = np.where(alive, line.push(u), 0.0)     # the actuator: delayed, rate-limited, saturated
            u_applied[j] = u
            if prepares:
                start = clock()
                controller.prepare()
                prep[j] = clock() - start
        return np.where(alive, u, 0.0), th, thd, q

    start_state = tuple(np.full(M, v) for v in x_init)
    with np.errstate(over="ignore", invalid="ignore"):     # runs that blow up are flagged by command
        run = rk4_sampled(run_plant, g, start_state, samples.tolist(), command, xp=np, keep=plan.keep,
                          check=False, actuator_tau=actuator.actuator_tau)
    out = {"theta": run.x[:, :, 0].T, "theta_dot": run.x[:, :, 1].T, "q": run.x[:, :, 2].T,
           "u": run.u.T, "cl": run.cl.T, "alpha_eff": run.alpha_eff.T,
           "a": None if run.a is None else run.a.T}
    controller.prepare_durations_ = prep if prepares else None
    cost = np.array(run.cost, dtype=float)
    # A run that blew up after its last sample: non-finite, or q out of range.
    q = out["q"]
    with np.errstate(invalid="ignore"):
        sane = (np.isfinite(run.x).all(axis=2).T & np.isfinite(out["cl"])
                & (q >= Q_LIMITS[0]) & (q <= Q_LIMITS[1]))
    late = alive & ~(sane.all(axis=1) & np.isfinite(cost))
    if late.any():
        first = np.where(sane[late].all(axis=1), grid.n_steps, np.argmin(sane[late], axis=1))
        flag(late, int(plan.out[int(np.min(first))]), float(grid.t[int(np.min(first))]))
        dead_from[late] = np.minimum(dead_from[late], first)
    diverged = ~alive
    if diverged.any():
        cols = np.arange(grid.n_steps + 1)
        for arr in out.values():
            if arr is not None:
                arr[cols[None, :] >= dead_from[:, None]] = np.nan
        cost[diverged] = np.nan
    meta = {**run_meta(run_plant, grid), **_run_info(plant, plan, controller),
            "actuator": (_actuator_meta(plan, _n_cut(u_computed, actuator.u_max),
                                        _n_rate_limited(u_computed, np.asarray(u_plan), actuator)) if open_loop
                         else _actuator_meta(plan, line.saturated, line.rate_limited))}
    extra = {} if open_loop else {"t_samples": plan.instants.copy(), "u_samples": u_applied.T.copy(),
                                  "x_samples": np.swapaxes(at_samples, 0, 1).copy()}
    return BatchResult(grid.t.copy(), run_plant.t_star(grid.t), cost=cost, seeds=seeds, diverged=diverged,
                       cl_ref=run_plant.cl_ref, meta=meta, grid=plan.run_grid, plant=run_plant,
                       timing=_timing(durations, controller, plan.sample_period, runs=M), **extra, **out)


# ---- gain sweep ------------------------------------------------------------------------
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
