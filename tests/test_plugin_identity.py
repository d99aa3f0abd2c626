"""Issue #32, items 1 and 9: a controller plugin's identity (part of every task's cache key)
covers every source file of its distribution or top-level package, however it is registered and
whenever its modules are imported; a plugin that fails to load is one line on stderr.

The plugins are written into a temporary folder on ``sys.path`` (a subprocess gets it through
``PYTHONPATH``), with a ``.dist-info`` folder that advertises the entry point, as
``tests/test_reliability.py`` does."""

import importlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gustctl.controllers import registry

TREE = str(Path(__file__).resolve().parents[1])

# ---- item 1: the README's own form, `my_package:Class`, run twice into one folder -------------
#: A plugin package: the class in ``__init__``, its gain read from ``helper``, and an offset from
#: ``lazy``, a module imported only inside ``_setup`` (so only in the worker that runs the task).
PACKAGE = {
    "__init__.py": '''
        from gustctl.controllers import Controller

        from . import helper


        class Law(Controller):
            name = "idlaw"
            description = "lift feedback whose gain lives in another module (identity test plugin)"

            def __init__(self):
                pass

            def _setup(self, plant, grid, sensors):
                from . import lazy

                self.offset_ = lazy.OFFSET

            def _command(self, t, y):
                return -helper.GAIN * (y[:, 0] - 0.39) + self.offset_
        ''',
    "helper.py": "GAIN = 1.0\n",
    "lazy.py": "OFFSET = 0.0\n",
}

STUDY = """\
name = "identity"
steps = 100
sample_rate = 100.0

[[controllers]]
name = "idlaw"

[[cases]]
gust_ratios = [0.5]
"""


def _dist_info(site, dist, entry_points="", files=()):
    """A ``.dist-info`` folder in ``site``: ``dist`` 0.1, its entry points and its RECORD."""
    info = site / f"{dist.replace('-', '_')}-0.1.dist-info"            # the folder's name is normalised
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    if entry_points:
        (info / "entry_points.txt").write_text(f"[gustctl.controllers]\n{entry_points}\n")
    if files:
        (info / "RECORD").write_text("".join(f"{f},,\n" for f in files))


def _env(site):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([TREE, str(site)])}
    env.pop(registry.DISABLE_ENV, None)
    return env


@pytest.fixture
def package_plugin(tmp_path):
    """The environment of a subprocess that has the package plugin ``idlaw`` installed."""
    pkg = tmp_path / "site" / "gustctl_identity_demo"
    pkg.mkdir(parents=True)
    for name, text in PACKAGE.items():
        (pkg / name).write_text(textwrap.dedent(text))
    (tmp_path / "site" / "unrelated.py").write_text("VALUE = 1\n")          # beside it, not in it
    _dist_info(tmp_path / "site", "gustctl-identity-demo", "idlaw = gustctl_identity_demo:Law")
    (tmp_path / "identity.toml").write_text(STUDY)
    return _env(tmp_path / "site")


def _run(tmp_path, env, out="out"):
    """``gustctl run`` in a subprocess: (tasks computed, J of the plugin's row)."""
    proc = subprocess.run([sys.executable, "-m", "gustctl", "run", str(tmp_path / "identity.toml"), "--out",
                           str(tmp_path / out), "--jobs", "1", "--no-report", "--no-progress"],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    results = json.loads((tmp_path / out / "results.json").read_text())
    cost = next(r["cost"] for r in results["rows"] if r["controller"] == "idlaw")
    return results["run"]["computed"], cost


def _edit(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


@pytest.mark.slow
def test_an_edit_anywhere_in_a_plugin_package_is_recomputed(tmp_path, package_plugin):
    pkg = tmp_path / "site" / "gustctl_identity_demo"
    computed, j0 = _run(tmp_path, package_plugin)
    assert computed > 2
    assert _run(tmp_path, package_plugin) == (0, j0)                  # nothing changed: all cached
    steps = [(pkg / "helper.py", "GAIN = 1.0", "GAIN = 5.0"),        # a module the class imports
             (pkg / "lazy.py", "OFFSET = 0.0", "OFFSET = 0.5"),      # imported inside _setup only
             (pkg / "__init__.py", "+ self.offset_", "+ 2.0 * self.offset_")]     # the class itself
    costs = [j0]
    for path, old, new in steps:
        _edit(path, old, new)
        computed, cost = _run(tmp_path, package_plugin)
        assert computed == 2, f"{path.name}: {computed} tasks computed"             # its run and its bound
        assert cost not in costs, f"{path.name}: J {cost} is a stale result"
        costs.append(cost)
    _edit(tmp_path / "site" / "unrelated.py", "VALUE = 1", "VALUE = 22")
    assert _run(tmp_path, package_plugin) == (0, costs[-1])           # outside the package: cached
    assert _run(tmp_path, package_plugin, out="clean")[1] == costs[-1]   # what a clean run computes


# ---- item 1: every way a plugin's code can be laid out, in this process ----------------------
def _import(tmp_path, monkeypatch, files, module):
    """Write ``files`` under ``tmp_path/site``, put it on sys.path and import ``module``."""
    site = tmp_path / "site"
    for rel, text in files.items():
        (site / rel).parent.mkdir(parents=True, exist_ok=True)
        (site / rel).write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(site))
    return importlib.import_module(module), site


LAW = '''
    from gustctl.controllers import Controller


    class Law(Controller):
        name = "{name}"

        def __init__(self):
            pass

        def _command(self, t, y):
            return -(y[:, 0] - 0.39)
    '''


def _code(cls):
    return registry.controller_identity(cls)["code"]


@pytest.mark.parametrize("files, module, edited", [
    # the class in a package's __init__ (``pkg:Law``), a sibling module never imported
    ({"idpkg_a/__init__.py": LAW.format(name="ida"), "idpkg_a/later.py": "X = 1\n"}, "idpkg_a", "idpkg_a/later.py"),
    # the class in a submodule (``pkg.control:Law``), a module of a subpackage never imported
    ({"idpkg_b/__init__.py": "", "idpkg_b/control.py": LAW.format(name="idb"), "idpkg_b/sub/__init__.py": "",
      "idpkg_b/sub/deep.py": "X = 1\n"}, "idpkg_b.control", "idpkg_b/sub/deep.py"),
    # a single-file module (``my_module:Law``): the file itself, an edit that loads nothing new
    ({"idmodule_c.py": LAW.format(name="idc")}, "idmodule_c", "idmodule_c.py"),
])
def test_every_source_file_of_the_package_counts_imported_or_not(tmp_path, monkeypatch, files, module, edited):
    mod, site = _import(tmp_path, monkeypatch, {**files, "beside.py": "X = 1\n"}, module)
    before = _code(mod.Law)
    (site / "beside.py").write_text("X = 22\n")                       # beside it on sys.path: no change
    assert _code(mod.Law) == before
    (site / edited).write_text((site / edited).read_text() + "\n# edited\n")       # seen in this process too
    assert _code(mod.Law) != before


def test_every_top_level_module_of_the_distribution_counts(tmp_path, monkeypatch):
    files = {"iddist_core/__init__.py": LAW.format(name="idd"), "iddist_extra.py": "X = 1\n"}
    mod, site = _import(tmp_path, monkeypatch, files, "iddist_core")
    _dist_info(site, "iddist", files=list(files))
    monkeypatch.setitem(registry._registered, "idd", mod.Law)           # register_controller(Law, "idd")
    ident = registry.controller_identity(mod.Law)
    assert (ident["name"], ident["distribution"], ident["version"]) == ("idd", "iddist", "0.1")
    assert "iddist_extra" not in sys.modules
    (site / "iddist_extra.py").write_text("X = 22\n")                 # never imported, but installed with it
    assert _code(mod.Law) != ident["code"]


# ---- item 9: a plugin that fails to load is one line ------------------------------------------
@pytest.fixture
def broken_plugin(tmp_path):
    """The environment of a subprocess with a plugin, ``warp``, whose module raises at import."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "gustctl_warp_demo.py").write_text("raise ImportError('missing warp_core')\n")
    _dist_info(site, "gustctl-warp-demo", "warp = gustctl_warp_demo:Law")
    return _env(site)


def _gustctl(env, *args):
    proc = subprocess.run([sys.executable, "-m", "gustctl", *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=300)
    return proc.returncode, proc.stderr.strip().splitlines()


@pytest.mark.slow
def test_asking_for_a_plugin_that_failed_to_load_is_one_error_line(broken_plugin):
    status, lines = _gustctl(broken_plugin, "simulate", "--steps", "100", "--controller", "warp")
    assert status == 2 and len(lines) == 1, lines                    # 2: bad input (EXIT_CODES)
    assert lines[0].startswith("gustctl simulate: error:") and "'warp'" in lines[0]
    assert "missing warp_core" in lines[0] and "Traceback" not in lines[0]


@pytest.mark.slow
def test_a_study_naming_a_plugin_that_failed_to_load_is_one_error_line(tmp_path, broken_plugin):
    (tmp_path / "s.toml").write_text(STUDY.replace('"idlaw"', '"warp"'))
    status, lines = _gustctl(broken_plugin, "run", tmp_path / "s.toml", "--out", tmp_path / "out", "--no-report")
    assert status == 2 and len(lines) == 1, lines
    assert lines[0].startswith("gustctl run: error:") and "'warp'" in lines[0] and "missing warp_core" in lines[0]


@pytest.mark.slow
def test_a_report_drawn_in_two_processes_warns_once(tmp_path, broken_plugin):
    (tmp_path / "s.toml").write_text(STUDY.replace('name = "idlaw"', 'name = "proportional"\ngain = 10.0'))
    status, lines = _gustctl(broken_plugin, "run", tmp_path / "s.toml", "--out", tmp_path / "out", "--no-report",
                             "--no-progress", "--jobs", "1")
    assert status == 0 and len(lines) == 1 and "'warp'" in lines[0], lines
    status, lines = _gustctl(broken_plugin, "report", tmp_path / "out")          # HTML here, PDF in a fork
    assert status == 0 and len(lines) == 1, lines
    assert lines[0].startswith("gustctl: warning: controller plugin 'warp'") and "missing warp_core" in lines[0]
