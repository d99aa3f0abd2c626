"""gustctl.load_results: results.csv as a typed pandas DataFrame, equal to the file cell by cell."""

import csv
import math
import sys

import pytest

import gustctl as g
from gustctl.study import parse_study, run_study

pd = pytest.importorskip("pandas")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    study = parse_study({"name": "frame", "steps": 100, "sample_rate": 500.0,
                         "controllers": [{"name": "proportional", "label": "P", "gain": [10.0, 500.0]}],
                         "cases": [{"gust_ratios": [0.5], "u_max": [2.0]},
                                   {"label": "cont", "gust_ratios": [0.5], "sample_rate": "continuous",
                                    "truth": {"tau1": [0.4]}, "noise_cl": 0.0}]},
                        source="mem")
    out = tmp_path_factory.mktemp("frame") / "out"
    assert run_study(study, out, jobs=1, progress=False).ok
    return out


def test_columns_are_typed(folder):
    df = g.load_results(folder)
    assert str(df["controller"].dtype) == "string" and str(df["hardware"].dtype) == "string"
    assert df["gust_ratio"].dtype == "float64" and df["cost"].dtype == "float64"
    assert df["cost_std"].dtype == "float64" and df["truth_tau1"].dtype == "float64"
    assert str(df["delay_samples"].dtype) == "Int64" and str(df["n_seeds"].dtype) == "Int64"
    assert str(df["meets_requirement"].dtype) == "boolean"
    p500 = df[df.controller == "P gain=500"].set_index("group")["sample_rate"]
    assert math.isnan(p500["cont"]) and set(p500.drop("cont")) == {500.0}      # NaN: continuous feedback
    assert set(df.loc[df.controller.str.startswith("P"), "u_max"].dropna()) == {2.0}
    assert df.attrs["study"] == "frame" and df.attrs["units"]["cost"] == "s"


def test_load_results_matches_results_csv(folder):
    df = g.load_results(folder)
    with (folder / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(df.columns) == list(rows[0]) and len(df) == len(rows)
    for i, row in enumerate(rows):
        for k, text in row.items():
            v = df.iloc[i][k]
            if k == "sample_rate" and text == "continuous" or k == "u_max" and text == "":
                assert math.isnan(v), (k, text, v)
            elif isinstance(v, str):
                assert v == text
            elif isinstance(v, (bool,)) or str(df[k].dtype) == "boolean":
                assert pd.isna(v) if text == "" else v == (text == "True"), (k, text, v)   # empty: not judged
            elif text in ("", "nan"):
                assert pd.isna(v)
            else:
                assert float(v) == pytest.approx(float(text), rel=1e-15, abs=0), (k, text, v)


def test_without_pandas_the_message_says_how_to_install(folder, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match=r'pip install "gustctl\[pandas\]"'):
        g.load_results(folder)
