"""Closed-loop timings: K = 1000 against open loop on the same grid, and 1000 noisy runs.

Run from the repository root: ``python benchmarks/bench_closedloop.py [--repeat R]``.
Prints medians over R repetitions (default 7) and the ratios the issue sets:
closed loop at K = 1000 <= 3x open loop; 1000 noisy closed-loop runs < 10 s.
"""

from __future__ import annotations

import argparse
import sys

from _common import median_time as _median_time

import gustctl as g
from gustctl.closedloop import simulate_batch, simulate_closed_loop
from gustctl.controllers import ProportionalController
from gustctl.sensors import Sensors
from gustctl.simulation import simulate, time_grid


def median_time(fn, repeat):
    return _median_time(fn, repeat, warmup=True)[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args(argv)
    pl = g.case_plant(0.5, 3.0, 0.25)
    grid = time_grid(pl, args.steps)
    ctrl = ProportionalController(gain=1000.0)
    t_open = median_time(lambda: simulate(pl, grid=grid), args.repeat)
    cont = Sensors(sample_rate="continuous")
    t_cont = median_time(lambda: simulate_closed_loop(pl, ctrl, grid, sensors=cont), args.repeat)
    t_default = median_time(lambda: simulate_closed_loop(pl, ctrl, grid), args.repeat)
    rate = args.steps / pl.horizon[1]
    ugrid = time_grid(pl, args.steps, spacing="uniform")
    t_open_u = median_time(lambda: simulate(pl, grid=ugrid), args.repeat)
    sampled = Sensors(noise_cl=0.01, sample_rate=rate)
    t_samp = median_time(lambda: simulate_closed_loop(pl, ctrl, ugrid, sensors=sampled), args.repeat)
    pl5 = g.case_plant(0.5, 3.0, 0.5)
    grid5 = time_grid(pl5, args.steps)
    t_open5 = median_time(lambda: simulate(pl5, grid=grid5), args.repeat)
    t_cont5 = median_time(lambda: simulate_closed_loop(pl5, ProportionalController(gain=1000.0), grid5,
                                                       sensors=cont), args.repeat)
    print(f"grid: {args.steps} steps, GR 0.5, W 3c; medians of {args.repeat}")
    print(f"open loop (rk4_run), x_C = c/4                 {t_open * 1e3:8.2f} ms")
    print(f"proportional K=1000, continuous, x_C = c/4     {t_cont * 1e3:8.2f} ms   ratio {t_cont / t_open:5.2f}")
    print(f"proportional K=1000, default 1000 Hz, x_C = c/4 {t_default * 1e3:8.2f} ms   ratio {t_default / t_open:5.2f}")
    print(f"proportional K=1000, sampled {rate:.0f} Hz + noise   {t_samp * 1e3:8.2f} ms   ratio {t_samp / t_open_u:5.2f}"
          " (vs open loop on the uniform grid)")
    print(f"open loop, x_C = c/2                           {t_open5 * 1e3:8.2f} ms")
    print(f"proportional K=1000, continuous, x_C = c/2     {t_cont5 * 1e3:8.2f} ms   ratio {t_cont5 / t_open5:5.2f}"
          " (auto sub-steps, stiff: pole ~ -1900/s)")
    for spec in ("proportional:gain=500", "lqr"):
        sensors = Sensors(noise_cl=0.01, noise_theta=1e-4, noise_theta_dot=1e-3, sample_rate=rate)
        t_batch = median_time(lambda: simulate_batch(pl, spec, 1000, ugrid, sensors=sensors),
                              max(1, args.repeat // 3))
        print(f"1000 noisy runs, {spec:<22} batch        {t_batch:8.2f} s   ({t_batch:.2f} s < 10 s: "
              f"{'yes' if t_batch < 10 else 'NO'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
