"""Planning a study: the tasks to compute and the rows to score.

Every physical case (gust ratio, width, pitch axis, profile realisation) needs its
optimum (``J*``, computed once on the design model and shared by every controller and
truth scored against it); every plant that flies (the case's design model, or a
``truth`` of it) its uncontrolled run (``J0``); every (case, truth, controller, hardware,
seed) one closed-loop run; every (case, truth, the hardware's constraints) with feedback runs
its frontier. A truth plant (``docs/problem.md``, "Hardware and model mismatch") is the
design plant's gust and time window with the payload's ``truth`` parameters; the
controller is designed on the design model, and the run, the uncontrolled run, the
matched bound and the frontier integrate the truth. Each task's result is a pure function of its task: the serial, process
pool and Dask runs give identical numbers.

The yardsticks, and the problem each solves (``docs/problem.md``, "The optimal-control
problem" and "The family of problems a bound needs"):

``optimal``
    The paper's problem: fixed terminal state, no actuator bound, ``u`` piecewise linear
    (the continuous-time optimum), on the design model. Its cost is ``J*`` of
    ``cost_ratio_paper``; the paper's figures draw it.
``requirement``
    The yardstick of every controller of a case and hardware: the optimum on the plant that
    flies (its truth, its gust realisation), through the same actuator (the fields of the hardware
    that constrain an optimum, :data:`gustctl.hardware.OPTIMUM_FIELDS`: the sample rate, ``u_max``,
    ``u_rate_max``, ``actuator_tau``; ``u`` held over each sample, piecewise linear in continuous
    mode), subject to the case's
    requirement (the terminal box and the envelope, :class:`~gustctl.requirement.Requirement`).
    A run that meets the requirement is a feasible point of this problem, so ``gap = J /
    requirement_bound >= 1`` for it, and every row of the case and hardware divides by the same
    number. It does not depend on the sensors (one task for all noise levels) nor on the delay
    (which moves when a command acts, not which held commands the actuator can apply: the
    problem without it is a relaxation, so still a bound). Solved with a relative tolerance of
    :data:`YARDSTICK_RTOL` on ``J`` (the stopping test alone leaves up to 1e-6 of ``J``).
    Its trajectory is the ``optimal`` row of the case and hardware. The requirement is judged at
    its resolution (:meth:`~gustctl.requirement.Requirement.at_resolution`), so the yardstick's
    terminal box and envelope are the requirement's widened by it: every run judged to meet the
    requirement is a feasible point.

    *Every yardstick resolved.* The task also solves the same problem on its grid with every step
    halved, and again while that moves ``J`` by more than :data:`RESOLVE_TOL`
    (``compute._resolve``): ``requirement_bound`` is the study grid's value when one halving moves
    it by at most that (the exact bound of the runs, which share its grid), else the value on the
    grid that resolves it, with its relative error estimate (``requirement_bound_error``) and the
    study grid's absolute error (``discretisation_floor``). A row whose ``J`` is within 100 times
    that floor is not resolved either (``resolved`` false): its own ``J`` is as uncertain.
``frontier``
    The tolerance family ``|theta(tf) - theta_ref| <= eps_theta`` (``theta_dot(tf)`` free)
    through the run's actuator (as ``requirement``), ``eps_theta``
    from 0 to the free end's error (:data:`FRONTIER_POINTS` points, log-spaced).
``bound``
    The end-state bound of one run (a diagnostic: ``end_state_gap``), on the plant the run
    flew (its truth): through the same actuator (as ``requirement``), and as terminal target the state the
    run ended in. The run's own command is feasible for it, so a
    noise-free or noisy run never has a lower ``J`` (``end_state_gap >= 1``). Its task
    is made from the finished run (:func:`bound_task`), so it runs in a second phase:
    its key hashes the end state, and a re-run whose run is cached finds its bound cached
    too. (Computing it inside the run's task would tie the solve to the run's worker and
    rerun both whenever either changes.) A continuous-mode run is bounded by the
    piecewise-linear optimum on the run's grid, which bounds it up to the discretisation
    error of the two representations.

The runs are independent of each other, so phase one runs in any order on any executor.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from .. import __version__
from ..hardware import Hardware
from .identity import task_code
from .spec import Study, StudyCase

__all__ = ["Task", "ScoreRow", "plan_tasks", "bound_task", "requirement_task", "CACHE_SCHEMA", "TASK_KINDS", "FRONTIER_POINTS",
           "YARDSTICK_RTOL", "RESOLVE_TOL", "MAX_REFINEMENTS", "MAX_RESOLVE_STEPS"]

#: Part of every task key: bump it whenever a change to the numerics (grid, integrator,
#: solvers, controllers) changes what a task computes, so that old caches are not reused.
CACHE_SCHEMA = 8

#: Task kinds, in the order they are run: optimum solves first (the slowest); ``bound``
#: tasks are made from finished runs (:func:`bound_task`) and run after them.
TASK_KINDS = ("optimal", "requirement", "frontier", "controller", "none", "bound")

#: Relative tolerance on ``J`` of the requirement optimum (Newton's ``rtol``): the yardstick
#: every row divides by must not be above the optimum by more than the gap's own slack.
YARDSTICK_RTOL = 1e-10

#: Points of a frontier: ``eps_theta = 0``, then log-spaced up to the free end's error.
FRONTIER_POINTS = 8

#: A yardstick is resolved when halving every step of its grid moves it by at most this,
#: relative (module notes): a gap is then known to 1 %.
RESOLVE_TOL = 0.01

#: Most halvings of a yardstick's grid, and most steps of the finest grid, when resolving it.
MAX_REFINEMENTS = 6
MAX_RESOLVE_STEPS = 262_144


@dataclass(frozen=True)
class Task:
    """One unit of work: ``kind`` is one of :data:`TASK_KINDS`.

    ``payload`` is plain data (picklable, JSON-able) that fully determines the result.
    """

    kind: str
    payload: dict[str, Any]

    @cached_property
    def key(self) -> str:
        """Content hash of the task (16 hex digits): the name of its stored trajectory.

        Payload entries whose name starts with ``_`` are hints (a solver's starting point):
        they change how fast a result is found, not what it is, and stay out of the key. The
        identity of the code that computes the task (:func:`.identity.task_code`: gustctl's
        source, a plugin's code) is in it, so an edited law is recomputed.
        """
        blob = json.dumps({"schema": CACHE_SCHEMA, "version": __version__, "kind": self.kind,
                           "code": task_code(self.kind, self.payload),
                           **{k: v for k, v in self.payload.items() if not k.startswith("_")}},
                          sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class ScoreRow:
    """One row to score: a case, a controller label and the keys of the tasks it needs.

    ``task`` is the row's own trajectory, ``optimum`` the paper's optimum ``J*``, ``baseline``
    the uncontrolled run, ``yardstick`` the requirement optimum of its case and hardware (None
    for the uncontrolled wing and the paper's optimum of a case without feedback rows).
    """

    case: StudyCase
    controller: str
    spec: str
    task: str
    optimum: str
    baseline: str
    frontier: str | None = None
    yardstick: str | None = None

    @property
    def is_reference(self) -> bool:
        """The uncontrolled run or an optimum (not ranked)."""
        return self.controller in ("none", "optimal")

    @property
    def has_hardware(self) -> bool:
        """Whether the row flew the case's hardware: a controller, or the requirement optimum
        through that actuator (not the uncontrolled wing, nor the paper's optimum)."""
        return self.controller != "none" and not (self.controller == "optimal" and self.yardstick is None)


def _design_payload(study: Study, case: StudyCase) -> dict[str, Any]:
    """What fixes the design plant and its grid (the gust as realised for the case's seed)."""
    return {"preset": study.preset, "overrides": study.overrides, "steps": study.steps,
            "gust_ratio": case.gust_ratio, "gust_width_chords": case.gust_width,
            "pitch_axis_chords": case.pitch_axis, "gust": case.realised_gust}


def _plant_payload(study: Study, case: StudyCase) -> dict[str, Any]:
    """The design plant and the truth that flies (``{}``: the design model itself)."""
    return {**_design_payload(study, case), "truth": case.truth_overrides}


def _optimum_hardware(hardware: Hardware) -> dict[str, Any]:
    """What of the hardware constrains an optimum (:meth:`~gustctl.hardware.Hardware.optimum_part`):
    the sample rate and the actuator's bound, rate limit and lag, as a payload."""
    return hardware.optimum_part().to_dict()


def requirement_task(plant: dict[str, Any], case: StudyCase, optimal: dict[str, Any]) -> Task:
    """The requirement optimum of a case and hardware (module notes), on the plant payload ``plant``."""
    return Task("requirement", {**plant, "optimal": optimal, "hardware": _optimum_hardware(case.hardware),
                                "requirement": case.requirement.to_dict(), "rtol": YARDSTICK_RTOL})


def _plant_of(payload: dict[str, Any]) -> dict[str, Any]:
    keys = ("preset", "overrides", "steps", "gust_ratio", "gust_width_chords", "pitch_axis_chords", "gust", "truth")
    return {k: payload[k] for k in keys}


def bound_task(run: Task, trajectory: Any, optimal: dict[str, Any]) -> Task:
    """The end-state bound of a finished controller run (module notes).

    ``trajectory`` is the run's; its end state ``[theta(tf) - theta_ref, theta_dot(tf)]``
    is the bound's target, and its applied command the solver's start (a hint: that
    command is feasible, so Newton needs a step or two). ``optimal`` holds the study's
    solver settings. The delay is left out: it moves when a command acts, not which held
    commands the actuator can apply, so the bound is the same.
    """
    if run.kind != "controller":
        raise ValueError(f"a bound is made from a controller run, not a {run.kind!r} task")
    d_theta, omega = (float(v) for v in trajectory.terminal_error)
    start = trajectory.u_samples if trajectory.t_samples is not None else trajectory.u
    return Task("bound", {**_plant_of(run.payload), "optimal": optimal,
                          "hardware": _optimum_hardware(Hardware.from_dict(run.payload["hardware"])),
                          "target": [d_theta, omega], "_u0": [float(v) for v in start]})


def plan_tasks(study: Study) -> tuple[list[Task], list[ScoreRow]]:
    """Tasks to compute and the rows to score.

    Returns
    -------
    tasks : list of Task
        Unique tasks, in :data:`TASK_KINDS` order.
    rows : list of ScoreRow
        One per (case, controller, hardware, seed), the references once per case, truth, gust
        realisation and group.
        Bound tasks are not among them: they are made from the finished runs (:func:`bound_task`).
    """
    tasks: dict[str, Task] = {}
    rows: list[ScoreRow] = []

    def add(task: Task) -> str:
        return tasks.setdefault(task.key, task).key

    references_listed: set[tuple] = set()
    plants: dict[tuple, tuple[dict[str, Any], str, str]] = {}
    frontiers: dict[tuple, str] = {}
    spec_opt = f"optimal:method={study.optimal['method']}"
    for case in study.cases:
        if case.plant_key not in plants:
            plant = _plant_payload(study, case)
            k_design = add(Task("optimal", {**_design_payload(study, case), "optimal": study.optimal}))
            plants[case.plant_key] = (plant, k_design, add(Task("none", plant)))
        plant, k_opt, k_none = plants[case.plant_key]
        if (case.group, case.plant_key) not in references_listed:
            references_listed.add((case.group, case.plant_key))
            rows.append(ScoreRow(case, "none", "none", k_none, k_opt, k_none))
            if not case.controllers:              # no feedback to measure: the paper's optimum
                rows.append(ScoreRow(case, "optimal", spec_opt, k_opt, k_opt, k_none))
        k_front = k_req = None
        if case.controllers:
            k_req = add(requirement_task(plant, case, study.optimal))
            ident = (case.group, case.plant_key, case.hardware, case.requirement.key)
            if ident not in references_listed:     # the yardstick's own row, once per case and hardware
                references_listed.add(ident)
                rows.append(ScoreRow(case, "optimal", f"optimal:{case.requirement.spec()}", k_req,
                                     k_opt, k_none, yardstick=k_req))
            fkey = (case.plant_key, case.hardware.optimum_part())
            if fkey not in frontiers:
                frontiers[fkey] = add(Task("frontier", {**plant, "optimal": study.optimal,
                                                        "hardware": _optimum_hardware(case.hardware),
                                                        "points": FRONTIER_POINTS}))
            k_front = frontiers[fkey]
        for label in case.controllers:
            c = study.controller(label)
            k = add(Task("controller", {**plant, "controller": c.name, "settings": c.settings,
                                        "hardware": case.hardware.to_dict(), "seed": case.seed}))
            rows.append(ScoreRow(case, label, c.spec, k, k_opt, k_none, k_front, yardstick=k_req))
    order = {kind: i for i, kind in enumerate(TASK_KINDS)}
    return sorted(tasks.values(), key=lambda t: order[t.kind]), rows
