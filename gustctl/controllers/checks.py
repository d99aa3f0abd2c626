"""``check_controller``: the conformance suite any controller class (built-in or plugin) should pass."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from .base import Controller

__all__ = ["check_controller"]


def _small_case():
    from ..gusts import SineSquaredGust
    from ..params import xu2022
    from ..plant import Plant
    from ..simulation import time_grid

    p = xu2022()
    plant = Plant(p, SineSquaredGust(0.25, 1.0 * p.chord))
    return plant, time_grid(plant, 120, spacing="uniform")


def check_controller(cls: type[Controller], *, settings: dict[str, Any] | None = None, plant=None,
                     grid=None) -> list[tuple[str, str]]:
    """Run the conformance suite on a controller class, like scikit-learn's ``check_estimator``.

    Parameters
    ----------
    cls : type
        A :class:`~gustctl.controllers.base.Controller` subclass.
    settings : dict, optional
        Settings to construct it with (default: its defaults).
    plant, grid : optional
        The case to set it up on (default a small, weak-gust case on 120 steps).

    Returns
    -------
    list of (check, result)
        One entry per check that passed.

    Raises
    ------
    AssertionError
        At the first failing check, naming it.
    """
    report: list[tuple[str, str]] = []

    def check(name: str, ok: bool, detail: str = "") -> None:
        if not ok:
            raise AssertionError(f"check_controller({getattr(cls, '__name__', cls)!r}): {name} failed"
                                 + (f": {detail}" if detail else ""))
        report.append((name, "ok"))

    check("is a Controller subclass", isinstance(cls, type) and issubclass(cls, Controller))
    check("has a registry name", isinstance(cls.name, str) and bool(cls.name)
          and cls.name == cls.name.strip().lower() and not any(ch in cls.name for ch in " :,="),
          f"name = {cls.name!r}")
    check("has a one-line description", isinstance(cls.description, str) and bool(cls.description.strip())
          and "\n" not in cls.description.strip(), f"description = {cls.description!r}")
    try:
        names = cls.setting_names()
    except TypeError as exc:
        check("settings are explicit keywords", False, str(exc))
    check("settings are explicit keywords", True)
    settings = dict(settings or {})
    ctrl = cls(**settings)
    got = ctrl.get_settings()
    check("get_settings returns the signature's settings", set(got) == set(names), f"{sorted(got)} vs {sorted(names)}")
    for k, v in settings.items():
        check(f"setting {k!r} stored unchanged", got[k] == v, f"{got[k]!r} != {v!r}")
    try:
        json.dumps(got, allow_nan=False)
        ok, detail = True, ""
    except (TypeError, ValueError) as exc:
        ok, detail = False, str(exc)
    check("settings are JSON-ready", ok, detail)
    clone = cls(**got)
    check("clone round-trips settings", clone.get_settings() == got)
    try:
        ctrl.command(0.0, np.zeros((1, 3)))
        ok = False
    except RuntimeError:
        ok = True
    check("command before setup raises", ok)

    from ..closedloop import Sensors, simulate_closed_loop

    if plant is None or grid is None:
        plant, grid = _small_case()
    rate = grid.n_steps / float(grid.t[-1] - grid.t[0])      # about one sample per step [Hz]
    sensors = Sensors(sample_rate=rate)
    check("setup returns self", ctrl.setup(plant, grid, sensors) is ctrl)
    check("setup does not change settings", ctrl.get_settings() == got)
    theta_ref = plant.params.theta_ref
    y = np.array([[plant.cl_ref + 0.05, theta_ref + 0.01, 0.02]])

    def sequence(c, n_runs, rows):
        c.reset(n_runs)
        return np.array([c.command(0.01 * i, rows) for i in range(5)])

    u1 = sequence(ctrl, 1, y)
    check("command returns (n_runs,) finite values", u1.shape == (5, 1) and bool(np.all(np.isfinite(u1))),
          f"shape {u1.shape}")
    u1b = sequence(ctrl, 1, y)
    check("reset makes runs repeatable", np.allclose(u1, u1b, rtol=1e-12, atol=1e-12))
    u3 = sequence(ctrl, 3, np.repeat(y, 3, axis=0))
    check("batch rows are independent and equal the single run", u3.shape == (5, 3)
          and np.allclose(u3, np.repeat(u1, 3, axis=1), rtol=1e-10, atol=1e-12))
    if cls.supports_continuous:
        ctrl.reset(1)
        u = ctrl.command_continuous(0.0, plant.cl_ref + 0.05, theta_ref, 0.0)
        check("continuous law returns a finite float", isinstance(u, float) and math.isfinite(u))
        cl_rate = ctrl.closed_loop_rate()
        check("closed_loop_rate is None or >= 0", cl_rate is None or (math.isfinite(cl_rate) and cl_rate >= 0))
    if cls.open_loop:
        plan = ctrl.plan()
        check("plan has one value per grid step", plan.shape == (grid.n_steps,))
    traj = simulate_closed_loop(plant, ctrl, grid, sensors=sensors)
    check("sampled closed loop is finite", bool(np.all(np.isfinite(traj.cl))) and math.isfinite(traj.cost))
    noisy = Sensors(noise_cl=1e-3, noise_theta=1e-4, noise_theta_dot=1e-3, sample_rate=rate, seed=3)
    tr1 = simulate_closed_loop(plant, ctrl, grid, sensors=noisy)
    tr2 = simulate_closed_loop(plant, ctrl, grid, sensors=noisy)
    check("noisy closed loop is reproducible for a seed", np.array_equal(tr1.u, tr2.u))
    check("trajectory meta names the controller", traj.meta.get("controller", {}).get("name") == cls.name)
    return report
