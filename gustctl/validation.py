"""One set of value checks for the whole package: finite numbers, ranges, integers and choices.

Every check returns the cleaned value or raises the caller's error type (``ValueError`` by
default; the CLI passes ``argparse.ArgumentTypeError``, the study loader its ``StudyError``)
with one line naming the field, the bad value and what is allowed, e.g.
``"tau1 must be > 0 s, got -1.0"``. Booleans are never numbers here: ``gain=True`` is refused,
not read as 1.

A number a user gives (on the command line, in a study file) is also refused when its magnitude
is beyond what the problem can hold (:func:`check_input_number`): at most :data:`MAX_MAGNITUDE` in
absolute value and, unless zero, at least :data:`MIN_MAGNITUDE`. No physical quantity of the
problem needs more, and beyond it the model's products, squares and reciprocals overflow
(``tau1 = 1e-308`` makes ``1/tau1`` infinite), which would surface later as an overflow in some
unrelated place instead of as the bad value. The library's own checks stay wider, so that its
failure modes (a diverging run, an unreachable tolerance) can still be asked for on purpose.
"""

from __future__ import annotations

import math
import operator
from typing import Any, Callable, Iterable

import numpy as np

__all__ = ["check_finite", "check_range", "check_integer", "check_choice", "check_bool", "check_sample_count",
           "check_input_number", "ceil_count", "ceil_counts", "MAX_MAGNITUDE", "MIN_MAGNITUDE", "MAX_INT"]

#: Integers above this are refused by :func:`check_integer` unless a tighter ``le`` is given:
#: beyond it a count cannot be anything but a typo (and would exhaust memory or loop for ever),
#: and a seed or count is no longer exact once it passes through a float (JSON, a CSV column).
MAX_INT = 2 ** 53
#: Largest magnitude of a number a user may give (module notes).
MAX_MAGNITUDE = 1e30
#: Smallest magnitude of a nonzero number a user may give (module notes).
MIN_MAGNITUDE = 1e-30


def _bounds_text(gt, ge, lt, le, unit: str) -> str:
    u = f" {unit}" if unit else ""
    parts = []
    if gt is not None:
        parts.append(f"> {gt:g}")
    if ge is not None:
        parts.append(f">= {ge:g}")
    if lt is not None:
        parts.append(f"< {lt:g}")
    if le is not None:
        parts.append(f"<= {le:g}")
    return " and ".join(parts) + u


def check_finite(name: str, value: Any, *, error: type[Exception] = ValueError) -> float:
    """Return ``value`` as a finite float, or raise ``error`` naming ``name``.

    Strings that spell a number are accepted (``"0.5"``); booleans are not.
    """
    if isinstance(value, bool):
        raise error(f"{name} must be a finite number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise error(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(x):
        raise error(f"{name} must be a finite number, got {value!r}")
    return x


def check_input_number(name: str, value: Any, *, error: type[Exception] = ValueError) -> float:
    """A number given by a user: finite, of magnitude at most :data:`MAX_MAGNITUDE` and, unless
    zero, at least :data:`MIN_MAGNITUDE` (module notes). Returns it as a float."""
    x = check_finite(name, value, error=error)
    if abs(x) > MAX_MAGNITUDE or (x != 0.0 and abs(x) < MIN_MAGNITUDE):
        raise error(f"{name} must be 0 or of magnitude between {MIN_MAGNITUDE:g} and {MAX_MAGNITUDE:g} (beyond, "
                    f"the model overflows), got {value!r}")
    return x


def check_range(name: str, value: Any, *, gt: float | None = None, ge: float | None = None,
                lt: float | None = None, le: float | None = None, unit: str = "",
                error: type[Exception] = ValueError) -> float:
    """Validate a finite scalar against open (``gt``, ``lt``) and closed (``ge``, ``le``) bounds.

    Returns the value as a float. The message names the field, the allowed range with its
    ``unit`` and the bad value: ``"tau1 must be > 0 s, got -1.0"``.
    """
    x = check_finite(name, value, error=error)
    ok = ((gt is None or x > gt) and (ge is None or x >= ge) and (lt is None or x < lt)
          and (le is None or x <= le))
    if not ok:
        raise error(f"{name} must be {_bounds_text(gt, ge, lt, le, unit)}, got {value!r}")
    return x


def check_integer(name: str, value: Any, *, ge: int | None = None, le: int | None = None,
                  error: type[Exception] = ValueError) -> int:
    """Validate an integer (``3``, ``3.0``, ``numpy.int64(3)`` or ``"3"``; not ``True``, ``2.5`` or
    ``1e30``).

    An integer (a Python or NumPy one, or the text of one) is taken exactly, never through a
    float; a float must be integral. Values above :data:`MAX_INT` (``2**53``) are refused even
    without ``le``, and the message says so (``"seed must be an integer >= 0, got
    '9007199254740993': above the largest accepted integer, 2**53 = 9007199254740992"``).
    """
    text = _bounds_text(None, ge, None, le, "")
    msg = f"{name} must be an integer{' ' + text if text else ''}, got {value!r}"
    if isinstance(value, (bool, np.bool_)):
        raise error(msg)
    if isinstance(value, str):
        value = value.strip()
        try:
            value = int(value)
        except ValueError:
            pass
    if isinstance(value, int):
        n = value
    elif hasattr(value, "__index__") and not isinstance(value, float):     # numpy integers: exactly
        try:
            n = operator.index(value)
        except TypeError:
            raise error(msg) from None
    else:
        try:
            x = float(value)
        except (TypeError, ValueError, OverflowError):
            raise error(msg) from None
        if not (math.isfinite(x) and x.is_integer()):
            raise error(msg)
        n = int(x)
    if (ge is not None and n < ge) or (le is not None and n > le):
        raise error(msg)
    if abs(n) > MAX_INT:
        side = "above the largest" if n > 0 else "below the smallest"
        raise error(f"{msg}: {side} accepted integer, {'-' if n < 0 else ''}2**53 = {'-' if n < 0 else ''}{MAX_INT}")
    return n


def check_choice(name: str, value: Any, choices: Iterable[str], *,
                 error: type[Exception] = ValueError) -> str:
    """Validate that ``value`` is one of ``choices``; the message lists them."""
    options = tuple(choices)
    if value not in options:
        raise error(f"{name} must be one of {', '.join(map(str, options))}, got {value!r}")
    return value


_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")


def check_bool(name: str, value: Any, *, error: type[Exception] = ValueError) -> bool:
    """Validate a boolean: ``True``/``False`` or one of the words true/false, yes/no, on/off, 1/0."""
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
        return value.strip().lower() in _TRUE
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    raise error(f"{name} must be true or false, got {value!r}")


def check_sample_count(name: str, rate: float, span: float, n_steps: int, max_steps: int, substeps: int = 1, *,
                       error: type[Exception] = ValueError) -> float:
    """Check that a sample rate [Hz] gives at least one sample period on a horizon of ``span``
    seconds and, with the ``n_steps`` (times ``substeps``) steps of the grid, no more than
    ``max_steps`` integration steps (the sample instants are nodes of the grid). Returns ``rate``.

    The one statement of the closed loop's limits on the sample rate, so that a study file is
    refused at load by the same rule a run applies. The sample count is compared as a float, so
    that a rate of any magnitude is refused by its count, never cast.
    """
    samples = rate * span
    if not samples >= 1.0 - 1e-12:               # also NaN
        raise error(f"{name} must be >= {1.0 / span:.6g} Hz (one sample period within the "
                    f"{span:.6g} s horizon), got {rate!r}")
    if not samples + n_steps * substeps <= max_steps:
        most = (max_steps - n_steps * substeps) / span
        raise error(f"{name} = {rate:g} Hz gives {samples:.6g} samples on the {span:.6g} s "
                    f"horizon, more integration steps than the cap of {max_steps}; use {name} <= {most:.4g} Hz")
    return rate


def ceil_count(x: float, cap: int, refusal: str | Callable[[], str], *, lo: int = 1,
               error: type[Exception] = ValueError) -> int:
    """``max(lo, ceil(x))`` as an int, computed only once the float ``x`` is known to be a number
    at most ``cap``; otherwise ``error(refusal)``.

    The one way a count (steps, sub-steps, samples, a buffer's length) is derived from a user's
    float: the comparison is made on the float quotient *before* any cast, so that a quotient that
    overflows, is NaN or is merely beyond the cap is refused with a message naming the setting,
    its value and its cap or usable range (``refusal``, or a callable that makes it, so that the
    message is only formatted when it is needed), never wrapped, negative or a NumPy cast warning.
    """
    x = float(x)
    if not x <= cap:                        # also NaN
        raise error(refusal() if callable(refusal) else refusal)
    return lo if x <= lo else int(math.ceil(x))


def ceil_counts(x: Any, cap: int, refusal: str | Callable[[float], str], *, lo: int = 1,
                error: type[Exception] = ValueError) -> np.ndarray:
    """:func:`ceil_count` of every element of ``x``, whose counts may together be at most ``cap``:
    ``max(lo, ceil(x))`` as an integer array, their sum checked as a float before the cast.
    ``refusal`` may be a callable of that sum (``inf`` or ``nan`` for an overflowing quotient)."""
    counts = np.maximum(float(lo), np.ceil(np.asarray(x, dtype=float)))
    with np.errstate(over="ignore", invalid="ignore"):
        total = float(np.sum(counts))       # exact while below 2**53; inf or nan for a quotient that overflowed
    if not total <= cap:
        raise error(refusal(total) if callable(refusal) else refusal)
    return counts.astype(np.int64)
