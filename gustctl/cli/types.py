"""argparse value types: each error says the allowed range and the bad text."""

from __future__ import annotations

import argparse
import math
from typing import Callable

__all__ = ["number", "integer"]


def number(*, gt: float | None = None, ge: float | None = None, unit: str = "") -> Callable[[str], float]:
    """A finite float, optionally ``> gt`` or ``>= ge`` (``unit`` is named in the message)."""
    u = f" {unit}" if unit else ""
    if gt is not None:
        expected = f"a number > {gt:g}{u}"
    elif ge is not None:
        expected = f"a number >= {ge:g}{u}"
    else:
        expected = f"a finite number{u}"

    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not math.isfinite(x) or (gt is not None and not x > gt) or (ge is not None and not x >= ge):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return x

    parse.__name__ = "number"
    return parse


def integer(*, ge: int) -> Callable[[str], int]:
    """An integer ``>= ge``."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {ge}, got {text!r}") from None
        if n < ge:
            raise argparse.ArgumentTypeError(f"expected an integer >= {ge}, got {text!r}")
        return n

    parse.__name__ = "integer"
    return parse
