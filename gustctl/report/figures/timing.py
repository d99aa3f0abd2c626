"""Timing figure: each controller's time per command against its sample period, on the machine that ran it.

Every run of a feedback controller records its ``timing`` (:func:`gustctl.closedloop`): the
median, 99th percentile and maximum wall time of one ``command()`` call, the calls measured, the
sample period and ``deadline_misses`` (calls longer than one period). The study keeps it in
``results.json``'s ``run`` section, by trajectory key (:meth:`~gustctl.report.results.StudyResults.run_timing`;
the rows and ``results.csv`` carry none, so that they do not change with the machine), and the
figure reads it from there, without loading a trajectory. The figure shows, per
controller label, the spread of those over its runs against the sample period, and counts the
runs that missed a deadline; it names the machine (``results.json`` ``run.machine``) and which
controllers kept to real time there: a law that prepares off the sample path (``mpc``) must also
keep its preparations within their budget (``prepare_p99_s`` against ``prepare_budget_s``). Runs
recorded without the percentile and the deadline (an older law's, a plugin's) are read too: the
missing numbers are left out, and a run whose longest command is within its period counts as on
time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..results import REFERENCES
from ..tables import setting
from .context import FigureContext
from .layout import FigureBlock, empty, label, legend_right, log_axis, mpl_text, new_figure

__all__ = ["timing", "ControllerTiming", "controller_timing", "machine_text"]


@dataclass
class ControllerTiming:
    """The command times of one controller label over all its runs [s]."""

    label: str
    periods: set = field(default_factory=set)          # sample periods [s] of its runs
    medians: list = field(default_factory=list)
    p99: list = field(default_factory=list)
    maxima: list = field(default_factory=list)
    runs: int = 0
    late_runs: int = 0                                  # runs with at least one command over the period
    tail_runs: int = 0                                  # runs whose 99th percentile is over the period
    tails: list = field(default_factory=list)           # each run's 99th percentile over its period
    late_commands: int = 0
    commands: int = 0
    unknown: int = 0                                    # runs whose misses cannot be told (older results)
    prep_tails: list = field(default_factory=list)      # each run's preparation 99th percentile over its budget
    prep_late: int = 0                                  # preparations longer than their budget

    @property
    def every_deadline(self) -> bool | None:
        """Every command of every run within its period, and every preparation within its budget (None
        when the records cannot tell)."""
        if not self.runs or not self.periods:
            return None
        if self.late_runs or self.prep_late:
            return False            # a late command, or a preparation over its budget
        return None if self.unknown else True

    @property
    def real_time(self) -> bool | None:
        """Whether it runs in real time: in the typical run (the median over runs) at least 99 % of the
        commands within the period. A rare late command, or a rare run with a late tail, is the
        machine's (another process took the core); a typical late tail is the law's. None when the
        records cannot tell."""
        if not self.runs or not self.periods:
            return None
        if self.prep_tails and np.median(self.prep_tails) > 1.0:
            return False                # the work off the sample path does not fit its budget
        if self.tails:
            return bool(np.median(self.tails) <= 1.0)
        return True if self.every_deadline else None


def _num(v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x if math.isfinite(x) else math.nan


def controller_timing(ctx: FigureContext, notes: list[str]) -> dict[str, ControllerTiming]:
    """The timing of every feedback label, in study order, from every run's record (all seeds;
    ``results.json`` ``run.timing.runs``, :meth:`~gustctl.report.results.StudyResults.run_timing`).
    Runs without a record are counted in a line of ``notes``, per label."""
    out: dict[str, ControllerTiming] = {}
    unrecorded: dict[str, int] = {}
    for row in ctx.results.rows:
        lab = row["controller"]
        if lab in REFERENCES:
            continue
        ct = out.setdefault(lab, ControllerTiming(lab))
        rate = setting(row, "sample_rate")
        for key in row.get("trajectories") or []:
            t = ctx.results.run_timing(key)
            if t is None:
                unrecorded[lab] = unrecorded.get(lab, 0) + 1
                continue
            med, p99, mx = (_num(t.get(k)) for k in ("command_median_s", "command_p99_s", "command_max_s"))
            period = _num(t.get("sample_period_s"))
            if not math.isfinite(period) and rate is not None:        # older runs: the row's sample rate
                period = 1.0 / float(rate)
            ct.runs += 1
            ct.commands += int(t.get("samples") or 0)
            for lst, v in ((ct.medians, med), (ct.p99, p99), (ct.maxima, mx)):
                if math.isfinite(v):
                    lst.append(v)
            if not math.isfinite(period):
                continue
            ct.periods.add(period)
            budget, prep99 = _num(t.get("prepare_budget_s")), _num(t.get("prepare_p99_s"))
            if math.isfinite(budget) and math.isfinite(prep99) and budget > 0:
                ct.prep_tails.append(prep99 / budget)
                ct.prep_late += int(t.get("prepare_deadline_misses") or 0)
            ct.tail_runs += bool(math.isfinite(p99) and p99 > period)
            if math.isfinite(p99):
                ct.tails.append(p99 / period)
            misses = t.get("deadline_misses")
            if misses is None:
                if math.isfinite(mx) and mx <= period:
                    misses = 0
                else:
                    ct.unknown += 1
                    continue
            ct.late_commands += int(misses)
            ct.late_runs += int(misses) > 0
    if unrecorded:
        notes.append("no timing recorded for " + ", ".join(f"{n} run{'s' if n != 1 else ''} of {lab}"
                                                         for lab, n in unrecorded.items()))
    return {k: v for k, v in out.items() if v.runs}


def machine_text(run: dict[str, Any]) -> str:
    """The machine of ``results.json`` ``run.machine``: platform, processor, CPUs, Python."""
    m = run.get("machine")
    if isinstance(m, dict):
        parts = [str(m[k]) for k in ("platform", "processor") if m.get(k)]
        if m.get("cpus"):
            parts.append(f"{m['cpus']} CPUs")
        if m.get("python"):
            parts.append(f"Python {m['python']}")
        return ", ".join(parts) or "an unrecorded machine"
    return str(m) if m else "an unrecorded machine"


def _ms(v: float) -> str:
    return "—" if not math.isfinite(v) else f"{1e3 * v:.3g}"


def timing(ctx: FigureContext) -> list[FigureBlock]:
    """Command times (median, 99th percentile, max over runs) of each controller against its sample period."""
    from matplotlib.lines import Line2D

    title = "Time per command against the sample period"
    notes: list[str] = []
    found = controller_timing(ctx, notes)
    if not found:
        return [empty("timing", title, "no stored run records its command times")]
    labels = list(found)
    n = len(labels)
    height = min(1.4 + 0.36 * n, 6.2)
    fig, gs = new_figure(height, 1, 2, legend=2.3, wspace=0.9)
    ax = fig.add_subplot(gs[0, 0])
    ax_late = fig.add_subplot(gs[0, 1], sharey=ax)
    y = np.arange(n)[::-1]
    lo = []
    for yi, lab in zip(y, labels):
        ct, st = found[lab], ctx.style(lab)
        if ct.medians:
            med = float(np.median(ct.medians))
            p99 = float(np.median(ct.p99)) if ct.p99 else math.nan
            mx = float(np.max(ct.maxima)) if ct.maxima else math.nan
            spread = (min(ct.medians), max(ct.medians))
            ax.plot(spread, [yi, yi], color=st.color, lw=5, alpha=0.35, solid_capstyle="butt")
            if math.isfinite(p99):
                ax.plot([med, p99], [yi, yi], color=st.color, lw=1.6)
                ax.plot([p99], [yi], marker="|", color=st.color, ms=10, mew=1.8)
            ax.plot([med], [yi], marker=st.marker, color=st.color, ms=7, ls="none")
            if math.isfinite(mx):      # a star, not a cross: crosses are the report's misses (layout.MISS_MARKER)
                ax.plot([mx], [yi], marker="*", color=st.color, ms=8, ls="none")
            lo.append(min(spread))
        for period in sorted(ct.periods):
            ax.plot([period, period], [yi - 0.38, yi + 0.38], color="black", lw=1.6)
        frac = ct.late_runs / ct.runs if ct.runs else 0.0
        ax_late.barh([yi], [100 * frac], color=st.color, height=0.55)
        ax_late.text(100 * frac + 2, yi, f"{ct.late_runs} of {ct.runs} runs"
                     + (f", {ct.late_commands} late command{'s' if ct.late_commands != 1 else ''}"
                        if ct.late_commands else "")
                     + (f" ({ct.unknown} unknown)" if ct.unknown else ""), va="center", fontsize=8)
    ax.set_xscale("log")
    log_axis(ax.xaxis)
    ax.set_yticks(y)
    ax.set_yticklabels([label(lab) for lab in labels])
    ax.set_ylim(-0.7, n - 0.3)
    ax.set_xlabel("wall time of one command [s]")
    ax.set_title("(a) command time: median, 99th percentile, max")
    ax_late.set_xlim(0, 135)
    ax_late.set_xlabel("runs that missed a deadline [%]")
    ax_late.set_title("(b) runs with a command longer than the sample period")
    ax_late.tick_params(labelleft=False)
    ax_late.set_xticks([0, 25, 50, 75, 100])
    handles = [Line2D([], [], color="0.3", marker="o", ls="none", ms=7, label="median (over runs' medians)"),
               Line2D([], [], color="0.3", lw=5, alpha=0.35, label="range of the runs' medians"),
               Line2D([], [], color="0.3", marker="|", ms=10, mew=1.8, lw=1.6, label="99th percentile"),
               Line2D([], [], color="0.3", marker="*", ls="none", ms=8, label="longest command"),
               Line2D([], [], color="black", lw=1.6, label="sample period (deadline)")]
    legend_right(ax_late, handles)
    machine = machine_text(ctx.results.run)
    strict = [lab for lab in labels if found[lab].every_deadline]
    on_time = [lab for lab in labels if found[lab].real_time and not found[lab].every_deadline]
    late = [lab for lab in labels if found[lab].real_time is False]
    verdict = ("In real time there: " + (", ".join(strict) + " (every command of every run within its "
                                                             "period)" if strict else "")
               + ("; " if strict and on_time else "")
               + (", ".join(on_time) + " (in the typical run 99 % of the commands within the period; the "
                                       "table counts the late ones)" if on_time else "")
               + ("none" if not strict and not on_time else "") + "."
               + (f" Not in real time: {', '.join(late)} (the typical run's 99th percentile over the period, or "
                  "its preparation off the sample path over its budget: see the table)." if late else ""))
    caption = (f"Measured on {machine}, with the study's {ctx.results.run.get('jobs', '?')} worker processes "
               "(a loaded or shared machine lengthens the tail: the maximum and the deadline misses say more "
               "about the machine than the law; the median about the law). (a) Per controller, the median "
               "command time (marker; bar: the range over runs), its 99th percentile and the longest command, "
               "against the sample period (black tick: the deadline). (b) The share of its runs in which at "
               f"least one command took longer than the period. {verdict}")
    rows = []
    for lab in labels:
        ct = found[lab]
        periods = ", ".join(_ms(p) for p in sorted(ct.periods)) or "—"
        rows.append([lab, periods, str(ct.runs), _ms(float(np.median(ct.medians)) if ct.medians else math.nan),
                     _ms(float(np.median(ct.p99)) if ct.p99 else math.nan),
                     _ms(float(np.max(ct.maxima)) if ct.maxima else math.nan),
                     f"{ct.late_runs}" + (f" (+{ct.unknown} unknown)" if ct.unknown else ""),
                     f"{ct.late_commands} of {ct.commands}",
                     (f"{np.median(ct.prep_tails):.2g}, {ct.prep_late} late" if ct.prep_tails else "—"),
                     {True: "yes", False: "no", None: "unknown"}[ct.real_time]
                     + (" (every deadline)" if ct.every_deadline else "")])
    head = ["controller", "sample period [ms]", "runs", "median [ms]", "99th percentile [ms]", "max [ms]",
            "runs with a late command", "commands late",
            "preparation: 99th percentile / budget, late", "real time (typical run 99 % on time)"]
    return [FigureBlock("timing", title, caption, fig, height, notes, table=(head, rows))]
