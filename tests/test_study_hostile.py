"""Issue #32, items 2, 6 and 9: repeated values of a study's lists refused at load, task time
limits of any size kept without a traceback, and Dask clusters that go away mid-run (and other
faults) each said in one line. The Dask and subprocess tests are marked slow."""

import json
import signal
import socket
import subprocess
import sys
import time

import pytest

from gustctl.cli import main
from gustctl.hardware import FIELDS
from gustctl.study import StudyError, load_study, parse_study
from gustctl.study import executors
from gustctl.study.plan import Task

SMALL = {"name": "small", "steps": 100, "sample_rate": 100.0,
         "controllers": [{"name": "proportional", "label": "P", "gain": 10.0}],
         "cases": [{"gust_ratios": [0.5]}]}


def study(**changes):
    return parse_study({**SMALL, **changes}, source="mem.toml")


def _refused(**changes) -> str:
    with pytest.raises(StudyError) as err:
        study(**changes)
    msg = str(err.value)
    assert len(msg.splitlines()) == 1 and msg.startswith("mem.toml: "), msg
    return msg


# ---- 2. every list of a study refuses a repeated value, by one validator ------------------------
#: One value of each hardware field a repeat of which must be refused (the field as a list of two).
_HARDWARE_REPEATS = {"sample_rate": [200.0, 200], "u_max": [2.0, 2], "u_rate_max": [50.0, 50.0],
                     "delay_samples": [1, 1], "actuator_tau": [0.02, 0.02], "noise_cl": [0.01, 0.01],
                     "noise_theta": [0.0, -0.0], "noise_theta_dot": [1e-3, 1e-3]}


def test_every_hardware_field_is_covered():
    assert set(_HARDWARE_REPEATS) == {f.name for f in FIELDS}


@pytest.mark.parametrize("changes, key, shown", [
    ({"cases": [{"gust_ratios": [0.5, 0.5]}]}, "cases[0].gust_ratios[1]", "0.5"),
    ({"cases": [{"gust_ratios": [0.5, 1.0, 0.5, 0.5]}]}, "cases[0].gust_ratios[2]", "0.5"),
    ({"cases": [{"gust_widths": [3, 3.0]}]}, "cases[0].gust_widths[1]", "3.0"),
    ({"cases": [{"pitch_axes": [0.25, 0.5, 0.25]}]}, "cases[0].pitch_axes[2]", "0.25"),
    ({"cases": [{"gusts": ["sine-squared", "sine-squared"]}]}, "cases[0].gusts[1]", "'sine-squared'"),
    ({"cases": [{"gusts": ["top-hat:edge=0.3", "top-hat: edge=0.30"]}]}, "cases[0].gusts[1]",
     "'top-hat: edge=0.30'"),
    *[({"cases": [{"gust_ratios": [0.5], name: values}]}, f"cases[0].{name}[1]", repr(values[1]))
      for name, values in _HARDWARE_REPEATS.items()],
    ({"cases": [{"sample_rate": ["continuous", "continuous"]}]}, "cases[0].sample_rate[1]", "'continuous'"),
    ({"cases": [{"u_max": ["none", 2.0, "none"]}]}, "cases[0].u_max[2]", "'none'"),
    ({"cases": [{"truth": {"tau1": [0.3, 0.3]}}]}, "cases[0].truth.tau1[1]", "0.3"),
    ({"cases": [{"truth": {"tau1": [0.3], "tau2": [0.1, 0.12, 0.1]}}]}, "cases[0].truth.tau2[2]", "0.1"),
    ({"cases": [{"seeds": [0, 0]}]}, "cases[0].seeds[1]", "0"),
    ({"controllers": [{"name": "proportional", "label": "P", "gain": [10, 10]}]}, "controllers[0].gain[1]", "10"),
    ({"controllers": [{"name": "proportional", "label": "P", "gain": [10, 10.0]}]}, "controllers[0].gain[1]",
     "10.0"),
    ({"controllers": [{"name": "proportional", "label": "P", "mode": ["solved", "solved"]}]},
     "controllers[0].mode[1]", "'solved'"),
    ({"cases": [{"controllers": ["P", "P"]}]}, "cases[0].controllers[1]", "'P'"),
    ({"report": {"figures": ["lift", "frontier", "lift"]}}, "report.figures[2]", "'lift'"),
])
def test_a_repeated_value_of_any_list_is_refused_naming_the_key_and_the_value(changes, key, shown):
    msg = _refused(**changes)
    assert f"{key}: {shown} is repeated (" in msg and ("twice" in msg or "once" in msg), msg


def test_the_message_of_a_repeat_is_the_one_of_the_issue_and_names_the_first_when_written_differently():
    assert _refused(cases=[{"gust_ratios": [0.5, 0.5]}]) == (
        "mem.toml: cases[0].gust_ratios[1]: 0.5 is repeated (each value is one grid point; a repeat would be "
        "counted twice)")
    msg = _refused(cases=[{"sample_rate": [200.0, 200]}])       # equal as numbers: one value
    assert "cases[0].sample_rate[1]: 200 is repeated (the same as cases[0].sample_rate[0], 200.0:" in msg
    assert "each seed is one realisation" in _refused(cases=[{"seeds": [3, 1, 3]}])


def test_values_that_differ_are_a_grid_and_sweep_labels_read_apart():
    s = study(cases=[{"gust_ratios": [0.5, 1.0], "sample_rate": [200, "continuous"], "u_max": ["none", 2.0]}],
              controllers=[{"name": "proportional", "label": "P", "gain": [1000000, 1000001]}])
    assert len(s.cases) == 8
    assert [c.label for c in s.controllers] == ["P gain=1000000", "P gain=1000001"]
    # the labels of a usual sweep read as they always have (6 significant digits)
    assert [c.label for c in study(controllers=[{"name": "proportional", "gain": [10.0, 100.0, 1000.0]}]).controllers] \
        == ["proportional gain=10", "proportional gain=100", "proportional gain=1000"]


def test_two_groups_of_one_label_may_not_share_a_case():
    twice = [{"label": "a", "gust_ratios": [0.5, 1.0]}, {"label": "a", "gust_ratios": [1.0]}]
    msg = _refused(cases=twice)
    assert msg.startswith("mem.toml: cases[1]: 'GR1_") and "the same as cases[0]" in msg and "distinct labels" in msg
    assert len(study(cases=[{"label": "a", "gust_ratios": [0.5]}, {"label": "a", "gust_ratios": [1.0]}]).cases) == 2
    assert len(study(cases=[twice[0], {"label": "b", "gust_ratios": [1.0]}]).cases) == 3


def test_a_repeat_is_counted_nowhere_because_it_never_loads(tmp_path, capsys):
    """The issue's case: a repeated gust ratio gave 2 seeds of 1 and '2 of 2 seeds miss'."""
    path = tmp_path / "s.toml"
    path.write_text('name = "x"\nsteps = 100\n[[cases]]\ngust_ratios = [0.5, 0.5]\nseeds = [0]\n')
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "s.toml: cases[0].gust_ratios[1]: 0.5 is repeated" in err
    assert not (tmp_path / "o").exists()


# ---- 9c. messages that say what is wrong ----------------------------------------------------------
@pytest.mark.parametrize("controllers, words", [
    ([{"name": "proportional", "label": "P"}, {"name": "lqr", "label": "P"}],
     "controllers[1].label: 'P' is repeated (the same as controllers[0].label: labels must be unique"),
    ([{"name": "lqr"}, {"name": "lqr"}],
     "controllers[1].name: 'lqr' is repeated (the same as controllers[0].name: labels must be unique, and an "
     "entry without one is labelled by its name"),
    ([{"name": "proportional", "label": "P", "gain": [10.0, 20.0]}, {"name": "proportional", "label": "P gain=20"}],
     "controllers[1].label: 'P gain=20' is repeated (the same as controllers[0].label with gain=20:"),
    ([{"name": "none"}], "controllers[0].name: label 'none' names a reference row (the uncontrolled wing)"),
    ([{"name": "lqr", "label": "optimal"}], "controllers[0].label: label 'optimal' names a reference row"),
])
def test_colliding_labels_are_named_with_where_each_comes_from(controllers, words):
    assert words in _refused(controllers=controllers)


def test_a_utf8_byte_order_mark_is_accepted_and_others_are_named(tmp_path):
    text = 'name = "bom"\nsteps = 100\n[[cases]]\ngust_ratios = [0.5]\n'
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert load_study(path).name == "bom" and load_study(path).text == text
    for encoding, name in (("utf-16", "UTF-16"), ("utf-32", "UTF-32")):
        path.write_bytes(text.encode(encoding))
        with pytest.raises(StudyError, match=f"bom.toml: not a text \\(UTF-8\\) study file: it starts with the "
                                             f"byte-order mark of {name}; save it as UTF-8"):
            load_study(path)


@pytest.mark.parametrize("changes, words", [
    ({"sample_rate": [100.0, 200.0]}, "sample_rate: expected one sample rate > 0 [Hz]"),
    ({"cases": [{"pitch_axes": [0.25, 2.0]}]}, "cases[0].pitch_axes[1]: pitch_axis must be >= 0 and <= 1"),
    ([], "the study: expected a table"),
])
def test_refusals_name_the_key_and_the_limit(changes, words):
    with pytest.raises(StudyError) as err:
        parse_study(changes if isinstance(changes, list) else {**SMALL, **changes}, source="mem.toml")
    assert words in str(err.value)


# ---- 6. a time limit of any size, without a traceback --------------------------------------------
def _busy(kind, payload):
    total = 0
    for i in range(payload["n"]):
        total += i * i
    return {"ok": True, "n": payload["n"], "total": total}


def test_the_timer_may_fire_at_any_instant_and_is_always_the_tasks_failure():
    """Limits around the task's own length, so that the signal lands before, in and after it."""
    previous = signal.getsignal(signal.SIGALRM)
    outcomes = set()
    for i, limit in enumerate([1e-30, 1e-12, 1e-6, *(k * 2e-5 for k in range(1, 200))]):
        task = Task("none", {"n": 200 + 7 * i})
        result = executors._in_process(_busy, task, limit)
        assert result["ok"] or "time limit of" in result["error"] and "reached" in result["error"], result
        outcomes.add(result["ok"])
        assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
        assert signal.getsignal(signal.SIGALRM) is previous
    assert outcomes == {True, False}


def test_a_limit_too_small_to_start_fails_each_task_and_the_rest_go_on():
    got = []
    tasks = [Task("none", {"n": n}) for n in (10, 20, 30)]
    executors.run_serial(tasks, lambda t, r: got.append((t.payload["n"], r)), compute=_busy, timeout=1e-30)
    assert [n for n, _ in got] == [10, 20, 30]
    assert all(not r["ok"] and r["error"].startswith("TaskTimeout: time limit of 1e-30 s reached") for _, r in got)


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("args, in_file, limit", [
    (["--jobs", "1", "--task-timeout", "1e-6"], "", "1e-06"),
    (["--task-timeout", "1e-6"], "", "1e-06"),
    (["--jobs", "1"], "task_timeout = 1e-30\n", "1e-30"),
    ([], "task_timeout = 1e-30\n", "1e-30"),
])
def test_a_tiny_time_limit_fails_the_tasks_without_a_traceback(tmp_path, args, in_file, limit):
    path = _write(tmp_path, f'name = "t"\nsteps = 100\n{in_file}[[controllers]]\nname = "proportional"\n'
                            'gain = [10.0, 20.0]\n[[cases]]\ngust_ratios = [0.5]\n')
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "gustctl", "run", str(path), "--out", str(out), "--no-report",
                           "--no-progress", *args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "_Expired" not in proc.stderr
    failures = json.loads((out / "results.json").read_text())["failures"]
    assert failures and all(f"time limit of {limit} s reached" in f["error"] for f in failures)
    assert all(line.startswith("gustctl run: ") for line in proc.stderr.strip().splitlines())


# ---- 9a, 9b. a Dask cluster that goes away mid-run -----------------------------------------------
def test_distributed_logging_stays_off_stderr_for_the_run_and_comes_back(capfd):
    pytest.importorskip("distributed")
    import logging

    logger = logging.getLogger("distributed.client")
    parent = logging.getLogger("distributed")
    before = (parent.handlers[:], parent.propagate)
    with executors.quiet_dask_logs():
        logger.error("scheduler gone")
        logging.getLogger("tornado.application").error("tornado too")
        logging.getLogger("distributed.new.child").critical("a logger made during the run")
    assert capfd.readouterr().err == ""
    assert (parent.handlers, parent.propagate) == before


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.parametrize("kill, words", [("worker", "has no worker left (none connected for 3 s)"),
                                         ("scheduler", "is gone: the connection to it was lost mid-run")])
def test_a_dask_cluster_that_goes_away_ends_the_run_in_one_line_and_a_rerun_resumes(tmp_path, kill, words):
    pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{_free_port()}"
    logs = {name: tmp_path / f"{name}.log" for name in ("scheduler", "worker")}
    procs = {}
    try:
        procs["scheduler"] = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
             address.rsplit(":", 1)[1], "--no-dashboard"], stderr=logs["scheduler"].open("w"))
        _wait_for(lambda: "Scheduler at" in logs["scheduler"].read_text(), 60, "the scheduler")
        procs["worker"] = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--no-nanny", "--nthreads", "1",
             "--no-dashboard"], stderr=logs["worker"].open("w"))
        _wait_for(lambda: "Registered to" in logs["worker"].read_text(), 60, "the worker")
        path = _write(tmp_path, 'name = "t"\nsteps = 200\n[[controllers]]\nname = "proportional"\nlabel = "P"\n'
                                'gain = [10.0, 20.0, 50.0, 100.0, 200.0, 500.0]\n[[cases]]\n'
                                'gust_ratios = [0.5, 1.0]\n')
        out = tmp_path / "out"
        run = subprocess.Popen([sys.executable, "-m", "gustctl", "run", str(path), "--scheduler", address,
                                "--out", str(out), "--no-report", "--no-progress"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        def stored() -> int:
            folder = out / "trajectories"
            return len(list(folder.glob("*.json"))) if folder.is_dir() else 0

        _wait_for(lambda: stored() >= 2 or run.poll() is not None, 120, "two finished tasks")
        assert run.poll() is None, run.communicate()
        procs[kill].send_signal(signal.SIGKILL)
        killed = time.monotonic()
        _, err = run.communicate(timeout=60)
        took = time.monotonic() - killed
    finally:
        for p in procs.values():
            p.kill()
            p.wait()
    # the grace is the connect timeout (3 s); the rest is the poll, the cancel and the process' exit
    assert took < 15, took
    assert run.returncode == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"gustctl run: error: the Dask scheduler at {address} {words}") and \
        "the finished ones are saved: run again to resume" in err
    assert "Traceback" not in err and "distributed." not in err
    finished = stored()
    assert finished >= 2
    # the re-run in a process of its own, as a user would (and as the first run, keyed alike)
    again = subprocess.run([sys.executable, "-m", "gustctl", "run", str(path), "--out", str(out), "--jobs", "1",
                            "--no-report", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert f", {finished} from cache," in again.stdout, again.stdout
