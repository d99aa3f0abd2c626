"""Limits of a study run that the study file, the runner, the executors and the command line share.

The time limit of one task: a study's ``task_timeout``, ``gustctl run --task-timeout S``, or
:data:`DEFAULT_TASK_TIMEOUT_S`; a task still running after it is stopped and recorded as failed
(:mod:`.executors`). Any limit the check accepts is kept without a traceback: one too small for
a task even to start (``1e-30``) fails every task with the same reason, ``time limit of ... s
reached``, and the run goes on to the next.
"""

from __future__ import annotations

from typing import Any

from ..validation import check_range

__all__ = ["DEFAULT_TASK_TIMEOUT_S", "MAX_TASK_TIMEOUT_S", "check_task_timeout"]

#: Time limit of one task unless the study (``task_timeout``) or ``--task-timeout`` sets one [s]:
#: about a hundred times the slowest task of the shipped studies.
DEFAULT_TASK_TIMEOUT_S = 600.0
#: Longest time limit accepted [s] (a day).
MAX_TASK_TIMEOUT_S = 86_400.0


def check_task_timeout(value: Any, name: str = "task_timeout") -> float:
    """A task time limit [s]: a number > 0 and at most :data:`MAX_TASK_TIMEOUT_S`."""
    return check_range(name, value, gt=0, le=MAX_TASK_TIMEOUT_S, unit="s")
