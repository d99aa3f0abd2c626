"""gustctl: gust-load alleviation research with the modified Goman-Khrabrov model.

Data flows one way: parameters and a gust make a :class:`Plant`; a plant and a
control make a :class:`Trajectory` (:func:`simulate`).
"""

from .gusts import (GUSTS, GustProfile, NoGust, OneMinusCosineGust, SineSquaredGust, TabulatedGust,
                    TopHatGust, make_gust)
from .params import MGKParams, preset, xu2022
from .plant import Plant
from .simulation import TimeGrid, simulate, time_grid
from .trajectory import Trajectory

__version__ = "0.1.0"

__all__ = [
    "MGKParams", "xu2022", "preset", "Plant", "GustProfile", "SineSquaredGust", "TopHatGust",
    "OneMinusCosineGust", "TabulatedGust", "NoGust", "GUSTS", "make_gust", "simulate", "time_grid",
    "TimeGrid", "Trajectory", "__version__",
]
