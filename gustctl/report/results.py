"""Stored study results, read back for a report (never recomputed).

A results folder written by :func:`gustctl.study.run_study` is read through
:mod:`gustctl.study.store`, which owns its format: :func:`load_results` reads and
checks ``results.json``; :meth:`StudyResults.trajectory` loads the stored
trajectories lazily, each once, checking that each is the one its key names;
:meth:`StudyResults.run_timing` gives a run's command times, which live in
``results.json``'s ``run`` section (``run.timing.runs``), not in the rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..hardware import FIELD_NAMES, Hardware
from ..hardware import field as hardware_field
from ..study import store
from ..study.spec import truth_text
from ..trajectory import Trajectory

__all__ = ["ReportError", "StudyResults", "CaseInfo", "load_results", "REFERENCES"]

#: Rows every case has: the uncontrolled wing and the case's optimum.
REFERENCES = ("none", "optimal")

class ReportError(ValueError):
    """A results directory that cannot be reported; the message names the path."""


@dataclass(frozen=True)
class CaseInfo:
    """One physical case of a study (what fixes the plant), with its reference runs.

    Attributes
    ----------
    case : str
        The runner's case id.
    gust_ratio : float
    gust_width : float
        Gust width ``W/c`` [chords].
    pitch_axis : float
        Pitch axis ``x_C/c`` [chords from the leading edge].
    gust : str
        Gust profile name.
    optimum, baseline : str
        Trajectory keys of the optimal and the uncontrolled run.
    truth : tuple of (str, float)
        The model parameters in which the wing that flew differs from the design model
        (empty: none; the row's ``truth``).
    """

    case: str
    gust_ratio: float
    gust_width: float
    pitch_axis: float
    gust: str
    optimum: str
    baseline: str
    truth: tuple[tuple[str, float], ...] = ()

    @property
    def title(self) -> str:
        """``GR 0.5, W = 3c, x_C = 0.25c, sine-squared`` (and ``, truth tau1=0.3`` for a mismatch)."""
        return (f"GR {self.gust_ratio:g}, W = {self.gust_width:g}c, x_C = {self.pitch_axis:g}c, "
                f"{self.gust}" + (f", {truth_text(self.truth)}" if self.truth else ""))


@dataclass
class StudyResults:
    """The content of one results directory.

    Attributes
    ----------
    path : Path
        The results directory.
    study, run : dict
        ``results.json["study"]`` and ``["run"]`` (spec and provenance).
    metrics : dict
        Metric name -> ``{"description", "unit"}``, in column order.
    rows : list of dict
        Score rows (one per case, controller and sensor set-up).
    failures : list of dict
        Failed tasks with their error.
    frontiers : list of dict
        ``results.json["frontiers"]``: per case and hardware label, the optimum of the
        tolerance family J*(eps) through that actuator (``eps_theta``, ``cost``,
        ``theta_error``, ``free_theta_error``; :mod:`gustctl.study.store`).
    missing : dict
        Trajectory key -> why it could not be read (filled while figures are drawn).
    """

    path: Path
    study: dict[str, Any]
    run: dict[str, Any]
    metrics: dict[str, dict[str, str]]
    rows: list[dict[str, Any]]
    failures: list[dict[str, Any]]
    frontiers: list[dict[str, Any]] = field(default_factory=list)
    missing: dict[str, str] = field(default_factory=dict)
    _trajectories: dict[str, Trajectory] = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        """The study's name."""
        return str(self.study.get("name", self.path.name))

    @property
    def figures(self) -> list[str]:
        """Figure kinds the study asks for, in order."""
        return [str(f) for f in self.study.get("figures", ["lift"])]

    @property
    def sample_rate(self) -> float | str:
        """The study's default sample rate [Hz] or ``"continuous"`` (what the report states)."""
        return self.study.get("sample_rate", "continuous")

    def hardware_keys(self) -> list[str]:
        """The ``hardware_key`` of the feedback rows, in row order (each once): what rows are grouped by."""
        out: list[str] = []
        for row in self.rows:
            if row["controller"] not in REFERENCES and row["hardware_key"] not in out:
                out.append(row["hardware_key"])
        return out

    def hardware_labels(self) -> list[str]:
        """The ``hardware`` labels of the feedback rows, in row order (each once)."""
        out: list[str] = []
        for row in self.rows:
            if row["controller"] not in REFERENCES and row["hardware"] not in out:
                out.append(row["hardware"])
        return out

    def frontier(self, case: str, hardware_key: str) -> dict[str, Any] | None:
        """The frontier of a case through a row's hardware (matched by ``hardware_key``), or None."""
        for f in self.frontiers:
            if f["case"] == case and f["hardware_key"] == hardware_key:
                return f
        return None

    @property
    def controller_labels(self) -> list[str]:
        """``none``, ``optimal``, then the study's controllers in the study's order."""
        labels = list(REFERENCES) + [str(c["label"]) for c in self.study.get("controllers", [])]
        for row in self.rows:                                  # labels only the rows know
            if row["controller"] not in labels:
                labels.append(row["controller"])
        return labels

    def controller_entry(self, label: str) -> dict[str, Any]:
        """The study's entry for a controller label (``{}`` for the references)."""
        for c in self.study.get("controllers", []):
            if c.get("label") == label:
                return c
        return {}

    def cases(self) -> list[CaseInfo]:
        """Physical cases in study order (each once, whatever group it appears in)."""
        seen: dict[str, CaseInfo] = {}
        for row in self.rows:
            if row["case"] not in seen:
                seen[row["case"]] = CaseInfo(case=row["case"], gust_ratio=float(row["gust_ratio"]),
                                             gust_width=float(row["gust_width"]),
                                             pitch_axis=float(row["pitch_axis"]), gust=str(row["gust"]),
                                             optimum=row["optimum"], baseline=row["baseline"],
                                             truth=tuple(sorted((str(k), float(v))
                                                                for k, v in (row.get("truth") or {}).items())))
        return list(seen.values())

    def run_timing(self, key: str) -> dict[str, Any] | None:
        """The timing of the stored run ``key`` as measured on the machine that computed it
        (``results.json`` ``run.timing.runs``: ``command_median_s``, ``command_p99_s``,
        ``command_max_s``, ``sample_period_s`` [s], ``samples``, ``deadline_misses``, ``prepare_*``),
        or None where none is recorded (a reference run, results written without timing)."""
        timing = self.run.get("timing")
        runs = timing.get("runs") if isinstance(timing, dict) else None
        t = runs.get(key) if isinstance(runs, dict) else None
        return t if isinstance(t, dict) else None

    def trajectory(self, key: str) -> Trajectory | None:
        """The stored trajectory of task ``key`` (checked), or None (and noted in ``missing``)."""
        if key in self._trajectories:
            return self._trajectories[key]
        if key in self.missing:
            return None
        try:
            traj = store.read_trajectory(self.path, key)
        except (OSError, ValueError) as exc:
            self.missing[key] = f"{type(exc).__name__}: {exc}"
            return None
        self._trajectories[key] = traj
        return traj


def _number(v: Any) -> float:
    """A stored metric as float (JSON null, for a non-finite value, becomes NaN)."""
    if v is None or isinstance(v, bool):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def load_results(results_dir: str | Path) -> StudyResults:
    """Read and check a results folder (through :mod:`gustctl.study.store`).

    Parameters
    ----------
    results_dir : path
        A folder written by :func:`gustctl.study.run_study`.

    Returns
    -------
    StudyResults

    Raises
    ------
    ReportError
        If the folder or its ``results.json`` is missing, unreadable, malformed or of
        another format version; the message names the path.
    """
    path = Path(results_dir)
    try:
        data = store.read_results(path)
    except store.ResultsFormatError as exc:
        raise ReportError(str(exc)) from None
    rows = []
    for row in data["rows"]:
        row = dict(row)
        for m in data["metrics"]:
            row[m] = _number(row.get(m))
            row[m + "_std"] = _number(row.get(m + "_std", 0.0))
        row["n_seeds"] = int(row.get("n_seeds") or 1)
        row["controller"] = str(row["controller"])
        row["hardware"] = str(row["hardware"])
        try:                                  # every hardware field, as the Hardware value holds it
            hw = Hardware.from_dict({k: row.get(k, hardware_field(k).default) for k in FIELD_NAMES})
        except ValueError as exc:
            raise ReportError(f"{path}: a row's hardware: {exc}") from None
        row.update(hw.to_dict())
        row["hardware_key"] = hw.key
        # Format 3 names, kept for report code not yet reading format 4 (drop them once none does).
        row.setdefault("noise", row["noise_cl"])
        row.setdefault("cost_ratio", row.get("cost_ratio_paper", math.nan))
        rows.append(row)
    failures = [f for f in data["failures"] if isinstance(f, dict)]
    frontiers = []
    for f in data["frontiers"]:
        f = dict(f)
        for k in ("eps_theta", "cost", "theta_error"):
            f[k] = [_number(v) for v in f[k]]
        f["free_theta_error"] = _number(f["free_theta_error"])
        frontiers.append(f)
    return StudyResults(path=path, study=data["study"], run=data["run"], metrics=data["metrics"], rows=rows,
                        failures=failures, frontiers=frontiers)
