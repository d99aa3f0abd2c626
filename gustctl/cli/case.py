"""Case options shared by ``simulate``, ``optimize`` and friends."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..gusts import GUSTS, gust_options, parse_gust_spec
from ..params import PRESETS
from ..plant import Plant, case_plant
from ..simulation import DEFAULT_STEPS, MAX_STEPS
from ..validation import check_input_number
from . import UsageError
from .types import gust_ratio, integer, number

__all__ = ["add_case_options", "plant_from_args", "print_summary"]


def add_case_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--preset --gust-ratio --gust-width --pitch-axis --gust --steps``."""
    g = parser.add_argument_group("case")
    g.add_argument("--preset", default="xu2022", choices=sorted(PRESETS),
                   help="parameter preset (default: %(default)s)")
    g.add_argument("--gust-ratio", type=gust_ratio, default=1.25, metavar="GR",
                   help="gust ratio V_max/U; negative for a downward gust, 0 for none (default: %(default)s)")
    g.add_argument("--gust-width", type=number(), default=3.0, metavar="W",
                   help="gust width in chords, > 0 (default: %(default)s)")
    g.add_argument("--pitch-axis", type=number(), default=0.25, metavar="XC",
                   help="pitch axis in chords from the leading edge, in [0, 1] (default: %(default)s)")
    g.add_argument("--gust", default="sine-squared", metavar="PROFILE[:KEY=VALUE,...]",
                   help="gust profile with options: " + "; ".join(
                       name + (" (" + ", ".join(f"{k}={v}" for k, v in gust_options(name).items()) + ")"
                               if gust_options(name) else "")
                       for name in GUSTS if name != "none")
                   + ". Turbulence length_scale and cutoff in chords, intensity = sigma_w/U "
                     "(default: %(default)s)")
    g.add_argument("--steps", type=integer(ge=2, le=MAX_STEPS), default=DEFAULT_STEPS, metavar="N",
                   help=f"RK4 steps on [0, t_exit + 5 tau1], integer in [2, {MAX_STEPS}] (default: %(default)s)")


def plant_from_args(args: argparse.Namespace) -> Plant:
    """Build the plant; bad values raise :class:`UsageError` naming the option."""
    if not args.gust_width > 0:
        raise UsageError(f"--gust-width must be > 0 chords, got {args.gust_width:g}")
    try:
        profile, options = parse_gust_spec(args.gust)
        for key, value in options.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                check_input_number(key, value)
    except ValueError as exc:
        raise UsageError(f"--gust: {exc}") from None
    try:
        return case_plant(args.gust_ratio, args.gust_width, args.pitch_axis, args.gust, preset_name=args.preset)
    except ValueError as exc:
        message = str(exc)
        if message.startswith("pitch_axis "):
            message = "--pitch-axis " + message.removeprefix("pitch_axis ")
        elif message.split(" ", 1)[0] in (*gust_options(profile), "spectrum"):
            message = f"--gust {args.gust}: {message}"
        raise UsageError(message) from None


def case_meta(args: argparse.Namespace) -> dict[str, Any]:
    """The case options as given on the command line (chords), for ``meta``."""
    return {"case": {"preset": args.preset, "gust_ratio": args.gust_ratio,
                     "gust_width_chords": args.gust_width, "pitch_axis_chords": args.pitch_axis,
                     "gust": args.gust, "steps": args.steps}}


def print_summary(traj, title: str, file=None) -> None:
    """The short human summary: peak and minimum C_L, J, terminal errors and, for a controller,
    the wall time of its command calls [us] (to ``file``, default stdout)."""
    file = sys.stdout if file is None else file   # looked up per call: sys.stdout may be replaced
    s = traj.summary()
    print(title, file=file)
    print(f"  C_L peak       {s['cl_max']:.6g}  (C_L,ref = {traj.cl_ref:g})", file=file)
    print(f"  C_L minimum    {s['cl_min']:.6g}", file=file)
    print(f"  J              {s['cost']:.6g} s   (1/2 int (C_L - C_L,ref)^2 dt)", file=file)
    print(f"  theta(tf) - theta_ref   {s['theta_error_rad']:.3e} rad", file=file)
    print(f"  theta_dot(tf)           {s['theta_dot_error_rad_s']:.3e} rad/s", file=file)
    timing = getattr(traj, "timing", None)
    if timing and timing.get("samples"):
        p99 = timing.get("command_p99_s")
        print(f"  command time   median {timing['command_median_s'] * 1e6:.3g} us"
              + (f", p99 {p99 * 1e6:.3g} us" if p99 is not None else "")
              + f", max {timing['command_max_s'] * 1e6:.3g} us over {timing['samples']} calls", file=file)
        misses, period = timing.get("deadline_misses"), timing.get("sample_period_s")
        if misses is not None and period:
            print(f"  deadline misses {misses} of {timing['samples']} commands took longer than the "
                  f"{period * 1e3:.3g} ms sample period", file=file)
        prep = timing.get("prepare_mean_s")
        if prep is not None:
            budget, late = timing.get("prepare_budget_s"), timing.get("prepare_deadline_misses")
            print(f"  preparation    mean {prep * 1e6:.3g} us per sample, p99 {timing['prepare_p99_s'] * 1e6:.3g} us, "
                  f"max {timing['prepare_max_s'] * 1e6:.3g} us off the sample path"
                  + (f"; {late} longer than their {budget * 1e3:.3g} ms budget" if budget and late is not None else ""),
                  file=file)
