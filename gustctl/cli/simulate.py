"""``gustctl simulate``: one gust encounter on the default preset or a variation."""

from __future__ import annotations

import argparse

from ..simulation import simulate, time_grid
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
                        "e.g. none, optimal, proportional:gain=500 (see `gustctl controllers`)")
    p.add_argument("--json", metavar="PATH", help="write the trajectory as one JSON object to PATH")
    try:
        from .closed_loop_options import add_sensor_options
    except ModuleNotFoundError:
        pass
    else:
        add_sensor_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    plant = plant_from_args(args)
    grid = time_grid(plant, args.steps)
    meta = case_meta(args)
    if args.controller.strip().lower() == "none":
        traj = simulate(plant, grid=grid, meta={**meta, "controller": {"name": "none"}})
    else:
        try:
            from .closed_loop_options import simulate_with_controller
        except ModuleNotFoundError:
            raise UsageError(f"--controller: unknown controller {args.controller!r}; valid: none") from None
        traj = simulate_with_controller(plant, grid, args, meta)
    if args.json:
        traj.to_json(args.json)
    else:
        print_summary(traj, f"gustctl simulate: GR {plant.gust.gust_ratio:g}, W {args.gust_width:g}c, "
                      f"x_C {args.pitch_axis:g}c, {plant.gust.name}, controller {args.controller}, "
                      f"{args.steps} steps")
    return 0
