"""The closed loop: sensors, a controller, an actuator and the mGK plant.

A controller (:class:`gustctl.controllers.Controller`) sees only the time and the sensor
measurements ``y = [C_L, theta, theta_dot]`` (lift from a balance, pitch angle and rate from
encoders), never the gust or the true state. The hardware (:mod:`gustctl.sensors`) is explicit
and the same for every controller of a case. How a run goes is decided in one place,
:func:`loop_mode`, from the controller's class and the hardware:

* **sampled** (the default, :data:`~gustctl.sensors.DEFAULT_SAMPLE_RATE` = 1000 Hz when no rate
  is given): at the sample instants ``t0 + k T`` (``T = 1 / sample_rate``, independent of the
  grid) the sensors are read while the previous command is still held, so the measured ``C_L``
  contains its added-mass term ``D a``; seeded Gaussian noise is added; the controller's
  command goes through the :class:`~gustctl.sensors.ActuatorLine` (delayed ``delay_samples``,
  rate-limited, saturated at ``u_max``; zero before) and is held until the next sample; then the
  controller may do work off the sample path (:meth:`~gustctl.controllers.Controller.prepare`)
  and the plant is integrated over the sample (:class:`gustctl.simulation.HeldRun`). One loop,
  :func:`_run_sampled`, runs ``M`` runs at once: a single run is ``M = 1``, a batch
  (:func:`simulate_batch`) one run per seed, so a batch row equals the single run with its seed.
* **continuous** (asked for by name, ``Sensors(sample_rate="continuous")``: noise-free, no
  delay, rate limit or lag, one run, and only for controllers that ``supports_continuous``):
  the law is evaluated at every Runge-Kutta stage (:func:`gustctl.simulation.rk4_run`) and
  closes the added-mass algebraic loop exactly (saturated at ``u_max``). High gains make the
  loop stiff (at ``x_C = 0.5c``, ``K = 1000`` puts a closed-loop pole near ``-1900 /s``, beyond
  RK4's stability limit at ``h = 4 ms``), so the step is sub-divided automatically until
  ``h |lambda| <= 1`` for the fastest closed-loop eigenvalue the controller reports
  (:meth:`~gustctl.controllers.Controller.closed_loop_rate`).
* **open loop** (the controller has a plan, e.g. ``optimal``): the plan, saturated at ``u_max``
  and rate-limited, is played with a zero-order hold on the grid it was designed on, which
  reproduces an optimum exactly. A plan is a schedule made with foreknowledge, so the actuator
  delay does not move it.

A run is checked, then the controller set up (:func:`_set_up`, timed: ``timing["setup_s"]``),
then planned (:func:`_plan_run`: the integration grid) and run. Sample instants are integration
nodes: where the caller's grid has no node there, one is added (so a sample period shorter than
the grid step sub-divides it); the trajectory is recorded on the caller's nodes and, for a
sampled run, the applied command of every sample is stored as arrays of their own
(``Trajectory.t_samples``, ``u_samples``: replaying them, held, reproduces ``C_L``). Every run
reports the wall time of its controller's calls (``Trajectory.timing``, :func:`_timing`). The
sample rate must give one sample period within the horizon, and no run integrates more than
:data:`~gustctl.simulation.MAX_STEPS` steps. One divergence test (:func:`_within_limits`) serves
every mode, at each sample, stage or recorded node.

**Design model and truth.** The controller is set up on ``plant`` (the design model); a run may
integrate another plant, ``truth`` (same gust and task, other model parameters), on the design
plant's time window; an open-loop plan is made on the design model and played on the truth.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .controllers.base import Controller
from .controllers.registry import make_controller
from .errors import ClosedLoopDiverged
from .params import TASK_PARAMETERS
from .plant import Plant, equations_in
from .sensors import DEFAULT_SAMPLE_RATE, Actuator, Sensors, sample_instants
from .simulation import (DEFAULT_STEPS, MAX_STEPS, Q_LIMITS, HeldRun, RK4Result, TimeGrid, check_lag_steps,
                         check_state, compile_on_first_call, lag_substeps, make_trajectory, rk4_run, run_meta, subdivided_nodes,
                         time_grid)
from .trajectory import Trajectory
from .validation import ceil_counts, check_choice, check_integer, check_sample_count

__all__ = ["Sensors", "Actuator", "simulate_closed_loop", "truth_overrides", "simulate_batch", "BatchResult",
           "ClosedLoopDiverged", "loop_mode", "check_limits", "MODES", "U_LIMIT", "THETA_LIMIT", "MAX_BATCH_NODES"]

#: A command beyond this magnitude [rad/s^2] is a divergence (the optimum needs ~10).
U_LIMIT = 1e5
#: A pitch excursion beyond this from theta_ref [rad] is a divergence (the wing has flipped).
THETA_LIMIT = 0.5 * math.pi
#: Most runs x integration nodes of one batch (its arrays take about 80 bytes each).
MAX_BATCH_NODES = 10 ** 7
#: Continuous mode sub-steps RK4 until h * (fastest closed-loop rate) <= this.
STIFF_STEP = 1.0
#: The ways a closed loop runs (:func:`loop_mode`).
MODES = ("open-loop", "continuous", "sampled")


# ---- the mode: decided here, once -------------------------------------------------------
def loop_mode(controller: Controller | type, sensors: Sensors, actuator: Actuator | None = None, *,
              batch: bool = False) -> str:
    """How the closed loop runs ``controller`` on this hardware: one of :data:`MODES`.

    Parameters
    ----------
    controller : Controller or Controller subclass
        Its class attributes decide: ``open_loop`` (a plan), ``supports_continuous``.
    sensors : Sensors
        ``sensors.continuous`` asks for continuous feedback.
    actuator : Actuator, optional
        Default ideal.
    batch : bool
        For :func:`simulate_batch` (always sampled, or a plan).

    Returns
    -------
    str
        ``"open-loop"`` (the controller plays a plan), ``"continuous"`` or ``"sampled"``.

    Raises
    ------
    ValueError
        Naming why the combination cannot run: continuous feedback for a law without it, in a
        batch, or with an actuator that counts samples or lags.
    """
    cls = controller if isinstance(controller, type) else type(controller)
    actuator = actuator if actuator is not None else Actuator()
    if cls.open_loop:
        return "open-loop"
    if not sensors.continuous:
        return "sampled"
    if batch:
        raise ValueError("a batch is sampled: give the sensors a sample rate [Hz], not 'continuous'")
    if not cls.supports_continuous:
        raise ValueError(f"controller {cls.name!r} has no continuous mode; give the sensors a "
                         f"sample rate [Hz] (default {DEFAULT_SAMPLE_RATE:g} Hz)")
    if actuator.delay_samples:
        raise ValueError("delay_samples counts samples: a continuous loop has none; give a sample rate")
    if actuator.u_rate_max is not None:
        raise ValueError("u_rate_max limits the change between samples: a continuous loop has none; "
                         "give a sample rate")
    if actuator.actuator_tau is not None:
        raise ValueError("actuator_tau: the lag is integrated from held commands; a continuous loop "
                         "has none, give a sample rate")
    return "continuous"


# ---- checking, setting up and planning a run -------------------------------------------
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



def _check_run(mode: str, grid: TimeGrid, sensors: Sensors, actuator: Actuator, substeps: int | None) -> None:
    """The size limits of a run, before any design work: the sub-step cap, the sample count
    (the one statement of these limits; a study applies it at load) and the lag's steps."""
    n = grid.n_steps
    if substeps is not None and n * substeps > MAX_STEPS:
        raise ValueError(f"substeps = {substeps} on {n} steps makes {n * substeps} integration steps, "
                         f"more than the cap of {MAX_STEPS}; use substeps <= {max(1, MAX_STEPS // n)}")
    if mode == "sampled":
        check_sample_count("sample_rate", sensors.sample_rate, float(grid.t[-1] - grid.t[0]), n, MAX_STEPS,
                           substeps or 1)
    if actuator.actuator_tau is not None:
        check_lag_steps(actuator.actuator_tau, grid.dt)


def check_limits(controller: Controller | type, grid: TimeGrid, sensors: Sensors | None = None,
                 actuator: Actuator | None = None, substeps: int | None = None) -> None:
    """The size limits a run of ``controller`` on ``grid`` with this hardware must keep, checked
    before anything is set up or integrated: the sub-step cap, the sample count of the sample rate
    (:func:`~gustctl.validation.check_sample_count`) and the lag's steps
    (:func:`~gustctl.simulation.check_lag_steps`). ``ValueError`` whose message starts with the
    name of the value it refuses (``sample_rate``, ``actuator_tau``, ``substeps``), so that a
    command line can name its option."""
    sensors = sensors if sensors is not None else Sensors()
    actuator = _check_actuator(actuator)
    mode = loop_mode(controller, sensors, actuator)
    _check_run(mode, grid, sensors, actuator, _check_substeps(substeps))


def _set_up(controller: Controller, plant: Plant, grid: TimeGrid, sensors: Sensors, actuator: Actuator) -> None:
    """Set ``controller`` up for this case unless it already is, for this plant, grid, sensors and
    actuator (its design, timed by :meth:`~gustctl.controllers.Controller.setup` as
    ``setup_wall_s_``, reported as ``timing["setup_s"]``)."""
    if not (controller.is_setup and controller.plant_ is plant and controller.grid_ is grid
            and controller.sensors_ == sensors and getattr(controller, "actuator_", None) == actuator):
        controller.setup(plant, grid, sensors, actuator)


def _plan_run(plant: Plant, mode: str, grid: TimeGrid, sensors: Sensors, actuator: Actuator,
              substeps: int | None, truth: Plant | None, closed_loop_rate: float | None = None,
              spec: str = "") -> _RunPlan:
    """The integration grid of a run and its sample nodes (``closed_loop_rate`` [1/s]: the
    continuous law's, for its sub-steps)."""
    run_plant = _check_truth(plant, truth)
    run_grid = grid if run_plant is plant else _truth_grid(run_plant, grid)
    t0, tf = float(grid.t[0]), float(grid.t[-1])
    lag = lag_substeps(grid.dt, actuator.actuator_tau)
    if mode == "open-loop":
        fine, out = _internal_grid(run_plant, run_grid, lag)
        return _RunPlan(mode, fine, out, out[:-1], fine.t[out[:-1]], None, sensors, actuator, run_plant, run_grid)
    if mode == "continuous":
        if substeps is None:
            rate = float(closed_loop_rate or 0.0)
            with np.errstate(all="ignore"):     # an overflowing rate is a count beyond the cap
                need = grid.dt * rate / STIFF_STEP - 1e-9
            n_sub = ceil_counts(need, MAX_STEPS, lambda total: (
                f"controller {spec!r} makes the continuous loop stiff (fastest closed-loop rate {rate:.3g} /s): "
                f"RK4 would need {total:.3g} integration steps, more than the cap of {MAX_STEPS}; give "
                f"the sensors a sample rate (e.g. sample_rate = {DEFAULT_SAMPLE_RATE:g} Hz) or lower the gain"))
        else:
            n_sub = substeps
        fine, out = _internal_grid(run_plant, run_grid, n_sub)
        return _RunPlan(mode, fine, out, np.array([0]), np.array([t0]), None, sensors, actuator, run_plant,
                        run_grid)
    period = sensors.sample_period
    # Sample instants exactly t0 + k T, whatever the grid; a sample at tf commands nothing.
    instants = sample_instants(t0, tf, period)
    fine, out = _internal_grid(run_plant, run_grid, np.maximum(1 if substeps is None else substeps, lag), instants)
    pos = np.clip(np.searchsorted(fine.t, instants), 1, fine.n_steps)
    samples = np.where(np.abs(fine.t[pos - 1] - instants) <= np.abs(fine.t[pos] - instants), pos - 1, pos)
    return _RunPlan(mode, fine, out, samples, fine.t[samples], period, sensors, actuator, run_plant, run_grid)


def _start_run(controller: Controller, plant: Plant, grid: TimeGrid | None, n_steps: int, sensors: Sensors | None,
             actuator: Any, substeps: Any, truth: Plant | None, batch: bool) -> tuple[Controller, _RunPlan]:
    """Check, set up and plan a run: the steps every entry point takes, in this order."""
    controller = make_controller(controller)
    grid = grid if grid is not None else time_grid(plant, n_steps)
    sensors = sensors if sensors is not None else Sensors()
    actuator = _check_actuator(actuator)
    substeps = _check_substeps(substeps)
    mode = loop_mode(controller, sensors, actuator, batch=batch)
    _check_run(mode, grid, sensors, actuator, substeps)
    _set_up(controller, plant, grid, sensors, actuator)
    rate = controller.closed_loop_rate() if mode == "continuous" and substeps is None else None
    return controller, _plan_run(plant, mode, grid, sensors, actuator, substeps, truth, rate, controller.spec())


def _check_substeps(substeps: Any) -> int | None:
    return None if substeps is None else check_integer("substeps", substeps, ge=1, le=MAX_STEPS)


def _check_actuator(actuator: Any) -> Actuator:
    if actuator is None:
        return Actuator()
    if not isinstance(actuator, Actuator):
        raise ValueError(f"actuator must be a gustctl.sensors.Actuator, got {type(actuator).__name__}")
    return actuator


def _controller_meta(controller: Controller) -> dict[str, Any]:
    return {"name": controller.name, "settings": controller.get_settings(), "spec": controller.spec(),
            "uses_gust_foreknowledge": controller.uses_gust_foreknowledge}


def _diverged(name: str, t: float, why: str, runs=(0,)) -> ClosedLoopDiverged:
    return ClosedLoopDiverged(f"closed loop with controller {name!r} diverged at t = {t:.6g} s: {why}",
                              t, runs)


@compile_on_first_call
def _within_limits(u, theta, theta_dot, q, theta_ref):
    """The one divergence test of the closed loop (floats or arrays of runs; compiled, as it runs at
    every sample or stage): the command within :data:`U_LIMIT`, the pitch within ``theta_ref +-
    THETA_LIMIT``, the pitch rate finite and ``q`` within :data:`~gustctl.simulation.Q_LIMITS`
    (NaN fails every comparison)."""
    return ((np.abs(u) <= U_LIMIT) & (np.abs(theta - theta_ref) <= THETA_LIMIT) & (np.abs(theta_dot) < math.inf)
            & (q >= Q_LIMITS[0]) & (q <= Q_LIMITS[1]))


def _record_divergence(run: RK4Result, theta_ref: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_within_limits` on every recorded node of ``M`` runs (``x`` (N+1, M, 3)), with the lift
    and the cost finite: which runs diverged, and each one's first bad node (N + 1 if none)."""
    x = run.x
    with np.errstate(invalid="ignore"):
        sane = (_within_limits(run.u, x[..., 0], x[..., 1], x[..., 2], theta_ref) & np.isfinite(run.cl)).T
    n = sane.shape[1]
    first = np.where(sane.all(axis=1), n, np.argmin(sane, axis=1))
    bad = (first < n) | ~np.isfinite(np.asarray(run.cost))
    return bad, np.where(first < n, first, n - 1)


def _timing(durations: Sequence[float], controller: Controller, period: float | None,
            prepare: Sequence[float] | None = None, **extra: Any) -> dict[str, Any]:
    """``timing`` of a run: median, 99th percentile and max wall time of one command call [s],
    calls measured, and ``deadline_misses``: calls that took longer than one sample period
    ``period`` [s] (``None`` when there is no period: continuous feedback, an open-loop plan);
    ``setup_s``, the design's wall time [s]; and the same statistics of the
    :meth:`~gustctl.controllers.Controller.prepare` calls, ``prepare_median_s``,
    ``prepare_mean_s`` (the other core's load per sample), ``prepare_p99_s``, ``prepare_max_s`` [s]
    (``None`` when the controller does not override it)
    and ``prepare_deadline_misses``, preparations longer than ``controller.prepare_budget_s``
    (``None`` without a budget)."""
    d = np.asarray(durations, float)
    stat = lambda f, v: float(f(v)) if v is not None and v.size else None  # noqa: E731
    p99 = lambda v: np.percentile(v, 99)  # noqa: E731
    p = None if prepare is None else np.asarray(prepare, float)
    budget = controller.prepare_budget_s
    return {"command_median_s": stat(np.median, d), "command_p99_s": stat(p99, d),
            "command_max_s": stat(np.max, d), "samples": int(d.size),
            "sample_period_s": period,
            "deadline_misses": None if period is None else int(np.count_nonzero(d > period)),
            "setup_s": getattr(controller, "setup_wall_s_", None),
            "prepare_median_s": stat(np.median, p), "prepare_mean_s": stat(np.mean, p),
            "prepare_p99_s": stat(p99, p), "prepare_max_s": stat(np.max, p),
            "prepare_budget_s": None if p is None else budget,
            "prepare_deadline_misses": None if p is None or budget is None else int(np.count_nonzero(p > budget)),
            **extra}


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


# ---- the three ways a run goes ----------------------------------------------------------
@dataclass
class _Runs:
    """What a loop returns: the record of ``M`` runs on the caller's nodes and the bookkeeping."""

    run: RK4Result                      # x (N+1, M, 3), u, cl, alpha_eff, a (N+1, M), cost (M,)
    durations: np.ndarray               # wall time of each command call [s]
    cut: int                            # commands the bound cut
    limited: int                        # commands the rate limit changed
    diverged: np.ndarray                # (M,) runs flagged as diverged
    dead_from: np.ndarray               # (M,) first caller node of a diverged run's NaN rows
    prepare: np.ndarray | None = None   # wall time of each prepare() call [s], None: not overridden
    t_samples: np.ndarray | None = None
    u_samples: np.ndarray | None = None  # (S, M) applied command from each sample
    x_samples: np.ndarray | None = None  # (S, M, 2) true [theta, theta_dot] at each sample


def _divergence_handler(name: str, seeds: np.ndarray, on_divergence: str):
    """``flag(bad, t, why)``: raise :class:`ClosedLoopDiverged` naming the runs ``bad`` (a mask),
    or, with ``on_divergence="flag"``, return so that the loop marks them."""
    m = seeds.size

    def flag(bad: np.ndarray, t: float, why: str) -> None:
        if on_divergence == "raise":
            runs = np.flatnonzero(bad)
            which = "" if m == 1 else f" in {runs.size} of {m} runs (first: seed {int(seeds[runs[0]])})"
            raise _diverged(name, t, why + which, runs)

    return flag


def _play_plan(controller: Controller, plan: _RunPlan, x0: np.ndarray, flag) -> _Runs:
    """The plan, through the actuator (rate limit and bound), held over each step of the grid it
    was made on: one run (a batch's runs all play the same)."""
    start = time.perf_counter()
    computed = controller.plan()
    applied = plan.actuator.apply_schedule(computed, plan.run_grid.dt)
    # A plan's command time: producing the schedule, shared by its held commands.
    durations = np.full(applied.size, (time.perf_counter() - start) / applied.size)
    run = HeldRun(plan.run_plant, plan.grid, x0[None, :], actuator_tau=plan.actuator.actuator_tau)
    run.play(np.repeat(applied, np.diff(plan.out)))
    rec = run.result(plan.keep)
    bad, first = _record_divergence(rec, plan.run_plant.params.theta_ref)
    if bad.any():
        k = int(first[0])
        flag(bad, float(plan.run_grid.t[k]), f"planned u = {float(rec.u[k, 0]):.3g} rad/s^2, state "
             f"{np.array2string(rec.x[k, 0], precision=4)} at node {k}")
    return _Runs(rec, durations, _n_cut(computed, plan.actuator.u_max),
                 _n_rate_limited(computed, applied, plan.actuator), bad, np.where(bad, first, rec.x.shape[0]))


def _run_continuous(controller: Controller, plan: _RunPlan, x0: np.ndarray) -> _Runs:
    """The law at every RK4 stage (:func:`gustctl.simulation.rk4_run`), saturated; one run."""
    plant, g = plan.run_plant, plan.grid
    c = plant.coefficients
    # Gust averages at the stage times, keyed exactly as rk4_run forms them (t, t + dt/2).
    tt, steps = g.t.tolist(), g.dt.tolist()
    table = dict(zip(tt, zip(g.G.tolist(), g.G_dot.tolist())))
    table.update(zip([a + 0.5 * h for a, h in zip(tt, steps)], zip(g.G_mid.tolist(), g.G_dot_mid.tolist())))
    command = controller.command_continuous
    name, theta_ref = controller.name, plant.params.theta_ref
    equations = equations_in(math)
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
        cl_free = equations(c, th, thd, q, 0.0, G, Gd)[3]
        start = clock()
        u = command(t, cl_free, th, thd)
        durations.append(clock() - start)
        if not _within_limits(u, th, thd, q, theta_ref):
            raise _diverged(name, t, f"u = {u:.3g} rad/s^2, theta = {th:.3g} rad, q = {q:.3g}")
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
    o = plan.out
    rec = RK4Result(run.x[o][:, None, :], run.u[o][:, None], run.cl[o][:, None], run.alpha_eff[o][:, None],
                    np.array([run.cost]))
    return _Runs(rec, np.asarray(durations), cut[0], 0, np.zeros(1, bool), np.array([o.size]))


def _run_sampled(controller: Controller, plan: _RunPlan, x0: np.ndarray, seeds: np.ndarray,
                 on_divergence: str, flag) -> _Runs:
    """The sampled loop, ``M = seeds.size`` runs at once (a single run is ``M = 1``).

    At each sample: the sensors read the true state and the lift with the applied acceleration
    still held, plus each run's noise; the controller commands; :func:`_within_limits` tests every
    run; the actuator line applies the commands; ``controller.prepare()`` runs (only when its class
    overrides it, timed on its own); the runs are integrated to the next sample.
    """
    plant, g, act = plan.run_plant, plan.grid, plan.actuator
    m = seeds.size
    theta_ref = plant.params.theta_ref
    tt = g.t.tolist()
    samples = plan.samples.tolist()
    bounds = [*samples[1:], g.n_steps]
    n_s = len(samples)
    noise = np.stack([plan.sensors.noise(n_s, int(sd)) for sd in seeds], axis=1)      # (S, M, 3)
    line = act.line(m, plan.sample_period)      # the one actuator of the runs
    controller.reset(m, seeds=seeds, line=line)
    prepare = controller.prepare if type(controller).prepare is not Controller.prepare else None
    run = HeldRun(plant, g, np.tile(x0, (m, 1)), actuator_tau=act.actuator_tau)
    state = run.state
    th, thd, q, a = state[:, 0], state[:, 1], state[:, 2], state[:, 3]      # views: the runs now
    alive = np.ones(m, bool)
    dead_at = np.full(m, g.n_steps + 1)          # integration node of each run's divergence
    computed = np.zeros((n_s, m))
    applied = np.zeros((n_s, m))
    at_samples = np.zeros((n_s, m, 2))
    durations = np.empty(n_s)
    prepared = None if prepare is None else np.empty(n_s)
    clock = time.perf_counter
    command = controller.command
    y = np.empty((m, 3))
    all_alive = True
    for j, k in enumerate(samples):
        # C_L is measured while the previous command is still held: the added mass feels the
        # acceleration the actuator applies now (D a; a = the last applied command without a lag).
        line.a[:] = a
        y[:, 0] = run.lift
        y[:, 1:] = state[:, :2]
        y += noise[j]
        start = clock()
        u = command(tt[k], y)
        durations[j] = clock() - start
        ok = _within_limits(u, th, thd, q, theta_ref)
        if not ok.all():
            bad = alive & ~ok
            if bad.any():
                i = int(np.argmax(bad))
                flag(bad, tt[k], f"u = {u[i]:.3g} rad/s^2, theta = {th[i]:.3g} rad, theta_dot = {thd[i]:.3g} "
                                 f"rad/s, q = {q[i]:.3g} (sample {j + 1} of {n_s})")
                alive &= ~bad
                line.live[:] = alive                    # the controller's commands for them are ignored
                all_alive = False
                dead_at[bad] = k
                state[bad, :4] = (*x0, 0.0)             # the run stops; its arrays are NaN from here
        at_samples[j] = state[:, :2]
        computed[j] = u
        u_app = line.push(u)                            # delayed, rate-limited, saturated
        applied[j] = u_app = u_app if all_alive else np.where(alive, u_app, 0.0)
        if prepare is not None:
            start = clock()
            prepare()
            prepared[j] = clock() - start
        run.advance(bounds[j], u_app)
    rec = run.result(plan.keep)
    dead_from = np.searchsorted(plan.out, dead_at)          # caller node of the divergence
    late, first = _record_divergence(rec, theta_ref)        # a run that blew up between samples
    late &= alive
    if late.any():
        k = int(np.min(first[late]))
        flag(late, float(plan.run_grid.t[k]), f"state {np.array2string(rec.x[k, int(np.argmax(late))], precision=4)} "
                                              f"at node {k} (q must stay within {Q_LIMITS})")
        dead_from[late] = np.minimum(dead_from[late], first[late])
        alive &= ~late
    return _Runs(rec, durations, line.saturated, line.rate_limited, ~alive, dead_from, prepared,
                 plan.instants.copy(), applied, at_samples)


def _runs(controller: Controller, plan: _RunPlan, x0: Any, seeds: np.ndarray, on_divergence: str) -> _Runs:
    """``M = seeds.size`` runs of the plan, the way its mode says."""
    x0 = plan.run_plant.reference_state if x0 is None else check_state(x0)
    flag = _divergence_handler(controller.name, seeds, on_divergence)
    if plan.mode == "open-loop":
        one = _play_plan(controller, plan, x0, flag)
        if seeds.size == 1:
            return one
        tile = lambda v: None if v is None else np.repeat(v, seeds.size, axis=1)  # noqa: E731
        r = one.run
        run = RK4Result(tile(r.x), tile(r.u), tile(r.cl), tile(r.alpha_eff), np.repeat(r.cost, seeds.size),
                        a=tile(r.a))
        return _Runs(run, one.durations, one.cut, one.limited, np.repeat(one.diverged, seeds.size),
                     np.repeat(one.dead_from, seeds.size))
    if plan.mode == "continuous":
        return _run_continuous(controller, plan, x0)
    return _run_sampled(controller, plan, x0, seeds, on_divergence, flag)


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
        implement it only; ``ValueError`` otherwise, :func:`loop_mode`).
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
        wall time of the ``command()`` and ``prepare()`` calls (:func:`_timing`).
        ``meta["controller"]``, ``meta["sensors"]``, ``meta["actuator"]`` (and ``meta["truth"]``)
        record the settings.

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
    controller, plan = _start_run(controller, plant, grid, n_steps, sensors, actuator, substeps, truth,
                                  batch=False)
    runs = _runs(controller, plan, x0, np.array([plan.sensors.seed]), "raise")
    r = runs.run
    run = RK4Result(r.x[:, 0], r.u[:, 0], r.cl[:, 0], r.alpha_eff[:, 0], float(r.cost[0]),
                    a=None if r.a is None else r.a[:, 0])
    samples = ({} if runs.t_samples is None else
               {"t_samples": runs.t_samples, "u_samples": runs.u_samples[:, 0], "x_samples": runs.x_samples[:, 0]})
    info = _run_info(plant, plan, controller)
    info["actuator"] = _actuator_meta(plan, runs.cut, runs.limited)
    if meta:
        info.update(meta)
    return make_trajectory(plan.run_plant, plan.run_grid, run, info,
                           timing=_timing(runs.durations, controller, plan.sample_period, runs.prepare), **samples)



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
    """Many noisy closed-loop runs of one case at once, one per seed.

    The loop of :func:`simulate_closed_loop` over ``M`` runs (the same code: a run with seed
    ``s`` equals ``simulate_closed_loop`` with ``Sensors(seed=s)``), integrated by one compiled
    kernel call per sample for all runs.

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
    m = int(seeds.size)
    if m < 1:
        raise ValueError("seeds must hold at least one seed")
    controller, plan = _start_run(controller, plant, grid, n_steps, sensors, actuator, substeps, truth,
                                  batch=True)
    g = plan.grid
    if m * (g.n_steps + 1) > MAX_BATCH_NODES:
        raise ValueError(f"{m} runs x {g.n_steps} integration steps is more than the batch cap of "
                         f"{MAX_BATCH_NODES:.0e} run-steps (memory); use at most "
                         f"{max(1, MAX_BATCH_NODES // (g.n_steps + 1))} seeds per batch")
    runs = _runs(controller, plan, x0, seeds, on_divergence)
    r = runs.run
    out = {"theta": r.x[:, :, 0].T, "theta_dot": r.x[:, :, 1].T, "q": r.x[:, :, 2].T, "u": r.u.T, "cl": r.cl.T,
           "alpha_eff": r.alpha_eff.T, "a": None if r.a is None else r.a.T}
    out = {k: None if v is None else np.ascontiguousarray(v) for k, v in out.items()}
    cost = np.array(r.cost, dtype=float)
    if runs.diverged.any():
        cols = np.arange(plan.run_grid.n_steps + 1)
        for arr in out.values():
            if arr is not None:
                arr[cols[None, :] >= runs.dead_from[:, None]] = np.nan
        cost[runs.diverged] = np.nan
    meta = {**run_meta(plan.run_plant, plan.run_grid), **_run_info(plant, plan, controller),
            "actuator": _actuator_meta(plan, runs.cut, runs.limited)}
    extra = ({} if runs.t_samples is None else
             {"t_samples": runs.t_samples, "u_samples": runs.u_samples.T.copy(),
              "x_samples": np.swapaxes(runs.x_samples, 0, 1).copy()})
    grid = plan.run_grid
    return BatchResult(grid.t.copy(), plan.run_plant.t_star(grid.t), cost=cost, seeds=seeds, diverged=runs.diverged,
                       cl_ref=plan.run_plant.cl_ref, meta=meta, grid=grid, plant=plan.run_plant,
                       timing=_timing(runs.durations, controller, plan.sample_period, runs.prepare, runs=m),
                       **extra, **out)
