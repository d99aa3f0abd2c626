"""A one-line progress bar on stderr for a study run, silent when stderr is not a terminal."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """Counts finished and failed tasks and shows them with the time left.

    Parameters
    ----------
    total : int
        Tasks to compute.
    enabled : bool, optional
        Default: only when ``stream`` is a terminal.
    stream : text stream, optional
        Default ``sys.stderr``.
    """

    def __init__(self, total: int, enabled: bool | None = None, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.total, self.done, self.failed = total, 0, 0
        self.t0 = time.perf_counter()

    def update(self, ok: bool) -> None:
        """One more task finished (``ok``) or failed."""
        self.done += 1
        self.failed += not ok
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        left = elapsed / self.done * (self.total - self.done)
        width = 28
        fill = int(width * self.done / max(self.total, 1))
        self.stream.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} done, "
                          f"{self.failed} failed, ~{left:.0f} s left ")
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled and self.total:
            self.stream.write("\n")
            self.stream.flush()
