"""Benchmark of the optimal-control solvers against CasADi + IPOPT (not part of the test run).

For the 17 paper cases (GR 0.25..1.25 x W 1c, 3c, 5c at x_C = 0.25c; x_C = 0 and 0.5c at
GR = 0.5, W = 3c) with the default problem (piecewise-linear control, fixed terminal), and
for bounded (``|u| <= 0.6 max|u*|``), tolerance (``|theta(tf) - theta_ref| <= 1e-3 rad``,
``|theta_dot(tf)| <= 1e-3 rad/s``) and free-terminal variants of GR 1.25, W 3c, it compares
in the same run:

* ``newton`` (median solve time of ``solve_optimal``, trajectory included);
* CasADi + IPOPT: direct multiple shooting on the *same* discretisation (the RK4 step
  with the same stage controls is built from :func:`gustctl.plant.mgk_terms` with
  ``xp=casadi``, so no second copy of the model), exact Hessian, tol 1e-10; build time
  left out, median solve time compared;
* optionally ``bryson-ho`` on the paper cases (``--bryson-ho``) and python-control's
  collocation at small N (``--pc``; slow: minutes).

Reported: J* of both (the IPOPT control replayed by gustctl's integrator), their relative
difference, iterations, the time ratio newton / IPOPT, and its median over the cases.

Usage::

    python benchmarks/bench_optimal.py [--steps 1000] [--repeats 3] [--bryson-ho] [--pc [--pc-steps 20]]

CasADi is an optional extra: ``pip install -e .[bench]`` (or ``pip install casadi``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _common import casadi_rk4, median_time, rk4_stage_cost

import gustctl as g
from gustctl.optimal import Terminal, solve_optimal
from gustctl.simulation import rk4_run, simulate, time_grid

CASES = ([(gr, w, 0.25) for w in (1.0, 3.0, 5.0) for gr in (0.25, 0.5, 0.75, 1.0, 1.25)]
         + [(0.5, 3.0, 0.0), (0.5, 3.0, 0.5)])


def case_plant(gr, w, xc):
    return g.case_plant(gr, w, xc)


# ---- CasADi + IPOPT, multiple shooting on the same RK4 grid, piecewise-linear u ------------
def casadi_build(plant, grid, *, terminal=None, u_max=None):
    """IPOPT multiple shooting: states at the N + 1 nodes, u at the N + 1 nodes (linear between)."""
    import casadi as ca

    terminal = Terminal.fixed() if terminal is None else terminal
    x = ca.SX.sym("x", 3)
    u0 = ca.SX.sym("u0")
    u1 = ca.SX.sym("u1")
    h = ca.SX.sym("h")
    Gs = ca.SX.sym("G", 4)
    Gds = ca.SX.sym("Gd", 4)
    um = 0.5 * (u0 + u1)
    xn, e = casadi_rk4(plant, ca, x, (u0, um, um, u1), Gs, Gds, h)
    step = ca.Function("step", [x, u0, u1, h, Gs, Gds], [xn, rk4_stage_cost(h, e)])
    n = grid.n_steps
    X = ca.SX.sym("X", 3, n + 1)
    U = ca.SX.sym("U", 1, n + 1)
    Gst = np.vstack([grid.G[:-1], grid.G_mid, grid.G_mid, grid.G[1:]])
    Gdst = np.vstack([grid.G_dot[:-1], grid.G_dot_mid, grid.G_dot_mid, grid.G_dot[1:]])
    XN, JK = step.map(n)(X[:, :-1], U[:, :-1], U[:, 1:], np.diff(grid.t)[None, :], Gst, Gdst)
    x0 = plant.reference_state
    cons = [ca.vec(X[:, 0] - x0), ca.vec(X[:, 1:] - XN)]
    lo, hi = [0.0] * (3 * (n + 1)), [0.0] * (3 * (n + 1))
    psi = [X[0, n] - plant.params.theta_ref, X[1, n]]
    for i in range(2):
        if np.isfinite(terminal.lo[i]) or np.isfinite(terminal.hi[i]):
            cons.append(psi[i])
            lo.append(terminal.lo[i])
            hi.append(terminal.hi[i])
    z = ca.vertcat(ca.vec(X), ca.vec(U))
    nlp = {"x": z, "f": ca.sum2(JK), "g": ca.vertcat(*cons)}
    opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-10, "ipopt.sb": "yes"}
    solver = ca.nlpsol("ms", "ipopt", nlp, opts)
    z0 = np.concatenate([np.tile(x0, n + 1), np.zeros(n + 1)])       # X is column-major: x0 per node
    bound = np.inf if u_max is None else u_max
    lbx = np.r_[np.full(3 * (n + 1), -np.inf), np.full(n + 1, -bound)]
    ubx = np.r_[np.full(3 * (n + 1), np.inf), np.full(n + 1, bound)]
    return solver, {"x0": z0, "lbg": np.array(lo), "ubg": np.array(hi), "lbx": lbx, "ubx": ubx}


def casadi_solve(solver, args, n):
    sol = solver(**args)
    z = np.asarray(sol["x"]).ravel()
    return z[3 * (n + 1):], solver.stats()


# ---- python-control collocation ----------------------------------------------------------------
def pc_solve(plant, grid):
    import control
    import control.optimal as opt

    ref = plant.cl_ref

    def upd(t, x, u, params):
        G, Gd = plant.gust_averages(x[3])
        return np.append(plant.dynamics(x[:3], u[0], G=float(G), G_dot=float(Gd)), 1.0)

    sys4 = control.nlsys(upd, None, inputs=1, states=4, name="mgk_time")   # time as 4th state

    def cost(x, u):
        G, Gd = plant.gust_averages(x[3])
        return 0.5 * (float(plant.lift(x[:3], u[0], G=float(G), G_dot=float(Gd))) - ref) ** 2

    n = grid.n_steps
    timepts = np.asarray(grid.t)           # the same nodes as the RK4 grid it is replayed on
    x0 = np.append(plant.reference_state, 0.0)
    A = np.array([[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0]])    # acts on [x (4), u]
    target = plant.terminal_target
    term = [opt.LinearConstraint(A, target, target)] if hasattr(opt, "LinearConstraint") else \
        [(__import__("scipy").optimize.LinearConstraint, A, target, target)]
    fn = getattr(opt, "solve_optimal_trajectory", None) or opt.solve_ocp
    res = fn(sys4, timepts, x0, cost, terminal_constraints=term, trajectory_method="collocation",
             initial_guess=(np.tile(x0[:, None], (1, n + 1)), np.zeros((1, n + 1))))
    return res


def compare(label, pl, grid, repeats, table, **problem):
    """One row: newton vs IPOPT on the same problem, same run."""
    tn, rn = median_time(lambda: solve_optimal(pl, grid, **problem), repeats)
    row = f"{label:>34} | {rn.iterations:3d} {tn * 1e3:8.1f} {rn.cost:12.5e} {rn.stopping['active_bounds']:4d}"
    try:
        solver, args = casadi_build(pl, grid, **problem)
    except ModuleNotFoundError:
        print(row + " | (CasADi not installed: pip install -e .[bench])")
        return
    ti, (ui, stats) = median_time(lambda: casadi_solve(solver, args, grid.n_steps), repeats)
    Ji = rk4_run(pl, grid, pl.reference_state, u_steps=ui, u_interpolation="linear").cost
    ratio = tn / ti
    table.append(ratio)
    flag = "" if rn.converged and stats.get("success") else "  (NOT converged)"
    print(f"{row} | {stats.get('iter_count'):4d} {ti * 1e3:8.1f} {Ji:12.5e} | {rn.cost / Ji - 1:+9.1e} "
          f"{ratio:6.3f}{flag}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bryson-ho", action="store_true", help="also time Bryson-Ho on the paper cases")
    ap.add_argument("--pc", action="store_true", help="also run python-control's collocation (slow)")
    ap.add_argument("--pc-steps", type=int, default=20,
                    help="collocation intervals for python-control (its SLSQP solve is slow: ~10 min at 40)")
    args = ap.parse_args(argv)
    print(f"gustctl optimal-control benchmark: N = {args.steps}, {args.repeats} repeats (medians), "
          "piecewise-linear u, same RK4 discretisation for both solvers\n")
    print(f"{'case':>34} | {'it':>3} {'newton ms':>8} {'J* [s]':>12} {'act':>4} | {'it':>4} {'IPOPT ms':>8} "
          f"{'J IPOPT':>12} | {'J/J_ip-1':>9} {'t/t_ip':>6}")
    ratios: dict[str, list[float]] = {"paper cases": [], "variants": []}
    for gr, w, xc in CASES:
        pl = case_plant(gr, w, xc)
        compare(f"GR {gr:4.2f} W {w:g}c x_C {xc:4.2f}c", pl, time_grid(pl, args.steps), args.repeats,
                ratios["paper cases"])
    pl = case_plant(1.25, 3.0, 0.25)
    grid = time_grid(pl, args.steps)
    peak = float(np.max(np.abs(solve_optimal(pl, grid).u)))
    for label, problem in (("bounded |u| <= 0.6 max|u*|", {"u_max": 0.6 * peak}),
                           ("tolerance 1e-3 rad, 1e-3 rad/s", {"terminal": Terminal.tolerance(1e-3, 1e-3)}),
                           ("free terminal", {"terminal": Terminal.free()}),
                           ("tolerance + bounded", {"terminal": Terminal.tolerance(1e-3, 1e-3),
                                                    "u_max": 0.6 * peak})):
        compare(f"GR 1.25 W 3c: {label}", pl, grid, args.repeats, ratios["variants"], **problem)
    for name, r in ratios.items():
        if r:
            print(f"\nnewton / IPOPT solve time, {name}: median {statistics.median(r):.3f} "
                  f"(min {min(r):.3f}, max {max(r):.3f})")
    if args.bryson_ho:
        total = 0.0
        for gr, w, xc in CASES:
            pl = case_plant(gr, w, xc)
            gr_ = time_grid(pl, args.steps)
            tb, rb = median_time(lambda: solve_optimal(pl, gr_, method="bryson-ho"), 1)
            total += tb
            print(f"bryson-ho GR {gr:4.2f} W {w:g}c x_C {xc:4.2f}c: {rb.iterations} it, {tb:.2f} s, "
                  f"J = {rb.cost:.5e}{'' if rb.converged else ' (NOT converged)'}")
        print(f"Bryson-Ho total over the 17 cases: {total:.2f} s")
    if args.pc:
        n = args.pc_steps
        gridn = time_grid(pl, n)
        tn_s, rn_s = median_time(lambda: solve_optimal(pl, gridn), args.repeats)
        t0 = time.perf_counter()
        try:
            res = pc_solve(pl, gridn)
        except Exception as exc:  # report, do not hide the rest of the benchmark
            print(f"python-control collocation, N = {n}: failed: {type(exc).__name__}: {exc}")
            return
        tpc = time.perf_counter() - t0
        upc = np.asarray(res.inputs).ravel()
        # Collocation's control is piecewise linear between its nodes: replay it as such.
        Jpc = simulate(pl, upc, grid=gridn, u_interpolation="linear").cost
        print(f"python-control collocation, N = {n}: {tpc:.2f} s, success {res.success}, own cost "
              f"{float(res.cost):.4e}; J of its u replayed (piecewise linear) = {Jpc:.4e}")
        print(f"  newton on the same N: {tn_s * 1e3:.1f} ms, J* = {rn_s.cost:.4e}; time ratio newton / "
              f"python-control = {tn_s / tpc:.2e}")


if __name__ == "__main__":
    main()
