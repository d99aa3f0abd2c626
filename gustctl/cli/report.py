"""``gustctl report``: regenerate a study's HTML and PDF report from its stored results."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from . import UsageError

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="rewrite index.html and report.pdf of a results directory",
                       description="Regenerate the report of a study run (index.html and report.pdf in "
                       "RESULTS_DIR) from its results.json and stored trajectories: a summary (the best "
                       "controller per case and hardware on J / J_bound, and its margin), the frontier, the "
                       "settings of every run, the score tables and the figures. Nothing is recomputed; "
                       "several reports of one directory may run at once (a report waits for a run writing the folder). Only a folder whose results.json gustctl run wrote is written into; a symlink in it is replaced, never written through. Exit status: 0 written; 2 bad input "
                       "(no such directory, no results.json, an unreadable or corrupt results.json, an output "
                       "file that cannot be written), with one line on stderr; 130 interrupted.")
    p.add_argument("results_dir", metavar="RESULTS_DIR", help="a directory written by `gustctl run`")
    p.add_argument("--serial", action="store_true",
                   help="write the HTML and the PDF one after the other (default: in parallel where possible)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress on stderr (default: a bar on a terminal, else a line at least every 10 s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..fileio import OutputPathError
    from ..report import ReportError, write_report

    from ..study import store

    timings: dict[str, float] = {}
    folder = Path(os.path.abspath(args.results_dir))
    try:
        store.read_results(folder)                  # a folder gustctl run wrote, or nothing is written
        # Under the folder's lock, shared: a run writing the folder finishes first; reports run together.
        with store.locked(folder, shared=True):
            html_path, pdf_path = write_report(folder, parallel=False if args.serial else None, timings=timings,
                                               progress=False if args.no_progress else None)
    except store.ResultsFormatError as exc:
        raise UsageError(str(exc)) from None
    except (ReportError, OutputPathError) as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:     # the report's own files fail as OutputPathErrors naming them; this names what it can
        raise UsageError(f"{exc.filename or args.results_dir}: cannot write the report: {exc.strerror or exc}") \
            from None
    print(f"gustctl report: wrote {html_path} and {pdf_path} in {timings.get('total', 0.0):.1f} s")
    return 0
