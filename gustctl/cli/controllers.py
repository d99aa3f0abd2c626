"""``gustctl controllers``: the registered controllers, one line each, and plugin load errors."""

from __future__ import annotations

import argparse
import re
import sys
import warnings

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("controllers", help="list the available controllers",
                       description="List the built-in and plugin controllers (entry-point group "
                       "gustctl.controllers) with a one-line description, their settings, and any "
                       "plugin that failed to load. Set GUSTCTL_DISABLE_PLUGIN_AUTOLOAD=1 to skip plugins.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--settings", action="store_true",
                   help="also list each controller's settings: default, unit, allowed values, meaning")
    p.set_defaults(func=run)


def _plain(text: str) -> str:
    """Docstring markup as plain text: ``:func:`x``` and ````x```` become ``x``."""
    return re.sub(r":\w+:`~?([^`]+)`", r"\1", text).replace("``", "")


def run(args: argparse.Namespace) -> int:
    from ..controllers import BUILTINS, available_controllers, load_errors

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")            # load errors are printed below instead
        table = available_controllers()
        errors = load_errors()
    width = max(len(n) for n in table)
    for name, cls in table.items():
        origin = "" if name in BUILTINS else f"  [plugin: {cls.__module__}]"
        print(f"{name:<{width}}  {cls.description}{origin}")
        if args.settings:
            for row in cls.describe_settings():
                unit = f" [{row.unit}]" if row.unit else ""
                allowed = f"; {row.allowed}" if row.allowed else ""
                print(f"{'':<{width}}    {row.name} = {row.default!r}{unit}{allowed}")
                if row.description:
                    print(f"{'':<{width}}        {_plain(row.description)}")
    if errors:
        print("\nplugins that failed to load:", file=sys.stderr)
        for name, msg in errors.items():
            print(f"  {name}: {msg}", file=sys.stderr)
    return 0
