"""The study file's schema and its validator, the limits of a file's structure, and the grid expansion.

The shipped studies parse to what they parsed to before the schema (``tests/data/study_snapshots.json``,
written by ``python tests/test_study_schema.py`` from the loader as it was): a change of the
expansion (an order, a default, a label, a type) fails here. Regenerate it only for a change of
the studies or of the expansion that is meant.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import pytest

from gustctl.hardware import FIELD_NAMES
from gustctl.params import TRUTH_PARAMETERS
from gustctl.study import StudyError, load_study, parse_study
from gustctl.study import expand, spec
from gustctl.study.schema import (CASE, REQUIRED, STUDY, Checker, Choice, Integer, Key, Named, Number, Rate, String,
                                  Sweep, Table, validate)
from gustctl.study.source import MAX_KEY_PARTS, MAX_NESTING, check_limits

ROOT = Path(__file__).resolve().parents[1]
SNAPSHOTS = ROOT / "tests" / "data" / "study_snapshots.json"
SHIPPED = sorted(p.stem for p in (ROOT / "studies").glob("*.toml"))


def snapshot(study) -> dict:
    """Everything a parsed study holds but its raw TOML and text: the top-level values, the
    requirement, the figures, every controller and every case (hardware, truth, requirement, id)."""
    top = {k: getattr(study, k) for k in ("name", "description", "preset", "overrides", "steps", "sample_rate",
                                          "optimal", "task_bound", "task_timeout", "truth_parameters", "figures")}
    return {**top, "requirement": dataclasses.asdict(study.requirement),
            "controllers": [{**dataclasses.asdict(c), "spec": c.spec} for c in study.controllers],
            "cases": [{**dataclasses.asdict(c), "case_id": c.case_id, "realised_gust": c.realised_gust,
                       "hardware_label": study.hardware_label(c.hardware)} for c in study.cases]}


def _text(value) -> str:
    """The snapshot as JSON text: ``1`` and ``1.0`` differ, as do a tuple's order and a key's."""
    return json.dumps(value, sort_keys=True, indent=1)


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_study_parses_as_it_did(name):
    expected = json.loads(SNAPSHOTS.read_text())
    assert set(expected) == set(SHIPPED), "a study was added or removed: regenerate the snapshots"
    got = snapshot(load_study(ROOT / "studies" / f"{name}.toml"))
    assert _text(json.loads(_text(got))) == _text(expected[name])


# ---- the schema and its validator ---------------------------------------------------------------
def _read(schema_key: Key, value, key: str = "k"):
    return validate(Checker("mem.toml"), key, value, schema_key)


def _refusal(schema_key: Key, value, key: str = "k") -> str:
    with pytest.raises(StudyError) as err:
        _read(schema_key, value, key)
    return str(err.value)


def test_the_schema_lists_every_key_of_a_group_and_of_the_study():
    assert set(CASE.keys) == {"label", "gust_ratios", "gust_widths", "pitch_axes", "gusts", "seeds", "truth",
                              "requirement", "controllers", *FIELD_NAMES}
    assert spec._CASE_KEYS == set(CASE.keys)
    assert list(STUDY.kind.keys) == ["name", "description", "preset", "overrides", "steps", "sample_rate",
                                     "task_timeout", "requirement", "optimal", "controllers", "cases", "report"]


NUMBERS = Key(Number(gt=0), [3.0], Sweep("a non-empty list of numbers"))


@pytest.mark.parametrize("schema_key, value, read", [
    (NUMBERS, 2, [2.0]),                                            # a value alone is the list of it
    (NUMBERS, [1, 2.5], [1.0, 2.5]),
    (Key(Rate()), " Continuous ", "continuous"),
    (Key(Rate()), 200, 200.0),
    (Key(Choice(("b", "a"))), "a", "a"),
    (Key(String(), sweep=Sweep(None)), [], []),                     # [] allowed: none
    (Key(Integer(ge=1), sweep=Sweep("a non-empty list of integers >= 1", scalar="fixed")), 3, 3),
    (Key(Table({"a": Key(Number(), 1.5), "b": Key(Number())})), {}, {"a": 1.5, "b": None}),
    (Key(Table({"a": Key(Number(), 1)}, as_written=True)), {}, {"a": 1}),
    (Key(Named(("x", "y"), Key(Number(), sweep=Sweep("numbers")), str)), {"y": 1, "x": [2, 3]},
     {"x": [2.0, 3.0], "y": [1.0]}),
])
def test_the_validator_reads_each_kind(schema_key, value, read):
    assert _text(_read(schema_key, value)) == _text(read)          # as JSON: 2 and 2.0 differ


@pytest.mark.parametrize("schema_key, value, message", [
    (NUMBERS, 0, "k[0]: expected a number > 0, got 0"),
    (NUMBERS, [], "k: expected a non-empty list of numbers, got []"),
    (NUMBERS, [1, "a"], "k[1]: expected a finite number, got 'a'"),
    (NUMBERS, [2, 2.0], "k[1]: 2.0 is repeated (the same as k[0], 2: each value is one grid point; a repeat "
                        "would be counted twice)"),
    (Key(Number(), sweep=Sweep("x", scalar="one")), True, "k: expected a finite number, got True"),
    (Key(Integer(ge=1, le=10)), 11, "k: k must be an integer >= 1 and <= 10, got 11"),
    (Key(Integer(ge=2)), 1.0, "k: expected an integer >= 2, got 1.0"),
    (Key(Choice(("b", "a"), sort=True)), "c", "k: expected one of a, b, got 'c'"),
    (Key(Rate(), one="one rate"), [1.0], "k: expected one rate, got [1.0]"),
    (Key(Rate()), 0, 'k: expected a sample rate > 0 [Hz] or "continuous", got 0'),
    (Key(String(empty=True)), 1, "k: expected a string, got 1"),
    (Key(Table({"a": Key(String(), missing="a word")})), {"b": 1}, "k.b: unknown key; expected one of a"),
    (Key(Table({"a": Key(String(), REQUIRED, missing="a word")})), {}, "k.a: missing; expected a word"),
    (Key(Table({"a": Key(String())}, renamed={"old": "a"})), {"old": "x"}, "k.old: renamed; write a = 'x' instead"),
    (Key(Named(("x",), Key(Number()), lambda n: f"no {n}")), {"z": 1}, "k.z: no z"),
])
def test_the_validator_refuses_naming_the_file_the_key_and_what_was_expected(schema_key, value, message):
    assert _refusal(schema_key, value) == f"mem.toml: {message}"


def test_a_new_key_of_a_group_is_one_entry_in_the_schema():
    """The keys of the next issue, ``samples = N`` and ``uncertainty = { PARAM = { uniform = [LO, HI] } }``:
    an entry each, read and refused like every other key, with nothing else to change."""
    interval = Key(Table({"uniform": Key(Number(), REQUIRED, Sweep("[LO, HI]"), missing="[LO, HI]")}))
    group = Table({**CASE.keys, "samples": Key(Integer(ge=1), 1),
                   "uncertainty": Key(Named(TRUTH_PARAMETERS, interval, lambda n: "not a model parameter"), {})},
                  renamed=CASE.renamed)
    read = _read(Key(group), {"uncertainty": {"tau1": {"uniform": [0.3, 0.4]}}, "samples": 8}, "cases[0]")
    assert read["samples"] == 8 and read["uncertainty"] == {"tau1": {"uniform": [0.3, 0.4]}}
    assert read["gust_ratios"] == [1.25] and read["sample_rate"] is None        # the study's, filled in by its use
    assert _refusal(Key(group), {"samples": 0}, "cases[0]") == \
        "mem.toml: cases[0].samples: expected an integer >= 1, got 0"
    assert _refusal(Key(group), {"uncertainty": {"tau1": {"uniform": [0.3, 0.3]}}}, "cases[0]").startswith(
        "mem.toml: cases[0].uncertainty.tau1.uniform[1]: 0.3 is repeated")
    assert _refusal(Key(group), {"uncertainty": {"tau1": {}}}, "cases[0]") == \
        "mem.toml: cases[0].uncertainty.tau1.uniform: missing; expected [LO, HI]"


def test_a_study_given_as_a_dict_is_not_changed_by_reading_it():
    raw = {"name": "x", "steps": 100, "overrides": {"pitch_axis": 0.5}, "cases": [{"gust_ratios": 0.5}]}
    kept = json.loads(json.dumps(raw))
    study = parse_study(raw, source="mem")
    assert raw == kept and study.raw is raw and study.overrides == {} and study.cases[0].pitch_axis == 0.5


def test_a_huge_grid_is_refused_before_any_case_is_built(monkeypatch):
    built = []
    real = expand.StudyCase
    monkeypatch.setattr(expand, "StudyCase", lambda *a, **k: built.append(1) or real(*a, **k))
    raw = {"name": "huge", "cases": [{"gust_ratios": [0.1 + i / 1000 for i in range(1000)],
                                      "gust_widths": [1.0 + i for i in range(60)], "seeds": [0, 1]}]}
    with pytest.raises(StudyError, match="up to 120000 tasks, above the limit of 20000"):
        parse_study(raw)
    assert built == []
    assert len(parse_study({"name": "small", "steps": 100, "cases": [{"gust_ratios": [0.5, 1.0]}]}).cases) == 2
    assert built == [1, 1]


# ---- the limits of a study file's structure -------------------------------------------------------
def _nested(depth: int, make) -> dict:
    value = 1
    for _ in range(depth):
        value = make(value)
    return {"x": value}


@pytest.mark.parametrize("make, limit, words", [
    (lambda v: [v], MAX_NESTING, "arrays or tables nested more than 16 deep"),
    (lambda v: [{"a": v}], MAX_NESTING // 2, "arrays or tables nested more than 16 deep"),   # two levels each
    (lambda v: {"a": v}, MAX_KEY_PARTS - 1, "a key with more than 16 dotted parts"),     # x.a.a...: the key's parts
], ids=["arrays", "arrays of tables", "tables"])
def test_the_parsed_structure_is_limited_in_depth_without_recursion(make, limit, words):
    check_limits(_nested(limit, make), "s.toml")
    for depth in (limit + 1, 100_000):
        with pytest.raises(StudyError, match=f"^s.toml: {words}"):
            check_limits(_nested(depth, make), "s.toml")


def _load(tmp_path, text: str) -> str:
    path = tmp_path / "s.toml"
    path.write_text('name = "x"\nsteps = 100\n' + text + "\n[[cases]]\n")
    try:
        load_study(path)
    except StudyError as exc:
        return str(exc).removeprefix(f"{path}: ")
    return "loaded"


@pytest.mark.parametrize("text, words", [pytest.param(text, words, id=f"{text[:12]}...{len(text)}") for text, words in [
    ("a = " + "[" * 16 + "]" * 16, "a: unknown key"),                  # parsed, refused by the schema
    ("a = " + "[" * 17 + "]" * 17, "arrays or tables nested more than 16 deep"),
    ("a = " + "[" * 100_000 + "]" * 100_000, "arrays or tables nested more than 16 deep"),
    ("a = " + "{a = " * 100_000 + "1" + "}" * 100_000, "arrays or tables nested more than 16 deep"),
    ("a = " + "[1, " * 100_000 + "]" * 100_000, "arrays or tables nested more than 16 deep"),
    ("a = " + '[ "]", ' * 3000 + "]" * 3000, "arrays or tables nested more than 16 deep"),  # past the guard
    (".".join(["a"] * 16) + " = 1", "a: unknown key"),
    (".".join(["a"] * 17) + " = 1", "a key with more than 16 dotted parts"),
    ("[" + ".".join(["a"] * 17) + "]", "a key with more than 16 dotted parts"),
    (".".join(['"a.b"'] * 40_000) + " = 1", "a key with more than 16 dotted parts"),
    (" . ".join(["a"] * 40_000) + " = 1", "a key with more than 16 dotted parts"),
    ('description = "' + "[" * 40 + "." * 100 + '"', "loaded"),        # a string's brackets are no nesting
    ("x = [" + ", ".join(["0.5"] * 1000) + "]", "x: unknown key"),       # nor a number's decimal point a part
]])
def test_study_files_are_limited_in_nesting_and_key_parts_at_once(tmp_path, text, words):
    t0 = time.perf_counter()
    assert _load(tmp_path, text).startswith(words)
    assert time.perf_counter() - t0 < 2.0


def _write_snapshots() -> None:
    SNAPSHOTS.parent.mkdir(exist_ok=True)
    data = {name: json.loads(_text(snapshot(load_study(ROOT / "studies" / f"{name}.toml")))) for name in SHIPPED}
    SNAPSHOTS.write_text(_text(data) + "\n")
    print(f"wrote {SNAPSHOTS} ({len(data)} studies)")


if __name__ == "__main__":
    sys.exit(_write_snapshots())
