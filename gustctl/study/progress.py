"""Progress of a long job's phases on stderr: a labelled bar on a terminal, plain lines otherwise.

A :class:`Progress` is one phase (``tasks``, ``matched bounds``, ``report figures``, ...) with a
known number of steps. On a terminal it redraws one line, ``label [#####.....] 12/40 done, 0 failed,
0:35 elapsed, ~70 s left``, at every step and once a second. When the stream is not a terminal (``gustctl run
paper > log 2> err``, a batch job) it writes a plain line, ``gustctl: label: 12/40 done, 0 failed,
35 s elapsed``, whenever 10 s (:data:`INTERVAL`) have passed without one since the job's first
phase started (phases one after the other share the clock), so a job is never silent for longer,
and one shorter than that writes nothing; a phase that wrote lines ends with one saying it
finished.

The clock runs in a daemon thread (so that a step longer than the interval still gets its lines).
It writes only while holding a lock that every ``fork`` of this process also takes
(:func:`os.register_at_fork`), so a worker process forked meanwhile never inherits a
half-written stream.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import TextIO

__all__ = ["Progress", "INTERVAL", "THREAD_NAME"]

#: Longest silence of a phase when the stream is not a terminal [s].
INTERVAL = 10.0
#: Name of the clock threads (the report's fork check knows them: they hold no lock across a fork).
THREAD_NAME = "gustctl-progress"

_WRITE_LOCK = threading.Lock()
#: When this process last wrote a progress line (or its first phase started): the silence is the job's,
#: not one phase's, so a job of several short phases still writes a line every interval.
_LAST_LINE: list[float] = []
_JOB_START: list[float] = []


def _after_fork_in_child() -> None:
    _WRITE_LOCK.release()
    _LAST_LINE.clear()                  # a forked process is a job of its own
    _JOB_START.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=_WRITE_LOCK.acquire, after_in_parent=_WRITE_LOCK.release,
                        after_in_child=_after_fork_in_child)


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}"


class Progress:
    """One phase of a job: counts finished and failed steps and shows them (module notes).

    Parameters
    ----------
    total : int
        Steps of the phase.
    enabled : bool, optional
        ``False``: silent. Default (None or True): a bar on a terminal, plain lines otherwise.
    stream : text stream, optional
        Default ``sys.stderr``.
    label : str
        What the phase does (``"tasks"``, ``"matched bounds"``, ``"report figures"``).
    interval : float
        Longest silence [s] when the stream is not a terminal (default :data:`INTERVAL`).
    tty : bool, optional
        Draw the bar (default: whether ``stream`` is a terminal).
    """

    def __init__(self, total: int, enabled: bool | None = None, stream: TextIO | None = None, *,
                 label: str = "tasks", interval: float = INTERVAL, tty: bool | None = None) -> None:
        self.stream = stream or sys.stderr
        try:
            is_tty = self.stream.isatty()
        except (AttributeError, ValueError):
            is_tty = False
        self.tty = is_tty if tty is None else bool(tty)
        self.enabled = enabled is not False and total > 0
        self.total, self.done, self.failed = int(total), 0, 0
        self.label, self.interval = label, float(interval)
        self.t0 = time.perf_counter()
        if not _LAST_LINE:
            _LAST_LINE.append(self.t0)
            _JOB_START.append(self.t0)
        self._lines = 0
        self._closed = False
        self._stop = threading.Event()
        self._thread = None
        if self.enabled:
            if self.tty:
                self._draw()
            self._thread = threading.Thread(target=self._tick, name=THREAD_NAME, daemon=True)
            self._thread.start()

    # ---- what is shown -----------------------------------------------------------------------
    @property
    def elapsed(self) -> float:
        """Seconds since the phase started."""
        return time.perf_counter() - self.t0

    def eta(self) -> float | None:
        """Seconds left at the phase's average rate so far; None until a few steps have finished."""
        if self.done < max(2, 0.05 * self.total) or self.done >= self.total:
            return None
        return self.elapsed / self.done * (self.total - self.done)

    def line(self) -> str:
        """The plain progress line: ``gustctl: tasks: 12/40 done, 0 failed, 35 s elapsed, about 60 s left``
        (and the job's time when it started before this phase)."""
        eta = self.eta()
        job = time.perf_counter() - _JOB_START[0] if _JOB_START else self.elapsed
        return (f"gustctl: {self.label}: {self.done}/{self.total} done, {self.failed} failed, "
                f"{self.elapsed:.0f} s elapsed" + (f", about {eta:.0f} s left" if eta is not None else "")
                + (f" ({job:.0f} s since the job started)" if job - self.elapsed >= 1 else ""))

    def bar(self, width: int = 28) -> str:
        """The terminal bar: ``tasks [#####.....] 12/40 done, 0 failed, 0:35 elapsed, ~70 s left``."""
        fill = int(width * self.done / max(self.total, 1))
        eta = self.eta()
        left = f", ~{eta:.0f} s left" if eta is not None else ""
        return (f"{self.label:<15} [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} done, "
                f"{self.failed} failed, {_clock(self.elapsed)} elapsed{left}")

    # ---- events ------------------------------------------------------------------------------
    def update(self, ok: bool = True) -> None:
        """One more step finished (``ok``) or failed."""
        self.done += 1
        self.failed += not ok
        if self.enabled and self.tty:
            self._draw()

    def close(self) -> None:
        """End the phase: the bar's line, or a last plain line if the phase wrote any."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if not self.enabled:
            return
        if self.tty:
            self._draw(end="\n")
        elif self._lines:
            self._write(f"gustctl: {self.label}: {self.done}/{self.total} done, {self.failed} failed, "
                        f"finished in {self.elapsed:.0f} s\n")

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- drawing -----------------------------------------------------------------------------
    def _tick(self) -> None:
        while not self._stop.wait(1.0 if self.tty else min(1.0, self.interval)):
            if self.tty:
                self._draw()
            elif time.perf_counter() - _LAST_LINE[0] >= self.interval:
                self._write(self.line() + "\n")
                _LAST_LINE[0] = time.perf_counter()
                self._lines += 1

    def _draw(self, end: str = "") -> None:
        self._write("\r" + self.bar() + " \x1b[K" + end)

    def _write(self, text: str) -> None:
        with _WRITE_LOCK:
            try:
                self.stream.write(text)
                self.stream.flush()
            except (OSError, ValueError):        # a closed or broken stream must not stop the job
                pass
