"""Comparison reports of a study: a self-contained HTML page and a PDF.

:func:`write_report` reads a results directory written by
:func:`gustctl.study.run_study` (``results.json`` and the stored trajectories)
and writes ``index.html`` and ``report.pdf`` beside them. Nothing is
recomputed: the report shows the stored scores and draws the stored
trajectories, so ``gustctl report RESULTS_DIR`` can regenerate it at any time.

Both formats lead with the answer: a summary naming, per case, hardware and
requirement, the winner and the runner-up among the controllers that meet the
requirement and what the others miss, then the frontier figure (when the study asks
for it); the provenance, hardware, parameters, score tables and further figures follow.

Modules
-------
results
    Reading a results directory (:func:`load_results`).
tables
    Score tables per case and hardware with the best values marked, the summary;
    parameter, controller, hardware and run tables.
figures
    A package, one module per figure family (encounter, pitch axis, sweeps, noise, lift,
    frontier, versus) plus layout and context; its ``BUILDERS`` are keyed by
    :data:`gustctl.study.spec.FIGURES`, and ``versus:AXIS`` is resolved by ``figures.builder``.
html, pdf
    The two writers.
"""

from __future__ import annotations

import gc
import io
import time
from pathlib import Path
from typing import TextIO

from .results import ReportError, StudyResults, load_results

__all__ = ["write_report", "report_is_current", "load_results", "ReportError", "StudyResults", "HTML_NAME",
           "PDF_NAME"]

HTML_NAME, PDF_NAME = "index.html", "report.pdf"
#: The digest of what the last report was drawn from (see :func:`report_is_current`).
DIGEST_NAME = ".report-digest"
#: Resolution of the figures embedded in the HTML [dpi]: twice the CSS inch (96 px), so each PNG
#: is shown at half its pixel size, one CSS inch per figure inch, sharp on high-DPI screens.
HTML_DPI = 192


def write_report(results_dir: str | Path, *, parallel: bool | None = None,
                 timings: dict[str, float] | None = None, progress: bool | None = None,
                 stream: TextIO | None = None) -> tuple[Path, Path]:
    """Write ``index.html`` and ``report.pdf`` into a results directory.

    Parameters
    ----------
    results_dir : path
        A directory written by :func:`gustctl.study.run_study`.
    parallel : bool, optional
        Write the PDF in a forked child process while this one writes the HTML
        (the two renderings are independent and each takes about a second for the
        paper study). Default: where ``fork`` is available and this process runs no
        other threads; otherwise one after the other.
    timings : dict, optional
        Filled with the seconds spent per stage (``load``, ``figures``, ``html``,
        ``pdf`` - the last two overlap when run in parallel - and ``total``).
    progress : bool, optional
        Report the two phases (the figures, one step per figure kind; then the HTML and the PDF) on
        ``stream``: a labelled bar on a terminal, else a plain line at least every 10 s
        (:class:`gustctl.study.progress.Progress`). ``False``: silent. Default on.
    stream : text stream, optional
        Where progress goes (default stderr).

    Returns
    -------
    html_path, pdf_path : Path

    Raises
    ------
    ReportError
        If ``results_dir`` is not a readable results directory (the message names it).
    gustctl.fileio.OutputPathError
        If ``index.html`` or ``report.pdf`` cannot be written there (checked before drawing).

    Notes
    -----
    Every file is written under a unique temporary name and moved into place
    (:func:`gustctl.fileio.atomic_path`), so two reports of one folder written at
    once both succeed and a reader never sees half a file.
    """
    import matplotlib

    from ..fileio import resolve_output_path, write_text_atomic
    from . import figures as figures_mod
    from .figures import STYLE, content_bbox, controller_colors
    from .html import render_html
    from .pdf import write_pdf
    from ..study.progress import Progress
    from .tables import score_tables

    t_start = time.perf_counter()
    timings = timings if timings is not None else {}
    results = load_results(results_dir)
    out = Path(results_dir)
    html_path, pdf_path = out / HTML_NAME, out / PDF_NAME
    for path in (html_path, pdf_path):      # an unwritable output fails now, before a second of drawing
        resolve_output_path(path, make_parents=False)
    with matplotlib.rc_context(STYLE):
        try:                                # what every page reads from results.json: bad content fails here
            results.cases()
            tables = score_tables(results)
            colors = controller_colors(results)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ReportError(f"{out / 'results.json'}: malformed content ({type(exc).__name__}: {exc})") from None
        timings["load"] = time.perf_counter() - t_start
        with Progress(len(results.figures), progress, stream, label="report figures") as bar:
            token = figures_mod.ON_KIND.set(lambda kind: bar.update(True))
            try:
                blocks = figures_mod.build_figures(results)
            finally:
                figures_mod.ON_KIND.reset(token)
        timings["figures"] = time.perf_counter() - t_start - timings["load"]
        bar = Progress(2, progress, stream, label="report HTML, PDF")

        def html_job() -> None:
            t0 = time.perf_counter()
            pngs = {}
            for b in blocks:                # PNGs are embedded, never written as files
                if b.figure is not None:
                    buf = io.BytesIO()
                    crop = b.crop if b.crop is not None else content_bbox(b.content_height)
                    b.figure.savefig(buf, format="png", dpi=HTML_DPI, bbox_inches=crop,
                                     metadata={"Software": None}, pil_kwargs={"compress_level": 1})
                    data = buf.getvalue()
                    pngs[b.key] = (data, *_png_size(data))
            write_text_atomic(html_path, render_html(results, tables, blocks, pngs, colors))
            timings["html"] = time.perf_counter() - t0
            bar.update(True)

        def pdf_job() -> None:
            t0 = time.perf_counter()
            write_pdf(results, tables, blocks, colors, pdf_path)
            timings["pdf"] = time.perf_counter() - t0

        if parallel is None:
            parallel = _can_fork()
        try:
            _html_and_pdf(parallel, html_job, pdf_job, bar, timings)
        finally:
            bar.close()
    write_text_atomic(out / DIGEST_NAME, _inputs_digest(out) + "\n")
    timings["total"] = time.perf_counter() - t_start
    return html_path, pdf_path


def _html_and_pdf(parallel: bool, html_job, pdf_job, bar, timings: dict[str, float]) -> None:
    """The HTML here and the PDF in a forked child at once, or one after the other."""
    if parallel:
        import multiprocessing

        t0 = time.perf_counter()
        child = multiprocessing.get_context("fork").Process(target=_quietly, args=(pdf_job,),
                                                             name="gustctl-report-pdf")
        gc.freeze()                     # keep the collector from touching (and so copying) shared pages
        try:
            child.start()
            html_job()
            child.join()
        finally:
            gc.unfreeze()
            if child.is_alive():        # interrupted or failed here: do not leave the child writing
                child.terminate()
                child.join()
        timings["pdf"] = time.perf_counter() - t0      # child start to finish (overlaps html)
        if child.exitcode != 0:          # the child failed: write the PDF here, where errors surface
            pdf_job()
    else:
        html_job()
        pdf_job()
    bar.update(True)


#: ``results.json["run"]`` entries that change with how a run was made, not with what it found.
_VOLATILE_RUN_KEYS = ("date", "wall_s", "computed", "cached", "executor", "jobs", "load_average")


def _inputs_digest(out: Path) -> str:
    """SHA-256 of what a report shows: results.json without what changes on every re-run and is
    not the results (the date, the wall time, how many tasks were computed or cached, the
    executor and its jobs, the machine's load), the trajectory files it draws, and the gustctl
    version. The runs' timing (``run.timing``) is kept: it changes only with a run recomputed."""
    import hashlib
    import json

    from .. import __version__

    data = json.loads((out / "results.json").read_text(encoding="utf-8"))
    run = data.get("run")
    if isinstance(run, dict):
        data["run"] = {k: v for k, v in run.items() if k not in _VOLATILE_RUN_KEYS}
    h = hashlib.sha256(json.dumps(data, sort_keys=True).encode())
    h.update(__version__.encode())
    for path in sorted((out / "trajectories").glob("*.json")):
        st = path.stat()
        h.update(f"{path.name} {st.st_size} {st.st_mtime_ns}".encode())
    return h.hexdigest()


def report_is_current(results_dir: str | Path) -> bool:
    """Whether ``index.html`` and ``report.pdf`` were drawn from exactly the folder's present
    results (same scores and settings, same trajectory files, same gustctl version), so a re-run
    that recomputed nothing need not draw them again."""
    out = Path(results_dir)
    try:
        stored = (out / DIGEST_NAME).read_text(encoding="utf-8").strip()
        return ((out / HTML_NAME).is_file() and (out / PDF_NAME).is_file()
                and stored == _inputs_digest(out))
    except (OSError, ValueError):
        return False


def _can_fork() -> bool:
    """Whether forking is safe here: POSIX ``fork`` and no other threads (whose locks a child could
    inherit) but progress clocks, which write only under a lock every fork takes."""
    import multiprocessing
    import threading

    from ..study.progress import THREAD_NAME

    others = [t for t in threading.enumerate() if t is not threading.current_thread() and t.name != THREAD_NAME]
    return "fork" in multiprocessing.get_all_start_methods() and not others


def _quietly(job) -> None:
    """Run ``job`` in the forked child; on failure exit 1 without a traceback (the parent redoes the job)."""
    try:
        job()
    except BaseException:  # noqa: BLE001 - the parent repeats the job and reports the error once
        raise SystemExit(1) from None


def _png_size(data: bytes) -> tuple[int, int]:
    """Width and height of a PNG from its IHDR chunk."""
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
