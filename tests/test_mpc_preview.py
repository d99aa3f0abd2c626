"""The gust-preview MPC on the issue's bounded case: more preview never costs more, the bound holds.

(Its own file: the slowest MPC test, so that pytest-xdist runs it beside tests/test_mpc.py.)"""

import numpy as np

import gustctl as g
from gustctl.study.scoring import GAP_TOL

from test_mpc import _matched_bound, _run


def test_more_preview_never_costs_more_and_the_bound_holds():
    """The issue's check on GR 1.25, W = 3c with |u| <= 2 rad/s^2 at 200 Hz (the unbounded optimum
    peaks at 3.6 rad/s^2): J(0.5) >= J(1.5) >= J(3) within 5 %, each J at or above its matched
    bound, 1.5 chords within 1.1x of it and below half of saturated LQR's J."""
    plant = g.case_plant(gust_ratio=1.25, gust_width=3.0)
    grid = g.time_grid(plant, 800)
    rate, u_max = 200.0, 2.0
    costs, gaps = [], []
    for preview in (0.5, 1.5, 3.0):
        traj = _run(plant, grid, f"mpc:preview={preview}", rate, u_max)
        assert np.max(np.abs(traj.u)) <= u_max * (1 + 1e-12)
        costs.append(traj.cost)
        gaps.append(traj.cost / _matched_bound(plant, grid, traj, rate, u_max))
    assert all(gap >= 1 - GAP_TOL for gap in gaps), gaps
    assert costs[1] <= 1.05 * costs[0] and costs[2] <= 1.05 * costs[1], costs
    assert gaps[1] <= 1.1, gaps
    lqr = _run(plant, grid, "lqr", rate, u_max)
    assert costs[1] < 0.5 * lqr.cost
