"""``gustctl optimize``: the optimal pitch manoeuvre for one gust encounter."""

from __future__ import annotations

import argparse
import sys

from ..optimal import DEFAULT_TOL, METHODS, solve_optimal
from ..simulation import time_grid
from . import EXIT_NOT_CONVERGED, EXIT_OK, UsageError
from .types import integer, number
from .case import add_case_options, case_meta, plant_from_args, print_summary

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("optimize", help="optimal open-loop pitching through a gust",
                       description="Solve the optimal-control problem of the spec (minimise "
                       "1/2 int (C_L - C_L,ref)^2 dt with theta(tf) = theta_ref, theta_dot(tf) = 0) "
                       "on the RK4 grid, and print a summary or write the optimal trajectory as JSON. "
                       "Exit status 3 if the solver did not converge.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_case_options(p)
    p.add_argument("--method", default="newton", choices=list(METHODS),
                   help="solver: the paper's Bryson-Ho gradient method or Gauss-Newton SQP")
    p.add_argument("--tol", type=number(gt=0), default=DEFAULT_TOL,
                   help="stopping tolerance on |psi| and I_JJ - I_psiJ I_psipsi^-1 I_psiJ")
    p.add_argument("--max-iter", type=integer(ge=1), default=None, metavar="N",
                   help="iteration limit (default: 50 for newton, 2000 for bryson-ho)")
    p.add_argument("--json", metavar="PATH",
                   help="write the optimal trajectory and a 'solver' object as one JSON object to PATH")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    plant = plant_from_args(args)
    grid = time_grid(plant, args.steps)
    try:
        res = solve_optimal(plant, grid, method=args.method, tol=args.tol, max_iter=args.max_iter)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    traj = res.trajectory
    traj.meta.update(case_meta(args))
    solver = res.solver_info()
    if args.json:
        traj.to_json(args.json, extra={"solver": solver})
    else:
        print_summary(traj, f"gustctl optimize: GR {plant.gust.gust_ratio:g}, W {args.gust_width:g}c, "
                      f"x_C {args.pitch_axis:g}c, {plant.gust.name}, {args.steps} steps", file=sys.stdout)
        print(f"  solver         {res.method}: {res.iterations} iterations, "
              f"{'converged' if res.converged else 'NOT converged'}, {res.wall_s:.3g} s, "
              f"|psi| {res.stopping['psi_norm']:.2e}, "
              f"I_JJ - I_psiJ I_psipsi^-1 I_psiJ {res.stopping['projected_gradient']:.2e} (tol {args.tol:g})")
    if not res.converged:
        print(f"gustctl optimize: {res.method} did not converge in {res.iterations} iterations "
              f"(|psi| {res.stopping['psi_norm']:.2e}, projected gradient "
              f"{res.stopping['projected_gradient']:.2e}, tol {args.tol:g})", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return EXIT_OK
