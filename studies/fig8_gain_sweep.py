"""Paper Fig. 8: proportional lift feedback converging to the optimal control as K grows.

GR = 0.5, W = 3c, x_C = c/4; continuous, noise-free feedback (the paper's setting) with the
added-mass loop solved exactly. Prints the distance ||u_K - u*|| / ||u*|| per gain and the K
from which u_K is within 5 % of u*. Run from the repository root:
``python studies/fig8_gain_sweep.py``; writes ``reports/figures/fig8_gain_sweep.png``.
"""

from __future__ import annotations

from _optimal_common import N_STEPS, case_plant, decorate, plt, save, solve_optimal, time_grid

from gustctl.controllers import gain_sweep

GAINS = (5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0)
GUST_RATIO, WIDTH = 0.5, 3.0


def main() -> None:
    pl = case_plant(GUST_RATIO, WIDTH)
    grid = time_grid(pl, N_STEPS)
    opt = solve_optimal(pl, grid)
    sweep = gain_sweep(pl, GAINS, grid, u_ref=opt.u_steps)
    print(f"optimum: J = {opt.trajectory.cost:.4g} s, converged = {opt.converged}")
    print(f"{'K':>8} {'rms(C_L - C_L,ref)':>20} {'J [s]':>11} {'||u_K - u*||/||u*||':>21}")
    for K, rms, J, d in zip(sweep.gains, sweep.lift_rms, sweep.cost, sweep.u_distance):
        print(f"{K:8g} {rms:20.4e} {J:11.4e} {d:21.4f}")
    k5 = sweep.converged_gain(0.05)
    print(f"u_K is within 5 % of u* for K >= {k5:g} (of the gains swept)" if k5 is not None
          else "u_K is not within 5 % of u* for any gain swept")

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 7.5), sharex=True)
    colors = plt.cm.viridis_r([0.1 + 0.8 * i / (len(GAINS) - 1) for i in range(len(GAINS))])
    for K, tr, col in zip(sweep.gains, sweep.trajectories, colors):
        ax1.plot(tr.t_star, tr.cl, color=col, lw=1.1, label=f"K = {K:g}")
        ax2.plot(tr.t_star, tr.u, color=col, lw=1.1)
    ot = opt.trajectory
    ax1.plot(ot.t_star, ot.cl, "r--", lw=1.4, label="optimal")
    ax2.step(ot.t_star[:-1], opt.u_steps, "r--", where="post", lw=1.4, label="optimal u*")
    decorate(ax1, WIDTH, "C_L [-]")
    decorate(ax2, WIDTH, "u = pitch acceleration [rad/s^2]")
    ax1.axhline(pl.cl_ref, color="0.4", lw=0.7)
    ax1.set_ylim(pl.cl_ref - 0.06, pl.cl_ref + 0.12)
    ax1.legend(ncol=3, fontsize=8)
    ax2.legend(fontsize=8)
    ax1.set_title(f"Proportional feedback u = -K (C_L - C_L,ref) vs optimum, GR {GUST_RATIO}, W {WIDTH:g}c"
                  + (f"\nu_K within 5 % of u* for K >= {k5:g}" if k5 is not None else ""), fontsize=10)
    save(fig, "fig8_gain_sweep.png")


if __name__ == "__main__":
    main()
