"""MPC command time at 200 Hz against one sample period, and against the solve it repeats.

Run from the repository root: ``python benchmarks/bench_mpc.py [--repeat R] [--rate HZ]``.
Prints, per case (bounded actuator, 1.5 chords of preview, noise-free and noisy), the median
and max time of one MPC command over a whole run (the run's own ``timing``), the median over
R runs of those medians, their ratio to the sample period (the issue: below 1 at 200 Hz), and
the ratio to a baseline measured in the same run: one cold ``solve_optimal`` of the whole
encounter at the same rate (what a command would cost without warm starts and the shrinking
horizon). J, its matched bound and saturated LQR's J are printed alongside.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import gustctl as g
from gustctl.optimal import Terminal
from gustctl.sensors import Actuator, Sensors


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--rate", type=float, default=200.0, help="sample rate [Hz]")
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args(argv)
    period = 1.0 / args.rate
    cases = [(1.25, 3.0, 2.0, 0.0, 0.0), (0.75, 5.0, 1.0, 0.0, 0.0), (1.25, 3.0, 2.0, 0.01, 0.004)]
    print(f"MPC at {args.rate:g} Hz (period {period * 1e3:.2f} ms), preview 1.5 chords, horizon to the end; "
          f"medians of {args.repeat} runs")
    ok = True
    for gr, width, u_max, noise_cl, probe_noise in cases:
        plant = g.case_plant(gust_ratio=gr, gust_width=width)
        grid = g.time_grid(plant, args.steps)
        sensors = Sensors(sample_rate=args.rate, noise_cl=noise_cl)
        actuator = Actuator(u_max=u_max)
        spec = f"mpc:preview=1.5,probe_noise={probe_noise}"
        medians, maxima, walls = [], [], []
        for _ in range(args.repeat):
            start = time.perf_counter()
            traj = g.simulate_closed_loop(plant, spec, grid=grid, sensors=sensors, actuator=actuator)
            walls.append(time.perf_counter() - start)
            medians.append(traj.timing["command_median_s"])
            maxima.append(traj.timing["command_max_s"])
        solves = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            g.solve_optimal(plant, grid, sample_rate=args.rate, u_max=u_max)
            solves.append(time.perf_counter() - start)
        med, solve = statistics.median(medians), statistics.median(solves)
        e = traj.terminal_error
        bound = g.solve_optimal(plant, grid, sample_rate=args.rate, u_max=u_max,
                                terminal=Terminal.target(float(e[0]), float(e[1]))).cost
        lqr = g.simulate_closed_loop(plant, "lqr", grid=grid, sensors=sensors, actuator=actuator).cost
        ok &= med < period
        print(f"GR {gr:g}, W {width:g}c, |u| <= {u_max:g}, noise_cl {noise_cl:g}, probe {probe_noise:g} m/s: "
              f"command median {med * 1e3:.2f} ms (max {statistics.median(maxima) * 1e3:.1f} ms), "
              f"{med / period:.2f} of a period, {med / solve:.3f} of a cold solve ({solve * 1e3:.1f} ms); "
              f"run {statistics.median(walls):.2f} s; J {traj.cost:.5g} s = {traj.cost / bound:.4f} x bound, "
              f"{traj.cost / lqr:.3f} x saturated LQR")
    print("median command below one sample period in every case" if ok else "SLOWER THAN ONE SAMPLE PERIOD")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
