"""The report's figure kinds margins, timing and spectra on a small turbulent study, in both formats."""

import json
import shutil
import textwrap

import matplotlib
import pytest

from gustctl.report import load_results, write_report
from gustctl.study import load_study, run_study

STUDY = '''
name = "kinds"
steps = 200
sample_rate = 200.0

[[controllers]]
name = "proportional"
label = "P K=500"

[[controllers]]
name = "lqr"
label = "LQR"

[[controllers]]
name = "tvlqr"
label = "TVLQR"

[[cases]]
label = "turbulence"
gust_ratios = [0.5]
gust_widths = [3.0]
gusts = ["von-karman:intensity=0.1,length_scale=4"]
seeds = [0, 1]

[report]
figures = ["margins", "timing", "spectra", "histories"]
'''
KINDS = ("margins", "timing", "spectra", "histories")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("kinds")
    (tmp / "kinds.toml").write_text(textwrap.dedent(STUDY))
    res = run_study(load_study(tmp / "kinds.toml"), tmp / "out", jobs=1)
    assert res.ok
    write_report(tmp / "out", parallel=False)
    return tmp / "out"


def test_new_kinds_are_registered_and_documented():
    from gustctl.report.figures import BUILDERS
    from gustctl.study.spec import FIGURES

    for kind in KINDS:
        assert kind in FIGURES and kind in BUILDERS
        assert BUILDERS[kind].__doc__
    readme = (__import__("pathlib").Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert all(f"`{kind}`" in readme for kind in KINDS)


def test_each_kind_renders_inside_its_box_with_its_table(folder):
    from gustctl.report.figures import STYLE, build_figures, overflow, overlaps

    with matplotlib.rc_context(STYLE):
        blocks = build_figures(load_results(folder))
    assert [b.key for b in blocks] == list(KINDS)
    for b in blocks:
        assert b.figure is not None, (b.key, b.notes)
        assert max(overflow(b).values()) < 0.01 and overlaps(b.figure) == [], b.key
    margins, timing, _, hist = blocks
    axes = [ax for ax in hist.figure.axes if ax.get_visible()]
    assert len(axes) == 4 and [ax.get_ylabel() for ax in axes][0].startswith("$u$")   # u, theta, theta_dot, C_L
    labels = {t.get_text() for t in hist.figure.legends[0].get_texts()} if hist.figure.legends else \
        {t.get_text() for ax in axes for leg in [ax.get_legend()] if leg for t in leg.get_texts()}
    assert {"P K=500", "LQR", "TVLQR", "requirement optimum (yardstick)"} <= labels
    head, rows = margins.table
    labels = [r[1] for r in rows]
    assert labels[:2] == ["P K=500", "LQR"] and sum(lab.startswith("TVLQR at t* = ") for lab in labels) == 3
    assert all(r[-1].startswith("yes") for r in rows), "every loop of the study is stable"
    head, rows = timing.table
    assert [r[0] for r in rows] == ["P K=500", "LQR", "TVLQR"] and all(r[2] == "2" for r in rows)
    assert "Measured on " in timing.caption and "In real time there: " in timing.caption


def test_margins_in_the_report_are_the_api_numbers(folder):
    """The table row of LQR is what gustctl.margins.loop_margins returns for the study's loop."""
    import gustctl as g
    from gustctl.margins import loop_margins
    from gustctl.report.figures import STYLE, FigureContext
    from gustctl.report.figures.margins import margins
    from gustctl.report.tables import format_value

    with matplotlib.rc_context(STYLE):
        (block,) = margins(FigureContext(load_results(folder)))
    row = next(r for r in block.table[1] if r[1] == "LQR")
    plant = g.case_plant(0.5, 3.0, 0.25, "von-karman:intensity=0.1,length_scale=4")
    m = loop_margins(plant, "lqr", grid=g.time_grid(plant, 200), sensors=g.Sensors(sample_rate=200.0))
    assert row[3] == f"{m.phase_margin_deg:.1f} at {format_value(m.gain_crossover_hz)} Hz"
    assert row[5] == format_value(m.peak_sensitivity)


def test_html_and_pdf_show_every_kind(folder):
    import pypdf

    html = (folder / "index.html").read_text(encoding="utf-8")
    for kind in KINDS:
        assert f"data-kind='{kind}'" in html and f"class='figure kind-{kind}'" in html
    assert html.count("<table class='figure-table'>") == 2                 # margins and timing state numbers
    text = " ".join(p.extract_text() or "" for p in pypdf.PdfReader(str(folder / "report.pdf")).pages)
    for needle in ("Loop margins of the linear controllers", "Time per command", "Turbulence: the realised gust",
                   "phase margin [deg]", "real time (typical run 99 % on time)"):
        assert needle in text


def test_timing_reads_runs_recorded_without_the_percentile_and_deadline(folder, tmp_path):
    """Runs whose timing has only command_median_s, command_max_s and samples (results.json's
    run.timing, where the figure reads it; no trajectory is needed): drawn, misses unknown unless
    the longest command was within the period."""
    old = tmp_path / "old"
    shutil.copytree(folder, old)
    data = json.loads((old / "results.json").read_text())
    for t in data["run"]["timing"]["runs"].values():
        for k in ("command_p99_s", "sample_period_s", "deadline_misses"):
            t.pop(k, None)
    (old / "results.json").write_text(json.dumps(data))
    shutil.rmtree(old / "trajectories")
    from gustctl.report.figures import STYLE, FigureContext
    from gustctl.report.figures.timing import controller_timing, timing

    results = load_results(old)
    with matplotlib.rc_context(STYLE):
        ctx = FigureContext(results)
        found = controller_timing(ctx, [])
        (block,) = timing(ctx)
    assert block.figure is not None and set(found) == {"P K=500", "LQR", "TVLQR"}
    for ct in found.values():
        assert ct.runs == 2 and ct.periods == {0.005} and ct.p99 == []
        assert ct.unknown + sum(1 for m in ct.maxima if m <= 0.005) == ct.runs


@pytest.mark.slow
def test_the_report_writer_reports_its_progress(folder, monkeypatch):
    """Two labelled phases (the figures, then the HTML and PDF): bars on a terminal, lines otherwise."""
    import io

    import gustctl.study.progress as progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    write_report(folder, parallel=False, stream=tty)
    text = tty.getvalue()
    assert "report figures" in text and "4/4 done, 0 failed" in text
    assert "report HTML, PDF" in text and "2/2 done, 0 failed" in text and text.endswith("\n")
    monkeypatch.setitem(progress.Progress.__init__.__kwdefaults__, "interval", 0.05)
    monkeypatch.setattr(progress, "_LAST_LINE", [])
    log = io.StringIO()
    write_report(folder, parallel=False, stream=log)
    lines = log.getvalue().splitlines()
    assert lines and all(line.startswith(("gustctl: report figures: ", "gustctl: report HTML, PDF: "))
                         for line in lines)


def test_real_time_is_the_typical_run_and_every_late_command_is_counted():
    from gustctl.report.figures.timing import ControllerTiming

    ct = ControllerTiming("x", periods={0.005}, runs=5, late_runs=1, late_commands=3, tails=[0.1, 0.1, 0.2, 0.1, 3.0])
    assert ct.real_time is True and ct.every_deadline is False          # one bad run is the machine's
    ct.tails = [1.5, 2.0, 0.1, 3.0, 0.2]
    assert ct.real_time is False                                        # the typical run is late
    assert ControllerTiming("y", periods={0.005}, runs=2).every_deadline is True
