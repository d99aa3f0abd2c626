"""Figure helpers shared by the study scripts and reports (matplotlib).

Every time axis is convective time ``t* = U t / c`` [chords]; the gust region
(leading-edge entry ``t* = 0`` to leading-edge exit ``t* = W/c``) is shaded and
the trailing-edge exit ``t* = 1 + W/c`` is a dashed line (``docs/problem.md``,
"Units and conventions").
"""

from __future__ import annotations

from typing import Iterable

__all__ = ["use_agg", "mark_gust", "gust_ratio_colors", "save"]


def use_agg() -> None:
    """Select the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")


def mark_gust(ax, width_chords: float, *, label: bool = True) -> None:
    """Shade the gust region and mark the trailing-edge exit on a ``t*`` axis."""
    ax.axvspan(0.0, width_chords, color="0.88", zorder=0, label="gust region" if label else None)
    ax.axvline(1.0 + width_chords, color="0.3", ls="--", lw=1.0,
               label="trailing-edge exit" if label else None)


def gust_ratio_colors(gust_ratios: Iterable[float]):
    """One colour per gust ratio, light to dark, consistent across figures."""
    import matplotlib.pyplot as plt

    grs = list(gust_ratios)
    cmap = plt.get_cmap("viridis")
    n = max(len(grs) - 1, 1)
    return {gr: cmap(0.85 * (1 - i / n)) for i, gr in enumerate(grs)}


def save(fig, path) -> None:
    """Save a figure (creating the folder) at 150 dpi and close it.

    The file is written under a unique temporary name and moved into place
    (:func:`gustctl.fileio.atomic_path`), so two processes saving the same figure
    at once both succeed and nobody reads half an image. The format follows the
    extension of ``path`` (PNG when it has none).
    """
    from pathlib import Path

    import matplotlib.pyplot as plt

    from .fileio import atomic_path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fmt = path.suffix[1:].lower() or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=150, bbox_inches="tight")
    plt.close(fig)
