"""Controllers of the gust encounter, and their registry.

Built-ins: ``none``, ``optimal`` (the open-loop planner with gust foreknowledge), ``proportional``
(paper Eq. 28), ``lqr`` (LQR + Kalman filter with a gust-disturbance state), ``tvlqr`` (LQR
along the optimum) and ``mpc`` (receding-horizon optimal control with a gust preview). Plugins: any
:class:`Controller` subclass advertised under the entry-point group ``gustctl.controllers``.

The conformance suite for controller classes is :func:`gustctl.testing.check_controller`, and
the gain sweep of proportional feedback :func:`gustctl.study.sweeps.gain_sweep`: both run closed
loops, a layer above this package.
"""

from .base import ClosedLoopDiverged, Controller, ControllerError, SENSOR_NAMES, SettingInfo
from .lqr import LQRController
from .mpc import MPCController
from .open_loop import NoControl, OptimalController
from .proportional import ProportionalController
from .tvlqr import TVLQRController
from .registry import (BUILTINS, DISABLE_ENV, ENTRY_POINT_GROUP, PluginLoadWarning, available_controllers,
                       get_controller, load_errors, make_controller, parse_controller_spec,
                       register_controller, reload_plugins)

__all__ = [
    "Controller", "ControllerError", "ClosedLoopDiverged", "SENSOR_NAMES", "SettingInfo", "NoControl",
    "OptimalController", "ProportionalController", "LQRController", "TVLQRController", "MPCController",
    "BUILTINS", "ENTRY_POINT_GROUP", "DISABLE_ENV", "PluginLoadWarning", "available_controllers",
    "get_controller", "parse_controller_spec", "make_controller", "register_controller",
    "load_errors", "reload_plugins",
]
