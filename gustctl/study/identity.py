"""The identity of the code that computes a task: part of every task's cache key.

A stored result is reused only if the code that made it is the code that would make it now:

* built-in computations are named by gustctl's version and a hash of the source files that
  define them (:func:`gustctl_source_hash`: the model, gusts, simulation, optimum, controllers,
  closed loop and :mod:`.compute`; not the command line, the reports or the study file parser,
  which decide what is computed, not how);
* a controller plugin by a hash of its code (:func:`gustctl.controllers.registry.controller_identity`):
  every ``.py`` file of its top-level package (or single-file module) and of the other
  top-level modules its distribution installs, by path inside them and content, imported yet or
  not, and the loaded code of the namespace that defines the class (all the identity a class
  defined in a notebook has). An edit anywhere in the plugin is recomputed, however it is
  registered and wherever it is installed.
  Its distribution's name and version are recorded with the results
  (:func:`study_identities`), not keyed: two installs of the same code compute the same numbers.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path
from typing import Any

__all__ = ["gustctl_source_hash", "task_code", "plugin_name", "plugin_text", "study_identities"]

_PACKAGE = Path(__file__).resolve().parents[1]
#: Source that does not change what a task computes: presentation, I/O and orchestration.
_NOT_COMPUTATION = ("cli/", "report/", "plotting.py", "__main__.py", "study/__init__.py", "study/catalog.py",
                    "study/executors.py", "study/identity.py", "study/progress.py", "study/runner.py",
                    "study/scoring.py", "study/spec.py", "study/store.py", "study/values.py", "study/source.py",
                    "study/schema.py", "study/owners.py", "study/expand.py")


@functools.lru_cache(maxsize=1)
def gustctl_source_hash() -> str:
    """SHA-256 (16 hex digits) of gustctl's computational source files, by path and content."""
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        rel = path.relative_to(_PACKAGE).as_posix()
        if rel.startswith(_NOT_COMPUTATION):
            continue
        h.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def plugin_name(kind: str, payload: dict[str, Any]) -> str | None:
    """The registry name of the plugin controller a task runs, ``None`` for gustctl's own code."""
    from ..controllers.registry import BUILTINS

    if kind != "controller":
        return None
    name = payload.get("controller")
    return None if name in BUILTINS else str(name)


def _identity(name: str) -> dict[str, Any]:
    from ..controllers.registry import controller_identity, get_controller

    try:
        return controller_identity(get_controller(name))
    except ValueError:                   # not loadable here: the task fails when it runs
        return {"name": name, "code": None}


def task_code(kind: str, payload: dict[str, Any]) -> dict[str, Any]:
    """What part of a task's key names the code that computes it."""
    code: dict[str, Any] = {"gustctl": gustctl_source_hash()}
    plugin = plugin_name(kind, payload)
    if plugin is not None:
        code["controller"] = _identity(plugin).get("code")
    return code


def plugin_text(kind: str, payload: dict[str, Any]) -> str:
    """``"controller plugin 'x' (dist 1.0)"`` for a task that runs a plugin, else ``""``."""
    from ..controllers.registry import describe_plugin, get_controller

    plugin = plugin_name(kind, payload)
    if plugin is None:
        return ""
    try:
        return describe_plugin(get_controller(plugin))
    except ValueError:                   # not loadable here
        return f"controller plugin {plugin!r}"


def study_identities(names: list[str]) -> dict[str, Any]:
    """What results.json records about the code: gustctl's version and source hash, and the
    identity of every controller the study runs (a plugin's module, distribution, version, code hash)."""
    from .. import __version__

    return {"gustctl": {"version": __version__, "source": gustctl_source_hash()},
            "controllers": {n: _identity(n) for n in sorted(set(names))}}
