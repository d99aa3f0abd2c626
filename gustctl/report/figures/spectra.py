"""Spectra figure: for turbulent cases, the realised gust spectrum against its target, and the lift's.

A turbulent gust (``von-karman:...``, ``dryden:...``; :mod:`gustctl.turbulence`) is a seeded
sum of Fourier modes with Gaussian amplitudes of variance ``Phi(Omega) dOmega``. Its realised
spectrum is read from those amplitudes (the seed and settings are in every stored trajectory's
``meta["gust"]``; regenerating the field is a deterministic FFT, no simulation), averaged over the
case's realisations in logarithmic frequency bins, and drawn against the von Karman or Dryden target,
with the target seen through the chord (the chord average ``G`` filters eddies shorter than the
chord). Frequencies are temporal, ``f = U Omega / 2 pi`` (frozen turbulence), spectra one-sided
per Hz.

The lift spectra are periodograms of ``C_L - C_L,ref`` over the whole encounter (the discrete gust
under the turbulence included), Hann-windowed, averaged over the realisations: the uncontrolled
wing and each controller of one hardware per panel. One encounter lasts ``t_f``: below about
``1/t_f`` a record this short resolves nothing (dotted).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..results import REFERENCES
from .context import FigureContext
from .layout import NONE_COLOR, FigureBlock, empty, grid_shape, label, legend_right, log_axis, mpl_text, new_figure

__all__ = ["spectra", "realised_gust_spectrum", "lift_spectrum", "MAX_HARDWARE"]

#: Hardware panels of lift spectra per turbulent case, and turbulent cases per figure.
MAX_HARDWARE, MAX_CASES = 3, 2
#: Frequency bins of the realised gust spectrum (log-spaced).
_BINS = 36


def _is_turbulent(gust: str) -> bool:
    from ...gusts import TURBULENCE

    return gust.split(":", 1)[0].strip() in TURBULENCE


def _field(meta_gust: dict[str, Any]):
    from ...turbulence import FrozenTurbulence

    return FrozenTurbulence(str(meta_gust["spectrum"]), float(meta_gust["intensity"]),
                            float(meta_gust["length_scale_chords"]), int(meta_gust["seed"]),
                            float(meta_gust.get("cutoff_chords", 0.25)))


def realised_gust_spectrum(fields: list, chord: float, speed: float):
    """The realised and target one-sided spectra of vertical velocity against temporal frequency.

    Parameters
    ----------
    fields : list of gustctl.turbulence.FrozenTurbulence
        Realisations of one spectrum and settings (different seeds).
    chord, speed : float
        [m], [m/s].

    Returns
    -------
    f : ndarray
        Bin centres [Hz].
    realised : ndarray
        Mean periodogram of the realisations' modes per bin [(m/s)^2/Hz].
    target, through_chord : ndarray
        The target spectrum at ``f``, and the target times the chord filter ``|J0 - i J1|^2`` (what
        the chord average ``G`` sees) [(m/s)^2/Hz].
    """
    omegas, powers = [], []
    for fld in fields:
        r = fld.realise(chord, speed)
        d_omega = float(r.omega[0])
        omegas.append(r.omega)
        powers.append(np.abs(r.amplitude) ** 2 / (2.0 * d_omega))        # E|A|^2 = 2 Phi dOmega
    omega = np.concatenate(omegas)
    power = np.concatenate(powers)
    edges = np.geomspace(omega.min(), omega.max() * (1 + 1e-12), _BINS + 1)
    idx = np.digitize(omega, edges) - 1
    centre = np.sqrt(edges[:-1] * edges[1:])
    realised = np.array([power[idx == k].mean() if np.any(idx == k) else np.nan for k in range(_BINS)])
    per_hz = 2 * math.pi / speed                                           # Phi dOmega = S df
    target = fields[0].psd(centre, chord, speed)
    from scipy.special import j0, j1

    z = 0.5 * chord * centre
    chord_filter = j0(z) ** 2 + j1(z) ** 2
    return speed * centre / (2 * math.pi), realised * per_hz, target * per_hz, target * chord_filter * per_hz


def lift_spectrum(trajs: list, cl_ref: float, n: int = 2048):
    """Mean Hann-windowed periodogram of ``C_L - C_L,ref`` of trajectories over one time window.

    Returns ``(f [Hz], PSD [1/Hz])``; each trajectory is resampled on ``n`` uniform instants of
    the window (the shortest of the runs').
    """
    tf = min(float(tr.t[-1]) for tr in trajs)
    t0 = max(float(tr.t[0]) for tr in trajs)
    t = np.linspace(t0, tf, n, endpoint=False)
    dt = t[1] - t[0]
    w = np.hanning(n)
    psd = []
    for tr in trajs:
        x = np.interp(t, tr.t, tr.cl) - cl_ref
        spec = np.fft.rfft(w * (x - x.mean()))
        psd.append(2.0 * dt * np.abs(spec) ** 2 / np.sum(w ** 2))
    f = np.fft.rfftfreq(n, dt)
    return f[1:], np.mean(psd, axis=0)[1:]


def _hardware(row: dict[str, Any]) -> str:
    """A short hardware title: the row's label, ``200 Hz, |u| ≤ 3 rad/s^2, noise_cl 0.01``."""
    return str(row.get("hardware", "")).replace("<=", "≤")


def _y_to_view(ax) -> None:
    """The y range of what the x range shows (log axes), with a little room."""
    lo, hi = ax.get_xlim()
    ys = [y[(x >= lo) & (x <= hi) & (y > 0)] for x, y in
          ((np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)) for ln in ax.get_lines())
          if np.size(x) > 2]
    ys = [y for y in ys if y.size]
    if ys:
        allv = np.concatenate(ys)
        ax.set_ylim(allv.min() / 3, allv.max() * 3)


def _wrap(text: str, ncols: int) -> str:
    """A panel title in lines that fit one of ``ncols`` columns."""
    import textwrap

    return "\n".join(textwrap.wrap(text, width=max(28, 120 // ncols), break_long_words=False))


def spectra(ctx: FigureContext) -> list[FigureBlock]:
    """Per turbulent case: realised gust spectrum against the target, and lift spectra per hardware."""
    from matplotlib.lines import Line2D

    title = "Turbulence: the realised gust spectrum, and the lift's with and without control"
    cases: dict[tuple, dict[str, Any]] = {}
    for row in ctx.results.rows:
        if not _is_turbulent(str(row.get("gust", ""))):
            continue
        key = (row["gust"], float(row["gust_ratio"]), float(row["gust_width"]), float(row["pitch_axis"]))
        entry = cases.setdefault(key, {"none": None, "hardware": {}})
        if row["controller"] == "none":
            entry["none"] = entry["none"] or row
        elif row["controller"] not in REFERENCES:
            entry["hardware"].setdefault(row["hardware_key"], []).append(row)
    if not cases:
        return [empty("spectra", title, "the study has no turbulent case (a von-karman:... or dryden:... gust)")]
    notes: list[str] = []
    keys = list(cases)
    if len(keys) > MAX_CASES:
        notes.append(f"{len(keys) - MAX_CASES} further turbulent cases not drawn")
        keys = keys[:MAX_CASES]
    params = ctx.params
    chord, speed = float(params.get("chord", 0.1)), float(params.get("speed", 0.2))
    panels = []
    for key in keys:
        hw = list(cases[key]["hardware"].items())
        if len(hw) > MAX_HARDWARE:
            notes.append(f"{key[0]}, GR {key[1]:g}: lift spectra of {len(hw) - MAX_HARDWARE} further hardware "
                         "set-ups not drawn")
            hw = hw[:MAX_HARDWARE]
        panels.append((key, "gust", None))
        panels += [(key, "lift", h) for h in hw]
    nrows, ncols = grid_shape(len(panels), max_cols=4 if len(panels) == 4 else 3)
    height = min(3.1 * nrows + 0.3, 6.3)
    fig, gs = new_figure(height, nrows, ncols, legend=2.2, hspace=1.0, wspace=0.75, title_lines=3)
    handles: dict[str, Any] = {}
    letters = "abcdefghijkl"
    reach = []
    for i, (key, kind, hw) in enumerate(panels):
        ax = fig.add_subplot(gs[i // ncols, i % ncols])
        base = cases[key]["none"]
        none_trajs = [tr for tr in (ctx.traj(k, notes) for k in (base or {}).get("trajectories", [])) if tr]
        tf = max((float(tr.t[-1]) for tr in none_trajs), default=math.nan)
        if kind == "gust":
            fields = [_field(tr.meta["gust"]) for tr in none_trajs if isinstance(tr.meta.get("gust"), dict)
                      and "spectrum" in tr.meta["gust"]]
            if not fields:
                ax.set_visible(False)
                notes.append(f"{key[0]}: no stored realisation settings; the gust spectrum is not drawn")
                continue
            f, real, target, seen = realised_gust_spectrum(fields, chord, speed)
            ok = np.isfinite(real) & (real > 0)
            ax.plot(f[ok], real[ok], color=NONE_COLOR, marker="o", ms=3.5, ls="none", mfc="white")
            ax.plot(f, target, color="black", lw=1.4)
            ax.plot(f, seen, color="0.45", lw=1.2, ls="--")
            handles.setdefault("g:real", Line2D([], [], color=NONE_COLOR, marker="o", ms=3.5, ls="none",
                                                mfc="white", label=f"realised ({len(fields)} seeds, binned)"))
            handles.setdefault("g:target", Line2D([], [], color="black", lw=1.4,
                                                  label=f"{fields[0].spectrum} target"))
            handles.setdefault("g:seen", Line2D([], [], color="0.45", lw=1.2, ls="--",
                                                label="target through the chord (G)"))
            ax.set_ylabel(r"$S_w$ [(m/s)$^2$/Hz]")
            gust = key[0].replace(":", ": ").replace(",", ", ")
            ax.set_title(mpl_text(_wrap(f"({letters[i]}) gust {gust}, GR {key[1]:g}, W = {key[2]:g}c", ncols)),
                         fontsize=8.5)
            reach.append(fields[0].band_variance(chord, speed) / (fields[0].intensity * speed) ** 2)
        else:
            rows = hw[1]
            st_none = ctx.style("none")
            if none_trajs:
                f, p = lift_spectrum(none_trajs, ctx.cl_ref)
                ax.plot(f, p, color=st_none.color, lw=1.3)
                handles.setdefault("none", Line2D([], [], color=st_none.color, lw=1.3, label="none (uncontrolled)"))
            for row in rows:
                trajs = [tr for tr in (ctx.traj(k, notes) for k in row.get("trajectories", [])) if tr]
                if not trajs:
                    continue
                lab = row["controller"]
                st = ctx.style(lab)
                f, p = lift_spectrum(trajs, ctx.cl_ref)
                st.plot_history(ax, f, p, lw=1.1)
                handles.setdefault(lab, st.handle(label(lab, 34), lw=1.1))
            ax.set_ylabel(r"$S_{C_L}$ [1/Hz]")
            ax.set_title(mpl_text(_wrap(f"({letters[i]}) lift, {_hardware(rows[0])}", ncols)), fontsize=8.5)
        if math.isfinite(tf):
            ax.axvline(1.0 / tf, color="0.35", ls=":", lw=0.9)
        ax.set_xscale("log")
        ax.set_yscale("log")
        log_axis(ax.xaxis)
        log_axis(ax.yaxis)
        if kind == "lift" and math.isfinite(tf):
            ax.set_xlim(0.5 / tf, 40.0)                    # the record's lowest frequency to well past the gust's
            _y_to_view(ax)
        ax.set_xlabel("frequency $f = U\\Omega/2\\pi$ [Hz]" if kind == "gust" else "frequency [Hz]")
    hs = list(handles.values()) + [Line2D([], [], color="0.35", ls=":", lw=0.9, label="1 / encounter time")]
    legend_right(fig.axes[min(ncols, len(fig.axes)) - 1], hs)
    caption = ("Gust panels: the one-sided spectrum of the vertical velocity of the case's realisations (from "
               "their Fourier amplitudes, averaged over the seeds in logarithmic bins) against the target "
               "spectrum (black) and the target as the chord average G sees it (dashed: eddies shorter than the "
               "chord are averaged out); frozen turbulence, f = U Ω / 2π. "
               + (f"The resolved band holds {100 * reach[0]:.0f} % of the target variance (cut-off wavelength "
                  "and the domain's lowest mode). " if reach else "")
               + "Lift panels: periodograms of C_L - C_L,ref over the whole encounter (the discrete gust under "
               "the turbulence included; Hann window, mean over the realisations), uncontrolled and with each "
               "controller on one hardware. Dotted: 1 / the encounter time, below which one encounter resolves "
               "nothing.")
    return [FigureBlock("spectra", title, caption, fig, height, notes)]
