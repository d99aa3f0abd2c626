"""The tables of a report, as data: score tables per case, parameters, controllers.

Both writers (HTML and PDF) render these same objects, so the two formats show
the same numbers, formatted once by :func:`format_value`.

One table per case, hardware and requirement
--------------------------------------------
Controllers are compared only with the same hardware (every field of
:data:`gustctl.hardware.FIELDS`: rows with equal ``hardware_key``) and the same
requirement, so a table holds one case and one hardware, with the uncontrolled wing
``none`` and the table's yardstick ``optimal`` (the requirement optimum through that
hardware's actuator) as references.

The ranking (``docs/problem.md``, "Scores: the requirement and its yardstick")
------------------------------------------------------------------------------------
Every row is scored against one yardstick per table, the requirement optimum
``requirement_bound``: ``gap = J / requirement_bound`` orders the rows exactly as ``J``
does. The study's ``rank`` puts the rows that meet the requirement first (by ``J``; over
seeds one row is ahead of another only if better on every seed or by a paired t-test at
95 %), then those that miss it, which are shown on amber with what they miss. Rank 1 is
bold on green. :func:`summary_rows` states per table the winner and the runner-up and
what every other row misses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..hardware import FIELDS as HARDWARE_FIELDS
from ..hardware import field as hardware_field
from .results import REFERENCES, StudyResults

__all__ = ["Column", "ScoreTable", "SummaryRow", "SummaryEntry", "score_tables", "summary_rows", "format_value",
           "score_columns", "parameter_rows", "controller_rows", "run_rows", "hardware_rows", "sensor_title",
           "hardware_text", "setting", "default_sample_rate_text", "score_legend", "requirement_cell",
           "PARAMETER_UNITS", "RANKED_LEGEND_TEXT", "SUMMARY_HEAD", "HARDWARE_HEAD", "summary_cells",
           "TABLE_COLUMNS", "SUMMARY_LEGEND_TEXT", "shared_requirement", "ControllerSettings", "controller_settings",
           "controller_defaults"]

#: The metric columns a score table shows, in order (every metric is in results.csv): the rank
#: and the requirement cell come first, written by the writers from :func:`requirement_cell`.
TABLE_COLUMNS = ("gap", "suppression_db", "cost", "requirement_bound", "terminal_theta_error",
                 "terminal_theta_dot_error", "peak_u", "peak_theta_dot", "peak_pitch", "end_state_gap",
                 "cost_ratio_paper")

# metric -> (HTML label, plain-text label for the PDF); units come from results.json.
_LABELS = {
    "cost": ("J", "J"),
    "gap": ("gap<br>J / J<sub>req</sub>", "gap J / Jreq"),
    "requirement_bound": ("J<sub>req</sub>", "Jreq"),
    "terminal_theta_error": ("θ(t<sub>f</sub>) − θ<sub>ref</sub>", "θ(tf) − θref"),
    "terminal_theta_dot_error": ("θ̇(t<sub>f</sub>)", "dθ/dt(tf)"),
    "suppression_db": ("suppression<br>10 log<sub>10</sub>(J<sub>0</sub>/J)", "suppression"),
    "end_state_gap": ("end-state gap<br>J / J<sub>end</sub>", "end-state gap"),
    "end_state_bound": ("J<sub>end</sub>", "Jend"),
    "cost_ratio_paper": ("J / J* (paper)", "J / J* (paper)"),
    "efficiency": ("efficiency", "efficiency"),
    "peak_lift_error": ("max |C<sub>L</sub> − C<sub>L,ref</sub>|", "max |CL − CL,ref|"),
    "rms_u": ("RMS u", "RMS u"),
    "peak_u": ("max |u|", "max |u|"),
    "peak_pitch": ("max |θ − θ<sub>ref</sub>|", "max |θ − θref|"),
    "peak_theta_dot": ("max |θ̇|", "max |dθ/dt|"),
    "u_distance": ("‖u − u*‖ / ‖u*‖", "‖u − u*‖ / ‖u*‖"),
}

#: Units of the model parameters (``MGKParams.to_dict``), for the parameter table.
PARAMETER_UNITS = {
    "chord": "m", "speed": "m/s", "tau1": "s", "tau2": "s", "a1": "1/rad", "a2": "1/rad", "alpha0": "rad",
    "sigma": "rad", "theta_ref": "rad", "q_ref": "-", "cl_ref": "-", "pitch_axis": "chords",
    "semichord": "m", "a": "-", "k": "m", "added_mass_gain": "s²/rad",
}
_ANGLES = {"alpha0", "sigma", "theta_ref"}


#: How to read a score table, plain text for both writers.
RANKED_LEGEND_TEXT = (
    "One table per case, hardware (every field of the hardware table: sample rate, actuator bound, rate limit, delay, "
    "lag, sensor noises) and requirement; controllers "
    "as rows. Every row divides by the same yardstick, Jreq: the optimum through that hardware's actuator on the "
    "wing that flew, subject to the requirement (the terminal box and any envelope); its own row is 'optimal'. "
    "So the gap J / Jreq orders the rows as J does, and is >= 1 for every row that meets the requirement. Rank: the "
    "rows that meet the requirement first, by J (over seeds, ahead only if better on every seed or by a paired "
    "t-test at 95 %; otherwise tied); rank 1 bold on green. Rows on amber miss the requirement (the requirement "
    "column says by how much); a gap below 1 is bought by that miss. The end-state gap J / Jend is a diagnostic: "
    "the optimum ending exactly where the run ended, a denominator of its own per row, so it does not order "
    "controllers. J / J* (paper) is the cost over the paper's optimum (fixed end, unbounded, continuous time). "
    "Rows over several noise seeds show the mean with ± one standard deviation below it.")

#: How to read the summary, plain text for both writers.
SUMMARY_LEGEND_TEXT = (
    "Per case, hardware and requirement: the best controller among those that meet the requirement (rank 1; "
    "controllers the seeds do not separate share it) and the runner-up, each with J, the gap J / Jreq to the "
    "requirement optimum, the suppression 10 log10(J0/J), the terminal errors, max |u| and max |dθ/dt|; then what "
    "every other controller misses.")


def score_legend(tables: list["ScoreTable"]) -> str:
    """The legend of the score tables."""
    return RANKED_LEGEND_TEXT


def requirement_cell(row: dict[str, Any]) -> tuple[str, str, bool | None]:
    """The requirement cell of a row: ``(text, detail, met)``: ``("met", "", True)``, ``("missed",
    "|θ(tf) − θref| = 0.00238 rad > 0.001", False)``, or ``("—", "", None)`` when not checked."""
    met = row.get("meets_requirement")
    if met is None:
        return "—", "", None
    if met:
        return "met", "", True
    return "missed", str(row.get("requirement_miss") or "").strip(), False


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
    """The metric columns of the score tables, in display order (:data:`TABLE_COLUMNS`; the rest are in
    results.csv)."""
    keys = [k for k in TABLE_COLUMNS if k in results.metrics]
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
        Column key -> indices of the rank-1 rows (marked on ``gap`` and ``cost``).
    flagged : set of int
        Rows that miss the requirement.
    seeded : bool
        Whether any row is a mean over several seeds.
    ranked : bool
        Whether the table ranks controllers (it has a yardstick and compared rows).
    hardware : str
        The rows' ``hardware`` label.
    requirement : str
        The requirement in force (its text).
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
    requirement: str = ""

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
        """A mark after a cell's value (none: the requirement cell says what a row misses)."""
        return ""

    def rank_text(self, i: int) -> str:
        """The rank cell: ``1``, ``2=`` for a tie, ``—`` for the references."""
        row = self.rows[i]
        rank = row.get("rank")
        if rank is None or self.is_reference(i):
            return "—"
        return f"{int(rank)}" + ("=" if row.get("ties_with") else "")


# ---- hardware: every setting of a row's sensors and actuator -----------------------------------
def setting(row: dict[str, Any], key: str) -> Any:
    """A hardware setting of a row (a field of :data:`gustctl.hardware.FIELDS`: ``noise_cl``,
    ``sample_rate``, ``u_max``, ...); a missing one is its default. ``sample_rate`` is a float [Hz]
    or None (continuous; the string ``"continuous"`` is read as None)."""
    v = row.get(key, hardware_field(key).default)
    if key == "sample_rate" and (v in ("continuous", 0, 0.0) or v is None):
        return None
    return v


def _rate_text(rate: Any) -> str:
    return "continuous" if rate is None else f"{float(rate):g} Hz"


def _value_text(f, v: Any) -> str:
    """One field's value in a table cell: ``continuous``, ``none`` (the effect is absent), a number."""
    if f.name == "sample_rate":
        return _rate_text(None if v in ("continuous", None) else v)
    if v is None:
        return f.absent
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def hardware_text(row: dict[str, Any]) -> str:
    """Every hardware setting of a row, in :data:`gustctl.hardware.FIELDS` order:
    ``sample_rate 200 Hz, u_max none, u_rate_max none, delay_samples 0, actuator_tau none, noise_cl 0.01, ...``."""
    return ", ".join(f"{f.name} {_value_text(f, row.get(f.name, f.default))}" for f in HARDWARE_FIELDS)


def sensor_title(row: dict[str, Any]) -> str:
    """The hardware of a table's compared rows: its label and every setting."""
    text = hardware_text(row)
    label = str(row.get("hardware") or "")
    return f"{label}: {text}" if label and label != text else text


def _hardware_key(row: dict[str, Any]) -> str:
    """Rows with equal keys share hardware: the row's ``hardware_key`` (built from every field)."""
    return str(row["hardware_key"])


def _finite(row: dict[str, Any], key: str) -> bool:
    v = row.get(key)
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _mark_best(table: ScoreTable) -> None:
    rows = table.rows
    table.seeded = any(r["n_seeds"] > 1 for r in rows)
    compared = [i for i in range(len(rows)) if not table.is_reference(i)]
    table.flagged = {i for i in compared if rows[i].get("meets_requirement") is False}
    table.ranked = any(rows[i].get("rank") is not None for i in compared)
    first = {i for i in compared if rows[i].get("rank") == 1 and rows[i].get("meets_requirement")}
    if table.ranked and first and len(first) < len(compared):
        for key in ("gap", "cost"):
            table.best[key] = first


def score_tables(results: StudyResults) -> list[ScoreTable]:
    """One table per (group, case, hardware, requirement), in study order.

    The uncontrolled wing of a case is repeated in each of its tables; each table's
    ``optimal`` row is the requirement optimum through its hardware (the paper's optimum in a
    table of references alone).
    """
    columns = score_columns(results)
    cases = {c.case: c for c in results.cases()}
    order = {label: i for i, label in enumerate(results.controller_labels)}
    by_case: dict[tuple[str, str], dict[str, Any]] = {}
    for row in results.rows:
        entry = by_case.setdefault((row["group"], row["case"]), {"none": [], "optimal": {}, "setups": {}})
        key = (_hardware_key(row), str(row.get("requirement") or ""))
        if row["controller"] == "none":
            entry["none"].append(row)
        elif row["controller"] == "optimal":
            entry["optimal"][key] = row
        else:
            entry["setups"].setdefault(key, []).append(row)
    tables = []
    for (group, case), entry in by_case.items():
        setups = entry["setups"] or {None: []}
        for key, others in setups.items():
            others = sorted(others, key=lambda r: (order.get(r["controller"], len(order))))
            optimal = ([entry["optimal"][key]] if key in entry["optimal"] else []) if key is not None else \
                list(entry["optimal"].values())
            t = ScoreTable(group=group, case=case, title=cases[case].title,
                           sensors="" if key is None else sensor_title(others[0]), rows=entry["none"] + optimal + others,
                           columns=columns, hardware="" if key is None else str(others[0].get("hardware") or ""),
                           requirement="" if key is None else key[1])
            _mark_best(t)
            tables.append(t)
    return tables


# ---- the summary: the winner of each table, the runner-up, and what the others miss ------------------
@dataclass(frozen=True)
class SummaryEntry:
    """One controller as the summary states it: label and its headline numbers (means over seeds)."""

    label: str
    cost: float
    gap: float
    suppression_db: float
    terminal_theta_error: float
    terminal_theta_dot_error: float
    peak_u: float
    peak_theta_dot: float
    meets: bool
    miss: str

    @classmethod
    def of(cls, row: dict[str, Any]) -> "SummaryEntry":
        f = lambda k: float(row.get(k, math.nan)) if _finite(row, k) else math.nan  # noqa: E731
        return cls(str(row["controller"]), f("cost"), f("gap"), f("suppression_db"), f("terminal_theta_error"),
                   f("terminal_theta_dot_error"), f("peak_u"), f("peak_theta_dot"),
                   bool(row.get("meets_requirement")), str(row.get("requirement_miss") or ""))

    def text(self) -> str:
        """``J 3.4e-07 s, gap 1.2e+04, 51.6 dB; end −8e-06 rad, 1e-05 rad/s; max |u| 2.1 rad/s², max |θ̇| 0.62 rad/s``
        (the end: ``θ(tf) − θref`` and ``θ̇(tf)``)."""
        return (f"J {format_value(self.cost)} s, gap {format_value(self.gap)}, {format_value(self.suppression_db)} dB; "
                f"end {format_value(self.terminal_theta_error)} rad, {format_value(self.terminal_theta_dot_error)} "
                f"rad/s; max |u| {format_value(self.peak_u)} rad/s², max |θ̇| {format_value(self.peak_theta_dot)} rad/s")


@dataclass(frozen=True)
class SummaryRow:
    """The verdict of one score table.

    Attributes
    ----------
    group, case, title, hardware, requirement : str
        Where: the table's group, case id, readable case, hardware label and requirement.
    winners : list of SummaryEntry
        Rank 1 among the rows that meet the requirement (several: the seeds do not separate them).
    runner_up : SummaryEntry or None
        The best of the rest that meet it (``None`` if none does).
    others : list of SummaryEntry
        Every other compared row, in rank order (what they miss, if they do).
    seeds : int
        Seeds per row (1: deterministic).
    """

    group: str
    case: str
    title: str
    hardware: str
    requirement: str
    winners: list[SummaryEntry]
    runner_up: SummaryEntry | None
    others: list[SummaryEntry]
    seeds: int = 1

    @property
    def verdict(self) -> str:
        """The winner in words: ``"P K=500"``, ``"no significant difference: A, B (3 seeds)"`` or
        ``"none meets the requirement"``."""
        if not self.winners:
            return "none meets the requirement"
        if len(self.winners) == 1:
            return self.winners[0].label
        return (f"no significant difference: {', '.join(w.label for w in self.winners)}"
                + (f" ({self.seeds} seeds)" if self.seeds > 1 else ""))


def summary_rows(tables: list[ScoreTable]) -> list[SummaryRow]:
    """Per ranked table (case, hardware, requirement): winner, runner-up and the others.

    The case title names the group too when the study has several (a case may be run in more than one).
    """
    out = []
    several = len({t.group for t in tables}) > 1
    for t in tables:
        if not t.ranked:
            continue
        compared = sorted((r for i, r in enumerate(t.rows) if not t.is_reference(i) and r.get("rank") is not None),
                          key=lambda r: (int(r["rank"]), r.get("cost", math.inf)))
        if not compared:
            continue
        meeting = [r for r in compared if r.get("meets_requirement")]
        top = meeting[0]["rank"] if meeting else None
        winners = [r for r in meeting if r["rank"] == top]
        rest = [r for r in meeting if r["rank"] != top]
        runner = rest[0] if rest else None
        others = [r for r in compared if r not in winners and r is not runner]
        title = f"{t.group}: {t.title}" if several else t.title
        out.append(SummaryRow(group=t.group, case=t.case, title=title, hardware=t.hardware or t.sensors,
                              requirement=t.requirement, winners=[SummaryEntry.of(r) for r in winners],
                              runner_up=None if runner is None else SummaryEntry.of(runner),
                              others=[SummaryEntry.of(r) for r in others],
                              seeds=max(int(r.get("n_seeds") or 1) for r in compared)))
    return out


def summary_cells(s: SummaryRow, *, shared_requirement: bool = False) -> list[str]:
    """The text cells of a summary row (both writers): case, hardware (and the requirement unless every
    row shares it: :func:`shared_requirement`), best, its numbers, runner-up with its numbers, and what
    the others miss."""
    best = " | ".join(f"{w.label}: {w.text()}" if len(s.winners) > 1 else w.text() for w in s.winners) or "—"
    runner = f"{s.runner_up.label}: {s.runner_up.text()}" if s.runner_up else "— (no other controller meets it)"
    others = "; ".join(f"{o.label} {'misses: ' + o.miss if not o.meets else 'meets it, J ' + format_value(o.cost) + ' s'}"
                       for o in s.others) or "—"
    where = s.hardware if shared_requirement else f"{s.hardware}; requirement {s.requirement}"
    return [s.title, where, s.verdict, best, runner, others]


def shared_requirement(rows: list[SummaryRow]) -> str:
    """The requirement every summary row shares ("" if they differ): stated once above the summary."""
    reqs = {r.requirement for r in rows}
    return next(iter(reqs)) if len(reqs) == 1 else ""


#: Column heads of :func:`summary_cells`.
SUMMARY_HEAD = ["case", "hardware", "best", "its scores", "runner-up", "the others"]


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
    """Each distinct hardware of the compared rows: its label, then every field of
    :data:`gustctl.hardware.FIELDS` (:data:`HARDWARE_HEAD`)."""
    seen: dict[str, tuple[str, ...]] = {}
    for r in results.rows:
        if r["controller"] in REFERENCES or r["hardware_key"] in seen:
            continue
        seen[r["hardware_key"]] = (str(r.get("hardware") or "—"),
                                   *(_value_text(f, r.get(f.name, f.default)) for f in HARDWARE_FIELDS))
    return list(seen.values())


#: Column heads of :func:`hardware_rows`.
HARDWARE_HEAD = ["hardware", *(f.heading for f in HARDWARE_FIELDS)]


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
