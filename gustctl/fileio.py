"""One way to write files: atomically, never through a symlink unless asked, refusing what is not a
regular file.

Every file gustctl writes (trajectories, study results, the cache, HTML and PDF reports) goes
through :func:`atomic_path`: the content is written to a uniquely named temporary file in the
target's folder and moved over the target with ``os.replace``, so a reader never sees half a
file and two writers never share a temporary name. A symlink at the target is replaced by the
new file (the link goes, what it pointed to is left alone), so that nothing gustctl writes into
a folder lands outside it; a path the user names to be written through (the CLI's ``--json``)
is resolved first with :func:`resolve_output_path` (or ``follow_symlinks=True``). A target that
exists but is not a regular file (a device such as ``/dev/full``, a FIFO, a folder) is refused
with :class:`OutputPathError` instead of being replaced by a regular file.

Every failure to write is one :class:`OutputPathError` line naming the file and what is wrong
(:func:`write_error`): ``no space left on device writing <path>``, not the bare errno text.
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = ["OutputPathError", "atomic_path", "write_text_atomic", "write_json_atomic", "json_text",
           "jsonable", "resolve_output_path", "write_error"]


class OutputPathError(ValueError):
    """A path cannot be written: not a regular file, its folder missing or not writable, the disk full."""


#: What an errno means for a file being written, where the system's words do not say it (the
#: message then names the file first, what is wrong after it).
_WRITE_ERRORS = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded",
                 errno.EFBIG: "file too large for its file system", errno.EROFS: "read-only file system"}


def write_error(path: str | os.PathLike, exc: OSError) -> OutputPathError:
    """The one-line error of a failed write of ``path``: ``no space left on device writing <path>``
    (a full disk, a quota, a read-only file system), else ``cannot write <path>: <reason>``."""
    what = _WRITE_ERRORS.get(exc.errno)
    if what:
        return OutputPathError(f"{what} writing {os.fspath(path)}")
    return OutputPathError(f"cannot write {str(path)!r}: {exc.strerror or exc}")


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def resolve_output_path(path: str | os.PathLike, *, make_parents: bool = True) -> Path:
    """The real file to write for ``path``, checked before any work is done.

    Follows symlinks; refuses an existing target that is not a regular file and a parent that
    is not a folder (one-line :class:`OutputPathError` naming the path). With ``make_parents``
    missing folders are created.
    """
    raw = Path(path)
    real = Path(os.path.realpath(raw))
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputPathError(f"cannot write {str(raw)!r}: {exc.strerror}") from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise OutputPathError(f"cannot write {str(raw)!r}: it is {kind}")
    _check_folder(raw, real.parent, make_parents)
    return real


def _check_folder(raw: Path, parent: Path, make_parents: bool) -> None:
    """Refuse a ``parent`` of ``raw`` that is not a writable folder (create it if asked)."""
    if parent.exists() and not parent.is_dir():
        raise OutputPathError(f"cannot write {str(raw)!r}: {str(parent)!r} is not a folder")
    if not parent.exists():
        if not make_parents:
            raise OutputPathError(f"cannot write {str(raw)!r}: folder {str(parent)!r} does not exist")
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputPathError(f"cannot write {str(raw)!r}: cannot create {str(parent)!r}: "
                                  f"{exc.strerror or exc}") from None
    if not os.access(parent, os.W_OK):
        raise OutputPathError(f"cannot write {str(raw)!r}: folder {str(parent)!r} is not writable")


def _entry_path(path: str | os.PathLike) -> Path:
    """The directory entry to replace for ``path``, without following a symlink at it.

    The folder is resolved (and created); the entry itself may be missing, a regular file or a
    symlink (which will be replaced, not written through); anything else is refused.
    """
    raw = Path(path)
    parent = Path(os.path.realpath(Path(os.path.abspath(raw)).parent))
    _check_folder(raw, parent, True)
    entry = parent / raw.name
    try:
        st = os.lstat(entry)
    except FileNotFoundError:
        return entry
    except OSError as exc:
        raise OutputPathError(f"cannot write {str(raw)!r}: {exc.strerror}") from None
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISLNK(st.st_mode)):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise OutputPathError(f"cannot write {str(raw)!r}: it is {kind}")
    return entry


@contextmanager
def atomic_path(path: str | os.PathLike, *, follow_symlinks: bool = False) -> Iterator[Path]:
    """Context manager yielding a unique temporary path; on success it replaces ``path``.

    ``with atomic_path("report.pdf") as tmp: figure.savefig(tmp)``. On an exception the
    temporary file is removed and ``path`` is untouched. Permissions follow the umask (as for
    ``open``), not ``mkstemp``'s 0600. A symlink at ``path`` is replaced by the file (its target
    is left alone) unless ``follow_symlinks``, which writes through it.
    """
    real = resolve_output_path(path) if follow_symlinks else _entry_path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=real.parent, prefix=f".{real.name}.", suffix=".tmp")
    except OSError as exc:
        raise write_error(path, exc) from None
    os.close(fd)
    try:
        try:
            yield Path(tmp)
            os.chmod(tmp, 0o666 & ~_UMASK)
            os.replace(tmp, real)
        except OSError as exc:
            # A failure writing the temporary file (a full disk) is one about ``path``; an error
            # about another file (one the caller reads) is the caller's, passed on as it is.
            if exc.filename is not None and os.fspath(exc.filename) != tmp:
                raise
            raise write_error(path, exc) from None
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_text_atomic(path: str | os.PathLike, text: str, *, follow_symlinks: bool = False) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path, follow_symlinks=follow_symlinks) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)


def jsonable(obj: Any) -> Any:
    """Convert NumPy scalars/arrays (recursively) to plain Python for JSON; non-finite -> None.

    An object whose class defines ``__json__()`` is replaced by what that returns (an estimator
    object given as a controller setting is recorded by its name)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, list) and obj and all(type(v) is float for v in obj):
        # Fast path for the long float arrays of a trajectory.
        return obj if math.isfinite(sum(obj)) else [v if math.isfinite(v) else None for v in obj]
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if hasattr(type(obj), "__json__"):
        return jsonable(obj.__json__())
    return obj


def json_text(data: Any) -> str:
    """Strict JSON text of ``data`` (NumPy values converted, non-finite numbers as null)."""
    return json.dumps(jsonable(data), allow_nan=False) + "\n"


def write_json_atomic(path: str | os.PathLike, data: Any, *, follow_symlinks: bool = False) -> None:
    """Write ``data`` as JSON to ``path`` atomically (see :func:`atomic_path`)."""
    write_text_atomic(path, json_text(data), follow_symlinks=follow_symlinks)
