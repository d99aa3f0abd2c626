"""Paper Figs. 5-6: theta, theta_dot, q and alpha_eff of the optimal manoeuvres (15 cases)."""

import numpy as np

from _optimal_common import GUST_RATIOS, WIDTHS, decorate, plt, save, solve_case


def main() -> None:
    rows = [("theta", "pitch angle theta [deg]", np.degrees),
            ("theta_dot", "pitch rate theta_dot [deg/s]", np.degrees),
            ("q", "separation variable q [-]", lambda v: v)]
    fig5, ax5 = plt.subplots(3, 3, figsize=(13, 9), sharex="col")
    fig6, ax6 = plt.subplots(1, 3, figsize=(13, 3.6))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(GUST_RATIOS)))
    for j, w in enumerate(WIDTHS):
        for gr, col in zip(GUST_RATIOS, colors):
            res, _ = solve_case(gr, w)
            tr = res.trajectory
            for i, (name, _, conv) in enumerate(rows):
                ax5[i, j].plot(tr.t_star, conv(getattr(tr, name)), color=col, label=f"GR = {gr:g}")
            ax6[j].plot(tr.t_star, np.degrees(tr.alpha_eff), color=col, label=f"GR = {gr:g}")
        for i, (_, label, _) in enumerate(rows):
            decorate(ax5[i, j], w, label)
        ax5[0, j].set_title(f"W = {w:g}c, x_C = 0.25c", fontsize=9)
        decorate(ax6[j], w, "effective angle of attack [deg]")
        ax6[j].set_title(f"W = {w:g}c, x_C = 0.25c", fontsize=9)
    ax5[0, 0].legend(fontsize=8)
    ax6[0].legend(fontsize=8)
    save(fig5, "fig5_optimal_states.png")
    save(fig6, "fig6_optimal_alpha_eff.png")


if __name__ == "__main__":
    main()
