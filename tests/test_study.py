"""Study files, scoring, the results folder, failures, resume, executors, and faults injected into them."""

import json
import math
import re
import os
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

import gustctl as g
from gustctl.cli import main
from gustctl.controllers.base import Controller
from gustctl.controllers import registry
from gustctl.study import StudyError, find_study, load_study, parse_study, run_study, score, shipped_studies
from gustctl.study.scoring import BoundBelowRun
from gustctl.study import runner as runner_mod
from gustctl.study import store

SMALL = """
name = "small"
steps = 200
sample_rate = 100.0                 # few samples: a quick matched bound

[[controllers]]
name = "proportional"
label = "P"
gain = [10.0, 500.0]

[[cases]]
label = "grid"
gust_ratios = [0.5, 1.0]
gust_widths = [3.0]
"""


def write(tmp_path, text, name="study.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.fixture
def small(tmp_path):
    return load_study(write(tmp_path, SMALL))


def test_shipped_studies_load_by_name():
    shipped = shipped_studies()
    assert {"paper", "gain_sweep", "pitch_axis", "noise"} <= set(shipped)
    for name, resource in shipped.items():
        study = load_study(resource)
        assert study.cases and study.name and study.text
        assert find_study(name).name == study.name == find_study(name + ".toml").name
    with pytest.raises(StudyError, match="no shipped study of that name; shipped: actuator, gain_sweep, noise"):
        find_study("papr")


def test_a_folder_named_like_a_study_does_not_hide_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").mkdir()                          # e.g. a results folder left from a run
    assert find_study("paper").name == "paper"
    (tmp_path / "paper.toml").write_text('name = "mine"\n[[cases]]\ngust_ratios = [0.5]\ngust_widths = [1.0]\n')
    assert find_study("paper.toml").name == "mine"          # a file of that name wins


def test_sweep_and_grid_expand(small):
    assert [c.label for c in small.controllers] == ["P gain=10", "P gain=500"]
    assert len(small.cases) == 2
    assert small.cases[0].controllers == ("P gain=10", "P gain=500")


@pytest.mark.parametrize("body, words", [
    ("steps = 100\n[[cases]]\n", "name: missing"),
    ('name = "x"\n', "cases: expected one or more"),
    ('name = "x"\n[[cases]]\ngust_ratios = "a"\n', "cases[0].gust_ratios[0]: expected a finite number, got 'a'"),
    ('name = "x"\n[[cases]]\ngust_widths = [0]\n', "cases[0].gust_widths[0]: expected a number > 0"),
    ('name = "x"\n[[cases]]\ngusts = ["square"]\n', "cases[0].gusts[0]: expected a gust profile with options (unknown gust profile"),
    ('name = "x"\n[[cases]]\nwidth = [1]\n', "cases[0].width: unknown key"),
    ('name = "x"\n[[controllers]]\nname = "warp"\n[[cases]]\n', "controllers[0].name: expected a registered"),
    ('name = "x"\n[[controllers]]\nname = "proportional"\ngian = 3\n[[cases]]\n',
     "controllers[0].gian: unknown setting"),
    ('name = "x"\nsteps = 1\n[[cases]]\n', "steps: expected an integer >= 2"),
    ('name = "x"\n[optimal]\nmethod = "magic"\n[[cases]]\n', "optimal.method"),
    ('name = "x"\n[overrides]\ntau1 = -1\n[[cases]]\n', "overrides: tau1 must be > 0"),
    ('name = "x"\n[[cases]]\ncontrollers = ["Q"]\n', "cases[0].controllers[0]"),
    ('name = "x"\n[report]\nfigures = ["pie"]\n[[cases]]\n', "report.figures[0]"),
    ('name = "x"\n[[cases]\n', "not valid TOML"),
    ('name = "x"\n[[cases]]\nnoise = [0.01]\n', "cases[0].noise: renamed; write noise_cl = [0.01] instead"),
    ('name = "x"\n[overrides]\npitch_axis = "a"\n[[cases]]\n', "overrides: pitch_axis must be a finite number"),
    ('name = "x"\n[[cases]]\ngust_ratios = [0.1, 0.2, 0.3]\ngust_widths = [1, 2, 3, 4]\n'
     'pitch_axes = [0, 0.1, 0.2, 0.3, 0.4]\nseeds = [0]\n',
     "up to 120 tasks, above the limit of 100; shrink the grid or raise the limit (gustctl run --max-tasks N)"),
])
def test_validation_names_file_key_and_expectation(tmp_path, body, words):
    path = write(tmp_path, body, "bad.toml")
    with pytest.raises(StudyError) as err:
        load_study(path, max_tasks=100)
    assert str(path) in str(err.value)
    assert words in str(err.value)


def test_missing_or_binary_file_is_a_study_error(tmp_path):
    with pytest.raises(StudyError, match="cannot read"):
        load_study(tmp_path / "nope.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(StudyError, match="not a text \\(UTF-8\\) study file"):
        load_study(binary)


def test_huge_grid_is_refused_before_it_is_expanded():
    raw = {"name": "huge", "controllers": [{"name": "proportional", "gain": [1.0, 2.0, 3.0]}],
           "cases": [{"gust_ratios": [0.1 + i / 1000 for i in range(1000)], "gust_widths": [1.0 + i for i in range(60)],
                      "noise_cl": [0.0, 0.01, 0.02], "seeds": [0, 1]}]}
    t0 = time.perf_counter()
    with pytest.raises(StudyError, match="up to 2400000 tasks, above the limit of 20000"):
        parse_study(raw)
    assert time.perf_counter() - t0 < 0.5


def test_pitch_axis_override_is_the_default_of_pitch_axes(tmp_path):
    study = parse_study({"name": "x", "steps": 100, "overrides": {"pitch_axis": 0.5, "tau1": 0.4},
                         "cases": [{"gust_ratios": [0.5]}, {"gust_ratios": [0.5], "pitch_axes": [0.0]}]},
                        source="mem")
    assert [c.pitch_axis for c in study.cases] == [0.5, 0.0]
    assert study.overrides == {"tau1": 0.4}
    res = run_study(study, tmp_path / "out", jobs=1)
    assert {r["pitch_axis"] for r in res.rows} == {0.5, 0.0}
    for r in res.rows:                              # what the rows say is what was computed
        traj = store.read_trajectory(tmp_path / "out", r["trajectories"][0])
        assert traj.meta["task"]["pitch_axis_chords"] == r["pitch_axis"]
        assert traj.meta["task"]["overrides"] == {"tau1": 0.4}
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert data["study"]["overrides"] == {"tau1": 0.4}


def test_score_metrics_against_closed_forms():
    from gustctl.optimal import solve_optimal
    from gustctl.requirement import Requirement
    plant = g.Plant(g.xu2022(), g.SineSquaredGust(0.5, 0.3))
    grid = g.time_grid(plant, 200)
    base = g.simulate(plant, grid=grid)
    opt = solve_optimal(plant, grid).trajectory
    req = Requirement()
    s = score(base, opt, base, req)
    assert s["efficiency"] == 0.0 and s["cost_ratio_paper"] == pytest.approx(base.cost / opt.cost)
    assert s["suppression_db"] == 0.0 and math.isnan(s["gap"]) and math.isnan(s["end_state_bound"])
    assert s["u_distance"] == pytest.approx(1.0) and s["peak_u"] == 0.0 and s["rms_u"] == 0.0
    assert s["meets_requirement"] and s["peak_theta_dot"] == 0.0        # the uncontrolled wing stays put
    s2 = score(opt, opt, base, req, yardstick=opt, end_state=opt)
    assert s2["efficiency"] == 1.0 and s2["u_distance"] == 0.0 and s2["cost_ratio_paper"] == 1.0
    assert s2["gap"] == 1.0 and s2["end_state_gap"] == 1.0 and s2["requirement_bound"] == opt.cost
    assert s2["suppression_db"] == pytest.approx(10 * math.log10(base.cost / opt.cost))
    assert s2["meets_requirement"] and s2["requirement_miss"] == ""
    assert s2["peak_theta_dot"] == pytest.approx(np.max(np.abs(opt.theta_dot)))
    # An envelope below the optimum's peak: missed, by exactly the excess, in its units.
    tight = Requirement(theta_dot_max=0.5 * s2["peak_theta_dot"])
    s4 = score(opt, opt, base, tight, yardstick=opt)
    # judged at 1 % of the limit (a noise-free rig's resolution): missed beyond 1.01 times the limit
    assert not s4["meets_requirement"] and s4["miss_theta_dot_max"] == pytest.approx(0.495 * s2["peak_theta_dot"])
    assert s4["violation"] == pytest.approx(0.99)                  # the miss as a fraction of its limit
    assert s4["miss_terminal_theta"] == 0.0 and "max |θ̇|" in s4["requirement_miss"]
    with pytest.raises(BoundBelowRun, match="meets the requirement"):   # feasible and below: a bug
        score(opt, opt, base, req, yardstick=base.__class__(**{**base.__dict__, "cost": 2 * opt.cost}))
    # Half the optimal command: efficiency and distance by hand.
    half = g.simulate(plant, 0.5 * opt.u[:-1], grid=grid)
    s3 = score(half, opt, base, req)
    assert s3["efficiency"] == pytest.approx((base.cost - half.cost) / (base.cost - opt.cost))
    assert s3["u_distance"] == pytest.approx(0.5)
    dt = np.diff(grid.t)
    assert s3["rms_u"] == pytest.approx(math.sqrt(np.sum(dt * (0.5 * opt.u[:-1]) ** 2) / grid.t[-1]))
    assert s3["peak_u"] == pytest.approx(np.max(np.abs(0.5 * opt.u)))
    assert s3["peak_lift_error"] == pytest.approx(np.max(np.abs(half.cl - 0.39)))
    assert s3["peak_pitch"] == pytest.approx(np.max(np.abs(half.theta - half.theta[0])))


def _table(res):
    """The rows' headline numbers (NaN as None, so that equal tables compare equal)."""
    nan = lambda v: None if isinstance(v, float) and math.isnan(v) else v  # noqa: E731
    return [(r["case"], r["controller"], r["cost"], nan(r["u_distance"]), r["rank"]) for r in res.rows]


def _stored(out):
    return sorted(p.name for p in (out / "trajectories").iterdir())


def test_run_caches_resumes_and_scores(small, tmp_path):
    out = tmp_path / "out"
    res = run_study(small, out, jobs=1)
    # Per plant: optimum, uncontrolled run, requirement optimum, frontier; per plant and gain: a run
    # and its end-state bound.
    assert res.ok and res.computed == 2 * 4 + 2 * 2 * 2 and res.cached == 0
    rows = {(r["case"], r["controller"]): r for r in res.rows}
    assert len(rows) == 2 * 4
    for r in res.rows:
        if r["controller"] == "optimal":               # the yardstick's own row
            assert r["gap"] == 1.0 and r["meets_requirement"] and r["rank"] is None
            assert r["cost"] == r["requirement_bound"] and r["sample_rate"] == small.cases[0].hardware.sample_rate
        if r["controller"] == "none":
            assert r["efficiency"] == 0.0 and r["rank"] is None
    # High-gain P ends with a pitch error beyond the requirement's box: it misses, says by how much,
    # and ranks after every row that meets it, whatever its J.
    hi = rows[("GR0.5_W3c_xC0.25c_sine-squared", "P gain=500")]
    lo = rows[("GR0.5_W3c_xC0.25c_sine-squared", "P gain=10")]
    assert not hi["meets_requirement"] and hi["miss_terminal_theta"] > 0
    assert hi["miss_terminal_theta"] == pytest.approx(abs(hi["terminal_theta_error"]) - 1.01e-3)
    assert lo["meets_requirement"] and (lo["rank"], hi["rank"]) == (1, 2) and hi["cost"] < lo["cost"]
    data = json.loads((out / "results.json").read_text())
    assert data["format"] == store.FORMAT_VERSION
    assert data["run"]["gustctl_version"] == g.__version__ and len(data["rows"]) == 8
    assert store.read_results(out)["rows"] == data["rows"]
    csv_text = (out / "results.csv").read_text()
    assert csv_text.splitlines()[0].startswith("group,case,gust_ratio")
    assert len(csv_text.strip().splitlines()) == 9
    assert not (out / "index.html").exists()                  # the study layer writes no report
    # Re-run: nothing recomputed, identical table.
    again = run_study(small, out, jobs=1)
    assert again.computed == 0 and again.cached == 16
    assert _table(again) == _table(res)
    # A changed setting recomputes only what it touches, and the old trajectories go.
    changed = parse_study({**small.raw, "controllers": [{"name": "proportional", "label": "P",
                                                         "gain": [10.0, 400.0]}]}, source="mem")
    part = run_study(changed, out, jobs=1)
    assert part.computed == 2 * 2 and part.cached == 12        # the new runs and their bounds
    keys = {k for r in part.rows for k in (*r["trajectories"], *r["bounds"], *r["yardsticks"], r["optimum"],
                                           r["baseline"])}
    keys |= {f["task"] for f in store.read_results(out)["frontiers"]}
    assert _stored(out) == sorted(f"{k}.json" for k in keys) and len(keys) == 16


def test_interrupted_run_resumes(small, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real = runner_mod.execute_task
    calls = {"n": 0}

    def flaky(kind, payload):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(kind, payload)

    monkeypatch.setattr(runner_mod, "execute_task", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_study(small, out, jobs=1)
    assert len(_stored(out)) == 3 and not [n for n in _stored(out) if n.endswith(".tmp")]
    monkeypatch.setattr(runner_mod, "execute_task", real)
    res = run_study(small, out, jobs=1)
    assert res.ok and res.computed == 16 - 3 and res.cached == 3


@pytest.mark.parametrize("damage", ["truncated", "empty", "empty object", "another task's file", "binary"])
def test_corrupt_cache_entry_is_recomputed_with_a_warning(small, tmp_path, damage, capsys):
    out = tmp_path / "out"
    clean = run_study(small, out, jobs=1)
    row = next(r for r in clean.rows if r["controller"] == "P gain=10")
    victim = store.trajectory_path(out, row["trajectories"][0])
    other = store.trajectory_path(out, row["optimum"])
    victim.write_bytes({"truncated": victim.read_bytes()[:100], "empty": b"", "empty object": b"{}",
                        "another task's file": other.read_bytes(), "binary": b"\xff\xfe\x00"}[damage])
    capsys.readouterr()
    res = run_study(small, out, jobs=1)
    assert res.ok and res.computed == 1 and res.recomputed == [row["trajectories"][0]]
    assert str(victim) in capsys.readouterr().err
    assert _table(res) == _table(clean)
    assert run_study(small, out, jobs=1).computed == 0        # repaired for good


# ---- controllers that fail, gently or harshly ----------------------------------------------
class Exploding(Controller):
    name = "exploding"
    description = "raises in setup (test plugin)"

    def __init__(self, *, when: float = 0.0):
        self.when = when

    def _setup(self, plant, grid, sensors):
        raise RuntimeError("plugin bug")

    def _command(self, t, y):
        return np.zeros(len(y))


class Quitting(Controller):
    name = "quitting"
    description = "calls sys.exit(0) while commanding (test plugin)"

    def __init__(self):
        pass

    def _command(self, t, y):
        raise SystemExit(0)


class Killing(Controller):
    name = "killing"
    description = "kills its process with os._exit(3) while commanding (test plugin)"

    def __init__(self):
        pass

    def _command(self, t, y):
        os._exit(3)


@pytest.fixture
def faulty_controllers(monkeypatch):
    """The three test controllers, registered (forked pool workers inherit them)."""
    for cls in (Exploding, Quitting, Killing):
        monkeypatch.setitem(registry._registered, cls.name, cls)


FAULTY = """
    name = "faults"
    steps = 100
    sample_rate = 100.0
    [[controllers]]
    name = "{name}"
    [[controllers]]
    name = "proportional"
    gain = [10.0, 20.0, 30.0]
    [[cases]]
    gust_ratios = [0.5, 1.0]
"""


def test_failing_case_is_recorded_and_others_complete(tmp_path, faulty_controllers, capsys):
    path = write(tmp_path, FAULTY.format(name="exploding"))
    res = run_study(load_study(path), tmp_path / "out", jobs=1)
    assert not res.ok and len(res.failures) == 2 and not res.all_failed_numerically
    f = res.failures[0]
    assert f["controller"] == "exploding" and "plugin bug" in f["error"]
    assert {r["controller"] for r in res.rows} == {"none", "optimal", "proportional gain=10",
                                                   "proportional gain=20", "proportional gain=30"}
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert "plugin bug" in data["failures"][0]["error"]
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-report", "--jobs", "1"]) == 1
    assert "plugin bug" in capsys.readouterr().err


@pytest.mark.parametrize("name, jobs, error", [("quitting", 1, "SystemExit: 0"), ("quitting", 2, "SystemExit: 0"),
                                               ("killing", 2, "died (exit code 3)")])
def test_harsh_controller_failure_is_one_failed_task(tmp_path, faulty_controllers, name, jobs, error):
    study = load_study(write(tmp_path, FAULTY.format(name=name)))
    res = run_study(study, tmp_path / "out", jobs=jobs)
    assert sorted(f["controller"] for f in res.failures) == [name, name]
    assert all(error in f["error"] for f in res.failures)
    # Per plant: optimum, uncontrolled run, requirement optimum, frontier, four runs, and end-state
    # bounds for the three that ran.
    assert len(res.rows) == 2 * 5 and res.computed == 2 * 4 + 2 * 4 + 2 * 3
    assert len(_stored(tmp_path / "out")) == 2 * 4 + 2 * 3 + 2 * 3


def test_numerical_failure_of_the_whole_run_exits_3(tmp_path, monkeypatch, capsys):
    from gustctl.errors import NotConverged
    from gustctl.study import compute

    def never_converges(kind, payload):
        raise NotConverged("no luck")

    monkeypatch.setattr(compute, "_compute", never_converges)
    path = write(tmp_path, 'name = "x"\nsteps = 100\n[[cases]]\n')
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--jobs", "1", "--no-report"]) == 3
    assert "numerical failure" in capsys.readouterr().err


def test_process_pool_matches_serial(small, tmp_path):
    a = run_study(small, tmp_path / "a", jobs=1)
    b = run_study(small, tmp_path / "b", jobs=2)
    assert _table(a) == _table(b)


def test_dask_local_cluster_matches_serial(small, tmp_path):
    pytest.importorskip("distributed")
    a = run_study(small, tmp_path / "a", jobs=1)
    d = run_study(small, tmp_path / "d", jobs=2, executor="dask")
    assert _table(a) == _table(d)


# ---- the command line ----------------------------------------------------------------------
def test_cli_run_list_and_errors(tmp_path, capsys):
    assert main(["run", "--list"]) == 0
    listing = capsys.readouterr().out
    assert "paper" in listing and "Everything Xu & Lagor show" in listing and "noise" in listing
    bad = write(tmp_path, 'name = "x"\n', "bad.toml")
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "cases" in err
    assert main(["run"]) == 2


@pytest.mark.parametrize("args, words", [
    (["papr"], "no shipped study of that name; shipped: actuator, gain_sweep, noise, paper, pitch_axis"),
    (["{study}", "--out", "{file}"], "it is a file, not a folder"),
    (["{study}", "--scheduler", "not an address"], "expected an address such as tcp://host:8786"),
    (["{binary}"], "not a text (UTF-8) study file"),
    (["{study}", "--max-tasks", "3"], "up to 4 tasks, above the limit of 3"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, words):
    names = {"study": write(tmp_path, 'name = "x"\nsteps = 100\n[[cases]]\ngust_ratios = [0.5, 1.0]\n'),
             "file": write(tmp_path, "", "a_file"), "binary": tmp_path / "bin.toml"}
    names["binary"].write_bytes(b"\xff\xfe\x00name")
    assert main(["run", *[a.format(**names) for a in args]]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_unreachable_scheduler_fails_fast(small, tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from gustctl.study import executors

    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 0.5)
    t0 = time.perf_counter()
    with pytest.raises(executors.ExecutorError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_study(small, tmp_path / "out", scheduler="tcp://127.0.0.1:9")
    assert time.perf_counter() - t0 < 5


def test_cli_help_states_exit_codes(capsys):
    assert main(["run", "--help"]) == 0
    text = capsys.readouterr().out
    for code in ("0 ", "1 ", "2 ", "3 ", "130"):
        assert f"\n  {code}" in text


def test_no_report_removes_a_stale_report(small, tmp_path, capsys):
    out = tmp_path / "out"
    store.prepare_folder(out)                 # a results folder from an earlier run (an unmarked one is refused)
    (out / "index.html").write_text("old")
    (out / "report.pdf").write_text("old")
    path = write(tmp_path, SMALL)
    assert main(["run", str(path), "--out", str(out), "--no-report", "--executor", "serial"]) == 0
    assert not (out / "index.html").exists() and not (out / "report.pdf").exists()
    assert json.loads((out / "results.json").read_text())["run"]["executor"] == "serial"


def test_progress_bar_only_on_a_terminal():
    import io

    from gustctl.study.progress import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    quiet = io.StringIO()
    bar = Progress(3, stream=quiet)
    bar.update(True)
    bar.close()
    assert quiet.getvalue() == ""
    tty = Tty()
    bar = Progress(3, stream=tty)
    bar.update(True)
    bar.update(False)
    bar.close()
    out = tty.getvalue()
    assert "2/3 done, 1 failed" in out and "s left" in out and out.endswith("\n")


# ---- runs in other processes: concurrency and signals ----------------------------------------
SLOW_PLUGIN = """
import time

import numpy as np

from gustctl.controllers import Controller


class Slow(Controller):
    # Zero command after a pause in setup (makes a task take about `delay` seconds).
    name = "slow"
    description = "zero command after a pause (test plugin)"

    def __init__(self, *, delay=0.1, tag=0):
        self.delay = delay
        self.tag = tag

    def _setup(self, plant, grid, sensors):
        time.sleep(self.delay)

    def _command(self, t, y):
        return np.zeros(len(y))
"""

SLOW_STUDY = """
    name = "slow"
    steps = 100
    sample_rate = 100.0
    [[controllers]]
    name = "slow"
    delay = {delay}
    tag = {tags}
    [[cases]]
    gust_ratios = [0.5]
"""


@pytest.fixture
def slow_env(tmp_path):
    """Environment for a subprocess that sees the 'slow' controller plugin (an entry point)."""
    site = tmp_path / "site"
    dist = site / "gustctl_slow_plugin-0.1.dist-info"
    dist.mkdir(parents=True)
    (site / "gustctl_slow_plugin.py").write_text(SLOW_PLUGIN)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: gustctl-slow-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[gustctl.controllers]\nslow = gustctl_slow_plugin:Slow\n")
    tree = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([tree, str(site)])}
    env.pop("GUSTCTL_DISABLE_PLUGIN_AUTOLOAD", None)
    return env


def _gustctl(env, *args, **popen):
    return subprocess.Popen([sys.executable, "-m", "gustctl", "run", *map(str, args), "--no-report"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def test_two_runs_into_one_folder_wait_for_each_other(tmp_path, slow_env):
    study = write(tmp_path, SLOW_STUDY.format(delay=0.05, tags=list(range(3))))
    out = store.prepare_folder(tmp_path / "out")
    with store.locked(out):                 # a run in progress: both new runs must wait for it
        runs = [_gustctl(slow_env, study, "--out", out, "--jobs", "1") for _ in range(2)]
        waiting = [p.stderr.readline() for p in runs]
    results = [p.communicate(timeout=60) for p in runs]
    assert [p.returncode for p in runs] == [0, 0], results
    assert all("being written by another run; waiting" in w for w in waiting)
    summaries = sorted(o.split(", ", 1)[1].split(",")[0] for o, _ in results)
    # optimum, uncontrolled run, requirement optimum, frontier, 3 runs and one end-state bound (the
    # zero commands all end alike)
    assert summaries == ["0 tasks computed", "8 tasks computed"]       # the second found the first's work
    assert "0 from cache" in "".join(o for o, _ in results) and "8 from cache" in "".join(o for o, _ in results)


def _children(pid):
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except FileNotFoundError:
        return []


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("sig, group", [(signal.SIGINT, True), (signal.SIGTERM, False)],
                         ids=["Ctrl-C: SIGINT to the process group", "SIGTERM to gustctl"])
def test_signal_midway_saves_what_finished_and_resumes(tmp_path, slow_env, sig, group, monkeypatch):
    study = write(tmp_path, SLOW_STUDY.format(delay=0.1, tags=list(range(12))))
    out = tmp_path / "out"
    proc = _gustctl(slow_env, study, "--out", out, "--jobs", "2", start_new_session=True)
    deadline = time.monotonic() + 30
    while len(list((out / "trajectories").glob("*.json"))) < 4 and time.monotonic() < deadline:
        time.sleep(0.02)
    workers = _children(proc.pid)
    assert workers, "the pool should be running"
    if group:
        os.killpg(proc.pid, sig)            # what a terminal does: the workers get it too
    else:
        proc.send_signal(sig)
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 130 and time.monotonic() - t0 < 3, err
    assert "interrupted" in err and "Traceback" not in err
    saved = len(list((out / "trajectories").glob("*.json")))
    assert 4 <= saved < 17                  # optimum, uncontrolled, requirement optimum, frontier, 12 runs, 1 bound
    time.sleep(0.2)
    assert not [w for w in workers if _alive(w)], "no orphaned workers"
    if sig != signal.SIGINT:
        return                              # resuming is the same whichever signal stopped the run
    # The re-run computes only the rest, and matches a clean run (both here: same task keys).
    # The same plugin module the subprocess ran (a plugin's identity is its files, by path and content).
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    monkeypatch.setitem(registry._registered, "slow", __import__("gustctl_slow_plugin").Slow)
    resumed = run_study(load_study(study), out, jobs=2)
    clean = run_study(load_study(study), tmp_path / "clean", jobs=2)
    assert resumed.ok and resumed.computed == 17 - saved and resumed.cached == saved
    assert _table(resumed) == _table(clean)


def test_shipped_studies_are_package_data():
    import tomllib

    root = Path(__file__).resolve().parents[1]
    config = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert config["package-dir"]["gustctl.studies"] == "studies" and "gustctl.studies" in config["packages"]
    assert config["package-data"]["gustctl.studies"] == ["*.toml"]
    subpackages = {".".join(p.parent.relative_to(root).parts) for p in (root / "gustctl").rglob("__init__.py")}
    assert subpackages <= set(config["packages"]), "every subpackage must be listed in pyproject.toml"


# ---- fair comparisons: hardware keys, matched bounds, frontiers -------------------------------
HARDWARE = """
name = "hardware"
steps = 100
sample_rate = 50.0

[[controllers]]
name = "proportional"
label = "P"
gain = 500.0

[[controllers]]
name = "lqr"
label = "LQR"

[[cases]]
label = "bounded"
gust_ratios = [0.5]
gust_widths = [3.0]
u_max = [1.0, 3.0]

[[cases]]
label = "noisy"
gust_ratios = [0.5]
gust_widths = [3.0]
noise_cl = 0.01
seeds = [0, 1]
controllers = ["P"]

[report]
figures = ["frontier", "versus:u_max"]
"""


def test_hardware_keys_expand_and_state_a_default_rate(tmp_path):
    study = parse_study({"name": "x", "sample_rate": 200.0, "cases": [
        {"gust_ratios": [0.5], "u_max": [1.0, 2.0], "delay_samples": [0, 2]},
        {"gust_ratios": [0.5], "sample_rate": ["continuous", 500.0]}]}, source="mem")
    assert study.sample_rate == 200.0
    hw = [(c.hardware.sample_rate, c.hardware.u_max, c.hardware.delay_samples) for c in study.cases]
    assert hw == [(200.0, 1.0, 0), (200.0, 1.0, 2), (200.0, 2.0, 0), (200.0, 2.0, 2),
                  ("continuous", None, 0), (500.0, None, 0)]
    assert study.cases[1].hardware.label() == "200 Hz, |u| <= 1 rad/s^2, delay 2, noise-free"
    assert parse_study({"name": "x", "cases": [{}]}, source="mem").cases[0].hardware.sample_rate == 1000.0
    for grp, words in [({"sample_rate": 0}, "cases[0].sample_rate: expected a sample rate > 0"),
                       ({"u_max": [0.0]}, "cases[0].u_max[0]: u_max must be > 0 rad/s^2"),
                       ({"delay_samples": -1}, "cases[0].delay_samples: delay_samples must be an integer >= 0"),
                       ({"delay_samples": 1.5}, "cases[0].delay_samples: expected an integer >= 0 [samples]"),
                       ({"u_rate_max": [-1.0]}, "cases[0].u_rate_max[0]: u_rate_max must be > 0 rad/s^3"),
                       ({"actuator_tau": 1e-9}, "cases[0].actuator_tau: actuator_tau = 1e-09 s needs integration"),
                       ({"sample_rate": "continuous", "actuator_tau": 0.02}, "cases[0]: actuator_tau = 0.02 needs a "
                                                                             "sample rate"),
                       ({"sample_rate": "continuous", "noise_cl": 0.1}, "cases[0]: noise_cl = 0.1 needs a sample rate")]:
        with pytest.raises(StudyError, match=re.escape(words)):
            parse_study({"name": "x", "cases": [grp]}, source="mem")


def test_versus_figures_name_their_axis():
    from gustctl.study.spec import FIGURES, VERSUS_AXES

    assert "frontier" in FIGURES and "u_max" in VERSUS_AXES
    ok = parse_study({"name": "x", "cases": [{}], "report": {"figures": ["versus:sample_rate"]}}, source="mem")
    assert ok.figures == ("versus:sample_rate",)
    with pytest.raises(StudyError) as err:
        parse_study({"name": "x", "cases": [{}], "report": {"figures": ["versus:colour"]}}, source="mem")
    msg = str(err.value)
    assert "report.figures[0]" in msg and all(a in msg for a in VERSUS_AXES) and len(msg.splitlines()) == 1


@pytest.fixture(scope="module")
def hardware_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hardware")
    study = load_study(write(tmp, HARDWARE))
    return study, run_study(study, tmp / "out", jobs=1), tmp / "out"


def test_every_run_is_at_least_its_matched_bound(hardware_run):
    from gustctl.study.scoring import GAP_TOL

    study, res, out = hardware_run
    assert res.ok
    feedback = [r for r in res.rows if r["controller"] not in ("none", "optimal")]
    assert len(feedback) == 2 * 2 + 1
    yardsticks = {}
    for r in feedback:
        assert r["end_state_gap"] >= 1 - GAP_TOL, r
        assert r["end_state_gap"] == pytest.approx(r["cost"] / r["end_state_bound"])      # means over seeds too
        # One requirement optimum per case and hardware, the same for every controller there.
        yardsticks.setdefault((r["case"], r["hardware"]), set()).add(r["requirement_bound"])
        assert r["gap"] == pytest.approx(r["cost"] / r["requirement_bound"])
        if r["meets_requirement"]:
            assert r["gap"] >= 1 - GAP_TOL, r
        assert r["suppression_db"] > 0 and r["cost_ratio_paper"] > 0
        if r["u_max"] is not None:                        # no command beyond the actuator's bound
            assert r["peak_u"] <= r["u_max"] * (1 + 1e-12)
            for key in r["trajectories"]:
                assert np.max(np.abs(store.read_trajectory(out, key).u)) <= r["u_max"] * (1 + 1e-12)
    assert all(len(v) == 1 for v in yardsticks.values())
    noisy = next(r for r in feedback if r["noise_cl"] > 0)
    assert noisy["n_seeds"] == 2 and len(set(noisy["bounds"])) == 2 and noisy["end_state_bound_std"] > 0
    assert noisy["hardware"] == "50 Hz, noise_cl 0.01" and len(noisy["seed_costs"]) == 2
    data = store.read_results(out)
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    for col in ("sample_rate", "u_max", "delay_samples", "noise_cl", "noise_theta", "noise_theta_dot", "hardware",
                "requirement", "rank", "meets_requirement", "requirement_miss", "requirement_bound", "gap",
                "end_state_bound", "end_state_gap", "suppression_db", "cost_ratio_paper", "gap_ci_lo", "cost_std",
                "peak_theta_dot", "miss_terminal_theta"):
        assert col in header and col in data["rows"][-1]
    assert "noise" not in header and "cost_ratio" not in header and "optimality_gap" not in header
    none = [r for r in data["rows"] if r["controller"] == "none"]
    assert all(r["sample_rate"] == "continuous" and r["end_state_bound"] is None for r in none)
    for r in (r for r in data["rows"] if r["controller"] == "optimal"):     # the yardstick of its hardware
        assert r["sample_rate"] != "continuous" and r["cost"] == r["requirement_bound"] and r["gap"] == 1.0
        assert (r["case"], r["hardware"]) in yardsticks and yardsticks[(r["case"], r["hardware"])] == {r["cost"]}


def test_frontier_runs_from_the_fixed_to_the_free_end(hardware_run):
    study, res, out = hardware_run
    fronts = store.read_results(out)["frontiers"]
    labels = {r["hardware"] for r in res.rows if r["controller"] not in ("none", "optimal")}
    assert {f["hardware"] for f in fronts} == labels
    for f in fronts:
        eps, cost, err = (np.array(f[k]) for k in ("eps_theta", "cost", "theta_error"))
        assert len(eps) == 8 and eps[0] == 0 and eps[-1] == pytest.approx(f["free_theta_error"])
        assert np.all(err <= eps + 1e-9) and np.all(np.diff(cost) <= 1e-12 * cost[0])   # looser: cheaper
        assert err[0] < 1e-9
        rows = [r for r in res.rows if r["hardware"] == f["hardware"] and r["case"] == f["case"]
                and r["controller"] not in ("none", "optimal")]
        for r in rows:          # no run beats the frontier at the pitch error it ended with
            assert r["cost"] >= np.interp(abs(r["terminal_theta_error"]), err, cost) * (1 - 1e-3) or \
                abs(r["terminal_theta_error"]) > err[-1]


def test_the_p_bound_agrees_with_an_independent_solver(hardware_run):
    """SLSQP on the same discrete problem (its own line search and QP) finds the P row's bound."""
    from scipy.optimize import minimize

    from gustctl.optimal import DiscreteProblem, Terminal
    from gustctl.optimal.iterate import evaluate
    from gustctl.optimal.problem import sampled_grid
    from gustctl.plant import case_plant

    study, res, out = hardware_run
    row = next(r for r in res.rows if r["controller"] == "P" and r["u_max"] == 1.0)
    run = store.read_trajectory(out, row["trajectories"][0])
    plant = case_plant(0.5, 3.0, 0.25, "sine-squared")
    grid, sample = sampled_grid(plant, g.time_grid(plant, study.steps), 50.0)
    te = run.terminal_error
    problem = DiscreteProblem(plant, grid, u_interpolation="previous", sample=sample,
                              terminal=Terminal.target(float(te[0]), float(te[1])), u_max=1.0)
    scale = 1.0 / row["end_state_bound"]

    def fun(p):
        x = evaluate(problem, p)
        return x.cost * scale, x.grad * scale

    # theta(tf) and theta_dot(tf) are linear in u (the pitch kinematics): psi = psi(0) + A u.
    zero = problem.rollout(np.zeros(problem.n_controls))
    jac = problem.influence(problem.derivatives(zero)).T
    psi0 = problem.psi(zero) - np.array([te[0], te[1]])

    def psi(p):
        return psi0 + jac @ p

    sol = minimize(fun, np.clip(run.u_samples, -1, 1), jac=True, method="SLSQP", bounds=[(-1.0, 1.0)] * len(jac.T),
                   constraints=[{"type": "eq", "fun": psi, "jac": lambda p: jac}],
                   options={"maxiter": 200, "ftol": 1e-9})
    assert np.max(np.abs(problem.psi(problem.rollout(sol.x)) - te)) < 1e-8
    assert sol.fun / scale == pytest.approx(row["end_state_bound"], rel=0.02)
    assert sol.fun / scale >= row["end_state_bound"] * (1 - 1e-4)   # Newton's is the optimum


def test_a_run_below_its_bound_fails_loudly(small, tmp_path, monkeypatch):
    """A bound above its run (a bug somewhere) fails the row; it is never scored."""
    from gustctl.study import compute

    real = compute._compute

    def inflated(kind, payload):
        traj = real(kind, payload)
        if kind == "bound":
            traj.cost = traj.cost * 1e6
        return traj

    monkeypatch.setattr(compute, "_compute", inflated)
    res = run_study(small, tmp_path / "out", jobs=1)
    bad = [f for f in res.failures if f["failed"] == "bound check"]
    assert len(bad) == 4 and all("BoundBelowRun" in f["error"] and "gap" in f["error"] for f in bad)
    assert {r["controller"] for r in res.rows} == {"none", "optimal"}


def test_continuous_runs_are_bounded_up_to_discretisation(tmp_path):
    study = parse_study({"name": "c", "steps": 100, "sample_rate": "continuous",
                         "controllers": [{"name": "proportional", "label": "P", "gain": 100.0}],
                         "cases": [{"gust_ratios": [0.5]}]}, source="mem")
    res = run_study(study, tmp_path / "out", jobs=1)
    (row,) = [r for r in res.rows if r["controller"] == "P"]
    assert res.ok and row["sample_rate"] == "continuous" and row["bound_exact"] is False
    assert row["end_state_gap"] > 1              # a modest gain: far above the discretisation error
    assert row["gap"] == pytest.approx(row["cost"] / row["requirement_bound"]) and row["requirement_bound"] > 0


def test_study_gusts_take_options_by_name(tmp_path):
    text = '''name = "gusts"
steps = 200
[[cases]]
gust_ratios = [0.5]
gust_widths = [2.0]
gusts = ["top-hat:edge=0.3", "top-hat:edge=0.1", "dryden:intensity=0.05,seed=3"]
'''
    study = parse_study(tomllib.loads(text), source="gusts.toml")
    assert [c.gust for c in study.cases] == ["top-hat:edge=0.3", "top-hat:edge=0.1", "dryden:intensity=0.05,seed=3"]
    res = run_study(study, tmp_path / "out", jobs=1)
    cost = {(r["gust"], r["controller"]): r["cost"] for r in res.rows}
    assert cost[("top-hat:edge=0.3", "none")] != cost[("top-hat:edge=0.1", "none")]
    with pytest.raises(StudyError, match=r"gusts\[0\]: expected a gust profile with options \(gust 'top-hat' has no option 'edg'; valid: edge\)"):
        parse_study(tomllib.loads(text.replace("edge=0.3", "edg=0.3")), source="gusts.toml")


def test_default_out_dir_is_named_as_the_study_was_typed(tmp_path, monkeypatch):
    """``gustctl run gain_sweep`` writes reports/gain_sweep, not reports/gain-sweep (the study's name)."""
    from gustctl.cli import main
    from gustctl.study import default_out_dir, find_study

    study = find_study("gain_sweep")
    assert study.name == "gain-sweep"
    assert default_out_dir(study) == Path("reports") / "gain-sweep"
    for typed in ("gain_sweep", "gain_sweep.toml"):
        assert default_out_dir(study, as_typed=typed) == Path("reports") / "gain_sweep"
    assert default_out_dir(study, "r", as_typed=tmp_path / "my study.toml") == Path("r") / "my-study"
    small = tmp_path / "tiny_one.toml"
    small.write_text('name = "tiny-one"\nsteps = 100\n[[cases]]\ngust_ratios = [0.5]\n')
    monkeypatch.chdir(tmp_path)
    assert main(["run", "tiny_one.toml", "--no-report", "--jobs", "1"]) == 0
    assert (tmp_path / "reports" / "tiny_one" / "results.json").is_file()
    assert not (tmp_path / "reports" / "tiny-one").exists()


def test_progress_without_a_terminal_writes_a_line_at_least_every_interval():
    """Not a terminal: a plain line (phase, done/total, elapsed) whenever the interval passes without one,
    even while no step finishes, and one saying the phase finished; a short phase stays silent."""
    import io
    import time as _time

    from gustctl.study.progress import INTERVAL, Progress

    assert INTERVAL == 10.0
    log = io.StringIO()
    bar = Progress(5, stream=log, label="matched bounds", interval=0.2)
    bar.update(True)
    _time.sleep(0.75)                             # no step finishes: the clock still writes
    bar.update(False)
    bar.close()
    lines = log.getvalue().splitlines()
    assert len(lines) >= 3 and all(line.startswith("gustctl: matched bounds: ") for line in lines)
    assert "1/5 done, 0 failed" in lines[0] and " s elapsed" in lines[0]
    assert lines[-1].startswith("gustctl: matched bounds: 2/5 done, 1 failed, finished in ")
    assert Progress(3, stream=io.StringIO(), enabled=False).enabled is False


def test_a_study_run_with_stderr_to_a_file_writes_progress_lines(tmp_path, monkeypatch):
    """`gustctl run` with stderr redirected: the run's phases report, labelled, at least every interval."""
    import subprocess

    study = tmp_path / "tiny.toml"
    study.write_text('name = "tiny"\nsteps = 200\n[[controllers]]\nname = "proportional"\nlabel = "P"\n'
                     '[[cases]]\ngust_ratios = [0.5, 1.0]\n')
    err = tmp_path / "err.log"
    tree = str(Path(__file__).resolve().parents[1])
    code = ("import gustctl.study.progress as p, sys; p.INTERVAL = 0.05; "
            "p.Progress.__init__.__kwdefaults__['interval'] = 0.05; "
            "from gustctl.cli import main; sys.exit(main(sys.argv[1:]))")
    with err.open("w") as fh:
        proc = subprocess.run([sys.executable, "-c", code, "run", str(study), "--out", str(tmp_path / "out"),
                               "--jobs", "1", "--no-report"], stderr=fh, stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": tree}, timeout=300)
    assert proc.returncode == 0, err.read_text()
    text = err.read_text()
    assert "gustctl: tasks: " in text and " done, 0 failed, " in text and " s elapsed" in text
    assert "\r" not in text, "no bar drawn into a file"
