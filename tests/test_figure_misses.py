"""Runs that miss their requirement are drawn with one marker, the same in every figure of scores.

A run that misses (``meets_requirement`` False) can score a gap J / J_req below 1: it bought the saving
by missing. Every figure that draws per-row scores draws it with :data:`layout.MISS_MARKER` (its artists
carry ``gid="miss"``), says so in its legend and caption, and uses that marker for nothing else.

The study: one gust (GR 1.25, W = 3c) at 200 Hz, noise-free and with C_L noise, required to end within
1 mrad of theta_ref. P (fixed and swept) and LQR end about 2.4 mrad off and miss; TVLQR meets.
"""

import dataclasses
import textwrap

import numpy as np
import pytest
from matplotlib.lines import Line2D

from gustctl.report import load_results
from gustctl.report.figures import FigureContext, build_figures, builder
from gustctl.report.figures.context import controller_styles, group_styles
from gustctl.report.figures.layout import MARKERS, MISS_CAPTION, MISS_GID, MISS_MARKER
from gustctl.study import load_study, run_study

STUDY = '''
name = "misses"
steps = 200
sample_rate = 200.0

[requirement]
terminal_tol = [1e-3, 1e-2]

[[controllers]]
name = "proportional"
label = "P K=500"
gain = 500.0

[[controllers]]
name = "proportional"
label = "P"
gain = [100.0, 2000.0]

[[controllers]]
name = "lqr"
label = "LQR"

[[controllers]]
name = "tvlqr"
label = "TVLQR"

[[cases]]
gust_ratios = [1.25]
gust_widths = [3.0]
noise_cl = [0.0, 0.01]

[report]
figures = ["frontier", "versus:noise_cl", "versus:gain", "gain_sweep", "noise", "timing"]
'''
#: The figure blocks that draw per-row scores (and so the misses among them).
SCORED = ("frontier", "versus-noise_cl", "versus-gain", "gain_sweep", "noise")


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("misses")
    (tmp / "misses.toml").write_text(textwrap.dedent(STUDY))
    res = run_study(load_study(tmp / "misses.toml"), tmp / "out", jobs=1, progress=False)
    assert res.ok
    return load_results(tmp / "out")


@pytest.fixture(scope="module")
def blocks(results):
    return {b.key: b for b in build_figures(results)}


def _legend_artists(fig) -> set[int]:
    """Ids of every artist inside a legend of the figure (its handles copy the styles they stand for)."""
    out: set[int] = set()
    for leg in [ax.get_legend() for ax in fig.axes] + list(fig.legends):
        if leg is not None:
            out.update(id(a) for a in leg.findobj())
    return out


def _lines(fig) -> list[Line2D]:
    """The figure's Line2D artists outside its legends."""
    inside = _legend_artists(fig)
    return [a for a in fig.findobj(Line2D) if id(a) not in inside]


def _miss_points(ax) -> np.ndarray:
    """``(x, y)`` of every miss point drawn in ``ax``."""
    pts = [np.column_stack([a.get_xdata(), a.get_ydata()]) for a in ax.get_lines() if a.get_gid() == MISS_GID]
    return np.vstack(pts) if pts else np.empty((0, 2))


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() is not None for t in ax.get_legend().get_texts()]


def _feedback(results):
    return [r for r in results.rows if r["controller"] not in ("none", "optimal")]


def test_the_study_has_runs_that_miss_and_runs_that_meet(results):
    met = {r["controller"]: r["meets_requirement"] for r in _feedback(results) if not r["noise_cl"]}
    assert met["TVLQR"] is True and met["LQR"] is False and met["P K=500"] is False
    assert any(r["gap"] < 1 for r in _feedback(results) if r["meets_requirement"] is False), \
        "a miss below the yardstick: the case the marker is for"


def test_no_entry_marker_is_the_miss_marker(results):
    assert MISS_MARKER not in MARKERS and "x" not in MARKERS
    for st in [*controller_styles(results).values(), *group_styles(results).values()]:
        assert st.marker != MISS_MARKER


@pytest.mark.parametrize("key", SCORED)
def test_misses_are_drawn_with_the_miss_marker_named_in_legend_and_caption(blocks, key):
    block = blocks[key]
    assert block.figure is not None, block.notes
    lines = _lines(block.figure)
    misses = [a for a in lines if a.get_gid() == MISS_GID]
    assert misses, f"{key}: no artist draws the rows that miss"
    assert all(a.get_marker() == MISS_MARKER and a.get_linestyle() == "None" for a in misses)
    others = [a for a in lines if a.get_gid() != MISS_GID and a.get_marker() == MISS_MARKER]
    assert not others, f"{key}: {len(others)} artist(s) not of misses use the miss marker"
    legend = [h for ax in block.figure.axes if ax.get_legend() is not None
              for h in ax.get_legend().legend_handles]
    assert any(isinstance(h, Line2D) and h.get_marker() == MISS_MARKER for h in legend), f"{key}: no legend entry"
    assert any("misses" in t for t in _legend_texts(block.figure)), _legend_texts(block.figure)
    assert MISS_CAPTION in block.caption
    assert "open markers: runs that miss" not in block.caption.lower() and "crosses:" not in block.caption


def test_no_other_figure_uses_the_miss_marker(blocks):
    for key, block in blocks.items():
        if block.figure is None:
            continue
        stray = [a for a in _lines(block.figure) if a.get_marker() == MISS_MARKER and a.get_gid() != MISS_GID]
        assert not stray, key
        if key not in SCORED:
            assert not [a for a in _lines(block.figure) if a.get_gid() == MISS_GID], key


def test_every_miss_and_only_a_miss_is_a_cross_on_the_frontier(results, blocks):
    """Each frontier panel (one per hardware): its crosses are the rows that miss, at (|error|, J)."""
    fig = blocks["frontier"].figure
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.get_xscale() == "log"]
    drawn = np.vstack([_miss_points(ax) for ax in panels])
    missed = np.array([(abs(r["terminal_theta_error"]), r["cost"]) for r in _feedback(results)
                       if r["meets_requirement"] is False])
    assert len(drawn) == len(missed)
    assert np.allclose(np.sort(drawn[:, 1]), np.sort(missed[:, 1]), rtol=1e-9)
    for r in _feedback(results):
        if r["meets_requirement"]:
            assert not np.any(np.isclose(drawn[:, 1], r["cost"], rtol=1e-9)), r["controller"]


def test_every_gap_below_the_yardstick_is_a_cross(results, blocks):
    """versus:noise_cl, gap panel: a point below gap 1 is always a cross, and every miss is one."""
    fig = blocks["versus-noise_cl"].figure
    gap_ax = fig.axes[0]
    drawn = _miss_points(gap_ax)
    missed = sorted(r["gap"] for r in _feedback(results) if r["meets_requirement"] is False)
    assert len(drawn) == len(missed)
    assert np.allclose(np.sort(drawn[:, 1]), missed, rtol=1e-9)
    for a in gap_ax.get_lines():
        if a.get_gid() == MISS_GID or a.get_marker() in ("None", "none", "", "_", "|"):
            continue                            # the misses, lines without points, error-bar caps
        every = a.get_markevery()
        y = np.asarray(a.get_ydata(), float)
        shown = y if every is None else y[every]
        assert not np.any(shown < 1.0), "a plain point below the yardstick"


def test_a_study_whose_runs_all_meet_draws_no_miss_and_says_none(results):
    rows = [{**r, "meets_requirement": True} if r["meets_requirement"] is False else r for r in results.rows]
    ctx = FigureContext(dataclasses.replace(results, rows=rows))
    for kind in ("frontier", "versus:noise_cl", "versus:gain", "gain_sweep", "noise"):
        for block in builder(kind)(ctx):
            assert not [a for a in _lines(block.figure) if a.get_gid() == MISS_GID], kind
            assert not [a for a in _lines(block.figure) if a.get_marker() == MISS_MARKER], kind
            assert not any("misses" in t for t in _legend_texts(block.figure)), kind
            assert MISS_CAPTION not in block.caption, kind
