"""The optimum with constraint rows (terminal box, pitch envelope, rate limit) and an actuator lag
against CasADi + IPOPT.

Not part of the test run. On GR 1.25, W = 3c, x_C = 0.25c with the control held at 500 Hz (the
issue's independent reference), for each problem:

* ``solve_optimal`` (median wall time over ``--repeats`` interleaved calls) and its ratio to the
  solve of the same case without the rows (the "default solve": fixed end, no envelope);
* CasADi + IPOPT, direct multiple shooting on the *same* discretisation: the sampled grid of
  :func:`gustctl.optimal.problem.sampled_grid`, one control per sample, the RK4 step built from
  :func:`gustctl.plant.mgk_terms` with ``xp=casadi`` (no second copy of the model), the envelope
  at the same check nodes (sample instants and t_f), the rate limit on successive samples, the
  lag ``a' = (u - a) / tau`` as a fourth state integrated exactly over each step (its own
  exponential formula here, not gustctl's), exact Hessian, tol 1e-10. J of both, their
  relative difference, and how far IPOPT's control, replayed by gustctl's integrator, violates the
  rows (IPOPT meets them to its tolerance: a violation of 5e-9 rad of a terminal box is worth
  ~1e-5 of J there, which gustctl, meeting the rows exactly, cannot have).

Usage::

    python benchmarks/bench_constraints.py [--steps 1000] [--rate 500] [--repeats 3] [--no-ipopt]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _common import casadi_rk4, median_time, rk4_stage_cost  # noqa: F401  (also puts the project on the path)

import gustctl as g
from gustctl.optimal import DiscreteProblem, Envelope, RateLimit, Terminal, solve_optimal
from gustctl.optimal.problem import sampled_grid

#: label -> solve_optimal keywords (the issue's reference values in the comments).
PROBLEMS = {
    "fixed end (default)": {},                                                  # IPOPT 5.310e-5 s
    "|theta_dot| <= 0.8": {"envelope": {"theta_dot_max": 0.8}},                 # 0.1328 s
    "box 1e-3, 1e-2": {"terminal": Terminal.tolerance(1e-3, 1e-2)},              # 1.602e-5 s
    "box, |theta_dot| <= 0.8, |dtheta| <= 0.5": {"terminal": Terminal.tolerance(1e-3, 1e-2),
                                                 "envelope": {"theta_dot_max": 0.8, "theta_max": 0.5}},  # 0.2555 s
    "box, |u| <= 2": {"terminal": Terminal.tolerance(1e-3, 1e-2), "u_max": 2.0},
    "box, |u| <= 2, |theta_dot| <= 0.8": {"terminal": Terminal.tolerance(1e-3, 1e-2), "u_max": 2.0,
                                          "envelope": {"theta_dot_max": 0.8}},
    "lag 0.02 s": {"actuator_tau": 0.02},                                        # 5.2817e-5 s
    "lag 0.02 s, |u| <= 2": {"actuator_tau": 0.02, "u_max": 2.0},                # 9.880e-2 s
    "|u| <= 2, rate <= 30": {"u_max": 2.0, "u_rate_max": 30.0},
    "lag 0.02 s, |u| <= 2, rate <= 30": {"actuator_tau": 0.02, "u_max": 2.0, "u_rate_max": 30.0},
}


def ipopt_build(plant, grid, sample, problem_kw):
    """IPOPT multiple shooting on the sampled grid: X at the nodes, U one per sample."""
    import casadi as ca

    term = problem_kw.get("terminal", Terminal.fixed())
    env = problem_kw.get("envelope") or {}
    tau = problem_kw.get("actuator_tau")
    rate = problem_kw.get("u_rate_max")
    extra = ([Envelope(**env)] if env else []) + ([RateLimit(rate)] if rate else [])
    P = DiscreteProblem(plant, grid, u_interpolation="previous", sample=sample, terminal=term,
                        u_max=problem_kw.get("u_max"), constraints=extra, actuator_tau=tau)
    nx = 3 if tau is None else 4
    x, u, h = ca.SX.sym("x", nx), ca.SX.sym("u"), ca.SX.sym("h")
    Gs, Gds = ca.SX.sym("G", 4), ca.SX.sym("Gd", 4)
    if tau is None:
        acc = (u, u, u, u)
    else:             # the lag's exact response to the held u from a = x[3]: u + (a - u) exp(-s / tau)
        acc = (x[3], u + (x[3] - u) * ca.exp(-h / (2 * tau)), u + (x[3] - u) * ca.exp(-h / (2 * tau)),
               u + (x[3] - u) * ca.exp(-h / tau))

    nxt, e = casadi_rk4(plant, ca, x[:3], acc, Gs, Gds, h)
    step = ca.Function("step", [x, u, h, Gs, Gds], [nxt if tau is None else ca.vertcat(nxt, acc[3]),
                                                    rk4_stage_cost(h, e)])
    n, m = grid.n_steps, int(sample[-1]) + 1
    X, U = ca.SX.sym("X", nx, n + 1), ca.SX.sym("U", 1, m)
    Gst = np.vstack([grid.G[:-1], grid.G_mid, grid.G_mid, grid.G[1:]])
    Gdst = np.vstack([grid.G_dot[:-1], grid.G_dot_mid, grid.G_dot_mid, grid.G_dot[1:]])
    Us = ca.horzcat(*[U[:, int(j)] for j in sample])
    XN, JK = step.map(n)(X[:, :-1], Us, np.diff(grid.t)[None, :], Gst, Gdst)
    x0 = P.x0
    cons, lo, hi = [ca.vec(X[:, 0] - x0), ca.vec(X[:, 1:] - XN)], [0.0] * (nx * (n + 1)), [0.0] * (nx * (n + 1))
    R = P.rows                                   # the same rows at the same nodes: the problem's own
    for i in range(R.size):
        if np.isinf(R.lo[i]) and np.isinf(R.hi[i]):
            continue
        if R.node[i] >= 0:                       # on the state at a node
            cons.append(ca.dot(ca.DM(R.cx[i]), X[:, int(R.node[i])]))
        else:                                    # on the controls of one or two steps (bound, rate)
            cons.append(sum(R.wc[i, j] * Us[int(R.wstep[i, j])] for j in range(2) if R.wstep[i, j] >= 0))
        lo.append(R.lo[i])
        hi.append(R.hi[i])
    z = ca.vertcat(ca.vec(X), ca.vec(U))
    solver = ca.nlpsol("ms", "ipopt", {"x": z, "f": ca.sum2(JK), "g": ca.vertcat(*cons)},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-10, "ipopt.sb": "yes",
                        "ipopt.max_iter": 3000})
    args = {"x0": np.concatenate([np.tile(x0, n + 1), np.zeros(m)]), "lbg": np.array(lo), "ubg": np.array(hi)}
    return solver, args, P


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-ipopt", action="store_true")
    args = ap.parse_args(argv)
    plant = g.case_plant(1.25, 3.0, 0.25)
    grid0 = g.time_grid(plant, args.steps)
    grid, sample = sampled_grid(plant, grid0, args.rate)
    solve = {k: (lambda kw=kw: solve_optimal(plant, grid0, sample_rate=args.rate, **kw)) for k, kw in PROBLEMS.items()}
    for fn in solve.values():                  # warm up: compile, and the first call's caches
        fn()
    times = {k: [] for k in PROBLEMS}
    results = {}
    for _ in range(args.repeats):              # interleaved: the machine's load hits every problem alike
        for k, fn in solve.items():
            t0 = time.perf_counter()
            results[k] = fn()
            times[k].append(time.perf_counter() - t0)
    base = statistics.median(times["fixed end (default)"])
    print(f"GR 1.25, W 3c, x_C 0.25c, u held at {args.rate:g} Hz, {grid.n_steps} RK4 steps; medians of "
          f"{args.repeats} interleaved solves\n")
    print(f"{'problem':>40} | {'it':>3} {'ms':>8} {'x default':>9} {'J [s]':>12} {'rows held':>9}"
          + ("" if args.no_ipopt else f" | {'IPOPT it':>8} {'ms':>8} {'J IPOPT':>12} {'J/J_ip-1':>9} {'IPOPT viol':>9}"))
    for k, res in results.items():
        t = statistics.median(times[k])
        row = (f"{k:>40} | {res.iterations:3d} {t * 1e3:8.1f} {t / base:9.2f} {res.cost:12.6e} "
               f"{res.stopping.get('active_rows', 0):9d}")
        if not args.no_ipopt:
            try:
                solver, sargs, P = ipopt_build(plant, grid, sample, PROBLEMS[k])
            except ModuleNotFoundError:
                print(row + " | (CasADi not installed: pip install -e .[bench])")
                continue
            t0 = time.perf_counter()
            sol = solver(**sargs)
            ti = time.perf_counter() - t0
            z = np.asarray(sol["x"]).ravel()
            ui = z[P.nx * (grid.n_steps + 1):]
            run = P.rollout(ui)                  # IPOPT's control replayed by gustctl's integrator
            ji, viol = run.cost, float(np.max(P.violation(P.row_values(ui, run))))
            row += (f" | {solver.stats().get('iter_count'):8d} {ti * 1e3:8.1f} {ji:12.6e} {res.cost / ji - 1:+9.1e}"
                    f" {viol:9.1e}")
        print(row)


if __name__ == "__main__":
    main()
