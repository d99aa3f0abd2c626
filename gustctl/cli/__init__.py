"""The ``gustctl`` command line.

Each sub-command lives in its own module of this package and provides
``add_parser(subparsers)`` (which registers it and sets ``func``). Conventions:
``--help`` everywhere; errors are one line on stderr, never a traceback (set
``GUSTCTL_DEBUG=1`` to see one), with the exit status of :data:`EXIT_CODES`. Warnings are one
line too (``gustctl: warning: ...``): a plugin that failed to load is named once, and a NumPy
floating-point warning (an overflow, a division by zero) is raised as the numerical error it
announces instead of being printed. Values that start with ``-`` are values, not options, when
they read as numbers (``--gust-ratio -inf``, ``--terminal-target -1e-3,4e-3``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
import traceback
import warnings
from typing import Sequence

import numpy as np

from ..errors import NumericalError

__all__ = ["main", "UsageError", "PluginFailure", "Parser", "HelpFormatter", "EXIT_CODES"]

#: Sub-command modules, in the order ``--help`` lists them.
COMMANDS = ("simulate", "optimize", "controllers", "run", "report")

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_NUMERICAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
#: Kept for callers of the first release: the numerical-failure status.
EXIT_NOT_CONVERGED = EXIT_NUMERICAL

#: The exit statuses of every command, as ``--help`` states them.
EXIT_CODES = {
    EXIT_OK: "ok",
    EXIT_FAILURE: "some study cases failed (the rest completed; failures are in the results)",
    EXIT_USAGE: "bad input: one line on stderr names the value",
    EXIT_NUMERICAL: "numerical failure: a diverged simulation or an unconverged optimum",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C or SIGTERM); finished work is kept",
}
EXIT_CODES_HELP = "exit status: " + "; ".join(f"{k} {v}" for k, v in EXIT_CODES.items()) + "."


class UsageError(Exception):
    """A bad command-line value; the message names the option and the allowed range."""


class PluginFailure(Exception):
    """A controller plugin failed in its own code (raised, exited, returned a bad command): the
    message names the plugin; the exit status is that of a numerical failure, 3."""


#: What reads as a number (so that argparse takes ``-inf`` or ``-1e-3,4e-3`` as a value).
_NEGATIVE_NUMBER = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?(?:,.*)?$|^-(?:inf(?:inity)?|nan)(?:,.*)?$",
                              re.IGNORECASE)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows defaults, except ``None`` (an option with no default) and ones the help states."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or action.default is argparse.SUPPRESS or "default" in (action.help or ""):
            return action.help or ""
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit status 2, and which takes
    values that read as negative numbers (``-inf``, ``-1e-3,4e-3``) as values."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> None:  # noqa: D401 (argparse API)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> Parser:
    """The top-level parser with every available sub-command."""
    from .. import __version__

    parser = Parser(prog="gustctl", description="Gust-load alleviation with the modified "
                    "Goman-Khrabrov lift model: simulate, optimise, compare controllers.")
    parser.add_argument("--version", action="version", version=f"gustctl {__version__}")
    sub = parser.add_subparsers(title="commands", dest="command", metavar="COMMAND", parser_class=Parser)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name == f"{__name__}.{name}":
                continue            # command not built yet
            raise
        module.add_parser(sub)
    parser.epilog = EXIT_CODES_HELP
    for command in sub.choices.values():
        if not command.epilog:
            command.epilog = EXIT_CODES_HELP
        if command.formatter_class is argparse.ArgumentDefaultsHelpFormatter:
            command.formatter_class = HelpFormatter
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gustctl`` console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:               # --help, --version, or a bad option (already printed)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    name = f"gustctl {args.command}"
    try:
        previous = signal.signal(signal.SIGTERM, _terminate), signal.signal(signal.SIGINT, _terminate)
    except ValueError:                      # not the main thread: leave the signals alone
        previous = None
    try:
        with warnings.catch_warnings():
            _one_line_warnings()
            return int(args.func(args) or 0)
    except UsageError as exc:
        return _fail(name, exc, EXIT_USAGE)
    except PluginFailure as exc:
        return _fail(name, exc, EXIT_NUMERICAL)
    except (NumericalError, np.linalg.LinAlgError, OverflowError, ZeroDivisionError, MemoryError,
            RuntimeWarning) as exc:
        return _fail(name, exc, EXIT_NUMERICAL)
    except (ValueError, OSError) as exc:    # bad values, unwritable paths (OutputPathError is a ValueError)
        if isinstance(exc, BrokenPipeError):
            return EXIT_FAILURE
        return _fail(name, exc, EXIT_USAGE)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:                # a bug: one line, and the traceback on request
        return _fail(name, exc, EXIT_FAILURE, internal=True)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous[0])
            signal.signal(signal.SIGINT, previous[1])


def _terminate(signum, frame) -> None:
    """SIGTERM ends a command as Ctrl-C does: finished work is kept, exit status 130. The
    interrupt is marked as coming from a signal, so that one raised by a plugin's own code is
    told apart (it is the plugin's failure, not the user's Ctrl-C)."""
    exc = KeyboardInterrupt()
    exc.from_signal = True
    raise exc


def _one_line_warnings() -> None:
    """Inside ``warnings.catch_warnings()``: warnings as one line ``gustctl: warning: ...``, and
    NumPy's floating-point RuntimeWarnings raised as errors (exit status 3, naming the overflow)."""
    from ..controllers.registry import PluginLoadWarning

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"gustctl: warning: {' '.join(str(message).split())}", file=sys.stderr if file is None else file)

    warnings.showwarning = show
    warnings.simplefilter("error", RuntimeWarning)
    for module in ("distributed", "tornado", "asyncio", "dask"):        # their own, in their own threads
        warnings.filterwarnings("ignore", category=RuntimeWarning, module=module)
    warnings.filterwarnings("default", category=PluginLoadWarning)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{text}: {exc.filename}"
    return text


def _fail(name: str, exc: BaseException, status: int, *, internal: bool = False) -> int:
    if os.environ.get("GUSTCTL_DEBUG"):
        traceback.print_exception(exc)
    if internal:
        print(f"{name}: internal error: {type(exc).__name__}: {_one_line(exc)} "
              "(please report it; GUSTCTL_DEBUG=1 shows the traceback)", file=sys.stderr)
    else:
        print(f"{name}: error: {_one_line(exc)}", file=sys.stderr)
    return status

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
