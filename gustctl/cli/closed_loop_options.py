"""Sensor options of ``gustctl simulate`` and the closed-loop run behind ``--controller``."""

from __future__ import annotations

import argparse
import warnings
from typing import Any

from . import UsageError
from .types import integer, number

__all__ = ["add_sensor_options", "sensors_from_args", "simulate_with_controller"]


def add_sensor_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--noise --noise-theta --noise-theta-dot --sample-rate --seed``."""
    g = parser.add_argument_group("sensors (closed loop)")
    g.add_argument("--noise", type=number(ge=0), default=0.0, metavar="SIGMA_CL",
                   help="standard deviation of the Gaussian noise on the measured C_L (default: %(default)s)")
    g.add_argument("--noise-theta", type=number(ge=0, unit="rad"), default=0.0, metavar="RAD",
                   help="noise standard deviation of the pitch encoder [rad] (default: %(default)s)")
    g.add_argument("--noise-theta-dot", type=number(ge=0, unit="rad/s"), default=0.0, metavar="RAD_S",
                   help="noise standard deviation of the pitch-rate signal [rad/s] (default: %(default)s)")
    g.add_argument("--sample-rate", type=number(gt=0, unit="Hz"), default=None, metavar="HZ",
                   help="sensor sample rate [Hz], zero-order hold between samples; default continuous "
                        "when noise-free and supported, else one sample per grid step")
    g.add_argument("--seed", type=integer(ge=0), default=0, metavar="N",
                   help="seed of the sensor noise (default: %(default)s)")


def sensors_from_args(args: argparse.Namespace):
    """The :class:`gustctl.closedloop.Sensors` of the command line."""
    from ..closedloop import Sensors

    try:
        return Sensors(noise_cl=getattr(args, "noise", 0.0), noise_theta=getattr(args, "noise_theta", 0.0),
                       noise_theta_dot=getattr(args, "noise_theta_dot", 0.0),
                       sample_rate=getattr(args, "sample_rate", None), seed=getattr(args, "seed", 0))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def simulate_with_controller(plant, grid, args: argparse.Namespace, meta: dict[str, Any]):
    """Run ``args.controller`` (a spec) in closed loop; bad specs raise :class:`UsageError`."""
    from ..closedloop import ClosedLoopDiverged, simulate_closed_loop
    from ..controllers import make_controller

    try:
        controller = make_controller(args.controller)
    except ValueError as exc:
        raise UsageError(f"--controller: {exc}") from None
    sensors = sensors_from_args(args)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # divergence is reported below
            return simulate_closed_loop(plant, controller, grid, sensors=sensors, meta=meta)
    except ClosedLoopDiverged as exc:
        raise UsageError(f"--controller {args.controller}: {exc}") from None
    except ValueError as exc:
        raise UsageError(f"--controller {args.controller}: {exc}") from None
