"""Controller registry: built-ins plus plugins advertised under the ``gustctl.controllers`` entry point.

A third-party package makes a controller available by subclassing
:class:`~gustctl.controllers.base.Controller` and declaring, in its ``pyproject.toml``::

    [project.entry-points."gustctl.controllers"]
    mylaw = "mypackage.control:MyLaw"

The entry-point name is the registry name. Plugins are loaded on first use of the registry; a
plugin that fails to import, is not a ``Controller`` subclass, or would shadow a built-in is
skipped with a :class:`PluginLoadWarning` naming it, and listed by :func:`load_errors`; the
other controllers stay available. The warning is one line, given once per process (the command
line prints it as ``gustctl: warning: ...``). Setting the environment variable
``GUSTCTL_DISABLE_PLUGIN_AUTOLOAD=1`` turns entry-point loading off (built-ins and controllers
added with :func:`register_controller` remain).

:func:`controller_identity` names the code behind a controller (for a plugin: its module, its
distribution and version, and a hash of its code), which the study cache keys results on.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import inspect
import math
import os
import re
import sys
import types
import warnings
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
                warnings.warn(f"controller plugin {ep.name!r}{where} failed to load: {msg}; it is skipped "
                              "(gustctl controllers lists it)", PluginLoadWarning, stacklevel=3)
                continue
            plugins[ep.name] = obj
            dist = getattr(ep, "dist", None)
            if dist is not None and getattr(dist, "name", None):
                _dists[ep.name] = (dist.name, dist.version)
    _plugins = plugins
    return plugins


def _raised_by_plugin(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt was raised by code (not by Ctrl-C): the command line's SIGINT
    handler marks the interrupts it raises."""
    return not getattr(exc, "from_signal", False)


def reload_plugins() -> dict[str, str]:
    """Scan the entry points again (e.g. after installing a plugin); returns :func:`load_errors`."""
    global _plugins
    _plugins = None
    _load_plugins()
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
    return {**BUILTINS, **_load_plugins(), **_registered}


def get_controller(name: str) -> type[Controller]:
    """The controller class registered under ``name``; ``ValueError`` lists the valid names."""
    table = available_controllers()
    key = str(name).strip().lower()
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


def _code_hash(cls: type) -> str:
    """SHA-256 (16 hex digits) of the code of the module that defines ``cls`` (its functions,
    classes and simple constants) and of the other loaded modules of its package."""
    h = hashlib.sha256()
    seen: set[int] = set()
    spaces = [_namespace(cls)]
    package = cls.__module__.partition(".")[0]
    if "." in cls.__module__:
        spaces += [vars(m) for n, m in sorted(sys.modules.items())
                   if m is not None and n.startswith(package + ".") and n != cls.__module__]
    for space in spaces:
        for key in sorted(space):
            obj = space[key]
            if key.startswith("__") or inspect.ismodule(obj):
                continue
            if inspect.isfunction(obj) or inspect.isclass(obj):
                if getattr(obj, "__module__", None) != space.get("__name__", cls.__module__):
                    continue                      # imported from elsewhere (gustctl's own: keyed by its source)
                _hash_object(h, key, obj, seen)
            elif isinstance(obj, _SIMPLE + (tuple, list, dict, set, frozenset)):
                _hash_object(h, key, obj, seen)
    return h.hexdigest()[:16]


def _distribution(name: str, cls: type) -> tuple[str | None, str | None]:
    if name in _dists:
        return _dists[name]
    top = cls.__module__.partition(".")[0]
    try:
        dists = importlib.metadata.packages_distributions().get(top) or []
        if dists:
            return dists[0], importlib.metadata.version(dists[0])
    except Exception:  # noqa: BLE001 - metadata is provenance, never a reason to fail
        pass
    return None, None


def controller_identity(cls: type[Controller]) -> dict[str, Any]:
    """What code a controller runs: ``{"name", "builtin": True}`` for gustctl's own (keyed by
    gustctl's source), else ``{"name", "module", "class", "distribution", "version", "code"}``
    with ``code`` a hash of its module's code (functions, classes, constants; not file names or
    line numbers), so that an edited plugin gets a new identity."""
    name = next((n for n, c in available_controllers().items() if c is cls), cls.name)
    if BUILTINS.get(name) is cls:
        return {"name": name, "builtin": True}
    dist, version = _distribution(name, cls)
    return {"name": name, "module": cls.__module__, "class": cls.__qualname__, "distribution": dist,
            "version": version, "code": _code_hash(cls)}


def describe_plugin(cls: type[Controller]) -> str:
    """``"controller plugin 'x' (its-distribution 1.0)"``: how errors name a plugin."""
    ident = controller_identity(cls)
    dist, version = ident.get("distribution"), ident.get("version")
    where = f" ({dist}{' ' + version if version else ''})" if dist else ""
    return f"controller plugin {ident['name']!r}{where}"
