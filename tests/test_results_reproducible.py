"""Issue #32, fourth layer: a study's results are a function of the study file and the code alone
(the machine's timing lives in timing.csv and results.json's run section), load_results reads back
what gustctl wrote and what a spreadsheet saved, and a file that cannot be written or locked is
named in the one line that refuses it."""

import csv
import errno
import io
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import gustctl as g
from gustctl import fileio
from gustctl.cli import main
from gustctl.fileio import OutputPathError, write_text_atomic
from gustctl.study import load_study, parse_study, run_study, store
from gustctl.study.scoring import TIMING_METRICS

#: Two seeds of noisy sensors, so that every feedback row is a mean over runs with their own timing.
STUDY = """
name = "repro"
steps = 100
sample_rate = 100.0

[[controllers]]
name = "proportional"
label = "P"
gain = 10.0

[[controllers]]
name = "lqr"
label = "LQR"

[[cases]]
gust_ratios = [0.5]
seeds = [0, 1]
noise_cl = 0.01
"""
#: What a run writes as its results, beside the machine's timing.csv, the lock and the cache.
RESULT_FILES = ("gustctl-results", "study.toml", "results.json", "results.csv")


@pytest.fixture
def study(tmp_path):
    path = tmp_path / "repro.toml"
    path.write_text(textwrap.dedent(STUDY))
    return load_study(path)


def _without_run(folder: Path) -> dict:
    data = json.loads((folder / "results.json").read_text())
    del data["run"]
    return data


def _assert_same_results(a: Path, b: Path) -> None:
    """Every result file byte for byte alike, results.json alike outside its run section."""
    assert sorted(os.listdir(a)) == sorted(os.listdir(b))
    for name in RESULT_FILES:
        if name != "results.json":
            assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert _without_run(a) == _without_run(b)


def test_clean_pooled_resumed_and_cached_runs_write_the_same_results(study, tmp_path):
    clean = run_study(study, tmp_path / "clean", jobs=1, progress=False)
    pooled = run_study(study, tmp_path / "pooled", jobs=2, progress=False)
    assert clean.ok and pooled.ok and clean.computed == pooled.computed > 0
    # Resumed: as after SIGKILL, half the cache is gone and is computed again, the rest is reused.
    resumed = tmp_path / "resumed"
    shutil.copytree(tmp_path / "pooled", resumed)                # a run of its own, already finished
    stored = sorted((resumed / "trajectories").glob("*.json"))
    for path in stored[::2]:
        path.unlink()
    again = run_study(study, resumed, jobs=1, progress=False)
    assert again.computed == len(stored[::2]) and again.cached == len(stored) - len(stored[::2])
    cached = run_study(study, tmp_path / "clean", jobs=1, progress=False)     # as a run that waited on the lock
    assert cached.computed == 0
    for other in ("pooled", "resumed"):
        _assert_same_results(tmp_path / "clean", tmp_path / other)
    # The timing is the machine's (it differs between the runs): nowhere but in timing.csv and run.
    data = json.loads((tmp_path / "clean" / "results.json").read_text())
    header = (tmp_path / "clean" / "results.csv").read_text().splitlines()[0].split(",")
    assert not [k for k in TIMING_METRICS if k in header or k + "_std" in header]
    assert not [k for k in TIMING_METRICS if k in data["metrics"] or any(k in r for r in data["rows"])]
    timing = data["run"]["timing"]
    assert len(data["run"]["load_average"]["start"]) == len(data["run"]["load_average"]["end"]) == 3
    assert timing["file"] == "timing.csv" and list(timing["metrics"]) == list(TIMING_METRICS)
    feedback = [r for r in data["rows"] if r["controller"] in ("P", "LQR")]
    keys = {k for r in feedback for k in r["trajectories"]}
    assert len(keys) == 4 and set(timing["runs"]) == keys
    assert all(t["command_median_s"] > 0 and t["samples"] > 0 for t in timing["runs"].values())
    with open(tmp_path / "clean" / "timing.csv", newline="") as fh:
        lines = list(csv.DictReader(fh))
    assert list(lines[0]) == [*store.id_columns(), *(c for k in TIMING_METRICS for c in (k, k + "_std"))]
    assert [(x["case"], x["hardware"], x["controller"]) for x in lines] == \
        [(r["case"], r["hardware"], r["controller"]) for r in data["rows"]]
    for line, row in zip(lines, cached.timing):                # StudyResult.timing: the same, per row
        for k in TIMING_METRICS:
            assert float(line[k]) == row[k] or math.isnan(float(line[k])) and math.isnan(row[k]), (k, line, row)
    p = next(x for x in lines if x["controller"] == "P")
    p_runs = [timing["runs"][k] for r in feedback if r["controller"] == "P" for k in r["trajectories"]]
    assert float(p["command_median_s"]) == pytest.approx(sum(t["command_median_s"] for t in p_runs) / 2)


@pytest.mark.slow
def test_a_dask_run_writes_the_same_results(study, tmp_path):
    pytest.importorskip("distributed")
    run_study(study, tmp_path / "serial", jobs=1, progress=False)
    run_study(study, tmp_path / "dask", jobs=2, executor="dask", progress=False)
    _assert_same_results(tmp_path / "serial", tmp_path / "dask")


def test_load_results_adds_the_timing_and_the_report_reads_it_without_trajectories(study, tmp_path):
    pd = pytest.importorskip("pandas")
    out = tmp_path / "out"
    res = run_study(study, out, jobs=1, progress=False)
    plain, timed = g.load_results(out), g.load_results(out, timing=True)
    assert not [k for k in TIMING_METRICS if k in plain.columns]
    extra = [c for k in TIMING_METRICS for c in (k, k + "_std")]
    assert list(timed.columns) == [*list(plain.columns)[:-1], *extra, "status"]
    pd.testing.assert_frame_equal(timed.drop(columns=extra), plain)
    assert timed.attrs["units"]["command_median_s"] == "s" and "deadline_misses" in timed.attrs["descriptions"]
    for i, row in enumerate(res.timing):
        assert timed["command_median_s"].iloc[i] == pytest.approx(row["command_median_s"], rel=1e-15, nan_ok=True)
    # The report's timing figure: from results.json's run section, with no trajectory left to read.
    from gustctl.report import load_results
    from gustctl.report.figures import FigureContext
    from gustctl.report.figures.timing import controller_timing

    shutil.rmtree(out / "trajectories")
    notes = []
    found = controller_timing(FigureContext(load_results(out)), notes)
    assert set(found) == {"P", "LQR"} and notes == []
    for ct in found.values():
        assert ct.runs == 2 and ct.periods == {0.01} and len(ct.medians) == 2 and ct.real_time is not None


def test_labels_read_back_as_written_and_a_spreadsheet_copy_reads_the_same(tmp_path):
    pd = pytest.importorskip("pandas")
    labels = ["-P", "=P", "'=P", "'P"]          # guarded, guarded, a quote before a formula, a plain quote
    spec = {"name": "guard", "steps": 100, "sample_rate": 100.0,
            "controllers": [{"name": "proportional", "label": lab, "gain": 10.0 + i} for i, lab in enumerate(labels)],
            "cases": [{"gust_ratios": [0.5]}]}
    out = tmp_path / "out"
    assert run_study(parse_study(spec, source="mem"), out, jobs=1, progress=False).ok
    with open(out / "results.csv", newline="") as fh:
        written = [r["controller"] for r in csv.DictReader(fh)][2:]
    assert written == ["'-P", "'=P", "''=P", "'P"]            # what a spreadsheet shows as text
    df, timed = g.load_results(out), g.load_results(out, timing=True)
    assert list(df.controller)[2:] == list(timed.controller)[2:] == labels
    assert list(df[df.controller == "-P"].spec) == ["proportional:gain=10.0"]
    assert timed[timed.controller == "=P"].command_median_s.iloc[0] > 0       # matched on the label as written
    # A spreadsheet saves it again: a byte-order mark and CRLF line ends.
    text = (out / "results.csv").read_text(encoding="utf-8")
    (out / "results.csv").write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode("utf-8"))
    again = g.load_results(out)
    assert again.columns[0] == "group"
    pd.testing.assert_frame_equal(again, df)
    pd.testing.assert_frame_equal(g.load_results(out, timing=True), timed)


def test_a_lock_that_is_a_folder_is_one_line_naming_it(tmp_path):
    (tmp_path / "repro.toml").write_text(textwrap.dedent(STUDY))
    out = store.prepare_folder(tmp_path / "out")
    (out / ".lock").mkdir()
    env = {k: v for k, v in os.environ.items() if k != "GUSTCTL_DEBUG"}
    proc = subprocess.run([sys.executable, "-m", "gustctl", "run", str(tmp_path / "repro.toml"), "--out", str(out),
                           "--no-report", "--no-progress", "--jobs", "1"], env=env, capture_output=True, text=True,
                          timeout=120)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert err[0] == f"gustctl run: error: {out / '.lock'}: is a folder, not gustctl's lock file; remove it"
    assert (out / ".lock").is_dir() and not (out / "results.json").exists()        # nothing touched


def test_a_lock_that_is_a_fifo_is_refused_without_waiting(tmp_path):
    out = store.prepare_folder(tmp_path / "out")
    os.mkfifo(out / ".lock")
    with pytest.raises(OutputPathError, match=r"/out/\.lock: is a FIFO, not gustctl's lock file; remove it$"):
        with store.locked(out):
            pass


class _FullDisk(io.StringIO):
    def write(self, text):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _fill_disk_on(monkeypatch, name: str) -> None:
    """Writing the file ``name`` (through its temporary file) fails as on a full disk."""
    def fake_open(file, mode="r", *args, **kwargs):
        if "w" in mode and Path(file).name.startswith(f".{name}."):
            return _FullDisk()
        return open(file, mode, *args, **kwargs)

    monkeypatch.setattr(fileio, "open", fake_open, raising=False)


def test_a_full_disk_names_the_file(tmp_path, monkeypatch):
    _fill_disk_on(monkeypatch, "notes.txt")
    (tmp_path / "notes.txt").write_text("old")
    with pytest.raises(OutputPathError) as info:
        write_text_atomic(tmp_path / "notes.txt", "new")
    assert str(info.value) == f"no space left on device writing {tmp_path / 'notes.txt'}"
    assert os.listdir(tmp_path) == ["notes.txt"] and (tmp_path / "notes.txt").read_text() == "old"


def test_a_full_disk_during_a_run_is_one_line_naming_the_file(tmp_path, monkeypatch, capsys):
    (tmp_path / "repro.toml").write_text(textwrap.dedent(STUDY))
    out = tmp_path / "out"
    _fill_disk_on(monkeypatch, "results.csv")
    args = ["run", str(tmp_path / "repro.toml"), "--out", str(out), "--no-report", "--no-progress", "--jobs", "1"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"gustctl run: error: no space left on device writing {out / 'results.csv'}"]
    assert not [n for n in os.listdir(out) if n.endswith(".tmp")] and not (out / "results.csv").exists()
