"""Run a study: expand it into tasks, compute what the cache lacks, score, write results.

Tasks
-----
Every physical case (gust ratio, width, pitch axis, profile) needs its optimum
(``J*``, computed once and shared by every controller scored against it) and its
uncontrolled run (``J0``); every (case, controller, sensors, seed) needs one
closed-loop run. All tasks are independent, so they run in any order on any
executor, and each result is a pure function of its task: the serial, process
pool and Dask runs give identical numbers.

Cache and results
-----------------
A run writes into one results directory::

    study.toml              the study as given
    trajectories/KEY.json   one trajectory per task (the one trajectory format)
    results.json            rows, failures, provenance
    results.csv             the score table

``KEY`` is a hash of the task's content (model parameters, gust, grid, controller
settings, sensors, seed, gustctl version), so a re-run recomputes nothing, a
changed setting recomputes only the tasks it touches, and a run interrupted with
Ctrl-C resumes where it stopped (each trajectory is written atomically when its
task finishes). A task that fails (a plugin raising, a solver not converging) is
recorded with its error, is not cached, and the rest of the study completes.
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import io
import json
import os
import platform
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from .. import __version__
from ..fileio import json_text, write_json_atomic, write_text_atomic
from ..trajectory import Trajectory
from .scoring import METRICS, aggregate, score
from .spec import CaseSpec, StudySpec

__all__ = ["Task", "StudyResult", "plan_tasks", "execute_task", "execute_chunk", "run_study", "EXECUTORS",
           "CACHE_SCHEMA"]

#: Part of every task key: bump it whenever a change to the numerics (grid, integrator,
#: solvers, controllers) changes what a task computes, so that old caches are not reused.
CACHE_SCHEMA = 2
EXECUTORS = ("local", "dask")


@dataclass(frozen=True)
class Task:
    """One unit of work: ``kind`` is ``"optimal"``, ``"none"`` or ``"controller"``.

    ``payload`` is plain data (picklable, JSON-able) that fully determines the result.
    """

    kind: str
    payload: dict[str, Any]

    @property
    def key(self) -> str:
        """Content hash of the task (16 hex digits)."""
        blob = json.dumps({"schema": CACHE_SCHEMA, "version": __version__, "kind": self.kind,
                           **self.payload}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _plant_payload(study: StudySpec, case: CaseSpec) -> dict[str, Any]:
    return {"preset": study.preset, "overrides": study.overrides, "steps": study.steps,
            "gust_ratio": case.gust_ratio, "gust_width_chords": case.gust_width,
            "pitch_axis_chords": case.pitch_axis, "gust": case.gust}


def _sensor_payload(case: CaseSpec) -> dict[str, Any]:
    return {"noise_cl": case.noise, "noise_theta": case.noise_theta, "noise_theta_dot": case.noise_theta_dot,
            "sample_rate": case.sample_rate, "seed": case.seed}


def plan_tasks(study: StudySpec) -> tuple[list[Task], list[dict[str, Any]]]:
    """Tasks to compute and the rows to score.

    Returns
    -------
    tasks : list of Task
        Unique tasks, optimum solves first (the slowest).
    rows : list of dict
        One per (case, controller, seed): the case, the controller label and the keys
        of its own task, its optimum and its baseline.
    """
    tasks: dict[str, Task] = {}
    rows: list[dict[str, Any]] = []

    def add(task: Task) -> str:
        tasks.setdefault(task.key, task)
        return task.key

    references_listed: set[tuple] = set()
    for case in study.cases:
        plant = _plant_payload(study, case)
        k_opt = add(Task("optimal", {**plant, "optimal": study.optimal}))
        k_none = add(Task("none", plant))
        base = {"case": case, "optimum": k_opt, "baseline": k_none}
        if (case.group, case.plant_key) not in references_listed:     # none and optimal: once per case
            references_listed.add((case.group, case.plant_key))
            rows.append({**base, "controller": "none", "spec": "none", "task": k_none})
            rows.append({**base, "controller": "optimal",
                         "spec": f"optimal:method={study.optimal['method']}", "task": k_opt})
        for label in case.controllers:
            c = study.controller(label)
            k = add(Task("controller", {**plant, "controller": c.name, "settings": c.settings,
                                        "sensors": _sensor_payload(case)}))
            rows.append({**base, "controller": label, "spec": c.spec, "task": k})
    order = {"optimal": 0, "controller": 1, "none": 2}
    return sorted(tasks.values(), key=lambda t: order[t.kind]), rows


def _build_plant(p: dict[str, Any]):
    from ..plant import case_plant

    return case_plant(p["gust_ratio"], p["gust_width_chords"], p["pitch_axis_chords"], p["gust"],
                      preset_name=p["preset"], overrides=p["overrides"])


def execute_task(kind: str, payload: dict[str, Any]) -> dict[str, Any]:
    """Compute one task (runs in a worker). Never raises for a failing case.

    Returns
    -------
    dict
        ``{"ok": True, "trajectory": Trajectory, "text": its JSON file, "wall_s": s}`` or
        ``{"ok": False, "error": "Type: message", "traceback": str, "wall_s": s}``. The JSON
        text is made here, in the worker, so that the process collecting results only
        writes bytes.
    """
    t0 = time.perf_counter()
    try:
        from ..simulation import simulate, time_grid

        plant = _build_plant(payload)
        grid = time_grid(plant, payload["steps"])
        meta = {"task": {"kind": kind, **payload}}
        if kind == "optimal":
            from ..optimal import solve_optimal

            opt = payload["optimal"]
            res = solve_optimal(plant, grid, method=opt["method"], tol=opt["tol"], max_iter=opt.get("max_iter"))
            if not res.converged:
                raise RuntimeError(f"optimal control ({res.method}) did not converge in "
                                   f"{res.iterations} iterations: {res.stopping}")
            traj = res.trajectory
            traj.meta.update(meta)
            traj.meta["solver"] = {"method": res.method, "iterations": res.iterations,
                                   "converged": res.converged, "wall_s": res.wall_s, "stopping": res.stopping}
        elif kind == "none":
            traj = simulate(plant, grid=grid, meta={**meta, "controller": {"name": "none"}})
        elif kind == "controller":
            from ..closedloop import Sensors, simulate_closed_loop
            from ..controllers.registry import make_controller

            ctrl = make_controller(payload["controller"], **payload["settings"])
            s = payload["sensors"]
            sensors = Sensors(noise_cl=s["noise_cl"], noise_theta=s["noise_theta"],
                              noise_theta_dot=s["noise_theta_dot"], sample_rate=s["sample_rate"],
                              seed=s["seed"])
            traj = simulate_closed_loop(plant, ctrl, grid, sensors=sensors, meta=meta)
        else:
            raise ValueError(f"unknown task kind {kind!r}")
        wall = time.perf_counter() - t0
        text = json_text({**traj.to_dict(), "task_key": Task(kind, payload).key, "task_wall_s": wall})
        return {"ok": True, "trajectory": traj, "text": text, "wall_s": wall}
    except Exception as exc:  # noqa: BLE001 - recorded per case, the study goes on
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(),
                "wall_s": time.perf_counter() - t0}


# ---- executors ---------------------------------------------------------------------
class _Progress:
    """A one-line progress bar on stderr, silent when stderr is not a terminal."""

    def __init__(self, total: int, enabled: bool | None = None, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.total, self.done, self.failed = total, 0, 0
        self.t0 = time.perf_counter()

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += not ok
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        left = elapsed / self.done * (self.total - self.done)
        width = 28
        fill = int(width * self.done / max(self.total, 1))
        self.stream.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} done, "
                          f"{self.failed} failed, ~{left:.0f} s left ")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.total:
            self.stream.write("\n")
            self.stream.flush()


def execute_chunk(items: list[tuple[str, dict[str, Any]]]) -> list[dict[str, Any]]:
    """:func:`execute_task` over several tasks (one round trip to a worker)."""
    return [execute_task(kind, payload) for kind, payload in items]


def _chunks(tasks: list[Task], workers: int) -> list[list[Task]]:
    """Split tasks into chunks: about 6 per worker, so that the load balances while the
    per-round-trip overhead of the pool or the Dask scheduler stays small."""
    size = max(1, len(tasks) // (6 * workers))
    # Deal tasks round-robin so that slow optimum solves spread over the chunks.
    n_chunks = -(-len(tasks) // size)
    return [tasks[i::n_chunks] for i in range(n_chunks)]


def _run_serial(tasks: list[Task], on_result: Callable[[Task, dict], None]) -> None:
    for t in tasks:
        on_result(t, execute_task(t.kind, t.payload))


def _run_pool(tasks: list[Task], jobs: int, on_result: Callable[[Task, dict], None]) -> None:
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        pending = {pool.submit(execute_chunk, [(t.kind, t.payload) for t in chunk]): chunk
                   for chunk in _chunks(tasks, jobs)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    for task, res in zip(pending.pop(fut), fut.result()):
                        on_result(task, res)
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise


def _run_dask(tasks: list[Task], jobs: int, scheduler: str | None, on_result) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:  # pragma: no cover - dask is an optional extra
        raise RuntimeError("the dask executor needs dask.distributed: pip install 'gustctl[dask]'") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        workers = max(1, len(client.scheduler_info().get("workers", {})) or jobs)
        futures = {}
        for chunk in _chunks(tasks, workers):
            key = "gustctl-" + hashlib.sha256("".join(t.key for t in chunk).encode()).hexdigest()[:16]
            futures[client.submit(execute_chunk, [(t.kind, t.payload) for t in chunk], key=key,
                                  pure=False)] = chunk
        try:
            for fut in as_completed(list(futures)):
                for task, res in zip(futures[fut], fut.result()):
                    on_result(task, res)
        except BaseException:
            client.cancel(list(futures))
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ---- the study run --------------------------------------------------------------------
@dataclass
class StudyResult:
    """What :func:`run_study` produced.

    Attributes
    ----------
    out_dir : Path
    rows : list of dict
        The score table (one row per case, controller and sensor set-up; seeds aggregated).
    failures : list of dict
        Failed tasks with their error.
    computed, cached : int
        Tasks computed in this run and tasks taken from the cache.
    wall_s : float
    """

    out_dir: Path
    rows: list[dict[str, Any]]
    failures: list[dict[str, Any]]
    computed: int
    cached: int
    wall_s: float
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether every task succeeded."""
        return not self.failures


def _trajectory_path(out: Path, key: str) -> Path:
    return out / "trajectories" / f"{key}.json"


def run_study(study: StudySpec, out_dir: str | Path, *, jobs: int | None = None, executor: str = "local",
              scheduler: str | None = None, progress: bool | None = None, report: bool = True) -> StudyResult:
    """Run a study into ``out_dir`` (created), reusing what its cache holds.

    Parameters
    ----------
    study : StudySpec
    out_dir : path
    jobs : int, optional
        Worker processes (local pool or LocalCluster workers); default the machine's cores.
        ``1`` runs serially in this process.
    executor : {"local", "dask"}
    scheduler : str, optional
        Address of an existing Dask scheduler (implies ``executor="dask"``).
    progress : bool, optional
        Progress bar on stderr; default only when stderr is a terminal.
    report : bool
        Also write ``index.html`` and ``report.pdf`` (when the report module is available).

    Returns
    -------
    StudyResult

    Raises
    ------
    KeyboardInterrupt
        Passed on after the finished tasks are saved; a re-run resumes.
    """
    t_start = time.perf_counter()
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if scheduler:
        executor = "dask"
    jobs = jobs if jobs is not None else (os.cpu_count() or 1)
    if isinstance(jobs, bool) or int(jobs) != jobs or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    out = Path(out_dir)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    if study.path is not None:
        write_text_atomic(out / "study.toml", Path(study.path).read_text(encoding="utf-8"))

    tasks, rows = plan_tasks(study)
    todo = [t for t in tasks if not _trajectory_path(out, t.key).exists()]
    errors: dict[str, dict[str, Any]] = {}
    bar = _Progress(len(todo), progress)

    _traj_cache.clear()

    def on_result(task: Task, result: dict[str, Any]) -> None:
        if result["ok"]:
            path = _trajectory_path(out, task.key)
            write_text_atomic(path, result["text"])
            _traj_cache[path] = result["trajectory"]
        else:
            errors[task.key] = {"task": task.key, "kind": task.kind, "payload": task.payload,
                                "error": result["error"], "traceback": result["traceback"]}
        bar.update(result["ok"])

    try:
        if not todo:
            pass
        elif executor == "dask":
            _run_dask(todo, jobs, scheduler, on_result)
        elif jobs == 1 or len(todo) == 1:
            _run_serial(todo, on_result)
        else:
            _run_pool(todo, min(jobs, len(todo)), on_result)
    finally:
        bar.close()

    table, failures = _score_rows(out, rows, errors)
    result = StudyResult(out, table, failures, computed=len(todo), cached=len(tasks) - len(todo),
                         wall_s=time.perf_counter() - t_start)
    _write_results(study, result, executor, jobs)
    if report:
        try:
            from ..report import write_report
        except ImportError:
            pass
        else:
            write_report(out)
    result.wall_s = time.perf_counter() - t_start
    return result


_traj_cache: dict[Path, Trajectory] = {}


def _load(out: Path, key: str) -> Trajectory:
    path = _trajectory_path(out, key)
    if path not in _traj_cache:
        _traj_cache[path] = Trajectory.from_json(path)
    return _traj_cache[path]


def _score_rows(out: Path, rows: list[dict[str, Any]], errors: dict[str, dict[str, Any]]):
    """Score every row from the stored trajectories; aggregate seeds."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    failures: list[dict[str, Any]] = []
    for row in rows:
        case: CaseSpec = row["case"]
        needed = [row["task"], row["optimum"], row["baseline"]]
        missing = [k for k in needed if k in errors]
        ident = {"group": case.group, "case": case.case_id, "gust_ratio": case.gust_ratio,
                 "gust_width": case.gust_width, "pitch_axis": case.pitch_axis, "gust": case.gust,
                 "noise": case.noise if row["controller"] not in ("none", "optimal") else 0.0,
                 "sample_rate": case.sample_rate if row["controller"] not in ("none", "optimal") else None,
                 "controller": row["controller"], "spec": row["spec"]}
        if missing:
            err = errors[missing[0]]
            what = {row["task"]: "run", row["optimum"]: "optimum", row["baseline"]: "uncontrolled run"}[missing[0]]
            failures.append({**ident, "seed": case.seed, "failed": what, "error": err["error"],
                             "task": err["task"]})
            continue
        sc = score(_load(out, row["task"]), _load(out, row["optimum"]), _load(out, row["baseline"]))
        key = tuple(ident.items())
        groups.setdefault(key, []).append({**sc, "seed": case.seed, "trajectory": row["task"],
                                           "optimum": row["optimum"], "baseline": row["baseline"]})
    table = []
    for key, scs in groups.items():
        ident = dict(key)
        agg = aggregate(scs)
        table.append({**ident, **agg, "seeds": [s["seed"] for s in scs],
                      "trajectories": [s["trajectory"] for s in scs], "optimum": scs[0]["optimum"],
                      "baseline": scs[0]["baseline"], "status": "ok"})
    # A failure in any seed of a row marks the row.
    seen = set()
    unique_failures = []
    for f in failures:
        k = (f["case"], f["controller"], f["seed"], f["failed"])
        if k not in seen:
            seen.add(k)
            unique_failures.append(f)
    return table, unique_failures


def _provenance(study: StudySpec) -> dict[str, Any]:
    from ..params import preset

    params = preset(study.preset, **study.overrides)
    import numpy
    import scipy

    return {"gustctl_version": __version__, "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "machine": {"platform": platform.platform(), "python": platform.python_version(),
                        "processor": platform.machine(), "cpus": os.cpu_count()},
            "numpy": numpy.__version__, "scipy": scipy.__version__,
            "preset": study.preset, "params": params.to_dict(), "provenance": dict(params.provenance)}


CSV_COLUMNS = ["group", "case", "gust_ratio", "gust_width", "pitch_axis", "gust", "noise", "sample_rate",
               "controller", "spec", "n_seeds", *[m for k in METRICS for m in (k, k + "_std")],
               "meets_terminal_constraints", "below_optimum_by_constraint_violation", "status"]


def _write_results(study: StudySpec, result: StudyResult, executor: str, jobs: int) -> None:
    out = result.out_dir
    data = {"study": {"name": study.name, "description": study.description, "preset": study.preset,
                      "overrides": study.overrides, "steps": study.steps, "optimal": study.optimal,
                      "figures": list(study.figures), "source": study.raw,
                      "controllers": [{"label": c.label, "name": c.name, "settings": c.settings,
                                       "sweep": c.sweep, "group": c.group} for c in study.controllers]},
            "run": {**_provenance(study), "executor": executor, "jobs": jobs, "computed": result.computed,
                    "cached": result.cached, "wall_s": result.wall_s},
            "metrics": {k: {"description": d, "unit": u} for k, (d, u) in METRICS.items()},
            "rows": result.rows, "failures": result.failures}
    write_json_atomic(out / "results.json", data)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in result.rows:
        w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_COLUMNS})
    for f in result.failures:
        w.writerow({**{k: f.get(k, "") for k in CSV_COLUMNS}, "status": f"failed ({f['failed']}): {f['error']}"})
    write_text_atomic(out / "results.csv", buf.getvalue())


def default_out_dir(study: StudySpec, root: str | Path = "reports") -> Path:
    """``reports/<study name>`` (name made filesystem-safe)."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in study.name).strip("-.") or "study"
    return Path(root) / safe


def iter_failures(result: StudyResult) -> Iterable[str]:
    """One human line per failure."""
    for f in result.failures:
        yield f"{f['case']} / {f['controller']} (seed {f['seed']}): {f['failed']} failed: {f['error']}"
