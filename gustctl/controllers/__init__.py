"""Controllers of the gust encounter, and their registry.

Built-ins: ``none``, ``optimal`` (the open-loop planner with gust foreknowledge), ``proportional``
(paper Eq. 28) and ``lqr`` (LQR + Kalman filter with a gust-disturbance state). Plugins: any
:class:`Controller` subclass advertised under the entry-point group ``gustctl.controllers``.
"""

from .base import ClosedLoopDiverged, Controller, ControllerError, SENSOR_NAMES
from .lqr import LQRController
from .open_loop import NoControl, OptimalController
from .proportional import GainSweep, ProportionalController, gain_sweep
from .registry import (BUILTINS, DISABLE_ENV, ENTRY_POINT_GROUP, PluginLoadWarning, available_controllers,
                       check_controller, get_controller, load_errors, make_controller,
                       parse_controller_spec, register_controller, reload_plugins)

__all__ = [
    "Controller", "ControllerError", "ClosedLoopDiverged", "SENSOR_NAMES", "NoControl",
    "OptimalController", "ProportionalController", "LQRController", "GainSweep", "gain_sweep",
    "BUILTINS", "ENTRY_POINT_GROUP", "DISABLE_ENV", "PluginLoadWarning", "available_controllers",
    "get_controller", "parse_controller_spec", "make_controller", "register_controller",
    "load_errors", "reload_plugins", "check_controller",
]
