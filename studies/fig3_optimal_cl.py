"""Paper Fig. 3: C_L with and without the optimal manoeuvre, GR = 1.25, W = 1c, 3c, 5c."""

from _optimal_common import WIDTHS, decorate, plt, save, solve_case


def main() -> None:
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
    for ax, w in zip(axes, WIDTHS):
        res, open_loop = solve_case(1.25, w)
        tr = res.trajectory
        ax.plot(open_loop.t_star, open_loop.cl, color="tab:blue", label="no manoeuvre")
        ax.plot(tr.t_star, tr.cl, color="k", label="optimal manoeuvre")
        ax.axhline(tr.cl_ref, color="0.5", lw=0.6)
        decorate(ax, w, "lift coefficient C_L [-]")
        ax.set_title(f"W = {w:g}c, GR = 1.25  (J* = {tr.cost:.2e} s, J0 = {open_loop.cost:.2e} s)", fontsize=9)
    axes[0].legend(fontsize=8)
    save(fig, "fig3_optimal_cl.png")


if __name__ == "__main__":
    main()
