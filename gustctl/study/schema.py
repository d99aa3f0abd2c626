"""The study file's schema, and the one validator that reads a parsed study against it.

:data:`STUDY` lists every key of every section of a study file (the top level, ``[optimal]``,
``[requirement]``, ``[[controllers]]``, ``[[cases]]``, ``[report]``) as a :class:`Key`: its kind
(a string, a choice, a number, an integer, a sample rate, a hardware value, a controller setting,
a table, an array of tables, a table of named parameters), its bounds or choices, its default and
whether it may be a list (a :class:`Sweep`: each value one grid point, or one controller of a
sweep). :func:`validate` walks the parsed data (a dict from :mod:`tomllib`) against it and returns
each section's values as the study holds them: defaults filled in, numbers read, lists of one value
for a scalar where a sweep may be given; a value that does not fit is a :class:`StudyError` naming
the file, the key and what was expected (:class:`Checker`, whose messages every refusal shares).

A table's contents that belong to another object are listed by reference and checked by it, once
the schema has read them (:mod:`.owners`): the model's overrides (the preset), the requirement's
keys (:meth:`gustctl.requirement.Requirement.from_mapping`), a controller's settings (its class),
a gust's options (its profile). Adding a key is one entry in its section here, and its use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from ..hardware import FIELDS as HARDWARE_FIELDS
from ..hardware import FIELD_NAMES, HardwareField
from ..optimal import METHODS
from ..params import PRESETS, TASK_PARAMETERS, TRUTH_PARAMETERS
from ..sensors import CONTINUOUS, DEFAULT_SAMPLE_RATE
from ..simulation import check_steps
from ..validation import check_input_number, check_integer, check_range
from .limits import check_task_timeout
from .values import StudyError

__all__ = ["Checker", "validate", "Key", "Sweep", "Kind", "String", "Choice", "Number", "Integer", "Numeric", "Rate",
           "HardwareValue", "Setting", "Table", "Tables", "Named", "REQUIRED", "INHERITED", "ABSENT", "STUDY",
           "OPTIMAL", "CONTROLLER", "CASE", "REPORT", "FIGURES", "VERSUS_AXES"]

#: Figure kinds a study may ask its report for (besides ``"versus:AXIS"``, AXIS in :data:`VERSUS_AXES`).
FIGURES = ("open_loop", "optimal_cl", "optimal_u", "states", "pitch_axis", "gain_sweep", "noise", "lift", "histories",
           "frontier", "margins", "timing", "spectra")
#: Row fields a ``"versus:AXIS"`` figure may plot the scores against.
VERSUS_AXES = ("gust_ratio", "gust_width", "pitch_axis", *FIELD_NAMES)

#: Most solver iterations a study may ask for (``optimal.max_iter``).
MAX_ITER = 100_000
#: Why a value of a list may appear once, by kind of list (the end of the message refusing a repeat).
GRID_POINT = "each value is one grid point; a repeat would be counted twice"
SEED = "each seed is one realisation; a repeat would be counted twice"
SWEPT = "each value is one controller of the sweep; a repeat would be counted twice"
LABEL = "each label is one controller to run; list it once"
FIGURE = "each figure is drawn once; list it once"


def _at(key: str, name: Any) -> str:
    """The key of ``name`` in the table at ``key`` (``""``: the top level)."""
    return f"{key}.{name}" if key else str(name)


class Checker:
    """The helpers every refusal of a study goes through: each raises a StudyError naming the file
    (``source``) and the key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def refuse(self, key: str, why: str) -> None:
        """Refuse the value at ``key``, saying why (the error it answers is not chained: the line says it)."""
        raise StudyError(f"{self.source}: {key}: {why}") from None

    def fail(self, key: str, expected: str, got: Any) -> None:
        raise StudyError(f"{self.source}: {key or 'the study'}: expected {expected}, got {got!r}")

    def distinct(self, key: str, raw: Any, values: list[Any] | None = None, why: str = GRID_POINT) -> None:
        """Refuse a list that holds a value twice (the one check of every list of a study).

        ``raw`` is the list as written (a value that is not a list has nothing to repeat), ``values``
        what each item means once read (default ``raw`` itself: a sample rate as a number or
        ``"continuous"``, a gust as its profile and options). Values equal as numbers are one value
        (200 and 200.0); a boolean is not a number here. ``why`` ends the message.
        """
        if isinstance(raw, list):
            self.distinct_items([(f"{key}[{j}]", x) for j, x in enumerate(raw)],
                                raw if values is None else values, why)

    def distinct_items(self, items: list[tuple[str, Any]], values: list[Any], why: str = GRID_POINT, *,
                       name_first: bool = False) -> None:
        """:meth:`distinct` for items named one by one, ``(key, value as written)``, with what each
        means; the message names the first of the two when ``name_first`` or when they are written
        differently (``200`` and ``200.0``)."""
        seen: dict[Any, int] = {}
        for j, ((key, shown), value) in enumerate(zip(items, values)):
            same = ("bool", value) if isinstance(value, bool) else \
                ("number", value) if isinstance(value, (int, float)) else ("other", value)
            i = seen.setdefault(same, j)
            if i != j:
                first_key, first = items[i]
                written_alike = type(first) is type(shown) and first == shown
                also = "" if written_alike and not name_first else \
                    f"the same as {first_key}{'' if written_alike else f', {first!r}'}: "
                raise StudyError(f"{self.source}: {key}: {shown!r} is repeated ({also}{why})")

    def owner(self, key: str, check, *args, **kwargs) -> Any:
        """Call the owner of a value (the check the run applies); its ValueError names ``key``."""
        try:
            return check(*args, **kwargs)
        except ValueError as exc:
            raise StudyError(f"{self.source}: {key}: {' '.join(str(exc).split())}") from None

    def number(self, key: str, v: Any, *, gt: float | None = None, ge: float | None = None) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(key, "a finite number", v)
        if gt is not None and not v > gt:
            self.fail(key, f"a number > {gt:g}", v)
        if ge is not None and not v >= ge:
            self.fail(key, f"a number >= {ge:g}", v)
        return self.owner(key, check_range, key.rsplit(".", 1)[-1], v, gt=gt, ge=ge)

    def integer(self, key: str, v: Any, *, ge: int = 0) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < ge:
            self.fail(key, f"an integer >= {ge}", v)
        return self.owner(key, check_integer, key.rsplit(".", 1)[-1], v, ge=ge)

    def string(self, key: str, v: Any) -> str:
        if not isinstance(v, str) or not v.strip():
            self.fail(key, "a non-empty string", v)
        return v

    def table(self, key: str, v: Any) -> dict:
        if not isinstance(v, dict):
            self.fail(key, "a table", v)
        return v

    def unknown(self, key: str, d: dict, allowed: set[str]) -> None:
        extra = sorted(set(d) - allowed)
        if extra:
            self.refuse(_at(key, extra[0]), f"unknown key; expected one of {', '.join(sorted(allowed))}")


# ---- kinds of value ---------------------------------------------------------------------------
class Kind:
    """What one value must be: :meth:`read` returns it as the study holds it, or refuses it."""

    def read(self, ck: Checker, key: str, v: Any) -> Any:
        raise NotImplementedError


@dataclass(frozen=True)
class String(Kind):
    """A string; a non-empty one unless ``empty``."""

    empty: bool = False

    def read(self, ck: Checker, key: str, v: Any) -> str:
        if self.empty and not isinstance(v, str):
            ck.fail(key, "a string", v)
        return v if self.empty else ck.string(key, v)


@dataclass(frozen=True)
class Choice(Kind):
    """One of the strings ``choices`` (a collection of names), listed ``sort``-ed or in their own
    order in the message."""

    choices: Any
    sort: bool = False

    def read(self, ck: Checker, key: str, v: Any) -> str:
        if not isinstance(v, str) or v not in self.choices:
            ck.fail(key, f"one of {', '.join(sorted(self.choices) if self.sort else self.choices)}", v)
        return v


@dataclass(frozen=True)
class Number(Kind):
    """A finite number, ``> gt`` and ``>= ge`` where given (a float)."""

    gt: float | None = None
    ge: float | None = None

    def read(self, ck: Checker, key: str, v: Any) -> float:
        return ck.number(key, v, gt=self.gt, ge=self.ge)


@dataclass(frozen=True)
class Integer(Kind):
    """An integer ``>= ge`` (and ``<= le`` where given: a second check, naming both bounds)."""

    ge: int = 0
    le: int | None = None

    def read(self, ck: Checker, key: str, v: Any) -> int:
        n = ck.integer(key, v, ge=self.ge)
        if self.le is not None:
            n = ck.owner(key, check_integer, key.rsplit(".", 1)[-1], v, ge=self.ge, le=self.le)
        return n


@dataclass(frozen=True)
class Numeric(Kind):
    """A number, of a range its owner states (:attr:`Key.owner`); ``expected`` says what it is."""

    expected: str

    def read(self, ck: Checker, key: str, v: Any) -> int | float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            ck.fail(key, self.expected, v)
        return v


class Rate(Kind):
    """A sample rate: a number > 0 [Hz] (a float), or ``"continuous"``."""

    def read(self, ck: Checker, key: str, v: Any) -> float | str:
        if isinstance(v, str) and v.strip().lower() == CONTINUOUS:
            return CONTINUOUS
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            ck.fail(key, f'a sample rate > 0 [Hz] or "{CONTINUOUS}"', v)
        return float(v)


@dataclass(frozen=True)
class HardwareValue(Kind):
    """A value of one field of :data:`gustctl.hardware.FIELDS`, as its owner stores it: a number
    in the field's unit (an integer for a field whose default is one: ``delay_samples``), or
    ``"none"`` for a field whose default is ``None`` (TOML has no null: the effect absent)."""

    field: HardwareField

    def read(self, ck: Checker, key: str, v: Any) -> Any:
        f = self.field
        if f.default is None and isinstance(v, str) and v.strip().lower() == "none":
            v = None
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            ck.fail(key, f"a number [{f.unit}]" + (' or "none"' if f.default is None else ""), v)
        if isinstance(v, float) and type(f.default) is int:
            ck.fail(key, f"an integer >= 0 [{f.unit}]", v)
        if v is not None:
            ck.owner(key, check_input_number, f.name, v)
        return ck.owner(key, f.check, v)


class Setting(Kind):
    """A controller setting: a number, string or boolean (its controller checks it)."""

    def read(self, ck: Checker, key: str, v: Any) -> Any:
        if not isinstance(v, (bool, int, float, str)):
            ck.fail(key, "a number, string or boolean (a list of them sweeps the setting)", v)
        return v


@dataclass(frozen=True)
class Sweep:
    """How a key that may be a list reads one.

    Attributes
    ----------
    empty : str or None
        What the message of an empty list says was expected; ``None``: ``[]`` is allowed (none).
    why : str
        Why a value may appear once (the end of the message refusing a repeat).
    scalar : {"first", "one", "fixed"}
        A value given without a list: the list's one value, named ``KEY[0]`` (``"first"``) or
        ``KEY`` (``"one"``); or one value that is not swept, kept as it is (``"fixed"``).
    """

    empty: str | None
    why: str = GRID_POINT
    scalar: str = "first"


#: A key that must be given (its :attr:`Key.missing` says what it is).
REQUIRED = object()
#: A key whose absence is the study's value, which its use fills in (``None`` in the values read).
INHERITED = object()
#: A key whose absence is ``None``.
ABSENT = object()


@dataclass(frozen=True)
class Key:
    """One key of a section.

    Attributes
    ----------
    kind : Kind
        What its value (each value, for a sweep) must be.
    default : Any
        The value of an absent key, read like a given one; or :data:`REQUIRED`, :data:`INHERITED`
        or :data:`ABSENT`.
    sweep : Sweep or None
        How a list of values is read; ``None``: one value.
    one : str or None
        For a key of one value that a list is a mistake for: what the message says was expected.
    owner : callable ``(value, name) -> value`` or None
        The check of the value's owner, after the kind's (its ValueError names the key).
    missing : str or callable returning str
        For a :data:`REQUIRED` key: what the message of its absence says was expected.
    """

    kind: Kind
    default: Any = ABSENT
    sweep: Sweep | None = None
    one: str | None = None
    owner: Callable[[Any, str], Any] | None = None
    missing: str | Callable[[], str] = ""


@dataclass(frozen=True)
class Table(Kind):
    """A table of the keys ``keys`` (in the order they are checked); ``None``: any keys, which
    its owner checks. Other keys are refused, unless ``rest`` reads them (a controller's settings);
    a key of ``renamed`` is refused naming its new name. ``as_written`` keeps each value as the
    file wrote it (once checked) instead of as read."""

    keys: dict[str, Key] | None = None
    rest: Key | None = None
    renamed: dict[str, str] = field(default_factory=dict)
    as_written: bool = False

    def read(self, ck: Checker, key: str, v: Any) -> dict[str, Any]:
        table = ck.table(key, v)
        if self.keys is None:
            return dict(table)
        for old, new in self.renamed.items():
            if old in table:
                ck.refuse(_at(key, old), f"renamed; write {new} = {table[old]!r} instead")
        if self.rest is None:
            ck.unknown(key, table, set(self.keys))
        out = {}
        for name, spec in self.keys.items():
            if name not in table and spec.default is REQUIRED:
                missing = spec.missing if isinstance(spec.missing, str) else spec.missing()
                ck.refuse(_at(key, name), f"missing; expected {missing}")
            if name not in table and (spec.default is INHERITED or spec.default is ABSENT):
                out[name] = None
                continue
            given = table.get(name, spec.default)     # a default is read as a value given
            value = validate(ck, _at(key, name), given, spec)
            out[name] = given if self.as_written else value
        for name in table:
            if name not in self.keys:
                out[name] = validate(ck, _at(key, name), table[name], self.rest)
        return out


@dataclass(frozen=True)
class Tables(Kind):
    """An array of tables (``[[cases]]``), each read as ``table``; ``expected`` says what it is."""

    table: Table
    expected: str
    nonempty: bool = False

    def read(self, ck: Checker, key: str, v: Any) -> list[dict[str, Any]]:
        if not isinstance(v, list) or (self.nonempty and not v):
            ck.fail(key, self.expected, v)
        return [self.table.read(ck, f"{key}[{i}]", item) for i, item in enumerate(v)]


@dataclass(frozen=True)
class Named(Kind):
    """A table of named parameters (``truth = { tau1 = [...] }``): each name one of ``names``
    (``refusal(name)`` says why another is not), each value read as ``value``, by sorted name."""

    names: tuple[str, ...]
    value: Key
    refusal: Callable[[str], str]

    def read(self, ck: Checker, key: str, v: Any) -> dict[str, Any]:
        table = ck.table(key, v)
        for name in table:
            if name not in self.names:
                ck.refuse(_at(key, name), self.refusal(name))
        return {name: validate(ck, _at(key, name), table[name], self.value) for name in sorted(table)}


def validate(ck: Checker, key: str, value: Any, spec: Key) -> Any:
    """``value``, the parsed data at ``key``, read against ``spec``: as the study holds it.

    A sweep is a list of what its kind reads (a value given alone as the list of it, unless
    ``fixed``), none repeated (:meth:`Checker.distinct`, comparing what each value means).
    """
    if spec.sweep is None:
        if spec.one is not None and isinstance(value, list):
            ck.fail(key, spec.one, value)
        out = spec.kind.read(ck, key, value)
    elif spec.sweep.scalar == "fixed" and not isinstance(value, list):
        out = spec.kind.read(ck, key, value)
    else:
        items = value if isinstance(value, list) else [value]
        if not items and spec.sweep.empty is not None:
            ck.fail(key, spec.sweep.empty, value)
        named = isinstance(value, list) or spec.sweep.scalar == "first"
        out = [spec.kind.read(ck, f"{key}[{j}]" if named else key, x) for j, x in enumerate(items)]
        ck.distinct(key, value, out, spec.sweep.why)
    return out if spec.owner is None else ck.owner(key, spec.owner, out, key.rsplit(".", 1)[-1])


# ---- the schema -------------------------------------------------------------------------------
def _controller_names() -> str:
    from ..controllers.registry import available_controllers

    return f"one of {', '.join(sorted(available_controllers()))}"


def _not_a_truth(name: str) -> str:
    why = " (the task, not the physics: a truth keeps the design's)" if name in TASK_PARAMETERS else ""
    return f"not a model parameter a truth may change{why}; expected one of {', '.join(TRUTH_PARAMETERS)}"


def _hardware_key(f: HardwareField) -> Key:
    """A group's key of one hardware field: a value or a list to sweep (the sample rate's default
    is the study's)."""
    if f.name == "sample_rate":
        return Key(Rate(), INHERITED, Sweep(f'a non-empty list of sample rates [Hz] or "{CONTINUOUS}"', scalar="one"))
    absent = ' ("none": the effect absent)' if f.default is None else ""
    return Key(HardwareValue(f), f.default, Sweep(f"a value or a non-empty list of values [{f.unit}]{absent}",
                                                  scalar="one"))


_NUMBERS = Sweep("a non-empty list of numbers")

#: The keys of ``[optimal]``: how the reference optimum J* is computed. Kept as written (they key
#: the optimum's tasks).
OPTIMAL = Table({
    "method": Key(Choice(METHODS), "newton"),
    "tol": Key(Number(gt=0), 5e-8),
    "max_iter": Key(Integer(ge=1, le=MAX_ITER)),
}, as_written=True)

#: The keys of a ``[[controllers]]`` entry; every other key is a setting, checked by the controller.
CONTROLLER = Table({
    "name": Key(String(), REQUIRED, missing=_controller_names),
    "label": Key(String()),                              # default: the name
}, rest=Key(Setting(), sweep=Sweep("a non-empty list (a sweep)", SWEPT, scalar="fixed")))

#: The keys of a ``[[cases]]`` group, in the order they are checked: the physical case, its
#: hardware (one key per field of :data:`gustctl.hardware.FIELDS`), the seeds, the truth, the
#: requirement and the controllers to run.
CASE = Table({
    "label": Key(String()),                              # default: "group N"
    "gust_ratios": Key(Number(), [1.25], _NUMBERS),
    "gust_widths": Key(Number(gt=0), [3.0], _NUMBERS),
    "pitch_axes": Key(Number(), INHERITED, _NUMBERS),    # default: overrides.pitch_axis, or 0.25
    "gusts": Key(String(), ["sine-squared"], Sweep("a non-empty list of strings")),
    **{f.name: _hardware_key(f) for f in HARDWARE_FIELDS},
    "seeds": Key(Integer(ge=0), [0], Sweep("a non-empty list of integers >= 0", SEED)),
    "truth": Key(Named(TRUTH_PARAMETERS, Key(Number(), sweep=_NUMBERS), _not_a_truth), {}),
    "requirement": Key(Table()),                         # as [requirement]; absent: the study's
    "controllers": Key(String(), sweep=Sweep(None, LABEL)),                   # absent: all; []: none
}, renamed={"noise": "noise_cl"})

#: The keys of ``[report]``.
REPORT = Table({"figures": Key(String(), ["lift"], Sweep(None, FIGURE))})

#: The study file: the top-level keys and sections, in the order they are checked.
STUDY = Key(Table({
    "name": Key(String(), REQUIRED, missing="a non-empty string naming the study"),
    "description": Key(String(empty=True), ""),
    "preset": Key(Choice(PRESETS, sort=True), "xu2022"),
    "overrides": Key(Table(), {}),                       # MGKParams fields, checked by the preset
    "steps": Key(Integer(ge=2), 1000, owner=check_steps),
    "sample_rate": Key(Rate(), DEFAULT_SAMPLE_RATE, one=f'one sample rate > 0 [Hz] or "{CONTINUOUS}", the default '
                       "of every group (a list of them goes in a [[cases]] group)"),
    "task_timeout": Key(Numeric("a time limit [s], a number > 0"), owner=check_task_timeout),
    "requirement": Key(Table(), {}),                     # REQUIREMENT_KEYS, read by Requirement
    "optimal": Key(OPTIMAL, {}),
    "controllers": Key(Tables(CONTROLLER, "an array of tables [[controllers]]"), []),
    "cases": Key(Tables(CASE, "one or more [[cases]] tables", nonempty=True), None),
    "report": Key(REPORT, {}),
}))
