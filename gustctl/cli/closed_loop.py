"""Hardware options of ``gustctl simulate`` (sensors, actuator, a truth plant) and the
closed-loop run behind ``--controller``."""

from __future__ import annotations

import argparse
import warnings
from typing import Any

from ..closedloop import check_limits, simulate_closed_loop
from ..controllers import make_controller
from ..controllers.registry import BUILTINS, describe_plugin, parse_controller_spec
from ..errors import NumericalError
from ..params import TRUTH_PARAMETERS
from ..plant import Plant
from ..hardware import FIELD_NAMES, FIELDS, Hardware, add_arguments, from_arguments
from ..sensors import Actuator, Sensors
from ..simulation import TimeGrid, simulate
from ..validation import check_input_number, check_range
from . import PluginFailure, UsageError
from .types import integer, number

__all__ = ["add_sensor_options", "hardware_from_args", "sensors_from_args", "actuator_from_args", "truth_from_args",
           "simulate_with_controller"]

def parse_truth(text: str) -> dict[str, float]:
    """``tau1=0.30,tau2=0.14`` -> ``{"tau1": 0.3, "tau2": 0.14}``; names and values checked."""
    out: dict[str, float] = {}
    for item in text.split(","):
        key, eq, value = (p.strip() for p in item.partition("="))
        if not eq or not key:
            raise UsageError(f"--truth: expected NAME=VALUE[,NAME=VALUE...], got {item.strip()!r}")
        if key not in TRUTH_PARAMETERS:
            raise UsageError(f"--truth: unknown parameter {key!r}; valid: {', '.join(TRUTH_PARAMETERS)}")
        if key in out:
            raise UsageError(f"--truth: {key} given twice")
        try:
            out[key] = check_input_number(key, check_range(key, value))
        except ValueError as exc:
            raise UsageError(f"--truth: {exc}") from None
    return out


def add_sensor_options(parser: argparse.ArgumentParser) -> None:
    """Add one option per hardware field (:data:`gustctl.hardware.FIELDS`: ``--sample-rate``, ``--u-max``,
    ``--u-rate-max``, ``--delay-samples``, ``--actuator-tau``, ``--noise-cl``, ...), ``--seed`` and ``--truth``."""
    add_arguments(parser, title="hardware: sensors and actuator (closed loop)")
    a = parser.add_argument_group("noise seed and truth plant (closed loop)")
    a.add_argument("--seed", type=integer(ge=0), default=0, metavar="N", help="seed of the sensor noise")
    a.add_argument("--truth", default=None, metavar="NAME=VALUE[,...]",
                   help="integrate a truth plant that differs from the design model (the controller's) in "
                        "these parameters, SI units and radians, e.g. tau1=0.30,tau2=0.14; valid: "
                        + ", ".join(TRUTH_PARAMETERS))


def hardware_from_args(args: argparse.Namespace) -> Hardware:
    """The :class:`gustctl.hardware.Hardware` of the command line (a combination it refuses, such as
    noise with continuous feedback, is a usage error naming the option)."""
    try:
        return from_arguments(args)
    except ValueError as exc:
        raise UsageError(f"--{str(exc).split(' ', 1)[0].replace('_', '-')}: {exc}") from None


def sensors_from_args(args: argparse.Namespace) -> Sensors:
    """The :class:`gustctl.sensors.Sensors` of the command line (with ``--seed``)."""
    return hardware_from_args(args).sensors(args.seed)


def actuator_from_args(args: argparse.Namespace) -> Actuator:
    """The :class:`gustctl.sensors.Actuator` of the command line."""
    return hardware_from_args(args).actuator


def truth_from_args(plant: Plant, args: argparse.Namespace) -> Plant | None:
    """The truth plant of ``--truth`` (the design plant's gust, other parameters), or ``None``."""
    if args.truth is None:
        return None
    changes = parse_truth(args.truth)
    try:
        return plant.with_model(**changes)
    except ValueError as exc:
        raise UsageError(f"--truth: {exc}") from None


def _unused_sensor_options(args: argparse.Namespace) -> list[str]:
    """Sensor options (and the delay) given a value that an open-loop controller would silently ignore."""
    return [f.option for f in FIELDS if (f.owner == "sensors" or f.name == "delay_samples")
            and getattr(args, f.name) != f.default]


def simulate_with_controller(plant, grid, args: argparse.Namespace, meta: dict[str, Any]):
    """Run ``args.controller`` (a spec) in closed loop; bad specs raise :class:`UsageError`.

    The hardware (one option per field of :data:`gustctl.hardware.FIELDS`) and ``--truth`` are the
    same for every controller; the ``optimal`` plan meets the actuator's bound and rate limit and
    is made through its lag. Numerical failures (:class:`~gustctl.errors.NumericalError`: a diverged
    loop, an unconverged optimum) propagate; the CLI exits with status 3. A controller plugin
    that fails in its own code (raises anything, even ``SystemExit`` or ``KeyboardInterrupt``,
    returns a bad command, makes the loop diverge) is a :class:`~gustctl.cli.PluginFailure`
    naming the plugin (status 3), never an internal error of gustctl.
    """
    try:
        _, settings = parse_controller_spec(args.controller)
        for key, value in settings.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                check_input_number(key, value)
        controller = make_controller(args.controller)
    except ValueError as exc:
        raise UsageError(f"--controller: {exc}") from None
    except KeyboardInterrupt as exc:
        if getattr(exc, "from_signal", False):
            raise
        raise PluginFailure(f"--controller {args.controller}: its constructor raised KeyboardInterrupt") from None
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a plugin's constructor, named
        what = f"sys.exit({exc.code!r})" if isinstance(exc, SystemExit) else f"{type(exc).__name__}: {exc}"
        raise PluginFailure(f"--controller {args.controller}: its constructor failed: {' '.join(what.split())}") \
            from None
    truth = truth_from_args(plant, args)
    if not controller.reads_sensors():
        unused = _unused_sensor_options(args)
        if unused:
            raise UsageError(f"{', '.join(unused)}: controller {controller.name!r} reads no sensors, "
                             "so these options would have no effect")
        if controller.name == "none":
            if truth is None:
                return simulate(plant, grid=grid, meta={**meta, "controller": {"name": "none"}})
            # The design plant's time window, the truth's gust averages on it.
            return simulate(truth, grid=TimeGrid.from_nodes(truth, grid.t),
                            meta={**meta, "controller": {"name": "none"},
                                  "truth": {"overrides": parse_truth(args.truth), "params": truth.params.to_dict()}})
    sensors = sensors_from_args(args)
    actuator = actuator_from_args(args)
    try:            # a hardware value the run cannot hold is a bad option, named as such
        check_limits(controller, grid, sensors, actuator)
    except ValueError as exc:
        name = str(exc).split(" ", 1)[0]
        if name in FIELD_NAMES:
            raise UsageError(f"--{name.replace('_', '-')}: {exc}") from None
        raise UsageError(f"--controller {args.controller}: {exc}") from None
    plugin = type(controller) is not BUILTINS.get(controller.name)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # divergence is raised, not warned
            return simulate_closed_loop(plant, controller, grid, sensors=sensors, actuator=actuator,
                                        truth=truth, meta=meta)
    except ValueError as exc:
        if plugin and _raised_in(exc, type(controller)):
            raise _plugin_failure(controller, exc) from None
        raise UsageError(f"--controller {args.controller}: {exc}") from None
    except KeyboardInterrupt as exc:
        if not plugin or getattr(exc, "from_signal", False):
            raise                                             # Ctrl-C or SIGTERM: exit status 130
        raise _plugin_failure(controller, exc) from None
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a plugin's own failure, named
        if not plugin:
            raise
        raise _plugin_failure(controller, exc) from None


def _raised_in(exc: BaseException, cls: type) -> bool:
    """Whether ``exc`` was raised in the code of the module that defines ``cls``."""
    from ..controllers.registry import _namespace

    space = _namespace(cls)
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_globals is space:
            return True
        tb = tb.tb_next
    return False


def _plugin_failure(controller, exc: BaseException) -> PluginFailure:
    """The one-line failure of a plugin: its name, distribution and what it did."""
    if isinstance(exc, SystemExit):
        what = f"it called sys.exit({exc.code!r})"
    elif isinstance(exc, KeyboardInterrupt):
        what = "it raised KeyboardInterrupt"
    else:
        what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return PluginFailure(f"{describe_plugin(type(controller))} failed: {' '.join(what.split())}")
