"""What every figure builder reads: the results, the colours, and the cases a figure shows.

Figures that compare cases on one page need a few choices (which gust profile and
pitch axis make "the grid" of paper Figs. 2-6, which gust width the open-loop
figure shows). They are derived from the study's own cases, never from the paper's
numbers, by the rules in :class:`FigureContext`; for the paper's study they pick the
paper's choices (sine-squared gusts, ``x_C = 0.25c``, ``W = 3c``) because those are
what its cases are built around.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from ...plotting import gust_ratio_colors
from ..results import CaseInfo, StudyResults
from .layout import DASHES, MARKERS, NONE_COLOR, OPTIMAL_COLOR, PALETTE

__all__ = ["FigureContext", "ControllerStyle", "controller_colors", "controller_styles", "group_styles", "shade",
           "REFERENCE_STYLES", "middle", "most_common", "by_width"]

@dataclass(frozen=True)
class ControllerStyle:
    """How one controller label is drawn in every figure of a report.

    Attributes
    ----------
    color : str
        Hex colour (the swatch of the tables too).
    marker : str
        Matplotlib marker of the label's entry.
    dashes : str or tuple
        Matplotlib line style of the label's entry.
    order : int
        The entry's index in the study (staggers the markers of overlapping time histories).
    swept : bool
        Whether the label is one member of a swept entry (its shade tells it from the others, so its
        time histories carry no markers).
    """

    color: str
    marker: str
    dashes: Any = "-"
    order: int = 0
    swept: bool = False

    def line(self, **kw: Any) -> dict[str, Any]:
        """Keyword arguments of ``ax.plot`` for a time history: colour, dashes and the marker (drawn
        at a few points only, by :meth:`plot_history`)."""
        style = dict(color=self.color, ls=self.dashes, marker="" if self.swept else self.marker, ms=4.2,
                     mfc="white", mew=1.0)
        style.update(kw)
        return style

    def plot_history(self, ax, t, y, **kw: Any):
        """Draw a time history with markers every 22 % of its time span, staggered by entry so
        that lines drawn on top of each other stay tellable apart (noise does not crowd them)."""
        t = np.asarray(t, float)
        style = self.line(**kw)
        if style.get("marker") and t.size > 1:
            span = t[-1] - t[0]
            at = t[0] + span * np.arange(0.03 + 0.047 * (self.order % 5), 1.0, 0.22)
            style["markevery"] = sorted(set(np.searchsorted(t, at).clip(0, t.size - 1).tolist()))
        return ax.plot(t, y, **style)

    def points(self, **kw: Any) -> dict[str, Any]:
        """Keyword arguments of ``ax.plot``/``ax.errorbar`` for scores joined by a line (one marker per point)."""
        style = dict(color=self.color, ls=self.dashes, marker=self.marker, ms=4.5)
        style.update(kw)
        return style

    def handle(self, label: str, *, points: bool = False, **kw: Any):
        """A legend entry drawn as this style (a time history's, or with ``points`` a scored line's)."""
        from matplotlib.lines import Line2D

        style = self.points(**kw) if points else self.line(**kw)
        style.pop("markevery", None)
        return Line2D([], [], label=label, **style)


#: The references: the uncontrolled wing blue, the optimum black dashed (as in the paper).
REFERENCE_STYLES = {"none": ControllerStyle(NONE_COLOR, "", "-", 0),
                    "optimal": ControllerStyle(OPTIMAL_COLOR, "", (0, (5, 2)), 0)}


def shade(color: Any, t: float) -> str:
    """``color`` mixed towards white (``t < 0``) or black (``t > 0``) by ``|t|`` (0 to 1), as hex."""
    from matplotlib.colors import to_hex, to_rgb

    rgb = np.asarray(to_rgb(color))
    target = np.ones(3) if t < 0 else np.zeros(3)
    return to_hex(rgb + abs(t) * (target - rgb))


#: The lightest and darkest shade of a swept entry (mixed with white, then black).
_SWEEP_SHADES = (-0.7, 0.6)


def controller_styles(results: StudyResults) -> dict[str, ControllerStyle]:
    """One :class:`ControllerStyle` per controller label, the same in every figure of a report.

    ``none`` is blue and ``optimal`` black dashed (as in the paper). Every ``[[controllers]]``
    entry (a group of labels: a sweep, or one label) takes the next hue, marker and dash
    pattern of :data:`PALETTE`, :data:`MARKERS`, :data:`DASHES`, so two entries never share a
    colour; the members of a swept entry share its hue, marker and dashes and are shaded from
    light to dark as the swept value grows (study order). Labels only the rows know (no
    study entry) come last, one hue each.
    """
    styles: dict[str, ControllerStyle] = dict(REFERENCE_STYLES)
    groups: dict[str, list[dict]] = {}
    for c in results.study.get("controllers", []):
        groups.setdefault(str(c.get("group") or c.get("label")), []).append(c)
    labels = [[str(m["label"]) for m in members] for members in groups.values()]
    labels += [[lab] for lab in results.controller_labels
               if lab not in styles and not any(lab in g for g in labels)]
    for i, members in enumerate(labels):
        base = PALETTE[i % len(PALETTE)]
        marker, dashes = MARKERS[i % len(MARKERS)], DASHES[i % len(DASHES)]
        k = len(members) - 1
        lo, hi = _SWEEP_SHADES
        for j, lab in enumerate(members):
            color = shade(base, lo + (hi - lo) * j / k) if k else shade(base, 0.0)
            styles.setdefault(lab, ControllerStyle(color, marker, dashes, i, swept=k > 0))
    return styles


def group_styles(results: StudyResults) -> dict[str, ControllerStyle]:
    """The unshaded style of each ``[[controllers]]`` entry (group label), for a line that stands for
    a whole sweep (``versus:SETTING``)."""
    out: dict[str, ControllerStyle] = {}
    seen: list[str] = []
    for c in results.study.get("controllers", []):
        g = str(c.get("group") or c.get("label"))
        if g not in seen:
            seen.append(g)
    for i, g in enumerate(seen):
        out[g] = ControllerStyle(shade(PALETTE[i % len(PALETTE)], 0.0), MARKERS[i % len(MARKERS)],
                                 DASHES[i % len(DASHES)], i)
    return out


def controller_colors(results: StudyResults) -> dict[str, Any]:
    """One colour per controller label, the same in every figure and table swatch
    (:func:`controller_styles`)."""
    return {lab: st.color for lab, st in controller_styles(results).items()}


def middle(values: Iterable[float]) -> float:
    """The middle of the distinct sorted values (the upper one of two middles)."""
    vals = sorted(set(values))
    return vals[len(vals) // 2]


def most_common(values: Iterable[Any]) -> list[Any]:
    """The values that occur most often, in order of first occurrence."""
    counts = Counter(values)
    top = max(counts.values(), default=0)
    return [v for v in counts if counts[v] == top]


def by_width(cases: list[CaseInfo]) -> dict[float, list[CaseInfo]]:
    """Cases grouped by gust width (ascending), each group by gust ratio."""
    out: dict[float, list[CaseInfo]] = {}
    for c in sorted(cases, key=lambda c: (c.gust_width, c.gust_ratio)):
        out.setdefault(c.gust_width, []).append(c)
    return out


class FigureContext:
    """The results of a study with what its figures share.

    Attributes
    ----------
    results : StudyResults
    colors : dict
        Controller label -> colour (:func:`controller_colors`).
    styles : dict
        Controller label -> :class:`ControllerStyle` (colour, marker, dashes).
    group_styles : dict
        Controller entry (group label) -> its unshaded style (:func:`group_styles`).
    cases : list of CaseInfo
        Physical cases in study order.
    gust : str
        The gust profile of the grid: the profile most cases use (ties: the first
        in study order).
    axis : float
        The pitch axis of the grid [chords]: the one most cases of that profile use
        (ties: the middle of the tied axes, so a study that spreads its cases evenly
        over axes ``0 ... 0.5c`` shows the quarter chord).
    grid : list of CaseInfo
        The cases of the gust-ratio x gust-width grid (paper Figs. 2-6): profile
        ``gust`` pitched about ``axis``.
    gr_colors : dict
        Gust ratio -> colour, light to dark, the same in every figure.
    params : dict
        The stored model parameters (SI units, radians).
    cl_ref : float
        ``C_L,ref`` (NaN if the results do not record it).
    """

    def __init__(self, results: StudyResults) -> None:
        self.results = results
        self.styles = controller_styles(results)
        self.colors = {lab: st.color for lab, st in self.styles.items()}
        self.group_styles = group_styles(results)
        self.cases = results.cases()
        self.gr_colors = gust_ratio_colors(sorted({c.gust_ratio for c in self.cases}))
        gusts = most_common(c.gust for c in self.cases)
        self.gust = gusts[0] if gusts else ""
        axes = most_common(c.pitch_axis for c in self.cases if c.gust == self.gust)
        self.axis = middle(axes) if axes else math.nan
        self.grid = [c for c in self.cases if c.gust == self.gust and c.pitch_axis == self.axis]
        self.params = results.run.get("params", {}) or {}
        self.cl_ref = float(self.params.get("cl_ref", math.nan))
        self._frontiers: list[dict[str, Any]] | None = None

    @property
    def frontiers(self) -> list[dict[str, Any]]:
        """The stored frontiers (``results.json["frontiers"]``; [] in results without them).

        Taken from ``results.frontiers`` where the reader provides it, else read from
        ``results.json`` once.
        """
        if self._frontiers is None:
            found = getattr(self.results, "frontiers", None)
            if found is None:
                from ...study import store

                try:
                    found = store.read_results(self.results.path).get("frontiers")
                except (store.ResultsFormatError, OSError):
                    found = None
            self._frontiers = [f for f in (found or []) if isinstance(f, dict)]
        return self._frontiers

    def style(self, label: str) -> ControllerStyle:
        """The style of a controller label (grey circles for a label the report does not know)."""
        return self.styles.get(label) or ControllerStyle("#777777", "o", "-", 0)

    def traj(self, key: str, notes: list[str]):
        """The stored trajectory ``key``, or None with a note saying why it is not drawn."""
        tr = self.results.trajectory(key)
        if tr is None:
            msg = f"trajectory {key} could not be read ({self.results.missing.get(key, 'missing')}); not drawn"
            if msg not in notes:
                notes.append(msg)
        return tr

    def gr_handles(self, grs: Iterable[float]):
        """Legend entries, one per gust ratio."""
        from matplotlib.lines import Line2D

        return [Line2D([], [], color=self.gr_colors[gr], label=f"GR = {gr:g}") for gr in grs]
