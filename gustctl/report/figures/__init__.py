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
histories
    ``histories``: u, theta, theta_dot and C_L of every controller of a case, hardware and
    requirement against its yardstick optimum, with the actuator's bound and the envelope drawn.
frontier
    ``frontier``: J against the terminal pitch error, the optimal frontier of the tolerance
    family with every controller's runs as points.
margins
    ``margins``: Bode diagrams and margins of the linear loops (P, LQR, TVLQR at three instants),
    broken at the actuator input (:mod:`gustctl.margins`), with the gust-to-C_L sensitivity.
timing
    ``timing``: each controller's command time (median, 99th percentile, max) against the sample
    period, the runs that missed a deadline, the machine that ran them.
spectra
    ``spectra``: for turbulent cases, the realised gust spectrum against the von Karman / Dryden
    target, and the lift spectra with and without control.
versus
    ``versus:AXIS``: the gap to the requirement optimum and the cost against any case or hardware axis of
    ``VERSUS_AXES`` (a parameterised kind, resolved by :func:`builder`).

Conventions (``docs/problem.md``, "Units and conventions"): convective time
``t* = U t / c`` on every time axis, the gust region shaded from ``t* = 0`` to
``W/c``, the trailing-edge exit ``t* = 1 + W/c`` dashed; one colour per controller
across all figures (uncontrolled blue and optimal black as in the paper), one colour
per gust ratio in the figures that compare gust ratios. A run that misses its requirement is drawn
with one marker in every figure of scores (:data:`layout.MISS_MARKER`, a filled cross in its entry's
colour, explained in the legend and caption; no entry's own marker is a cross): its gap can fall below 1,
bought by the miss. An open marker never means a miss (in ``versus:SETTING`` it is a fixed controller).
"""

from __future__ import annotations

from contextvars import ContextVar
from typing import Callable

from ...study.spec import FIGURES
from ..results import StudyResults
from .context import FigureContext, controller_colors
from .encounter import open_loop, optimal_cl, optimal_u, states
from .frontier import frontier
from .layout import (CAPTION_PITCH, CAPTION_SIZE, FOOT_HEIGHT, MARGIN_X, PAGE_SIZE, STYLE, TITLE_HEIGHT,
                     FigureBlock, caption_lines, content_bbox, empty, fit, mpl_text, overflow, overlaps, table_height,
                     text_width,
                     thin_ticks)
from .histories import histories
from .lift import lift
from .margins import margins
from .noise import noise
from .pitch_axis import pitch_axis
from .spectra import spectra
from .sweeps import gain_sweep
from .timing import timing
from .versus import VERSUS_AXES, versus_builder

__all__ = ["FigureBlock", "FigureContext", "build_figures", "ON_KIND", "builder", "controller_colors", "BUILDERS",
           "PARAMETERISED", "VERSUS_AXES", "LEADING", "PAGE_SIZE",
           "STYLE", "mpl_text", "content_bbox", "TITLE_HEIGHT", "MARGIN_X", "FOOT_HEIGHT", "fit", "overflow",
           "overlaps",
           "caption_lines", "text_width", "table_height", "CAPTION_SIZE", "CAPTION_PITCH"]

_BY_NAME: dict[str, Callable[[FigureContext], list[FigureBlock]]] = {
    "open_loop": open_loop, "optimal_cl": optimal_cl, "optimal_u": optimal_u, "states": states,
    "pitch_axis": pitch_axis, "gain_sweep": gain_sweep, "noise": noise, "lift": lift, "histories": histories,
    "frontier": frontier, "margins": margins, "timing": timing, "spectra": spectra,
}
#: Figure kind -> builder, in the order of :data:`gustctl.study.spec.FIGURES` (the one list of kinds;
#: the tests require exactly its kinds here, none missing and none extra).
BUILDERS: dict[str, Callable[[FigureContext], list[FigureBlock]]] = dict(
    sorted(_BY_NAME.items(), key=lambda item: FIGURES.index(item[0]) if item[0] in FIGURES else len(FIGURES)))

#: Parameterised kinds ``NAME:ARG`` -> factory of the builder for ARG (``versus:gust_ratio``).
PARAMETERISED: dict[str, Callable[[str], Callable[[FigureContext], list[FigureBlock]]]] = {
    "versus": versus_builder,
}

#: Kinds the report leads with (right after its summary), whatever their place in ``figures``.
LEADING = ("frontier",)


def builder(kind: str) -> Callable[[FigureContext], list[FigureBlock]]:
    """The builder of a figure kind: a name of :data:`BUILDERS` or ``NAME:ARG`` of :data:`PARAMETERISED`.

    Raises
    ------
    ValueError
        For an unknown kind or argument; the message lists what is valid.
    """
    if kind in BUILDERS:
        return BUILDERS[kind]
    name, sep, arg = kind.partition(":")
    if sep and name in PARAMETERISED:
        return PARAMETERISED[name](arg)
    raise ValueError(f"unknown figure kind (known: {', '.join(BUILDERS)}, "
                     + ", ".join(f"{p}:AXIS with AXIS one of {', '.join(VERSUS_AXES)}" for p in PARAMETERISED)
                     + ")")


#: Called with each figure kind once it is drawn, unless :func:`build_figures` is given its own
#: ``on_kind`` (the report writer sets it for its progress bar, around its call).
ON_KIND: ContextVar[Callable[[str], None] | None] = ContextVar("gustctl_figures_on_kind", default=None)


def build_figures(results: StudyResults, on_kind: Callable[[str], None] | None = None) -> list[FigureBlock]:
    """The figure blocks a study asks for (``study.figures``), in its order.

    ``on_kind(kind)`` (default :data:`ON_KIND`'s value) is called after each kind is drawn (the
    report's progress).

    A figure that cannot be drawn (an unknown kind, or an error while drawing)
    becomes a block with ``figure=None`` and the reason in ``notes``, so that
    the rest of the report is still written. The kinds of :data:`LEADING` come
    first (the report leads with them), the rest in the study's order.
    """
    on_kind = on_kind or ON_KIND.get()
    ctx = FigureContext(results)
    blocks: list[FigureBlock] = []
    kinds = [k for k in results.figures if k in LEADING] + [k for k in results.figures if k not in LEADING]
    for kind in kinds:
        try:
            build = builder(kind)
        except ValueError as exc:
            blocks.append(empty(kind.replace(":", "-"), f"Figure {kind!r}", str(exc)))
            if on_kind is not None:
                on_kind(kind)
            continue
        try:
            new = build(ctx)
            for blk in new:
                if blk.figure is not None:
                    thin_ticks(blk.figure)
                    fit(blk)
            blocks.extend(new)
        except Exception as exc:  # noqa: BLE001 - one broken figure must not lose the report
            blocks.append(FigureBlock(kind, f"Figure {kind!r}", "", None,
                                      notes=[f"could not be drawn: {type(exc).__name__}: {exc}"]))
        finally:
            if on_kind is not None:
                on_kind(kind)
    return blocks
