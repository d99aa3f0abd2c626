"""The figures of a report, drawn from stored trajectories and scores only.

Each figure kind a study may ask for (:data:`gustctl.study.spec.FIGURES`, the one
list of kinds) has a builder in :data:`BUILDERS` that returns one or more
:class:`FigureBlock`; a block is one page of the PDF and one ``<figure>`` of the
HTML. Builders never simulate or solve: they read ``results.json`` rows and
``trajectories/KEY.json`` files.

Modules, one per figure family
------------------------------
layout
    Page geometry, :data:`STYLE`, :class:`FigureBlock` and the drawing helpers (time axes,
    legends, ticks, spike clipping).
context
    :class:`FigureContext`: results, controller colours and the cases a figure shows,
    chosen from the study's data.
encounter
    ``open_loop``, ``optimal_cl``, ``optimal_u``, ``states`` (paper Figs. 2-6).
pitch_axis
    ``pitch_axis`` (paper Fig. 7).
sweeps
    ``gain_sweep`` (paper Fig. 8 and any swept controller setting).
noise
    ``noise``: scores against sensor noise.
lift
    ``lift``: the lift of every controller in every case.

Conventions (``docs/problem.md``, "Units and conventions"): convective time
``t* = U t / c`` on every time axis, the gust region shaded from ``t* = 0`` to
``W/c``, the trailing-edge exit ``t* = 1 + W/c`` dashed; one colour per controller
across all figures (uncontrolled blue and optimal black as in the paper), one colour
per gust ratio in the figures that compare gust ratios.
"""

from __future__ import annotations

from typing import Callable

from ...study.spec import FIGURES
from ..results import StudyResults
from .context import FigureContext, controller_colors
from .encounter import open_loop, optimal_cl, optimal_u, states
from .layout import (FOOT_HEIGHT, MARGIN_X, PAGE_SIZE, STYLE, TITLE_HEIGHT, FigureBlock, content_bbox, empty,
                     mpl_text, thin_ticks)
from .lift import lift
from .noise import noise
from .pitch_axis import pitch_axis
from .sweeps import gain_sweep

__all__ = ["FigureBlock", "FigureContext", "build_figures", "controller_colors", "BUILDERS", "PAGE_SIZE",
           "STYLE", "mpl_text", "content_bbox", "TITLE_HEIGHT", "MARGIN_X", "FOOT_HEIGHT"]

_BY_NAME: dict[str, Callable[[FigureContext], list[FigureBlock]]] = {
    "open_loop": open_loop, "optimal_cl": optimal_cl, "optimal_u": optimal_u, "states": states,
    "pitch_axis": pitch_axis, "gain_sweep": gain_sweep, "noise": noise, "lift": lift,
}
#: Figure kind -> builder, in the order of :data:`gustctl.study.spec.FIGURES` (the one list of kinds;
#: the tests require exactly its kinds here, none missing and none extra).
BUILDERS: dict[str, Callable[[FigureContext], list[FigureBlock]]] = dict(
    sorted(_BY_NAME.items(), key=lambda item: FIGURES.index(item[0]) if item[0] in FIGURES else len(FIGURES)))


def build_figures(results: StudyResults) -> list[FigureBlock]:
    """The figure blocks a study asks for (``study.figures``), in its order.

    A figure that cannot be drawn (an unknown kind, or an error while drawing)
    becomes a block with ``figure=None`` and the reason in ``notes``, so that
    the rest of the report is still written.
    """
    ctx = FigureContext(results)
    blocks: list[FigureBlock] = []
    for kind in results.figures:
        builder = BUILDERS.get(kind)
        if builder is None:
            blocks.append(empty(kind, f"Figure {kind!r}", f"unknown figure kind (known: {', '.join(BUILDERS)})"))
            continue
        try:
            new = builder(ctx)
            for blk in new:
                if blk.figure is not None:
                    thin_ticks(blk.figure)
            blocks.extend(new)
        except Exception as exc:  # noqa: BLE001 - one broken figure must not lose the report
            blocks.append(FigureBlock(kind, f"Figure {kind!r}", "", None,
                                      notes=[f"could not be drawn: {type(exc).__name__}: {exc}"]))
    return blocks
