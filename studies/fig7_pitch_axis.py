"""Paper Fig. 7: optimal pitch acceleration for x_C = 0, 0.25c, 0.5c at GR = 0.5, W = 3c.

At mid-chord the added-mass feed-through vanishes (D = 0) and the discrete optimum
ends in a near-impulse at t_f (see gustctl.optimal); the right panel zooms on the
bulk of the manoeuvre.
"""

from _optimal_common import decorate, plt, save, solve_case


def main() -> None:
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
    for xc, col in ((0.0, "tab:red"), (0.25, "k"), (0.5, "tab:blue")):
        res, _ = solve_case(0.5, 3.0, xc)
        tr = res.trajectory
        for ax in axes:
            ax.step(tr.t_star, tr.u, where="post", color=col, lw=1.0,
                    label=f"x_C = {xc:g}c (J* = {tr.cost:.1e} s)")
    for ax in axes:
        decorate(ax, 3.0, "pitch acceleration u [rad/s^2]")
    axes[0].set_title("GR = 0.5, W = 3c: full scale", fontsize=9)
    axes[1].set_title("zoom (mid-chord terminal impulse clipped)", fontsize=9)
    axes[1].set_xlim(-0.2, 5.5)
    axes[1].set_ylim(-2.5, 2.5)
    axes[0].legend(fontsize=8)
    save(fig, "fig7_pitch_axis.png")


if __name__ == "__main__":
    main()
