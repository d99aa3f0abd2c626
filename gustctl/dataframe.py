"""A study's ``results.csv`` (and ``timing.csv``) as a pandas DataFrame with typed columns
(:func:`load_results`).

pandas is an optional dependency: ``pip install "gustctl[pandas]"``.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from .study.store import RESULTS_CSV, RESULTS_JSON, TIMING_CSV, csv_unguard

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


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """The header and the lines of a CSV file as gustctl wrote it or a spreadsheet saved it again
    (a UTF-8 byte-order mark, CRLF line ends; blank lines left out)."""
    with path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header = next(reader, [])
        return header, [r for r in reader if r]


def _with_timing(folder: Path, header: list[str], rows: list[list[str]]) -> tuple[list[str], list[list[str]]]:
    """``results.csv``'s header and lines with the timing columns of ``timing.csv`` before ``status``,
    matched on the identifying columns the two files share (a failed task's line, whose identity
    may be a scored row's when only some of its seeds failed: empty cells)."""
    t_header, t_rows = _read_csv(folder / TIMING_CSV)
    ids = [c for c in t_header if c in header]
    extra = [c for c in t_header if c not in header]
    at_id, at_extra = [t_header.index(c) for c in ids], [t_header.index(c) for c in extra]
    cell = (lambda r, j: r[j] if j < len(r) else "")
    found = {tuple(cell(r, j) for j in at_id): [cell(r, j) for j in at_extra] for r in t_rows}
    where = [header.index(c) for c in ids]
    at = header.index("status") if "status" in header else len(header)
    blank = [""] * len(extra)
    merged = [[*r[:at], *(found.get(tuple(cell(r, j) for j in where), blank) if cell(r, at) in ("ok", "") else blank),
               *r[at:]] for r in rows]
    return [*header[:at], *extra, *header[at:]], merged


def load_results(folder: str | Path, *, timing: bool = False):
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
    Text reads as the study wrote it: the ``'`` that guards a cell a spreadsheet would run as a
    formula (:func:`gustctl.study.store.csv_safe`: a label ``-P`` is stored ``'-P``) is removed
    again, from text columns only. A ``results.csv`` saved again by a spreadsheet (a UTF-8
    byte-order mark, CRLF line ends) reads the same. ``df.attrs`` holds ``study`` (the study's
    name), ``units`` and ``descriptions`` (per metric, from ``results.json``).

    The machine's part of the results, the command times and deadline misses, is not in
    ``results.csv`` (two runs of one study write it byte for byte alike) but in ``timing.csv``;
    ``timing=True`` adds its columns, matched on each row's identifying columns and placed before
    ``status``: ``command_median_s``, ``command_p99_s`` [s], ``deadline_misses``,
    ``prepare_deadline_misses`` [commands], each a mean over seeds with its ``_std``
    (:data:`gustctl.study.scoring.TIMING_METRICS`; NaN where nothing was timed, and for a failed
    task's row), their units and descriptions in ``df.attrs`` too.

    Parameters
    ----------
    folder : path
        A results folder written by :func:`gustctl.study.run_study` (``gustctl run``).
    timing : bool
        Add the timing columns of ``timing.csv``.

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    ImportError
        Without pandas (the message says how to install it).
    FileNotFoundError
        If the folder has no ``results.csv`` (or, with ``timing``, no ``timing.csv``: a folder
        written before gustctl kept the timing apart).

    Examples
    --------
    >>> import gustctl
    >>> df = gustctl.load_results("reports/gain_sweep")                      # doctest: +SKIP
    >>> df[df.controller.str.startswith("P")].plot(x="gust_ratio", y="gap")   # doctest: +SKIP
    >>> gustctl.load_results("reports/gain_sweep", timing=True)[["controller", "command_median_s"]]  # doctest: +SKIP
    """
    pd = _pandas()
    folder = Path(folder)
    header, rows = _read_csv(folder / RESULTS_CSV)
    if timing:
        header, rows = _with_timing(folder, header, rows)
    columns: dict[str, Any] = {}
    for j, name in enumerate(header):
        values = [r[j] if j < len(r) else "" for r in rows]
        kind = _kind(name, values)
        if kind == "text":
            columns[name] = pd.array([csv_unguard(v) for v in values], dtype="string")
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
        data = json.loads((folder / RESULTS_JSON).read_text(encoding="utf-8"))
        metrics = dict(data.get("metrics") or {})
        if timing:
            metrics.update(((data.get("run") or {}).get("timing") or {}).get("metrics") or {})
        df.attrs["study"] = str((data.get("study") or {}).get("name", folder.name))
        df.attrs["units"] = {k: str(v.get("unit", "")) for k, v in metrics.items() if isinstance(v, dict)}
        df.attrs["descriptions"] = {k: str(v.get("description", "")) for k, v in metrics.items()
                                    if isinstance(v, dict)}
    except (OSError, ValueError, AttributeError):
        df.attrs.setdefault("units", {})
        df.attrs.setdefault("descriptions", {})
    return df
