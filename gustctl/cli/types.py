"""argparse value types, built on :mod:`gustctl.validation`: each error names the allowed range
and the bad text (argparse prefixes the option)."""

from __future__ import annotations

import argparse
from typing import Callable

from ..validation import check_input_number, check_integer, check_range

__all__ = ["number", "integer", "number_pair", "gust_ratio"]


def _argparse_error(check, text: str, **bounds):
    """Run a :mod:`gustctl.validation` check; its message without the field name (argparse
    names the option): ``argument --steps: must be an integer >= 2, got 'x'``."""
    try:
        return check("value", text, **bounds)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("value ")) from None


def _user_number(name: str, text: str, **bounds) -> float:
    """A number given by the user: within the bounds, and of a magnitude the model can hold."""
    return check_input_number(name, check_range(name, text, **bounds))


def number(*, gt: float | None = None, ge: float | None = None, le: float | None = None,
           unit: str = "") -> Callable[[str], float]:
    """A finite float within the given bounds (``unit`` is named in the message), of magnitude
    at most :data:`gustctl.validation.MAX_MAGNITUDE` (:func:`gustctl.validation.check_input_number`)."""

    def parse(text: str) -> float:
        return _argparse_error(_user_number, text, gt=gt, ge=ge, le=le, unit=unit)

    parse.__name__ = "number"
    return parse


def integer(*, ge: int, le: int | None = None) -> Callable[[str], int]:
    """An integer in ``[ge, le]``."""

    def parse(text: str) -> int:
        return _argparse_error(check_integer, text, ge=ge, le=le)

    parse.__name__ = "integer"
    return parse


def number_pair(*, ge: float | None = None, unit: str = "", allow_single: bool = False
                ) -> Callable[[str], tuple[float, float]]:
    """Two comma-separated finite numbers (``"1e-3,0.01"``); with ``allow_single`` one number
    stands for both."""

    def parse(text: str) -> tuple[float, float]:
        parts = [p for p in text.split(",")]
        if len(parts) == 1 and allow_single:
            parts = parts * 2
        if len(parts) != 2:
            raise argparse.ArgumentTypeError(f"expected two numbers separated by a comma, got {text!r}")
        a, b = (_argparse_error(_user_number, p, ge=ge, unit=unit) for p in parts)
        return a, b

    parse.__name__ = "number pair"
    return parse


def gust_ratio(text: str) -> float:
    """``--gust-ratio``: the gust's own check of a user's ratio (:func:`gustctl.gusts.check_gust_ratio`)."""
    from ..gusts import check_gust_ratio

    return _argparse_error(check_gust_ratio, text)


gust_ratio.__name__ = "gust ratio"
