"""Page geometry, styling and the drawing helpers every figure family shares.

A figure is drawn on an A4-landscape :class:`matplotlib.figure.Figure` whose axes
fill a content rectangle below the page title (:func:`new_figure`), so the PDF
writer adds title, caption and page number around it and the HTML writer crops
the same drawing to :func:`content_bbox`.

Time axes follow the conventions of ``docs/problem.md`` ("Units and conventions"):
convective time ``t* = U t / c``, the gust region shaded from ``t* = 0`` to
``W/c``, the trailing-edge exit ``t* = 1 + W/c`` dashed (:func:`decorate`).
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from ...plotting import mark_gust

__all__ = ["FigureBlock", "PAGE_SIZE", "MARGIN_X", "TITLE_HEIGHT", "FOOT_HEIGHT", "STYLE", "T_LABEL",
           "NONE_COLOR", "OPTIMAL_COLOR", "PALETTE", "MARKERS", "DASHES", "MAX_PANELS", "MIN_FONT_SIZE",
           "CAPTION_SIZE", "CAPTION_PITCH", "CAPTION_GAP", "mpl_text", "label", "new_figure", "axes_grid",
           "grid_shape", "content_bbox", "drawing_box", "extent", "fit", "overflow", "overlaps", "caption_lines",
           "text_width", "table_height", "TABLE_PITCH",
           "log_axis", "value_ticks", "thin_ticks", "decorate", "gust_handles", "ref_line", "legend_right",
           "t_end", "clip_spikes", "empty", "paged", "MISS_MARKER", "MISS_GID", "MISS_LABEL", "MISS_CAPTION", "misses",
           "miss_style", "plot_misses", "miss_handle", "scored_line"]

#: A4 landscape [in].
PAGE_SIZE = (11.69, 8.27)
#: Page margins and title band [in].
MARGIN_X, TITLE_HEIGHT, FOOT_HEIGHT = 0.45, 0.75, 1.05
#: Matplotlib settings for every report figure and page.
STYLE = {
    "font.size": 9, "axes.titlesize": 9.5, "axes.titlelocation": "left", "axes.labelsize": 9,
    "legend.fontsize": 8, "legend.frameon": False, "xtick.labelsize": 8, "ytick.labelsize": 8,
    "lines.linewidth": 1.4, "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.6,
    "axes.spines.top": False, "axes.spines.right": False, "pdf.fonttype": 42, "figure.dpi": 120,
    "savefig.dpi": 120,
}

T_LABEL = r"convective time $t^* = Ut/c$ [chords]"
#: The time axis label of a narrow panel (less than :data:`NARROW` inches wide).
T_LABEL_SHORT, NARROW = r"$t^* = Ut/c$ [chords]", 2.7
#: The uncontrolled wing blue and the optimum black, as in the paper (Okabe-Ito blue).
NONE_COLOR, OPTIMAL_COLOR = "#0072B2", "black"
#: Qualitative hues for controller entries (each entry one hue; a swept entry shades it light to
#: dark): Okabe & Ito's colour-blind-safe set without its blue, black and yellow (blue and black
#: are the references'; yellow is unreadable on white), then Paul Tol's muted wine, green, olive
#: and indigo, distinct from them for the common colour-vision deficiencies.
PALETTE = ("#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#882255", "#117733", "#999933",
           "#332288")
#: Markers and dash patterns of controller entries, cycled with :data:`PALETTE` (entry ``i`` takes
#: element ``i`` of each), so two entries of a figure differ in colour, marker and dashes. Without
#: :data:`MISS_MARKER` (and the thin ``x`` that looks like it): an entry's own marker never reads as a miss.
MARKERS = ("o", "s", "^", "D", "v", "P", "<", ">", "h")
DASHES = ("-", (0, (5, 1.5)), (0, (3, 1, 1, 1)), (0, (1, 1)), (0, (6, 1.5, 1, 1.5, 1, 1.5)), (0, (2, 1)))
#: Panels per page in figures with one panel per case.
MAX_PANELS = 12

#: The one marker of a scored run that misses its requirement (``meets_requirement`` False), in every
#: figure that draws scores: a filled cross in the colour of the run's entry (or line), drawn on top. A
#: miss can score a gap J / J_req below 1 (it bought the saving by missing), so it must never pass for a
#: plain point under the yardstick; no entry marker (:data:`MARKERS`) and no other artist uses it.
MISS_MARKER = "X"
#: The ``gid`` of every artist that draws miss points (tests find them by it).
MISS_GID = "miss"
#: The legend label of the miss marker, and the caption sentence of a figure that draws one.
MISS_LABEL = "misses the requirement"
MISS_CAPTION = ("✕: a run that misses the requirement (a gap J / J_req below 1, or a cost below J_req, is bought "
                "by that miss).")


@dataclass
class FigureBlock:
    """One figure group: a PDF page and an HTML ``<figure>``.

    Attributes
    ----------
    key : str
        Figure kind (``open_loop``, ...), with a suffix when a kind has several blocks.
    title : str
        Heading (plain text).
    caption : str
        What is shown and how to read it (plain text).
    figure : matplotlib.figure.Figure or None
        None when there is nothing to draw; ``notes`` say why.
    content_height : float
        Height of the drawing [in] (the content rectangle of the page).
    notes : list of str
        Problems met while drawing (missing trajectories, omitted panels).
    crop : matplotlib.transforms.Bbox or None
        What the HTML shows of the page [in]: the drawing's extent, set by :func:`fit`
        (None: :func:`content_bbox` of ``content_height``).
    table : tuple or None
        ``(head, rows)``: a table of text that belongs to the figure (the numbers it draws), shown
        under its caption as a real table in both formats (searchable, copyable).
    """

    key: str
    title: str
    caption: str
    figure: Any = None
    content_height: float = 3.0
    notes: list[str] = field(default_factory=list)
    crop: Any = None
    table: Any = None


def empty(key: str, title: str, why: str) -> FigureBlock:
    """A block with nothing drawn and the reason as its note."""
    return FigureBlock(key=key, title=title, caption="", figure=None, notes=[f"Nothing to draw: {why}."])


def mpl_text(s: Any) -> str:
    """A user string made safe for matplotlib: ``$`` would start mathtext."""
    return str(s).replace("\\", "\\\\").replace("$", r"\$")


def label(s: Any, n: int = 30) -> str:
    """A user string for a legend or axis: mathtext-safe, cut to ``n`` characters."""
    s = str(s)
    return mpl_text(s if len(s) <= n else s[: n - 1] + "…")


# ---- page geometry ---------------------------------------------------------------------------
def new_figure(height: float, nrows: int, ncols: int, *, legend: float = 1.75, wspace: float = 0.62,
               hspace: float = 0.68, height_ratios=None, title_lines: int = 1):
    """A page-sized figure and a GridSpec filling its content rectangle.

    Margins are fixed in inches (room for tick labels, axis labels, panel titles of
    ``title_lines`` lines above the top row, and a legend column on the right) instead of a
    layout engine, which would cost more than drawing the figure.
    """
    from matplotlib.figure import Figure

    w, h = PAGE_SIZE
    height = min(height, h - TITLE_HEIGHT - FOOT_HEIGHT)
    fig = Figure(figsize=PAGE_SIZE)
    left, right = MARGIN_X + 0.62, w - MARGIN_X - legend
    top, bottom = h - TITLE_HEIGHT - 0.26 - 0.13 * (max(1, title_lines) - 1), h - TITLE_HEIGHT - height + 0.45
    pw = (right - left - (ncols - 1) * wspace) / ncols
    ph = (top - bottom - (nrows - 1) * hspace) / nrows
    gs = fig.add_gridspec(nrows, ncols, left=left / w, right=right / w, top=top / h, bottom=bottom / h,
                          wspace=wspace / pw, hspace=hspace / ph, height_ratios=height_ratios)
    return fig, gs


def axes_grid(fig, gs, nrows: int, ncols: int, *, sharex_col: bool = False) -> np.ndarray:
    """``nrows x ncols`` axes on ``gs``; with ``sharex_col`` inner rows hide their x tick labels."""
    axes = np.empty((nrows, ncols), dtype=object)
    for i in range(nrows):
        for j in range(ncols):
            share = axes[0, j] if (sharex_col and i > 0) else None
            axes[i, j] = fig.add_subplot(gs[i, j], sharex=share)
            if sharex_col and i < nrows - 1:
                axes[i, j].tick_params(labelbottom=False)
    return axes


def grid_shape(n: int, max_cols: int = 4) -> tuple[int, int]:
    """Rows and columns for ``n`` panels, at most ``max_cols`` per row."""
    cols = min(n, max_cols)
    return -(-n // cols), cols


def content_bbox(height: float):
    """The drawing's bounding box on the page [in], for cropping the HTML image."""
    from matplotlib.transforms import Bbox

    w, h = PAGE_SIZE
    height = min(height, h - TITLE_HEIGHT - FOOT_HEIGHT)
    return Bbox([[MARGIN_X - 0.05, h - TITLE_HEIGHT - height - 0.02], [w - MARGIN_X + 0.05, h - TITLE_HEIGHT + 0.04]])


#: Caption text of a figure page: size [pt] and line pitch [in]; the gap between drawing and caption,
#: and the band of the page number at the foot [in].
CAPTION_SIZE, CAPTION_PITCH, CAPTION_GAP, FOOT_BAND = 9.0, 0.16, 0.25, 0.45
#: The smallest text of a figure [pt]: readable in print on A4 (and at the HTML's 1 CSS inch per inch).
MIN_FONT_SIZE = 8.0
#: A figure's table on its PDF page: line pitch [in] and the most of the page it may take below the caption
#: (longer tables continue on the next page).
TABLE_PITCH, TABLE_MAX_HEIGHT = 0.2, 2.4


def table_height(block: "FigureBlock") -> float:
    """The room [in] a figure's table takes on its page, below the caption (0 without a table)."""
    if not block.table:
        return 0.0
    head, rows = block.table
    return min(TABLE_PITCH * (len(rows) + 2) + 0.3, TABLE_MAX_HEIGHT)


@lru_cache(maxsize=None)
def _char_widths(bold: bool) -> tuple[dict[str, float], float]:
    """Advance widths [em] of the font's characters, measured once."""
    from matplotlib.font_manager import FontProperties, findfont, get_font

    font = get_font(findfont(FontProperties(weight="bold" if bold else "normal")))
    font.set_size(100, 72)
    cache: dict[str, float] = {}
    for ch in "".join(chr(c) for c in range(32, 127)) + "±—†θ̇−·…²≤≥":
        font.set_text(ch, 0.0)
        cache[ch] = font.get_width_height()[0] / 64 / 100
    return cache, cache.get("M", 0.8)


def text_width(s: str, size: float, bold: bool = False) -> float:
    """Approximate width of plain text [in] at ``size`` points (the report's sans-serif font)."""
    cache, default = _char_widths(bold)
    return sum(cache.get(ch, default) for ch in s) * size / 72


def caption_lines(block: FigureBlock) -> list[tuple[str, str]]:
    """The caption and notes of a figure page, wrapped to the page width: ``(line, colour)`` pairs."""
    w = PAGE_SIZE[0] - 2 * MARGIN_X
    chars = int(w / text_width("abcdefghij klmnopqrstuvwxyz", CAPTION_SIZE) * 27)
    lines = [(line, "0.15") for line in (textwrap.wrap(block.caption, chars) if block.caption else [])]
    for note in block.notes:
        lines += [(line, "#7a4f00") for line in textwrap.wrap(f"Note: {note}", chars)]
    return lines


def drawing_box(block: FigureBlock):
    """Where a figure's drawing may go on its page [in, from the bottom left]: between the page
    margins, below the title band, and above its caption (as many lines as it wraps to) and the
    page number."""
    from matplotlib.transforms import Bbox

    w, h = PAGE_SIZE
    bottom = FOOT_BAND + CAPTION_PITCH * len(caption_lines(block)) + CAPTION_GAP + table_height(block)
    return Bbox([[MARGIN_X - 0.12, bottom], [w - MARGIN_X + 0.12, h - TITLE_HEIGHT + 0.05]])


def extent(fig, renderer=None):
    """The drawing's bounding box [in]: every axes with its ticks, labels, titles, legend and texts,
    and the figure's own texts and legends. Artists clipped to their axes (the data) stay inside them,
    so they are not measured one by one (that is what makes matplotlib's own tight box slow)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.transforms import Bbox

    renderer = renderer or FigureCanvasAgg(fig).get_renderer()
    boxes = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        extra = [a for a in (ax.get_legend(), *ax.texts) if a is not None and a.get_visible()]
        extra += [a for a in ax.get_children() if not a.get_clip_on() and a.get_visible()
                  and a not in extra and hasattr(a, "get_window_extent") and not hasattr(a, "axis_name")]
        bb = ax.get_tightbbox(renderer, bbox_extra_artists=extra)
        if bb is not None and bb.width and bb.height:
            boxes.append(bb)
    for a in (*fig.legends, *fig.texts):
        if a.get_visible():
            boxes.append(a.get_window_extent(renderer))
    return Bbox.union(boxes).transformed(fig.dpi_scale_trans.inverted()) if boxes else \
        Bbox([[0, 0], list(fig.get_size_inches())])


def fit(block: FigureBlock, *, passes: int = 3) -> None:
    """Make a figure's drawing fit its box on the page (:func:`drawing_box`), then record its extent.

    Every text of the figure is raised to :data:`MIN_FONT_SIZE`. The drawing's tight bounding box
    (tick labels, titles, legends, everything) is measured; where it crosses the box, the axes
    are moved and shrunk together, an affine map of their positions (legends and labels anchored
    to them follow), and measured again. Afterwards ``block.content_height`` is the drawing's
    height below the title band (the PDF puts the caption under it) and ``block.crop`` its extent
    (what the HTML shows), so neither format clips a title, legend or label.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text
    from matplotlib.transforms import Bbox

    fig = block.figure
    if fig is None:
        return
    for t in fig.findobj(Text):
        if t.get_text() and t.get_fontsize() < MIN_FONT_SIZE:
            t.set_fontsize(MIN_FONT_SIZE)
    box = drawing_box(block)
    canvas = FigureCanvasAgg(fig)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    w, h = PAGE_SIZE
    bb = extent(fig, canvas.get_renderer())
    for _ in range(passes):
        over = (box.x0 - bb.x0, bb.x1 - box.x1, box.y0 - bb.y0, bb.y1 - box.y1)   # left, right, bottom, top
        if not axes or max(over) <= 0.005:
            break
        pos = [ax.get_position() for ax in axes]
        x0, x1 = min(p.x0 for p in pos) * w, max(p.x1 for p in pos) * w
        y0, y1 = min(p.y0 for p in pos) * h, max(p.y1 for p in pos) * h
        nx0, nx1 = x0 + max(over[0], 0) + 0.02 * (over[0] > 0), x1 - max(over[1], 0) - 0.02 * (over[1] > 0)
        ny0, ny1 = y0 + max(over[2], 0) + 0.02 * (over[2] > 0), y1 - max(over[3], 0) - 0.02 * (over[3] > 0)
        if nx1 - nx0 < 0.3 * (x1 - x0) or ny1 - ny0 < 0.3 * (y1 - y0):
            break                                  # no room to make: leave it to the eye (and the tests)
        sx, sy = (nx1 - nx0) / (x1 - x0), (ny1 - ny0) / (y1 - y0)
        for ax, p in zip(axes, pos):
            ax.set_position([(nx0 + (p.x0 * w - x0) * sx) / w, (ny0 + (p.y0 * h - y0) * sy) / h,
                             p.width * w * sx / w, p.height * h * sy / h])
        bb = extent(fig, canvas.get_renderer())
    top = h - TITLE_HEIGHT + 0.05
    block.content_height = max(top - bb.y0, 0.5)
    block.crop = Bbox([[max(bb.x0, box.x0) - 0.04, max(bb.y0, box.y0) - 0.04],
                       [min(bb.x1, box.x1) + 0.04, min(bb.y1, top) + 0.04]])


def overlaps(fig, *, tol: float = 1.0) -> list[str]:
    """Texts of different panels that overlap each other: the axis labels, titles and tick labels of
    each visible axes and every legend (window extents, in pixels, overlapping by more than
    ``tol`` in both directions). Empty when every label can be read; for tests."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    items: list[tuple[int, str, Any]] = []
    for k, ax in enumerate(a for a in fig.axes if a.get_visible()):
        texts = [("title", t) for t in (ax.title, ax._left_title, ax._right_title)]
        texts += [("xlabel", ax.xaxis.label), ("ylabel", ax.yaxis.label)]
        for name, axis in (("xtick", ax.xaxis), ("ytick", ax.yaxis)):
            lo, hi = sorted(axis.get_view_interval())
            span = (hi - lo) * 1e-9
            texts += [(name, t) for t, loc in zip(axis.get_majorticklabels(), axis.get_majorticklocs())
                      if lo - span <= loc <= hi + span]
        for name, t in texts:
            if t.get_visible() and t.get_text().strip():
                items.append((k, f"axes {k} {name} {t.get_text()[:30]!r}", t.get_window_extent(renderer)))
        leg = ax.get_legend()
        if leg is not None:
            items.append((k, f"axes {k} legend", leg.get_window_extent(renderer)))
    found = []
    for i, (ka, na, a) in enumerate(items):
        for kb, nb, b in items[i + 1:]:
            if ka == kb:
                continue
            if min(a.x1, b.x1) - max(a.x0, b.x0) > tol and min(a.y1, b.y1) - max(a.y0, b.y0) > tol:
                found.append(f"{na} overlaps {nb}")
    return found


def overflow(block: FigureBlock) -> dict[str, float]:
    """How far [in] the block's drawing crosses its box on each side (0 where it does not): the check
    :func:`fit` makes, for tests."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    box = drawing_box(block)
    bb = block.figure.get_tightbbox(FigureCanvasAgg(block.figure).get_renderer())      # everything, slowly
    return {"left": max(box.x0 - bb.x0, 0.0), "right": max(bb.x1 - box.x1, 0.0),
            "bottom": max(box.y0 - bb.y0, 0.0), "top": max(bb.y1 - box.y1, 0.0)}


# ---- axes and ticks ----------------------------------------------------------------------------
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def log_axis(axis) -> None:
    """Log scale with ``10ⁿ`` tick labels in plain text (mathtext labels are slow to lay out)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    def fmt(v, _pos):
        if v <= 0:
            return ""
        e = math.log10(v)
        if abs(e - round(e)) > 1e-9:
            return ""
        e = int(round(e))
        return {0: "1", 1: "10"}.get(e, "10" + str(e).translate(_SUPERSCRIPT))

    axis.set_major_formatter(FuncFormatter(fmt))
    axis.set_minor_formatter(NullFormatter())


def value_ticks(axis, values: list[float]) -> None:
    """Ticks at exactly the given values, labelled ``%g`` (a few swept levels)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    if len(values) > 8:
        return
    axis.set_major_locator(FixedLocator(values))
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_locator(NullLocator())


def thin_ticks(fig) -> None:
    """At most 5-6 major ticks per linear axis and a few minor ticks per decade on log axes.

    Each tick is several artists; with matplotlib's defaults the ticks cost more to
    draw than the data.
    """
    from matplotlib.ticker import AutoLocator, LogLocator, MaxNLocator

    for ax in fig.axes:
        for axis, n in ((ax.xaxis, 6), (ax.yaxis, 5)):
            if axis.get_scale() == "log":
                if isinstance(axis.get_minor_locator(), LogLocator):
                    axis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
            elif isinstance(axis.get_major_locator(), AutoLocator):      # not ticks a builder chose
                axis.set_major_locator(MaxNLocator(nbins=n, steps=[1, 2, 2.5, 5, 10]))


# ---- time axes -------------------------------------------------------------------------------
def decorate(ax, width: float, ylabel: str, *, xlabel: bool = True, t_end: float | None = None) -> None:
    """A ``t*`` axis: gust region and trailing-edge exit marked, labels, limits ``[0, t_end]``."""
    mark_gust(ax, width, label=False)
    if xlabel:
        narrow = ax.get_position().width * ax.figure.get_figwidth() < NARROW
        ax.set_xlabel(T_LABEL_SHORT if narrow else T_LABEL)
    ax.set_ylabel(ylabel)
    if t_end is not None:
        ax.set_xlim(0.0, t_end)


def t_end(trajs) -> float | None:
    """The latest final ``t*`` of the trajectories that could be read (None if none)."""
    ends = [float(tr.t_star[-1]) for tr in trajs if tr is not None]
    return max(ends) if ends else None


def gust_handles():
    """Legend entries for the gust region and the trailing-edge exit."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [Patch(color="0.88", label="gust region (LE in gust)"),
            Line2D([], [], color="0.3", ls="--", lw=1.0, label="trailing-edge exit")]


def ref_line(ax, cl_ref: float, label: bool = False) -> None:
    """The dotted ``C_L,ref`` line (when the results know it)."""
    if math.isfinite(cl_ref):
        ax.axhline(cl_ref, color="0.35", lw=0.9, ls=":", label=r"$C_{L,\mathrm{ref}}$" if label else None)


def legend_right(ax, handles=None, title: str | None = None, ncol: int = 1) -> None:
    """A legend in the column right of ``ax``."""
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
              title=title, title_fontsize=8, ncol=ncol)


def clip_spikes(ax, series: list[tuple[str, np.ndarray, np.ndarray]], what: str, unit: str) -> str | None:
    """Zoom the y axis past isolated spikes (a few samples far outside the rest).

    ``series`` holds ``(label, t_star, y)``. Returns a note naming each clipped line,
    its extreme value and where it occurs, or None when nothing is clipped.
    """
    data = [y[np.isfinite(y)] for _, _, y in series if y.size]
    if not data:
        return None
    allv = np.concatenate(data)
    lo, hi = np.percentile(allv, [0.5, 99.5])
    span = max(hi - lo, 1e-12)
    if float(allv.max()) - float(allv.min()) <= 2.5 * span:
        return None
    pad = 0.12 * span
    ax.set_ylim(lo - pad, hi + pad)
    clipped = []
    for name, t, y in series:
        out = np.flatnonzero((y > hi + pad) | (y < lo - pad))
        if not out.size:
            continue
        k = out[np.argmax(np.abs(y[out]))]
        steps = np.diff(t)[np.minimum(out, t.size - 2)]
        clipped.append(f"{name}: {out.size} sample{'s' if out.size > 1 else ''} off the axis, up to "
                       f"{what} = {y[k]:.4g} {unit} at t* = {t[k]:.3g}, on grid steps as short as "
                       f"Δt* = {steps.min():.1g}")
    return ("the axis is zoomed past isolated spikes (" + "; ".join(clipped) + ")") if clipped else None


# ---- runs that miss the requirement ------------------------------------------------------------
def misses(row: dict) -> bool:
    """Whether a score row misses its requirement (False for rows that meet it and for references,
    whose ``meets_requirement`` is None or absent)."""
    return row.get("meets_requirement") is False


def miss_style(color: Any, **kw: Any) -> dict[str, Any]:
    """Keyword arguments of ``ax.plot`` for miss points in ``color``: :data:`MISS_MARKER` filled in the
    colour, with a thin white edge that stands it off the line it sits on, above the other points.

    Parameters
    ----------
    color : color
        The colour of the run's entry (or of the line its points belong to).
    **kw
        Overrides (``ms``, ``zorder``, ...).
    """
    style = dict(color=color, ls="none", marker=MISS_MARKER, ms=8.0, mfc=color, mec="white", mew=0.7, zorder=7,
                 gid=MISS_GID)
    style.update(kw)
    return style


def plot_misses(ax, x, y, miss, color: Any, **kw: Any):
    """Draw the points ``(x, y)`` flagged in ``miss`` with the miss style (:func:`miss_style`), on top.

    The caller draws the other points with its own markers (and no marker at the missed ones), so a
    miss shows one marker only.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    x, y : array_like
        The points of one line or one run.
    miss : array_like of bool
        Which of them miss the requirement (:func:`misses` of their rows).
    color : color
        The line's (entry's) colour.
    **kw
        Overrides of :func:`miss_style`.

    Returns
    -------
    matplotlib.lines.Line2D or None
        The artist of the miss points (``gid`` :data:`MISS_GID`); None when no point misses.
    """
    miss = np.asarray(miss, bool)
    if not miss.any():
        return None
    (line,) = ax.plot(np.asarray(x, float)[miss], np.asarray(y, float)[miss], **miss_style(color, **kw))
    return line


def scored_line(ax, x, y, miss, style: dict[str, Any], *, at=None, **kw: Any):
    """One line of scores (``ax.errorbar``): its own marker at the points that meet the requirement,
    the miss marker on top at those that miss (:func:`plot_misses`), never both at one point.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    x, y : array_like
        The line's points.
    miss : bool or array_like of bool
        Which points miss the requirement (one flag for all of them, or one per point).
    style : dict
        The line's ``ax.plot`` style (:meth:`ControllerStyle.points`); its ``color`` colours the misses.
    at : slice or array_like of int, optional
        The points that carry a marker (default every one; a reference line staggers its markers).
    **kw
        Further ``ax.errorbar`` arguments (``yerr``, ``capsize``, ``lw``).

    Returns
    -------
    matplotlib.lines.Line2D or None
        The artist of the miss points (:func:`plot_misses`).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    miss = np.broadcast_to(np.asarray(miss, bool), x.shape)
    marked = np.zeros(x.shape, bool)
    marked[slice(None) if at is None else at] = True
    ax.errorbar(x, y, **{**style, **kw, "markevery": np.flatnonzero(marked & ~miss).tolist()})
    return plot_misses(ax, x, y, marked & miss, style.get("color", "0.3"))


def miss_handle(label: str = MISS_LABEL, color: Any = "0.3"):
    """The legend entry of the miss marker (grey: the points take their entry's colour)."""
    from matplotlib.lines import Line2D

    return Line2D([], [], label=label, **miss_style(color, gid=None))


def paged(key: str, title: str, n: int, pages: int) -> tuple[str, str]:
    """The block key and title of page ``n`` (from 0) of a figure drawn on ``pages`` pages:
    ``key``/``title`` alone, else ``key-2``, ``title (2 of 3)``."""
    if pages == 1:
        return key, title
    return f"{key}-{n + 1}", f"{title} ({n + 1} of {pages})"
