"""Paper Fig. 4: optimal pitch acceleration for GR = 0.25 .. 1.25 and W = 1c, 3c, 5c."""

import numpy as np

from _optimal_common import GUST_RATIOS, WIDTHS, decorate, plt, save, solve_case


def main() -> None:
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(GUST_RATIOS)))
    for ax, w in zip(axes, WIDTHS):
        for gr, col in zip(GUST_RATIOS, colors):
            res, _ = solve_case(gr, w)
            tr = res.trajectory
            ax.step(tr.t_star, tr.u, where="post", color=col, lw=1.0, label=f"GR = {gr:g}")
        decorate(ax, w, "pitch acceleration u [rad/s^2]")
        ax.set_title(f"W = {w:g}c, x_C = 0.25c", fontsize=9)
    axes[0].legend(fontsize=8)
    save(fig, "fig4_optimal_u.png")


if __name__ == "__main__":
    main()
