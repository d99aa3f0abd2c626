"""Studies: declarative grids of cases and controllers, scored against the optimum.

:func:`load_study` reads and validates a TOML study file; :func:`run_study` runs
it (locally or on Dask) into a results directory with a content-keyed cache.
"""

from .runner import StudyResult, default_out_dir, run_study
from .scoring import METRICS, aggregate, score
from .spec import StudyError, StudySpec, load_study, parse_study

__all__ = ["load_study", "parse_study", "run_study", "StudySpec", "StudyResult", "StudyError", "score",
           "aggregate", "METRICS", "default_out_dir"]
