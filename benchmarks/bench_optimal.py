"""Benchmark of the optimal-control solvers (not part of the test run).

Solves the 17 paper cases (GR 0.25..1.25 x W 1c, 3c, 5c at x_C = 0.25c; x_C = 0 and 0.5c
at GR = 0.5, W = 3c) with ``newton`` and ``bryson-ho``, then compares, in the same run:

* CasADi + IPOPT: direct multiple shooting on the *same* RK4/ZOH discretisation (the RK4
  step is built from :func:`gustctl.plant.mgk_terms` with ``xp=casadi``, so no second copy
  of the model), exact Hessian; build time reported separately, solve time compared.
* python-control ``control.optimal.solve_optimal_trajectory`` (collocation) at small N
  (slow: about 11 min at N = 40 on 2 cores; ``--skip-pc`` leaves it out).

Usage::

    python benchmarks/bench_optimal.py [--steps 1000] [--repeats 5] [--pc-steps 40] [--skip-pc]

CasADi is an optional extra: ``pip install -e .[bench]`` (or ``pip install casadi``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import median_time

import gustctl as g
from gustctl.optimal import solve_optimal
from gustctl.plant import mgk_terms
from gustctl.simulation import rk4_run, simulate, time_grid

CASES = ([(gr, w, 0.25) for w in (1.0, 3.0, 5.0) for gr in (0.25, 0.5, 0.75, 1.0, 1.25)]
         + [(0.5, 3.0, 0.0), (0.5, 3.0, 0.5)])


def case_plant(gr, w, xc):
    return g.case_plant(gr, w, xc)


# ---- CasADi + IPOPT, multiple shooting on the same RK4/ZOH grid -----------------------------
def casadi_build(plant, grid):
    import casadi as ca

    c = plant.coefficients
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    h = ca.SX.sym("h")
    Gs = ca.SX.sym("G", 4)
    Gds = ca.SX.sym("Gd", 4)

    def f(xx, i):
        r = mgk_terms(c, xx[0], xx[1], xx[2], u, Gs[i], Gds[i], xp=ca)
        return ca.vertcat(r.theta_rate, r.theta_dot_rate, r.q_rate), r.cl - plant.cl_ref

    k1, e1 = f(x, 0)
    k2, e2 = f(x + h / 2 * k1, 1)
    k3, e3 = f(x + h / 2 * k2, 2)
    k4, e4 = f(x + h * k3, 3)
    xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    Jk = h / 12 * (e1 ** 2 + 2 * e2 ** 2 + 2 * e3 ** 2 + e4 ** 2)
    step = ca.Function("step", [x, u, h, Gs, Gds], [xn, Jk])
    n = grid.n_steps
    X = ca.SX.sym("X", 3, n + 1)
    U = ca.SX.sym("U", 1, n)
    Gst = np.vstack([grid.G[:-1], grid.G_mid, grid.G_mid, grid.G[1:]])
    Gdst = np.vstack([grid.G_dot[:-1], grid.G_dot_mid, grid.G_dot_mid, grid.G_dot[1:]])
    dt = np.diff(grid.t)
    XN, JK = step.map(n)(X[:, :-1], U, dt[None, :], Gst, Gdst)
    x0 = plant.reference_state
    cons = ca.vertcat(ca.vec(X[:, 0] - x0), ca.vec(X[:, 1:] - XN),
                      X[0, n] - plant.params.theta_ref, X[1, n])
    z = ca.vertcat(ca.vec(X), ca.vec(U))
    nlp = {"x": z, "f": ca.sum2(JK), "g": cons}
    opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-10, "ipopt.sb": "yes"}
    solver = ca.nlpsol("ms", "ipopt", nlp, opts)
    z0 = np.concatenate([np.tile(x0, n + 1), np.zeros(n)])       # X is column-major: x0 per node
    return solver, z0, cons.shape[0]


def casadi_solve(solver, z0, ncons, n):
    sol = solver(x0=z0, lbg=np.zeros(ncons), ubg=np.zeros(ncons))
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--pc-steps", type=int, default=20,
                    help="collocation intervals for python-control (its SLSQP solve is slow: ~10 min at 40)")
    ap.add_argument("--skip-pc", action="store_true")
    args = ap.parse_args(argv)
    print(f"gustctl optimal-control benchmark: N = {args.steps}, {args.repeats} repeats (medians)\n")
    print(f"{'case':>22} | {'newton it':>9} {'time s':>8} {'J* [s]':>11} | "
          f"{'bryson-ho it':>12} {'time s':>8} {'J [s]':>11} {'J/J*-1':>8} | {'J0 [s]':>9}")
    tot_bh = 0.0
    for gr, w, xc in CASES:
        pl = case_plant(gr, w, xc)
        grid = time_grid(pl, args.steps)
        tn, rn = median_time(lambda: solve_optimal(pl, grid, method="newton"), args.repeats)
        tb, rb = median_time(lambda: solve_optimal(pl, grid, method="bryson-ho"), 1)
        tot_bh += tb
        j0 = simulate(pl, grid=grid).cost
        flag = "" if rn.converged and rb.converged else "  (NOT converged)"
        print(f"GR {gr:4.2f} W {w:g}c x_C {xc:4.2f}c | {rn.iterations:9d} {tn:8.3f} {rn.cost:11.4e} | "
              f"{rb.iterations:12d} {tb:8.3f} {rb.cost:11.4e} {rb.cost / rn.cost - 1:8.2%} | {j0:9.3e}{flag}")
    print(f"\nBryson-Ho total over the 17 cases: {tot_bh:.2f} s (target < 30 s)\n")

    # Head-to-head at GR = 1.25, W = 3c.
    pl = case_plant(1.25, 3.0, 0.25)
    grid = time_grid(pl, args.steps)
    tn, rn = median_time(lambda: solve_optimal(pl, grid, method="newton"), args.repeats)
    print(f"GR 1.25, W 3c, N = {args.steps}: newton median {tn * 1e3:.1f} ms, {rn.iterations} it, J* = {rn.cost:.8e}")
    try:
        import casadi  # noqa: F401
    except ModuleNotFoundError:
        print("CasADi not installed: `pip install -e .[bench]` (or `pip install casadi`) to compare with IPOPT.")
    else:
        t0 = time.perf_counter()
        solver, z0, ncons = casadi_build(pl, grid)
        tbuild = time.perf_counter() - t0
        ti, (ui, stats) = median_time(lambda: casadi_solve(solver, z0, ncons, grid.n_steps), args.repeats)
        Ji = rk4_run(pl, grid, pl.reference_state, u_steps=ui).cost
        print(f"CasADi+IPOPT multiple shooting: build {tbuild:.3f} s, solve median {ti * 1e3:.1f} ms "
              f"({stats.get('iter_count')} it, {stats.get('return_status')}), J = {Ji:.8e}")
        print(f"  ratio newton / IPOPT solve time = {tn / ti:.3f};  J_newton / J_IPOPT - 1 = {rn.cost / Ji - 1:.2e}")
    if not args.skip_pc:
        n = args.pc_steps
        gridn = time_grid(pl, n)
        tn_s, rn_s = median_time(lambda: solve_optimal(pl, gridn, method="newton"), args.repeats)
        t0 = time.perf_counter()
        try:
            res = pc_solve(pl, gridn)
        except Exception as exc:  # report, do not hide the rest of the benchmark
            print(f"python-control collocation, N = {n}: failed: {type(exc).__name__}: {exc}")
            return
        tpc = time.perf_counter() - t0
        upc = np.asarray(res.inputs).ravel()
        tpts = np.asarray(gridn.t)
        # Collocation's control is piecewise linear between its nodes (and often zig-zags from
        # node to node): replay it as such on a fine grid, not as a held value per step.
        Jpc = simulate(pl, lambda t, x: float(np.interp(t, tpts, upc)), grid=time_grid(pl, 4000)).cost
        Jzoh = rk4_run(pl, gridn, pl.reference_state, u_steps=upc[:-1]).cost
        print(f"python-control collocation, N = {n}: {tpc:.2f} s, success {res.success}, own cost "
              f"{float(res.cost):.4e}; J of its u replayed (piecewise linear, 4000 RK4 steps) = {Jpc:.4e}, "
              f"(held per step on its own grid) = {Jzoh:.4e}")
        print(f"  newton on the same N: {tn_s * 1e3:.1f} ms, J* = {rn_s.cost:.4e}; time ratio newton / "
              f"python-control = {tn_s / tpc:.2e}")


if __name__ == "__main__":
    main()
