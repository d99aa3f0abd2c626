"""The ``gustctl`` command line.

Each sub-command lives in its own module of this package and provides
``add_parser(subparsers)`` (which registers it and sets ``func``). Conventions:
``--help`` everywhere; bad values exit with status 2 and one line on stderr
naming the option and the allowed range; no tracebacks for user errors.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

__all__ = ["main", "UsageError", "Parser"]

#: Sub-command modules, in the order ``--help`` lists them.
COMMANDS = ("simulate", "optimize", "controllers", "run", "report")

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_NOT_CONVERGED = 0, 1, 2, 3


class UsageError(Exception):
    """A bad command-line value; the message names the option and the allowed range."""


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit status 2."""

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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gustctl`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"gustctl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"gustctl {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_FAILURE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
