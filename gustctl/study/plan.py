"""Planning a study: the tasks to compute and the rows to score.

Every physical case (gust ratio, width, pitch axis, profile) needs its optimum
(``J*``, computed once and shared by every controller scored against it) and its
uncontrolled run (``J0``); every (case, controller, sensors, seed) needs one
closed-loop run. All tasks are independent, so they run in any order on any
executor, and each result is a pure function of its task: the serial, process
pool and Dask runs give identical numbers.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from .. import __version__
from .spec import Study, StudyCase

__all__ = ["Task", "ScoreRow", "plan_tasks", "CACHE_SCHEMA", "TASK_KINDS"]

#: Part of every task key: bump it whenever a change to the numerics (grid, integrator,
#: solvers, controllers) changes what a task computes, so that old caches are not reused.
CACHE_SCHEMA = 3

#: Task kinds, in the order they are run: optimum solves first (the slowest).
TASK_KINDS = ("optimal", "controller", "none")


@dataclass(frozen=True)
class Task:
    """One unit of work: ``kind`` is one of :data:`TASK_KINDS`.

    ``payload`` is plain data (picklable, JSON-able) that fully determines the result.
    """

    kind: str
    payload: dict[str, Any]

    @cached_property
    def key(self) -> str:
        """Content hash of the task (16 hex digits): the name of its stored trajectory."""
        blob = json.dumps({"schema": CACHE_SCHEMA, "version": __version__, "kind": self.kind,
                           **self.payload}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class ScoreRow:
    """One row to score: a case, a controller label and the keys of the three tasks it needs."""

    case: StudyCase
    controller: str
    spec: str
    task: str
    optimum: str
    baseline: str

    @property
    def is_reference(self) -> bool:
        """The uncontrolled run or the optimum (no sensors)."""
        return self.controller in ("none", "optimal")


def _plant_payload(study: Study, case: StudyCase) -> dict[str, Any]:
    return {"preset": study.preset, "overrides": study.overrides, "steps": study.steps,
            "gust_ratio": case.gust_ratio, "gust_width_chords": case.gust_width,
            "pitch_axis_chords": case.pitch_axis, "gust": case.gust}


def _sensor_payload(case: StudyCase) -> dict[str, Any]:
    return {"noise_cl": case.noise_cl, "noise_theta": case.noise_theta, "noise_theta_dot": case.noise_theta_dot,
            "sample_rate": case.sample_rate, "seed": case.seed}


def plan_tasks(study: Study) -> tuple[list[Task], list[ScoreRow]]:
    """Tasks to compute and the rows to score.

    Returns
    -------
    tasks : list of Task
        Unique tasks, in :data:`TASK_KINDS` order.
    rows : list of ScoreRow
        One per (case, controller, seed), the references once per case and group.
    """
    tasks: dict[str, Task] = {}
    rows: list[ScoreRow] = []

    def add(task: Task) -> str:
        return tasks.setdefault(task.key, task).key

    references_listed: set[tuple] = set()
    plants: dict[tuple, tuple[dict[str, Any], str, str]] = {}
    for case in study.cases:
        if case.plant_key not in plants:
            plant = _plant_payload(study, case)
            plants[case.plant_key] = (plant, add(Task("optimal", {**plant, "optimal": study.optimal})),
                                      add(Task("none", plant)))
        plant, k_opt, k_none = plants[case.plant_key]
        if (case.group, case.plant_key) not in references_listed:
            references_listed.add((case.group, case.plant_key))
            rows.append(ScoreRow(case, "none", "none", k_none, k_opt, k_none))
            rows.append(ScoreRow(case, "optimal", f"optimal:method={study.optimal['method']}", k_opt, k_opt,
                                 k_none))
        for label in case.controllers:
            c = study.controller(label)
            k = add(Task("controller", {**plant, "controller": c.name, "settings": c.settings,
                                        "sensors": _sensor_payload(case)}))
            rows.append(ScoreRow(case, label, c.spec, k, k_opt, k_none))
    order = {kind: i for i, kind in enumerate(TASK_KINDS)}
    return sorted(tasks.values(), key=lambda t: order[t.kind]), rows
