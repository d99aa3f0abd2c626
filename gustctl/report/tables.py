"""The tables of a report, as data: score tables per case, parameters, controllers.

Both writers (HTML and PDF) render these same objects, so the two formats show
the same numbers, formatted once by :func:`format_value`.

Best values
-----------
In each column the best value is marked: the largest ``efficiency``, the smallest
magnitude of every other metric. Candidates are the compared controllers: the
references ``none`` and ``optimal`` are excluded when at least two other
controllers are in the table, compete with a single one, and a table of the
references alone is not marked (the optimum is best on J by construction, doing
nothing is best on effort). A row whose ``J < J*`` only because it misses the
terminal constraints (``below_optimum_by_constraint_violation``) is flagged and
never marked best on the columns derived from J (cost, cost ratio, efficiency):
it has not beaten the optimum, it has solved an easier problem. Ties are all
marked; a column where every candidate ties is not marked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from .results import REFERENCES, StudyResults

__all__ = ["Column", "ScoreTable", "score_tables", "format_value", "score_columns", "parameter_rows",
           "controller_rows", "run_rows", "sensor_title", "J_COLUMNS", "PARAMETER_UNITS", "SCORE_LEGEND_TEXT"]

#: Columns derived from J; a row flagged ``below_optimum_by_constraint_violation`` is never best on these.
J_COLUMNS = ("cost", "cost_ratio", "efficiency")

#: Larger is better for these metrics; smaller magnitude for all others.
HIGHER_IS_BETTER = ("efficiency",)

#: Column order: the terminal errors stand beside J, so that a low J is read with them.
_ORDER = ("cost", "terminal_theta_error", "terminal_theta_dot_error", "cost_ratio", "efficiency",
          "peak_lift_error", "rms_u", "peak_u", "peak_pitch", "u_distance")

# metric -> (HTML label, plain-text label for the PDF); units come from results.json.
_LABELS = {
    "cost": ("J", "J"),
    "terminal_theta_error": ("θ(t<sub>f</sub>) − θ<sub>ref</sub>", "θ(tf) − θref"),
    "terminal_theta_dot_error": ("θ̇(t<sub>f</sub>)", "dθ/dt(tf)"),
    "cost_ratio": ("J / J*", "J / J*"),
    "efficiency": ("efficiency", "efficiency"),
    "peak_lift_error": ("max |C<sub>L</sub> − C<sub>L,ref</sub>|", "max |CL − CL,ref|"),
    "rms_u": ("RMS u", "RMS u"),
    "peak_u": ("max |u|", "max |u|"),
    "peak_pitch": ("max |θ − θ<sub>ref</sub>|", "max |θ − θref|"),
    "u_distance": ("‖u − u*‖ / ‖u*‖", "‖u − u*‖ / ‖u*‖"),
}

#: Units of the model parameters (``MGKParams.to_dict``), for the parameter table.
PARAMETER_UNITS = {
    "chord": "m", "speed": "m/s", "tau1": "s", "tau2": "s", "a1": "1/rad", "a2": "1/rad", "alpha0": "rad",
    "sigma": "rad", "theta_ref": "rad", "q_ref": "-", "cl_ref": "-", "pitch_axis": "chords",
    "semichord": "m", "a": "-", "k": "m", "added_mass_gain": "s²/rad",
}
_ANGLES = {"alpha0", "sigma", "theta_ref"}


#: How to read a score table (plain text; the HTML writer has its own markup of the same words).
SCORE_LEGEND_TEXT = (
    "One table per case and sensor set-up; controllers as rows. Bold on green: the best value of its column "
    "(largest efficiency, smallest magnitude otherwise) among the compared controllers; the references none (J0) "
    "and optimal (J*) compete only with a single compared controller, and tables of the references alone are not "
    "marked. † on an amber row: J < J* only because the run misses the terminal constraints θ(tf) = θref, "
    "dθ/dt(tf) = 0 (see the terminal errors beside J) - not an improvement on the optimum, never marked best on "
    "J, J/J* or efficiency. Rows over several noise seeds show the mean with ± one standard deviation below it.")


def format_value(v: Any) -> str:
    """A table number: 4 significant digits, ``—`` for a missing (non-finite) value.

    The PDF tests look for exactly these strings in the extracted text.
    """
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    x = float(v)
    if not math.isfinite(x):
        return "—"
    if x == 0.0:
        return "0"
    return f"{x:.4g}"


def _format_std(v: float) -> str:
    return "± " + (f"{v:.2g}" if math.isfinite(v) and v != 0 else format_value(v))


@dataclass(frozen=True)
class Column:
    """A metric column: ``key`` in the rows, labels for HTML and plain text, unit, description."""

    key: str
    html_label: str
    text_label: str
    unit: str
    description: str


def score_columns(results: StudyResults) -> list[Column]:
    """The metric columns of the score tables, in display order."""
    keys = [k for k in _ORDER if k in results.metrics] + [k for k in results.metrics if k not in _ORDER]
    cols = []
    for k in keys:
        meta = results.metrics[k]
        html_label, text_label = _LABELS.get(k, (k, k.replace("_", " ")))
        unit = str(meta.get("unit", "")).replace("^2", "²")
        cols.append(Column(k, html_label, text_label, unit, str(meta.get("description", ""))))
    return cols


@dataclass
class ScoreTable:
    """The score table of one case and sensor set-up.

    Attributes
    ----------
    group : str
        The study's case group.
    case : str
        Case id.
    title : str
        Readable case description.
    sensors : str
        Readable sensor set-up of the compared controllers ("" for the references only).
    rows : list of dict
        Score rows, references first.
    columns : list of Column
    best : dict
        Column key -> indices of rows holding the best value.
    flagged : set of int
        Rows with ``J < J*`` only by violating the terminal constraints.
    seeded : bool
        Whether any row is a mean over several seeds.
    """

    group: str
    case: str
    title: str
    sensors: str
    rows: list[dict[str, Any]]
    columns: list[Column]
    best: dict[str, set[int]] = field(default_factory=dict)
    flagged: set[int] = field(default_factory=set)
    seeded: bool = False

    @property
    def anchor(self) -> str:
        """A stable id for links (``scores-<n>`` is set by the writer; this is a readable stem)."""
        return "".join(ch if ch.isalnum() else "-" for ch in f"{self.group}-{self.case}-{self.sensors}")

    def cell(self, i: int, key: str) -> tuple[str, str | None]:
        """Text of a metric cell: ``(value, "± std" or None)``."""
        row = self.rows[i]
        main = format_value(row[key])
        std = _format_std(row.get(key + "_std", 0.0)) if row["n_seeds"] > 1 else None
        return main, std

    @property
    def seeds_note(self) -> str:
        """``mean ± std over 5 seeds`` for tables with noisy rows, else ""."""
        counts = sorted({r["n_seeds"] for r in self.rows if r["n_seeds"] > 1})
        if not counts:
            return ""
        return f"mean ± std over {'/'.join(str(n) for n in counts)} seeds"

    def is_reference(self, i: int) -> bool:
        return self.rows[i]["controller"] in REFERENCES


def sensor_title(noise: float, sample_rate: float | None) -> str:
    """``C_L noise σ = 0.01, sampled at 200 Hz`` or ``noise-free, continuous``."""
    noise_txt = f"C_L noise σ = {noise:g}" if noise else "noise-free"
    rate_txt = f"sampled at {sample_rate:g} Hz" if sample_rate else "continuous"
    return f"{noise_txt}, {rate_txt}"


def _mark_best(table: ScoreTable) -> None:
    rows = table.rows
    table.flagged = {i for i, r in enumerate(rows) if r.get("below_optimum_by_constraint_violation")}
    table.seeded = any(r["n_seeds"] > 1 for r in rows)
    compared = [i for i in range(len(rows)) if not table.is_reference(i)]
    if not compared:
        return
    pool = compared if len(compared) >= 2 else list(range(len(rows)))
    for col in table.columns:
        cand = [i for i in pool if math.isfinite(rows[i][col.key])
                and not (col.key in J_COLUMNS and i in table.flagged)]
        if len(cand) < 2:
            continue
        if col.key in HIGHER_IS_BETTER:
            vals = {i: -rows[i][col.key] for i in cand}
        else:
            vals = {i: abs(rows[i][col.key]) for i in cand}
        best = min(vals.values())
        tol = 1e-9 * abs(best) + 1e-12           # ties to round-off (e.g. terminal errors of 1e-16)
        winners = {i for i in cand if vals[i] <= best + tol}
        if len(winners) < len(cand):
            table.best[col.key] = winners


def score_tables(results: StudyResults) -> list[ScoreTable]:
    """One table per (group, case, sensor set-up), in study order.

    The references of a case (``none``, ``optimal``) are repeated in each sensor
    set-up's table so that every table reads on its own.
    """
    columns = score_columns(results)
    cases = {c.case: c for c in results.cases()}
    order = {label: i for i, label in enumerate(results.controller_labels)}
    by_case: dict[tuple[str, str], dict[str, Any]] = {}
    for row in results.rows:
        entry = by_case.setdefault((row["group"], row["case"]), {"refs": [], "setups": {}})
        if row["controller"] in REFERENCES:
            entry["refs"].append(row)
        else:
            key = (float(row.get("noise") or 0.0), row.get("sample_rate"))
            entry["setups"].setdefault(key, []).append(row)
    tables = []
    for (group, case), entry in by_case.items():
        refs = sorted(entry["refs"], key=lambda r: order.get(r["controller"], len(order)))
        setups = entry["setups"] or {None: []}
        for key, others in setups.items():
            others = sorted(others, key=lambda r: order.get(r["controller"], len(order)))
            t = ScoreTable(group=group, case=case, title=cases[case].title,
                           sensors="" if key is None else sensor_title(*key), rows=refs + others,
                           columns=columns)
            _mark_best(t)
            tables.append(t)
    return tables


def run_rows(results: StudyResults) -> list[tuple[str, str]]:
    """Provenance of the run as (what, value) pairs."""
    run, study = results.run, results.study
    machine = run.get("machine", {})
    if isinstance(machine, dict):
        machine_txt = ", ".join(str(v) for v in (machine.get("platform"), machine.get("processor"),
                                                 f"{machine.get('cpus')} CPUs" if machine.get("cpus") else None)
                                if v)
        python = machine.get("python", "")
    else:
        machine_txt, python = str(machine), ""
    opt = study.get("optimal", {}) or {}
    rows = [
        ("gustctl version", str(run.get("gustctl_version", "?"))),
        ("date (UTC)", str(run.get("date", "?"))),
        ("machine", machine_txt or "?"),
        ("software", f"Python {python}, NumPy {run.get('numpy', '?')}, SciPy {run.get('scipy', '?')}"),
        ("executor", f"{run.get('executor', '?')}, {run.get('jobs', '?')} jobs; {run.get('computed', '?')} tasks "
                     f"computed, {run.get('cached', '?')} from cache, {_seconds(run.get('wall_s'))}"),
        ("preset", str(study.get("preset", run.get("preset", "?")))),
        ("overrides", ", ".join(f"{k} = {v}" for k, v in (study.get("overrides") or {}).items()) or "none"),
        ("time grid", f"{study.get('steps', '?')} RK4 steps per encounter"),
        ("optimum J*", f"{opt.get('method', '?')}, tolerance {opt.get('tol', '?')}"
                       + (f", at most {opt['max_iter']} iterations" if opt.get("max_iter") else "")),
        ("results", str(results.path.resolve())),
    ]
    return rows


def _seconds(v: Any) -> str:
    try:
        return f"{float(v):.1f} s"
    except (TypeError, ValueError):
        return "? s"


def parameter_rows(results: StudyResults) -> list[tuple[str, str, str, str]]:
    """Model parameters: (name, value, unit, provenance); angles also in degrees."""
    params = results.run.get("params", {}) or {}
    prov = results.run.get("provenance", {}) or {}
    overrides = results.study.get("overrides") or {}
    out = []
    for name, value in params.items():
        unit = PARAMETER_UNITS.get(name, "")
        text = format_value(value) if isinstance(value, (int, float)) else str(value)
        if name in _ANGLES and isinstance(value, (int, float)):
            text += f" ({math.degrees(value):.4g} deg)"
        source = str(prov.get(name, "derived" if name in ("semichord", "a", "k", "added_mass_gain") else ""))
        if name in overrides:
            source = f"study override ({source})" if source else "study override"
        out.append((name, text, unit, source))
    return out


def controller_rows(results: StudyResults) -> list[tuple[str, str, str]]:
    """(label, registry name, settings) of the references and the study's controllers."""
    opt = results.study.get("optimal", {}) or {}
    rows = [("none", "none", "the wing holds θ = θ_ref (uncontrolled, cost J0)"),
            ("optimal", "optimal", f"reference optimum J* ({opt.get('method', '?')}), "
                                   "meets θ(tf) = θ_ref, θ̇(tf) = 0")]
    for c in results.study.get("controllers", []):
        settings = ", ".join(f"{k} = {v}" for k, v in (c.get("settings") or {}).items()) or "defaults"
        rows.append((str(c.get("label", "?")), str(c.get("name", "?")), settings))
    return rows
