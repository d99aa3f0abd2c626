"""The figures of a report, drawn from stored trajectories and scores only.

Each figure kind a study may ask for (:data:`gustctl.study.spec.FIGURES`) has a
builder here that returns one or more :class:`FigureBlock`; a block is one page
of the PDF and one ``<figure>`` of the HTML. Builders never simulate or solve:
they read ``results.json`` rows and ``trajectories/KEY.json`` files.

Conventions (spec, "Figures"): convective time ``t* = U t / c`` on every time
axis, the gust region shaded from ``t* = 0`` to ``W/c``, the trailing-edge exit
``t* = 1 + W/c`` dashed; one colour per controller across all figures
(uncontrolled blue and optimal black as in the paper), one colour per gust ratio
in the figures that compare gust ratios.

Figures are drawn on an A4-landscape :class:`matplotlib.figure.Figure` whose
constrained layout is confined to a content rectangle below the page title, so
the PDF writer adds title, caption and page number around it and the HTML writer
crops the same drawing to its content.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import numpy as np

from ..plotting import gust_ratio_colors, mark_gust
from .results import REFERENCES, CaseInfo, StudyResults
from .tables import J_COLUMNS, score_tables

__all__ = ["FigureBlock", "build_figures", "controller_colors", "PAGE_SIZE", "STYLE", "mpl_text",
           "content_bbox", "TITLE_HEIGHT"]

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
NONE_COLOR, OPTIMAL_COLOR = "tab:blue", "black"
_PALETTE = ("tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
            "tab:cyan", "tab:gray")
_SWEEP_MAPS = ("plasma", "winter", "copper", "spring")
_MAX_PANELS = 12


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
        None when there is nothing to draw; ``note`` says why.
    content_height : float
        Height of the drawing [in] (the content rectangle of the page).
    notes : list of str
        Problems met while drawing (missing trajectories, omitted panels).
    """

    key: str
    title: str
    caption: str
    figure: Any = None
    content_height: float = 3.0
    notes: list[str] = field(default_factory=list)


def mpl_text(s: Any) -> str:
    """A user string made safe for matplotlib: ``$`` would start mathtext."""
    return str(s).replace("\\", "\\\\").replace("$", r"\$")


def _new_figure(height: float, nrows: int, ncols: int, *, legend: float = 1.75, wspace: float = 0.62,
                hspace: float = 0.68, height_ratios=None):
    """A page-sized figure and a GridSpec filling its content rectangle.

    Margins are fixed in inches (room for tick labels, axis labels, panel titles and
    a legend column on the right) instead of a layout engine, which would cost
    more than drawing the figure.
    """
    from matplotlib.figure import Figure

    w, h = PAGE_SIZE
    height = min(height, h - TITLE_HEIGHT - FOOT_HEIGHT)
    fig = Figure(figsize=PAGE_SIZE)
    left, right = MARGIN_X + 0.62, w - MARGIN_X - legend
    top, bottom = h - TITLE_HEIGHT - 0.26, h - TITLE_HEIGHT - height + 0.45
    pw = (right - left - (ncols - 1) * wspace) / ncols
    ph = (top - bottom - (nrows - 1) * hspace) / nrows
    gs = fig.add_gridspec(nrows, ncols, left=left / w, right=right / w, top=top / h, bottom=bottom / h,
                          wspace=wspace / pw, hspace=hspace / ph, height_ratios=height_ratios)
    return fig, gs


def _axes_grid(fig, gs, nrows: int, ncols: int, *, sharex_col: bool = False) -> np.ndarray:
    """``nrows x ncols`` axes on ``gs``; with ``sharex_col`` inner rows hide their x tick labels."""
    axes = np.empty((nrows, ncols), dtype=object)
    for i in range(nrows):
        for j in range(ncols):
            share = axes[0, j] if (sharex_col and i > 0) else None
            axes[i, j] = fig.add_subplot(gs[i, j], sharex=share)
            if sharex_col and i < nrows - 1:
                axes[i, j].tick_params(labelbottom=False)
    return axes


def content_bbox(height: float):
    """The drawing's bounding box on the page [in], for cropping the HTML image."""
    from matplotlib.transforms import Bbox

    w, h = PAGE_SIZE
    height = min(height, h - TITLE_HEIGHT - FOOT_HEIGHT)
    return Bbox([[MARGIN_X - 0.05, h - TITLE_HEIGHT - height - 0.02], [w - MARGIN_X + 0.05, h - TITLE_HEIGHT + 0.04]])


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _log_axis(axis) -> None:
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
            colors[str(members[0]["label"])] = _PALETTE[n_plain % len(_PALETTE)]
            n_plain += 1
    for label in results.controller_labels:
        if label not in colors:
            colors[label] = _PALETTE[n_plain % len(_PALETTE)]
            n_plain += 1
    return colors


# ---- shared pieces ---------------------------------------------------------------------------
class _Context:
    """What every builder needs: the results, colours, the paper's preferred case choices."""

    def __init__(self, results: StudyResults) -> None:
        self.results = results
        self.colors = controller_colors(results)
        self.cases = results.cases()
        self.gr_colors = gust_ratio_colors(sorted({c.gust_ratio for c in self.cases}))
        gusts = [c.gust for c in self.cases]
        self.gust = "sine-squared" if "sine-squared" in gusts else (gusts[0] if gusts else "")
        axes = [c.pitch_axis for c in self.cases if c.gust == self.gust]
        self.axis = _pick(axes, (0.25,)) if axes else 0.25
        #: The grid of the paper's Figs. 2-6: one gust profile, one pitch axis.
        self.grid = [c for c in self.cases if c.gust == self.gust and c.pitch_axis == self.axis]
        self.params = results.run.get("params", {}) or {}
        self.cl_ref = float(self.params.get("cl_ref", math.nan))

    def traj(self, key: str, notes: list[str]):
        tr = self.results.trajectory(key)
        if tr is None:
            msg = f"trajectory {key} could not be read ({self.results.missing.get(key, 'missing')}); not drawn"
            if msg not in notes:
                notes.append(msg)
        return tr


def _pick(values: Iterable[float], preferred: tuple[float, ...]) -> float:
    """The first preferred value present, else the middle one."""
    vals = sorted(set(values))
    for p in preferred:
        for v in vals:
            if math.isclose(v, p):
                return v
    return vals[len(vals) // 2]


def _decorate(ax, width: float, ylabel: str, *, xlabel: bool = True, t_end: float | None = None) -> None:
    mark_gust(ax, width, label=False)
    if xlabel:
        ax.set_xlabel(T_LABEL)
    ax.set_ylabel(ylabel)
    if t_end is not None:
        ax.set_xlim(0.0, t_end)


def _gust_handles():
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [Patch(color="0.88", label="gust region (LE in gust)"),
            Line2D([], [], color="0.3", ls="--", lw=1.0, label="trailing-edge exit")]


def _ref_line(ax, cl_ref: float, label: bool = False) -> None:
    if math.isfinite(cl_ref):
        ax.axhline(cl_ref, color="0.35", lw=0.9, ls=":", label=r"$C_{L,\mathrm{ref}}$" if label else None)


def _legend_right(ax, handles=None, title: str | None = None, ncol: int = 1) -> None:
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
              title=title, title_fontsize=8, ncol=ncol)


def _t_end(trajs) -> float | None:
    ends = [float(tr.t_star[-1]) for tr in trajs if tr is not None]
    return max(ends) if ends else None


def _label(s: str, n: int = 30) -> str:
    s = str(s)
    return mpl_text(s if len(s) <= n else s[: n - 1] + "…")


def _gr_handles(ctx: _Context, grs: Iterable[float]):
    from matplotlib.lines import Line2D

    return [Line2D([], [], color=ctx.gr_colors[gr], label=f"GR = {gr:g}") for gr in grs]


def _empty(key: str, title: str, why: str) -> FigureBlock:
    return FigureBlock(key=key, title=title, caption="", figure=None, notes=[f"Nothing to draw: {why}."])


def _by_width(cases: list[CaseInfo]) -> dict[float, list[CaseInfo]]:
    out: dict[float, list[CaseInfo]] = {}
    for c in sorted(cases, key=lambda c: (c.gust_width, c.gust_ratio)):
        out.setdefault(c.gust_width, []).append(c)
    return out


def _grid_shape(n: int, max_cols: int = 4) -> tuple[int, int]:
    cols = min(n, max_cols)
    return -(-n // cols), cols


# ---- builders -----------------------------------------------------------------------------------
def _open_loop(ctx: _Context) -> list[FigureBlock]:
    title = "Uncontrolled encounters (cf. paper Fig. 2)"
    if not ctx.grid:
        return [_empty("open_loop", title, "the study has no cases")]
    width = _pick([c.gust_width for c in ctx.grid], (3.0,))
    sel = sorted((c for c in ctx.grid if c.gust_width == width), key=lambda c: c.gust_ratio)
    notes: list[str] = []
    fig, gs = _new_figure(3.3, 1, 3)
    axes = _axes_grid(fig, gs, 1, 3).ravel()
    trajs = []
    for c in sel:
        tr = ctx.traj(c.baseline, notes)
        trajs.append(tr)
        if tr is None:
            continue
        kw = dict(color=ctx.gr_colors[c.gust_ratio])
        axes[0].plot(tr.t_star, tr.cl, **kw)
        axes[1].plot(tr.t_star, tr.q, **kw)
        axes[2].plot(tr.t_star, np.degrees(tr.alpha_eff), **kw)
    end = _t_end(trajs)
    for ax, ylab, sub in zip(axes, [r"$C_L$ [-]", r"$q$ [-]", r"$\alpha_\mathrm{eff}$ [deg]"],
                             ["(a) lift coefficient", "(b) GK separation state $q$",
                              "(c) effective angle of attack"]):
        _decorate(ax, width, ylab, t_end=end)
        ax.set_title(sub)
    _ref_line(axes[0], ctx.cl_ref)
    from matplotlib.lines import Line2D

    _legend_right(axes[2], _gr_handles(ctx, [c.gust_ratio for c in sel]) + _gust_handles()
                  + [Line2D([], [], color="0.35", ls=":", lw=0.9, label=r"$C_{L,\mathrm{ref}}$")])
    grs = ", ".join(f"{c.gust_ratio:g}" for c in sel)
    caption = (f"The non-manoeuvring wing (θ held at θ_ref) in {ctx.gust} gusts of width W = {width:g}c, "
               f"pitch axis x_C = {ctx.axis:g}c, gust ratios GR = {grs}: (a) lift coefficient, (b) GK "
               "separation state q, (c) effective angle of attack. Shaded: the gust region (leading edge "
               "inside the gust, t* = 0 to W/c); dashed: the trailing edge leaves the gust (t* = 1 + W/c); "
               "dotted: C_L,ref.")
    return [FigureBlock("open_loop", title, caption, fig, 3.3, notes)]


def _optimal_cl(ctx: _Context) -> list[FigureBlock]:
    title = "Lift with and without the optimal manoeuvre (cf. paper Fig. 3)"
    if not ctx.grid:
        return [_empty("optimal_cl", title, "the study has no cases")]
    widths = _by_width(ctx.grid)
    sel = [max(cs, key=lambda c: (math.isclose(c.gust_ratio, 1.25), c.gust_ratio)) for cs in widths.values()]
    notes: list[str] = []
    if len(sel) > 4:
        notes.append(f"only the first four of {len(sel)} gust widths are drawn")
        sel = sel[:4]
    height = 5.4
    fig, gs = _new_figure(height, 2, len(sel), hspace=0.38, height_ratios=[1.5, 1.0])
    axes = _axes_grid(fig, gs, 2, len(sel), sharex_col=True)
    for j, c in enumerate(sel):
        tr0, tr1 = ctx.traj(c.baseline, notes), ctx.traj(c.optimum, notes)
        top, zoom = axes[0, j], axes[1, j]
        if tr0 is not None:
            top.plot(tr0.t_star, tr0.cl, color=NONE_COLOR, label="no manoeuvre")
        if tr1 is not None:
            top.plot(tr1.t_star, tr1.cl, color=OPTIMAL_COLOR, label="optimal manoeuvre")
            zoom.plot(tr1.t_star, tr1.cl - ctx.cl_ref, color=OPTIMAL_COLOR)
        _ref_line(top, ctx.cl_ref, label=True)
        zoom.axhline(0.0, color="0.35", lw=0.9, ls=":")
        end = _t_end([tr0, tr1])
        _decorate(top, c.gust_width, r"$C_L$ [-]" if j == 0 else "", xlabel=False, t_end=end)
        _decorate(zoom, c.gust_width, r"$C_L - C_{L,\mathrm{ref}}$ [-]" if j == 0 else "", t_end=end)
        top.set_title(f"({'abcd'[j]}) W = {c.gust_width:g}c, GR = {c.gust_ratio:g}")
        zoom.set_title("optimal manoeuvre, magnified")
    _legend_right(axes[0, -1], axes[0, 0].get_legend_handles_labels()[0] + _gust_handles())
    caption = (f"Top: lift coefficient of the non-manoeuvring wing (blue) and of the optimally pitching wing "
               f"(black) for each gust width at its strongest gust ratio, x_C = {ctx.axis:g}c. Bottom: the optimal "
               "manoeuvre's lift error C_L - C_L,ref on a magnified scale. The optimum holds C_L near C_L,ref "
               "(dotted) through the gust and after the trailing edge exits (dashed).")
    return [FigureBlock("optimal_cl", title, caption, fig, height, notes)]


def _clip_spikes(ax, series: list[tuple[str, np.ndarray, np.ndarray]], what: str, unit: str) -> str | None:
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
    for label, t, y in series:
        out = np.flatnonzero((y > hi + pad) | (y < lo - pad))
        if not out.size:
            continue
        k = out[np.argmax(np.abs(y[out]))]
        steps = np.diff(t)[np.minimum(out, t.size - 2)]
        clipped.append(f"{label}: {out.size} sample{'s' if out.size > 1 else ''} off the axis, up to "
                       f"{what} = {y[k]:.4g} {unit} at t* = {t[k]:.3g}, on grid steps as short as "
                       f"Δt* = {steps.min():.1g}")
    return ("the axis is zoomed past isolated spikes (" + "; ".join(clipped) + ")") if clipped else None


def _per_width_panels(ctx: _Context, quantity: Callable, ylabel: str, key: str, title: str, caption: str,
                      height: float = 3.3, clip: tuple[str, str] | None = None) -> list[FigureBlock]:
    if not ctx.grid:
        return [_empty(key, title, "the study has no cases")]
    widths = _by_width(ctx.grid)
    notes: list[str] = []
    rows, cols = _grid_shape(len(widths))
    height = min(height * rows, 6.4)
    fig, gs = _new_figure(height, rows, cols)
    axes = _axes_grid(fig, gs, rows, cols).ravel()
    letters = "abcdefghijklmnop"
    for i, (ax, (w, cs)) in enumerate(zip(axes, widths.items())):
        trajs, series = [], []
        for c in cs:
            tr = ctx.traj(c.optimum, notes)
            trajs.append(tr)
            if tr is not None:
                y = quantity(tr)
                ax.plot(tr.t_star, y, color=ctx.gr_colors[c.gust_ratio])
                series.append((f"GR {c.gust_ratio:g}", tr.t_star, y))
        _decorate(ax, w, ylabel, t_end=_t_end(trajs))
        note = _clip_spikes(ax, series, *clip) if clip else None
        if note:
            notes.append(f"W = {w:g}c: {note}")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_title(f"({letters[i % 16]}) W = {w:g}c")
    for ax in axes[len(widths):]:
        ax.set_visible(False)
    grs = sorted({c.gust_ratio for c in ctx.grid})
    _legend_right(axes[len(widths) - 1], _gr_handles(ctx, grs) + _gust_handles())
    return [FigureBlock(key, title, caption, fig, height, notes)]


def _optimal_u(ctx: _Context) -> list[FigureBlock]:
    caption = (f"Optimal pitch acceleration u = θ̈ for every gust ratio (colour) and gust width (panel), "
               f"x_C = {ctx.axis:g}c. Read for: pitch down, then up (u negative, positive, negative), scaling "
               "with GR, a cusp when the trailing edge exits (dashed), largest for the narrowest gust.")
    return _per_width_panels(ctx, lambda tr: tr.u, r"$u = \ddot\theta$ [rad/s$^2$]", "optimal_u",
                             "Optimal pitch acceleration (cf. paper Fig. 4)", caption, clip=("u", "rad/s²"))


def _states(ctx: _Context) -> list[FigureBlock]:
    title = "States of the optimal manoeuvres (cf. paper Figs. 5 and 6)"
    if not ctx.grid:
        return [_empty("states", title, "the study has no cases")]
    widths = _by_width(ctx.grid)
    if len(widths) > 4:
        widths = dict(list(widths.items())[:4])
    notes = [] if len(_by_width(ctx.grid)) <= 4 else ["only the first four gust widths are drawn"]
    quantities = [(lambda tr: np.degrees(tr.theta), r"$\theta$ [deg]"),
                  (lambda tr: np.degrees(tr.theta_dot), r"$\dot\theta$ [deg/s]"),
                  (lambda tr: tr.q, r"$q$ [-]"),
                  (lambda tr: np.degrees(tr.alpha_eff), r"$\alpha_\mathrm{eff}$ [deg]")]
    height = 6.4
    fig, gs = _new_figure(height, 4, len(widths), hspace=0.3)
    axes = _axes_grid(fig, gs, 4, len(widths), sharex_col=True)
    for j, (w, cs) in enumerate(widths.items()):
        trajs = [ctx.traj(c.optimum, notes) for c in cs]
        for i, (fn, ylabel) in enumerate(quantities):
            ax = axes[i, j]
            for c, tr in zip(cs, trajs):
                if tr is not None:
                    ax.plot(tr.t_star, fn(tr), color=ctx.gr_colors[c.gust_ratio], lw=1.2)
            _decorate(ax, w, ylabel if j == 0 else "", xlabel=i == 3, t_end=_t_end(trajs))
            if i == 0:
                ax.set_title(f"W = {w:g}c")
    grs = sorted({c.gust_ratio for c in ctx.grid})
    _legend_right(axes[0, -1], _gr_handles(ctx, grs) + _gust_handles())
    caption = (f"Optimal manoeuvres for every gust ratio (colour) and gust width (column), x_C = {ctx.axis:g}c: "
               "pitch angle θ, pitch rate θ̇ and GK state q (paper Fig. 5), and the effective angle of attack "
               "α_eff (paper Fig. 6). The pitch rate mirrors α_eff; q barely moves until the leading edge "
               "leaves a narrow gust.")
    return [FigureBlock("states", title, caption, fig, height, notes)]


def _pitch_axis_colors(axes: list[float]) -> dict[float, Any]:
    """Pitch axes are ordered (leading edge to mid-chord): a sequential map, dark to light."""
    import matplotlib

    cmap = matplotlib.colormaps["plasma"]
    n = max(len(axes) - 1, 1)
    return {xc: cmap(0.78 * i / n) for i, xc in enumerate(axes)}


def _pitch_axis(ctx: _Context) -> list[FigureBlock]:
    title = "Optimal manoeuvres about different pitch axes (cf. paper Fig. 7)"
    combos: dict[tuple, list[CaseInfo]] = {}
    for c in ctx.cases:
        combos.setdefault((c.gust_ratio, c.gust_width, c.gust), []).append(c)
    combos = {k: sorted(v, key=lambda c: c.pitch_axis) for k, v in combos.items() if len(v) > 1}
    if not combos:
        return [_empty("pitch_axis", title, "no case is run about more than one pitch axis")]
    keys = sorted(combos, key=lambda k: (not math.isclose(k[0], 0.5), not math.isclose(k[1], 3.0), k))
    notes: list[str] = []
    if len(keys) > 4:
        notes.append(f"{len(keys) - 4} further gust cases with several pitch axes are not drawn")
        keys = keys[:4]
    all_axes = sorted({c.pitch_axis for k in keys for c in combos[k]})
    colors = _pitch_axis_colors(all_axes)
    if len(keys) == 1:                         # one gust case: u and theta side by side
        height = 3.4
        fig, gs = _new_figure(height, 1, 2)
        pairs = [(fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1]))]
    else:
        height = 5.6
        fig, gs = _new_figure(height, 2, len(keys), hspace=0.4)
        grid = _axes_grid(fig, gs, 2, len(keys), sharex_col=True)
        pairs = [(grid[0, j], grid[1, j]) for j in range(len(keys))]
    for j, (k, (ax_u, ax_th)) in enumerate(zip(keys, pairs)):
        cs = combos[k]
        trajs = [ctx.traj(c.optimum, notes) for c in cs]
        series = []
        for c, tr in zip(cs, trajs):
            if tr is None:
                continue
            ax_u.plot(tr.t_star, tr.u, color=colors[c.pitch_axis])
            ax_th.plot(tr.t_star, np.degrees(tr.theta), color=colors[c.pitch_axis])
            series.append((f"x_C = {c.pitch_axis:g}c", tr.t_star, tr.u))
        side = len(keys) == 1
        _decorate(ax_u, k[1], r"$u = \ddot\theta$ [rad/s$^2$]" if j == 0 else "", xlabel=side,
                  t_end=_t_end(trajs))
        _decorate(ax_th, k[1], r"$\theta$ [deg]" if (j == 0 or side) else "", t_end=_t_end(trajs))
        ax_u.axhline(0.0, color="0.5", lw=0.6)
        case = f"GR = {k[0]:g}, W = {k[1]:g}c" + ("" if k[2] == ctx.gust else f", {k[2]}")
        ax_u.set_title(f"(a) pitch acceleration, {case}" if side else case)
        if side:
            ax_th.set_title("(b) pitch angle")
        note = _clip_spikes(ax_u, series, "u", "rad/s²")
        if note:
            notes.append(f"{case}: {note}")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colors[xc], label=f"$x_C$ = {xc:g}c") for xc in all_axes]
    _legend_right(pairs[-1][1] if len(keys) == 1 else pairs[-1][0], handles + _gust_handles(), title="pitch axis")
    caption = ("Optimal pitch acceleration and pitch angle for each pitch axis x_C (chords from the leading edge). "
               "Read for: mid-chord pitching (no added-mass feed-through) needs the largest u, leading-edge "
               "pitching the smallest, with a phase lag.")
    return [FigureBlock("pitch_axis", title, caption, fig, height, notes)]


def _sweeps(ctx: _Context) -> list[tuple[str, str, list[dict]]]:
    """Swept controller groups: (group label, swept setting, members sorted by value)."""
    groups: dict[str, list[dict]] = {}
    for c in ctx.results.study.get("controllers", []):
        if c.get("sweep"):
            groups.setdefault(str(c.get("group") or c["label"]), []).append(c)
    out = []
    for g, members in groups.items():
        key = next((k for k, v in members[0]["sweep"].items()
                    if isinstance(v, (int, float)) and not isinstance(v, bool)), None)
        if key is None:
            continue
        members = [m for m in members if key in m["sweep"]]
        out.append((g, key, sorted(members, key=lambda m: m["sweep"][key])))
    return out


def _gain_sweep(ctx: _Context) -> list[FigureBlock]:
    title = "Proportional feedback converging to the optimum (cf. paper Fig. 8)"
    sweeps = _sweeps(ctx)
    if not sweeps:
        return [_empty("gain_sweep", title, "the study sweeps no controller setting")]
    blocks = []
    for n, (group, key, members) in enumerate(sweeps):
        labels = [str(m["label"]) for m in members]
        value = {str(m["label"]): float(m["sweep"][key]) for m in members}
        setups: dict[tuple, list[dict]] = {}
        refs: dict[str, dict[str, dict]] = {}
        for row in ctx.results.rows:
            if row["controller"] in labels:
                setups.setdefault((row["case"], row.get("noise") or 0.0, row.get("sample_rate")), []).append(row)
            elif row["controller"] in REFERENCES:
                refs.setdefault(row["case"], {})[row["controller"]] = row
        if not setups:
            blocks.append(_empty(f"gain_sweep-{n}", title, f"no scored runs of {group!r}"))
            continue
        case_of = {c.case: c for c in ctx.cases}
        order = sorted(setups, key=lambda s: (not math.isclose(case_of[s[0]].gust_ratio, 0.5),
                                              not math.isclose(case_of[s[0]].gust_width, 3.0), s[1]))
        traced = sorted(order[:3], key=lambda s: (case_of[s[0]].gust_ratio, case_of[s[0]].gust_width, s[1]))
        order = traced + order[3:]
        notes: list[str] = []
        if len(order) > 3:
            more = len(order) - 3
            notes.append(f"time histories of {more} further case{'s' if more > 1 else ''} "
                         f"{'are' if more > 1 else 'is'} not drawn (the scores are)")
        nt = len(traced)
        if nt == 1:                            # (a) lift and (b) u side by side, scores below
            height = 5.4
            fig, gs = _new_figure(height, 2, 6, wspace=0.62, hspace=0.75)
        else:                                  # lift above u for each case, scores below
            height = 6.4
            fig, gs = _new_figure(height, 3, 6, height_ratios=[1.0, 1.0, 1.1], wspace=0.62, hspace=0.72)
        span = 6 // nt
        last_ax = None
        for j, s in enumerate(traced):
            c = case_of[s[0]]
            if nt == 1:
                ax_cl, ax_u = fig.add_subplot(gs[0, 0:3]), fig.add_subplot(gs[0, 3:6])
            else:
                ax_cl = fig.add_subplot(gs[0, j * span:(j + 1) * span])
                ax_u = fig.add_subplot(gs[1, j * span:(j + 1) * span], sharex=ax_cl)
                ax_cl.tick_params(labelbottom=False)
            rows = {r["controller"]: r for r in setups[s]}
            trajs, series = [], []
            for lab in labels:
                if lab in rows:
                    tr = ctx.traj(rows[lab]["trajectories"][0], notes)
                    trajs.append(tr)
                    if tr is not None:
                        ax_cl.plot(tr.t_star, tr.cl, color=ctx.colors[lab], lw=1.1)
                        ax_u.plot(tr.t_star, tr.u, color=ctx.colors[lab], lw=1.1)
                        series.append((lab, tr.t_star, tr.u))
            opt = ctx.traj(c.optimum, notes)
            if opt is not None:
                ax_cl.plot(opt.t_star, opt.cl, color=OPTIMAL_COLOR, ls="--", lw=1.6)
                ax_u.plot(opt.t_star, opt.u, color=OPTIMAL_COLOR, ls="--", lw=1.6)
            _ref_line(ax_cl, ctx.cl_ref)
            end = _t_end(trajs + [opt])
            _decorate(ax_cl, c.gust_width, r"$C_L$ [-]" if j == 0 else "", xlabel=nt == 1, t_end=end)
            _decorate(ax_u, c.gust_width, r"$u = \ddot\theta$ [rad/s$^2$]" if (j == 0 or nt == 1) else "",
                      t_end=end)
            if opt is not None:
                series.append(("optimal", opt.t_star, opt.u))
            note = _clip_spikes(ax_u, series, "u", "rad/s²")
            if note:
                notes.append(f"{c.title}: {note}")
            sens = "" if not s[1] else f", noise σ = {s[1]:g}"
            ax_cl.set_title(f"(a) lift, {c.title.split(', x_C')[0]}{sens}")
            ax_u.set_title("(b) pitch acceleration")
            last_ax = ax_u if nt == 1 else ax_cl
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color=ctx.colors[lab], label=f"{key} = {value[lab]:g}") for lab in labels]
        handles += [Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=1.6, label="optimal")] + _gust_handles()
        _legend_right(last_ax, handles, title=_label(group), ncol=1 if len(handles) <= 12 else 2)

        # Summary panels: one line per case; open markers where J < J* only by missing the constraints.
        xs = [value[lab] for lab in labels]
        logx = min(xs) > 0 and max(xs) / min(xs) >= 10
        metrics = [("efficiency", "(c) efficiency $(J_0-J)/(J_0-J^*)$ [-]", False),
                   ("cost_ratio", "(d) cost ratio $J/J^*$ [-]", True),
                   ("u_distance", r"(e) $\|u-u^*\|/\|u^*\|$ [-]", True)]
        sum_row = 1 if nt == 1 else 2
        sum_axes = [fig.add_subplot(gs[sum_row, 2 * i:2 * i + 2]) for i in range(3)]
        by_gr = len({case_of[o[0]].gust_ratio for o in order}) == len(order) > 1
        flagged_any = False
        for ci, s in enumerate(order):
            rows = {r["controller"]: r for r in setups[s]}
            c = case_of[s[0]]
            color = "0.25" if len(order) == 1 else ctx.gr_colors[c.gust_ratio] if by_gr \
                else _PALETTE[ci % len(_PALETTE)]
            lab_case = c.title.split(", x_C")[0] + ("" if not s[1] else f", σ = {s[1]:g}")
            for ax, (m, ylabel, logy) in zip(sum_axes, metrics):
                pts = [(value[lab], rows[lab][m], rows[lab].get(m + "_std", 0.0),
                        bool(rows[lab].get("below_optimum_by_constraint_violation")))
                       for lab in labels if lab in rows and math.isfinite(rows[lab][m])]
                if not pts:
                    continue
                x, y, e, flag = (np.array(v) for v in zip(*pts))
                if logy:
                    keep = y > 0
                    x, y, e, flag = x[keep], y[keep], e[keep], flag[keep]
                ax.plot(x, y, color=color, lw=1.2, label=lab_case)
                if np.any(e > 0):
                    ax.errorbar(x, y, yerr=e, fmt="none", ecolor=color, capsize=2, lw=0.8)
                hollow = flag if m in J_COLUMNS else np.zeros_like(flag)
                ax.plot(x[~hollow], y[~hollow], "o", color=color, ms=4)
                if np.any(hollow):
                    flagged_any = True
                    ax.plot(x[hollow], y[hollow], "o", mfc="white", mec=color, ms=5)
        for ax, (m, ylabel, logy) in zip(sum_axes, metrics):
            if logx:
                ax.set_xscale("log")
                _log_axis(ax.xaxis)
            if logy:
                ax.set_yscale("log")
                _log_axis(ax.yaxis)
            if m != "u_distance":                  # the optimum scores 1 on both (u* is 0 away from itself)
                ax.axhline(1.0, color=OPTIMAL_COLOR, lw=0.8, ls="--")
            ax.set_xlabel(_sweep_label(members[0].get("name", ""), key))
            ax.set_title(ylabel)
        legend_handles = sum_axes[0].get_legend_handles_labels()[0]
        legend_handles.append(Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=0.8, label="optimum"))
        if flagged_any:
            legend_handles.append(Line2D([], [], ls="none", marker="o", mfc="white", mec="0.2",
                                         label="J < J* only by missing\nthe terminal constraints"))
        _legend_right(sum_axes[2], legend_handles)
        caption = (f"{group}: {key} swept over {', '.join(f'{v:g}' for v in xs)}. (a) lift and (b) pitch "
                   "acceleration of each setting (light to dark as the setting grows) with the optimum dashed; "
                   "(c)-(e) scores against the optimum: efficiency (1 = optimal, 0 = no better than no control), "
                   "J/J* and the distance of u from the optimal u*. Open markers: J below J* only because the "
                   "run misses the terminal constraints θ(tf) = θ_ref, θ̇(tf) = 0 - not an improvement on the "
                   "optimum." + _within_caption(setups, labels, value, case_of, key))
        suffix = "" if len(sweeps) == 1 else f"-{n}"
        t = title if len(sweeps) == 1 else f"{title}: {group}"
        blocks.append(FigureBlock(f"gain_sweep{suffix}", t, caption, fig, height, notes))
    return blocks


#: The distance ||u - u*|| / ||u*|| below which a swept controller "reaches" the optimum.
WITHIN = 0.05


def _within_caption(setups, labels, value, case_of, key) -> str:
    """Sentence naming, per case, the smallest swept value from which ||u - u*||/||u*|| <= 5 %."""
    parts = []
    for s, rows in setups.items():
        by_label = {str(r["controller"]): r for r in rows}
        pts = sorted((value[lab], by_label[lab]["u_distance"]) for lab in labels if lab in by_label)
        first = None
        for i, (v, _) in enumerate(pts):
            if all(d <= WITHIN for _, d in pts[i:]):
                first = v
                break
        name = case_of[s[0]].title.split(", x_C")[0] + ("" if not s[1] else f", σ = {s[1]:g}")
        parts.append(f"{name}: from {key} = {first:g}" if first is not None else f"{name}: not reached")
    return f" u within {WITHIN:.0%} of u* (and staying there): " + "; ".join(parts) + "."


def _sweep_label(controller: str, key: str) -> str:
    """Axis label of a swept setting, with its unit where the report knows it."""
    units = {("proportional", "gain"): r"gain $K$ [rad/s$^2$ per unit $C_L$]"}
    return units.get((controller, key), _label(key))


def _noise(ctx: _Context) -> list[FigureBlock]:
    title = "Scores versus sensor noise"
    labels = [lab for lab in ctx.results.controller_labels if lab not in REFERENCES]
    setups: dict[tuple, dict[str, list[dict]]] = {}
    refs: dict[str, dict[str, dict]] = {}
    for row in ctx.results.rows:
        if row["controller"] in REFERENCES:
            refs.setdefault(row["case"], {})[row["controller"]] = row
        else:
            setups.setdefault((row["case"], row.get("sample_rate")), {}).setdefault(row["controller"], []).append(row)
    setups = {k: v for k, v in setups.items()
              if any(len({r.get("noise") or 0.0 for r in rs}) > 1 or any((r.get("noise") or 0) > 0 for r in rs)
                     for rs in v.values())}
    if not setups:
        return [_empty("noise", title, "no controller is run with sensor noise")]
    case_of = {c.case: c for c in ctx.cases}
    keys = list(setups)
    notes: list[str] = []
    if len(keys) > 3:
        more = len(keys) - 3
        notes.append(f"{more} further case{'s' if more > 1 else ''} not drawn (the scores are in the tables)")
        keys = keys[:3]
    height = min(2.6 * len(keys) + 0.3, 6.4)
    fig, gs = _new_figure(height, len(keys), 4)
    axes = _axes_grid(fig, gs, len(keys), 4)
    metrics = [("efficiency", "efficiency [-]"), ("peak_lift_error", r"max $|C_L-C_{L,\mathrm{ref}}|$ [-]"),
               ("rms_u", r"RMS $u$ [rad/s$^2$]")]
    from matplotlib.lines import Line2D

    handles: dict[str, Any] = {}
    for i, k in enumerate(keys):
        c = case_of[k[0]]
        per_ctrl = setups[k]
        all_noise = sorted({float(r.get("noise") or 0.0) for rs in per_ctrl.values() for r in rs})
        logx = all_noise[0] > 0 and all_noise[-1] / all_noise[0] >= 5
        opt_row = refs.get(k[0], {}).get("optimal")
        for ax, (m, ylabel) in zip(axes[i, :3], metrics):
            for lab in labels:
                rs = sorted(per_ctrl.get(lab, []), key=lambda r: r.get("noise") or 0.0)
                pts = [(float(r.get("noise") or 0.0), r[m], r.get(m + "_std", 0.0)) for r in rs
                       if math.isfinite(r[m])]
                if not pts:
                    continue
                x, y, e = (np.array(v) for v in zip(*pts))
                ax.errorbar(x, y, yerr=e, color=ctx.colors[lab], marker="o", ms=4, capsize=3, lw=1.3)
                handles.setdefault(lab, Line2D([], [], color=ctx.colors[lab], marker="o", ms=4, label=_label(lab)))
            if opt_row is not None and math.isfinite(opt_row[m]):
                ax.axhline(opt_row[m], color=OPTIMAL_COLOR, ls="--", lw=0.9)
            if logx:
                ax.set_xscale("log")
            _value_ticks(ax.xaxis, all_noise)
            ax.set_xlabel(r"$C_L$ sensor noise $\sigma$ [-]")
            ax.set_ylabel(ylabel)
        rate = f", sampled at {k[1]:g} Hz" if k[1] else ""
        axes[i, 0].set_title(f"{c.title}{rate}")
        # Lift at the highest noise level, first seed.
        ax = axes[i, 3]
        sigma = all_noise[-1]
        trajs = []
        for lab in labels:
            rs = [r for r in per_ctrl.get(lab, []) if float(r.get("noise") or 0.0) == sigma]
            if rs:
                tr = ctx.traj(rs[0]["trajectories"][0], notes)
                trajs.append(tr)
                if tr is not None:
                    ax.plot(tr.t_star, tr.cl, color=ctx.colors[lab], lw=1.0)
        if opt_row is not None:
            tr = ctx.traj(c.optimum, notes)
            trajs.append(tr)
            if tr is not None:
                ax.plot(tr.t_star, tr.cl, color=OPTIMAL_COLOR, lw=1.0, ls="--")
        _ref_line(ax, ctx.cl_ref)
        _decorate(ax, c.gust_width, r"$C_L$ [-]", t_end=_t_end(trajs))
        seed = next((r["seeds"][0] for rs in per_ctrl.values() for r in rs if r.get("seeds")), 0)
        ax.set_title(f"lift at σ = {sigma:g} (seed {seed})")
    hs = list(handles.values()) + [Line2D([], [], color=OPTIMAL_COLOR, ls="--", lw=0.9,
                                          label="optimum (noise-free)")] + _gust_handles()
    _legend_right(axes[0, 3], hs)
    caption = ("Mean over the seeds with error bars of one standard deviation, against the standard deviation of "
               "the C_L sensor noise: efficiency (1 = optimal, 0 = no better than no control), peak lift error, "
               "RMS pitch acceleration; dashed: the noise-free optimum. Right: the lift of each controller at the "
               "highest noise level (true lift, not the measurement).")
    return [FigureBlock("noise", title, caption, fig, height, notes)]


def _panel_title(c: CaseInfo, default_gust: str, t) -> str:
    """``GR 0.5, W = 3c, x_C = 0.25c`` with the profile if unusual and a second line for noisy sensors."""
    title = f"GR {c.gust_ratio:g}, W = {c.gust_width:g}c, x_C = {c.pitch_axis:g}c"
    if c.gust != default_gust:
        title += f", {c.gust}"
    rows = [r for r in t.rows if r["controller"] not in REFERENCES]
    if rows and (rows[0].get("noise") or rows[0].get("sample_rate")):
        noise, rate = rows[0].get("noise") or 0.0, rows[0].get("sample_rate")
        title += "\n" + ", ".join(x for x in (f"noise σ = {noise:g}" if noise else "",
                                              f"{rate:g} Hz" if rate else "") if x)
    return title


def _value_ticks(axis, values: list[float]) -> None:
    """Ticks at exactly the given values, labelled ``%g`` (a few swept levels)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    if len(values) > 8:
        return
    axis.set_major_locator(FixedLocator(values))
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_locator(NullLocator())


def _lift(ctx: _Context) -> list[FigureBlock]:
    title = "Lift of each controller"
    seen, panels = set(), []
    for t in score_tables(ctx.results):
        ident = (t.case, t.sensors, tuple(r["controller"] for r in t.rows))
        if ident not in seen:
            seen.add(ident)
            panels.append(t)
    if not panels:
        return [_empty("lift", title, "the study has no scored rows")]
    from matplotlib.lines import Line2D

    chunks = [panels[i:i + _MAX_PANELS] for i in range(0, len(panels), _MAX_PANELS)]
    blocks = []
    case_of = {c.case: c for c in ctx.cases}
    for n, chunk in enumerate(chunks):
        rows, cols = _grid_shape(len(chunk))
        height = min(2.5 * rows + 0.2, 6.4)
        fig, gs = _new_figure(height, rows, cols, hspace=0.85)
        axes = _axes_grid(fig, gs, rows, cols).ravel()
        notes: list[str] = []
        handles: dict[str, Any] = {}
        clipped = False
        for ax, t in zip(axes, chunk):
            c = case_of[t.case]
            trajs, compared = [], []
            for r in t.rows:
                lab = r["controller"]
                tr = ctx.traj(r["trajectories"][0], notes)
                trajs.append(tr)
                if tr is None:
                    continue
                style = dict(color=ctx.colors[lab], lw=1.1 if lab not in REFERENCES else 1.3)
                if lab == "optimal":
                    style.update(ls="--")
                ax.plot(tr.t_star, tr.cl, **style)
                handles.setdefault(lab, Line2D([], [], label=_label(lab), **style))
                if lab != "none":
                    compared.append(tr.cl)
            _ref_line(ax, ctx.cl_ref)
            if len(compared) > 1:                  # zoom on the controlled runs; the uncontrolled one may clip
                lo = min(float(np.min(v)) for v in compared)
                hi = max(float(np.max(v)) for v in compared)
                pad = 0.12 * max(hi - lo, 0.02)
                full = [tr for tr in trajs if tr is not None]
                if any(np.max(tr.cl) > hi + pad or np.min(tr.cl) < lo - pad for tr in full):
                    clipped = True
                ax.set_ylim(lo - pad, hi + pad)
            r, col = divmod(list(axes).index(ax), cols)
            _decorate(ax, c.gust_width, r"$C_L$ [-]" if col == 0 else "", xlabel=r == rows - 1 or
                      list(axes).index(ax) + cols >= len(chunk), t_end=_t_end(trajs))
            ax.set_title(mpl_text(_panel_title(c, ctx.gust, t)), fontsize=8)
        for ax in axes[len(chunk):]:
            ax.set_visible(False)
        hs = list(handles.values()) + [Line2D([], [], color="0.35", ls=":", lw=0.9,
                                              label=r"$C_{L,\mathrm{ref}}$")] + _gust_handles()
        _legend_right(axes[cols - 1], hs, ncol=1 if len(hs) <= 14 else 2)
        caption = ("Lift coefficient of every controller in every case and sensor set-up (first seed where there "
                   "are several; true lift, not the measurement). Uncontrolled blue, optimal black dashed, "
                   "C_L,ref dotted.")
        if clipped:
            caption += " The vertical axis is zoomed on the controlled runs, so the uncontrolled lift is clipped."
        key = "lift" if len(chunks) == 1 else f"lift-{n + 1}"
        t = title if len(chunks) == 1 else f"{title} ({n + 1} of {len(chunks)})"
        blocks.append(FigureBlock(key, t, caption, fig, height, notes))
    return blocks


def _thin_ticks(fig) -> None:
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


BUILDERS: dict[str, Callable[[_Context], list[FigureBlock]]] = {
    "open_loop": _open_loop, "optimal_cl": _optimal_cl, "optimal_u": _optimal_u, "states": _states,
    "pitch_axis": _pitch_axis, "gain_sweep": _gain_sweep, "noise": _noise, "lift": _lift,
}


def build_figures(results: StudyResults) -> list[FigureBlock]:
    """The figure blocks a study asks for (``study.figures``), in its order.

    A figure that cannot be drawn (an unknown kind, or an error while drawing)
    becomes a block with ``figure=None`` and the reason in ``notes``, so that
    the rest of the report is still written.
    """
    ctx = _Context(results)
    blocks: list[FigureBlock] = []
    for kind in results.figures:
        builder = BUILDERS.get(kind)
        if builder is None:
            blocks.append(_empty(kind, f"Figure {kind!r}", f"unknown figure kind (known: {', '.join(BUILDERS)})"))
            continue
        try:
            new = builder(ctx)
            for blk in new:
                if blk.figure is not None:
                    _thin_ticks(blk.figure)
            blocks.extend(new)
        except Exception as exc:  # noqa: BLE001 - one broken figure must not lose the report
            blocks.append(FigureBlock(kind, f"Figure {kind!r}", "", None,
                                      notes=[f"could not be drawn: {type(exc).__name__}: {exc}"]))
    return blocks
