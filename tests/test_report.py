"""Reports: HTML in headless Chromium, PDF read back with pypdf, regeneration without recomputing."""

import hashlib
import json
import math
import multiprocessing
import os
import re
import shutil
import sys
import textwrap
from pathlib import Path

import pytest

from gustctl.cli import main
from gustctl.report import ReportError, load_results, write_report
from gustctl.report.results import StudyResults
from gustctl.report.tables import requirement_cell, format_value, score_tables
from gustctl.study import load_study, run_study
from gustctl.study import runner as runner_mod

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]

NAME = "<script>alert(1)</script> study"
LABEL = "P &<>"
ERROR = "RuntimeError: plugin <b>exploded</b> & died"
STUDY = f'''
name = "{NAME}"
description = "Report test: <i>not italic</i> & friends"
steps = 200

[[controllers]]
name = "proportional"
label = "{LABEL}"
gain = [10.0, 500.0]

[[cases]]
label = "grid"
gust_ratios = [0.5, 1.0]
gust_widths = [3.0]

[[cases]]
label = "axes"
gust_ratios = [0.5]
gust_widths = [3.0]
pitch_axes = [0.0, 0.5]
controllers = []

[[cases]]
label = "noisy"
gust_ratios = [0.5]
gust_widths = [3.0]
noise_cl = [0.01, 0.02]
sample_rate = 200.0
seeds = [0, 1]
controllers = ["{LABEL}"]

[report]
figures = ["open_loop", "optimal_cl", "optimal_u", "states", "pitch_axis", "gain_sweep", "noise", "lift"]
'''
N_FIGURES = 8           # one block per figure kind above (the lift figure has 6 panels, one page)
# (group, case, controllers) of every score table, in order.
TABLES = [
    ("grid", "GR0.5_W3c_xC0.25c_sine-squared", ["none", "optimal", f"{LABEL} gain=10", f"{LABEL} gain=500"]),
    ("grid", "GR1_W3c_xC0.25c_sine-squared", ["none", "optimal", f"{LABEL} gain=500"]),   # gain=10 failed
    ("axes", "GR0.5_W3c_xC0c_sine-squared", ["none", "optimal"]),
    ("axes", "GR0.5_W3c_xC0.5c_sine-squared", ["none", "optimal"]),
    ("noisy", "GR0.5_W3c_xC0.25c_sine-squared", ["none", "optimal", f"{LABEL} gain=10", f"{LABEL} gain=500"]),
    ("noisy", "GR0.5_W3c_xC0.25c_sine-squared", ["none", "optimal", f"{LABEL} gain=10", f"{LABEL} gain=500"]),
]


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """The test study run once (serially, no report), with one task made to fail.

    Returns the results directory with one stored trajectory removed afterwards, so
    that the report must note it instead of failing.
    """
    tmp = tmp_path_factory.mktemp("report")
    path = tmp / "study.toml"
    path.write_text(textwrap.dedent(STUDY))
    real = runner_mod.execute_task

    def execute(kind, payload):
        if kind == "controller" and payload["gust_ratio"] == 1.0 and payload["settings"]["gain"] == 10.0:
            return {"ok": False, "error": ERROR, "traceback": "", "wall_s": 0.0}
        return real(kind, payload)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runner_mod, "execute_task", execute)
        res = run_study(load_study(path), tmp / "out", jobs=1)
    assert len(res.failures) == 1
    shutil.copytree(tmp / "out", tmp / "complete")          # kept whole, for the run-with-report test
    return tmp / "out"


@pytest.fixture(scope="module")
def regenerated(stored):
    """The one rendering of the module: two ``gustctl report`` runs on the stored folder at once."""
    return _Regeneration(stored)


@pytest.fixture(scope="module")
def results_dir(regenerated):
    """The results directory with its report (index.html and report.pdf)."""
    return regenerated.folder


class _Regeneration:
    """Two ``gustctl report FOLDER`` runs at once (one serial, one writing its PDF in parallel).

    Forked from this process (no second import of numpy and matplotlib); computing is
    forbidden in the children, so a report that tried to recompute would fail.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        keys = [row["baseline"] for row in load_results(folder).rows]
        self.missing = next(k for k in keys if (folder / "trajectories" / f"{k}.json").exists())
        (folder / "trajectories" / f"{self.missing}.json").unlink()
        self.trajectories = _digest(folder / "trajectories")
        self.results_json = (folder / "results.json").read_bytes()
        ctx = multiprocessing.get_context("fork")
        self.logs = [folder.parent / f"regen{i}" for i in range(2)]
        # No progress lines: stderr must hold nothing else (a loaded machine makes a report last > 10 s).
        argvs = [["report", str(folder), "--serial", "--no-progress"], ["report", str(folder), "--no-progress"]]
        children = [ctx.Process(target=_report_child, args=(argv, log)) for argv, log in zip(argvs, self.logs)]
        for child in children:
            child.start()
        for child in children:
            child.join(timeout=300)
        self.codes = [child.exitcode for child in children]
        self.outs = [log.with_suffix(".out").read_text() for log in self.logs]
        self.errs = [log.with_suffix(".err").read_text() for log in self.logs]


def _report_child(argv: list[str], log: Path) -> None:
    """``gustctl ARGV`` in a forked child, stdout and stderr to ``LOG.out`` and ``LOG.err``, nothing computed."""
    for fd, name in ((1, ".out"), (2, ".err")):
        os.dup2(os.open(log.with_suffix(name), os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
    sys.stdout, sys.stderr = open(1, "w", closefd=False), open(2, "w", closefd=False)
    with pytest.MonkeyPatch.context() as mp:
        _forbid_computing(mp)
        code = main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    raise SystemExit(code)


def _digest(folder: Path) -> dict[str, tuple[str, int]]:
    return {p.name: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(folder.iterdir())}


# ---- tables: best marks and flags -----------------------------------------------------------
def _row(label, n_seeds=1, rank=None, meets=True, **metrics):
    """A score row as load_results returns it (only the metrics of _results)."""
    row = {"group": "g", "case": "c", "gust_ratio": 0.5, "gust_width": 3.0, "pitch_axis": 0.25,
           "gust": "sine-squared", "noise": 0.0, "sample_rate": None, "controller": label, "trajectories": ["k"],
           "optimum": "o", "baseline": "b", "n_seeds": n_seeds, "rank": rank, "ties_with": [],
           "meets_requirement": meets, "requirement_miss": "" if meets else "|θ(tf) − θref| = 0.002 rad > 0.001",
           "requirement": "|θ(tf) − θref| ≤ 0.001 rad, |θ̇(tf)| ≤ 0.01 rad/s"}
    values = {"cost": 1.0, "gap": 2.0, "cost_ratio_paper": 2.0, "peak_u": 0.1, **metrics}
    for k, v in values.items():
        row[k], row[k + "_std"] = v, 0.0
    return _with_hardware(row)


def _with_hardware(row):
    """The row with every hardware field and the key rows are grouped by (as the study stores them)."""
    from gustctl.hardware import FIELDS, Hardware

    values = {f.name: row.get(f.name, f.default) for f in FIELDS}
    if values["sample_rate"] is None:
        values["sample_rate"] = "continuous"
    hw = Hardware(**values)
    return {**row, **hw.to_dict(), "hardware_key": hw.key, "hardware": row.get("hardware", hw.label())}


def _results(rows):
    metrics = {k: {"description": k, "unit": "-"} for k in ("cost", "gap", "cost_ratio_paper", "peak_u")}
    return StudyResults(path=Path("."), study={"name": "t", "controllers": []}, run={}, metrics=metrics, rows=rows,
                        failures=[])


def test_rank_one_is_marked_and_rows_that_miss_the_requirement_are_flagged():
    rows = [_row("none", cost=10.0, gap=float("nan")),
            _row("optimal", cost=1.0, gap=1.0),
            _row("cheat", cost=0.5, gap=0.5, rank=3, meets=False),        # lowest J, bought by the miss
            _row("honest", cost=2.0, gap=2.0, rank=1),
            _row("poor", cost=5.0, gap=5.0, rank=2)]
    (t,) = score_tables(_results(rows))
    labels = [r["controller"] for r in t.rows]
    best = {k: {labels[i] for i in v} for k, v in t.best.items()}
    assert best == {"gap": {"honest"}, "cost": {"honest"}}
    assert t.flagged == {labels.index("cheat")} and t.ranked
    assert [t.rank_text(i) for i in range(len(rows))] == ["—", "—", "3", "1", "2"]
    assert requirement_cell(t.rows[labels.index("cheat")]) == ("missed", "|θ(tf) − θref| = 0.002 rad > 0.001", False)
    assert requirement_cell(t.rows[labels.index("honest")]) == ("met", "", True)
    tied = [_row("none", cost=10.0), _row("optimal", cost=1.0), _row("A", rank=1), _row("B", rank=1)]
    tied[2]["ties_with"], tied[3]["ties_with"] = ["B"], ["A"]
    (t,) = score_tables(_results(tied))
    assert [t.rank_text(i) for i in (2, 3)] == ["1=", "1="] and t.best == {}     # all tie: nothing marked


def test_reference_only_tables_are_not_marked_and_seeds_show_spread():
    (t,) = score_tables(_results([_row("none", cost=10.0), _row("optimal", cost=1.0)]))
    assert t.best == {}
    row = _row("P", cost=0.25, n_seeds=5)
    row["cost_std"], row["peak_u_std"] = 0.0123, 0.0456
    row["cost_ci_lo"], row["cost_ci_hi"] = 0.2347, 0.2653
    (t,) = score_tables(_results([_row("none"), _row("optimal"), row]))
    # J and the gap show their 95 % confidence interval; another mean its standard deviation
    assert t.seeded and t.cell(2, "cost") == ("0.25", "[0.2347, 0.2653]")
    assert t.cell(2, "peak_u") == ("0.1", "± 0.046") and t.cell(2, "gap") == ("2", None)
    assert format_value(float("nan")) == "—" and format_value(None) == "—" and format_value(3.14159e-7) == "3.142e-07"


# ---- figure registry ----------------------------------------------------------------------------
def test_every_study_figure_kind_has_a_builder_and_no_builder_is_extra():
    from gustctl.report.figures import BUILDERS, VERSUS_AXES, builder
    from gustctl.study.spec import FIGURES

    assert sorted(BUILDERS) == sorted(FIGURES)
    assert all(callable(b) for b in BUILDERS.values())
    assert all(callable(builder(f"versus:{axis}")) for axis in VERSUS_AXES)
    for bad in ("versus:colour", "versus", "nonsense"):
        with pytest.raises(ValueError, match="unknown"):
            builder(bad)


# ---- the HTML file itself ---------------------------------------------------------------------
def test_run_writes_both_formats(results_dir):
    assert (results_dir / "index.html").stat().st_size > 10_000
    assert (results_dir / "report.pdf").read_bytes().startswith(b"%PDF")


def test_a_run_writes_its_report_into_its_folder(stored, monkeypatch, capsys):
    """``gustctl run`` composes the study and the report (the study layer knows nothing of it)."""
    import gustctl.report

    folder = stored.parent / "complete"
    calls = []

    def fake_write_report(out):
        calls.append(Path(out))
        return Path(out) / gustctl.report.HTML_NAME, Path(out) / gustctl.report.PDF_NAME

    monkeypatch.setattr(gustctl.report, "write_report", fake_write_report)
    status = main(["run", str(stored.parent / "study.toml"), "--out", str(folder), "--jobs", "1"])
    assert status == 0
    assert calls == [folder]
    out = capsys.readouterr().out
    computed, cached = (int(n) for n in re.search(r"(\d+) tasks computed, (\d+) from cache", out).groups())
    assert computed <= 2 < cached, "only the failed task (and the bound of its run) is recomputed"


def test_a_report_is_current_until_what_it_shows_changes(results_dir, tmp_path):
    """``gustctl run`` skips drawing a report whose inputs are unchanged (a warm re-run stays fast)."""
    import json
    import os

    from gustctl.report import report_is_current

    folder = tmp_path / "copy"
    shutil.copytree(results_dir, folder, copy_function=shutil.copy2)     # keeps the trajectories' mtimes
    assert report_is_current(folder)
    data = json.loads((folder / "results.json").read_text())
    data["run"]["date"], data["run"]["wall_s"] = "2030-01-01T00:00:00+00:00", 123.0   # a re-run that computed nothing
    (folder / "results.json").write_text(json.dumps(data))
    assert report_is_current(folder)
    data["rows"][0]["cost"] = 1.0                                         # a score changed
    (folder / "results.json").write_text(json.dumps(data))
    assert not report_is_current(folder)
    shutil.copy2(results_dir / "results.json", folder / "results.json")
    assert report_is_current(folder)
    stored = next((folder / "trajectories").glob("*.json"))
    os.utime(stored, ns=(stored.stat().st_atime_ns, stored.stat().st_mtime_ns + 10**9))   # a trajectory rewritten
    assert not report_is_current(folder)
    (folder / "report.pdf").unlink()
    assert not report_is_current(folder)


def test_html_is_self_contained_and_escapes_user_strings(results_dir):
    text = (results_dir / "index.html").read_text(encoding="utf-8")
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)""", text)
    assert refs and all(r.startswith(("data:", "#")) for r in refs), "only inline data and in-page links"
    assert "<script" not in text.lower() and "<link" not in text.lower() and "@import" not in text
    assert "url(" not in text and "http://" not in text and "https://" not in text
    assert "<script>alert(1)</script>" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt; study" in text
    assert "P &amp;&lt;&gt; gain=10" in text and "P &<>" not in text
    assert "<i>not italic</i>" not in text and "<b>exploded</b>" not in text
    assert "plugin &lt;b&gt;exploded&lt;/b&gt; &amp; died" in text


# ---- the HTML in a real browser -----------------------------------------------------------------
def _chromium():
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} not found (Debian package chromium; .ci/run installs it)")
    return sync_api


def test_html_in_headless_chromium(results_dir, tmp_path):
    sync_api = _chromium()
    errors, dialogs, external = [], [], []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1366, "height": 768})      # a laptop screen
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))

            def route(r):
                if r.request.url.startswith(("file:", "data:")):
                    r.continue_()
                else:
                    external.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.goto((results_dir / "index.html").resolve().as_uri())
            page.wait_for_load_state("load")

            images = page.evaluate("Array.from(document.images).map(i => [i.complete, i.naturalWidth, "
                                   "i.naturalHeight, i.getBoundingClientRect().width])")
            tables = page.evaluate("""Array.from(document.querySelectorAll('table.scores')).map(t => ({
                group: t.dataset.group, case: t.dataset.case,
                rows: Array.from(t.querySelectorAll('tbody tr')).map(r => r.querySelector('th').innerText.trim()),
                best: t.querySelectorAll('td.best').length}))""")
            heading = page.inner_text("h1")
            failures = page.inner_text("#failures")
            scripts = page.evaluate("document.scripts.length")
            page_width = page.evaluate("document.documentElement.scrollWidth")
            shot = tmp_path / "report.jpg"
            page.screenshot(path=str(shot), full_page=True, type="jpeg", quality=60)   # JPEG: a third of the time
        finally:
            browser.close()
    assert errors == [] and external == []
    assert dialogs == [] and scripts == 0, "the study name must not run as a script"
    assert heading == NAME, "the injected markup is shown as text"
    assert ERROR.split(": ", 1)[1] in failures and "GR1_W3c" in failures
    assert len(images) == N_FIGURES
    assert all(ok and w > 0 and h > 0 and shown > 0 for ok, w, h, shown in images)
    assert [(t["group"], t["case"], t["rows"]) for t in tables] == TABLES
    assert tables[0]["best"] > 0 and tables[2]["best"] == 0      # reference-only tables carry no marks
    assert page_width <= 1366, "wide tables scroll inside their box, not the page"
    assert shot.stat().st_size > 50_000


# ---- the PDF ---------------------------------------------------------------------------------------
def _pdf_pages(path: Path) -> list[str]:
    """Page texts and the reader of a PDF (read once per file version)."""
    pypdf = pytest.importorskip("pypdf", reason="pypdf is not installed")
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _PDF_CACHE:
        reader = pypdf.PdfReader(str(path))
        _PDF_CACHE[key] = ([p.extract_text() or "" for p in reader.pages], reader)
    return _PDF_CACHE[key]


_PDF_CACHE: dict[tuple, tuple[list[str], object]] = {}


def test_pdf_pages_numbers_scores_and_vector_figures(results_dir):
    texts, reader = _pdf_pages(results_dir / "report.pdf")
    n = len(texts)
    for i, text in enumerate(texts, 1):
        assert f"page {i} of {n}" in text
    # One page per figure group, the last N_FIGURES pages, in the study's order.
    fig_pages = [i for i, text in enumerate(texts) if re.search(r"Figure \d+: ", text)]
    assert fig_pages == list(range(n - N_FIGURES, n))
    for k, i in enumerate(fig_pages, 1):
        assert f"Figure {k}: " in texts[i]
        assert not list(reader.pages[i].images), "figures are vector graphics, not embedded images"
    tables_text = " ".join(texts[: n - N_FIGURES])
    assert NAME in texts[0] and "Summary" in texts[0]                     # study and summary up front
    assert "0.382" in " ".join(texts[:2])                                 # then the parameters
    data = json.loads((results_dir / "results.json").read_text())
    # The 2nd noisy table repeats the uncontrolled row (each hardware has an optimal row of its own).
    assert len(data["rows"]) == sum(len(t[2]) for t in TABLES) - 1
    for row in data["rows"]:
        for key in ("cost", "terminal_theta_error", "peak_u"):          # shown columns (the rest: results.csv)
            assert format_value(row[key]) in tables_text, (row["controller"], key)
        if row["n_seeds"] > 1:         # J over seeds: its 95 % interval; another mean: ± its spread
            assert f"[{format_value(row['cost_ci_lo'])}, {format_value(row['cost_ci_hi'])}]" in tables_text
            assert f"± {row['peak_u_std']:.2g}" in tables_text
    assert "exploded" in tables_text


# ---- regeneration without recomputing ------------------------------------------------------
def _forbid_computing(monkeypatch):
    import gustctl.closedloop
    import gustctl.optimal
    import gustctl.simulation

    def boom(*a, **k):
        raise AssertionError("the report must not compute anything")

    monkeypatch.setattr(runner_mod, "execute_task", boom)
    monkeypatch.setattr(gustctl.simulation, "simulate", boom)
    monkeypatch.setattr(gustctl.optimal, "solve_optimal", boom)
    monkeypatch.setattr(gustctl.closedloop, "simulate_closed_loop", boom)


def test_two_reports_of_one_folder_at_once_both_succeed(regenerated):
    assert regenerated.codes == [0, 0]
    assert regenerated.errs == ["", ""]
    for out in regenerated.outs:
        assert out.count("\n") == 1 and "index.html" in out and "report.pdf" in out
    folder = regenerated.folder
    hidden = sorted(p.name for p in folder.iterdir() if p.name.startswith(".") and p.name not in (".lock", ".report-digest"))
    assert hidden == [], "no temporary file left (.lock is the study's folder lock, .report-digest the report's inputs)"
    assert (folder / "index.html").read_text(encoding="utf-8").rstrip().endswith("</html>")
    texts, _ = _pdf_pages(folder / "report.pdf")
    assert f"page {len(texts)} of {len(texts)}" in texts[-1]


def test_cli_report_regenerates_from_stored_results(regenerated):
    # The children ran with every solver and simulator replaced by one that raises.
    import matplotlib

    from gustctl.report.figures import STYLE, controller_colors
    from gustctl.report.pdf import _text_pages

    folder = regenerated.folder
    assert _digest(folder / "trajectories") == regenerated.trajectories
    assert (folder / "results.json").read_bytes() == regenerated.results_json
    texts, _ = _pdf_pages(folder / "report.pdf")
    results = load_results(folder)
    with matplotlib.rc_context(STYLE):         # the text pages the layout makes, plus one per figure
        n_text = sum(map(len, _text_pages(results, score_tables(results), controller_colors(results))))
    assert len(texts) == n_text + N_FIGURES
    assert "&lt;script&gt;" in (folder / "index.html").read_text(encoding="utf-8")


def test_missing_trajectory_is_noted_not_fatal(regenerated):
    key = regenerated.missing
    assert f"trajectory {key} could not be read" in (regenerated.folder / "index.html").read_text(encoding="utf-8")
    assert (regenerated.folder / "report.pdf").stat().st_size > 0


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    assert captured.err.startswith("gustctl report: error: ") and captured.err.count("\n") == 1, captured.err
    assert captured.out == ""
    return captured.err


def test_cli_report_errors_name_the_directory(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    assert main(["report", str(missing)]) == 2
    assert str(missing) in _one_error_line(capsys)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", str(empty)]) == 2
    assert "no results.json" in _one_error_line(capsys)
    (empty / "results.json").write_text("{not json")
    assert main(["report", str(empty)]) == 2
    assert "not valid JSON" in _one_error_line(capsys)
    (empty / "results.json").write_bytes(b'{"study": "\xff\xfe"}')           # not UTF-8
    assert main(["report", str(empty)]) == 2
    assert "results.json" in _one_error_line(capsys)
    (empty / "results.json").unlink()
    (empty / "results.json").mkdir()                                          # unreadable
    assert main(["report", str(empty)]) == 2
    assert "cannot read" in _one_error_line(capsys)
    (empty / "results.json").rmdir()
    (empty / "results.json").write_text(json.dumps({"study": {}, "run": {}, "metrics": {}, "rows": [{}],
                                                    "failures": []}))
    with pytest.raises(ReportError, match=r"rows\[0\]: missing"):
        write_report(empty)
    assert main(["report", str(empty)]) == 2
    assert "rows[0]: missing" in _one_error_line(capsys)


def test_cli_report_malformed_results_content_is_one_line(results_dir, tmp_path, capsys):
    data = json.loads((results_dir / "results.json").read_text())
    for damage, expected in ((lambda d: d["rows"][0].update(gust_ratio="strong"), "could not convert"),
                             (lambda d: d["study"]["controllers"][0].pop("label"), "KeyError")):
        folder = tmp_path / expected.replace(" ", "_")
        folder.mkdir()
        bad = json.loads(json.dumps(data))
        damage(bad)
        (folder / "results.json").write_text(json.dumps(bad))
        assert main(["report", str(folder)]) == 2
        err = _one_error_line(capsys)
        assert "results.json: malformed content" in err and expected in err


def test_cli_report_unwritable_output_is_one_line_and_writes_nothing(results_dir, tmp_path, capsys, monkeypatch):
    import gustctl.report.figures as figures_mod

    copy = tmp_path / "copy"
    shutil.copytree(results_dir, copy)
    (copy / "report.pdf").unlink()
    (copy / "report.pdf").mkdir()                      # the PDF cannot be written there
    html_before = (copy / "index.html").stat().st_mtime_ns

    def no_drawing(results):
        raise AssertionError("an unwritable output must fail before drawing")

    monkeypatch.setattr(figures_mod, "build_figures", no_drawing)
    assert main(["report", str(copy)]) == 2
    err = _one_error_line(capsys)
    assert "report.pdf" in err and "folder" in err
    assert (copy / "index.html").stat().st_mtime_ns == html_before


def test_parallel_pdf_failure_surfaces_in_the_caller(results_dir, tmp_path, monkeypatch, capfd):
    import gustctl.report.figures as figures_mod
    import gustctl.report.pdf as pdf_mod

    copy = tmp_path / "copy"
    shutil.copytree(results_dir, copy)
    (copy / "index.html").unlink()

    def broken(*a, **k):
        raise RuntimeError("pdf writer broke")

    monkeypatch.setattr(figures_mod, "build_figures", lambda results: [])   # the path under test needs no figures
    monkeypatch.setattr(pdf_mod, "write_pdf", broken)       # inherited by the forked child, which fails
    with pytest.raises(RuntimeError, match="pdf writer broke"):
        write_report(copy, parallel=True)
    assert (copy / "index.html").exists()
    assert "Traceback" not in capfd.readouterr().err, "the failed child is silent; the caller reports it once"


def test_saved_figures_are_written_atomically_in_their_format(tmp_path):
    import matplotlib
    from matplotlib.figure import Figure

    from gustctl.plotting import save

    matplotlib.use("Agg")
    fig = Figure(figsize=(2, 1))
    fig.add_subplot().plot([0, 1], [1, 0])
    save(fig, tmp_path / "a" / "fig.png")
    save(fig, tmp_path / "a" / "fig.pdf")
    assert (tmp_path / "a" / "fig.png").read_bytes().startswith(b"\x89PNG")
    assert (tmp_path / "a" / "fig.pdf").read_bytes().startswith(b"%PDF")
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["fig.pdf", "fig.png"], "no temporary left"


# ---- ranked results (issue #15): one yardstick per case and hardware, ranking, summary, frontier ----------
# Written by hand in the format gustctl/study/store.py documents: the requirement, requirement_bound and gap,
# end_state_bound and end_state_gap, rank, meets_requirement and requirement_miss; top-level frontiers.
_RANKED_METRICS = ("gap", "suppression_db", "cost", "requirement_bound", "terminal_theta_error",
                   "terminal_theta_dot_error", "peak_u", "peak_theta_dot", "peak_pitch", "end_state_gap",
                   "cost_ratio_paper", "peak_lift_error")
_FREE_ERROR = 3e-3                                   # |theta(tf) - theta_ref| of the free end [rad]
_REQUIREMENT = "|θ(tf) − θref| ≤ 0.001 rad, |θ̇(tf)| ≤ 0.01 rad/s"
#: (label, hardware) variants of the GR 0.5, W = 3c, x_C = 0.25c case; the other cases run the first only.
_HARDWARE = [
    ("1000 Hz", dict(sample_rate=1000.0)),
    ("1000 Hz, noisy C_L", dict(sample_rate=1000.0, noise_cl=0.01)),
    ("200 Hz", dict(sample_rate=200.0)),
    ("continuous", dict(sample_rate="continuous")),
    ("1000 Hz, |u| <= 50", dict(sample_rate=1000.0, u_max=50.0)),
    ("1000 Hz, delay 2", dict(sample_rate=1000.0, delay_samples=2)),
    ("1000 Hz, rate <= 30", dict(sample_rate=1000.0, u_rate_max=30.0)),
    ("1000 Hz, lag 0.02 s", dict(sample_rate=1000.0, actuator_tau=0.02)),
]
#: Controller label -> (gap to the requirement optimum, terminal theta error [rad]): "P K=500" has the lowest J
#: (gap below 1) by missing theta_ref by 2.5 mrad, beyond the requirement's 1 mrad; it ranks last.
_GAPS = {"P K=100": (3.0, 5e-4), "P K=500": (0.8, 2.5e-3), "LQR": (1.5, 8e-4)}
_RANKS = {"LQR": 1, "P K=100": 2, "P K=500": 3}


def _frontier_cost(j_star: float, err):
    import numpy as np

    return j_star * 10.0 ** (-4.5 * (np.minimum(np.asarray(err, float), _FREE_ERROR) / _FREE_ERROR) ** 0.3)


def _ranked_folder(folder: Path, figures: list[str]) -> Path:
    """A small results folder with requirement optima and frontiers (no trajectories: these pages read none)."""
    import numpy as np

    from gustctl.study import store

    cases = [(0.5, 3.0, 0.25), (1.0, 3.0, 0.25), (0.5, 1.0, 0.25), (0.5, 3.0, 0.0)]
    rows, frontiers = [], []
    for gr, w, xc in cases:
        case = f"GR{gr:g}_W{w:g}c_xC{xc:g}c_sine-squared"
        j_star, j0 = 0.02 * gr ** 2 * (1.5 - xc) / w ** 0.5, 1.3 * gr ** 2
        base = {"group": "grid", "case": case, "gust_ratio": gr, "gust_width": w, "pitch_axis": xc,
                "gust": "sine-squared", "optimum": f"{case}-opt", "baseline": f"{case}-none", "n_seeds": 1,
                "noise_cl": 0.0, "noise_theta": 0.0, "noise_theta_dot": 0.0, "u_max": None, "delay_samples": 0,
                "requirement": _REQUIREMENT, "rank": None, "ties_with": [], "meets_requirement": True,
                "requirement_miss": "", "terminal_theta_error": 0.0, "terminal_theta_dot_error": 0.0,
                "peak_u": 0.0, "peak_theta_dot": 0.0, "peak_pitch": 0.0}
        rows.append({**base, "controller": "none", "trajectories": [f"{case}-none"], "sample_rate": "continuous",
                     "hardware": "continuous", "cost": j0, "suppression_db": 0.0, "cost_ratio_paper": j0 / j_star,
                     "peak_lift_error": 0.1})
        for hw, settings in (_HARDWARE if (gr, w, xc) == cases[0] else _HARDWARE[:1]):
            slow = {"200 Hz": 1.3, "1000 Hz, |u| <= 50": 2.0, "1000 Hz, delay 2": 1.6}.get(hw, 1.0)
            eps = np.concatenate([[0.0], np.logspace(-6, math.log10(_FREE_ERROR), 9)])
            frontiers.append({"case": case, "hardware": hw, "eps_theta": eps.tolist(),
                              "cost": (slow * _frontier_cost(j_star, eps)).tolist(),
                              "theta_error": np.minimum(eps, _FREE_ERROR).tolist(), "free_theta_error": _FREE_ERROR})
            j_req = slow * float(_frontier_cost(j_star, 1e-3))
            rows.append({**base, **settings, "controller": "optimal", "hardware": hw, "trajectories": [f"{case}-{hw}-opt"],
                         "cost": j_req, "requirement_bound": j_req, "gap": 1.0, "terminal_theta_error": -1e-3,
                         "suppression_db": 10 * math.log10(j0 / j_req), "cost_ratio_paper": j_req / j_star,
                         "peak_u": 2.0, "peak_theta_dot": 0.5, "peak_lift_error": 0.01})
            noisy = "noise_cl" in settings
            for label, (gap, err) in _GAPS.items():
                gap = gap * (1.4 if noisy else 1.0) * (1.0 + 0.1 * gr)
                cost = gap * j_req
                meets = err <= 1e-3
                row = {**base, **settings, "controller": label, "hardware": hw, "trajectories": [f"{case}-{hw}-{label}"],
                       "cost": cost, "requirement_bound": j_req, "gap": gap, "end_state_gap": 2.0 + gap,
                       "suppression_db": 10 * math.log10(j0 / cost), "cost_ratio_paper": cost / j_star,
                       "terminal_theta_error": -err, "terminal_theta_dot_error": 1e-4, "peak_lift_error": 0.02,
                       "peak_u": 2.5, "peak_theta_dot": 0.6, "peak_pitch": 0.3, "rank": _RANKS[label],
                       "meets_requirement": meets,
                       "requirement_miss": "" if meets else f"|θ(tf) − θref| = {err:.3g} rad > 0.001"}
                if noisy:
                    row.update(n_seeds=3, seeds=[0, 1, 2], gap_std=0.1 * gap, cost_std=0.1 * cost,
                               terminal_theta_error_std=0.3 * err, suppression_db_std=0.4)
                rows.append(row)
    study = {"name": "ranked", "description": "hand-written results with requirement optima", "steps": 200,
             "sample_rate": 1000.0, "figures": figures, "requirement": {"terminal_tol": [1e-3, 1e-2]},
             "controllers": [{"label": "P K=100", "name": "proportional", "settings": {"gain": 100.0}},
                             {"label": "P K=500", "name": "proportional", "settings": {"gain": 500.0}},
                             {"label": "LQR", "name": "lqr", "settings": {"q_cl": 1e5}}]}
    units = {"suppression_db": "dB", "cost": "s", "requirement_bound": "s", "terminal_theta_error": "rad",
             "terminal_theta_dot_error": "rad/s"}
    metrics = {m: {"description": m, "unit": units.get(m, "-")} for m in _RANKED_METRICS}
    rows = [_with_hardware(r) for r in rows]
    keys = {r["hardware"]: r["hardware_key"] for r in rows}
    for f in frontiers:
        f["hardware_key"] = keys[f["hardware"]]
    store.prepare_folder(folder)
    store.write_results(folder, study=study, run={"params": {"cl_ref": 0.382}}, metrics=metrics, rows=rows,
                        failures=[])
    data = json.loads((folder / "results.json").read_text())
    data["frontiers"] = frontiers                      # the study writes this key; store.write_results has no argument
    (folder / "results.json").write_text(json.dumps(data))
    return folder


@pytest.fixture(scope="module")
def ranked(tmp_path_factory):
    """The ranked folder with its report (frontier listed second: the report still leads with it)."""
    folder = _ranked_folder(tmp_path_factory.mktemp("ranked") / "out",
                            ["versus:gust_ratio", "frontier", "versus:colour"])
    write_report(folder)
    return folder


def _ranked_table(results, hardware="1000 Hz", case="GR0.5_W3c_xC0.25c_sine-squared"):
    return next(t for t in score_tables(results) if t.case == case and t.hardware == hardware)


def test_ranking_follows_the_rank_within_one_hardware_and_flags_the_misses(ranked):
    results = load_results(ranked)
    tables = score_tables(results)
    assert len(tables) == len(_HARDWARE) + 3, "one table per case and hardware"
    t = _ranked_table(results)
    labels = [r["controller"] for r in t.rows]
    assert labels == ["none", "optimal", "P K=100", "P K=500", "LQR"]    # its own hardware's yardstick only
    assert t.rows[1]["hardware"] == "1000 Hz" and t.requirement == _REQUIREMENT
    best = {k: {labels[i] for i in v} for k, v in t.best.items()}
    # P K=500 has the lowest J (gap 0.8) by missing theta_ref: flagged, never best; LQR, which meets it, wins.
    assert t.rows[labels.index("P K=500")]["gap"] < 1
    assert best == {"gap": {"LQR"}, "cost": {"LQR"}}
    assert t.ranked and t.flagged == {labels.index("P K=500")}
    assert "u_max ∞" in t.sensors and "actuator_tau none" in t.sensors and "noise_cl 0," in t.sensors \
        and "1000 Hz" in t.sensors


def test_summary_names_the_winner_the_runner_up_and_what_the_others_miss(ranked):
    from gustctl.report.tables import default_sample_rate_text, summary_cells, summary_rows

    results = load_results(ranked)
    rows = summary_rows(score_tables(results))
    assert len(rows) == len(_HARDWARE) + 3
    first = rows[0]
    assert first.verdict == "LQR" and first.runner_up.label == "P K=100"
    assert [o.label for o in first.others] == ["P K=500"] and not first.others[0].meets
    from gustctl.report.tables import shared_requirement

    assert shared_requirement(rows) == _REQUIREMENT                   # stated once, above the table
    cells = summary_cells(first)
    assert "requirement " + _REQUIREMENT in cells[1]
    assert summary_cells(first, shared_requirement=True)[1] == "1000 Hz"
    assert "J " in cells[3] and "gap 1.5" in cells[3] and "max |θ̇| 0.6" in cells[3]
    assert "P K=500 misses: |θ(tf) − θref| = 0.0025 rad > 0.001" in cells[5]
    assert "1000 Hz" in default_sample_rate_text(results)
    html_text = (ranked / "index.html").read_text(encoding="utf-8")
    # The page leads with the summary, then the frontier figure (Figure 1), then the run and the scores.
    pos = [html_text.index(s) for s in ("id='summary'", "id='fig-frontier'", "id='run'", "id='scores'")]
    assert pos == sorted(pos)
    assert "Figure 1: Trade-off" in html_text and "misses: |θ(tf) − θref| = 0.0025 rad" in html_text
    assert "<b>Requirement</b> (every run): " + _REQUIREMENT in html_text
    assert "Default sample rate of the study: 1000 Hz" in html_text
    assert "unknown axis &#x27;colour&#x27;" in html_text, "a bad versus axis is a note, not a lost report"
    texts, _ = _pdf_pages(ranked / "report.pdf")
    assert "Summary" in texts[0] and "LQR" in texts[0] and "P K=100" in texts[0]
    assert any("Figure 1: Trade-off" in t for t in texts[1:3])


def test_every_setting_needed_to_reproduce_a_row_is_shown(ranked):
    html_text = (ranked / "index.html").read_text(encoding="utf-8")
    for head in ("noise σ C_L", "noise σ θ [rad]", "noise σ θ̇ [rad/s]", "u_max", "delay [samples]",
                 "rate limit [rad/s³]", "lag τ [s]"):
        assert head in html_text
    assert "gain = 500.0, mode = solved (default)" in html_text, "given settings, then the defaults"
    assert "q_cl = 100000.0, q_theta = 1.0 (default)" in html_text
    texts, _ = _pdf_pages(ranked / "report.pdf")
    body = " ".join(texts)
    assert "Hardware" in body and "delay_samples 2" in body and "mode = solved (default)" in body


def test_frontier_and_every_versus_axis_render(ranked):
    import io

    import matplotlib

    from gustctl.report.figures import STYLE, VERSUS_AXES, build_figures

    results = load_results(ranked)
    # The folder's hardware varies every field but the encoder noises: copies of its 1000 Hz runs
    # with a noisy pitch and a noisy pitch-rate encoder, each its own hardware.
    base = [r for r in results.rows if r["hardware"] == "1000 Hz" and r["controller"] not in ("none", "optimal")]
    for name, value in (("noise_theta", 1e-4), ("noise_theta_dot", 1e-3)):
        results.rows.extend(_with_hardware({**{k: v for k, v in r.items() if k != "hardware"}, name: value})
                            for r in base)
    results.study["figures"] = ["noise"] + [f"versus:{a}" for a in VERSUS_AXES] + ["frontier"]
    with matplotlib.rc_context(STYLE):
        blocks = build_figures(results)
        assert [b.key for b in blocks] == ["frontier", "noise"] + [f"versus-{a}" for a in VERSUS_AXES]
        for b in blocks:
            assert b.figure is not None, (b.key, b.notes)
            b.figure.savefig(io.BytesIO(), format="png", dpi=12)     # draws every artist (mathtext too)
    frontier = blocks[0]
    assert len(frontier.figure.axes) >= len(_HARDWARE) + 3
    assert all("noise_theta" in n for n in frontier.notes)      # only the copies have no stored frontier
    assert frontier.figure.axes[0].get_xscale() == frontier.figure.axes[0].get_yscale() == "log"


# ---- figure layout: inside the box, nothing over anything ------------------------------------
def test_every_figure_fits_its_box_and_no_label_covers_another(results_dir):
    """The drawing of every figure lies inside its box on the PDF page (so the HTML's crop of it clips
    nothing either), every text is at least 8 pt, and no title, label, tick label or legend of one
    panel overlaps those of another; panel letters are unique within a figure."""
    import matplotlib
    from matplotlib.text import Text

    from gustctl.report.figures import STYLE, build_figures, overflow, overlaps

    with matplotlib.rc_context(STYLE):
        blocks = [b for b in build_figures(load_results(results_dir)) if b.figure is not None]
        assert len(blocks) == N_FIGURES
        for b in blocks:
            assert max(overflow(b).values()) < 0.01, (b.key, overflow(b))
            assert overlaps(b.figure) == [], b.key
            texts = [t for t in b.figure.findobj(Text) if t.get_visible() and t.get_text().strip()]
            assert min(t.get_fontsize() for t in texts) >= 8, b.key
            letters = [t.get_text()[:3] for ax in b.figure.axes for t in (ax.title, ax._left_title)
                       if re.match(r"\([a-z]\)", t.get_text())]
            assert len(letters) == len(set(letters)), (b.key, letters)
            height = b.content_height
            assert b.crop is not None and b.crop.height <= height + 0.1


def test_html_at_1400_px_fits_its_boxes_with_sharp_figures(results_dir):
    """At 1400 px every table fits its box (nothing scrolls), no cell breaks a word, every figure image has
    at least 1.5x (here 2x) the pixels it is shown at and carries its kind; the controllers table shows the
    settings that differ from the defaults, with the full list one click away."""
    sync_api = _chromium()
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto((results_dir / "index.html").resolve().as_uri())
            page.wait_for_load_state("load")
            info = page.evaluate("""() => ({
                page: document.documentElement.scrollWidth,
                tables: Array.from(document.querySelectorAll('table')).map(t => [t.className,
                    t.getBoundingClientRect().width, t.parentElement.getBoundingClientRect().width]),
                breaking: Array.from(document.querySelectorAll('td, th')).filter(c => {
                    const s = getComputedStyle(c);
                    return s.overflowWrap === 'anywhere' || s.wordBreak === 'break-all'; }).length,
                images: Array.from(document.images).map(i => [i.closest('figure').dataset.kind,
                    i.closest('figure').className, i.naturalWidth, i.getBoundingClientRect().width]),
                details: Array.from(document.querySelectorAll('table.controllers details')).map(d => d.textContent),
                settings: Array.from(document.querySelectorAll('table.controllers td.settings')).map(
                    c => c.firstChild.textContent)})""")
        finally:
            browser.close()
    assert info["page"] <= 1400
    assert all(w <= box + 1 for _, w, box in info["tables"]), [t for t in info["tables"] if t[1] > t[2] + 1]
    assert info["breaking"] == 0
    assert len(info["images"]) == N_FIGURES
    for kind, cls, natural, shown in info["images"]:
        assert natural >= 1.5 * shown, (kind, natural, shown)
        assert f"kind-{kind}" in cls.split()
    assert {k for k, *_ in info["images"]} == {"open_loop", "optimal_cl", "optimal_u", "states", "pitch_axis",
                                              "gain_sweep", "noise", "lift"}
    # gain = 10 differs from the default, 500 is the default; the full list (mode's default too) behind a click.
    assert info["settings"][2:] == ["gain = 10.0", "the controller's defaults"]
    assert all("mode = solved (default)" in d for d in info["details"]) and info["details"]


def test_new_kinds_on_results_without_trajectories_or_turbulence(ranked):
    """margins rebuilds each loop from the stored settings (continuous, 200 Hz, a 2-sample delay, noisy
    sensors: one column each); timing and spectra have nothing to draw and say why."""
    import matplotlib

    from gustctl.report.figures import STYLE, build_figures

    results = load_results(ranked)
    results.study["figures"] = ["margins", "timing", "spectra"]
    with matplotlib.rc_context(STYLE):
        blocks = build_figures(results)
    margins = [b for b in blocks if b.key.startswith("margins")]
    assert margins and all(b.figure is not None for b in margins)
    rows = [r for b in margins for r in b.table[1]]
    loops = {r[0] for r in rows}                    # two pitch axes: each loop names its own
    for loop in ("x_C = 0.25c, continuous, noise-free", "x_C = 0.25c, 200 Hz, noise-free",
                 "x_C = 0.25c, 1000 Hz, delay 2, noise-free", "x_C = 0.25c, 1000 Hz, noisy, σ C_L = 0.01",
                 "x_C = 0c, 1000 Hz, noise-free"):
        assert loop in loops, loops
    assert {r[1] for r in rows} == {"P K=100", "P K=500", "LQR"}
    # LQR is sampled: its continuous loop does not exist, and the note says why.
    assert not [r for r in rows if r[1] == "LQR" and "continuous" in r[0]]
    assert any("LQR" in n and "sample rate" in n for b in margins for n in b.notes)
    timing, spectra = blocks[-2:]
    assert timing.figure is None and "records its command times" in timing.notes[-1]
    assert spectra.figure is None and "no turbulent case" in spectra.notes[0]
