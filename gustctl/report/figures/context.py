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
from typing import Any, Iterable

from ...plotting import gust_ratio_colors
from ..results import CaseInfo, StudyResults
from .layout import NONE_COLOR, OPTIMAL_COLOR, PALETTE

__all__ = ["FigureContext", "controller_colors", "middle", "most_common", "by_width"]

#: Sequential colour maps of swept controllers, one per swept group.
_SWEEP_MAPS = ("plasma", "winter", "copper", "spring")


def controller_colors(results: StudyResults) -> dict[str, Any]:
    """One colour per controller label, the same in every figure.

    ``none`` is blue and ``optimal`` black (as in the paper); the members of a
    swept controller share a sequential colour map (light to dark as the swept
    value grows); other controllers take distinct qualitative colours.
    """
    import matplotlib

    colors: dict[str, Any] = {"none": NONE_COLOR, "optimal": OPTIMAL_COLOR}
    groups: dict[str, list[dict]] = {}
    for c in results.study.get("controllers", []):
        groups.setdefault(str(c.get("group") or c.get("label")), []).append(c)
    n_plain, n_sweep = 0, 0
    for members in groups.values():
        if len(members) > 1 or any(m.get("sweep") for m in members):
            cmap = matplotlib.colormaps[_SWEEP_MAPS[n_sweep % len(_SWEEP_MAPS)]]
            n_sweep += 1
            k = max(len(members) - 1, 1)
            for i, m in enumerate(members):
                colors[str(m["label"])] = cmap(0.82 * i / k) if len(members) > 1 else cmap(0.4)
        else:
            colors[str(members[0]["label"])] = PALETTE[n_plain % len(PALETTE)]
            n_plain += 1
    for lab in results.controller_labels:
        if lab not in colors:
            colors[lab] = PALETTE[n_plain % len(PALETTE)]
            n_plain += 1
    return colors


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
        self.colors = controller_colors(results)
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
