"""Sensor options of ``gustctl simulate`` and the closed-loop run behind ``--controller``."""

from __future__ import annotations

import argparse
import warnings
from typing import Any

from ..closedloop import Sensors, simulate_closed_loop
from ..controllers import make_controller
from ..simulation import simulate
from . import UsageError
from .types import integer, number

__all__ = ["add_sensor_options", "sensors_from_args", "simulate_with_controller"]

#: The sensor options and the :class:`~gustctl.closedloop.Sensors` field each sets.
SENSOR_OPTIONS = {"--noise-cl": "noise_cl", "--noise-theta": "noise_theta",
                  "--noise-theta-dot": "noise_theta_dot", "--sample-rate": "sample_rate", "--seed": "seed"}


def add_sensor_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--noise-cl --noise-theta --noise-theta-dot --sample-rate --seed``."""
    g = parser.add_argument_group("sensors (closed loop)")
    g.add_argument("--noise-cl", type=number(ge=0), default=0.0, metavar="SIGMA_CL",
                   help="standard deviation of the Gaussian noise on the measured C_L [-]")
    g.add_argument("--noise-theta", type=number(ge=0, unit="rad"), default=0.0, metavar="RAD",
                   help="noise standard deviation of the pitch encoder [rad]")
    g.add_argument("--noise-theta-dot", type=number(ge=0, unit="rad/s"), default=0.0, metavar="RAD_S",
                   help="noise standard deviation of the pitch-rate signal [rad/s]")
    g.add_argument("--sample-rate", type=number(gt=0, unit="Hz"), default=None, metavar="HZ",
                   help="sensor sample rate [Hz], zero-order hold between samples; default continuous "
                        "when noise-free and supported, else one sample per grid step")
    g.add_argument("--seed", type=integer(ge=0), default=0, metavar="N", help="seed of the sensor noise")


def sensors_from_args(args: argparse.Namespace) -> Sensors:
    """The :class:`gustctl.closedloop.Sensors` of the command line."""
    values = {field: getattr(args, option[2:].replace("-", "_")) for option, field in SENSOR_OPTIONS.items()}
    try:
        return Sensors(**values)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _unused_sensor_options(args: argparse.Namespace) -> list[str]:
    """Sensor options given a value that an open-loop controller would silently ignore."""
    defaults = {"--noise-cl": 0.0, "--noise-theta": 0.0, "--noise-theta-dot": 0.0, "--sample-rate": None}
    return [opt for opt, default in defaults.items() if getattr(args, opt[2:].replace("-", "_")) != default]


def simulate_with_controller(plant, grid, args: argparse.Namespace, meta: dict[str, Any]):
    """Run ``args.controller`` (a spec) in closed loop; bad specs raise :class:`UsageError`.

    Numerical failures (:class:`~gustctl.errors.NumericalError`: a diverged loop, an unconverged
    optimum) propagate; the CLI exits with status 3.
    """
    try:
        controller = make_controller(args.controller)
    except ValueError as exc:
        raise UsageError(f"--controller: {exc}") from None
    if controller.open_loop or controller.name == "none":
        unused = _unused_sensor_options(args)
        if unused:
            raise UsageError(f"{', '.join(unused)}: controller {controller.name!r} reads no sensors, "
                             "so these options would have no effect")
        if controller.name == "none":
            return simulate(plant, grid=grid, meta={**meta, "controller": {"name": "none"}})
    sensors = sensors_from_args(args)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # divergence is raised, not warned
            return simulate_closed_loop(plant, controller, grid, sensors=sensors, meta=meta)
    except ValueError as exc:
        raise UsageError(f"--controller {args.controller}: {exc}") from None
