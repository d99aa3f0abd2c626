"""The results folder: its layout, writing it, and reading it back with checks.

One study run writes one folder::

    study.toml              the study as given
    trajectories/KEY.json   one trajectory per task, with its ``task_key`` (the cache)
    results.json            study, run provenance, metrics, score rows, failures
    results.csv             the score table
    .lock                   held while a run writes the folder

``results.json`` holds ``format``, ``study``, ``run``, ``metrics``, ``rows``,
``failures`` and ``frontiers``. Each row (also a line of ``results.csv``) names

* the case: ``group``, ``case``, ``gust_ratio``, ``gust_width`` [c], ``pitch_axis`` [c], ``gust``
  (the profile as the study wrote it: a turbulent gust whose realisation the seeds draw has no
  ``seed=`` here);
* the wing that flies: one column ``truth_NAME`` per model parameter that any case of the study
  mismatches (``study.truth_parameters``; SI units, radians), holding the value this row's
  truth flew with (the design value where its case does not mismatch it; the ``optimal`` row,
  the design model's optimum, carries its case's values), and in
  ``results.json`` also ``truth``, ``{name: value}`` of the case's mismatch (``{}``: none);
* the hardware: ``sample_rate`` (Hz, or ``"continuous"``), ``u_max`` (rad/s^2, or null: none),
  ``delay_samples`` (int), ``noise_cl`` [-], ``noise_theta`` [rad], ``noise_theta_dot`` [rad/s],
  and ``hardware``, a short label of these, equal exactly for rows with equal hardware
  (:func:`gustctl.study.spec.hardware_label`). The uncontrolled wing ``none`` (and the paper's
  optimum, the ``optimal`` row of a case without feedback rows) has no sensors and no actuator:
  ``"continuous"``, null, 0, noise-free; the ``optimal`` row of a case with feedback rows is the
  requirement optimum through one hardware's actuator and carries that hardware;
* the requirement: ``requirement``, the text of what every run of the case must achieve, and in
  ``results.json`` also ``requirement_settings`` (``terminal_tol`` [rad, rad/s] or ``"free"``,
  ``theta_max`` [rad], ``theta_dot_max`` [rad/s]; :class:`gustctl.requirement.Requirement`);
* the controller: ``controller`` (label), ``spec``, ``n_seeds``, ``seeds``;
* the verdict: ``rank`` (1 = best among the controllers of its case, hardware and requirement; ties
  share a rank; the rows that meet the requirement first; null for the references ``none`` and
  ``optimal``), ``ties_with`` (``results.json`` only: the labels it ties with),
  ``meets_requirement`` (every seed meets it) and ``requirement_miss`` (the worst miss in words);
* every metric of ``metrics`` (:data:`gustctl.study.scoring.METRICS`) and its ``_std`` over
  seeds (0 for one seed), among them ``cost`` [s], ``requirement_bound`` [s] (the requirement
  optimum of the case and hardware; the ``optimal`` row is its trajectory, null for ``none``),
  ``gap`` [-] (``cost / requirement_bound``), ``end_state_bound`` [s] and ``end_state_gap`` [-]
  (the optimum ending where the run ended: a diagnostic), ``suppression_db`` [dB]
  (``10 log10(J0 / J)``), ``cost_ratio_paper`` [-] (``J / J*`` of the paper's problem: fixed
  terminal state, unbounded, continuous-time optimum), ``peak_pitch`` [rad] and ``peak_theta_dot``
  [rad/s] (at the points the requirement is checked), and ``miss_NAME`` (by how much each part of
  the requirement is missed, the largest over seeds; :data:`gustctl.requirement.MISS_FIELDS`);
  ``seed_costs`` (``results.json`` only: ``J`` per seed, in ``seeds`` order); ``bound_exact``
  (true for sampled runs; false in continuous mode, where the piecewise-linear optimum on the
  run's grid bounds the run only up to the discretisation error, so a gap slightly below 1 can
  occur there; null for the references);
* ``trajectories``, ``bounds`` (end-state bounds per seed), ``yardsticks`` (requirement optima per
  seed), ``optimum`` (the paper's), ``baseline``: trajectory keys; ``status``.

``frontiers`` is a list with one entry per case and ``hardware`` label of the feedback
rows: ``{"case", "hardware", "sample_rate", "u_max", "eps_theta": [rad], "cost": [s],
"theta_error": [rad, |theta(tf) - theta_ref| reached], "free_theta_error": rad, "task"}``,
:data:`gustctl.study.plan.FRONTIER_POINTS` points from ``eps_theta = 0`` (the fixed end
through this actuator) to the free end's error, log-spaced. Rows with the same sample rate
and ``u_max`` but other noise share the numbers (the frontier does not depend on the sensors).

The study runner writes through this module and the report reads through it, so
the format lives in one place: :data:`FORMAT_VERSION` is stored in
``results.json`` and checked on reading. Every file is written atomically; a
trajectory is trusted only if it parses and names the task it was stored for
(:func:`read_trajectory`), so a truncated, emptied or swapped file is recomputed
rather than scored.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, TextIO

from ..fileio import OutputPathError, json_text, write_json_atomic, write_text_atomic
from ..trajectory import Trajectory

__all__ = ["FORMAT_VERSION", "STUDY_FILE", "RESULTS_JSON", "RESULTS_CSV", "TRAJECTORIES", "LOCK_FILE",
           "ResultsFormatError", "prepare_folder", "locked", "trajectory_path", "trajectory_text",
           "write_trajectory", "read_trajectory", "remove_stale", "write_study_file", "write_results",
           "read_results", "csv_columns"]

#: Version of the folder format, stored in ``results.json``; bump it when the layout changes.
FORMAT_VERSION = 6

STUDY_FILE, RESULTS_JSON, RESULTS_CSV, TRAJECTORIES, LOCK_FILE = (
    "study.toml", "results.json", "results.csv", "trajectories", ".lock")
_SUFFIX = ".json"

#: Columns of ``results.csv`` before the metrics, and after them.
_CSV_HEAD = ["group", "case", "gust_ratio", "gust_width", "pitch_axis", "gust", "sample_rate", "u_max",
             "delay_samples", "noise_cl", "noise_theta", "noise_theta_dot", "hardware", "requirement", "controller",
             "spec", "n_seeds", "rank", "meets_requirement", "requirement_miss"]
_CSV_TAIL = ["status"]

_REQUIRED = {"study": dict, "run": dict, "metrics": dict, "rows": list, "failures": list}
_ROW_KEYS = ("group", "case", "gust_ratio", "gust_width", "pitch_axis", "gust", "controller", "trajectories",
             "optimum", "baseline", "hardware", "sample_rate")
_FRONTIER_KEYS = ("case", "hardware", "eps_theta", "cost", "theta_error", "free_theta_error")


class ResultsFormatError(ValueError):
    """A results folder, or a file in it, that is missing or not in the expected format."""


def csv_columns(metrics: list[str], truth: list[str] | tuple[str, ...] = ()) -> list[str]:
    """Columns of ``results.csv`` for these metrics (each with its ``_std``) and ``truth_NAME`` columns."""
    at = _CSV_HEAD.index("gust") + 1
    return [*_CSV_HEAD[:at], *truth, *_CSV_HEAD[at:], *[m for k in metrics for m in (k, k + "_std")], *_CSV_TAIL]


def prepare_folder(folder: str | Path) -> Path:
    """Create the results folder (and ``trajectories/``); refuse a path that is not a folder."""
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"cannot write results to {str(out)!r}: it is a file, not a folder")
    try:
        (out / TRAJECTORIES).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(f"cannot create results folder {str(out)!r}: {exc.strerror or exc}") from None
    return out


@contextmanager
def locked(folder: str | Path, *, stream: TextIO | None = None) -> Iterator[None]:
    """Hold the folder's lock: one run writes a results folder at a time.

    A second run waits (saying so on ``stream``, default stderr) until the first has
    finished, then finds its results in the cache. The lock is an ``flock`` on
    ``.lock``, released by the kernel if the holder dies.
    """
    path = Path(folder) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise OutputPathError(f"cannot write results to {str(folder)!r}: {exc.strerror or exc}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"gustctl: {folder} is being written by another run; waiting for it to finish",
                  file=stream or sys.stderr, flush=True)
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)                                   # releases the lock


def trajectory_path(folder: str | Path, key: str) -> Path:
    """Where the trajectory of task ``key`` is stored."""
    return Path(folder) / TRAJECTORIES / f"{key}{_SUFFIX}"


def trajectory_text(trajectory: Trajectory, key: str, **extra: Any) -> str:
    """The stored form of a task's trajectory: its JSON with ``task_key`` (and ``extra``) added.

    Made where the task ran, so that the process collecting results only writes bytes.
    """
    return json_text({**trajectory.to_dict(), "task_key": key, **extra})


def write_trajectory(folder: str | Path, key: str, text: str) -> None:
    """Store a task's trajectory text (from :func:`trajectory_text`) atomically."""
    write_text_atomic(trajectory_path(folder, key), text)


def read_trajectory(folder: str | Path, key: str) -> Trajectory:
    """Read and check the stored trajectory of task ``key``.

    Raises
    ------
    FileNotFoundError
        If nothing is stored for it.
    ResultsFormatError
        If the file is unreadable, not JSON, not a trajectory, or stored for another task.
    """
    path = trajectory_path(folder, key)
    try:
        data = json.loads(path.read_bytes())
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise ResultsFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:                     # also UnicodeDecodeError
        raise ResultsFormatError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ResultsFormatError(f"{path}: not a trajectory (expected a JSON object)")
    if data.get("task_key") != key:
        raise ResultsFormatError(f"{path}: stored for task {data.get('task_key')!r}, not {key!r}")
    try:
        return Trajectory.from_dict(data)
    except (ValueError, TypeError, KeyError) as exc:
        raise ResultsFormatError(f"{path}: not a trajectory: {exc}") from None


def remove_stale(folder: str | Path, keep: set[str]) -> int:
    """Delete stored trajectories of tasks not in ``keep``, and leftover temporary files.

    Call it holding :func:`locked`. Returns how many files were removed.
    """
    removed = 0
    for path in (Path(folder) / TRAJECTORIES).iterdir():
        name = path.name
        stale_tmp = name.startswith(".") and name.endswith(".tmp")
        if stale_tmp or (name.endswith(_SUFFIX) and name[: -len(_SUFFIX)] not in keep):
            try:
                path.unlink()
                removed += 1
            except FileNotFoundError:
                pass
    return removed


def write_study_file(folder: str | Path, text: str) -> None:
    """Keep the study as given beside its results."""
    write_text_atomic(Path(folder) / STUDY_FILE, text)


def write_results(folder: str | Path, *, study: dict[str, Any], run: dict[str, Any],
                  metrics: dict[str, dict[str, str]], rows: list[dict[str, Any]],
                  failures: list[dict[str, Any]], frontiers: list[dict[str, Any]] | None = None,
                  truth: list[str] | tuple[str, ...] = ()) -> None:
    """Write ``results.json`` (with :data:`FORMAT_VERSION`) and ``results.csv`` (``truth``: its
    ``truth_NAME`` columns, after ``gust``)."""
    out = Path(folder)
    write_json_atomic(out / RESULTS_JSON, {"format": FORMAT_VERSION, "study": study, "run": run,
                                           "metrics": metrics, "rows": rows, "failures": failures,
                                           "frontiers": list(frontiers or [])})
    columns = csv_columns(list(metrics), truth)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    for f in failures:
        w.writerow({**{k: f.get(k, "") for k in columns}, "status": f"failed ({f['failed']}): {f['error']}"})
    write_text_atomic(out / RESULTS_CSV, buf.getvalue())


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
        data = json.loads(file.read_bytes())
    except FileNotFoundError:
        raise ResultsFormatError(f"{path}: not a results folder (no {RESULTS_JSON}; run `gustctl run` first)") \
            from None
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
    if not isinstance(data.get("frontiers"), list):
        raise ResultsFormatError(f"{file}: frontiers: missing or not a list")
    for i, fr in enumerate(data["frontiers"]):
        missing = [k for k in _FRONTIER_KEYS if not isinstance(fr, dict) or k not in fr]
        if missing:
            raise ResultsFormatError(f"{file}: frontiers[{i}]: missing {', '.join(missing)}")
    return data
