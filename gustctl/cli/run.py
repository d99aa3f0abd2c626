"""``gustctl run``: run a study (cases x controllers, scored against the optimum), then its report.

This is where the two layers meet: :func:`gustctl.study.run_study` computes and
writes the results folder, then :func:`gustctl.report.write_report` reads it and
writes the report beside it. With ``--no-report`` an older report in the folder is
removed, so that nothing there contradicts the new results.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import textwrap
from pathlib import Path

from . import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_NUMERICAL, UsageError
from .types import integer

__all__ = ["add_parser", "run"]


_EPILOG = """\
exit status:
  0    every case ok
  1    some study cases failed (listed on stderr, recorded in results.json)
  2    bad input: unknown study, invalid study file, bad option, --out not a folder,
       unreachable scheduler, too many tasks
  3    numerical failure of the whole run: no case could be scored, every failure numerical
  130  interrupted (SIGINT or SIGTERM); finished tasks are saved, run again to resume
"""


def add_parser(sub) -> None:
    from ..study import EXECUTORS, MAX_TASKS

    p = sub.add_parser("run", help="run a study and write its results and report",
                       description="Run a study: every case and controller, scored against the case's "
                       "optimum. STUDY is a TOML file or the name of a shipped study (see --list). "
                       "Results and the trajectories (the cache) go to the results folder; a re-run "
                       "recomputes only what changed or is missing, and one run at a time writes a folder "
                       "(a second waits for the first).",
                       epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", nargs="?", metavar="STUDY", help="a study file, or a shipped study's name")
    p.add_argument("--list", action="store_true", help="list the shipped studies and exit")
    p.add_argument("--out", metavar="DIR",
                   help="results folder (default: reports/STUDY, the study as typed, without .toml)")
    p.add_argument("--jobs", type=integer(ge=1), default=None, metavar="N",
                   help=f"worker processes (default: the machine's cores, {os.cpu_count()})")
    p.add_argument("--executor", choices=tuple(EXECUTORS), default="local",
                   help="serial (this process), local process pool (default) or a Dask LocalCluster")
    p.add_argument("--scheduler", metavar="ADDR", help="address of an existing Dask scheduler, "
                   "tcp://host:port (implies --executor dask)")
    p.add_argument("--max-tasks", type=integer(ge=1), default=MAX_TASKS, metavar="N",
                   help=f"refuse a study with more tasks than this (default {MAX_TASKS})")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress on stderr (default: a labelled bar per phase on a terminal, else a plain "
                   "line at least every 10 s)")
    p.add_argument("--no-report", action="store_true",
                   help="skip the HTML and PDF report (and remove an older one from the folder)")
    p.set_defaults(func=run)


def _list() -> int:
    from ..study import StudyError, load_study, shipped_studies
    from ..study.catalog import describe

    for name, resource in shipped_studies().items():
        try:
            text = describe(load_study(resource))
        except StudyError as exc:
            text = f"(invalid: {exc})"
        print(textwrap.fill(text, width=100, initial_indent=f"{name:12s} ", subsequent_indent=" " * 13))
    return 0


def run(args: argparse.Namespace) -> int:
    from ..study import default_out_dir, find_study, iter_failures, run_study

    if args.list:
        return _list()
    if not args.study:
        raise UsageError("STUDY is required (a study file or a shipped study's name; see --list)")
    # ValueError (a StudyError, a bad folder or scheduler, a report error) is exit 2 and SIGTERM
    # an interrupt, as for every command (gustctl.cli.main).
    study = find_study(args.study, max_tasks=args.max_tasks)
    out = Path(args.out) if args.out else default_out_dir(study, as_typed=args.study)
    try:
        result = run_study(study, out, jobs=args.jobs, executor=args.executor, scheduler=args.scheduler,
                           progress=False if args.no_progress else None)
    except KeyboardInterrupt:
        print(f"gustctl run: interrupted; finished tasks are saved in {out}; run again to resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"gustctl run: {study.name}: {len(result.rows)} scored rows, {result.computed} tasks "
          f"computed, {result.cached} from cache, {result.wall_s:.1f} s -> {out}")
    gaps = [r["optimality_gap"] for r in result.rows if math.isfinite(r.get("optimality_gap", math.nan))]
    if gaps:
        rate = study.sample_rate if study.sample_rate == "continuous" else f"{study.sample_rate:g} Hz"
        print(f"gustctl run: {study.name}: optimality gap J / matched bound {min(gaps):.4g} to "
              f"{max(gaps):.4g} over {len(gaps)} feedback rows (>= 1 by construction); feedback "
              f"sampled at {rate} unless a case says otherwise")
    _report(out, args.no_report, args.no_progress)
    if result.all_failed_numerically:
        for line in iter_failures(result):
            print(f"gustctl run: failed: {line}", file=sys.stderr)
        print("gustctl run: numerical failure: no case could be scored", file=sys.stderr)
        return EXIT_NUMERICAL
    if not result.ok:
        for line in iter_failures(result):
            print(f"gustctl run: failed: {line}", file=sys.stderr)
        print(f"gustctl run: {len(result.failures)} case(s) failed (recorded in {out / 'results.json'})",
              file=sys.stderr)
        return EXIT_FAILURE
    return 0


def _report(out: Path, skip: bool, quiet: bool = False) -> None:
    """Write the report of the results folder, or remove an older one that no longer matches."""
    from ..report import DIGEST_NAME, HTML_NAME, PDF_NAME, report_is_current, write_report

    if skip:
        for name in (HTML_NAME, PDF_NAME, DIGEST_NAME):
            with contextlib.suppress(FileNotFoundError):
                (out / name).unlink()
        return
    if report_is_current(out):
        print(f"gustctl run: report {out / HTML_NAME} and {out / PDF_NAME} are up to date (results unchanged)")
        return
    html_path, pdf_path = write_report(out, progress=False) if quiet else write_report(out)
    print(f"gustctl run: report {html_path} and {pdf_path}")
