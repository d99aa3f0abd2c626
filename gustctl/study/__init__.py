"""Studies: declarative grids of cases and controllers, scored against the optimum.

Modules
-------
spec
    Study files: :func:`load_study`, :func:`parse_study` (the format, in its docstring), from
values
    the value types (:class:`Study`, :class:`StudyCase`, :class:`ControllerEntry`), read by
source
    the file's bytes and tomllib's output within the nesting limits, checked against
schema
    the one table of every key (kind, bounds, default, whether it sweeps) and its validator, then by
owners
    each value's owner (the gust, the plant, the grid, the hardware, each controller), and expanded by
expand
    into cases and controller entries (grids, sweeps, the task bound).
catalog
    The shipped studies, by name (:func:`find_study`, :func:`shipped_studies`).
plan
    Tasks and score rows of a study.
compute
    One task (what a worker runs).
executors
    Serial, local process pool and Dask, by name (:data:`EXECUTORS`).
progress
    The progress bar.
store
    The results folder: layout, writing, reading back with checks.
scoring
    Scores against the optimum.
runner
    :func:`run_study`, which ties them together.
sweeps
    :func:`~gustctl.study.sweeps.gain_sweep`, proportional feedback for a sweep of gains (paper Fig. 8).
"""

from .catalog import find_study, shipped_studies
from .executors import EXECUTORS
from .runner import StudyResult, default_out_dir, iter_failures, run_study
from .scoring import METRICS, aggregate, score
from .spec import MAX_TASKS, ControllerEntry, Study, StudyCase, StudyError, load_study, parse_study

__all__ = ["load_study", "parse_study", "find_study", "shipped_studies", "run_study", "Study", "StudyCase",
           "ControllerEntry", "StudyResult", "StudyError", "score", "aggregate", "METRICS", "MAX_TASKS",
           "EXECUTORS", "default_out_dir", "iter_failures"]
