"""The results folder: its layout, writing it, and reading it back with checks.

One study run writes one folder::

    gustctl-results         the marker: this folder is gustctl's to rewrite (see below)
    study.toml              the study as given
    trajectories/KEY.json   one trajectory per task, with its ``task_key`` and a checksum (the cache)
    results.json            study, run provenance (and timing), metrics, score rows, failures
    results.csv             the score table
    timing.csv              the machine's command times and deadline misses, per score row
    .lock                   held while a run writes the folder (and draws its report)

**What is reproducible.** ``results.csv``, ``study.toml`` and ``results.json`` outside its ``run``
section are a function of the study file and the code alone: a clean run, a run resumed after
SIGKILL or SIGTERM, a run on Dask and a run that waited for another on the lock write them byte
for byte alike. What depends on the machine (command and preparation times, deadline misses,
the machine's load, dates, wall times, the executor) lives in ``timing.csv`` and in
``results.json``'s ``run`` section only. (A stored trajectory, the cache, keeps the timing of the
computation that made it: a resumed run takes it from there.)

**What gustctl may touch.** A folder is a results folder if it holds the marker
:data:`MARKER_FILE` (or, written by an older gustctl, a ``results.json`` that says so); an existing
folder that is neither empty nor a results folder is refused (:func:`prepare_folder`), so that a
mistyped ``--out`` never has its files replaced or deleted. Inside one, gustctl deletes only what
it wrote: trajectories named ``KEY.json`` (16 hex digits) that no current task needs, and its own
leftover temporary files (:func:`remove_stale`). It never writes through a symlink: a symlink in
the folder is replaced by the file gustctl writes (its target is left alone), and a
``trajectories/`` that is a symlink is refused.

``results.json`` holds ``format``, ``study``, ``run``, ``metrics``, ``rows``,
``failures`` and ``frontiers``. ``run`` is the provenance (gustctl's version and code, the
machine, the date, the executor, jobs, tasks computed and cached, ``wall_s`` [s],
``load_average``: the machine's 1, 5 and 15 minute load averages at the ``start`` and the ``end``)
and ``timing``: ``{"file": "timing.csv", "metrics": {name: {"description", "unit", "averaged"}},
"runs": {KEY: timing}}``, the ``timing`` of every stored feedback run by its trajectory key, as
:attr:`gustctl.trajectory.Trajectory.timing` holds it (``command_median_s``, ``command_p99_s``,
``command_max_s``, ``sample_period_s`` [s], ``samples``, ``deadline_misses``, the ``prepare_*``
numbers of a law that works off the sample path). Each row (also a line of ``results.csv``) names

* the case: ``group``, ``case``, ``gust_ratio``, ``gust_width`` [c], ``pitch_axis`` [c], ``gust``
  (the profile as the study wrote it: a turbulent gust whose realisation the seeds draw has no
  ``seed=`` here);
* the wing that flies: one column ``truth_NAME`` per model parameter that any case of the study
  mismatches (``study.truth_parameters``; SI units, radians), holding the value this row's
  truth flew with (the design value where its case does not mismatch it; the ``optimal`` row,
  the design model's optimum, carries its case's values), and in
  ``results.json`` also ``truth``, ``{name: value}`` of the case's mismatch (``{}``: none);
* the hardware: one column per field of :data:`gustctl.hardware.FIELDS`, in its order
  (``sample_rate`` [Hz, or ``"continuous"``], ``u_max`` [rad/s^2, null: none], ``u_rate_max``
  [rad/s^3, null: none], ``delay_samples`` [samples], ``actuator_tau`` [s, null: none],
  ``noise_cl`` [-], ``noise_theta`` [rad], ``noise_theta_dot`` [rad/s]); ``hardware``, its label
  (:meth:`gustctl.hardware.Hardware.label`, with as many digits as the study's different hardware
  need to read differently); and in ``results.json`` ``hardware_key``, the key rows are grouped by
  (:attr:`gustctl.hardware.Hardware.key`: equal exactly for equal hardware). The uncontrolled wing
  ``none`` (and the paper's optimum, the ``optimal`` row of a case without feedback rows) has no
  sensors and no actuator: ``"continuous"``, no bound, no rate limit, no delay, no lag,
  noise-free; the ``optimal`` row of a case with feedback rows is the requirement optimum through
  one hardware's actuator and carries that hardware;
* the requirement: ``requirement``, the text of what every run of the case must achieve and the
  resolution it is judged at, and in ``results.json`` also ``requirement_settings``
  (``terminal_tol`` [rad, rad/s] or ``"free"``, ``theta_max`` [rad], ``theta_dot_max`` [rad/s],
  ``resolution`` [rad, rad/s] or null entries for 1 % of each limit;
  :class:`gustctl.requirement.Requirement`);
* the controller: ``controller`` (label), ``spec``, ``n_seeds``, ``seeds``;
* the verdict: ``rank`` (1 = best among the controllers of its case, hardware and requirement; ties
  share a rank, in tiers; the rows that meet the requirement first, then those that miss by how
  far; null for the references ``none`` and ``optimal``), ``letters`` (the compact letter display
  of the comparisons on ``J``: rows that share a letter are not separated), ``meets_requirement``
  (every seed meets it at the requirement's resolution), ``requirement_miss`` (the worst miss in
  words), ``resolved`` (the yardstick is resolved and ``J`` is above 100 times its floor; empty for
  ``none``), ``verdict_flip_to`` (the row that would lead from ``verdict_tol_theta``); in
  ``results.json`` only ``ties_with`` (the labels of its tier), ``comparisons`` (per other row: the
  shared seeds, whether it is the lower and separated, the Holm-adjusted p-value, the seeds that
  would separate a tie), ``ahead_of`` and ``verdict_flip_ahead``
  (:func:`gustctl.study.scoring.rank_rows`, :func:`~gustctl.study.scoring.verdict_tolerance`);
* every metric of ``metrics`` (:data:`gustctl.study.scoring.METRICS`, each with its definition
  over seeds in its description), and the ``_std`` over seeds (0 for one seed) of those that are
  means (``"averaged"`` in ``metrics``), among them ``cost`` [s] (the mean) with ``cost_ci_lo``,
  ``cost_ci_hi`` (its 95 % interval), ``requirement_bound`` [s] (the requirement optimum of the case
  and hardware, resolved; the ``optimal`` row is its trajectory on the study's grid, null for
  ``none``) with ``requirement_bound_error`` and ``discretisation_floor``, ``gap`` [-] (``cost /
  requirement_bound``) with ``gap_ci_lo``, ``gap_ci_hi``, ``end_state_bound`` [s] and
  ``end_state_gap`` [-] (the optimum ending where the run ended: a diagnostic), ``baseline_cost``
  and ``paper_optimum_cost`` [s] (J0, J*), ``suppression_db`` [dB] (``10 log10(baseline_cost /
  cost)``), ``cost_ratio_paper`` [-] (``cost / paper_optimum_cost``, the paper's problem: fixed
  terminal state, unbounded, continuous-time optimum), ``peak_pitch`` [rad] and ``peak_theta_dot``
  [rad/s] (at the points the requirement is checked), ``miss_NAME`` (by how much each part of the
  requirement is missed beyond its resolution, the largest over seeds;
  :data:`gustctl.requirement.MISS_FIELDS`), ``violation``, ``needs_tol_theta``,
  ``needs_tol_theta_dot`` and ``verdict_tol_theta``;
  ``seed_costs`` (``results.json`` only: ``J`` per seed, in ``seeds`` order); ``bound_exact``
  (true for sampled runs; false in continuous mode, where the piecewise-linear optimum on the
  run's grid bounds the run only up to the discretisation error, so a gap slightly below 1 can
  occur there; null for the references);
* ``trajectories``, ``bounds`` (end-state bounds per seed), ``yardsticks`` (requirement optima per
  seed), ``optimum`` (the paper's), ``baseline``: trajectory keys; ``status``.

``timing.csv`` has one line per score row, in the rows' order (a failed task has none): the
row's identifying columns (:func:`id_columns`: ``group`` to ``spec``, as in ``results.csv``), then
each metric of :data:`gustctl.study.scoring.TIMING_METRICS` and its ``_std`` over seeds
(``command_median_s`` and ``command_p99_s`` [s], ``deadline_misses`` and
``prepare_deadline_misses`` [commands]: means over the row's seeds, NaN where no command was
timed or no deadline applies: the references, a continuous loop, a law that prepares nothing).

Text cells of both CSV files that a spreadsheet would run as a formula (``=``, ``+``, ``-``, ``@``,
tab or carriage return first) are written with a leading ``'``, and so is a cell that already
starts with quotes before one of those (so that reading undoes the guard exactly:
:func:`csv_safe`, :func:`csv_unguard`).

``frontiers`` is a list with one entry per case and hardware of the feedback
rows: ``{"case", "hardware", "hardware_key", the hardware fields, "eps_theta": [rad], "cost": [s],
"theta_error": [rad, |theta(tf) - theta_ref| reached], "free_theta_error": rad, "task"}``,
:data:`gustctl.study.plan.FRONTIER_POINTS` points from ``eps_theta = 0`` (the fixed end
through this actuator) to the free end's error, log-spaced. Rows whose hardware differs only in
fields that do not constrain an optimum (noise, delay) share the numbers.

The study runner writes through this module and the report reads through it, so
the format lives in one place: :data:`FORMAT_VERSION` is stored in
``results.json`` and checked on reading. Every file is written atomically; a
trajectory is trusted only if it parses and names the task it was stored for
(:func:`read_trajectory`), so a truncated, emptied or swapped file is recomputed
rather than scored.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import hashlib
import io
import json
import os
import re
import stat
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator, TextIO

from ..hardware import FIELD_NAMES
from ..fileio import OutputPathError, json_text, write_json_atomic, write_text_atomic
from ..trajectory import Trajectory

__all__ = ["FORMAT_VERSION", "STUDY_FILE", "RESULTS_JSON", "RESULTS_CSV", "TIMING_CSV", "TRAJECTORIES",
           "LOCK_FILE", "MARKER_FILE", "ResultsFormatError", "prepare_folder", "is_results_folder", "locked",
           "trajectory_path", "trajectory_text", "write_trajectory", "read_trajectory", "remove_stale",
           "write_study_file", "write_results", "read_results", "csv_columns", "id_columns", "timing_columns",
           "csv_safe", "csv_unguard", "read_regular_file"]

#: Version of the folder format, stored in ``results.json``; bump it when the layout changes.
#: 9: the timing left ``results.csv`` and the rows for ``timing.csv`` and ``run.timing``.
FORMAT_VERSION = 9

STUDY_FILE, RESULTS_JSON, RESULTS_CSV, TIMING_CSV, TRAJECTORIES, LOCK_FILE = (
    "study.toml", "results.json", "results.csv", "timing.csv", "trajectories", ".lock")
#: The file that makes a folder a gustctl results folder (see the module notes).
MARKER_FILE = "gustctl-results"
_SUFFIX = ".json"
#: What gustctl writes in ``trajectories/`` (a task key is 16 hex digits), and the temporary
#: files of its atomic writes (:func:`gustctl.fileio.atomic_path`): the only names it deletes.
_KEY_FILE = re.compile(r"^[0-9a-f]{16}\.json$")
_KEY_TMP = re.compile(r"^\.[0-9a-f]{16}\.json\..+\.tmp$")
_ROOT_TMP = re.compile(r"^\.(?:study\.toml|results\.json|results\.csv|timing\.csv|gustctl-results)\..+\.tmp$")
#: A stored trajectory starts with its checksum: ``{"checksum": "<sha256 of the rest>", ...``.
_CHECKSUM_HEAD = b'{"checksum": "'
#: Largest stored file read back [bytes]: a trajectory of MAX_STEPS nodes is about 200 MB.
_MAX_FILE_BYTES = 1 << 30

#: Columns of ``results.csv`` that tell its rows apart (the ``truth_NAME`` columns go after ``gust``),
#: then the verdict before the metrics, and after them.
_CSV_ID = ["group", "case", "gust_ratio", "gust_width", "pitch_axis", "gust", *FIELD_NAMES, "hardware",
           "requirement", "controller", "spec"]
_CSV_VERDICT = ["n_seeds", "rank", "letters", "meets_requirement", "requirement_miss", "resolved", "verdict_flip_to"]
_CSV_TAIL = ["status"]

_REQUIRED = {"study": dict, "run": dict, "metrics": dict, "rows": list, "failures": list}
_ROW_KEYS = ("group", "case", "gust_ratio", "gust_width", "pitch_axis", "gust", "controller", "trajectories",
             "optimum", "baseline", "hardware", "hardware_key", *FIELD_NAMES)
_FRONTIER_KEYS = ("case", "hardware", "hardware_key", "eps_theta", "cost", "theta_error", "free_theta_error")


class ResultsFormatError(ValueError):
    """A results folder, or a file in it, that is missing or not in the expected format."""


def id_columns(truth: list[str] | tuple[str, ...] = ()) -> list[str]:
    """The columns that tell the rows of ``results.csv`` and ``timing.csv`` apart, with these
    ``truth_NAME`` columns (after ``gust``): ``group`` to ``spec``."""
    at = _CSV_ID.index("gust") + 1
    return [*_CSV_ID[:at], *truth, *_CSV_ID[at:]]


def _metric_columns(metrics: Iterable[str], averaged: Iterable[str] | None) -> list[str]:
    """Each metric, followed by its ``_std`` if it is one of ``averaged`` (default: every metric)."""
    metrics = list(metrics)
    std = set(metrics if averaged is None else averaged)
    return [m for k in metrics for m in ((k, k + "_std") if k in std else (k,))]


def csv_columns(metrics: list[str], truth: list[str] | tuple[str, ...] = (),
                averaged: Iterable[str] | None = None) -> list[str]:
    """Columns of ``results.csv`` for these metrics and ``truth_NAME`` columns: each metric of
    ``averaged`` (a mean over seeds; default every metric) followed by its ``_std``."""
    return [*id_columns(truth), *_CSV_VERDICT, *_metric_columns(metrics, averaged), *_CSV_TAIL]


def timing_columns(metrics: Iterable[str], truth: list[str] | tuple[str, ...] = (),
                   averaged: Iterable[str] | None = None) -> list[str]:
    """Columns of ``timing.csv``: the identifying columns of ``results.csv`` (:func:`id_columns`),
    then these timing metrics, each of ``averaged`` (default every one) followed by its ``_std``."""
    return [*id_columns(truth), *_metric_columns(metrics, averaged)]


def is_results_folder(folder: str | Path) -> bool:
    """Whether ``folder`` is a gustctl results folder: it holds :data:`MARKER_FILE` (a regular
    file), or a ``results.json`` written by gustctl (an older folder, from before the marker)."""
    out = Path(folder)
    try:
        if stat.S_ISREG(os.lstat(out / MARKER_FILE).st_mode):
            return True
    except OSError:
        pass
    try:
        data = json.loads(read_regular_file(out / RESULTS_JSON, limit=256 << 20))
    except (OSError, ValueError, ResultsFormatError):
        return False
    return (isinstance(data, dict) and isinstance(data.get("format"), int) and isinstance(data.get("run"), dict)
            and "gustctl_version" in data["run"])


def prepare_folder(folder: str | Path) -> Path:
    """Make ``folder`` a results folder (created, or adopted if empty) and return its absolute path.

    Refused with :class:`~gustctl.fileio.OutputPathError`: a path that is not a folder, an
    existing folder that is neither empty nor a results folder (:func:`is_results_folder`), and a
    ``trajectories/`` that is not a plain folder (a symlink would have gustctl write, and delete,
    elsewhere). The path is made absolute here, once, so that nothing a plugin does to the working
    directory later moves where the results go.
    """
    if not str(folder):
        raise OutputPathError("cannot write results to '': give a folder name")
    out = Path(os.path.abspath(folder))
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"cannot write results to {str(out)!r}: it is a file, not a folder")
    try:
        fresh = not out.exists()
        if fresh:
            out.mkdir(parents=True, exist_ok=True)
        elif not is_results_folder(out):
            if any(os.scandir(out)):
                raise OutputPathError(f"cannot write results to {str(out)!r}: the folder exists, is not empty and is "
                                      f"not a gustctl results folder (no {MARKER_FILE}); give a new or empty folder")
            fresh = True
        traj = out / TRAJECTORIES
        if os.path.lexists(traj) and (os.path.islink(traj) or not traj.is_dir()):
            what = "a symlink" if os.path.islink(traj) else "not a folder"
            raise OutputPathError(f"cannot write results to {str(out)!r}: {TRAJECTORIES} is {what}; gustctl "
                                  "writes and deletes trajectories only in a folder of its own")
        traj.mkdir(exist_ok=True)
        if fresh or not os.path.lexists(out / MARKER_FILE):
            from .. import __version__

            write_text_atomic(out / MARKER_FILE, json_text(
                {"gustctl": __version__, "about": "a gustctl results folder: `gustctl run` rewrites the files it "
                 "wrote here and deletes trajectories no current task needs"}))
    except OSError as exc:
        raise OutputPathError(f"cannot create results folder {str(out)!r}: {exc.strerror or exc}") from None
    return out


#: Folders whose lock this thread holds (real path -> depth): :func:`locked` is re-entrant.
_LOCAL = threading.local()


def _held() -> dict[str, int]:
    if not hasattr(_LOCAL, "held"):
        _LOCAL.held = {}
    return _LOCAL.held


def _not_the_lock(path: Path, kind: str) -> OutputPathError:
    """The refusal of something at the lock file's path that gustctl did not make and does not remove."""
    return OutputPathError(f"{path}: is {kind}, not gustctl's lock file; remove it")


def _open_lock(path: Path) -> int:
    """Open (create) the lock file without following a symlink: a symlink there is replaced.

    Raises
    ------
    OutputPathError
        One line naming ``path`` and what is wrong: a folder, a FIFO, a socket or a device where
        the lock file goes (not gustctl's to remove), or a lock file that cannot be opened.
    """
    # O_NONBLOCK: a FIFO at the path must be refused, not waited on.
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK
    try:
        try:
            fd = os.open(path, flags, 0o666)
        except OSError as exc:
            if exc.errno != errno.ELOOP:
                raise
            os.unlink(path)                            # a symlink named .lock: ours to replace
            fd = os.open(path, flags, 0o666)
    except IsADirectoryError:
        raise _not_the_lock(path, "a folder") from None
    except OSError as exc:
        raise OutputPathError(f"{path}: cannot open gustctl's lock file: {exc.strerror or exc}") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise _not_the_lock(path, "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode)
                            else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")
    return fd


@contextmanager
def locked(folder: str | Path, *, stream: TextIO | None = None, shared: bool = False) -> Iterator[None]:
    """Hold the folder's lock: one run writes a results folder at a time.

    A second run waits (saying so on ``stream``, default stderr) until the first has
    finished, then finds its results in the cache. The lock is an ``flock`` on
    ``.lock``, released by the kernel if the holder dies. Re-entrant within a thread: the
    command line holds it over the run and the report, and the run takes it again.
    ``shared``: a reader's lock (``gustctl report``), held by any number of readers at once
    and never together with a run's.

    Raises
    ------
    OutputPathError
        Naming ``.lock`` and what is wrong (:func:`_open_lock`; a file system that cannot lock).
    """
    key, held = os.path.realpath(folder), _held()
    if key in held:
        held[key] += 1
        try:
            yield
        finally:
            held[key] -= 1
        return
    path = Path(folder) / LOCK_FILE
    fd = _open_lock(path)
    mode = fcntl.LOCK_SH if shared else fcntl.LOCK_EX
    try:
        try:
            try:
                fcntl.flock(fd, mode | fcntl.LOCK_NB)
            except BlockingIOError:
                print(f"gustctl: {folder} is being written by another run; waiting for it to finish",
                      file=stream or sys.stderr, flush=True)
                fcntl.flock(fd, mode)
        except OSError as exc:                         # a file system without locks (some network mounts)
            raise OutputPathError(f"{path}: cannot lock gustctl's lock file: {exc.strerror or exc}") from None
        held[key] = 1
        try:
            yield
        finally:
            del held[key]
    finally:
        os.close(fd)                                   # releases the lock


def trajectory_path(folder: str | Path, key: str) -> Path:
    """Where the trajectory of task ``key`` is stored."""
    return Path(folder) / TRAJECTORIES / f"{key}{_SUFFIX}"


def trajectory_text(trajectory: Trajectory, key: str, **extra: Any) -> str:
    """The stored form of a task's trajectory: its JSON with ``task_key`` (and ``extra``) added,
    led by a checksum of the rest (checked by :func:`read_trajectory`).

    Made where the task ran, so that the process collecting results only writes bytes.
    """
    body = json_text({**trajectory.to_dict(), "task_key": key, **extra})
    digest = hashlib.sha256(body.encode()).hexdigest()
    return f'{_CHECKSUM_HEAD.decode()}{digest}", {body[1:]}'


def write_trajectory(folder: str | Path, key: str, text: str) -> None:
    """Store a task's trajectory text (from :func:`trajectory_text`) atomically.

    Whatever else holds the entry's name (a FIFO, an empty folder: never a trajectory, and read as
    damaged) is removed first; a symlink is replaced, not written through.
    """
    path = trajectory_path(folder, key)
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        mode = None
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
        try:
            os.rmdir(path) if stat.S_ISDIR(mode) else os.unlink(path)
        except OSError as exc:
            raise OutputPathError(f"cannot store {path}: {exc.strerror or exc} (it is not a file)") from None
    write_text_atomic(path, text)


def read_regular_file(path: str | Path, *, limit: int = _MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file, opened without following a symlink and without blocking.

    Raises
    ------
    FileNotFoundError
        If there is nothing at ``path``.
    ResultsFormatError
        If it is a symlink, a FIFO, a device or a folder, larger than ``limit`` bytes, or unreadable.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise
    except OSError as exc:
        why = "a symlink" if exc.errno == errno.ELOOP else (exc.strerror or str(exc))
        raise ResultsFormatError(f"{path}: cannot read: {why}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
            raise ResultsFormatError(f"{path}: cannot read: {kind}")
        if st.st_size > limit:
            raise ResultsFormatError(f"{path}: cannot read: {st.st_size} bytes, more than {limit}")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            return fh.read(limit + 1)
    except OSError as exc:
        raise ResultsFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def _checked_payload(path: Path, data: bytes) -> bytes:
    """The JSON of a stored trajectory after checking its leading checksum."""
    n = len(_CHECKSUM_HEAD)
    digest, sep = data[n:n + 64], data[n + 64:n + 67]
    if not data.startswith(_CHECKSUM_HEAD) or sep != b'", ':
        raise ResultsFormatError(f"{path}: no checksum (not written by this gustctl, or damaged)")
    if hashlib.sha256(b"{" + data[n + 67:]).hexdigest().encode() != digest:
        raise ResultsFormatError(f"{path}: checksum mismatch (the file was changed or damaged)")
    return data


def _check_contents(traj: Trajectory) -> str | None:
    """What is wrong with a parsed trajectory's arrays and scalars (``None``: nothing)."""
    import numpy as np

    from ..trajectory import ARRAY_FIELDS

    t = np.asarray(traj.t)
    if t.ndim != 1 or t.size < 2:
        return f"t has shape {t.shape}, expected at least two nodes"
    for name in ARRAY_FIELDS:
        a = np.asarray(getattr(traj, name))
        if a.shape != t.shape:
            return f"{name} has shape {a.shape}, expected {t.shape} (one value per node)"
        if not np.all(np.isfinite(a)):
            return f"{name} has non-finite values"
    if not np.all(np.diff(t) > 0):
        return "t does not increase"
    if not (np.isfinite(traj.cost) and np.isfinite(traj.cl_ref)):
        return "cost or cl_ref is not finite"
    te = np.asarray(traj.terminal_error)
    if te.shape != (2,) or not np.all(np.isfinite(te)):
        return "terminal_error is not two finite numbers"
    if traj.sampled:
        ts, us = np.asarray(traj.t_samples), np.asarray(traj.u_samples)
        if ts.ndim != 1 or ts.shape != us.shape or not (np.all(np.isfinite(ts)) and np.all(np.isfinite(us))):
            return "t_samples and u_samples are not finite arrays of one length"
    front = traj.meta.get("frontier")
    if front is not None:
        try:
            series = [np.asarray(front[k], dtype=float) for k in ("eps_theta", "cost", "theta_error")]
            ok = (len({s.shape for s in series}) == 1 and series[0].ndim == 1
                  and all(np.all(np.isfinite(s)) for s in series) and np.isfinite(float(front["free_theta_error"])))
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            return "meta.frontier is not finite series of one length"
    return None


def read_trajectory(folder: str | Path, key: str) -> Trajectory:
    """Read and check the stored trajectory of task ``key``.

    The file must be a regular file (a symlink, FIFO or device is not read), carry a checksum
    that matches its content, name the task it was stored for, and hold finite arrays of one
    length per node.

    Raises
    ------
    FileNotFoundError
        If nothing is stored for it.
    ResultsFormatError
        If the file is unreadable, not JSON, not a trajectory, changed since it was written, or
        stored for another task.
    """
    path = trajectory_path(folder, key)
    raw = read_regular_file(path)
    try:
        data = json.loads(_checked_payload(path, raw))
    except ValueError as exc:                     # also UnicodeDecodeError
        raise ResultsFormatError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ResultsFormatError(f"{path}: not a trajectory (expected a JSON object)")
    if data.get("task_key") != key:
        raise ResultsFormatError(f"{path}: stored for task {data.get('task_key')!r}, not {key!r}")
    try:
        traj = Trajectory.from_dict(data)
    except (ValueError, TypeError, KeyError) as exc:
        raise ResultsFormatError(f"{path}: not a trajectory: {exc}") from None
    problem = _check_contents(traj)
    if problem:
        raise ResultsFormatError(f"{path}: not a valid trajectory: {problem}")
    return traj


def remove_stale(folder: str | Path, keep: set[str]) -> int:
    """Delete what gustctl wrote and no longer needs: stored trajectories (``KEY.json``) of tasks
    not in ``keep``, and leftover temporary files of its own writes. Nothing else is touched.

    Call it holding :func:`locked`. Returns how many files were removed.
    """
    removed = 0
    out = Path(folder)
    candidates = [(out / TRAJECTORIES, e) for e in os.scandir(out / TRAJECTORIES)
                  if _KEY_TMP.match(e.name) or (_KEY_FILE.match(e.name) and e.name[: -len(_SUFFIX)] not in keep)]
    candidates += [(out, e) for e in os.scandir(out) if _ROOT_TMP.match(e.name)]
    for where, entry in candidates:
        if entry.is_dir(follow_symlinks=False):
            continue
        try:
            os.unlink(where / entry.name)            # a symlink: the link goes, not its target
            removed += 1
        except FileNotFoundError:
            pass
    return removed


def write_study_file(folder: str | Path, text: str) -> None:
    """Keep the study as given beside its results."""
    write_text_atomic(Path(folder) / STUDY_FILE, text)


def _averaged(metrics: dict[str, dict[str, Any]]) -> list[str]:
    return [k for k, m in metrics.items() if m.get("averaged", True)]


def _csv_text(columns: list[str], lines: Iterable[dict[str, Any]]) -> str:
    """CSV text of ``lines`` under ``columns`` (None as an empty cell, text cells guarded:
    :func:`csv_safe`), LF line ends."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for line in lines:
        w.writerow({k: csv_safe("" if line.get(k) is None else line.get(k)) for k in columns})
    return buf.getvalue()


def write_results(folder: str | Path, *, study: dict[str, Any], run: dict[str, Any],
                  metrics: dict[str, dict[str, str]], rows: list[dict[str, Any]],
                  failures: list[dict[str, Any]], frontiers: list[dict[str, Any]] | None = None,
                  truth: list[str] | tuple[str, ...] = (), timing: list[dict[str, Any]] | None = None,
                  timing_metrics: dict[str, dict[str, Any]] | None = None,
                  run_timing: dict[str, dict[str, Any]] | None = None) -> None:
    """Write ``results.json`` (with :data:`FORMAT_VERSION`), ``results.csv`` and ``timing.csv``
    (module notes).

    Parameters
    ----------
    folder : path
    study, run, metrics, rows, failures, frontiers
        The sections of ``results.json``; ``rows`` (and ``metrics``) without timing.
    truth : sequence of str
        The ``truth_NAME`` columns of both CSV files, after ``gust``.
    timing : list of dict, optional
        One per row of ``rows``, in order: its timing metrics (``timing_metrics``, means over seeds,
        with ``_std``), the columns of ``timing.csv`` after the row's identifying ones. Default none
        (empty cells).
    timing_metrics : dict, optional
        Timing metric name -> ``{"description", "unit", "averaged"}``, in column order (``run.timing.metrics``).
    run_timing : dict, optional
        Trajectory key -> that run's ``Trajectory.timing`` [s, counts] (``run.timing.runs``).
    """
    if timing is not None and len(timing) != len(rows):
        raise ValueError(f"timing: {len(timing)} entries for {len(rows)} rows; give one per row")
    out = Path(folder)
    timing_metrics = dict(timing_metrics or {})
    run = {**run, "timing": {"file": TIMING_CSV, "metrics": timing_metrics, "runs": dict(run_timing or {})}}
    write_json_atomic(out / RESULTS_JSON, {"format": FORMAT_VERSION, "study": study, "run": run,
                                           "metrics": metrics, "rows": rows, "failures": failures,
                                           "frontiers": list(frontiers or [])})
    failed = ({**f, "status": f"failed ({f['failed']}): {f['error']}"} for f in failures)
    write_text_atomic(out / RESULTS_CSV, _csv_text(csv_columns(list(metrics), truth, _averaged(metrics)),
                                                   [*rows, *failed]))
    ids = id_columns(truth)
    lines = [{**{k: row.get(k) for k in ids}, **(timing[i] if timing is not None else {})}
             for i, row in enumerate(rows)]
    write_text_atomic(out / TIMING_CSV, _csv_text(timing_columns(timing_metrics, truth, _averaged(timing_metrics)),
                                                  lines))


#: A text cell that a spreadsheet would run as a formula (``=``, ``+``, ``-``, ``@``, tab or carriage
#: return first), after any quotes: what :func:`csv_safe` guards.
_GUARDED = re.compile(r"'*[=+\-@\t\r]")


def csv_safe(value: Any) -> Any:
    """A text cell that a spreadsheet would run as a formula (``=``, ``+``, ``-``, ``@``, tab or
    carriage return first) with a leading ``'``, so it stays text; numbers are unchanged.

    A cell that starts with quotes before one of those characters (``'=P``) gets one more too, so
    that every guarded cell is one leading quote more than what was written, and
    :func:`csv_unguard` undoes the guard exactly.
    """
    if isinstance(value, str) and _GUARDED.match(value):
        return "'" + value
    return value


def csv_unguard(text: str) -> str:
    """A text cell of ``results.csv`` or ``timing.csv`` as it was before :func:`csv_safe`: the one
    leading ``'`` the guard adds before quotes and a formula character removed, anything else as it
    is (``'-P`` -> ``-P``, ``''=P`` -> ``'=P``, ``'P`` -> ``'P``)."""
    if text.startswith("'") and _GUARDED.match(text, 1):
        return text[1:]
    return text


def _wrong_format(file: Path, found: Any) -> None:
    raise ResultsFormatError(f"{file}: results format {found!r}, this gustctl reads "
                             f"{FORMAT_VERSION}; run `gustctl run` again to rewrite it")


def read_results(folder: str | Path) -> dict[str, Any]:
    """Read and check ``results.json``: its format version, sections and rows.

    Returns
    -------
    dict
        ``format``, ``study``, ``run``, ``metrics``, ``rows``, ``failures``, ``frontiers``.

    Raises
    ------
    ResultsFormatError
        Naming the folder or file and what is wrong.
    """
    path = Path(folder)
    if not path.is_dir():
        raise ResultsFormatError(f"{path}: not a results folder (no such folder)")
    file = path / RESULTS_JSON
    try:
        data = json.loads(read_regular_file(file))
    except FileNotFoundError:
        raise ResultsFormatError(f"{path}: not a results folder (no {RESULTS_JSON}; run `gustctl run` first)") \
            from None
    except ResultsFormatError:
        raise
    except OSError as exc:
        raise ResultsFormatError(f"{file}: cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ResultsFormatError(f"{file}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ResultsFormatError(f"{file}: expected a JSON object with keys {', '.join(_REQUIRED)}")
    if "format" in data and data["format"] != FORMAT_VERSION:     # an older folder: say so, not what it lacks
        _wrong_format(file, data["format"])
    for key, typ in _REQUIRED.items():
        if not isinstance(data.get(key), typ):
            raise ResultsFormatError(f"{file}: {key}: missing or not a {'table' if typ is dict else 'list'}")
    for i, row in enumerate(data["rows"]):
        missing = [k for k in _ROW_KEYS if not isinstance(row, dict) or k not in row]
        if missing:
            raise ResultsFormatError(f"{file}: rows[{i}]: missing {', '.join(missing)}")
    if data.get("format") != FORMAT_VERSION:
        _wrong_format(file, data.get("format"))
    timing = data["run"].get("timing", {})
    if not (isinstance(timing, dict) and all(isinstance(timing.get(k, {}), dict) for k in ("metrics", "runs"))):
        raise ResultsFormatError(f"{file}: run.timing: expected a table with tables metrics and runs")
    if not isinstance(data.get("frontiers"), list):
        raise ResultsFormatError(f"{file}: frontiers: missing or not a list")
    for i, fr in enumerate(data["frontiers"]):
        missing = [k for k in _FRONTIER_KEYS if not isinstance(fr, dict) or k not in fr]
        if missing:
            raise ResultsFormatError(f"{file}: frontiers[{i}]: missing {', '.join(missing)}")
    return data
