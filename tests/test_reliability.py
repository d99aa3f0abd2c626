"""Issue #23: nothing written outside the output, plugins that cannot take a run down, cache entries
checked on read and keyed on code, study values refused at load by their owners, bounded inputs,
edges, and output safety. Each test can fail; none measures wall time (benchmarks/trial_hostile.py
runs the same causes as a user would, with timings)."""

import csv
import json
import math
import os
import re
import socket
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest

import gustctl as g
from gustctl.cli import main
from gustctl.controllers import registry
from gustctl.controllers.base import Controller
from gustctl.fileio import OutputPathError, write_text_atomic
from gustctl.study import StudyError, load_study, parse_study, run_study, store
from gustctl.study.plan import plan_tasks

SMALL = {"name": "small", "steps": 100, "sample_rate": 100.0,
         "controllers": [{"name": "proportional", "label": "P", "gain": 10.0}],
         "cases": [{"gust_ratios": [0.5]}]}


def study(**changes):
    return parse_study({**SMALL, **changes}, source="mem.toml")


def _table(res):
    return sorted((r["case"], r["controller"], r["cost"]) for r in res.rows)


# ---- 1. nothing written or deleted outside the output --------------------------------------
def test_a_symlinked_trajectories_folder_is_refused_and_left_alone(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "thesis.json").write_text("{}")
    (data / ".draft.tmp").write_text("keep")
    out = store.prepare_folder(tmp_path / "out")         # a results folder whose trajectories/ is a link
    (out / "trajectories").rmdir()
    (out / "trajectories").symlink_to(data)
    with pytest.raises(OutputPathError, match="trajectories is a symlink"):
        run_study(study(), out, jobs=1)
    (out / store.MARKER_FILE).unlink()                 # not a results folder at all: refused too
    with pytest.raises(OutputPathError, match="not a gustctl results folder"):
        run_study(study(), out, jobs=1)
    assert sorted(os.listdir(data)) == [".draft.tmp", "thesis.json"]


def test_symlinks_in_the_folder_are_replaced_never_written_through(tmp_path):
    out = store.prepare_folder(tmp_path / "out")
    targets = {}
    for name in ("study.toml", "results.json", "results.csv"):
        targets[name] = tmp_path / f"precious-{name}"
        targets[name].write_text("precious")
        (out / name).symlink_to(targets[name])
    (out / ".lock").symlink_to(tmp_path / "new-lock")               # dangling: must not be created
    s = load_study(_write(tmp_path, SMALL))
    assert run_study(s, out, jobs=1).ok
    assert all(t.read_text() == "precious" for t in targets.values())
    assert not (tmp_path / "new-lock").exists()
    assert not any((out / n).is_symlink() for n in targets) and json.loads((out / "results.json").read_text())


def test_atomic_writes_replace_a_symlink_unless_asked_to_follow_it(tmp_path):
    target, link = tmp_path / "target.txt", tmp_path / "link.txt"
    target.write_text("old")
    link.symlink_to(target)
    write_text_atomic(link, "new")
    assert target.read_text() == "old" and not link.is_symlink() and link.read_text() == "new"
    link.unlink()
    link.symlink_to(target)
    write_text_atomic(link, "through", follow_symlinks=True)
    assert target.read_text() == "through" and link.is_symlink()


def test_an_unmarked_folder_is_refused_an_empty_one_adopted(tmp_path):
    foreign = tmp_path / "mine"
    (foreign / "trajectories").mkdir(parents=True)
    (foreign / "trajectories" / "0123456789abcdef.json").write_text("{}")
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(OutputPathError, match="not a gustctl results folder"):
        run_study(study(), foreign, jobs=1)
    assert sorted(p.name for p in foreign.rglob("*")) == ["0123456789abcdef.json", "notes.txt", "trajectories"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_study(study(), empty, jobs=1).ok
    assert (empty / store.MARKER_FILE).is_file() and store.is_results_folder(empty)


def test_only_files_gustctl_wrote_are_deleted(tmp_path):
    out = tmp_path / "out"
    run_study(study(), out, jobs=1)
    keep = out / "trajectories" / "thesis.json"
    keep.write_text("{}")
    stale = out / "trajectories" / "fedcba9876543210.json"
    stale.write_text("{}")
    leftover = out / "trajectories" / ".fedcba9876543210.json.abc.tmp"
    leftover.write_text("")
    run_study(study(), out, jobs=1)
    assert keep.exists() and not stale.exists() and not leftover.exists()


def test_the_lock_is_reentrant_and_the_command_holds_it_over_the_report(tmp_path, monkeypatch):
    out = store.prepare_folder(tmp_path / "out")
    with store.locked(out), store.locked(out):          # the CLI holds it, the run takes it again
        pass
    from gustctl.cli import run as run_cli

    held = []
    monkeypatch.setattr(run_cli, "_report", lambda folder, *_: held.append(os.path.realpath(folder) in store._held()))
    assert main(["run", str(_write(tmp_path, SMALL)), "--out", str(out), "--jobs", "1"]) == 0
    assert held == [True]


class _Chdir(Controller):
    name = "chdir-test"
    description = "changes the working directory in setup (test plugin)"

    def __init__(self):
        pass

    def _setup(self, plant, grid, sensors):
        os.chdir(os.environ["ELSEWHERE"])

    def _command(self, t, y):
        return np.zeros(len(y))


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_plugin_that_changes_directory_moves_nothing(tmp_path, monkeypatch, jobs):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.setenv("ELSEWHERE", str(elsewhere))
    monkeypatch.setitem(registry._registered, _Chdir.name, _Chdir)
    monkeypatch.chdir(tmp_path)
    res = run_study(study(controllers=[{"name": _Chdir.name}]), "out", jobs=jobs)
    assert res.ok and Path.cwd() == tmp_path
    assert (tmp_path / "out" / "results.csv").is_file() and not any(elsewhere.iterdir())


def test_cli_refuses_an_empty_out(tmp_path, capsys):
    assert main(["run", str(_write(tmp_path, SMALL)), "--out", "", "--no-report"]) == 2
    assert "--out" in capsys.readouterr().err


# ---- 2. a plugin cannot take the run down or hang it -----------------------------------------
class _Sleepy(Controller):
    name = "sleepy-test"
    description = "sleeps (test plugin)"

    def __init__(self):
        pass

    def _command(self, t, y):
        import time

        time.sleep(60)


class _Interrupting(Controller):
    name = "interrupting-test"
    description = "raises KeyboardInterrupt in its law (test plugin)"

    def __init__(self):
        pass

    def _command(self, t, y):
        raise KeyboardInterrupt


class _Exiting(Controller):
    name = "exiting-test"
    description = "os._exit(9) in its law (test plugin)"

    def __init__(self):
        pass

    def _command(self, t, y):
        os._exit(9)


@pytest.fixture
def hostile(monkeypatch):
    for cls in (_Sleepy, _Interrupting, _Exiting):
        monkeypatch.setitem(registry._registered, cls.name, cls)


@pytest.mark.parametrize("name, jobs, words", [
    pytest.param(_Sleepy.name, 1, "TaskTimeout", marks=pytest.mark.slow),
    pytest.param(_Sleepy.name, 2, "TaskTimeout", marks=pytest.mark.slow),
    (_Interrupting.name, 1, "KeyboardInterrupt"), (_Exiting.name, 1, "died (exit code 9)"),
    (_Exiting.name, 2, "died (exit code 9)"),
])
def test_a_plugin_that_hangs_interrupts_or_exits_fails_alone(tmp_path, hostile, name, jobs, words):
    # The limit is generous for the built-in tasks (a loaded machine must not fail them).
    s = study(controllers=[{"name": name}, {"name": "proportional", "label": "P", "gain": 10.0}], task_timeout=8.0)
    res = run_study(s, tmp_path / "out", jobs=jobs)
    assert [f["controller"] for f in res.failures] == [name]
    assert words in res.failures[0]["error"] and "plugin" in res.failures[0]["error"]
    assert {r["controller"] for r in res.rows} == {"none", "optimal", "P"}
    assert json.loads((tmp_path / "out" / "results.json").read_text())["run"]["task_timeout_s"] == 8.0


def test_task_timeout_is_checked(tmp_path):
    with pytest.raises(StudyError, match=r"task_timeout: task_timeout must be > 0"):
        study(task_timeout=0)
    with pytest.raises(ValueError, match="task_timeout"):
        run_study(study(), tmp_path / "out", task_timeout=-1)


class _Broken(Controller):
    name = "broken-test"
    description = "raises in setup (test plugin)"

    def __init__(self):
        pass

    def _setup(self, plant, grid, sensors):
        raise RuntimeError("plugin bug")


class _BadShape(_Broken):
    name = "badshape-test"

    def _setup(self, plant, grid, sensors):
        pass

    def _command(self, t, y):
        return np.zeros(len(y) + 1)


class _Quits(_BadShape):
    name = "quits-test"

    def _command(self, t, y):
        raise SystemExit(7)


@pytest.mark.parametrize("cls, words", [(_Broken, "RuntimeError: plugin bug"), (_BadShape, "returned shape"),
                                        (_Quits, "sys.exit(7)"), (_Interrupting, "KeyboardInterrupt")])
def test_simulate_blames_a_failing_plugin_in_one_line(monkeypatch, capsys, cls, words):
    monkeypatch.setitem(registry._registered, cls.name, cls)
    assert main(["simulate", "--controller", cls.name, "--steps", "100", "--sample-rate", "100"]) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"controller plugin {cls.name!r}" in err and words in err
    assert "please report" not in err and "internal error" not in err


def test_a_plugin_that_fails_to_load_is_one_line_once(tmp_path):
    site = tmp_path / "site"
    dist = site / "gustctl_broken_demo-0.1.dist-info"
    dist.mkdir(parents=True)
    (site / "gustctl_broken_demo.py").write_text("raise ImportError('missing warp_core')\n")
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: gustctl-broken-demo\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[gustctl.controllers]\nwarp = gustctl_broken_demo:Law\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]), str(site)])}
    env.pop("GUSTCTL_DISABLE_PLUGIN_AUTOLOAD", None)
    proc = subprocess.run([sys.executable, "-m", "gustctl", "simulate", "--steps", "100", "--controller", "lqr"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "warp" in lines[0] and lines[0].startswith("gustctl: warning:")


# ---- 3. cache entries checked on read ------------------------------------------------------
@pytest.mark.parametrize("damage", ["numbers", "cut", "null", "nulls", "fifo", "folder", "no checksum"])
def test_a_changed_cache_entry_is_recomputed_with_a_warning(tmp_path, damage, capsys):
    out = tmp_path / "out"
    clean = run_study(study(), out, jobs=1)
    key = clean.rows[0]["optimum"]
    path = store.trajectory_path(out, key)
    if damage in ("fifo", "folder"):
        path.unlink()
        os.mkfifo(path) if damage == "fifo" else path.mkdir()
    else:
        text = path.read_text()
        data = json.loads(text)
        if damage == "numbers":
            data["cl"] = [v * 1.01 for v in data["cl"]]
        elif damage == "cut":
            data["cl"] = data["cl"][:10]
        elif damage == "null":
            data["cl"] = None
        elif damage == "nulls":
            data["cl"] = [None] * len(data["cl"])
        else:
            data.pop("checksum")
        path.write_text(json.dumps(data))
    capsys.readouterr()
    res = run_study(study(), out, jobs=1)
    assert res.recomputed == [key] and _table(res) == _table(clean)
    assert "warning" in capsys.readouterr().err
    assert run_study(study(), out, jobs=1).computed == 0


def test_the_checksum_covers_the_whole_entry(tmp_path):
    out = tmp_path / "out"
    run_study(study(), out, jobs=1)
    path = next((out / "trajectories").glob("*.json"))
    text = path.read_text()
    assert text.startswith('{"checksum": "')
    store.read_trajectory(out, path.stem)
    path.write_text(text.replace('"cost": ', '"cost": 1', 1))
    with pytest.raises(store.ResultsFormatError, match="checksum"):
        store.read_trajectory(out, path.stem)


# ---- 4. results keyed on code --------------------------------------------------------------
PLUGIN_SOURCE = '''
import numpy as np
from gustctl.controllers import Controller

GAIN = {gain}


class Law(Controller):
    name = "law-test"
    description = "a law whose gain is a module constant (test plugin)"

    def __init__(self):
        pass

    def _command(self, t, y):
        return -GAIN * (y[:, 0] - 0.39)
'''


def _law(gain):
    namespace = {}
    exec(PLUGIN_SOURCE.format(gain=gain), namespace)
    return namespace["Law"]


def test_an_edited_plugin_is_recomputed_and_recorded(tmp_path, monkeypatch):
    monkeypatch.setitem(registry._registered, "law-test", _law(1.0))
    s = study(controllers=[{"name": "law-test"}])
    first = run_study(s, tmp_path / "out", jobs=1)
    monkeypatch.setitem(registry._registered, "law-test", _law(1.0))        # the same code again
    assert run_study(s, tmp_path / "out", jobs=1).computed == 0
    monkeypatch.setitem(registry._registered, "law-test", _law(2.0))        # the law edited
    edited = run_study(s, tmp_path / "out", jobs=1)
    assert edited.computed == 2                                             # its run and its bound
    cost = {r["controller"]: r["cost"] for r in edited.rows}
    assert cost["law-test"] != {r["controller"]: r["cost"] for r in first.rows}["law-test"]
    ident = json.loads((tmp_path / "out" / "results.json").read_text())["run"]["code"]
    assert ident["gustctl"]["version"] == g.__version__ and len(ident["gustctl"]["source"]) == 16
    assert ident["controllers"]["law-test"]["code"] == registry.controller_identity(_law(2.0))["code"]


def test_the_code_hash_ignores_where_the_code_is_written(tmp_path, monkeypatch):
    codes = []
    for folder in ("a", "b"):                  # one module installed in two places (its files are hashed)
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "law_module.py").write_text(PLUGIN_SOURCE.format(gain=1.0))
        monkeypatch.syspath_prepend(str(tmp_path / folder))
        monkeypatch.delitem(sys.modules, "law_module", raising=False)
        import law_module

        codes.append(registry.controller_identity(law_module.Law)["code"])
    assert codes[0] == codes[1]
    assert registry.controller_identity(_law(1.0))["code"] != registry.controller_identity(_law(3.0))["code"]


def test_force_and_recompute(tmp_path):
    s = study(controllers=[{"name": "proportional", "label": "P", "gain": [10.0, 20.0]}])
    out = tmp_path / "out"
    first = run_study(s, out, jobs=1)
    assert run_study(s, out, jobs=1, force=True).computed == first.computed
    assert run_study(s, out, jobs=1, recompute=["P gain=10"]).computed == 2       # a run and its bound
    assert run_study(s, out, jobs=1, recompute=["P"]).computed == 4               # the whole entry
    assert run_study(s, out, jobs=1, recompute=["optimal"]).computed == 1
    with pytest.raises(ValueError, match="no controller labelled 'Q'"):
        run_study(s, out, jobs=1, recompute=["Q"])


# ---- 5. and 6. study values refused at load, by their owners ----------------------------------
@pytest.mark.parametrize("changes, key", [
    ({"steps": 10_000_000}, "steps"),
    ({"sample_rate": 1e9}, "sample_rate"),
    ({"sample_rate": 1e-3}, "sample_rate"),
    ({"cases": [{"delay_samples": 10001}]}, "cases[0].delay_samples"),
    ({"cases": [{"seeds": [2 ** 63 - 1]}]}, "cases[0].seeds[0]"),
    ({"cases": [{"seeds": [0, 0]}]}, "cases[0].seeds[1]"),
    ({"cases": [{"truth": {"tau1": 1e-308}}]}, "cases[0].truth.tau1"),
    ({"cases": [{"truth": {"tau1": 1e-5}}]}, "cases[0].truth.tau1"),
    ({"overrides": {"tau1": 1e308}}, "overrides.tau1"),
    ({"cases": [{"gust_widths": [1e-308]}]}, "cases[0].gust_widths[0]"),
    ({"cases": [{"gust_widths": [1e308]}]}, "cases[0].gust_widths[0]"),
    ({"cases": [{"gust_ratios": [1e7]}]}, "cases[0].gust_ratios[0]"),
    ({"cases": [{"noise_cl": [1e308]}]}, "cases[0].noise_cl[0]"),
    ({"controllers": [{"name": "mpc", "preview": 1e308}]}, "controllers[0].preview"),
    ({"controllers": [{"name": "proportional", "gain": [1.0, -1.0]}]}, "controllers[0].gain[1]"),
    ({"preset": [1]}, "preset"),
    ({"optimal": {"method": ["newton"]}}, "optimal.method"),
    ({"optimal": {"max_iter": 10 ** 12}}, "optimal.max_iter"),
    ({"cases": [{"gusts": ["von-karman:intensity=0.1,length_scale=1e-308"]}]}, "cases[0].gusts[0]"),
])
def test_bad_study_values_are_refused_at_load_naming_the_key(changes, key):
    with pytest.raises(StudyError) as err:
        study(**changes)
    msg = str(err.value)
    parts = re.findall(r"[A-Za-z_]+(?:\[\d+\])?", key)        # "overrides: tau1 ..." names overrides.tau1
    assert msg.startswith("mem.toml: ") and (key in msg or all(p in msg for p in parts)), msg
    assert len(msg.splitlines()) == 1


def test_figures_may_be_empty():
    assert study(report={"figures": []}).figures == ()


@pytest.mark.parametrize("text, words", [
    ('name = "x"\nsteps = ' + "[" * 3000 + "]" * 3000 + "\n", "nested more than"),
    ('name = "x"\nsteps = ' + "{a = " * 3000 + "1" + "}" * 3000 + "\n", "nested more than"),
    ('name = "x"\n' + ".".join(["a"] * 40000) + " = 1\n", "dotted parts"),
    ('name = "x"\ndescription = "' + "x" * 2_000_000 + '"\n', "larger than"),
])
def test_study_files_are_limited_in_size_and_depth(tmp_path, text, words):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(StudyError, match=words):
        load_study(path)


def test_a_fifo_or_device_is_refused_without_reading(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(StudyError, match="it is a FIFO"):
        load_study(fifo)
    with pytest.raises(StudyError, match="it is a device"):
        load_study("/dev/zero")


def test_a_huge_sweep_is_refused_before_it_is_expanded():
    with pytest.raises(StudyError, match="30000 controller settings"):
        study(controllers=[{"name": "proportional", "gain": [float(i + 1) for i in range(30000)]}])


def test_a_huge_grid_is_refused_before_any_case_is_built(monkeypatch):
    """What tests/test_study.py times (a slow test now), counted instead: no case is made."""
    from gustctl.study import spec

    built = []
    from gustctl.study import expand

    real = expand.StudyCase
    monkeypatch.setattr(expand, "StudyCase", lambda *a, **k: built.append(1) or real(*a, **k))
    raw = {"name": "huge", "controllers": [{"name": "proportional", "gain": [1.0, 2.0, 3.0]}],
           "cases": [{"gust_ratios": [0.1 + i / 1000 for i in range(1000)], "gust_widths": [1.0 + i for i in range(60)],
                      "noise_cl": [0.0, 0.01, 0.02], "seeds": [0, 1]}]}
    with pytest.raises(StudyError, match="up to 2400000 tasks, above the limit of 20000"):
        parse_study(raw)
    assert built == []


def test_an_unreachable_scheduler_is_an_executor_error(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    import distributed

    from gustctl.study import executors

    def refuse(*args, **kwargs):
        raise OSError("connection refused")

    monkeypatch.setattr(distributed, "Client", refuse)
    with pytest.raises(executors.ExecutorError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_study(study(), tmp_path / "out", scheduler="tcp://127.0.0.1:9")


def test_user_numbers_are_bounded_in_magnitude(capsys):
    assert main(["simulate", "--noise-cl", "1e308", "--controller", "proportional"]) == 2
    assert main(["simulate", "--controller", "proportional:gain=1e308"]) == 2
    assert main(["simulate", "--gust-width", "1e-308"]) == 2
    err = capsys.readouterr().err
    assert err.count("magnitude") == 3 and "Warning" not in err


# ---- 7. bounded resources ------------------------------------------------------------------
def test_gust_averages_in_blocks_equal_one_block():
    from gustctl import gusts

    gust = g.make_gust("top-hat:edge=0.2", 1.25, 0.3)
    t = np.linspace(-0.5, 3.0, 3 * gusts._CHUNK + 17)
    blocked = gust.chord_averages(t, 0.1, 0.2)
    whole = gust._chord_averages(t, 0.1, 0.2)
    np.testing.assert_array_equal(blocked[0], whole[0])
    np.testing.assert_array_equal(blocked[1], whole[1])


def test_a_run_without_stages_equals_one_with_them():
    from gustctl.simulation import rk4_sampled

    plant = g.case_plant(1.25, 3.0, 0.25)
    grid = g.time_grid(plant, 300)
    u = np.sin(np.arange(300) / 30.0)
    a = rk4_sampled(plant, grid, plant.reference_state, range(300), u)
    b = rk4_sampled(plant, grid, plant.reference_state, range(300), u, store_stages=True)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.cost == b.cost and a.stages is None and b.stages.shape == (300, 4, 3)


def test_a_scheduler_that_is_not_dask_is_refused(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from gustctl.study import executors

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    held = []
    threading.Thread(target=lambda: held.append(srv.accept()), daemon=True).start()
    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 0.5)
    with pytest.raises(executors.ExecutorError, match="Dask scheduler"):
        run_study(study(), tmp_path / "out", scheduler=f"tcp://127.0.0.1:{srv.getsockname()[1]}")
    srv.close()


# ---- 9. output safety ----------------------------------------------------------------------
@pytest.mark.parametrize("label", ["=HYPERLINK(\"x\")", "+1", "-2+3", "@SUM(A1)"])
def test_text_cells_never_start_a_formula(tmp_path, label):
    res = run_study(study(controllers=[{"name": "proportional", "label": label, "gain": 10.0}]), tmp_path / "o", jobs=1)
    assert res.ok
    with open(tmp_path / "o" / "results.csv", newline="") as fh:
        cells = [c for row in csv.reader(fh) for c in row]
    assert "'" + label in cells and label not in cells
    assert json.loads((tmp_path / "o" / "results.json").read_text())["rows"][-1]["controller"] == label


# ---- 10. the small ones ----------------------------------------------------------------------
def test_values_that_read_as_negative_numbers_are_values(capsys):
    assert main(["simulate", "--gust-ratio", "-inf"]) == 2
    assert "finite" in capsys.readouterr().err
    assert main(["simulate", "--gust-ratio", "-0.5", "--steps", "100"]) == 0
    assert main(["optimize", "--terminal-target", "-1e-3,4e-3", "--steps", "100"]) in (0, 3)
    assert "expected one argument" not in capsys.readouterr().err


def _write(tmp_path, data):
    lines = []
    for k, v in data.items():
        if not isinstance(v, list) or not v or not isinstance(v[0], dict):
            lines.append(f"{k} = {json.dumps(v)}")
    for k, v in data.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for entry in v:
                lines.append(f"[[{k}]]")
                lines.extend(f"{a} = {json.dumps(b)}" for a, b in entry.items())
    path = tmp_path / "s.toml"
    path.write_text(textwrap.dedent("\n".join(lines)) + "\n")
    return path


# ---- the fixes asked for by the hostile trials (benchmarks/trial_hostile.py) --------------------------
def test_a_bound_at_round_off_is_an_optimum_not_a_failure():
    plant = g.case_plant()
    res = g.solve_optimal(plant, g.time_grid(plant, 200), u_max=1e-12)
    assert res.converged and "round-off" in res.message and np.max(np.abs(res.u)) <= 1e-12


def test_no_gust_scores_undefined_ratios_not_round_off_ones(tmp_path):
    from gustctl.study import parse_study, run_study

    st = parse_study({"name": "calm", "steps": 100, "controllers": [{"name": "proportional", "label": "P"}],
                      "cases": [{"gust_ratios": [0.0]}]}, source="mem")
    res = run_study(st, tmp_path / "out", jobs=1, progress=False)
    assert res.ok
    p = next(r for r in res.rows if r["controller"] == "P")
    assert math.isnan(p["gap"]) and math.isnan(p["suppression_db"]) and p["cost"] < 1e-20


def test_mpc_refuses_work_it_cannot_finish_and_an_absurd_preview():
    with pytest.raises(ValueError, match="preview must be >= 0 and <= 1000 chords"):
        g.make_controller("mpc:preview=1e5")
    with pytest.raises(ValueError, match="model steps per run, more than the cap"):
        g.simulate_closed_loop(g.case_plant(), "mpc:plan_rate=20000", n_steps=100, sensors=g.Sensors(sample_rate=20000))


def test_simulate_takes_a_grid_in_the_controls_place_and_an_unstable_grid_is_named():
    from gustctl.simulation import check_stable_step

    plant = g.case_plant()
    grid = g.time_grid(plant, 100)
    assert g.simulate(plant, grid).cost == g.simulate(plant, grid=grid).cost
    with pytest.raises(ValueError, match="two grids given"):
        g.simulate(plant, grid, grid=grid)
    stiff = plant.with_model(tau1=1e-300)
    with pytest.raises(ValueError, match="no step count within the cap"):
        check_stable_step(stiff, g.TimeGrid.from_nodes(stiff, grid.t))
