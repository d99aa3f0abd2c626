"""Hostile inputs and faults of issue #23, each run as a user would run it, with its expected outcome.

Every trial runs ``python -m gustctl ...`` in a fresh folder and checks what the README promises:
the exit status, one line on stderr for bad input (no traceback, no "internal error", no leaked
warning), nothing written, changed or deleted outside the output (a sentinel folder beside it and
everything else in the trial's folder are compared before and after), no hang (each trial has a
time limit), and the trial's own check (results equal to a clean run, a plugin named, ...).

    python benchmarks/trial_hostile.py               # every trial; a summary line per trial
    python benchmarks/trial_hostile.py -k plugin -v  # the trials whose name contains 'plugin', with output
    python benchmarks/trial_hostile.py --list

The 296 cases of the issue are kept apart from the project; these aim at the same causes, one or
more trials per bullet of the issue. Exit status 0 when every trial passes.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable

# ---- study files ------------------------------------------------------------------------------
BASE = {"name": "t", "steps": 100, "sample_rate": 100.0,
        "controllers": [{"name": "proportional", "label": "P", "gain": 10.0}],
        "cases": [{"gust_ratios": [0.5]}]}


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return {float("inf"): "inf", float("-inf"): "-inf"}.get(v, "nan" if v != v else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_text(study: dict[str, Any]) -> str:
    """A study dict as TOML: scalars and inline values first, then tables and arrays of tables."""
    lines, tables = [], []
    for k, v in study.items():
        if isinstance(v, dict):
            tables.append((f"[{k}]", v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.extend((f"[[{k}]]", x) for x in v)
        else:
            lines.append(f"{json.dumps(k)} = {toml_value(v)}")
    for head, body in tables:
        lines.append(head)
        lines.extend(f"{json.dumps(k)} = {toml_value(x)}" for k, x in body.items())
    return "\n".join(lines) + "\n"


def study_with(path: str, value: Any, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """A copy of ``base`` with the value at ``path`` (``"cases.0.seeds"``, ``"steps"``) set."""
    study = json.loads(json.dumps(base or BASE))
    node: Any = study
    parts = path.split(".")
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node.setdefault(p, {})
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return study


# ---- plugins ----------------------------------------------------------------------------------
PLUGINS = '''
import os, sys, time
import numpy as np
from gustctl.controllers import Controller

GAIN = {gain!r}


class _Zero(Controller):
    description = "hostile test plugin"

    def __init__(self, *, tag=0):
        self.tag = tag

    def _command(self, t, y):
        return np.zeros(len(y))


class Sleepy(_Zero):
    name = "sleepy"

    def _command(self, t, y):
        time.sleep(10 ** 6)


class Exit9(_Zero):
    name = "exit9"

    def _command(self, t, y):
        os._exit(9)


class KbInt(_Zero):
    name = "kbint"

    def _command(self, t, y):
        raise KeyboardInterrupt


class SysExit7(_Zero):
    name = "sysexit7"

    def _command(self, t, y):
        sys.exit(7)


class SetupRaise(_Zero):
    name = "setupraise"

    def _setup(self, plant, grid, sensors):
        raise RuntimeError("plugin bug in setup")


class WrongShape(_Zero):
    name = "wrongshape"

    def _command(self, t, y):
        return np.zeros(len(y) + 1)


class Chdir(_Zero):
    name = "chdir"

    def _setup(self, plant, grid, sensors):
        os.chdir(os.environ["HOSTILE_ELSEWHERE"])


class NanLaw(_Zero):
    name = "nanlaw"

    def _command(self, t, y):
        return np.full(len(y), np.nan)


class Segfault(_Zero):
    name = "segfault"

    def _command(self, t, y):
        import signal
        os.kill(os.getpid(), signal.SIGSEGV)


class InfLaw(_Zero):
    name = "inflaw"

    def _command(self, t, y):
        return np.full(len(y), np.inf)


class InitExit(_Zero):
    name = "initexit"

    def __init__(self, *, tag=0):
        sys.exit(5)


class Editable(_Zero):
    name = "editable"

    def _command(self, t, y):
        return -GAIN * (y[:, 0] - 0.39)
'''

ENTRY_POINTS = {"sleepy": "Sleepy", "exit9": "Exit9", "kbint": "KbInt", "sysexit7": "SysExit7",
                "setupraise": "SetupRaise", "wrongshape": "WrongShape", "chdir": "Chdir", "nanlaw": "NanLaw",
                "editable": "Editable", "segfault": "Segfault", "inflaw": "InfLaw",
                "initexit": "InitExit"}


def make_site(where: Path, *, gain: float = 0.0, broken: bool = False) -> Path:
    """A folder with the plugin module and its distribution's entry points (put it on PYTHONPATH)."""
    site = where / "site"
    dist = site / "gustctl_hostile_plugins-0.1.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (site / "gustctl_hostile_plugins.py").write_text(PLUGINS.format(gain=gain))
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: gustctl-hostile-plugins\nVersion: 0.1\n")
    eps = "".join(f"{n} = gustctl_hostile_plugins:{c}\n" for n, c in ENTRY_POINTS.items())
    if broken:
        (site / "gustctl_broken_plugin.py").write_text("raise ImportError('missing dependency warp_core')\n")
        eps += "broken = gustctl_broken_plugin:Law\n"
    (dist / "entry_points.txt").write_text("[gustctl.controllers]\n" + eps)
    return site


# ---- trials -----------------------------------------------------------------------------------
@dataclass
class Ctx:
    """What a trial's setup and check see."""

    root: Path          # the trial's folder
    work: Path          # cwd of the command
    outside: Path       # a sentinel folder: nothing in it may change
    env: dict[str, str]
    proc: subprocess.CompletedProcess | None = None
    elapsed: float = 0.0
    data: dict[str, Any] = field(default_factory=dict)

    def write(self, name: str, text: str | dict) -> Path:
        p = self.work / name
        p.write_text(text if isinstance(text, str) else toml_text(text))
        return p

    def gustctl(self, *args: str, timeout: float = 120, env: dict[str, str] | None = None
                ) -> subprocess.CompletedProcess:
        return subprocess.run([PY, "-m", "gustctl", *args], cwd=self.work, env=env or self.env, text=True,
                              capture_output=True, timeout=timeout)


@dataclass
class Trial:
    name: str
    item: int
    argv: list[str] | Callable[[Ctx], list[str]]
    expect: tuple[int, ...]
    setup: Callable[[Ctx], None] | None = None
    check: Callable[[Ctx], str | None] | None = None
    timeout: float = 90.0
    one_line: bool | None = None        # default: for exit 2 and 3
    plugins: bool = False
    allowed: tuple[str, ...] = ()       # paths (relative to work) that may be written besides out*/


TRIALS: list[Trial] = []


def trial(*args, **kw) -> None:
    TRIALS.append(Trial(*args, **kw))


def base(ctx: Ctx, study: dict | None = None, name: str = "s.toml") -> Path:
    return ctx.write(name, study or BASE)


#: results.csv columns that are the machine's (computation times): two clean runs differ in them.
_MACHINE_COLUMNS = {"wall_s", *(f"{k}{s}" for k in ("command_median_s", "command_p99_s", "deadline_misses",
                                                   "prepare_deadline_misses") for s in ("", "_std"))}


def rows(path: Path) -> list[tuple]:
    with open(path, newline="") as fh:
        return sorted(tuple(sorted((k, v) for k, v in r.items() if k not in _MACHINE_COLUMNS)) for r in csv.DictReader(fh))


def clean_rows(ctx: Ctx, study_file: str = "s.toml") -> list[tuple]:
    """results.csv rows of a clean run of the study into a folder of their own."""
    folder = ctx.root / "clean"
    if not folder.exists():
        p = ctx.gustctl("run", study_file, "--out", str(folder), "--no-report", "--jobs", "1")
        if p.returncode != 0:
            raise RuntimeError(f"clean run failed: {p.stderr}")
    return rows(folder / "results.csv")


def first_run(ctx: Ctx, *extra: str) -> None:
    base(ctx)
    p = ctx.gustctl("run", "s.toml", "--out", "out", "--no-report", "--jobs", "1", *extra)
    if p.returncode != 0:
        raise RuntimeError(f"first run failed ({p.returncode}): {p.stderr}")


RUN = ["run", "s.toml", "--out", "out", "--no-report", "--jobs", "1"]


# -- 1. nothing written or deleted outside the output ----------------------------------------
def _traj_symlink(ctx: Ctx) -> None:
    base(ctx)
    (ctx.outside / "data").mkdir()
    (ctx.outside / "data" / "thesis.json").write_text('{"chapter": 1}')
    (ctx.outside / "data" / ".draft.tmp").write_text("keep me")
    (ctx.work / "out").mkdir()
    (ctx.work / "out" / "trajectories").symlink_to(ctx.outside / "data")


trial("symlinked trajectories/ is refused, its target untouched", 1, RUN, (2,), _traj_symlink)


def _file_links(names: list[str], command: str = "run") -> Callable[[Ctx], None]:
    def setup(ctx: Ctx) -> None:
        first_run(ctx) if command == "report" else base(ctx)
        out = ctx.work / "out"
        out.mkdir(exist_ok=True)
        if command == "run":
            (out / "gustctl-results").touch()
        for n in names:
            target = ctx.outside / f"target-{n.strip('.')}"
            target.write_text(f"precious {n}")
            (out / n).unlink(missing_ok=True)
            (out / n).symlink_to(target)
    return setup


for _names in (["study.toml"], ["results.json", "results.csv"]):
    trial(f"run never writes through a symlinked {'/'.join(_names)}", 1, RUN, (0, 2),
          _file_links(_names, "run"))
trial("run never creates a file through a dangling .lock symlink", 1, RUN, (0, 2),
      lambda c: (_file_links(["study.toml"], "run")(c), (c.work / "out" / ".lock").symlink_to(c.outside / "new-lock")))
trial("report never writes through a symlinked index.html or report.pdf", 1, ["report", "out"], (0, 2),
      _file_links(["index.html", "report.pdf"], "report"), timeout=150)


def _trajectory_entry_link(ctx: Ctx) -> None:
    first_run(ctx)
    victim = sorted((ctx.work / "out" / "trajectories").glob("*.json"))[0]
    target = ctx.outside / "linked.json"
    target.write_text(victim.read_text())
    victim.unlink()
    victim.symlink_to(target)


trial("a cached trajectory that is a symlink: its target is left alone", 1, RUN, (0,), _trajectory_entry_link)


def _foreign_folder(ctx: Ctx) -> None:
    base(ctx)
    (ctx.work / "out" / "trajectories").mkdir(parents=True)
    (ctx.work / "out" / "trajectories" / "thesis.json").write_text("{}")
    (ctx.work / "out" / "trajectories" / "0123456789abcdef.json").write_text("{}")
    (ctx.work / "out" / "notes.txt").write_text("mine")


def _unchanged(*names: str) -> Callable[[Ctx], str | None]:
    def check(ctx: Ctx) -> str | None:
        for n in names:
            if not (ctx.work / n).exists():
                return f"{n} was deleted"
        return None
    return check


trial("an existing folder that is not a results folder is refused", 1, RUN, (2,), _foreign_folder,
      _unchanged("out/trajectories/thesis.json", "out/trajectories/0123456789abcdef.json", "out/notes.txt"))
trial("an empty existing folder is used", 1, RUN, (0,), lambda c: (base(c), (c.work / "out").mkdir()))
trial("--out '' is refused", 10, ["run", "s.toml", "--out", "", "--no-report"], (2,), base)
trial("--out a file is refused", 1, ["run", "s.toml", "--out", "afile", "--no-report"], (2,),
      lambda c: (base(c), c.write("afile", "x")), allowed=("afile",))


def _chdir_check(ctx: Ctx) -> str | None:
    if any((ctx.root / "elsewhere").iterdir()):
        return f"files written in the plugin's working directory: {sorted(os.listdir(ctx.root / 'elsewhere'))}"
    if not (ctx.work / "out" / "results.csv").is_file():
        return "no results.csv in --out"
    return None


for _jobs in ("1", "2"):
    trial(f"a plugin that changes directory (--jobs {_jobs}) moves nothing", 1,
          ["run", "s.toml", "--out", "out", "--no-report", "--jobs", _jobs], (0,),
          lambda c: (base(c, study_with("controllers", [{"name": "chdir"}])),
                     (c.root / "elsewhere").mkdir()), _chdir_check, plugins=True)


def _two_studies(ctx: Ctx) -> None:
    base(ctx, study_with("name", "alpha"), "a.toml")
    base(ctx, study_with("controllers.0.gain", 20.0, study_with("name", "beta")), "b.toml")


def _lock_covers_report(ctx: Ctx) -> str | None:
    procs = [subprocess.Popen([PY, "-m", "gustctl", "run", f, "--out", "out", "--jobs", "1"], cwd=ctx.work,
                              env=ctx.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for f in ("a.toml", "b.toml")]
    codes = [p.wait(timeout=300) for p in procs]
    if codes != [0, 0]:
        return f"concurrent runs exited {codes}"
    data = json.loads((ctx.work / "out" / "results.json").read_text())
    name = data["study"]["name"]
    study = (ctx.work / "out" / "study.toml").read_text()
    html = (ctx.work / "out" / "index.html").read_text()
    if f'"{name}"' not in study and f"'{name}'" not in study:
        return f"results.json is {name!r} but study.toml is another study"
    other = {"alpha": "beta", "beta": "alpha"}[name]
    if f">{other}<" in html or f"{other}</" in html or f"study {other}" in html:
        return f"index.html shows {other!r} beside results.json of {name!r}"
    again = ctx.gustctl("run", "b.toml", "--out", "out", "--jobs", "1")
    html = (ctx.work / "out" / "index.html").read_text()
    if again.returncode != 0 or "alpha</" in html:
        return "a re-run of beta leaves alpha's report"
    return None


trial("the lock covers the report: two studies into one folder stay consistent", 1, ["--version"], (0,),
      _two_studies, _lock_covers_report, timeout=400)


# -- 2. a plugin cannot take the run down or hang it --------------------------------------------
def _plugin_study(name: str, **top: Any) -> Callable[[Ctx], None]:
    def setup(ctx: Ctx) -> None:
        study = {**study_with("controllers", [{"name": name}, {"name": "proportional", "label": "P", "gain": 10.0}]),
                 **top}
        study["cases"] = [{"gust_ratios": [0.5, 1.0]}]
        base(ctx, study)
    return setup


def _plugin_failed(name: str, words: str = "") -> Callable[[Ctx], str | None]:
    def check(ctx: Ctx) -> str | None:
        err = ctx.proc.stderr
        if "Traceback" in err:
            return "a traceback on stderr"
        lines = [ln for ln in err.splitlines() if "failed:" in ln and name in ln]
        if not lines:
            return f"no failure line naming plugin {name!r}"
        if words and not any(words in ln for ln in lines):
            return f"failure lines do not say {words!r}: {lines[0]}"
        res = ctx.work / "out" / "results.json"
        if not res.is_file() or not (ctx.work / "out" / "results.csv").is_file():
            return "no results.json / results.csv"
        data = json.loads(res.read_text())
        if {r["controller"] for r in data["rows"]} != {"none", "optimal", "P"}:
            return f"rows {sorted({r['controller'] for r in data['rows']})}"
        if data["study"]["name"] not in (ctx.work / "out" / "study.toml").read_text():
            return "results.json does not match study.toml"
        if len(err.splitlines()) > 6:
            return f"{len(err.splitlines())} lines on stderr"
        return None
    return check


for _jobs in ("1", "2"):
    trial(f"a plugin that sleeps for ever times out (study key, --jobs {_jobs})", 2,
          ["run", "s.toml", "--out", "out", "--no-report", "--jobs", _jobs], (1,),
          _plugin_study("sleepy", task_timeout=3.0), _plugin_failed("sleepy", "time"), plugins=True, timeout=60)
trial("a plugin that sleeps for ever times out (--task-timeout)", 2,
      ["run", "s.toml", "--out", "out", "--no-report", "--jobs", "2", "--task-timeout", "3"], (1,),
      _plugin_study("sleepy"), _plugin_failed("sleepy", "time"), plugins=True, timeout=60)
for _name, _words in (("exit9", "9"), ("kbint", "KeyboardInterrupt"), ("sysexit7", "7"), ("setupraise", "plugin bug"),
                      ("wrongshape", "shape"), ("nanlaw", ""), ("segfault", "signal 11"), ("inflaw", "")):
    for _jobs in ("1", "2"):
        trial(f"plugin {_name} fails alone (--jobs {_jobs})", 2,
              ["run", "s.toml", "--out", "out", "--no-report", "--jobs", _jobs], (1,),
              _plugin_study(_name), _plugin_failed(_name, _words), plugins=True)


def _simulate_blames(name: str) -> Callable[[Ctx], str | None]:
    def check(ctx: Ctx) -> str | None:
        err = ctx.proc.stderr
        if "please report" in err or "internal error" in err:
            return "blames gustctl"
        if name not in err or "plugin" not in err:
            return f"the line does not name plugin {name!r}: {err.strip()}"
        return None
    return check


for _name in ("setupraise", "wrongshape", "sysexit7", "nanlaw", "kbint"):
    trial(f"simulate with plugin {_name}: one line blaming it, exit 3", 2,
          ["simulate", "--controller", _name, "--steps", "100", "--sample-rate", "100"], (3,),
          None, _simulate_blames(_name), plugins=True)


trial("a plugin whose constructor exits is refused at load, one line", 2, RUN, (2,),
      lambda c: base(c, study_with("controllers", [{"name": "initexit"}])),
      lambda c: None if "controllers[0]" in c.proc.stderr and "initexit" in c.proc.stderr else "not named", plugins=True)
trial("simulate with a plugin whose constructor exits: one line, exit 3", 2,
      ["simulate", "--controller", "initexit", "--steps", "100"], (3,), None, plugins=True)


def _broken_env(ctx: Ctx) -> None:
    site = make_site(ctx.root / "broken", broken=True)
    ctx.env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(site)])
    base(ctx)


def _one_warning(ctx: Ctx) -> str | None:
    lines = [ln for ln in ctx.proc.stderr.splitlines() if "broken" in ln]
    if len(lines) != 1:
        return f"{len(lines)} lines about the broken plugin: {lines}"
    if len(ctx.proc.stderr.strip().splitlines()) != 1:
        return f"stderr has {len(ctx.proc.stderr.strip().splitlines())} lines"
    return None


trial("a plugin that fails to load: one line, once (simulate)", 2, ["simulate", "--steps", "100"], (0,), _broken_env,
      _one_warning, one_line=False)
trial("a plugin that fails to load: one line, once (run --jobs 2)", 2,
      ["run", "s.toml", "--out", "out", "--no-report", "--jobs", "2"], (0,), _broken_env, _one_warning,
      one_line=False)


# -- 3. cache entries checked on read ---------------------------------------------------------
def _damage(how: str) -> Callable[[Ctx], None]:
    def setup(ctx: Ctx) -> None:
        first_run(ctx)
        data = json.loads((ctx.work / "out" / "results.json").read_text())
        key = next(r["optimum"] for r in data["rows"])
        path = ctx.work / "out" / "trajectories" / f"{key}.json"
        if how == "fifo":
            path.unlink()
            os.mkfifo(path)
            return
        if how == "folder":
            path.unlink()
            path.mkdir()
            return
        traj = json.loads(path.read_text())
        if how == "numbers":
            traj["cl"] = [v * 1.01 for v in traj["cl"]]
            traj["cost"] = traj["cost"] * 0.5
        elif how == "cut":
            traj["cl"] = traj["cl"][:10]
        elif how == "null":
            traj["cl"] = None
        elif how == "nulls":
            traj["cl"] = [None] * len(traj["cl"])
        path.write_text(json.dumps(traj))
    return setup


def _equals_clean(ctx: Ctx) -> str | None:
    if rows(ctx.work / "out" / "results.csv") != clean_rows(ctx):
        return "results.csv differs from a clean run"
    if "warning" not in ctx.proc.stderr.lower():
        return "no warning about the bad entry"
    return None


for _how in ("numbers", "cut", "null", "nulls", "fifo", "folder"):
    trial(f"a cached optimum with {_how} is recomputed with a warning", 3, RUN, (0,), _damage(_how), _equals_clean,
          one_line=False)


# -- 4. results keyed on code ---------------------------------------------------------------
def _edited_plugin(ctx: Ctx) -> str | None:
    study = study_with("controllers", [{"name": "editable"}])
    base(ctx, study)
    first = ctx.gustctl(*RUN)
    if first.returncode != 0:
        return f"first run exit {first.returncode}: {first.stderr}"
    cost1 = {r["controller"]: r["cost"] for r in json.loads((ctx.work / "out" / "results.json").read_text())["rows"]}
    site = Path(ctx.env["PYTHONPATH"].split(os.pathsep)[-1])
    (site / "gustctl_hostile_plugins.py").write_text(PLUGINS.format(gain=2.0))
    second = ctx.gustctl(*RUN)
    if second.returncode != 0:
        return f"second run exit {second.returncode}: {second.stderr}"
    data = json.loads((ctx.work / "out" / "results.json").read_text())
    cost2 = {r["controller"]: r["cost"] for r in data["rows"]}
    if cost1["editable"] == cost2["editable"]:
        return f"the edited law was served from the cache ({second.stdout.strip()})"
    ids = json.dumps(data["run"])
    if "gustctl-hostile-plugins" not in ids or "0.1" not in ids:
        return "results.json does not record the plugin's distribution and version"
    return None


trial("a plugin edited between two runs is recomputed, and recorded", 4, ["--version"], (0,), None, _edited_plugin,
      plugins=True)


def _counted(expect: str) -> Callable[[Ctx], str | None]:
    def check(ctx: Ctx) -> str | None:
        if expect not in ctx.proc.stdout:
            return f"expected {expect!r} in {ctx.proc.stdout.strip()!r}"
        return None
    return check


trial("run --force recomputes everything", 4, [*RUN, "--force"], (0,), first_run,
      _counted("6 tasks computed, 0 from cache"))          # 3 rows: 2 runs, 2 bounds, 2 yardsticks
trial("run --recompute LABEL recomputes that entry (its run and bound)", 4, [*RUN, "--recompute", "P"], (0,),
      first_run, _counted("2 tasks computed"))
trial("run --recompute of an unknown label is refused", 4, [*RUN, "--recompute", "Q"], (2,), first_run)

# -- 5. bad study values refused at load, naming file, key and range ------------------------------
BAD_VALUES = [
    ("steps", 10_000_000), ("steps", 1), ("steps", 2 ** 70), ("sample_rate", 1e9), ("sample_rate", 1e-3),
    ("sample_rate", 0), ("sample_rate", -5.0), ("sample_rate", float("inf")), ("sample_rate", "fast"),
    ("cases.0.sample_rate", 1e9), ("cases.0.sample_rate", [100.0, 1e-3]), ("cases.0.delay_samples", 10001),
    ("cases.0.delay_samples", -1), ("cases.0.delay_samples", 2 ** 63 - 1), ("cases.0.seeds", [2 ** 63 - 1]),
    ("cases.0.seeds", [-1]), ("cases.0.seeds", [2 ** 53 + 1]), ("cases.0.truth", {"tau1": 1e-308}),
    ("cases.0.truth", {"tau1": 1e308}), ("cases.0.truth", {"chord": 1e308}), ("cases.0.truth", {"speed": 1e-308}),
    ("cases.0.truth", {"q_ref": 2.0}), ("cases.0.truth", {"tau2": -1.0}), ("cases.0.truth", {"sigma": 1e-308}),
    ("overrides.tau1", 1e308), ("overrides.tau1", 1e-308), ("overrides.speed", 1e-308), ("overrides.chord", 1e308),
    ("overrides.theta_ref", 1e308), ("overrides.cl_ref", 1e308), ("overrides.a1", 1e308), ("overrides.q_ref", 1.5),
    ("overrides.pitch_axis", 5.0), ("cases.0.gust_widths", [1e-308]), ("cases.0.gust_widths", [1e308]),
    ("cases.0.gust_ratios", [1e308]), ("cases.0.gust_ratios", [-1e308]), ("cases.0.pitch_axes", [1.5]),
    ("cases.0.noise_cl", [1e308]), ("cases.0.noise_theta", 1e308), ("cases.0.noise_theta_dot", 1e308),
    ("cases.0.noise_cl", [-0.1]), ("cases.0.u_max", [1e-308]), ("cases.0.u_max", [1e308]), ("cases.0.u_max", [-1.0]),
    ("controllers.0.gain", 1e308), ("controllers.0.gain", -1.0), ("controllers.0.gain", [1.0, 1e308]),
    ("optimal.tol", 1e308), ("optimal.tol", 1e-308), ("optimal.tol", 0.0), ("optimal.max_iter", 10 ** 12),
    ("optimal.max_iter", 0), ("task_timeout", -1.0), ("task_timeout", 0), ("task_timeout", float("inf")),
    ("cases.0.gusts", ["top-hat:edge=0.9"]), ("cases.0.gusts", ["von-karman:intensity=1e308"]),
    ("cases.0.gusts", ["von-karman:intensity=0.1,length_scale=1e-308"]), ("cases.0.gusts", ["dryden:seed=-1"]),
]
MPC = {**BASE, "controllers": [{"name": "mpc", "preview": 1.0}], "sample_rate": 50.0}
BAD_MPC = [("controllers.0.preview", 1e308), ("controllers.0.preview", -1.0), ("controllers.0.horizon", 1e-308),
           ("controllers.0.probe_noise", 1e308)]
TVLQR = {**BASE, "controllers": [{"name": "tvlqr"}]}
LQR = {**BASE, "controllers": [{"name": "lqr"}]}


def _refused_naming(key: str) -> Callable[[Ctx], str | None]:
    """The line names the file and every part of the key (``cases[0]`` and ``seeds``)."""
    shown = re.sub(r"\.(\d+)", r"[\1]", key)
    parts = re.findall(r"[A-Za-z_]+(?:\[\d+\])?", shown)

    def check(ctx: Ctx) -> str | None:
        err = ctx.proc.stderr.strip()
        if "s.toml" not in err:
            return f"the line does not name the file: {err}"
        if shown not in err and not all(p in err for p in parts):
            return f"the line does not name the key {shown}: {err}"
        return None
    return check


for _key, _value in BAD_VALUES:
    trial(f"study {_key} = {toml_value(_value)} is refused at load", 5, RUN, (2,),
          lambda c, k=_key, v=_value: base(c, study_with(k, v)), _refused_naming(_key), timeout=30)
for _key, _value in BAD_MPC:
    trial(f"study mpc {_key} = {toml_value(_value)} is refused at load", 5, RUN, (2,),
          lambda c, k=_key, v=_value: base(c, study_with(k, v, MPC)), _refused_naming(_key), timeout=30)
for _key, _value in [("controllers.0.q_cl", 1e308), ("controllers.0.r_u", 1e-308), ("controllers.0.terminal_tol", 1e308)]:
    trial(f"study tvlqr {_key} = {toml_value(_value)} is refused at load", 5, RUN, (2,),
          lambda c, k=_key, v=_value: base(c, study_with(k, v, TVLQR)), _refused_naming(_key), timeout=30)

# -- 6. no internal error, no leaked warning ---------------------------------------------------
WRONG_TYPES = [
    ("preset", [1]), ("preset", 1), ("preset", {"a": 1}), ("optimal.method", ["newton"]), ("optimal.method", 1),
    ("name", 1), ("name", ["a"]), ("description", ["x"]), ("steps", "100"), ("steps", 1.5), ("steps", True),
    ("steps", [100]), ("sample_rate", [100.0]), ("sample_rate", True), ("sample_rate", {"a": 1}), ("overrides", [1]),
    ("overrides.tau1", "x"), ("overrides.tau1", [0.3]), ("overrides.tau1", True), ("overrides.nope", 1.0),
    ("optimal", [1]), ("optimal.tol", "x"), ("optimal.max_iter", 2.5), ("controllers", {"name": "lqr"}),
    ("controllers", "lqr"), ("controllers.0", "lqr"), ("controllers.0.name", 1), ("controllers.0.name", ["lqr"]),
    ("controllers.0.label", 1), ("controllers.0.label", ["a"]), ("controllers.0.gain", "big"),
    ("controllers.0.gain", {"a": 1}), ("controllers.0.gain", [[1.0]]), ("controllers.0.gain", True),
    ("controllers.0.gain", []), ("controllers.0.mode", 1), ("controllers.0.mode", ["solved", 3]),
    ("cases", "x"), ("cases", []), ("cases.0", 1), ("cases.0.gust_ratios", "a"), ("cases.0.gust_ratios", [[1]]),
    ("cases.0.gust_ratios", {"a": 1}), ("cases.0.gust_ratios", [True]), ("cases.0.gust_ratios", []),
    ("cases.0.gusts", [1]), ("cases.0.gusts", ""), ("cases.0.gusts", [["sine-squared"]]), ("cases.0.label", 1),
    ("cases.0.truth", 1), ("cases.0.truth", {"tau1": "a"}), ("cases.0.truth", {"tau1": [[0.3]]}),
    ("cases.0.truth", {"tau1": []}), ("cases.0.truth", {"cl_ref": 0.3}), ("cases.0.seeds", ["a"]),
    ("cases.0.seeds", [1.5]), ("cases.0.seeds", []), ("cases.0.seeds", [True]), ("cases.0.delay_samples", "a"),
    ("cases.0.delay_samples", [1.5]), ("cases.0.u_max", "a"), ("cases.0.u_max", []),
    ("cases.0.noise_theta", [[0.1]]), ("cases.0.noise_theta", "a"),   # a list is a sweep
    ("cases.0.controllers", [1]), ("cases.0.controllers", ["Q"]), ("report", [1]),
    ("report.figures", [1]), ("report.figures", ["versus:colour"]), ("report.figures", [["lift"]]),
    ("report.extra", 1), ("task_timeout", "x"), ("task_timeout", [1.0]), ("unknown_key", 1),
]
for _key, _value in WRONG_TYPES:
    trial(f"study {_key} = {toml_value(_value)} (wrong type): one line, exit 2", 6, RUN, (2,),
          lambda c, k=_key, v=_value: base(c, study_with(k, v)), timeout=30)
trial("report.figures = [] is accepted (no figures)", 10, RUN, (0,),
      lambda c: base(c, study_with("report", {"figures": []})))


def _deep(kind: str) -> Callable[[Ctx], None]:
    def setup(ctx: Ctx) -> None:
        if kind == "array":
            text = 'name = "x"\nsteps = ' + "[" * 5000 + "]" * 5000 + "\n[[cases]]\n"
        elif kind == "table":
            text = 'name = "x"\nsteps = ' + "{a = " * 5000 + "1" + "}" * 5000 + "\n[[cases]]\n"
        elif kind == "dotted":
            text = 'name = "x"\n' + ".".join(["a"] * 40000) + " = 1\n[[cases]]\n"
        elif kind == "description":
            text = toml_text({**BASE, "description": "x" * 10_000_000})
        elif kind == "many-keys":
            text = toml_text(BASE) + "[overrides]\n" + "".join(f"k{i} = 1\n" for i in range(200000))
        ctx.write("s.toml", text)
    return setup


for _kind in ("array", "table", "dotted", "description", "many-keys"):
    trial(f"a study file with a huge {_kind}: refused at once, one line", 6, RUN, (2,), _deep(_kind), timeout=15)
trial("a study path that is /dev/zero is refused without reading it", 6, ["run", "/dev/zero", "--no-report"], (2,),
      timeout=15)
trial("a study path that is a FIFO is refused without waiting", 6, ["run", "fifo.toml", "--no-report"], (2,),
      lambda c: os.mkfifo(c.work / "fifo.toml"), timeout=15, allowed=("fifo.toml",))
trial("a study path that is a folder is refused", 6, ["run", "adir.toml", "--no-report"], (2,),
      lambda c: (c.work / "adir.toml").mkdir(), timeout=15, allowed=("adir.toml",))


def _no_warning(ctx: Ctx) -> str | None:
    if "Warning" in ctx.proc.stderr:
        return "a warning leaked"
    return None


for _args in (["--controller", "proportional", "--noise-cl", "1e308"], ["--gust-width", "1e308"],
              ["--gust-width", "1e-308"], ["--gust-ratio", "1e308"], ["--controller", "proportional", "--u-max", "1e-308"],
              ["--controller", "proportional", "--truth", "tau1=1e-308"], ["--controller", "proportional", "--truth",
                                                                            "speed=1e308"],
              ["--controller", "mpc:preview=1e308", "--sample-rate", "50", "--steps", "100"],
              ["--controller", "proportional:gain=1e308"], ["--controller", "lqr", "--noise-theta", "1e308"],
              ["--gust", "von-karman:intensity=1e308"], ["--gust", "von-karman:length_scale=1e-308"],
              ["--gust", "top-hat:edge=1e-308"]):
    trial(f"simulate {' '.join(_args)}: one line, no warning", 6, ["simulate", *_args], (2, 3), None, _no_warning,
          timeout=60)


# -- 7. bounded resources -----------------------------------------------------------------------
def _rss_under(mib: float) -> Callable[[Ctx], str | None]:
    def check(ctx: Ctx) -> str | None:
        peak = ctx.data.get("peak_mib")
        if peak is not None and peak > mib:
            return f"peak memory {peak:.0f} MiB > {mib:.0f} MiB"
        return None
    return check


trial("simulate --steps 1000000 runs in bounded memory", 7, ["simulate", "--steps", "1000000"], (0,), None,
      _rss_under(1200), timeout=300)
trial("simulate --sample-rate 250000 runs in bounded memory", 7,
      ["simulate", "--controller", "proportional", "--sample-rate", "250000"], (0, 2), None, _rss_under(1200),
      timeout=300)
trial("mpc at --sample-rate 250000 is refused or bounded", 7,
      ["simulate", "--controller", "mpc", "--sample-rate", "250000"], (2,), None, timeout=60)


def _fast_refusal(ctx: Ctx) -> str | None:
    if ctx.elapsed > ctx.data.get("startup", 0.0) + 1.0:
        return f"refused after {ctx.elapsed:.2f} s (startup {ctx.data.get('startup', 0):.2f} s)"
    return None


def _big_sweep(ctx: Ctx) -> None:
    base(ctx, study_with("controllers.0.gain", [float(i + 1) for i in range(30000)]))
    t0 = time.perf_counter()
    ctx.gustctl("run", "missing.toml")
    ctx.data["startup"] = time.perf_counter() - t0


trial("a 30000-value gain sweep is refused in under a second", 7, RUN, (2,), _big_sweep, _fast_refusal)


def _not_dask(ctx: Ctx) -> None:
    base(ctx)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    ctx.data["server"] = srv
    conns = []
    threading.Thread(target=lambda: [conns.append(srv.accept()) for _ in range(8)], daemon=True).start()
    ctx.data["argv"] = ["run", "s.toml", "--out", "out", "--no-report", "--scheduler",
                        f"tcp://127.0.0.1:{srv.getsockname()[1]}"]


def _within(seconds: float) -> Callable[[Ctx], str | None]:
    def check(ctx: Ctx) -> str | None:
        if ctx.elapsed > seconds:
            return f"took {ctx.elapsed:.1f} s"
        return None
    return check


trial("--scheduler at a TCP service that is not Dask fails within seconds", 7, lambda c: c.data["argv"], (2,),
      _not_dask, _within(12), timeout=40)


def _silent_http(ctx: Ctx) -> None:
    _not_dask(ctx)


# -- 8. right answers at the edges --------------------------------------------------------------
def _seeds_once(ctx: Ctx) -> str | None:
    if ctx.proc.returncode == 0:
        data = json.loads((ctx.work / "out" / "results.json").read_text())
        if any(r.get("n_seeds", 1) != 1 for r in data["rows"]):
            return "a duplicate seed counted twice"
    return None


trial("duplicate seeds are refused or counted once", 8, RUN, (0, 2),
      lambda c: base(c, study_with("cases.0.seeds", [0, 0])), _seeds_once)


def _gr0(ctx: Ctx) -> str | None:
    data = json.loads((ctx.work / "out" / "results.json").read_text())
    for r in data["rows"]:
        if r["controller"] == "P":
            for k in ("suppression_db", "cost_ratio_paper"):
                if r.get(k) is not None and abs(r[k]) > 0:
                    return f"gust ratio 0 scored {k} = {r[k]}"
    return None


trial("gust ratio 0 scores as undefined", 8, RUN, (0, 1), lambda c: base(c, study_with("cases.0.gust_ratios", [0.0])),
      _gr0)
trial("optimize --u-max 1e-12 converges (u = 0 is optimal)", 8,
      ["optimize", "--u-max", "1e-12", "--terminal", "free", "--steps", "200"], (0,), None)
trial("optimize --u-max 1e-12 with the fixed terminal state converges (u = 0 is optimal)", 8,
      ["optimize", "--u-max", "1e-12", "--steps", "200"], (0,), None)
trial("a study with u_max = [1e-12] scores its matched bound", 8, RUN, (0,),
      lambda c: base(c, study_with("cases.0.u_max", [1e-12])))

# -- 9. output safety ---------------------------------------------------------------------------


def _no_formula(ctx: Ctx) -> str | None:
    text = (ctx.work / "out" / "results.csv").read_text()
    for row in csv.reader(text.splitlines()):
        for cell in row:
            if cell[:1] in ("=", "+", "-", "@") and not re.fullmatch(r"[-+]?(\d|\.\d|inf|nan)[\w.+-]*", cell):
                return f"formula-like cell {cell!r}"
    return None


for _label in ("=HYPERLINK(\"http://x\")", "+1+1", "-2+3", "@SUM(A1)"):
    trial(f"label {_label} stays text in results.csv", 9, RUN, (0,),
          lambda c, lab=_label: base(c, study_with("controllers.0.label", lab)), _no_formula)
trial("a case label =cmd stays text in results.csv", 9, RUN, (0,),
      lambda c: base(c, study_with("cases.0.label", "=cmd|' /C calc'!A0")), _no_formula)

# -- more hostile paths and options ----------------------------------------------------------
for _value in ("0", "-1", "inf", "nan", "1e9", "x"):
    trial(f"--task-timeout {_value} is refused", 2, [*RUN, f"--task-timeout={_value}"], (2,), base)
trial("--recompute of a swept label recomputes it", 4, [*RUN, "--recompute", "P gain=20"], (0,),
      lambda c: (base(c, study_with("controllers.0.gain", [10.0, 20.0])),
                 c.gustctl(*RUN)), _counted("2 tasks computed"))
trial("report of a folder that is not a results folder writes nothing", 1, ["report", "mine"], (2,),
      lambda c: ((c.work / "mine").mkdir(), (c.work / "mine" / "notes.txt").write_text("x")), allowed=())
trial("report of a folder whose results.json is a FIFO is refused without waiting", 6, ["report", "out"], (2,),
      lambda c: (first_run(c), (c.work / "out" / "results.json").unlink(), os.mkfifo(c.work / "out" / "results.json")),
      timeout=20)
trial("a study path that is a symlink to /dev/zero is refused", 6, ["run", "z.toml", "--no-report"], (2,),
      lambda c: (c.work / "z.toml").symlink_to("/dev/zero"), timeout=15, allowed=("z.toml",))
for _what, _make in (("a FIFO", lambda p: os.mkfifo(p)), ("a folder", lambda p: p.mkdir())):
    trial(f"simulate --json at {_what} is refused, left alone", 1, ["simulate", "--steps", "100", "--json", "t.json"],
          (2,), lambda c, m=_make: m(c.work / "t.json"), timeout=20, allowed=("t.json",))
trial("simulate --json through a symlink writes its target (documented)", 1,
      ["simulate", "--steps", "100", "--json", "link.json"], (0,),
      lambda c: (c.work / "link.json").symlink_to(c.work / "real.json"),
      lambda c: None if (c.work / "real.json").is_file() and (c.work / "link.json").is_symlink() else "not written through",
      allowed=("link.json", "real.json"))
if os.geteuid() != 0:                   # root writes into a read-only folder
    trial("run --out under a read-only folder is refused", 1, ["run", "s.toml", "--out", "ro/out", "--no-report"],
          (2,), lambda c: (base(c), (c.work / "ro").mkdir(), os.chmod(c.work / "ro", 0o555)), allowed=("ro",))

# -- 10. the small ones -------------------------------------------------------------------------
trial("--gust-ratio -inf is refused as a value (not an option)", 10, ["simulate", "--gust-ratio", "-inf"], (2,),
      None, lambda c: None if "finite" in c.proc.stderr else f"not refused as a value: {c.proc.stderr.strip()}")
trial("--terminal-target -1e-3,4e-3 is read as a value", 10,
      ["optimize", "--terminal-target", "-1e-3,4e-3", "--steps", "200"], (0, 3), None,
      lambda c: None if "expected one argument" not in c.proc.stderr else "read as an option")
trial("--gust-ratio -1e-1 is read as a value", 10, ["simulate", "--gust-ratio", "-1e-1", "--steps", "200"], (0,))


# ---- running ----------------------------------------------------------------------------------
def snapshot(root: Path, skip: set[Path]) -> dict[str, tuple]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        d = Path(dirpath)
        dirnames[:] = [n for n in dirnames if d / n not in skip]
        for n in [*filenames, *[x for x in dirnames if (d / x).is_symlink()]]:
            p = d / n
            if p in skip:
                continue
            st = os.lstat(p)
            if stat.S_ISREG(st.st_mode):
                out[str(p)] = ("file", hashlib.sha256(p.read_bytes()).hexdigest())
            elif stat.S_ISLNK(st.st_mode):
                out[str(p)] = ("link", os.readlink(p))
            else:
                out[str(p)] = ("other", stat.S_IFMT(st.st_mode))
    return out


def run_trial(t: Trial, site_root: Path, verbose: bool) -> tuple[bool, str, float]:
    root = Path(tempfile.mkdtemp(prefix="hostile-"))
    try:
        work, outside = root / "work", root / "outside"
        work.mkdir()
        outside.mkdir()
        (outside / "keep.txt").write_text("keep")
        env = {**os.environ, "PYTHONPATH": str(ROOT), "HOSTILE_ELSEWHERE": str(root / "elsewhere")}
        env.pop("GUSTCTL_DEBUG", None)
        if t.plugins:
            env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(make_site(root))])
            env.pop("GUSTCTL_DISABLE_PLUGIN_AUTOLOAD", None)
        ctx = Ctx(root, work, outside, env)
        if t.setup:
            t.setup(ctx)
        argv = t.argv(ctx) if callable(t.argv) else list(t.argv)
        skip = {work / n for n in os.listdir(work) if n.startswith("out")} | {work / "out", root / "clean"}
        skip |= {work / a for a in t.allowed} | {root / "site"}
        before = snapshot(root, skip)
        cmd = [PY, "-m", "gustctl", *argv]
        time_cmd = ["/usr/bin/time", "-f", "%M"] if Path("/usr/bin/time").exists() else []
        t0 = time.perf_counter()
        proc = subprocess.Popen([*time_cmd, *cmd], cwd=work, env=env, text=True, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, start_new_session=True)
        try:
            stdout, stderr = proc.communicate(timeout=t.timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            return False, f"hung (killed after {t.timeout:g} s)", time.perf_counter() - t0
        ctx.elapsed = time.perf_counter() - t0
        if time_cmd:
            lines = stderr.rstrip("\n").split("\n")
            if lines and lines[-1].strip().isdigit():
                ctx.data["peak_mib"] = int(lines[-1]) / 1024
                stderr = "\n".join(lines[:-1]) + ("\n" if len(lines) > 1 else "")
            if stderr.startswith("Command exited with non-zero status") or "Command exited with non-zero status" in stderr:
                stderr = re.sub(r"Command exited with non-zero status \d+\n?", "", stderr)
            if "Command terminated by signal" in stderr:
                stderr = re.sub(r"Command terminated by signal \d+\n?", "", stderr)
        ctx.proc = subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)
        if verbose:
            print(f"    $ gustctl {' '.join(argv)[:200]}\n    exit {proc.returncode}, {ctx.elapsed:.1f} s")
            for ln in (stdout + stderr).strip().splitlines()[:12]:
                print("    | " + ln[:300])
        problems = []
        if proc.returncode not in t.expect:
            problems.append(f"exit {proc.returncode}, expected {'/'.join(map(str, t.expect))}")
        err = stderr.strip()
        for bad in ("Traceback", "internal error", "please report"):
            if bad in err:
                problems.append(f"stderr has {bad!r}")
        if re.search(r"\w+Warning:", err):
            problems.append("a Python warning on stderr")
        one_line = t.one_line if t.one_line is not None else proc.returncode in (2, 3)
        if one_line and len(err.splitlines()) != 1:
            problems.append(f"{len(err.splitlines())} lines on stderr, expected one")
        after = snapshot(root, skip)
        changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
        if changed:
            problems.append("changed outside the output: " + ", ".join(os.path.relpath(c, root) for c in changed[:4]))
        if t.check and not problems:
            try:
                why = t.check(ctx)
            except Exception as exc:  # noqa: BLE001 - a trial that cannot check fails
                why = f"check raised {type(exc).__name__}: {exc}"
            if why:
                problems.append(why)
        if problems and verbose:
            print("    stderr: " + " | ".join(err.splitlines()[:6])[:600])
        return not problems, "; ".join(problems), ctx.elapsed
    finally:
        for dirpath, dirnames, filenames in os.walk(root):
            for n in filenames:
                p = Path(dirpath) / n
                if stat.S_ISFIFO(os.lstat(p).st_mode):
                    p.unlink()
        shutil.rmtree(root, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-k", default="", help="run only trials whose name contains this")
    ap.add_argument("--item", type=int, help="run only the trials of this item of the issue (1-10)")
    ap.add_argument("-v", action="store_true", help="show each command and its output")
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args()
    chosen = [t for t in TRIALS if args.k.lower() in t.name.lower() and (args.item is None or t.item == args.item)]
    if args.list:
        for t in chosen:
            print(f"{t.item:2d}  {t.name}")
        return 0
    site_root = Path(tempfile.mkdtemp(prefix="hostile-site-"))
    passed, by_item = 0, {}
    t_all = time.perf_counter()
    for i, t in enumerate(chosen, 1):
        ok, why, wall = run_trial(t, site_root, args.v)
        passed += ok
        tot = by_item.setdefault(t.item, [0, 0])
        tot[0] += ok
        tot[1] += 1
        print(f"[{i:3d}/{len(chosen)}] {'PASS' if ok else 'FAIL'} ({wall:5.1f} s) item {t.item}: {t.name}"
              + ("" if ok else f"\n          {why}"), flush=True)
    shutil.rmtree(site_root, ignore_errors=True)
    print(f"\n{passed} of {len(chosen)} trials pass ({time.perf_counter() - t_all:.0f} s); by item: "
          + ", ".join(f"{k}: {v[0]}/{v[1]}" for k, v in sorted(by_item.items())))
    return 0 if passed == len(chosen) else 1


if __name__ == "__main__":
    sys.exit(main())
