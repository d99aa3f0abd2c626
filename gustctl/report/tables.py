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
seeds one row is ahead of another only where a paired t-test on ``log J`` says so at 5 %
after Holm's correction), then those that miss it, by how far they miss, which are shown on
amber with what they miss. Rank 1 is bold on green. :func:`summary_rows` states per table the
winner and the runner-up, what every other row misses, and what limits the verdict (the rig's
resolution, the discretisation, the seeds) with the tolerance at which it would change.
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
           "controller_defaults", "verdict_notes", "frontier_cost"]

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
    "rows that meet the requirement first, by J (over seeds, ahead only where a paired t-test on log J rejects "
    "equality at 5 % after Holm's correction over the table's pairs; one seed: where the J differ by more than "
    "the discretisation floor; otherwise tied, = after the rank), then the rows that miss it, by how far they "
    "miss (the worst part as a fraction of its limit; misses within the resolution of each other by J); rank 1 "
    "bold on green. Letters after a rank (where the comparisons are not a plain order): rows that share a letter "
    "are not separated. A requirement is judged at its resolution (the rig's measurement noise, or 1 % of each "
    "limit on a noise-free rig): a run meets a part within its limit plus that resolution, and Jreq is the "
    "optimum of that widened problem. Rows on amber miss the requirement (the requirement column says by how "
    "much); a gap below 1 is bought by that miss. The end-state gap J / Jend is a diagnostic: "
    "the optimum ending exactly where the run ended, a denominator of its own per row, so it does not order "
    "controllers. J / J* (paper) is the cost over the paper's optimum (fixed end, unbounded, continuous time). "
    "Rows over several noise seeds show the mean, with its 95 % confidence interval below J and the gap (both "
    "formed from the means over seeds: gap = mean J / mean Jreq) and ± one standard deviation below the other "
    "means. † marks a row that is not resolved in the discretisation (its J within 100 times the floor of "
    "Jreq, or Jreq known to worse than 1 %).")

#: How to read the summary, plain text for both writers.
SUMMARY_LEGEND_TEXT = (
    "Per case, hardware and requirement: the best controller among those that meet the requirement (rank 1; "
    "controllers the seeds do not separate share it) and the runner-up, each with J, the gap J / Jreq to the "
    "requirement optimum, the suppression 10 log10(J0/J), the terminal errors, max |u| and max |dθ/dt|; then what "
    "every other controller misses; last, what limits the verdict: the tolerance on θ(tf) at which another "
    "controller would win, the seeds (a paired t-test on log J, Holm-corrected) and the discretisation (the "
    "error estimate of Jreq).")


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
        """Text of a metric cell: ``(value, detail)``; over several seeds the detail is the 95 %
        confidence interval ``"[lo, hi]"`` of ``cost`` and ``gap``, ``"± std"`` of another mean,
        and None for a ratio formed from the means (its spread is the gap's interval)."""
        row = self.rows[i]
        main = format_value(row.get(key, math.nan))
        if row["n_seeds"] <= 1:
            return main, None
        if key in ("cost", "gap"):
            lo, hi = row.get(key + "_ci_lo"), row.get(key + "_ci_hi")
            if _finite(row, key + "_ci_lo") and _finite(row, key + "_ci_hi"):
                return main, f"[{format_value(lo)}, {format_value(hi)}]"
            return main, None
        std = row.get(key + "_std")
        if not isinstance(std, (int, float)) or not math.isfinite(std):
            return main, None
        return main, _format_std(std)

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
        """A mark after a cell's value: ``†`` on the gap of a row not resolved in the discretisation
        (``resolved`` false); the requirement cell says what a row misses."""
        return "†" if key == "gap" and self.rows[i].get("resolved") is False else ""

    @property
    def lettered(self) -> bool:
        """Whether the rank cells show letters: some row shares letters with two rows that share none
        (the comparisons are not a plain order of tiers)."""
        return any(len(str(r.get("letters") or "")) > 1 for r in self.rows)

    def rank_text(self, i: int) -> str:
        """The rank cell: ``1``, ``2=`` for a tie, ``1 ab`` where letters say more, ``—`` for the references."""
        row = self.rows[i]
        rank = row.get("rank")
        if rank is None or self.is_reference(i):
            return "—"
        text = f"{int(rank)}" + ("=" if row.get("ties_with") else "")
        letters = str(row.get("letters") or "")
        return f"{text} {letters}" if self.lettered and letters else text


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
    notes : list of str
        What limits the verdict (:func:`verdict_notes`): the tolerance at which it would change,
        the seeds, the discretisation.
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
    notes: tuple[str, ...] = ()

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


def _rad(v: float) -> str:
    """An angle for a sentence: ``1.07 mrad``, ``0.3 µrad``, ``0.064 rad``."""
    a = abs(v)
    if a == 0 or a >= 0.01:
        return f"{v:.3g} rad"
    if a >= 1e-5:
        return f"{1e3 * v:.3g} mrad"
    return f"{1e6 * v:.3g} µrad"


def frontier_cost(frontier: dict[str, Any] | None, eps: float) -> float:
    """``J*(eps)`` of a frontier (``|theta(tf) - theta_ref| <= eps``, ``theta_dot(tf)`` free) at
    ``eps`` [rad], interpolated log-log between its points (linearly below its first positive
    one); NaN without a frontier or beyond its points."""
    if not frontier:
        return math.nan
    pts = sorted(zip((float(e) for e in frontier["eps_theta"]), (float(c) for c in frontier["cost"])))
    if not pts or not pts[0][0] <= eps <= pts[-1][0]:
        return pts[-1][1] if pts and eps >= pts[-1][0] else math.nan
    for (e0, c0), (e1, c1) in zip(pts, pts[1:]):
        if e0 <= eps <= e1:
            if e0 > 0 and c0 > 0 and c1 > 0 and e1 > e0:
                w = math.log(eps / e0) / math.log(e1 / e0)
                return math.exp((1 - w) * math.log(c0) + w * math.log(c1))
            return c0 + (c1 - c0) * (eps - e0) / (e1 - e0) if e1 > e0 else c0
    return math.nan


def verdict_notes(t: ScoreTable, winners: list[dict[str, Any]], compared: list[dict[str, Any]],
                  frontier: dict[str, Any] | None = None) -> tuple[str, ...]:
    """What limits the verdict of one table, in sentences (``docs/problem.md``, "A verdict survives
    its resolution"): the tolerance on ``theta(tf)`` at which it would change (``verdict_tol_theta``,
    with ``J*(eps)`` of the frontier there), the seeds (which tied rows they do not separate, and
    how many would), and the discretisation (the yardstick's error estimate, the rows it does not
    resolve). Without a winner, why none meets."""
    notes: list[str] = []
    ref = compared[0] if compared else {}
    tol, to = ref.get("verdict_tol_theta"), str(ref.get("verdict_flip_to") or "")
    by_label = {str(r["controller"]): r for r in compared}
    if winners and to and _finite(ref, "verdict_tol_theta"):
        w, f = winners[0], by_label.get(to, {})
        ratio = float(w.get("cost", math.nan)) / float(f.get("cost", math.nan)) if _finite(f, "cost") else math.nan
        j_eps = frontier_cost(frontier, float(tol))
        wins = "wins" if ref.get("verdict_flip_ahead") else (
            "ties for first (the seeds do not separate it)" if int(ref.get("n_seeds") or 1) > 1 else
            "ties for first (within the discretisation floor)")
        notes.append(f"{to}, with {format_value(ratio)}x lower J, {wins} if the tolerance on |θ(tf) − θref| is at "
                     f"least {_rad(float(tol))}" + (f" (J*(eps) there {format_value(j_eps)} s, θ̇(tf) free)"
                                                     if math.isfinite(j_eps) else "") + ".")
    elif winners and t.requirement and not t.requirement.startswith("free end"):
        notes.append("No looser tolerance on θ(tf) alone changes the winner.")
    elif not winners:
        if to and _finite(ref, "verdict_tol_theta"):
            notes.append(f"{to} would meet it with a tolerance on |θ(tf) − θref| of {_rad(float(tol))}.")
        if any(g in str(ref.get("gust", "")) for g in ("von-karman", "dryden")) and t.requirement \
                and not t.requirement.startswith("free end"):
            notes.append("The turbulence still acts at t_f: the end state is judged while it drives the wing, so "
                         "a law that holds the lift ends where the turbulence leaves it; a turbulent case's "
                         "question is the lift (docs/problem.md, 'Turbulence and the requirement').")
    seeds = max(int(r.get("n_seeds") or 1) for r in compared) if compared else 1
    names = {str(w["controller"]) for w in winners}
    if seeds > 1 and winners:
        # the pairs that decide: the winners among themselves, and the first winner against the runner-up
        meeting = [r for r in compared if r.get("meets_requirement") and str(r["controller"]) not in names]
        runner = str(meeting[0]["controller"]) if meeting else None
        tied = [c for r in winners for c in r.get("comparisons") or []
                if c.get("with") in names and str(r["controller"]) < c["with"]]
        if tied:
            ps = [float(c["p_holm"]) for c in tied if c.get("p_holm") is not None]
            needs = [c.get("seeds_needed") for c in tied]
            p_text = (format_value(ps[0]) if len(set(ps)) == 1 else f"{format_value(min(ps))} to {format_value(max(ps))}") \
                if ps else "—"
            need_text = ("; no number of seeds would at the spread seen" if not all(needs) else
                         f"; about {max(needs)} would, at the spread seen")
            notes.append(f"{tied[0]['seeds']} seeds do not separate {', '.join(str(w['controller']) for w in winners)} "
                         f"(paired t-test on log J, Holm-adjusted p = {p_text}){need_text}.")
        for c in (winners[0].get("comparisons") or []) if len(winners) == 1 else []:
            if c.get("with") == runner:
                p = format_value(c.get("p_holm"))
                notes.append(f"Over {c['seeds']} seeds {winners[0]['controller']} is ahead of {runner} at 5 % "
                             f"(paired t-test on log J, Holm-adjusted p = {p}).")
    errs = [float(r.get("requirement_bound_error")) for r in t.rows if _finite(r, "requirement_bound_error")]
    if errs:
        unresolved = [str(r["controller"]) for r in compared if r.get("resolved") is False]
        text = f"Jreq known to {100 * max(errs):.2g} % (a halving of its grid)"
        if max(errs) > 0.01:
            text += ", not resolved: its gaps are uncertain by as much"
        if unresolved:
            text += f"; not resolved in the discretisation: {', '.join(unresolved)} (J within 100x its floor)"
        notes.append(text + ".")
    return tuple(notes)


def summary_rows(tables: list[ScoreTable], results: StudyResults | None = None) -> list[SummaryRow]:
    """Per ranked table (case, hardware, requirement): winner, runner-up, the others, and what
    limits the verdict (:func:`verdict_notes`; with ``results``, the frontier's ``J*(eps)`` too).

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
        frontier = results.frontier(t.case, str(compared[0].get("hardware_key"))) if results is not None else None
        out.append(SummaryRow(group=t.group, case=t.case, title=title, hardware=t.hardware or t.sensors,
                              requirement=t.requirement, winners=[SummaryEntry.of(r) for r in winners],
                              runner_up=None if runner is None else SummaryEntry.of(runner),
                              others=[SummaryEntry.of(r) for r in others],
                              seeds=max(int(r.get("n_seeds") or 1) for r in compared),
                              notes=verdict_notes(t, winners, compared, frontier)))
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
    return [s.title, where, s.verdict, best, runner, others, " ".join(s.notes) or "—"]


def shared_requirement(rows: list[SummaryRow]) -> str:
    """The requirement every summary row shares ("" if they differ): stated once above the summary."""
    reqs = {r.requirement for r in rows}
    return next(iter(reqs)) if len(reqs) == 1 else ""


#: Column heads of :func:`summary_cells`.
SUMMARY_HEAD = ["case", "hardware", "best", "its scores", "runner-up", "the others", "what limits the verdict"]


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
            ("optimal", "optimal", "in a table with controllers, the requirement optimum Jreq (newton): the best "
                                   "any run through that table's actuator can do and still meet the requirement "
                                   "at its resolution (it ends on the corner of the widened box); in a case "
                                   f"without controllers, the paper's optimum J* ({opt.get('method', '?')}): "
                                   "θ(tf) = θ_ref, θ̇(tf) = 0 exactly, unbounded, continuous time")]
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
