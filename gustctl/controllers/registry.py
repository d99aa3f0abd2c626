"""Controller registry: built-ins plus plugins advertised under the ``gustctl.controllers`` entry point.

A third-party package makes a controller available by subclassing
:class:`~gustctl.controllers.base.Controller` and declaring, in its ``pyproject.toml``::

    [project.entry-points."gustctl.controllers"]
    mylaw = "mypackage.control:MyLaw"

The entry-point name is the registry name. Plugins are loaded on first use of the registry; a
plugin that fails to import, is not a ``Controller`` subclass, or would shadow a built-in is
skipped and listed by :func:`load_errors`; the other controllers stay available. The failure is
reported once per process, in one line (the command line prints it as ``gustctl: warning: ...``):
by a :class:`PluginLoadWarning` naming it, or, when the plugin itself is asked for
(:func:`get_controller`), by the ``ValueError`` that refuses the name, with no warning besides. A
worker process started by :mod:`multiprocessing` leaves the warning to its parent, which loads
the same plugins, so that a command warns once however many processes it forks. Setting the
environment variable ``GUSTCTL_DISABLE_PLUGIN_AUTOLOAD=1`` turns entry-point loading off
(built-ins and controllers added with :func:`register_controller` remain).

:func:`controller_identity` names the code behind a controller (for a plugin: its module, its
distribution and version, and a hash of its code and of every source file of its distribution
or top-level package), which the study cache keys results on.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import importlib.util
import inspect
import math
import multiprocessing
import os
import re
import sys
import types
import warnings
from pathlib import Path
from typing import Any

from .base import Controller
from .lqr import LQRController
from .mpc import MPCController
from .open_loop import NoControl, OptimalController
from .proportional import ProportionalController
from .tvlqr import TVLQRController

__all__ = ["ENTRY_POINT_GROUP", "DISABLE_ENV", "BUILTINS", "PluginLoadWarning", "available_controllers",
           "get_controller", "parse_controller_spec", "make_controller", "register_controller",
           "load_errors", "reload_plugins", "controller_identity", "describe_plugin"]

ENTRY_POINT_GROUP = "gustctl.controllers"
DISABLE_ENV = "GUSTCTL_DISABLE_PLUGIN_AUTOLOAD"

#: The built-in controllers, by name.
BUILTINS: dict[str, type[Controller]] = {
    cls.name: cls for cls in (NoControl, OptimalController, ProportionalController, LQRController,
                             TVLQRController, MPCController)
}

_NAME = re.compile(r"^[a-z][a-z0-9_.\-]*$")


class PluginLoadWarning(RuntimeWarning):
    """A controller plugin could not be loaded (it is skipped, the others stay available)."""


_plugins: dict[str, type[Controller]] | None = None
_errors: dict[str, str] = {}
#: The one-line warning of each plugin that failed to load, and those already reported.
_load_warnings: dict[str, str] = {}
_reported: set[str] = set()
_registered: dict[str, type[Controller]] = {}
#: The distribution (name, version) each entry-point plugin came from.
_dists: dict[str, tuple[str, str]] = {}


def _autoload_disabled() -> bool:
    return os.environ.get(DISABLE_ENV, "").strip().lower() not in ("", "0", "false", "no")


def _load_plugins() -> dict[str, type[Controller]]:
    global _plugins
    if _plugins is not None:
        return _plugins
    plugins: dict[str, type[Controller]] = {}
    _errors.clear()
    _load_warnings.clear()
    _dists.clear()
    if not _autoload_disabled():
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            try:
                if ep.name in BUILTINS:
                    raise ValueError("the name is taken by a built-in controller")
                if not _NAME.match(ep.name):
                    raise ValueError("names are lower case letters, digits, '_', '-', '.'")
                if ep.name in plugins:
                    raise ValueError(f"the name is also advertised by {plugins[ep.name].__module__}")
                obj = ep.load()
                if not (isinstance(obj, type) and issubclass(obj, Controller)):
                    raise TypeError(f"{ep.value} is not a gustctl Controller subclass")
            except BaseException as exc:  # noqa: BLE001 (a broken plugin must not break the others, even by exiting)
                if isinstance(exc, KeyboardInterrupt) and not _raised_by_plugin(exc):
                    raise
                dist = getattr(ep, "dist", None)
                where = f" (from {dist.name})" if dist is not None and getattr(dist, "name", None) else ""
                msg = " ".join(f"{type(exc).__name__}: {exc}".split())
                _errors[ep.name] = f"{ep.value}{where}: {msg}"
                _load_warnings[ep.name] = (f"controller plugin {ep.name!r}{where} failed to load: {msg}; "
                                           "it is skipped (gustctl controllers lists it)")
                continue
            plugins[ep.name] = obj
            dist = getattr(ep, "dist", None)
            if dist is not None and getattr(dist, "name", None):
                _dists[ep.name] = (dist.name, dist.version)
    _plugins = plugins
    return plugins


def _report_load_errors(asked: str | None = None) -> None:
    """Warn, once per process, of each plugin that failed to load.

    Parameters
    ----------
    asked : str, optional
        The name a caller asked for: if that plugin failed to load, the caller's error names it,
        and a warning as well would say it twice.
    """
    if asked in _errors:
        _reported.add(asked)
    if multiprocessing.parent_process() is not None:
        return                  # a worker (the report's PDF child, a pool's): its parent warns
    for name, text in _load_warnings.items():
        if name not in _reported:
            _reported.add(name)
            warnings.warn(text, PluginLoadWarning, stacklevel=4)


def _controllers(asked: str | None = None) -> dict[str, type[Controller]]:
    """The registry table, its load failures reported (see :func:`_report_load_errors`)."""
    plugins = _load_plugins()
    _report_load_errors(asked)
    return {**BUILTINS, **plugins, **_registered}


def _raised_by_plugin(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt was raised by code (not by Ctrl-C): the command line's SIGINT
    handler marks the interrupts it raises."""
    return not getattr(exc, "from_signal", False)


def reload_plugins() -> dict[str, str]:
    """Scan the entry points again (e.g. after installing or editing a plugin); returns
    :func:`load_errors`, and warns again of each plugin that fails to load.

    The per-process caches of :func:`controller_identity` are emptied too: a source file added
    to a plugin since its identity was first computed is seen from now on.
    """
    global _plugins
    _plugins = None
    _reported.clear()
    for cached in (_installed_as, _top_levels, _found, _source_files):
        cached.cache_clear()
    _digests.clear()
    _controllers()
    return load_errors()


def load_errors() -> dict[str, str]:
    """Plugins that failed to load: ``{entry-point name: "module:attr (from dist): error"}``."""
    _load_plugins()
    return dict(_errors)


def register_controller(cls: type[Controller], name: str | None = None) -> type[Controller]:
    """Add a controller class to the registry at run time (usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise TypeError(f"{cls!r} is not a Controller subclass")
    name = name or cls.name
    if not name or not _NAME.match(name):
        raise ValueError(f"invalid controller name {name!r}: lower case letters, digits, '_', '-', '.'")
    if name in BUILTINS:
        raise ValueError(f"{name!r} is a built-in controller")
    _registered[name] = cls
    return cls


def available_controllers() -> dict[str, type[Controller]]:
    """All controllers: ``{name: class}``, built-ins first, then plugins, then registered ones."""
    return _controllers()


def get_controller(name: str) -> type[Controller]:
    """The controller class registered under ``name``; ``ValueError`` lists the valid names (and,
    for a plugin that failed to load, why: then that plugin is not warned of as well)."""
    key = str(name).strip().lower()
    table = _controllers(asked=key)
    if key not in table:
        hint = ""
        if key in _errors:
            hint = f" (plugin {key!r} failed to load: {_errors[key]})"
        raise ValueError(f"unknown controller {name!r}{hint}; valid: {', '.join(table)}")
    return table[key]


def _parse_value(text: str) -> Any:
    t = text.strip()
    low = t.lower()
    if low == "true":
        return True
    if low == "false":
        return False
    if low == "none":
        return None
    try:
        return int(t)
    except ValueError:
        pass
    try:
        x = float(t)
    except ValueError:
        return t
    return x if math.isfinite(x) else t


def parse_controller_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """Split ``"name:key=value,key=value"`` into the name and a settings dict.

    Values that read as integers, floats, booleans (``true``/``false``) or ``none`` are converted;
    anything else stays a string (``make_controller`` then refuses a word or a boolean given to
    a numeric setting). ``ValueError`` on a malformed spec.

    Examples
    --------
    >>> parse_controller_spec("proportional:gain=500,mode=naive")
    ('proportional', {'gain': 500, 'mode': 'naive'})
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"controller spec must be a non-empty string 'name[:key=value,...]', got {spec!r}")
    name, _, rest = spec.strip().partition(":")
    name = name.strip().lower()
    if not name:
        raise ValueError(f"controller spec {spec!r} has no name")
    settings: dict[str, Any] = {}
    if rest.strip():
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            key = key.strip()
            if not eq or not key or not value.strip():
                raise ValueError(f"controller spec {spec!r}: expected key=value, got {item.strip()!r}")
            if key in settings:
                raise ValueError(f"controller spec {spec!r}: setting {key!r} given twice")
            settings[key] = _parse_value(value)
    return name, settings


def make_controller(spec: str | Controller | type[Controller], **settings: Any) -> Controller:
    """A controller from a spec, a name plus keyword settings, a class, or an instance.

    Parameters
    ----------
    spec : str, Controller subclass or Controller
        ``"proportional:gain=500"``, ``"lqr"``, a class, or an instance (returned as is).
    **settings
        More settings (override those of the spec).

    Raises
    ------
    ValueError
        Unknown controller (listing the valid names), unknown setting (listing the valid ones),
        or a bad setting value.
    """
    if isinstance(spec, Controller):
        if settings:
            raise ValueError("settings cannot be applied to a controller instance; use clone()")
        return spec
    if isinstance(spec, type) and issubclass(spec, Controller):
        cls, given = spec, {}
    else:
        name, given = parse_controller_spec(spec)
        cls = get_controller(name)
    given.update(settings)
    valid = cls.setting_names()
    unknown = [k for k in given if k not in valid]
    if unknown:
        raise ValueError(f"unknown setting(s) {', '.join(map(repr, unknown))} for controller "
                         f"{cls.name!r}; valid: {', '.join(valid) if valid else '(none)'}")
    try:
        return cls(**cls.check_setting_types(given))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"controller {cls.name!r}: {exc}") from None


# ---- the identity of a controller's code ---------------------------------------------------------
_SIMPLE = (int, float, complex, str, bytes, bool, type(None))


def _hash_value(h, value: Any, depth: int = 0) -> None:
    """Feed a constant into ``h``: simple values by repr, code objects by :func:`_hash_code`,
    containers element by element (sets sorted, so the hash does not depend on hash seeds)."""
    if isinstance(value, types.CodeType):
        _hash_code(h, value)
    elif isinstance(value, _SIMPLE):
        h.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, (tuple, list)) and depth < 8:
        h.update(f"{type(value).__name__}[".encode())
        for v in value:
            _hash_value(h, v, depth + 1)
        h.update(b"]")
    elif isinstance(value, (set, frozenset)) and depth < 8:
        h.update(("set" + repr(sorted(repr(v) for v in value))).encode())
    elif isinstance(value, dict) and depth < 8:
        h.update(b"{")
        for k in sorted(value, key=repr):
            _hash_value(h, k, depth + 1)
            _hash_value(h, value[k], depth + 1)
        h.update(b"}")
    else:
        h.update(f"<{type(value).__module__}.{type(value).__qualname__}>;".encode())


def _hash_code(h, code: types.CodeType) -> None:
    """Feed a code object into ``h`` by what it does (bytecode, names, constants), not by where it
    is written (file name and line numbers are left out)."""
    h.update(code.co_code)
    h.update(repr((code.co_names, code.co_varnames, code.co_freevars, code.co_cellvars, code.co_argcount,
                   code.co_kwonlyargcount, code.co_flags)).encode())
    for const in code.co_consts:
        _hash_value(h, const)


def _hash_object(h, name: str, obj: Any, seen: set[int]) -> None:
    if id(obj) in seen:
        return
    seen.add(id(obj))
    h.update(f"<{name}>".encode())
    if isinstance(obj, (staticmethod, classmethod)):
        obj = obj.__func__
    if isinstance(obj, property):
        for f in (obj.fget, obj.fset, obj.fdel):
            if f is not None:
                _hash_object(h, name, f, seen)
    elif inspect.isfunction(obj):
        _hash_code(h, obj.__code__)
        _hash_value(h, obj.__defaults__)
        _hash_value(h, obj.__kwdefaults__)
    elif inspect.isclass(obj):
        h.update(obj.__qualname__.encode())
        for key in sorted(vars(obj)):
            if key not in ("__dict__", "__weakref__", "__module__", "__doc__", "__qualname__"):
                _hash_object(h, f"{name}.{key}", vars(obj)[key], seen)
    else:
        _hash_value(h, obj)


def _namespace(cls: type) -> dict[str, Any]:
    """The globals the class's methods run in (its module's, or the dict it was executed in)."""
    for value in vars(cls).values():
        func = value.__func__ if isinstance(value, (staticmethod, classmethod)) else value
        if inspect.isfunction(func):
            return func.__globals__
    module = sys.modules.get(cls.__module__)
    return vars(module) if module is not None else {}


def _hash_loaded_code(h, cls: type) -> None:
    """Feed into ``h`` the loaded code of the namespace ``cls`` was defined in (its module's, or a
    notebook's or ``exec``'s globals): its functions, classes and simple constants.

    That is the only identity of a class with no source file, and it tells a module re-imported
    in a session (whose law the workers forked from it run) from the same file before. Other
    modules are left to their files: which of them are loaded changes while a task runs (one
    imported inside ``_setup``), and a task's key must come out the same in the worker that
    stores its result.
    """
    seen: set[int] = set()
    space = _namespace(cls)
    for key in sorted(space):
        obj = space[key]
        if key.startswith("__") or inspect.ismodule(obj):
            continue
        if inspect.isfunction(obj) or inspect.isclass(obj):
            if getattr(obj, "__module__", None) != space.get("__name__", cls.__module__):
                continue                          # imported from elsewhere (gustctl's own: keyed by its source)
            _hash_object(h, key, obj, seen)
        elif isinstance(obj, _SIMPLE + (tuple, list, dict, set, frozenset)):
            _hash_object(h, key, obj, seen)


# What follows is cached per process, so that the thousands of tasks of a study cost one search
# of the plugin's files and one stat call per file each; reload_plugins() empties the caches.
#: SHA-256 of each source file read, with the (size, mtime) it had: an edited file is read again.
_digests: dict[str, tuple[tuple[int, int], bytes]] = {}


@functools.lru_cache(maxsize=None)
def _installed_as(top: str) -> tuple[str | None, str | None]:
    """The distribution (name, version) that installs the top-level module ``top``, if any."""
    try:
        dists = importlib.metadata.packages_distributions().get(top) or []
        if dists:
            return dists[0], importlib.metadata.version(dists[0])
    except Exception:  # noqa: BLE001 - metadata is provenance, never a reason to fail
        pass
    return None, None


@functools.lru_cache(maxsize=None)
def _top_levels(dist: str) -> tuple[str, ...]:
    """The top-level modules the distribution ``dist`` installs: those its ``top_level.txt``
    declares and the first part of every ``.py`` file its ``RECORD`` lists (an editable install
    lists only its path hook, and declares its packages)."""
    try:
        meta = importlib.metadata.distribution(dist)
        names = set((meta.read_text("top_level.txt") or "").split())
        names.update(f.parts[0] if len(f.parts) > 1 else f.stem for f in meta.files or () if f.suffix == ".py")
    except Exception:  # noqa: BLE001 - unreadable metadata: the class's own package is still hashed
        return ()
    return tuple(sorted(n for n in names if n.isidentifier()))


@functools.lru_cache(maxsize=None)
def _found(top: str) -> tuple[tuple[str, ...], str | None]:
    """Where importing ``top`` would find it (package folders, file), without importing it."""
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        spec = None
    if spec is None:
        return (), None
    return tuple(spec.submodule_search_locations or ()), spec.origin


def _location(top: str) -> tuple[tuple[str, ...], str | None]:
    """The folders (a package's ``__path__``) and the file (its ``__file__``) of the top-level
    module ``top``: where it was loaded from, else where it would be."""
    module = sys.modules.get(top)
    if module is None:
        return _found(top)
    return tuple(getattr(module, "__path__", None) or ()), getattr(module, "__file__", None)


@functools.lru_cache(maxsize=None)
def _source_files(folders: tuple[str, ...], file: str | None) -> tuple[tuple[str, str], ...]:
    """``(path relative to the folder it is imported from, path)`` of every ``.py`` file under a
    package's folders, imported or not, or of a single-file module; sorted."""
    found: list[tuple[str, str]] = []
    for folder in folders:
        base = Path(folder).parent
        for where, subdirs, names in os.walk(folder):      # symlinked folders are not followed: no loops
            subdirs[:] = [d for d in subdirs if d != "__pycache__"]
            found += [(path.relative_to(base).as_posix(), str(path))
                      for path in (Path(where, n) for n in names if n.endswith(".py"))]
    if not folders and file and file.endswith(".py") and os.path.isfile(file):
        found.append((Path(file).name, file))
    return tuple(sorted(found))


def _file_digest(path: str) -> bytes:
    """SHA-256 of a file's bytes, read again only when its size or modification time changed."""
    try:
        st = os.stat(path)
        stamp = (st.st_size, st.st_mtime_ns)
        cached = _digests.get(path)
        if cached is None or cached[0] != stamp:
            cached = _digests[path] = (stamp, hashlib.sha256(Path(path).read_bytes()).digest())
        return cached[1]
    except OSError:                               # deleted since it was found: that is a change too
        return b"missing"


def _code_hash(cls: type, dist: str | None) -> str:
    """SHA-256 (16 hex digits) of the code of a controller class.

    It covers the loaded code (:func:`_hash_loaded_code`) and, by path and content, every source
    file of the class's top-level package (or single-file module) and of the other top-level
    modules of its distribution ``dist``, whether imported yet or not (a module a law imports
    inside ``_setup`` runs only in the worker), so that an edit anywhere in them changes it.
    Paths are relative to the folder on ``sys.path``: where the plugin is installed does not count.
    """
    h = hashlib.sha256()
    _hash_loaded_code(h, cls)
    tops = {cls.__module__.partition(".")[0], *(_top_levels(dist) if dist else ())}
    for top in sorted(tops):
        for rel, path in _source_files(*_location(top)):
            h.update(rel.encode() + b"\0" + _file_digest(path) + b"\0")
    return h.hexdigest()[:16]


def _distribution(name: str, cls: type) -> tuple[str | None, str | None]:
    if name in _dists:
        return _dists[name]
    return _installed_as(cls.__module__.partition(".")[0])


def controller_identity(cls: type[Controller]) -> dict[str, Any]:
    """What code a controller runs.

    Returns
    -------
    dict
        ``{"name", "builtin": True}`` for gustctl's own (keyed by gustctl's source), else
        ``{"name", "module", "class", "distribution", "version", "code"}`` with ``code`` a hash of
        the class's loaded code and of every source file of its distribution or top-level
        package (:func:`_code_hash`), so that an edited plugin gets a new identity however it is
        registered and whenever its modules are imported.
    """
    name = next((n for n, c in available_controllers().items() if c is cls), cls.name)
    if BUILTINS.get(name) is cls:
        return {"name": name, "builtin": True}
    dist, version = _distribution(name, cls)
    return {"name": name, "module": cls.__module__, "class": cls.__qualname__, "distribution": dist,
            "version": version, "code": _code_hash(cls, dist)}


def describe_plugin(cls: type[Controller]) -> str:
    """``"controller plugin 'x' (its-distribution 1.0)"``: how errors name a plugin."""
    ident = controller_identity(cls)
    dist, version = ident.get("distribution"), ident.get("version")
    where = f" ({dist}{' ' + version if version else ''})" if dist else ""
    return f"controller plugin {ident['name']!r}{where}"
