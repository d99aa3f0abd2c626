"""The exceptions gustctl raises, by what the caller should do about them.

* Bad input (a value out of range, an unknown name, an unwritable path) is a ``ValueError``
  (or a subclass such as :class:`~gustctl.fileio.OutputPathError`); the CLI exits with status 2.
* A numerical failure (a simulation that diverges, a solver that does not converge) is a
  :class:`NumericalError`; the CLI exits with status 3. A diverged run is never returned as a
  result.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["NumericalError", "SimulationDiverged", "ClosedLoopDiverged", "NotConverged"]


class NumericalError(FloatingPointError):
    """A computation failed numerically; the inputs were valid but the result is not to be trusted."""


class SimulationDiverged(NumericalError):
    """A simulation blew up (non-finite or runaway state).

    Attributes
    ----------
    t : float
        Time of detection [s] (NaN if unknown).
    """

    def __init__(self, message: str, t: float = math.nan) -> None:
        super().__init__(message)
        self.t = float(t)


class ClosedLoopDiverged(SimulationDiverged):
    """The closed loop blew up (non-finite or runaway command or state).

    Attributes
    ----------
    t : float
        Time of detection [s].
    runs : ndarray
        Indices of the diverged runs (batch simulations), ``[0]`` for a single run.
    """

    def __init__(self, message: str, t: float = math.nan, runs: Any = (0,)) -> None:
        super().__init__(message, t)
        self.runs = np.atleast_1d(np.asarray(runs, dtype=int))


class NotConverged(NumericalError):
    """An iterative solver stopped before meeting its tolerance.

    Attributes
    ----------
    result : object or None
        The solver's last result (e.g. an :class:`~gustctl.optimal.OptimalResult`), for inspection.
    """

    def __init__(self, message: str, result: Any = None) -> None:
        super().__init__(message)
        self.result = result
