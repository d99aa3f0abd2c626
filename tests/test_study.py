"""Study files, scoring, cache, failures, resume and executors."""

import json
import math
import textwrap

import numpy as np
import pytest

import gustctl as g
from gustctl.cli import main
from gustctl.controllers.base import Controller
from gustctl.study import StudyError, load_study, parse_study, run_study, score
from gustctl.study import runner as runner_mod

SMALL = """
name = "small"
steps = 200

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


def test_shipped_studies_load():
    from gustctl.cli.run import shipped_studies
    names = {p.name for p in shipped_studies()}
    assert {"paper.toml", "gain_sweep.toml", "pitch_axis.toml", "noise.toml"} <= names
    for p in shipped_studies():
        spec = load_study(p)
        assert spec.cases and spec.name


def test_sweep_and_grid_expand(small):
    assert [c.label for c in small.controllers] == ["P gain=10", "P gain=500"]
    assert len(small.cases) == 2
    assert small.cases[0].controllers == ("P gain=10", "P gain=500")


@pytest.mark.parametrize("body, words", [
    ("steps = 100\n[[cases]]\n", "name: missing"),
    ('name = "x"\n', "cases: expected one or more"),
    ('name = "x"\n[[cases]]\ngust_ratios = "a"\n', "cases[0].gust_ratios[0]: expected a finite number, got 'a'"),
    ('name = "x"\n[[cases]]\ngust_widths = [0]\n', "cases[0].gust_widths[0]: expected a number > 0"),
    ('name = "x"\n[[cases]]\ngusts = ["square"]\n', "cases[0].gusts[0]: expected one of"),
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
])
def test_validation_names_file_key_and_expectation(tmp_path, body, words):
    path = write(tmp_path, body, "bad.toml")
    with pytest.raises(StudyError) as err:
        load_study(path)
    assert str(path) in str(err.value)
    assert words in str(err.value)


def test_missing_file_is_a_study_error(tmp_path):
    with pytest.raises(StudyError, match="cannot read"):
        load_study(tmp_path / "nope.toml")


def test_score_metrics_against_closed_forms():
    from gustctl.optimal import solve_optimal
    plant = g.Plant(g.xu2022(), g.SineSquaredGust(0.5, 0.3))
    grid = g.time_grid(plant, 200)
    base = g.simulate(plant, grid=grid)
    opt = solve_optimal(plant, grid).trajectory
    s = score(base, opt, base)
    assert s["efficiency"] == 0.0 and s["cost_ratio"] == pytest.approx(base.cost / opt.cost)
    assert s["u_distance"] == pytest.approx(1.0) and s["peak_u"] == 0.0 and s["rms_u"] == 0.0
    s2 = score(opt, opt, base)
    assert s2["efficiency"] == 1.0 and s2["u_distance"] == 0.0 and s2["cost_ratio"] == 1.0
    assert s2["meets_terminal_constraints"] and not s2["below_optimum_by_constraint_violation"]
    # Half the optimal command: efficiency and distance by hand.
    half = g.simulate(plant, 0.5 * opt.u[:-1], grid=grid)
    s3 = score(half, opt, base)
    assert s3["efficiency"] == pytest.approx((base.cost - half.cost) / (base.cost - opt.cost))
    assert s3["u_distance"] == pytest.approx(0.5)
    dt = np.diff(grid.t)
    assert s3["rms_u"] == pytest.approx(math.sqrt(np.sum(dt * (0.5 * opt.u[:-1]) ** 2) / grid.t[-1]))
    assert s3["peak_u"] == pytest.approx(np.max(np.abs(0.5 * opt.u)))
    assert s3["peak_lift_error"] == pytest.approx(np.max(np.abs(half.cl - 0.39)))
    assert s3["peak_pitch"] == pytest.approx(np.max(np.abs(half.theta - half.theta[0])))


def test_run_caches_resumes_and_scores(small, tmp_path, monkeypatch):
    out = tmp_path / "out"
    res = run_study(small, out, jobs=1, report=False)
    assert res.ok and res.computed == 2 * 2 + 2 * 2 and res.cached == 0
    rows = {(r["case"], r["controller"]): r for r in res.rows}
    assert len(rows) == 2 * 4
    for r in res.rows:
        if r["controller"] == "optimal":
            assert r["efficiency"] == 1.0 and r["meets_terminal_constraints"]
        if r["controller"] == "none":
            assert r["efficiency"] == 0.0
    # High-gain P ends with a pitch error: J may fall below J*, flagged, never called better.
    hi = rows[("GR0.5_W3c_xC0.25c_sine-squared", "P gain=500")]
    assert not hi["meets_terminal_constraints"]
    assert hi["below_optimum_by_constraint_violation"] == (hi["cost_ratio"] < 1)
    data = json.loads((out / "results.json").read_text())
    assert data["run"]["gustctl_version"] == g.__version__ and len(data["rows"]) == 8
    csv_text = (out / "results.csv").read_text()
    assert csv_text.splitlines()[0].startswith("group,case,gust_ratio")
    assert len(csv_text.strip().splitlines()) == 9
    # Re-run: nothing recomputed, identical table.
    again = run_study(small, out, jobs=1, report=False)
    assert again.computed == 0 and again.cached == 8
    assert [r["cost"] for r in again.rows] == [r["cost"] for r in res.rows]
    # A changed setting recomputes only what it touches.
    changed = parse_study({**small.raw, "controllers": [{"name": "proportional", "label": "P",
                                                         "gain": [10.0, 400.0]}]}, source="mem")
    part = run_study(changed, out, jobs=1, report=False)
    assert part.computed == 2 and part.cached == 6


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
        run_study(small, out, jobs=1, report=False)
    assert len(list((out / "trajectories").glob("*.json"))) == 3
    assert not list((out / "trajectories").glob("*.tmp"))
    monkeypatch.setattr(runner_mod, "execute_task", real)
    res = run_study(small, out, jobs=1, report=False)
    assert res.ok and res.computed == 5 and res.cached == 3


class Exploding(Controller):
    name = "exploding"
    description = "raises in setup (test plugin)"

    def __init__(self, *, when: float = 0.0):
        self.when = when

    def _setup(self, plant, grid, sensors):
        raise RuntimeError("plugin bug")

    def _command(self, t, y):
        return np.zeros(len(y))


def test_failing_case_is_recorded_and_others_complete(tmp_path, monkeypatch, capsys):
    from gustctl.controllers import registry
    monkeypatch.setitem(registry._BUILTINS if hasattr(registry, "_BUILTINS") else {}, "exploding", Exploding)
    monkeypatch.setattr(registry, "available_controllers",
                        lambda _orig=registry.available_controllers: {**_orig(), "exploding": Exploding})
    monkeypatch.setattr(registry, "get_controller",
                        lambda name, _orig=registry.get_controller: Exploding if name == "exploding" else _orig(name))
    path = write(tmp_path, """
        name = "boom"
        steps = 100
        [[controllers]]
        name = "exploding"
        [[controllers]]
        name = "proportional"
        gain = 10.0
        [[cases]]
        gust_ratios = [0.5]
    """)
    res = run_study(load_study(path), tmp_path / "out", jobs=1, report=False)
    assert not res.ok and len(res.failures) == 1
    f = res.failures[0]
    assert f["controller"] == "exploding" and "plugin bug" in f["error"]
    assert {r["controller"] for r in res.rows} == {"none", "optimal", "proportional"}
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert "plugin bug" in data["failures"][0]["error"]
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-report", "--jobs", "1"]) == 1
    assert "plugin bug" in capsys.readouterr().err


def test_process_pool_matches_serial(small, tmp_path):
    a = run_study(small, tmp_path / "a", jobs=1, report=False)
    b = run_study(small, tmp_path / "b", jobs=2, report=False)
    assert [(r["case"], r["controller"], r["cost"]) for r in a.rows] == \
           [(r["case"], r["controller"], r["cost"]) for r in b.rows]


def test_dask_local_cluster_matches_serial(small, tmp_path):
    pytest.importorskip("distributed")
    a = run_study(small, tmp_path / "a", jobs=1, report=False)
    d = run_study(small, tmp_path / "d", jobs=2, executor="dask", report=False)
    assert [(r["case"], r["controller"], r["cost"], r["u_distance"]) for r in a.rows] == \
           [(r["case"], r["controller"], r["cost"], r["u_distance"]) for r in d.rows]


def test_cli_run_list_and_errors(tmp_path, capsys):
    assert main(["run", "--list"]) == 0
    assert "paper.toml" in capsys.readouterr().out
    bad = write(tmp_path, 'name = "x"\n', "bad.toml")
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "cases" in err
    assert main(["run"]) == 2


def test_progress_bar_only_on_a_terminal():
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    quiet = io.StringIO()
    bar = runner_mod._Progress(3, stream=quiet)
    bar.update(True)
    bar.close()
    assert quiet.getvalue() == ""
    tty = Tty()
    bar = runner_mod._Progress(3, stream=tty)
    bar.update(True)
    bar.update(False)
    bar.close()
    out = tty.getvalue()
    assert "2/3 done, 1 failed" in out and "s left" in out and out.endswith("\n")
