"""The studies shipped with gustctl, found by name: ``gustctl run paper`` from any folder.

They are the repository's ``studies/*.toml``, installed as the package data of
``gustctl.studies`` and read with :mod:`importlib.resources`, so an installed
gustctl finds them wherever it runs. Running from a source checkout without
installing (``PYTHONPATH=.``), the checkout's ``studies/`` folder is used.
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from .spec import MAX_TASKS, Study, StudyError, load_study

__all__ = ["shipped_studies", "find_study", "describe"]

_PACKAGE = "gustctl.studies"
_SUFFIX = ".toml"


def _root() -> Traversable:
    try:
        return resources.files(_PACKAGE)
    except ModuleNotFoundError:                 # a source checkout on sys.path, not installed
        return Path(__file__).resolve().parents[2] / "studies"


def shipped_studies() -> dict[str, Traversable]:
    """The shipped study files by name (the file name without ``.toml``), sorted."""
    root = _root()
    if not root.is_dir():
        return {}
    files = [f for f in root.iterdir() if f.name.endswith(_SUFFIX) and f.is_file()]
    return {f.name[: -len(_SUFFIX)]: f for f in sorted(files, key=lambda f: f.name)}


def find_study(name_or_path: str | Path, *, max_tasks: int | None = MAX_TASKS) -> Study:
    """Load a study file, or the shipped study of that name (``paper`` or ``paper.toml``).

    An existing file wins over a shipped name; a folder of that name does not (``gustctl run paper``
    from a folder that holds the results folder ``paper/`` still runs the shipped study).

    Raises
    ------
    StudyError
        For an invalid study, or a name that is neither a file nor a shipped study (the
        message lists the shipped ones).
    """
    path = Path(name_or_path)
    shipped = shipped_studies()
    name = path.name[: -len(_SUFFIX)] if path.name.endswith(_SUFFIX) else path.name
    if path.exists() and not (path.is_dir() and len(path.parts) == 1 and name in shipped):
        return load_study(path, max_tasks=max_tasks)
    if len(path.parts) == 1 and name in shipped:
        return load_study(shipped[name], max_tasks=max_tasks)
    raise StudyError(f"{name_or_path}: no such study file, and no shipped study of that name; "
                     f"shipped: {', '.join(shipped) or '(none)'}")


def describe(study: Study) -> str:
    """A study's description on one line (empty if it has none)."""
    return " ".join(study.description.split())
