"""``gustctl run``: run a study file (cases x controllers, scored against the optimum)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from . import EXIT_FAILURE, UsageError
from .types import integer

__all__ = ["add_parser", "run", "shipped_studies"]


def shipped_studies() -> list[Path]:
    """The study files shipped in the project's ``studies/`` folder."""
    here = Path(__file__).resolve().parents[2] / "studies"
    return sorted(here.glob("*.toml")) if here.is_dir() else []


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run a study file and write its results and report",
                       description="Run a study (TOML): every case and controller, scored against "
                       "the case's optimum. Results, trajectories and the cache go to the results "
                       "directory; a re-run recomputes only what changed. Exit status: 0 all cases ok, "
                       "1 some cases failed, 2 bad usage or study file, 130 interrupted (re-run to resume).")
    p.add_argument("study", nargs="?", metavar="STUDY.toml", help="the study file")
    p.add_argument("--list", action="store_true", help="list the shipped studies and exit")
    p.add_argument("--out", metavar="DIR", help="results directory (default: reports/<study name>)")
    p.add_argument("--jobs", type=integer(ge=1), default=None, metavar="N",
                   help=f"worker processes (default: the machine's cores, {os.cpu_count()})")
    p.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local process pool (default) or a Dask LocalCluster")
    p.add_argument("--scheduler", metavar="ADDR", help="address of an existing Dask scheduler "
                   "(implies --executor dask)")
    p.add_argument("--no-report", action="store_true", help="skip the HTML and PDF report")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..study import StudyError, default_out_dir, load_study, run_study
    from ..study.runner import iter_failures

    if args.list:
        for path in shipped_studies():
            try:
                spec = load_study(path)
                desc = spec.description.strip().splitlines()[0] if spec.description.strip() else ""
                print(f"{path.name:22s} {spec.name}: {desc}")
            except StudyError as exc:
                print(f"{path.name:22s} (invalid: {exc})")
        return 0
    if not args.study:
        raise UsageError("STUDY.toml is required (or --list)")
    try:
        spec = load_study(args.study)
    except StudyError as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.out) if args.out else default_out_dir(spec)
    try:
        result = run_study(spec, out, jobs=args.jobs, executor=args.executor, scheduler=args.scheduler,
                           report=not args.no_report)
    except KeyboardInterrupt:
        print(f"gustctl run: interrupted; finished cases are saved in {out}; run again to resume",
              file=sys.stderr)
        return 130
    n_rows = len(result.rows)
    print(f"gustctl run: {spec.name}: {n_rows} scored rows, {result.computed} tasks computed, "
          f"{result.cached} from cache, {result.wall_s:.1f} s -> {out}")
    if not result.ok:
        for line in iter_failures(result):
            print(f"gustctl run: failed: {line}", file=sys.stderr)
        print(f"gustctl run: {len(result.failures)} case(s) failed (recorded in {out / 'results.json'})",
              file=sys.stderr)
        return EXIT_FAILURE
    return 0
