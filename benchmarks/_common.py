"""Helpers shared by the benchmark scripts (run them from anywhere: ``python benchmarks/X.py``)."""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def median_time(fn: Callable[[], Any], repeats: int, *, warmup: bool = False) -> tuple[float, Any]:
    """Median wall time [s] of ``repeats`` calls of ``fn`` and the last result (machines are noisy)."""
    if warmup:
        fn()
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def casadi_rk4(plant, ca, x, stage_u, Gs, Gds, h):
    """One classical RK4 step of gustctl's own mGK equations bound to CasADi
    (:func:`gustctl.plant.mgk_terms` with ``xp=ca``), from ``x = [theta, theta_dot, q]`` over ``h``
    [s], the four stages seeing the accelerations ``stage_u`` and the gust averages ``Gs``, ``Gds``:
    ``x_next`` and the stages' lift errors ``C_L - C_L,ref`` (for :func:`rk4_stage_cost`)."""
    from gustctl.plant import mgk_terms

    c = plant.coefficients

    def f(xx, i):
        r = mgk_terms(c, xx[0], xx[1], xx[2], stage_u[i], Gs[i], Gds[i], xp=ca)
        return ca.vertcat(r.theta_rate, r.theta_dot_rate, r.q_rate), r.cl - plant.cl_ref

    k1, e1 = f(x, 0)
    k2, e2 = f(x + h / 2 * k1, 1)
    k3, e3 = f(x + h / 2 * k2, 2)
    k4, e4 = f(x + h * k3, 3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), (e1, e2, e3, e4)


def rk4_stage_cost(h, errors):
    """The step's cost ``h/12 (e1^2 + 2 e2^2 + 2 e3^2 + e4^2)`` [s], gustctl's quadrature."""
    e1, e2, e3, e4 = errors
    return h / 12 * (e1 ** 2 + 2 * e2 ** 2 + 2 * e3 ** 2 + e4 ** 2)
