"""The tables of a report, as data: score tables per case, parameters, controllers.

Both writers (HTML and PDF) render these same objects, so the two formats show
the same numbers, formatted once by :func:`format_value`.

One table per case and hardware
-------------------------------
Controllers are compared only with the same hardware (sample rate, actuator bound
``u_max``, delay and the three sensor noises: the row's ``hardware`` label), so a
table holds one case and one hardware, with the case's references ``none`` and
``optimal`` repeated in each.

Best values (ranked results)
----------------------------
Results with matched bounds (rows with ``optimality_gap`` = J / J_bound, where
J_bound is the optimum with the run's own sample rate, ``u_max`` and terminal
state, ``docs/problem.md``, "The family of problems a bound needs") are ranked on
two columns only: the smallest ``optimality_gap`` and the largest
``suppression_db``, among the compared controllers of the table (the references
are shown, not ranked). Nothing is excluded: a run that misses the paper's fixed
terminal state is measured against the bound of the state it did reach. The
paper's ``J / J*`` (``cost_ratio_paper``) is shown for reference; it ranks nothing.
:func:`summary_rows` names the best controller per table and its margin.

Best values (older results)
---------------------------
Folders without ``optimality_gap`` keep the earlier marks: in each column the
largest ``efficiency``, the smallest magnitude of every other metric, the
references competing only with a single compared controller, and a row whose
``J < J*`` only because it misses the terminal constraints flagged (†) and never
marked best on the columns derived from J. Ties are all marked; a column where
every candidate ties is not marked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from .results import REFERENCES, StudyResults

__all__ = ["Column", "ScoreTable", "SummaryRow", "score_tables", "summary_rows", "format_value", "score_columns",
           "parameter_rows", "controller_rows", "run_rows", "hardware_rows", "sensor_title", "hardware_text",
           "setting", "default_sample_rate_text", "score_legend", "J_COLUMNS", "RANKED", "PARAMETER_UNITS",
           "SCORE_LEGEND_TEXT", "RANKED_LEGEND_TEXT", "SUMMARY_HEAD", "HARDWARE_HEAD",
           "summary_cells", "ControllerSettings", "controller_settings", "controller_defaults"]

#: Columns derived from J; in older results a row flagged ``below_optimum_by_constraint_violation``
#: is never best on these.
J_COLUMNS = ("cost", "cost_ratio", "efficiency")

#: The ranking columns of results with matched bounds (the only columns marked there).
RANKED = ("optimality_gap", "suppression_db")

#: Larger is better for these metrics; smaller magnitude for all others.
HIGHER_IS_BETTER = ("efficiency", "suppression_db")

#: Column order: the ranking first, then J with its bound and the terminal errors beside it.
_ORDER = ("optimality_gap", "suppression_db", "cost", "bound_cost", "terminal_theta_error",
          "terminal_theta_dot_error", "cost_ratio_paper", "cost_ratio", "efficiency", "peak_lift_error", "rms_u",
          "peak_u", "peak_pitch", "u_distance")

# metric -> (HTML label, plain-text label for the PDF); units come from results.json.
_LABELS = {
    "cost": ("J", "J"),
    "terminal_theta_error": ("θ(t<sub>f</sub>) − θ<sub>ref</sub>", "θ(tf) − θref"),
    "terminal_theta_dot_error": ("θ̇(t<sub>f</sub>)", "dθ/dt(tf)"),
    "cost_ratio": ("J / J*", "J / J*"),
    "optimality_gap": ("J / J<sub>bound</sub>", "J / Jbound"),
    "suppression_db": ("suppression<br>10 log<sub>10</sub>(J<sub>0</sub>/J)", "suppression"),
    "bound_cost": ("J<sub>bound</sub>", "Jbound"),
    "cost_ratio_paper": ("J / J* (paper)", "J / J* (paper)"),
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


#: How to read a ranked score table (results with matched bounds), plain text for both writers.
RANKED_LEGEND_TEXT = (
    "One table per case and hardware (sample rate, actuator bound, delay and sensor noises); controllers as rows. "
    "Bold on green: the best compared controller of the table on the optimality gap J / Jbound (smallest; Jbound is "
    "the optimum with the run's own sample rate, actuator bound and terminal state, so every noise-free run scores "
    ">= 1) and on the suppression 10 log10(J0/J) (largest). Only these two columns rank; the references none (J0) "
    "and optimal (J*) are shown, not ranked. J / J* (paper) is the cost over the optimum of the paper's problem "
    "(fixed terminal state, unbounded actuator, continuous time): a value below 1 is bought by missing the fixed "
    "terminal state, not a better controller. Rows over several noise seeds show the mean with ± one standard "
    "deviation below it.")

#: How to read a score table of older results (no matched bounds).
SCORE_LEGEND_TEXT = (
    "One table per case and sensor set-up; controllers as rows. Bold on green: the best value of its column "
    "(largest efficiency, smallest magnitude otherwise) among the compared controllers; the references none (J0) "
    "and optimal (J*) compete only with a single compared controller, and tables of the references alone are not "
    "marked. † on an amber row: J < J* only because the run misses the terminal constraints θ(tf) = θref, "
    "dθ/dt(tf) = 0 (see the terminal errors beside J) - not an improvement on the optimum, never marked best on "
    "J, J/J* or efficiency. Rows over several noise seeds show the mean with ± one standard deviation below it.")


def score_legend(tables: list["ScoreTable"]) -> str:
    """The legend of the score tables: ranked (matched bounds) or the older marks."""
    if any(t.ranked for t in tables):
        return RANKED_LEGEND_TEXT
    return SCORE_LEGEND_TEXT + (" These results predate the matched bounds (no optimality gap): run the study "
                                "again to rank controllers by J / Jbound." if tables else "")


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
    """The score table of one case and hardware.

    Attributes
    ----------
    group : str
        The study's case group.
    case : str
        Case id.
    title : str
        Readable case description.
    sensors : str
        Readable hardware of the compared controllers (every setting: sample rate,
        ``u_max``, delay, the three sensor noises; "" for the references only).
    rows : list of dict
        Score rows, references first.
    columns : list of Column
    best : dict
        Column key -> indices of rows holding the best value.
    flagged : set of int
        Older results only: rows with ``J < J*`` only by violating the terminal constraints.
    seeded : bool
        Whether any row is a mean over several seeds.
    ranked : bool
        Whether the rows carry ``optimality_gap`` (ranked on :data:`RANKED` only).
    hardware : str
        The rows' ``hardware`` label ("" in older results).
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
    ranked: bool = False
    hardware: str = ""

    @property
    def anchor(self) -> str:
        """A stable id for links (``scores-<n>`` is set by the writer; this is a readable stem)."""
        return "".join(ch if ch.isalnum() else "-" for ch in f"{self.group}-{self.case}-{self.sensors}")

    def cell(self, i: int, key: str) -> tuple[str, str | None]:
        """Text of a metric cell: ``(value, "± std" or None)``."""
        row = self.rows[i]
        main = format_value(row.get(key, math.nan))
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

    def mark(self, i: int, key: str) -> str:
        """`` †`` on the J columns of a flagged row (older results), else ""."""
        return " †" if i in self.flagged and key in J_COLUMNS else ""


# ---- hardware: every setting of a row's sensors and actuator -----------------------------------
#: Row key -> default where older results do not store it.
_HARDWARE_DEFAULTS = {"noise_cl": 0.0, "noise_theta": 0.0, "noise_theta_dot": 0.0, "sample_rate": None,
                      "u_max": None, "delay_samples": 0}


def setting(row: dict[str, Any], key: str) -> Any:
    """A hardware setting of a row (``noise_cl``, ``sample_rate``, ``u_max``, ...), older names understood.

    ``noise_cl`` was stored as ``noise`` before; a missing setting is its default
    (noise-free, continuous, unbounded, no delay). ``sample_rate`` is a float [Hz] or
    None (continuous; the string ``"continuous"`` is read as None).
    """
    if key == "noise_cl" and "noise_cl" not in row:
        v = row.get("noise")
    else:
        v = row.get(key, _HARDWARE_DEFAULTS.get(key))
    if key == "sample_rate" and (v in ("continuous", 0, 0.0) or v is None):
        return None
    if key in ("noise_cl", "noise_theta", "noise_theta_dot"):
        return float(v or 0.0)
    return v


def _rate_text(rate: Any) -> str:
    return "continuous" if rate is None else f"{float(rate):g} Hz"


def hardware_text(row: dict[str, Any]) -> str:
    """Every hardware setting of a row: ``200 Hz, u_max unbounded, no delay; noise σ C_L 0.01, θ 0 rad, θ̇ 0 rad/s``."""
    u_max = setting(row, "u_max")
    delay = int(setting(row, "delay_samples") or 0)
    noises = [setting(row, k) for k in ("noise_cl", "noise_theta", "noise_theta_dot")]
    parts = [_rate_text(setting(row, "sample_rate")),
             "u_max unbounded" if u_max is None else f"|u| <= {float(u_max):g} rad/s²",
             "no delay" if delay == 0 else f"delay {delay} sample{'s' if delay != 1 else ''}"]
    noise = ("noise-free sensors" if not any(noises) else
             f"noise σ: C_L {noises[0]:g}, θ {noises[1]:g} rad, θ̇ {noises[2]:g} rad/s")
    return ", ".join(parts) + "; " + noise


def sensor_title(row: dict[str, Any] | float, sample_rate: float | None = None) -> str:
    """The hardware of a table's compared rows: its label (if stored) and every setting.

    Also accepts ``(noise, sample_rate)`` as before: ``C_L noise σ = 0.01, sampled at 200 Hz``.
    """
    if not isinstance(row, dict):
        noise_txt = f"C_L noise σ = {row:g}" if row else "noise-free"
        rate_txt = f"sampled at {sample_rate:g} Hz" if sample_rate else "continuous"
        return f"{noise_txt}, {rate_txt}"
    text = hardware_text(row)
    label = str(row.get("hardware") or "")
    return f"{label}: {text}" if label and label != text else text


def _hardware_key(row: dict[str, Any]) -> tuple:
    """Rows with equal keys share hardware (the ``hardware`` label when stored, else every setting)."""
    if row.get("hardware") is not None:
        return ("label", str(row["hardware"]))
    return tuple(setting(row, k) for k in _HARDWARE_DEFAULTS)


def _finite(row: dict[str, Any], key: str) -> bool:
    v = row.get(key)
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _mark_best(table: ScoreTable) -> None:
    rows = table.rows
    table.seeded = any(r["n_seeds"] > 1 for r in rows)
    compared = [i for i in range(len(rows)) if not table.is_reference(i)]
    table.ranked = any(_finite(rows[i], "optimality_gap") for i in compared)
    if table.ranked:                       # matched bounds: rank on the gap and the suppression, flag nothing
        for key in RANKED:
            if key in {c.key for c in table.columns}:
                _mark_column(table, key, [i for i in compared if _finite(rows[i], key)])
        return
    table.flagged = {i for i, r in enumerate(rows) if r.get("below_optimum_by_constraint_violation")}
    if not compared:
        return
    pool = compared if len(compared) >= 2 else list(range(len(rows)))
    for col in table.columns:
        _mark_column(table, col.key, [i for i in pool if _finite(rows[i], col.key)
                                      and not (col.key in J_COLUMNS and i in table.flagged)])


def _mark_column(table: ScoreTable, key: str, cand: list[int]) -> None:
    """Mark the best of ``cand`` in column ``key`` (ties to round-off all marked; nothing if all tie)."""
    if len(cand) < 2:
        return
    rows = table.rows
    vals = {i: (-rows[i][key] if key in HIGHER_IS_BETTER else abs(rows[i][key])) for i in cand}
    best = min(vals.values())
    tol = 1e-9 * abs(best) + 1e-12           # ties to round-off (e.g. terminal errors of 1e-16)
    winners = {i for i in cand if vals[i] <= best + tol}
    if len(winners) < len(cand):
        table.best[key] = winners


def score_tables(results: StudyResults) -> list[ScoreTable]:
    """One table per (group, case, hardware), in study order.

    The references of a case (``none``, ``optimal``) are repeated in each hardware's
    table so that every table reads on its own.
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
            entry["setups"].setdefault(_hardware_key(row), []).append(row)
    tables = []
    for (group, case), entry in by_case.items():
        refs = sorted(entry["refs"], key=lambda r: order.get(r["controller"], len(order)))
        setups = entry["setups"] or {None: []}
        for key, others in setups.items():
            others = sorted(others, key=lambda r: order.get(r["controller"], len(order)))
            t = ScoreTable(group=group, case=case, title=cases[case].title,
                           sensors="" if key is None else sensor_title(others[0]), rows=refs + others,
                           columns=columns, hardware="" if key is None else str(others[0].get("hardware") or ""))
            _mark_best(t)
            tables.append(t)
    return tables


# ---- the summary: the best controller of each table and its margin ------------------------------
@dataclass(frozen=True)
class SummaryRow:
    """The winner of one score table on the optimality gap.

    Attributes
    ----------
    group, case, title, hardware : str
        Where: the table's group, case id, readable case and hardware label (or settings).
    best : str
        The compared controller with the smallest ``optimality_gap``.
    gap, gap_std : float
        Its gap J / J_bound [-] (std over seeds, 0 for one seed).
    suppression_db : float
        Its suppression 10 log10(J0/J) [dB].
    runner_up : str
        The next controller ("" when the table compares only one).
    runner_up_gap : float
    margin : float
        ``runner_up_gap / gap`` (>= 1; NaN without a runner-up).
    """

    group: str
    case: str
    title: str
    hardware: str
    best: str
    gap: float
    gap_std: float
    suppression_db: float
    runner_up: str
    runner_up_gap: float
    margin: float


def summary_rows(tables: list[ScoreTable]) -> list[SummaryRow]:
    """Per ranked table (case and hardware), the best controller on the gap and its margin over the runner-up.

    The case title names the group too when the study has several (a case may be run in more than one).
    """
    out = []
    several = len({t.group for t in tables}) > 1
    for t in tables:
        if not t.ranked:
            continue
        ranked = sorted((r for i, r in enumerate(t.rows) if not t.is_reference(i) and _finite(r, "optimality_gap")),
                        key=lambda r: r["optimality_gap"])
        if not ranked:
            continue
        first, second = ranked[0], (ranked[1] if len(ranked) > 1 else None)
        gap = float(first["optimality_gap"])
        gap2 = float(second["optimality_gap"]) if second is not None else math.nan
        title = f"{t.group}: {t.title}" if several else t.title
        out.append(SummaryRow(group=t.group, case=t.case, title=title, hardware=t.hardware or t.sensors,
                              best=str(first["controller"]), gap=gap,
                              gap_std=float(first.get("optimality_gap_std") or 0.0),
                              suppression_db=float(first.get("suppression_db", math.nan)),
                              runner_up="" if second is None else str(second["controller"]), runner_up_gap=gap2,
                              margin=gap2 / gap if second is not None and gap > 0 else math.nan))
    return out


def summary_cells(s: SummaryRow) -> list[str]:
    """The text cells of a summary row (both writers): case, hardware, best, gap, suppression, runner-up, margin."""
    gap = format_value(s.gap) + (f" ± {s.gap_std:.2g}" if s.gap_std else "")
    return [s.title, s.hardware, s.best, gap, format_value(s.suppression_db),
            f"{s.runner_up} ({format_value(s.runner_up_gap)})" if s.runner_up else "— (only one compared)",
            f"×{s.margin:.4g}" if math.isfinite(s.margin) else "—"]


#: Column heads of :func:`summary_cells`.
SUMMARY_HEAD = ["case", "hardware", "best controller", "J / Jbound [-]", "suppression [dB]",
                "runner-up (J / Jbound)", "margin (gap ratio)"]


def default_sample_rate_text(results: StudyResults) -> str:
    """Which sample rate the study takes by default (stated by the study), or what the rows use."""
    study = results.study
    source = study.get("source") if isinstance(study.get("source"), dict) else {}
    defaults = source.get("defaults") if isinstance(source.get("defaults"), dict) else {}
    # The study record's own key first, then the study file as given (top level or a [defaults] table).
    for where in (study, source, defaults):
        for key in ("default_sample_rate", "sample_rate"):
            if key in where and not isinstance(where[key], (dict, list)):
                v = where[key]
                rate = None if v in (None, 0, 0.0, "continuous") else v
                return (f"Default sample rate of the study: {_rate_text(rate)} (cases that set their own say so "
                        "in their hardware).")
    rates = sorted({setting(r, "sample_rate") for r in results.rows if r["controller"] not in REFERENCES},
                   key=lambda v: (v is not None, v or 0.0))
    used = ", ".join(_rate_text(r) for r in rates) or "none"
    return f"The study states no default sample rate (results written before studies did); its runs use: {used}."


def hardware_rows(results: StudyResults) -> list[tuple[str, ...]]:
    """Each distinct hardware of the compared rows: (label, sample rate, u_max, delay, noise C_L, θ, θ̇)."""
    seen: dict[tuple, tuple[str, ...]] = {}
    for r in results.rows:
        if r["controller"] in REFERENCES:
            continue
        key = _hardware_key(r)
        if key in seen:
            continue
        u_max, delay = setting(r, "u_max"), int(setting(r, "delay_samples") or 0)
        seen[key] = (str(r.get("hardware") or "—"), _rate_text(setting(r, "sample_rate")),
                     "unbounded" if u_max is None else f"{float(u_max):g}", str(delay),
                     *(f"{setting(r, k):g}" for k in ("noise_cl", "noise_theta", "noise_theta_dot")))
    return list(seen.values())


#: Column heads of :func:`hardware_rows`.
HARDWARE_HEAD = ["hardware", "sample rate", "u_max [rad/s²]", "delay [samples]", "noise σ C_L [-]",
                 "noise σ θ [rad]", "noise σ θ̇ [rad/s]"]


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


@dataclass(frozen=True)
class ControllerSettings:
    """One row of the controllers table: what a reader needs to reproduce an entry.

    Attributes
    ----------
    label, name : str
        The entry's label and registry name.
    changed : str
        The settings whose value is not the controller's default (what tells this entry apart),
        ``k = v, ...``; ``"the controller's defaults"`` when none, or the reference's description.
    full : str
        Every setting with its value: the study's, then ``k = v (default)`` for the rest
        (:func:`controller_rows`); equal to ``changed`` for the references.
    n_settings : int
        How many settings ``full`` lists.
    """

    label: str
    name: str
    changed: str
    full: str
    n_settings: int = 0


def controller_settings(results: StudyResults) -> list[ControllerSettings]:
    """The controllers table (references first): per entry its non-default settings and the full list.

    A setting the study gave at the controller's default value (``mode = "solved"``) is in the
    full list but not among the changed ones; a controller this gustctl cannot load (a plugin
    not installed) shows every setting the study gave.
    """
    opt = results.study.get("optimal", {}) or {}
    refs = [("none", "none", "the wing holds θ = θ_ref (uncontrolled, cost J0)"),
            ("optimal", "optimal", f"reference optimum J* ({opt.get('method', '?')}), "
                                   "meets θ(tf) = θ_ref, θ̇(tf) = 0")]
    out = [ControllerSettings(lab, nm, text, text) for lab, nm, text in refs]
    for c in results.study.get("controllers", []):
        given = dict(c.get("settings") or {})
        name = str(c.get("name", ""))
        defaults = _default_settings(name)
        parts = [f"{k} = {v}" for k, v in given.items()]
        if defaults is None:
            parts.append("other settings: the defaults of this controller (not installed here, not listed)")
            changed = [f"{k} = {v}" for k, v in given.items()]
        else:
            parts += [f"{k} = {v} (default)" for k, v in defaults.items() if k not in given]
            changed = [f"{k} = {v}" for k, v in given.items() if k not in defaults or not _same(v, defaults[k])]
        n = len(given) + (len([k for k in defaults if k not in given]) if defaults else 0)
        out.append(ControllerSettings(str(c.get("label", "?")), str(c.get("name", "?")),
                                      ", ".join(changed) or "the controller's defaults", ", ".join(parts) or
                                      "no settings", n))
    return out


def _same(a: Any, b: Any) -> bool:
    """Whether a given setting equals the default (``500`` and ``500.0`` are the same number)."""
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return float(a) == float(b)
    return a == b


def controller_defaults(results: StudyResults) -> list[tuple[str, str]]:
    """(registry name, every setting's default ``k = v (default), ...``) of each controller the study
    uses, once per name; a controller this gustctl cannot load says so."""
    out: dict[str, str] = {}
    for c in results.study.get("controllers", []):
        name = str(c.get("name", ""))
        if name not in out:
            defaults = _default_settings(name)
            out[name] = ("not installed here: its defaults are not known" if defaults is None else
                         ", ".join(f"{k} = {v} (default)" for k, v in defaults.items()) or "no settings")
    return list(out.items())


def controller_rows(results: StudyResults) -> list[tuple[str, str, str]]:
    """(label, registry name, settings) of the references and the study's controllers.

    Every setting is listed with its value: those the study gave, then the
    controller's defaults for the rest (read from its class, when this gustctl has it),
    so that a row can be reproduced from the report alone.
    """
    return [(c.label, c.name, c.full) for c in controller_settings(results)]


def _default_settings(name: str) -> dict[str, Any] | None:
    """A controller's default settings from its class (None if this gustctl cannot load it)."""
    from ..controllers.registry import get_controller

    try:
        return dict(get_controller(name).default_settings())
    except Exception:  # noqa: BLE001 - an unknown or broken plugin only loses the defaults column
        return None
