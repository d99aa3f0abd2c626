"""Run a study: plan its tasks, compute what the results folder lacks, score, write results.

A run writes one results folder (its format: :mod:`gustctl.study.store`). Each
task's trajectory is stored the moment the task finishes, under a key that hashes
the task's content (model parameters, gust, grid, controller settings, sensors,
seed) and the code that computes it (gustctl's version and source, a plugin's code:
:mod:`.identity`): a re-run recomputes nothing, a changed setting or an edited law
recomputes only the tasks it touches, and a run that was interrupted resumes where it
stopped; ``force`` recomputes everything, ``recompute`` the tasks of some controllers. A
stored trajectory that is damaged, changed or belongs to another task is recomputed, with
a warning. A task that fails (a plugin raising, exiting or killing its worker, a task past
its time limit, a solver not converging) is recorded with its error and the rest of the
study completes. After a complete run the folder holds exactly the current tasks'
trajectories. One run at a time writes a folder; a second one waits. The folder's path is
made absolute before anything runs, so a plugin that changes the working directory moves
nothing.

The report is not written here: :mod:`gustctl.cli.run` runs the study, then the
report (:func:`gustctl.report.write_report`) reads the folder.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, TextIO

from .. import __version__
from ..trajectory import Trajectory
from . import store
from .compute import execute_task
from .executors import EXECUTORS, check_scheduler_address
from .identity import plugin_text, study_identities
from .limits import DEFAULT_TASK_TIMEOUT_S, check_task_timeout
from .plan import ScoreRow, Task, bound_task, plan_tasks
from .progress import Progress
from .scoring import (AVERAGED, METRICS, TIMING_METRICS, BoundBelowRun, aggregate, aggregate_timing, rank_rows,
                      run_timing, score, verdict_tolerance)
from ..hardware import FIELD_NAMES
from .spec import REFERENCE_HARDWARE, TRUTH_PREFIX, Study

__all__ = ["StudyResult", "run_study", "default_out_dir", "iter_failures", "check_recompute"]


@dataclass
class StudyResult:
    """What :func:`run_study` produced.

    Attributes
    ----------
    out_dir : Path
    rows : list of dict
        The score table (one row per case, controller and sensor set-up; seeds aggregated).
    failures : list of dict
        Failed tasks with their error (``numerical`` says whether it was a numerical failure).
    computed, cached : int
        Tasks computed in this run and tasks taken from the results folder.
    recomputed : list of str
        Stored trajectories that were damaged or not their task's, and so were computed again.
    wall_s : float
        The run's wall time [s].
    timing : list of dict
        One per row of ``rows``, in order: the machine's command times and deadline misses
        (:data:`~gustctl.study.scoring.TIMING_METRICS`, means over seeds with ``_std``), the
        columns of ``timing.csv``; kept out of the rows, which the machine does not change.
    """

    out_dir: Path
    rows: list[dict[str, Any]]
    failures: list[dict[str, Any]]
    computed: int
    cached: int
    wall_s: float
    recomputed: list[str] = field(default_factory=list)
    timing: list[dict[str, float]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether every task succeeded."""
        return not self.failures

    @property
    def all_failed_numerically(self) -> bool:
        """Nothing could be scored and every failure was numerical (a solver, a diverged run)."""
        return bool(self.failures) and not self.rows and all(f.get("numerical") for f in self.failures)


def run_study(study: Study, out_dir: str | Path, *, jobs: int | None = None, executor: str = "local",
              scheduler: str | None = None, progress: bool | None = None,
              stream: TextIO | None = None, task_timeout: float | None = None, force: bool = False,
              recompute: Iterable[str] = ()) -> StudyResult:
    """Run a study into ``out_dir`` (created), reusing what the folder already holds.

    Parameters
    ----------
    study : Study
    out_dir : path
    jobs : int, optional
        Worker processes (local pool or LocalCluster workers); default the machine's cores.
        ``1`` with the local executor runs serially in this process.
    executor : {"serial", "local", "dask"}
        See :mod:`gustctl.study.executors`.
    scheduler : str, optional
        Address of an existing Dask scheduler (implies ``executor="dask"``).
    progress : bool, optional
        Progress of each phase (the tasks, then the matched bounds) on ``stream``: a labelled bar on
        a terminal, otherwise a plain line at least every 10 s (:mod:`gustctl.study.progress`);
        ``False``: none. Default on.
    stream : text stream, optional
        Where warnings and the progress bar go (default stderr).
    task_timeout : float, optional
        Time limit of one task [s]: a task still running after it is stopped and recorded as
        failed. Default the study's ``task_timeout``, else :data:`~.limits.DEFAULT_TASK_TIMEOUT_S`.
    force : bool
        Recompute every task, whatever the folder holds.
    recompute : iterable of str
        Controller labels (or ``[[controllers]]`` entry labels, or ``none`` / ``optimal``) whose
        tasks are recomputed (their runs and matched bounds).

    Returns
    -------
    StudyResult

    Raises
    ------
    ValueError
        Bad ``jobs``, ``executor``, ``scheduler``, ``task_timeout`` or ``recompute`` label, an
        unreachable scheduler, or an ``out_dir`` that is not a folder or not a results folder.
    KeyboardInterrupt
        Passed on after the finished tasks are saved; a re-run resumes.
    """
    t_start, load_start = time.perf_counter(), _load_average()
    stream = stream or sys.stderr
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if scheduler:
        check_scheduler_address(scheduler)
        executor = "dask"
    jobs = jobs if jobs is not None else (os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    if task_timeout is None:
        task_timeout = study.task_timeout if study.task_timeout is not None else DEFAULT_TASK_TIMEOUT_S
    task_timeout = check_task_timeout(task_timeout)
    chosen = check_recompute(study, recompute)
    out = store.prepare_folder(out_dir)
    with store.locked(out, stream=stream):
        return _run_locked(study, out, jobs, executor, scheduler, progress, stream, t_start,
                           {"timeout": task_timeout, "force": bool(force), "recompute": chosen,
                            "load_start": load_start})


def check_recompute(study: Study, labels: Iterable[str]) -> set[str]:
    """The controller labels whose tasks ``recompute`` names (an entry's label names all its sweep);
    ``ValueError`` for a label the study does not have."""
    chosen: set[str] = set()
    valid = {c.label for c in study.controllers} | {c.group for c in study.controllers} | {"none", "optimal"}
    for label in labels:
        if label not in valid:
            raise ValueError(f"recompute: no controller labelled {label!r} in study {study.name!r}; "
                             f"labels: {', '.join(sorted(valid))}")
        chosen |= {c.label for c in study.controllers if label in (c.label, c.group)} | (
            {label} if label in ("none", "optimal") else set())
    return chosen


def _forced_keys(rows: list[ScoreRow], labels: set[str]) -> set[str]:
    """Keys of the tasks of these controller labels: their runs (``none``: the uncontrolled runs,
    ``optimal``: the optima)."""
    keys: set[str] = set()
    for row in rows:
        if row.controller in labels:
            keys.add(row.task)
    return keys


def _run_locked(study: Study, out: Path, jobs: int, executor: str, scheduler: str | None,
                progress: bool | None, stream: TextIO, t_start: float, how: dict[str, Any]) -> StudyResult:
    tasks, rows = plan_tasks(study)
    forced = {t.key for t in tasks} if how["force"] else _forced_keys(rows, how["recompute"])
    trajectories: dict[str, Trajectory] = {}        # this run's, never kept beyond it
    recomputed: list[str] = []
    errors: dict[str, dict[str, Any]] = {}
    counts = {"computed": 0, "executor": "serial"}

    def execute(batch: list[Task], label: str) -> None:
        """Take what the folder holds, compute the rest (storing each result as it comes)."""
        todo: list[Task] = []
        for t in batch:
            if t.key in forced:
                todo.append(t)
                continue
            try:
                trajectories[t.key] = store.read_trajectory(out, t.key)
            except FileNotFoundError:
                todo.append(t)
            except store.ResultsFormatError as exc:
                print(f"gustctl: warning: {exc}; computing it again", file=stream)
                recomputed.append(t.key)
                todo.append(t)
        bar = Progress(len(todo), progress, stream, label=label)

        def on_result(task: Task, result: dict[str, Any]) -> None:
            if result["ok"]:
                store.write_trajectory(out, task.key, result["text"])
                trajectories[task.key] = result["trajectory"]
            else:
                error = " ".join(str(result["error"]).split())
                plugin = plugin_text(task.kind, task.payload)
                if plugin and plugin not in error:
                    error = f"{error} [{plugin}]"
                errors[task.key] = {"task": task.key, "kind": task.kind, "error": error,
                                    "numerical": bool(result.get("numerical")),
                                    "traceback": result.get("traceback", "")}
            bar.update(result["ok"])

        name = executor
        if executor == "local" and (jobs == 1 or len(todo) == 1):
            name = "serial"
        try:
            if todo:
                # Looked up here, not bound at import, so a test can swap the computation.
                EXECUTORS[name](todo, on_result, jobs=min(jobs, len(todo)), scheduler=scheduler,
                                compute=execute_task, timeout=how["timeout"])
                if counts["computed"] == 0:          # the executor of the first batch that ran
                    counts["executor"] = name
        finally:
            bar.close()
        counts["computed"] += len(todo)

    execute(tasks, "tasks")
    # Phase two: the end-state bounds, each made from its finished run (plan module notes).
    bounds: dict[str, str] = {}                   # run key -> its bound's key
    unique: dict[str, Task] = {}                  # runs that end alike share one bound
    for t in tasks:
        if t.kind == "controller" and t.key in trajectories:
            b = bound_task(t, trajectories[t.key], study.optimal)
            bounds[t.key] = b.key
            unique.setdefault(b.key, b)
            if t.key in forced:                   # a run recomputed: its bound too
                forced.add(b.key)
    bound_tasks = list(unique.values())
    execute(bound_tasks, "matched bounds")
    all_tasks = [*tasks, *bound_tasks]
    name = counts["executor"] if counts["computed"] else ("serial" if executor == "local" and jobs == 1
                                                           else executor)

    table, failures, timing = _score_rows(rows, trajectories, errors, bounds, study)
    result = StudyResult(out, table, failures, computed=counts["computed"],
                         cached=len(all_tasks) - counts["computed"], wall_s=time.perf_counter() - t_start,
                         recomputed=recomputed, timing=timing)
    # The study beside its results, written with them (not before the run: a run stopped midway
    # leaves the previous study.toml with the previous results.json).
    if study.text is not None:
        store.write_study_file(out, study.text)
    # Every run's timing as measured where it was computed (a cached run: when it was), by key; in
    # the run section, with the rest the machine decides (store module notes).
    runs = {k: trajectories[k].timing for r in table for k in r["trajectories"] if trajectories[k].timing}
    store.write_results(out, study=_study_record(study), run={**_provenance(study), "executor": name,
                        "jobs": jobs, "computed": result.computed, "cached": result.cached,
                        "task_timeout_s": how["timeout"], "wall_s": result.wall_s,
                        "load_average": {"start": how["load_start"], "end": _load_average()}},
                        metrics=_metric_records(METRICS, AVERAGED), rows=result.rows, failures=result.failures,
                        frontiers=_frontiers(rows, trajectories, study),
                        truth=[TRUTH_PREFIX + n for n in study.truth_parameters],
                        timing=timing, timing_metrics=_metric_records(TIMING_METRICS, TIMING_METRICS),
                        run_timing=runs)
    store.remove_stale(out, {t.key for t in all_tasks})
    result.wall_s = time.perf_counter() - t_start
    return result


def _metric_records(metrics: dict[str, tuple[str, str]], averaged: Iterable[str]) -> dict[str, dict[str, Any]]:
    """``results.json``'s description of metric columns: ``{name: {"description", "unit", "averaged"}}``."""
    means = set(averaged)
    return {k: {"description": d, "unit": u, "averaged": k in means} for k, (d, u) in metrics.items()}


def _identity(row: ScoreRow, study: Study) -> dict[str, Any]:
    """What tells a row apart from the others (everything but the seed): its columns before the scores.

    The ``truth_NAME`` columns hold the value each truth parameter of the study flew with in
    this row's case (the design value where the case does not mismatch it); ``truth`` the
    case's mismatch, ``{name: value}``.
    """
    case = row.case
    # The uncontrolled wing and the paper's optimum: no sensors, no actuator.
    hw = case.hardware if row.has_hardware else REFERENCE_HARDWARE
    return {"group": case.group, "case": case.case_id, "gust_ratio": case.gust_ratio,
            "gust_width": case.gust_width, "pitch_axis": case.pitch_axis, "gust": case.gust,
            **study.truth_columns(case), "truth": case.truth_overrides,
            **hw.to_dict(), "hardware": study.hardware_label(hw), "hardware_key": hw.key,
            "requirement": case.requirement.text(),
            "controller": row.controller, "spec": row.spec}


def _score_rows(rows: list[ScoreRow], trajectories: dict[str, Trajectory], errors: dict[str, dict[str, Any]],
                bounds: dict[str, str], study: Study):
    """Score every row from this run's trajectories; aggregate seeds; rank the controllers of each
    case, hardware and requirement (:func:`~gustctl.study.scoring.rank_rows`).

    A run below a bound it is feasible for (:class:`~gustctl.study.scoring.BoundBelowRun`) is
    never scored: it is a failure of the row, with the numbers in its error.

    Returns the score rows, the failures, and per row its timing
    (:func:`~gustctl.study.scoring.aggregate_timing`), apart from the row.
    """
    groups: dict[tuple, list[dict[str, Any]]] = {}
    failures: list[dict[str, Any]] = []
    seen: set[tuple] = set()

    def fail(ident, row, role, err) -> None:
        k = (ident["case"], ident["hardware_key"], row.controller, row.case.seed, role)
        if k not in seen:                          # a failure in any seed of a row marks the row
            seen.add(k)
            failures.append({**ident, "seed": row.case.seed, "failed": role, "error": err["error"],
                             "numerical": err["numerical"], "task": err["task"]})

    for row in rows:
        ident = _identity(row, study)
        k_bound = None if row.is_reference else bounds.get(row.task)
        roles = {row.task: "run", row.optimum: "optimum", row.baseline: "uncontrolled run"}
        if row.yardstick is not None:
            roles.setdefault(row.yardstick, "requirement optimum")
        if k_bound is not None:
            roles.setdefault(k_bound, "end-state bound")
        missing = [k for k in roles if k in errors]
        if missing:
            fail(ident, row, roles[missing[0]], errors[missing[0]])
            continue
        bound = trajectories[k_bound] if k_bound is not None else None
        yardstick = trajectories[row.yardstick] if row.yardstick is not None else None
        # the closed loop's own decision, recorded with the run: a continuous loop is bounded by the
        # piecewise-linear optimum only up to the discretisation error (plan module notes)
        exact = trajectories[row.task].meta.get("sensors", {}).get("mode") != "continuous"
        try:
            sc = score(trajectories[row.task], trajectories[row.optimum], trajectories[row.baseline],
                       row.case.requirement, yardstick, bound, exact_bound=exact)
        except BoundBelowRun as exc:
            fail(ident, row, "bound check", {"error": f"BoundBelowRun: {exc}", "numerical": True,
                                             "task": k_bound})
            continue
        groups.setdefault(_freeze(ident), []).append(
            {**sc, "seed": row.case.seed, "trajectory": row.task, "optimum": row.optimum,
             "baseline": row.baseline, "bound": k_bound, "frontier": row.frontier, "yardstick": row.yardstick,
             "reference": row.is_reference, "requirement_settings": row.case.requirement.to_dict(),
             "bound_exact": exact, "timing": run_timing(trajectories[row.task])})
    table, timing = [], []
    for key, scs in groups.items():
        timing.append(aggregate_timing(s["timing"] for s in scs))
        bound_keys = [s["bound"] for s in scs]
        ident = _thaw(key)
        table.append({**ident, **aggregate(scs), "seeds": [s["seed"] for s in scs],
                      "trajectories": [s["trajectory"] for s in scs], "optimum": scs[0]["optimum"],
                      "baseline": scs[0]["baseline"],
                      "bounds": bound_keys if any(b is not None for b in bound_keys) else [],
                      "yardsticks": [s["yardstick"] for s in scs] if scs[0]["yardstick"] is not None else [],
                      "frontier": scs[0]["frontier"], "rank": None, "ties_with": [], "comparisons": [], "letters": "",
                      "ahead_of": [], "verdict_flip_to": "", "verdict_flip_ahead": None,
                      "requirement_settings": scs[0]["requirement_settings"],
                      "bound_exact": None if scs[0]["bound"] is None else scs[0]["bound_exact"],   # null: references
                      "status": "ok"})
    ranked: dict[tuple, list[dict[str, Any]]] = {}
    for key, entry in zip(groups, table):
        if not dict(key)["controller"] in ("none", "optimal"):
            ranked.setdefault((entry["group"], entry["case"], entry["hardware_key"], entry["requirement"]),
                              []).append(entry)
    for members in ranked.values():
        rank_rows(members)
        verdict_tolerance(members)
    return table, failures, timing


def _freeze(ident: dict[str, Any]) -> tuple:
    """A row's identity as a dict key (its ``truth`` mapping as sorted pairs)."""
    return tuple((k, tuple(sorted(v.items())) if isinstance(v, dict) else v) for k, v in ident.items())


def _thaw(key: tuple) -> dict[str, Any]:
    return {k: dict(v) if k == "truth" else v for k, v in key}


def _frontiers(rows: list[ScoreRow], trajectories: dict[str, Trajectory], study: Study) -> list[dict[str, Any]]:
    """One frontier per case and hardware of the feedback rows (module :mod:`.plan`); for a
    turbulent gust drawn from the seeds, the first seed's realisation."""
    out: list[dict[str, Any]] = []
    seen: set[tuple] = set()
    for row in rows:
        if row.frontier is None or row.frontier not in trajectories:
            continue
        ident = _identity(row, study)
        if (ident["case"], ident["hardware_key"]) in seen:
            continue
        seen.add((ident["case"], ident["hardware_key"]))
        f = trajectories[row.frontier].meta["frontier"]
        out.append({"case": ident["case"], "hardware": ident["hardware"], "hardware_key": ident["hardware_key"],
                    **{k: ident[k] for k in FIELD_NAMES}, "eps_theta": list(f["eps_theta"]), "cost": list(f["cost"]),
                    "theta_error": list(f["theta_error"]), "free_theta_error": f["free_theta_error"],
                    "task": row.frontier})
    return out


def _study_record(study: Study) -> dict[str, Any]:
    return {"name": study.name, "description": study.description, "preset": study.preset,
            "overrides": study.overrides, "steps": study.steps, "optimal": study.optimal,
            "sample_rate": study.sample_rate, "truth_parameters": list(study.truth_parameters),
            "figures": list(study.figures), "source": study.raw, "task_timeout": study.task_timeout,
            "controllers": [{"label": c.label, "name": c.name, "settings": c.settings,
                             "sweep": c.sweep, "group": c.group} for c in study.controllers]}


def _load_average() -> list[float] | None:
    """The machine's load average over 1, 5 and 15 minutes (None where the system has none): what
    else ran there while the run's commands were timed."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def _provenance(study: Study) -> dict[str, Any]:
    import numpy
    import scipy

    from ..params import preset

    params = preset(study.preset, **study.overrides)
    return {"gustctl_version": __version__, "code": study_identities([c.name for c in study.controllers]), "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "machine": {"platform": platform.platform(), "python": platform.python_version(),
                        "processor": platform.machine(), "cpus": os.cpu_count()},
            "numpy": numpy.__version__, "scipy": scipy.__version__,
            "preset": study.preset, "params": params.to_dict(), "provenance": dict(params.provenance)}


def default_out_dir(study: Study, root: str | Path = "reports", *, as_typed: str | Path | None = None) -> Path:
    """``reports/<name>``: the study as the user typed it, else the study's name (filesystem-safe).

    Parameters
    ----------
    study : Study
    root : path
        Folder of the results folders.
    as_typed : str or path, optional
        What the user named the study by (``gain_sweep``, ``gain_sweep.toml``,
        ``path/to/my_study.toml``): its file name without ``.toml`` names the folder, so
        ``gustctl run gain_sweep`` writes ``reports/gain_sweep`` (the study's own name,
        ``gain-sweep``, is what the report shows). Without it, the study's name.
    """
    name = study.name
    if as_typed is not None:
        typed = Path(as_typed).name
        name = typed[: -len(".toml")] if typed.endswith(".toml") else typed
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in name).strip("-.") or "study"
    return Path(root) / safe


def iter_failures(result: StudyResult) -> Iterable[str]:
    """One human line per failure."""
    for f in result.failures:
        yield f"{f['case']} / {f['controller']} (seed {f['seed']}): {f['failed']} failed: {f['error']}"
