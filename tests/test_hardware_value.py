"""The hardware as one value: one table of fields, everything else derived from it, rows grouped by the value."""

from __future__ import annotations

import csv
import re
import subprocess
import sys

import pytest

import gustctl as g
from gustctl.hardware import FIELD_NAMES, FIELDS, Hardware, distinct_labels
from gustctl.report import load_results
from gustctl.report.figures.versus import AXIS_LABELS
from gustctl.report.tables import HARDWARE_HEAD, hardware_rows, score_tables
from gustctl.sensors import Actuator, Sensors
from gustctl.study import StudyError, parse_study, run_study
from gustctl.study import spec as study_spec
from gustctl.study import store


def _non_default(f):
    """A value other than the field's default that its owner accepts (continuous-compatible or not)."""
    return {"sample_rate": 250.0, "u_max": 3.0, "u_rate_max": 40.0, "delay_samples": 2, "actuator_tau": 0.01,
            "noise_cl": 0.01, "noise_theta": 1e-4, "noise_theta_dot": 1e-3}[f.name]


def test_every_field_of_the_table_reaches_every_layer():
    """CLI option, study key, results.csv column, report hardware column, versus axis, label and key."""
    help_text = subprocess.run([sys.executable, "-m", "gustctl", "simulate", "--help"], capture_output=True,
                               text=True, check=True).stdout
    header = store.csv_columns([], [])
    assert [h for h in header if h in FIELD_NAMES] == list(FIELD_NAMES)        # in table order
    assert HARDWARE_HEAD == ["hardware", *(f.heading for f in FIELDS)]
    base = Hardware()
    for f in FIELDS:
        assert f.option in help_text, f.name
        assert f.name in study_spec._CASE_KEYS and f.name in study_spec.VERSUS_AXES
        assert f.name in AXIS_LABELS
        assert set(base.to_dict()) == set(FIELD_NAMES)
        other = base.replace(**{f.name: _non_default(f)})
        assert other.key != base.key and other.label() != base.label(), f.name
        assert Hardware.from_dict(other.to_dict()) == other
        assert Hardware.from_parts(other.sensors(), other.actuator) == other
    # and the dataclass holds exactly the table's fields, in its order
    import dataclasses

    assert tuple(x.name for x in dataclasses.fields(Hardware)) == FIELD_NAMES
    assert {x.name for x in dataclasses.fields(Sensors)} | {x.name for x in dataclasses.fields(Actuator)} \
        >= set(FIELD_NAMES)


@pytest.mark.parametrize("name, bad, words", [("u_rate_max", -1.0, "u_rate_max must be > 0 rad/s^3"),
                                              ("actuator_tau", 0.0, "actuator_tau must be > 0 s"),
                                              ("u_max", 0.0, "u_max must be > 0 rad/s^2"),
                                              ("noise_theta", -1.0, "noise_theta must be >= 0 rad")])
def test_one_validator_refuses_a_value_in_the_value_the_study_and_the_cli(name, bad, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        Hardware(**{name: bad})
    with pytest.raises(StudyError, match=re.escape(f"cases[0].{name}: {words}")):
        parse_study({"name": "x", "cases": [{name: bad}]}, source="mem")
    run = subprocess.run([sys.executable, "-m", "gustctl", "simulate", "--controller", "proportional",
                          "--" + name.replace("_", "-"), str(bad)], capture_output=True, text=True)
    assert run.returncode == 2 and words.removeprefix(f"{name} ") in run.stderr


def test_labels_carry_the_digits_that_tell_rigs_apart():
    a, b = Hardware(sample_rate=1000.0001), Hardware(sample_rate=1000.0002)
    assert a.label() == b.label() == "1000 Hz, noise-free" and a.key != b.key
    labels = distinct_labels([a, b, Hardware()])
    assert labels[a.key] == "1000.0001 Hz, noise-free" and labels[b.key] == "1000.0002 Hz, noise-free"
    assert labels[Hardware().key] == "1000 Hz, noise-free"
    with pytest.raises(ValueError, match="actuator_tau = 0.02 needs a sample rate"):
        Hardware(sample_rate="continuous", actuator_tau=0.02)


@pytest.mark.parametrize("rates", [[1234.0, 1235.0], [1000.0001, 1000.0002]])
def test_two_rigs_that_differ_in_the_fourth_digit_stay_two_groups(tmp_path, rates):
    study = parse_study({"name": "rigs", "steps": 100, "controllers": [{"name": "proportional", "label": "P"}],
                         "cases": [{"gust_ratios": [0.5], "sample_rate": rates}]}, source="mem")
    out = tmp_path / "out"
    assert run_study(study, out, jobs=1, progress=False).ok
    results = load_results(out)
    tables = [t for t in score_tables(results) if t.ranked or any(r["controller"] == "P" for r in t.rows)]
    assert len(tables) == 2 and len({t.hardware for t in tables}) == 2
    assert len(hardware_rows(results)) == 2
    keys = {r["hardware_key"] for r in results.rows if r["controller"] == "P"}
    assert len(keys) == 2 and len(results.frontiers) == 2
    with open(out / "results.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["controller"] == "P"]
    assert sorted(float(r["sample_rate"]) for r in rows) == rates and len({r["hardware"] for r in rows}) == 2


def test_a_study_with_every_actuator_effect_scores_each_run_against_its_own_yardstick(tmp_path):
    """Lag, rate limit, bound and delay in one study: the yardstick takes the constraints (not the
    delay: a relaxation), every run that meets the requirement has gap >= 1, commands meet the limits."""
    study = parse_study({"name": "effects", "steps": 150, "sample_rate": 200.0,
                         "requirement": {"terminal_tol": "free"},
                         "controllers": [{"name": "proportional", "label": "P"}, {"name": "lqr", "label": "LQR"}],
                         "cases": [{"gust_ratios": [0.5], "u_max": 1.5, "u_rate_max": [8.0, 30.0],
                                    "delay_samples": 1, "actuator_tau": [0.02]}]}, source="mem")
    out = tmp_path / "out"
    res = run_study(study, out, jobs=1, progress=False)
    assert res.ok, res.failures
    fed = [r for r in res.rows if r["controller"] in ("P", "LQR")]
    assert len(fed) == 4 and {r["u_rate_max"] for r in fed} == {8.0, 30.0}
    for r in fed:
        assert r["meets_requirement"] and r["gap"] >= 1.0
        assert r["peak_u"] <= 1.5 * (1 + 1e-12)
    opt = [r for r in res.rows if r["controller"] == "optimal"]
    assert {r["u_rate_max"] for r in opt} == {8.0, 30.0}
    tight = next(r for r in opt if r["u_rate_max"] == 8.0)["cost"]
    loose = next(r for r in opt if r["u_rate_max"] == 30.0)["cost"]
    assert tight >= loose                      # a tighter rate limit never lowers the yardstick


def test_the_cli_takes_every_actuator_effect(tmp_path):
    path = tmp_path / "t.json"
    run = subprocess.run([sys.executable, "-m", "gustctl", "simulate", "--controller", "lqr", "--steps", "200",
                          "--sample-rate", "200", "--u-max", "2", "--u-rate-max", "30", "--delay-samples", "1",
                          "--actuator-tau", "0.02", "--json", str(path)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    import json

    d = json.loads(path.read_text())
    assert d["meta"]["actuator"] == {**d["meta"]["actuator"], "u_max": 2.0, "u_rate_max": 30.0, "delay_samples": 1,
                                     "actuator_tau": 0.02}
    assert "a" in d and "u_samples" in d
    assert g.Hardware(actuator_tau=0.02).label() == "1000 Hz, lag 0.02 s, noise-free"
