"""Shared pieces of the optimal-pitching study scripts (paper Figs. 3-7).

Run a script from the repository root, e.g. ``python studies/fig4_optimal_u.py``;
figures go to ``reports/figures/``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import gustctl as g  # noqa: E402
from gustctl.optimal import solve_optimal  # noqa: E402
from gustctl.simulation import simulate, time_grid  # noqa: E402

FIGURES = ROOT / "reports" / "figures"
GUST_RATIOS = (0.25, 0.5, 0.75, 1.0, 1.25)
WIDTHS = (1.0, 3.0, 5.0)
N_STEPS = 1000


def case_plant(gust_ratio: float, width_chords: float, pitch_axis: float = 0.25) -> g.Plant:
    """The paper's wing (preset xu2022) in a sine-squared gust."""
    p = g.xu2022(pitch_axis=pitch_axis)
    return g.Plant(p, g.make_gust("sine-squared", gust_ratio=gust_ratio, width=width_chords * p.chord))


def solve_case(gust_ratio, width_chords, pitch_axis=0.25, method="newton"):
    """Optimal and uncontrolled trajectories of one case on the same grid."""
    pl = case_plant(gust_ratio, width_chords, pitch_axis)
    grid = time_grid(pl, N_STEPS)
    res = solve_optimal(pl, grid, method=method)
    if not res.converged:
        print(f"warning: GR {gust_ratio}, W {width_chords}c, x_C {pitch_axis}c did not converge", file=sys.stderr)
    return res, simulate(pl, grid=grid)


def decorate(ax, width_chords: float, ylabel: str) -> None:
    """Gust region shaded (t* = 0 .. W/c), trailing-edge exit dashed (t* = 1 + W/c)."""
    ax.axvspan(0.0, width_chords, color="0.88", zorder=0, label="_gust")
    ax.axvline(1.0 + width_chords, color="k", ls="--", lw=0.8)
    ax.set_xlabel("convective time t* = U t / c [-]")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def save(fig, name: str) -> Path:
    FIGURES.mkdir(parents=True, exist_ok=True)
    path = FIGURES / name
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {path.relative_to(ROOT)}")
    return path
