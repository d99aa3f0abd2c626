"""A study's ``results.csv`` as a pandas DataFrame with typed columns (:func:`load_results`).

pandas is an optional dependency: ``pip install "gustctl[pandas]"``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

__all__ = ["load_results", "TEXT_COLUMNS", "INTEGER_COLUMNS", "BOOLEAN_COLUMNS"]

#: Columns kept as text (pandas ``string``).
TEXT_COLUMNS = ("group", "case", "gust", "hardware", "controller", "spec", "status", "letters", "verdict_flip_to",
                "requirement", "requirement_miss")
#: Columns of whole numbers (pandas ``Int64``: a failed task's row leaves them empty).
INTEGER_COLUMNS = ("delay_samples", "n_seeds", "rank")
#: Columns of truth values (pandas ``boolean``).
BOOLEAN_COLUMNS = ("meets_requirement", "resolved")
#: Columns with a word for "no number": ``sample_rate`` "continuous", ``u_max`` empty (unbounded).
_SPECIAL = {"sample_rate": ("continuous",), "u_max": ("",)}
_TRUE, _FALSE = {"True", "true", "1"}, {"False", "false", "0"}


def _pandas():
    try:
        import pandas
    except ImportError:
        raise ImportError("gustctl.load_results needs pandas, an optional dependency of gustctl: "
                          'pip install "gustctl[pandas]" (or pip install pandas)') from None
    return pandas


def _number(text: str) -> float:
    return math.nan if text in ("", "nan", "NaN") else float(text)


def _kind(name: str, values: list[str]) -> str:
    """How a column reads: ``text``, ``int``, ``bool`` or ``float`` (columns not named above are told by
    their values, so columns added by a later gustctl load typed too)."""
    if name in TEXT_COLUMNS:
        return "text"
    filled = [v for v in values if v != ""]
    if name in BOOLEAN_COLUMNS or (filled and all(v in _TRUE | _FALSE for v in filled)
                                   and any(v in ("True", "False") for v in filled)):
        return "bool"
    special = _SPECIAL.get(name, ())
    try:
        numbers = [_number(v) for v in filled if v not in special]
    except ValueError:
        return "text"
    if name in INTEGER_COLUMNS and all(math.isfinite(x) and x == int(x) for x in numbers):
        return "int"
    return "float"


def load_results(folder: str | Path):
    """The score table of a results folder, ``results.csv``, as a typed pandas DataFrame.

    One row per case, hardware and controller (seeds aggregated: each metric's definition over
    seeds is its description, ``df.attrs["descriptions"]``; a mean has its standard deviation in
    ``METRIC_std``, the ratios are formed from the means), then one row per failed task (its
    ``status`` says ``failed (...): error``). Columns, in the file's order:

    * text (``string``): ``group``, ``case``, ``gust``, ``hardware``, ``requirement``,
      ``controller``, ``spec``, ``letters``, ``requirement_miss``, ``verdict_flip_to``, ``status``;
    * floats: ``gust_ratio`` [-], ``gust_width`` [chords], ``pitch_axis`` [chords], ``truth_NAME``
      (SI units), ``noise_cl`` [-], ``noise_theta`` [rad], ``noise_theta_dot`` [rad/s], every metric
      and the ``_std`` of those that are means (units in ``df.attrs["units"]``); ``sample_rate`` [Hz] with NaN for
      continuous feedback and ``u_max`` [rad/s^2] with NaN for an unbounded actuator (the
      ``hardware`` text says so too);
    * whole numbers (``Int64``): ``delay_samples`` [samples], ``n_seeds``;
    * truth values (``boolean``): ``meets_requirement``, ``resolved`` (the yardstick is resolved
      in the discretisation and ``J`` is above 100 times its floor; empty for ``none``).

    A column this list does not name is typed by its values (numbers, truth values or text).
    ``df.attrs`` holds ``study`` (the study's name), ``units`` and ``descriptions`` (per metric,
    from ``results.json``).

    Parameters
    ----------
    folder : path
        A results folder written by :func:`gustctl.study.run_study` (``gustctl run``).

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    ImportError
        Without pandas (the message says how to install it).
    FileNotFoundError
        If the folder has no ``results.csv``.

    Examples
    --------
    >>> import gustctl
    >>> df = gustctl.load_results("reports/gain_sweep")                      # doctest: +SKIP
    >>> df[df.controller.str.startswith("P")].plot(x="gust_ratio", y="gap")   # doctest: +SKIP
    """
    pd = _pandas()
    folder = Path(folder)
    path = folder / "results.csv"
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, [])
        rows = list(reader)
    columns: dict[str, Any] = {}
    for j, name in enumerate(header):
        values = [r[j] if j < len(r) else "" for r in rows]
        kind = _kind(name, values)
        if kind == "text":
            columns[name] = pd.array(values, dtype="string")
        elif kind == "bool":
            columns[name] = pd.array([None if v == "" else v in _TRUE for v in values], dtype="boolean")
        elif kind == "int":
            columns[name] = pd.array([None if v == "" else int(float(v)) for v in values], dtype="Int64")
        else:
            special = _SPECIAL.get(name, ())
            columns[name] = pd.array([math.nan if v in special else _number(v) for v in values], dtype="float64")
    df = pd.DataFrame(columns, columns=header)
    df.attrs["study"] = folder.name
    try:
        import json

        data = json.loads((folder / "results.json").read_text(encoding="utf-8"))
        metrics = data.get("metrics") or {}
        df.attrs["study"] = str((data.get("study") or {}).get("name", folder.name))
        df.attrs["units"] = {k: str(v.get("unit", "")) for k, v in metrics.items() if isinstance(v, dict)}
        df.attrs["descriptions"] = {k: str(v.get("description", "")) for k, v in metrics.items()
                                    if isinstance(v, dict)}
    except (OSError, ValueError, AttributeError):
        df.attrs.setdefault("units", {})
        df.attrs.setdefault("descriptions", {})
    return df
