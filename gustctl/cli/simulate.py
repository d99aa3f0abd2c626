"""``gustctl simulate``: one gust encounter on the default preset or a variation, uncontrolled or
under a controller with explicit hardware (sample rate [Hz], actuator bound [rad/s^2] and delay
[samples]) and, optionally, a truth plant that differs from the controller's design model."""

from __future__ import annotations

import argparse

from ..fileio import resolve_output_path
from ..simulation import time_grid
from . import UsageError
from .case import add_case_options, case_meta, plant_from_args, print_summary

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a wing flying through a gust",
                       description="Simulate the mGK wing through a gust and print a summary "
                       "(or write the trajectory as JSON).",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_case_options(p)
    p.add_argument("--controller", default="none", metavar="SPEC",
                   help="controller: a registered name with optional key=value settings, "
                        "e.g. none, optimal, proportional:gain=500 (see `gustctl controllers --settings`)")
    p.add_argument("--json", metavar="PATH", help="write the trajectory as one JSON object to PATH "
                   "(a regular file; a symlink is written through)")
    from .closed_loop import add_sensor_options     # after the case options in --help

    add_sensor_options(p)
    p.set_defaults(func=run)


def json_target(args: argparse.Namespace):
    """Check ``--json`` before any work is done: a path that cannot be written fails at once."""
    if args.json is None:
        return None
    try:
        return resolve_output_path(args.json)
    except ValueError as exc:
        raise UsageError(f"--json: {exc}") from None


def hardware_title(traj) -> str:
    """``", 1000 Hz, |u| <= 5 rad/s^2, delay 2, lag 0.02 s, noise-free, truth tau1=0.3"`` for a title:
    the hardware's label (:meth:`gustctl.hardware.Hardware.label`) of a closed-loop run."""
    from ..hardware import FIELD_NAMES, Hardware

    sensors, actuator = traj.meta.get("sensors", {}), traj.meta.get("actuator", {})
    parts = []
    if sensors.get("mode") in ("sampled", "continuous"):
        values = {**{k: v for k, v in sensors.items() if k in FIELD_NAMES},
                  **{k: v for k, v in actuator.items() if k in FIELD_NAMES}}
        parts.append(Hardware.from_dict(values).label())
    truth = traj.meta.get("truth", {}).get("overrides")
    if truth:
        parts.append("truth " + ",".join(f"{k}={v:g}" for k, v in truth.items()))
    return "".join(", " + p for p in parts)


def run(args: argparse.Namespace) -> int:
    from .closed_loop import simulate_with_controller

    target = json_target(args)
    plant = plant_from_args(args)
    grid = time_grid(plant, args.steps)
    meta = case_meta(args)
    traj = simulate_with_controller(plant, grid, args, meta)
    if target is not None:
        traj.to_json(target)
    else:
        print_summary(traj, f"gustctl simulate: GR {plant.gust.gust_ratio:g}, W {args.gust_width:g}c, "
                      f"x_C {args.pitch_axis:g}c, {plant.gust.name}, controller {args.controller}, "
                      f"{args.steps} steps{hardware_title(traj)}")
    return 0
