"""Stored study results, read back for a report (never recomputed).

A results directory written by :func:`gustctl.study.run_study` holds
``results.json`` (study, run provenance, metrics, score rows, failures) and
``trajectories/KEY.json``. :func:`load_results` reads the first and checks its
shape; :meth:`StudyResults.trajectory` loads trajectories lazily, each once.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..trajectory import Trajectory

__all__ = ["ReportError", "StudyResults", "CaseInfo", "load_results", "REFERENCES"]

#: Rows every case has: the uncontrolled wing and the case's optimum.
REFERENCES = ("none", "optimal")

_REQUIRED = {"study": dict, "run": dict, "metrics": dict, "rows": list, "failures": list}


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
    """

    case: str
    gust_ratio: float
    gust_width: float
    pitch_axis: float
    gust: str
    optimum: str
    baseline: str

    @property
    def title(self) -> str:
        """``GR 0.5, W = 3c, x_C = 0.25c, sine-squared``."""
        return (f"GR {self.gust_ratio:g}, W = {self.gust_width:g}c, x_C = {self.pitch_axis:g}c, "
                f"{self.gust}")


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
    missing : dict
        Trajectory key -> why it could not be read (filled while figures are drawn).
    """

    path: Path
    study: dict[str, Any]
    run: dict[str, Any]
    metrics: dict[str, dict[str, str]]
    rows: list[dict[str, Any]]
    failures: list[dict[str, Any]]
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
    def controller_labels(self) -> list[str]:
        """``none``, ``optimal``, then the study's controllers in the study's order."""
        labels = list(REFERENCES) + [str(c["label"]) for c in self.study.get("controllers", [])]
        for row in self.rows:                                  # labels only the rows know
            if row["controller"] not in labels:
                labels.append(row["controller"])
        return labels

    def controller_spec(self, label: str) -> dict[str, Any]:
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
                                             optimum=row["optimum"], baseline=row["baseline"])
        return list(seen.values())

    def trajectory(self, key: str) -> Trajectory | None:
        """The stored trajectory ``trajectories/KEY.json``, or None (and noted in ``missing``)."""
        if key in self._trajectories:
            return self._trajectories[key]
        if key in self.missing:
            return None
        path = self.path / "trajectories" / f"{key}.json"
        try:
            traj = Trajectory.from_json(path)
        except (OSError, ValueError, KeyError, TypeError) as exc:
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
    """Read and check ``RESULTS_DIR/results.json``.

    Parameters
    ----------
    results_dir : path
        A directory written by :func:`gustctl.study.run_study`.

    Returns
    -------
    StudyResults

    Raises
    ------
    ReportError
        If the directory or its ``results.json`` is missing, unreadable or malformed;
        the message names the path.
    """
    path = Path(results_dir)
    if not path.is_dir():
        raise ReportError(f"{path}: not a results directory (no such directory)")
    file = path / "results.json"
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ReportError(f"{path}: not a results directory (no results.json; run `gustctl run` first)") from None
    except OSError as exc:
        raise ReportError(f"{file}: cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ReportError(f"{file}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ReportError(f"{file}: expected a JSON object with keys {', '.join(_REQUIRED)}")
    for key, typ in _REQUIRED.items():
        if not isinstance(data.get(key), typ):
            raise ReportError(f"{file}: {key}: missing or not a {'table' if typ is dict else 'list'}")
    need = ("group", "case", "gust_ratio", "gust_width", "pitch_axis", "gust", "controller", "trajectories",
            "optimum", "baseline")
    rows = []
    for i, row in enumerate(data["rows"]):
        if not isinstance(row, dict) or any(k not in row for k in need):
            missing = [k for k in need if not isinstance(row, dict) or k not in row]
            raise ReportError(f"{file}: rows[{i}]: missing {', '.join(missing)}")
        row = dict(row)
        for m in data["metrics"]:
            row[m] = _number(row.get(m))
            row[m + "_std"] = _number(row.get(m + "_std", 0.0))
        row["n_seeds"] = int(row.get("n_seeds") or 1)
        row["controller"] = str(row["controller"])
        rows.append(row)
    failures = [f for f in data["failures"] if isinstance(f, dict)]
    return StudyResults(path=path, study=data["study"], run=data["run"], metrics=data["metrics"], rows=rows,
                        failures=failures)
