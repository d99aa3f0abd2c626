"""Hardware options of ``gustctl simulate`` (sensors, actuator, a truth plant) and the
closed-loop run behind ``--controller``."""

from __future__ import annotations

import argparse
import warnings
from typing import Any

from ..closedloop import simulate_closed_loop
from ..controllers import make_controller
from ..controllers.registry import BUILTINS, describe_plugin, parse_controller_spec
from ..errors import NumericalError
from ..params import TRUTH_PARAMETERS
from ..plant import Plant
from ..sensors import CONTINUOUS, DEFAULT_SAMPLE_RATE, MAX_DELAY_SAMPLES, Actuator, Sensors
from ..simulation import TimeGrid, simulate
from ..validation import check_input_number, check_range
from . import PluginFailure, UsageError
from .types import integer, number

__all__ = ["add_sensor_options", "sensors_from_args", "actuator_from_args", "truth_from_args",
           "simulate_with_controller"]

#: The sensor options and the :class:`~gustctl.sensors.Sensors` field each sets.
SENSOR_OPTIONS = {"--noise-cl": "noise_cl", "--noise-theta": "noise_theta",
                  "--noise-theta-dot": "noise_theta_dot", "--sample-rate": "sample_rate", "--seed": "seed"}



def sample_rate(text: str):
    """``--sample-rate``: a rate > 0 [Hz] or ``continuous``."""
    if text.strip().lower() == CONTINUOUS:
        return CONTINUOUS
    try:
        return number(gt=0, unit="Hz")(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (or 'continuous')") from None


sample_rate.__name__ = "sample rate"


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
    """Add ``--noise-cl --noise-theta --noise-theta-dot --sample-rate --seed``."""
    g = parser.add_argument_group("sensors (closed loop)")
    g.add_argument("--noise-cl", type=number(ge=0), default=0.0, metavar="SIGMA_CL",
                   help="standard deviation of the Gaussian noise on the measured C_L [-]")
    g.add_argument("--noise-theta", type=number(ge=0, unit="rad"), default=0.0, metavar="RAD",
                   help="noise standard deviation of the pitch encoder [rad]")
    g.add_argument("--noise-theta-dot", type=number(ge=0, unit="rad/s"), default=0.0, metavar="RAD_S",
                   help="noise standard deviation of the pitch-rate signal [rad/s]")
    g.add_argument("--sample-rate", type=sample_rate, default=DEFAULT_SAMPLE_RATE, metavar="HZ|continuous",
                   help="sample rate of sensors and actuator [Hz], the command held between samples "
                        "(instants t0 + k/rate, independent of --steps). 'continuous': the law at every "
                        "RK4 stage, noise-free, for controllers that implement it (proportional)")
    g.add_argument("--seed", type=integer(ge=0), default=0, metavar="N", help="seed of the sensor noise")
    a = parser.add_argument_group("actuator and truth plant (closed loop)")
    a.add_argument("--u-max", type=number(gt=0, unit="rad/s^2"), default=None, metavar="U",
                   help="actuator bound |u| <= U on the pitch acceleration [rad/s^2]; commands saturate "
                        "(None: no bound)")
    a.add_argument("--delay-samples", type=integer(ge=0, le=MAX_DELAY_SAMPLES), default=0, metavar="N",
                   help="actuator delay in whole samples: the command computed at sample k is applied "
                        "from sample k + N, zero before")
    a.add_argument("--truth", default=None, metavar="NAME=VALUE[,...]",
                   help="integrate a truth plant that differs from the design model (the controller's) in "
                        "these parameters, SI units and radians, e.g. tau1=0.30,tau2=0.14; valid: "
                        + ", ".join(TRUTH_PARAMETERS))


def sensors_from_args(args: argparse.Namespace) -> Sensors:
    """The :class:`gustctl.closedloop.Sensors` of the command line."""
    values = {field: getattr(args, option[2:].replace("-", "_")) for option, field in SENSOR_OPTIONS.items()}
    try:
        return Sensors(**values)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def actuator_from_args(args: argparse.Namespace) -> Actuator:
    """The :class:`gustctl.sensors.Actuator` of the command line."""
    try:
        return Actuator(u_max=args.u_max, delay_samples=args.delay_samples)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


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
    """Sensor options given a value that an open-loop controller would silently ignore."""
    defaults = {"--noise-cl": 0.0, "--noise-theta": 0.0, "--noise-theta-dot": 0.0,
                "--sample-rate": DEFAULT_SAMPLE_RATE, "--delay-samples": 0}
    return [opt for opt, default in defaults.items() if getattr(args, opt[2:].replace("-", "_")) != default]


def simulate_with_controller(plant, grid, args: argparse.Namespace, meta: dict[str, Any]):
    """Run ``args.controller`` (a spec) in closed loop; bad specs raise :class:`UsageError`.

    The sensors, the actuator (``--u-max``, ``--delay-samples``) and ``--truth`` are the same
    for every controller; ``--u-max`` also saturates the ``optimal`` plan and ``none`` (which
    commands nothing). Numerical failures (:class:`~gustctl.errors.NumericalError`: a diverged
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
