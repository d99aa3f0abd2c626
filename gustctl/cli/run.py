"""``gustctl run``: run a study (cases x controllers, scored against the optimum), then its report.

This is where the two layers meet: :func:`gustctl.study.run_study` computes and
writes the results folder, then :func:`gustctl.report.write_report` reads it and
writes the report beside it, both under the folder's lock (so that a second run into the
folder waits for the report too, and never leaves its results beside another study's
report). With ``--no-report`` an older report in the folder is removed, so that nothing
there contradicts the new results. The folder's path is made absolute first.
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
from .types import integer, number

__all__ = ["add_parser", "run"]


_EPILOG = """\
exit status:
  0    every case ok
  1    some study cases failed (listed on stderr, recorded in results.json)
  2    bad input: unknown study, invalid study file, bad option, --out not a folder or an
       existing folder that is not a gustctl results folder, unreachable scheduler, too many
       tasks, an unknown --recompute label, a file that cannot be written (a full disk, a
       .lock that is not gustctl's lock file), each named in one line
  3    numerical failure of the whole run: no case could be scored, every failure numerical
  130  interrupted (SIGINT or SIGTERM); finished tasks are saved, run again to resume
"""


def add_parser(sub) -> None:
    from ..study import EXECUTORS, MAX_TASKS
    from ..study.limits import DEFAULT_TASK_TIMEOUT_S, MAX_TASK_TIMEOUT_S

    p = sub.add_parser("run", help="run a study and write its results and report",
                       description="Run a study: every case and controller, scored against the case's "
                       "optimum. STUDY is a TOML file or the name of a shipped study (see --list). "
                       "Results and the trajectories (the cache) go to the results folder; a re-run "
                       "recomputes only what changed or is missing, and one run at a time writes a folder "
                       "(a second waits for the first).",
                       epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", nargs="?", metavar="STUDY", help="a study file, or a shipped study's name")
    p.add_argument("--list", action="store_true", help="list the shipped studies and exit")
    p.add_argument("--out", metavar="DIR", help="results folder (default: reports/STUDY, the study as typed, without "
                   ".toml): a new or empty folder, or one gustctl wrote (it holds the marker file gustctl-results)")
    p.add_argument("--jobs", type=integer(ge=1), default=None, metavar="N",
                   help=f"worker processes (default: the machine's cores, {os.cpu_count()})")
    p.add_argument("--executor", choices=tuple(EXECUTORS), default="local",
                   help="serial (this process; a plugin's tasks in a worker process), local process pool "
                        "(default) or a Dask LocalCluster")
    p.add_argument("--scheduler", metavar="ADDR", help="address of an existing Dask scheduler, "
                   "tcp://host:port (implies --executor dask)")
    p.add_argument("--max-tasks", type=integer(ge=1), default=MAX_TASKS, metavar="N",
                   help=f"refuse a study with more tasks than this (default {MAX_TASKS})")
    p.add_argument("--task-timeout", type=number(gt=0, le=MAX_TASK_TIMEOUT_S, unit="s"), default=None, metavar="S",
                   help="time limit of one task [s]; a task still running after it fails and the rest go on "
                        f"(default: the study's task_timeout, else {DEFAULT_TASK_TIMEOUT_S:g} s)")
    p.add_argument("--force", action="store_true", help="recompute every task, whatever the folder holds")
    p.add_argument("--recompute", action="append", default=[], metavar="LABEL",
                   help="recompute the runs (and matched bounds) of this controller label or [[controllers]] "
                        "entry label (none, optimal: the references); may be repeated")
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
    from ..study import default_out_dir, find_study, store
    from ..study.executors import check_scheduler_address
    from ..study.runner import check_recompute

    if args.list:
        return _list()
    if not args.study:
        raise UsageError("STUDY is required (a study file or a shipped study's name; see --list)")
    # ValueError (a StudyError, a bad folder or scheduler, a report error, an OutputPathError naming
    # the file that cannot be written or locked) is exit 2 and SIGTERM an interrupt, as for every
    # command (gustctl.cli.main).
    if args.out is not None and not args.out.strip():
        raise UsageError("--out: expected a folder name, got ''")
    study = find_study(args.study, max_tasks=args.max_tasks)
    if args.scheduler:
        check_scheduler_address(args.scheduler)
    check_recompute(study, args.recompute)           # before anything is written
    out = store.prepare_folder(Path(args.out) if args.out else default_out_dir(study, as_typed=args.study))
    try:
        with store.locked(out):
            return _run_and_report(study, out, args)
    except KeyboardInterrupt:
        print(f"gustctl run: interrupted; finished tasks are saved in {out}; run again to resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED


def _run_and_report(study, out: Path, args: argparse.Namespace) -> int:
    """Run the study into ``out`` and write its report (holding the folder's lock)."""
    from ..study import iter_failures, run_study

    result = run_study(study, out, jobs=args.jobs, executor=args.executor, scheduler=args.scheduler,
                       task_timeout=args.task_timeout, force=args.force, recompute=args.recompute,
                       progress=False if args.no_progress else None)
    print(f"gustctl run: {study.name}: {len(result.rows)} scored rows, {result.computed} tasks "
          f"computed, {result.cached} from cache, {result.wall_s:.1f} s -> {out}")
    ranked = [r for r in result.rows if r.get("rank") is not None]
    if ranked:
        meet = sum(bool(r["meets_requirement"]) for r in ranked)
        firsts = sum(r["rank"] == 1 and bool(r["meets_requirement"]) for r in ranked)
        gaps = [r["gap"] for r in ranked if r["meets_requirement"] and math.isfinite(r.get("gap", math.nan))]
        span = f"; their gap J / requirement optimum {min(gaps):.4g} to {max(gaps):.4g}" if gaps else ""
        print(f"gustctl run: {study.name}: {meet} of {len(ranked)} feedback rows meet the requirement{span}; "
              f"{firsts} rank first in their case and hardware")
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
