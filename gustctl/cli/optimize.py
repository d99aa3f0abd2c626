"""``gustctl optimize``: the optimal pitch manoeuvre for one gust encounter."""

from __future__ import annotations

import argparse
import sys

from ..optimal import DEFAULT_TOL, METHODS, Terminal, solve_optimal
from ..simulation import time_grid
from . import EXIT_NOT_CONVERGED, EXIT_OK, UsageError
from .case import add_case_options, case_meta, plant_from_args, print_summary
from .types import integer, number

__all__ = ["add_parser", "run"]


def _pair(text: str, name: str, n_min: int) -> list[float]:
    parts = text.split(",")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        raise UsageError(f"{name} must be {'one or two' if n_min == 1 else 'two'} comma-separated numbers, "
                         f"got {text!r}") from None
    if not n_min <= len(vals) <= 2:
        raise UsageError(f"{name} must be {'one or two' if n_min == 1 else 'two'} comma-separated numbers, "
                         f"got {text!r}")
    return vals


def _terminal(args: argparse.Namespace) -> Terminal | str:
    given = [o for o, v in (("--terminal", args.terminal), ("--terminal-tol", args.terminal_tol),
                            ("--terminal-target", args.terminal_target)) if v is not None]
    if len(given) > 1:
        raise UsageError(f"give at most one of --terminal, --terminal-tol, --terminal-target, got {' and '.join(given)}")
    try:
        if args.terminal_tol is not None:
            return Terminal.tolerance(*_pair(args.terminal_tol, "--terminal-tol", 1))
        if args.terminal_target is not None:
            return Terminal.target(*_pair(args.terminal_target, "--terminal-target", 2))
    except ValueError as exc:
        raise UsageError(f"{given[0]}: {exc}") from None
    return args.terminal or "fixed"


def add_parser(sub) -> None:
    p = sub.add_parser("optimize", help="optimal open-loop pitching through a gust",
                       description="Solve the optimal-control problem (minimise 1/2 int (C_L - C_L,ref)^2 dt, "
                       "by default with theta(tf) = theta_ref, theta_dot(tf) = 0 and u piecewise linear "
                       "between the grid nodes) on the RK4 grid, and print a summary or write the optimal "
                       "trajectory as JSON. Exit status 3 if the solver did not converge.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_case_options(p)
    g = p.add_argument_group("problem")
    g.add_argument("--terminal", choices=["fixed", "free"], default=None,
                   help="terminal condition: the paper's fixed theta(tf) = theta_ref, theta_dot(tf) = 0 "
                   "(default), or free")
    g.add_argument("--terminal-tol", metavar="EPS_THETA[,EPS_OMEGA]", default=None,
                   help="terminal tolerance box |theta(tf) - theta_ref| <= EPS_THETA [rad] and "
                   "|theta_dot(tf)| <= EPS_OMEGA [rad/s] (theta_dot(tf) free if EPS_OMEGA is not given)")
    g.add_argument("--terminal-target", metavar="D_THETA,OMEGA", default=None,
                   help="terminal target theta(tf) - theta_ref = D_THETA [rad], theta_dot(tf) = OMEGA [rad/s]")
    g.add_argument("--u-max", type=number(gt=0), default=None, metavar="U",
                   help="actuator bound |u| <= U [rad/s^2] (default: none)")
    g.add_argument("--theta-max", type=number(gt=0), default=None, metavar="RAD",
                   help="pitch envelope |theta - theta_ref| <= RAD [rad] at every sample instant and t_f "
                   "(every node without --sample-rate), met exactly (default: none)")
    g.add_argument("--theta-dot-max", type=number(gt=0), default=None, metavar="RAD_S",
                   help="pitch-rate envelope |theta_dot| <= RAD_S [rad/s], held like --theta-max (default: none)")
    g.add_argument("--sample-rate", type=number(gt=0), default=None, metavar="HZ",
                   help="sampled actuator: u held over each sample period 1/HZ [s] (default: u piecewise "
                   "linear between the grid nodes)")
    p.add_argument("--method", default="newton", choices=list(METHODS),
                   help="solver: Gauss-Newton SQP, or the paper's Bryson-Ho gradient method (fixed "
                   "terminal, no bound)")
    p.add_argument("--tol", type=number(gt=0), default=DEFAULT_TOL,
                   help="stopping tolerance on the terminal violation and the projected gradient "
                   "I_JJ - I_psiJ I_psipsi^-1 I_psiJ")
    p.add_argument("--max-iter", type=integer(ge=1), default=None, metavar="N",
                   help="iteration limit (default: 50 for newton, 2000 for bryson-ho); for newton the fast "
                   "method's, after which the robust one goes on (see --no-fallback)")
    p.add_argument("--no-fallback", dest="fallback", action="store_false",
                   help="newton: stop at --max-iter instead of going on with the robust method (Newton with the "
                   "full Hessian, then from a feasible point) when the fast one stops short (by default it goes on)")
    p.add_argument("--json", metavar="PATH",
                   help="write the optimal trajectory and a 'solver' object as one JSON object to PATH")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .simulate import json_target

    target = json_target(args)                     # an unwritable --json fails now, before any work
    plant = plant_from_args(args)
    terminal = _terminal(args)
    grid = time_grid(plant, args.steps)
    try:
        res = solve_optimal(plant, grid, method=args.method, tol=args.tol, max_iter=args.max_iter,
                            terminal=terminal, u_max=args.u_max, sample_rate=args.sample_rate,
                            envelope={"theta_max": args.theta_max, "theta_dot_max": args.theta_dot_max},
                            fallback=args.fallback)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    traj = res.trajectory
    traj.meta.update(case_meta(args))
    solver = res.solver_info()
    if target is not None:
        traj.to_json(target, extra={"solver": solver})
    else:
        print_summary(traj, f"gustctl optimize: GR {plant.gust.gust_ratio:g}, W {args.gust_width:g}c, "
                      f"x_C {args.pitch_axis:g}c, {plant.gust.name}, {traj.n_steps} steps, "
                      f"u {traj.u_interpolation}", file=sys.stdout)
        via = f", then {res.fallback}" if res.fallback else ""
        print(f"  solver         {res.method}{via}: {res.iterations} iterations, "
              f"{'NOT converged' if not res.converged else 'converged' if res.message == 'stopping test met' else 'converged (' + res.message + ')'}, {res.wall_s:.3g} s, "
              f"terminal violation {res.stopping['psi_norm']:.2e}, projected gradient "
              f"{res.stopping['projected_gradient']:.2e} (tol {args.tol:g}), "
              f"{res.stopping.get('active_bounds', 0)} controls on the bound, "
              f"{res.stopping.get('active_rows', 0)} constraint rows on a bound")
    if not res.converged:
        print(f"gustctl optimize: {res.method} did not converge in {res.iterations} iterations "
              f"({res.message}; terminal violation {res.stopping['psi_norm']:.2e}, projected gradient "
              f"{res.stopping['projected_gradient']:.2e}, tol {args.tol:g})", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return EXIT_OK
