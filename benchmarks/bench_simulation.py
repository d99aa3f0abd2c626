"""Simulation benchmark and accuracy report (not part of the test run).

Prints, for the default case (GR 1.25, W 3c, x_C 0.25c) and a narrow-gust case:
the observed convergence order of RK4 on the graded, aligned and uniform grids;
the median wall time of one default simulation (N = 1000) against scipy's
``solve_ivp`` (DOP853, rtol 1e-10) on the same case, measured in the same run;
and the largest Jacobian mismatch against complex step at random states.

    python benchmarks/bench_simulation.py [--repeats 21]
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import median_time as _median_time
from scipy.integrate import solve_ivp

import gustctl as g
from gustctl.plant import mgk_terms


def plant(gr, w, xc):
    return g.case_plant(gr, w, xc)


def orders(pl, spacing, ns=(250, 500, 1000, 2000)):
    fine = g.simulate(pl, grid=g.time_grid(pl, 64000))
    err = [np.max(np.abs(g.simulate(pl, grid=g.time_grid(pl, n, spacing=spacing)).states[-1] - fine.states[-1]))
           for n in ns]
    return np.log2(np.array(err[:-1]) / np.array(err[1:])), err


def median_time(fn, repeats):
    return _median_time(fn, repeats)[0]


def jacobian_mismatch(n_points=300, seed=1):
    rng = np.random.default_rng(seed)
    worst = 0.0
    for xc in (0.0, 0.25, 0.5):
        pl = plant(1.25, 3.0, xc)
        c = pl.coefficients
        for _ in range(n_points):
            t = rng.uniform(-0.2, pl.t_exit + 1.0)
            G, Gd = (float(v) for v in pl.gust_averages(t))
            x = np.array([pl.params.theta_ref + rng.normal(0, 0.3), rng.normal(0, 2), rng.uniform(0.05, 1)])
            u = rng.normal(0, 30)
            jac = pl.jacobians(x, u, G=G, G_dot=Gd)
            h = 1e-30
            for j in range(4):
                xc_ = x.astype(complex)
                uc = complex(u)
                if j < 3:
                    xc_[j] += 1j * h
                else:
                    uc += 1j * h
                r = mgk_terms(c, xc_[0], xc_[1], xc_[2], uc, G, Gd, np)
                f = np.array([r.theta_rate, r.theta_dot_rate, r.q_rate]).imag / h
                a = jac.f_x[:, j] if j < 3 else jac.f_u
                b = jac.cl_x[j] if j < 3 else jac.cl_u
                worst = max(worst, np.max(np.abs(a - f) / (1 + np.abs(f))),
                            abs(b - np.imag(r.cl) / h) / (1 + abs(np.imag(r.cl) / h)))
    return worst


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=21)
    args = ap.parse_args()
    for case in ((1.25, 3.0, 0.25), (0.5, 1.0, 0.0)):
        pl = plant(*case)
        for spacing in ("graded", "aligned", "uniform"):
            o, e = orders(pl, spacing)
            print(f"GR {case[0]:g} W {case[1]:g}c x_C {case[2]:g}c  {spacing:8s} orders "
                  + " ".join(f"{v:.2f}" for v in o) + f"   error at N=1000: {e[2]:.2e}")
    pl = plant(1.25, 3.0, 0.25)
    grid = g.time_grid(pl, 1000)
    t_rk4 = median_time(lambda: g.simulate(pl, grid=grid), args.repeats)
    t_grid = median_time(lambda: g.time_grid(pl, 1000), args.repeats)
    t_cli = median_time(lambda: g.simulate(pl, n_steps=1000), args.repeats)

    def rhs(t, y):
        G, Gd = (float(v) for v in pl.gust_averages(t))
        r = pl.terms(y, 0.0, G=G, G_dot=Gd)
        return [r.theta_rate, r.theta_dot_rate, r.q_rate]

    t0, tf = pl.horizon
    t_ivp = median_time(lambda: solve_ivp(rhs, (t0, tf), pl.reference_state, method="DOP853", rtol=1e-10,
                                          atol=1e-12), max(3, args.repeats // 4))
    print(f"\none default simulation (N = 1000, grid reused): median {t_rk4 * 1e3:.2f} ms")
    print(f"building the grid (gust averages at 2001 times): median {t_grid * 1e3:.2f} ms")
    print(f"one default simulation including its grid: median {t_cli * 1e3:.2f} ms")
    print(f"solve_ivp DOP853 rtol 1e-10 on the same case: median {t_ivp * 1e3:.1f} ms; "
          f"ratio RK4 / solve_ivp = {t_cli / t_ivp:.3f}")
    print(f"largest Jacobian mismatch vs complex step (relative, 900 random points): {jacobian_mismatch():.2e}")


if __name__ == "__main__":
    main()
