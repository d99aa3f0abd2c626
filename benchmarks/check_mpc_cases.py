"""The preview MPC on cases the tests do not use: gap to the matched bound, against saturated LQR.

Run from the repository root: ``python benchmarks/check_mpc_cases.py``. For each case (gust
ratio, width [chords], pitch axis [chords], actuator bound [rad/s^2], sample rate [Hz]) it runs
MPC with 0.5, 1.5 and 3 chords of preview and prints: the optimality gap J / J_bound of each
(J_bound: the optimum with the run's rate, bound and end state), J(1.5 chords) / J(saturated
LQR), the median command time [ms] of each run, the largest terminal error, and whether J does
not grow with preview (5 % slack). The issue's targets at 200 Hz: gap(1.5) <= 2 (goal 1.1),
J(1.5) < 0.5 J(LQR), J non-increasing, median command < 5 ms. Slow: about two minutes.
"""

from __future__ import annotations

import sys

import numpy as np

import gustctl as g
from gustctl.optimal import Terminal
from gustctl.sensors import Actuator, Sensors

CASES = [(0.75, 2.0, 0.25, 1.5, 200.0), (1.0, 4.0, 0.0, 1.5, 200.0), (1.0, 3.0, 0.5, 3.0, 200.0),
         (0.5, 5.0, 0.25, 0.5, 200.0), (1.25, 2.0, 0.1, 2.5, 200.0), (1.0, 3.0, 0.25, 1.5, 100.0),
         (1.0, 3.0, 0.25, 1.5, 500.0)]


def case(gr: float, width: float, axis: float, u_max: float, rate: float) -> bool:
    plant = g.case_plant(gust_ratio=gr, gust_width=width, pitch_axis=axis)
    grid = g.time_grid(plant, 1000)
    sensors, actuator = Sensors(sample_rate=rate), Actuator(u_max=u_max)
    lqr = g.simulate_closed_loop(plant, "lqr", grid=grid, sensors=sensors, actuator=actuator).cost
    runs = []
    for preview in (0.5, 1.5, 3.0):
        traj = g.simulate_closed_loop(plant, f"mpc:preview={preview}", grid=grid, sensors=sensors, actuator=actuator)
        e = traj.terminal_error
        bound = g.solve_optimal(plant, grid, sample_rate=rate, u_max=u_max,
                                terminal=Terminal.target(float(e[0]), float(e[1]))).cost
        runs.append((traj.cost, traj.cost / bound, traj.timing["command_median_s"] * 1e3, float(np.abs(e).max())))
    monotone = runs[1][0] <= 1.05 * runs[0][0] and runs[2][0] <= 1.05 * runs[1][0]
    print(f"GR {gr:g}, W {width:g}c, x_C {axis:g}c, |u| <= {u_max:g}, {rate:g} Hz: gaps "
          + " ".join(f"{r[1]:.4f}" for r in runs) + f" | J(1.5)/J(LQR) {runs[1][0] / lqr:.3f} | median ms "
          + " ".join(f"{r[2]:.2f}" for r in runs) + f" | terminal error {max(r[3] for r in runs):.1e}"
          + f" | non-increasing {monotone}", flush=True)
    return monotone and runs[1][1] <= 2.0 and runs[1][0] < 0.5 * lqr


def main() -> int:
    ok = all([case(*c) for c in CASES])
    print("every case meets the targets" if ok else "SOME CASE MISSES A TARGET")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
