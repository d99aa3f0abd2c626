"""Reproduce Xu & Lagor Fig. 2: the non-manoeuvring wing in sine-squared gusts.

C_L, q and alpha_eff for GR = 0.25 ... 1.25 at W = 3c, x_C = 0.25c, theta = 5 deg
held. Writes ``reports/figures/fig2_open_loop.png`` (or the path given).

    python studies/fig2_open_loop.py [OUT.png]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import gustctl as g
from gustctl.plotting import gust_ratio_colors, mark_gust, save, use_agg

GUST_RATIOS = (0.25, 0.5, 0.75, 1.0, 1.25)
WIDTH_CHORDS = 3.0


def main(out: str | Path = Path(__file__).resolve().parents[1] / "reports" / "figures" / "fig2_open_loop.png"):
    use_agg()
    import matplotlib.pyplot as plt

    params = g.xu2022()
    colors = gust_ratio_colors(GUST_RATIOS)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    inset = axes[0].inset_axes([0.55, 0.3, 0.42, 0.35])     # zoom on the post-exit undershoot
    for gr in GUST_RATIOS:
        plant = g.Plant(params, g.SineSquaredGust(gr, WIDTH_CHORDS * params.chord))
        tr = g.simulate(plant)
        kw = dict(color=colors[gr], lw=1.6, label=f"GR = {gr:g}")
        axes[0].plot(tr.t_star, tr.cl, **kw)
        inset.plot(tr.t_star, tr.cl, color=colors[gr], lw=1.2)
        axes[1].plot(tr.t_star, tr.q, **kw)
        axes[2].plot(tr.t_star, np.degrees(tr.alpha_eff), **kw)
    for ax, ylab, title in zip(axes, ["$C_L$", "$q$", r"$\alpha_\mathrm{eff}$ [deg]"],
                               ["(a) lift", "(b) GK state q", r"(c) effective angle of attack"]):
        mark_gust(ax, WIDTH_CHORDS, label=ax is axes[0])
        ax.set_xlabel(r"convective time $t^* = Ut/c$ [chords]")
        ax.set_ylabel(ylab)
        ax.set_title(title, loc="left")
        ax.grid(alpha=0.3)
    axes[0].axhline(params.cl_ref, color="k", lw=0.8, ls=":")
    inset.set_xlim(1 + WIDTH_CHORDS - 0.5, tr.t_star[-1])
    inset.set_ylim(0.25, 0.42)
    inset.axhline(params.cl_ref, color="k", lw=0.8, ls=":")
    inset.axvline(1 + WIDTH_CHORDS, color="0.3", ls="--", lw=1.0)
    inset.set_title("undershoot after exit", fontsize=7)
    inset.tick_params(labelsize=7)
    axes[2].legend(*axes[0].get_legend_handles_labels(), fontsize=7, loc="upper right")
    fig.suptitle(f"Open-loop gust encounter, W = {WIDTH_CHORDS:g}c, "
                 rf"$\theta$ = {np.degrees(params.theta_ref):g} deg, $x_C$ = {params.pitch_axis:g}c (Xu & Lagor Fig. 2)")
    save(fig, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
