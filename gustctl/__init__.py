"""gustctl: gust-load alleviation research with the modified Goman-Khrabrov model.

Data flows one way: parameters and a gust make a :class:`Plant`; a plant and a
control (or a :class:`Controller`) make a :class:`Trajectory`; trajectories make
scores (:mod:`gustctl.study`); scores make a report (:mod:`gustctl.report`).

The light core (parameters, gusts, plant, simulation, trajectories) is imported
here; the optimal-control solvers, controllers and studies are loaded on first
use (``gustctl.solve_optimal`` imports :mod:`gustctl.optimal`, and so on).
"""

from importlib import import_module as _import_module

from .gusts import (GUSTS, GustProfile, NoGust, SineSquaredGust, TabulatedGust, TopHatGust, TurbulentGust,
                    make_gust)
from .params import MGKParams, preset, xu2022
from .plant import Plant, case_plant
from .simulation import TimeGrid, simulate, time_grid
from .trajectory import Trajectory

__version__ = "0.1.0"

#: Public names loaded lazily, from the module that defines them.
_LAZY = {
    "solve_optimal": "optimal", "OptimalResult": "optimal",
    "simulate_closed_loop": "closedloop", "simulate_batch": "closedloop", "gain_sweep": "study.sweeps",
    "Sensors": "sensors", "Actuator": "sensors", "Hardware": "hardware",
    "Controller": "controllers", "make_controller": "controllers", "available_controllers": "controllers",
    "check_controller": "testing", "controller_checks": "testing",
    "load_study": "study", "run_study": "study",
    "write_report": "report",
    "load_results": "dataframe",
}

__all__ = [
    "MGKParams", "xu2022", "preset", "Plant", "case_plant", "GustProfile", "SineSquaredGust", "TopHatGust",
    "TurbulentGust", "TabulatedGust", "NoGust", "GUSTS", "make_gust", "simulate", "time_grid",
    "TimeGrid", "Trajectory", "__version__", *_LAZY,
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gustctl' has no attribute {name!r}")
    value = getattr(_import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
