"""Margins figure: the linear feedback loops in the frequency domain, broken at the actuator input.

For every linear controller entry of the study (``proportional``, ``lqr``, ``tvlqr``:
:data:`gustctl.margins.LINEAR_CONTROLLERS`) and every loop its runs close (pitch axis, sample
rate, actuator delay, sensor noise: what the linear loop depends on), the loop is rebuilt from the
study's settings on the design model and analysed by :func:`gustctl.margins.loop_margins`: a Bode
diagram of ``L`` and the gust-to-C_L sensitivity, and a table of the margins. ``tvlqr`` is frozen
at three instants: its first sample, the trailing edge leaving the gust, and one convective time
before the end. This is a linear analysis of the stored settings (no simulation is run); the
actuator's bound is not in it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...margins import LINEAR_CONTROLLERS, LoopMargins, loop_margins
from ..results import REFERENCES
from ..tables import format_value, setting
from .context import FigureContext, shade
from .layout import FigureBlock, empty, label, legend_right, log_axis, mpl_text, new_figure, paged

__all__ = ["margins", "MAX_LOOPS"]

#: Loops (columns) per page and pages per figure.
MAX_LOOPS, MAX_PAGES = 3, 2


def _loops(ctx: FigureContext) -> dict[tuple, dict[str, Any]]:
    """Loop configuration -> the first case run in it and the linear labels run there, in study order."""
    out: dict[tuple, dict[str, Any]] = {}
    for row in ctx.results.rows:
        lab = row["controller"]
        if lab in REFERENCES:
            continue
        entry = ctx.results.controller_entry(lab)
        if str(entry.get("name", "")) not in LINEAR_CONTROLLERS:
            continue
        if setting(row, "actuator_tau") is not None:      # not modelled: said once in the notes
            out.setdefault(("lag",), {"row": row, "labels": []})
            continue
        rate = setting(row, "sample_rate")
        key = (float(row["pitch_axis"]), rate, int(setting(row, "delay_samples") or 0),
               *(setting(row, k) for k in ("noise_cl", "noise_theta", "noise_theta_dot")))
        loop = out.setdefault(key, {"row": row, "labels": []})
        if lab not in loop["labels"]:
            loop["labels"].append(lab)
    return out


def _loop_title(key: tuple, several_axes: bool) -> str:
    xc, rate, delay, n_cl, n_th, n_thd = key
    parts = ["continuous" if rate is None else f"{rate:g} Hz"]
    if delay:
        parts.append(f"delay {delay}")
    noisy = [f"σ {name} = {v:g}" for name, v in (("C_L", n_cl), ("θ", n_th), ("θ̇", n_thd)) if v]
    parts.append("noisy, " + ", ".join(noisy) if noisy else "noise-free")
    if several_axes:
        parts.insert(0, f"x_C = {xc:g}c")
    return ", ".join(parts)


def _analyse(ctx: FigureContext, key: tuple, loop: dict[str, Any], notes: list[str]):
    """``[(label for the legend, style label, shade, LoopMargins)]`` of one loop configuration."""
    from ...plant import case_plant
    from ...sensors import Actuator, Sensors
    from ...simulation import time_grid

    from ...controllers import make_controller

    study = ctx.results.study
    row = loop["row"]
    xc, rate, delay, n_cl, n_th, n_thd = key
    plant = case_plant(float(row["gust_ratio"]), float(row["gust_width"]), xc, str(row["gust"]),
                       preset_name=str(study.get("preset", "xu2022")), overrides=study.get("overrides") or {})
    grid = time_grid(plant, int(study.get("steps", 1000)))
    sensors = Sensors(noise_cl=n_cl, noise_theta=n_th, noise_theta_dot=n_thd,
                      sample_rate="continuous" if rate is None else rate)
    actuator = Actuator(delay_samples=delay)
    p = plant.params
    conv = p.chord / p.speed                                       # one convective time [s]
    out = []
    for lab in loop["labels"]:
        entry = ctx.results.controller_entry(lab)
        instants: list[float | None] = [None]
        if entry["name"] == "tvlqr":
            t0, tf = float(grid.t[0]), float(grid.t[-1])
            instants = [t0, min(plant.t_exit, tf - conv), tf - conv]
        ctrl = None
        for k, t in enumerate(instants):
            try:
                if ctrl is None:                    # one design serves every instant
                    ctrl = make_controller(str(entry["name"]), **(entry.get("settings") or {}))
                    ctrl.setup(plant, grid, sensors, actuator)
                m = loop_margins(plant, ctrl, grid=grid, sensors=sensors, actuator=actuator, instant=t)
            except Exception as exc:  # noqa: BLE001 - one loop that cannot be built must not lose the figure
                notes.append(f"{lab} ({_loop_title(key, True)}): no loop ({type(exc).__name__}: {exc})")
                continue
            name = lab if t is None else f"{lab} at t* = {(m.instant_s or 0.0) / conv:.3g}"
            out.append((name, lab, (k - 1) * 0.45 if len(instants) > 1 else 0.0, m))
    return out


def _gm_text(m: LoopMargins) -> str:
    lo, hi = m.gain_margin_lower, m.gain_margin_upper
    rng = f"{format_value(lo) if lo > 0 else '0'} to {'∞' if not math.isfinite(hi) else format_value(hi)}"
    db = "" if not math.isfinite(m.gain_margin_db) else f" ({m.gain_margin_db:+.1f} dB)"
    return rng + db


def _row_cells(title: str, name: str, m: LoopMargins) -> list[str]:
    pm = "∞ (no crossover)" if not math.isfinite(m.phase_margin_deg) else \
        f"{m.phase_margin_deg:.1f} at {format_value(m.gain_crossover_hz)} Hz"
    samples = m.delay_margin_samples
    dm = "∞" if not math.isfinite(m.delay_margin_s) else (
        f"{1e3 * m.delay_margin_s:.3g} ms" + ("" if samples is None else
                                             f" ({samples:.2g} of a sample)" if samples < 1 else
                                             f" ({samples:.2g} samples)"))
    return [title, name, _gm_text(m), pm, dm, format_value(m.peak_sensitivity),
            format_value(m.gust_sensitivity_low),
            f"{format_value(m.gust_sensitivity_peak)} at {format_value(m.gust_sensitivity_peak_hz)} Hz",
            ("yes" if m.stable else "NO") + (f" (L: {m.unstable_loop_poles} unstable poles)"
                                             if m.unstable_loop_poles else "")]


#: Column heads of the margins table.
TABLE_HEAD = ["loop", "controller", "gain factor stable range", "phase margin [deg]", "delay margin",
              "peak |S|", "|T_cl/T_ol| at 1 mHz", "peak |T_cl/T_ol|", "stable"]


def margins(ctx: FigureContext) -> list[FigureBlock]:
    """A Bode diagram of every linear loop (one column per loop configuration) and its margins table."""
    from matplotlib.lines import Line2D

    title = "Loop margins of the linear controllers (loop broken at the actuator input)"
    loops = _loops(ctx)
    notes: list[str] = []
    if loops.pop(("lag",), None) is not None:
        notes.append("Runs through an actuator with a lag (actuator_tau) have no margins here: the linear loops "
                     "model the actuator's delay, not its lag.")
    if not loops:
        return [empty("margins", title, "the study runs no linear controller (proportional, lqr, tvlqr)"
                      + (" without an actuator lag" if notes else ""))]
    keys = list(loops)
    if len(keys) > MAX_LOOPS * MAX_PAGES:
        notes.append(f"{len(keys) - MAX_LOOPS * MAX_PAGES} further loop configurations not drawn")
        keys = keys[:MAX_LOOPS * MAX_PAGES]
    several_axes = len({k[0] for k in keys}) > 1
    pages = [keys[i:i + MAX_LOOPS] for i in range(0, len(keys), MAX_LOOPS)]
    blocks = []
    for n, page in enumerate(pages):
        ncols, height = max(len(page), 2), 5.9
        fig, gs = new_figure(height, 3, ncols, legend=2.3, hspace=0.55, wspace=0.75)
        rows: list[list[str]] = []
        handles: dict[str, Any] = {}
        for j, key in enumerate(page):
            ax_mag = fig.add_subplot(gs[0, j])
            ax_ph = fig.add_subplot(gs[1, j], sharex=ax_mag)
            ax_gust = fig.add_subplot(gs[2, j], sharex=ax_mag)
            loop_title = _loop_title(key, several_axes)
            for name, lab, t, m in _analyse(ctx, key, loops[key], notes):
                st = ctx.style(lab)
                color = shade(st.color, t) if t else st.color
                kw = dict(color=color, ls=st.dashes, lw=1.3)
                f = m.frequency_hz
                ax_mag.plot(f, 20 * np.log10(np.abs(m.loop_response)), **kw)
                ax_ph.plot(f, _phase(m), **kw)
                ax_gust.plot(f, 20 * np.log10(np.abs(m.gust_closed) / np.abs(m.gust_open)), **kw)
                if math.isfinite(m.gain_crossover_hz):
                    ax_mag.plot([m.gain_crossover_hz], [0.0], marker=st.marker, color=color, mfc="white",
                                ms=6, ls="none")
                handles.setdefault(name, Line2D([], [], marker=st.marker, mfc="white", label=label(name, 36),
                                                **kw))
                rows.append(_row_cells(loop_title, name, m))
            ax_mag.axhline(0.0, color="0.3", lw=0.8, ls=":")
            ax_ph.axhline(-180.0, color="0.3", lw=0.8, ls=":")
            ax_gust.axhline(0.0, color="0.3", lw=0.8, ls=":")
            for ax in (ax_mag, ax_ph, ax_gust):
                ax.set_xscale("log")
                log_axis(ax.xaxis)
            for ax in (ax_mag, ax_ph):
                ax.tick_params(labelbottom=False)
            ax_mag.set_title(mpl_text(loop_title), fontsize=8.5)
            ax_gust.set_xlabel("frequency [Hz]")
            if j == 0:
                ax_mag.set_ylabel(r"$|L|$ [dB]")
                ax_ph.set_ylabel(r"$\angle L$ [deg]")
                ax_gust.set_ylabel("gust-to-$C_L$\n" + r"$|T_{cl}/T_{ol}|$ [dB]")
            _phase_ticks(ax_ph)
        for j in range(len(page), ncols):                  # a lone loop keeps a readable width
            fig.add_subplot(gs[:, j]).set_visible(False)
        hs = list(handles.values()) + [Line2D([], [], color="0.3", ls=":", lw=0.8, label="0 dB, -180 deg"),
                                       Line2D([], [], color="0.3", ls="none", marker="o", mfc="white",
                                              label="gain crossover")]
        legend_right(fig.axes[3 * (len(page) - 1)], hs)
        caption = ("Top: the loop gain |L| and (middle) phase of each linear controller, the loop broken at the "
                   "actuator input (L = -K_c P: the plant from the command to the three sensors, measured while "
                   "the last command is held, so the added-mass feed-through D u is a one-sample delay that the "
                   "controller's own removal of D u must match); markers: gain crossovers. Bottom: the "
                   "gust-to-C_L sensitivity, the closed loop's lift response to the gust's chord average over "
                   "the uncontrolled wing's (0 dB: no change; below: attenuated). Linearised design model at "
                   "the reference, the study's settings, frequencies up to 0.45 of the sample rate; the "
                   "actuator's bound is not in a small-signal loop; tvlqr is frozen at three instants (t*: "
                   "convective time), shaded light to dark. The table states the margins (gain factor range "
                   "of a stable loop, phase margin at the crossover, delay margin = the extra actuator delay "
                   "tolerated, from every crossover's phase margin taken modulo 360 deg; peak sensitivity "
                   "|1/(1+L)|), read at every crossover of python-control's frequency response of L; "
                   "gustctl.margins.loop_margins returns the same numbers.")
        k, t = paged("margins", title, n, len(pages))
        blocks.append(FigureBlock(k, t, caption, fig, height, [], table=(TABLE_HEAD, rows)))
    blocks[0].notes = notes                    # every page's notes, on the first
    return blocks


def _phase(m: LoopMargins) -> np.ndarray:
    """The unwrapped phase of ``L`` [deg], shifted by whole turns so that it lies in (-360, 0] at the gain
    crossover (so the phase margin reads as the distance above the -180 deg line), else at the lowest
    frequency."""
    ph = np.degrees(np.unwrap(np.angle(m.loop_response)))
    f = m.frequency_hz
    ref = np.interp(m.gain_crossover_hz, f, ph) if math.isfinite(m.gain_crossover_hz) else ph[0]
    return ph - 360.0 * math.ceil(ref / 360.0)


def _phase_ticks(ax) -> None:
    """Phase ticks at multiples of 90 degrees."""
    from matplotlib.ticker import MultipleLocator

    lo, hi = ax.get_ylim()
    ax.yaxis.set_major_locator(MultipleLocator(90.0 if hi - lo <= 720 else 180.0))
