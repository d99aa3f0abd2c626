"""Conformance checks for controller classes (built-in or plugin), as scikit-learn's ``estimator_checks``.

:func:`controller_checks` yields the checks one at a time as ``(name, check)`` pairs, so that a
plugin's test suite can run each as its own test::

    import pytest
    from gustctl.testing import controller_checks

    @pytest.mark.parametrize("name, check", list(controller_checks(MyLaw, settings={"gain": 100.0})))
    def test_my_law_conforms(name, check):
        check()

:func:`check_controller` runs them all. A failing check raises ``AssertionError`` whose message
names the check and the controller, whatever went wrong inside it (a missing attribute, a wrong
shape, a diverging loop).
"""

from __future__ import annotations

import json
import math
from typing import Any, Callable, Iterator

import numpy as np

from .closedloop import simulate_closed_loop
from .controllers.base import Controller
from .fileio import jsonable
from .gusts import SineSquaredGust
from .params import xu2022
from .plant import Plant
from .sensors import Sensors
from .simulation import TimeGrid, time_grid

__all__ = ["controller_checks", "check_controller"]


def _small_case() -> tuple[Plant, TimeGrid]:
    """A weak (GR 0.25), narrow (1c) gust on a uniform 120-step grid: quick to simulate."""
    p = xu2022()
    plant = Plant(p, SineSquaredGust(0.25, 1.0 * p.chord))
    return plant, time_grid(plant, 120, spacing="uniform")


class _Case:
    """What the checks share: the class, its settings and the case, built on first use."""

    def __init__(self, cls, settings, plant, grid):
        self.cls = cls
        self.settings = dict(settings or {})
        if plant is None or grid is None:
            plant, grid = _small_case()
        self.plant, self.grid = plant, grid
        self.rate = grid.n_steps / float(grid.t[-1] - grid.t[0])    # about one sample per step [Hz]
        self.sensors = Sensors(sample_rate=self.rate)
        self._ready: Controller | None = None

    def build(self) -> Controller:
        return self.cls(**self.settings)

    def ready(self) -> Controller:
        """A controller set up for the case with the sampled sensors (built once)."""
        if self._ready is None:
            self._ready = self.build().setup(self.plant, self.grid, self.sensors)
        return self._ready

    def y(self) -> np.ndarray:
        theta_ref = self.plant.params.theta_ref
        return np.array([[self.plant.cl_ref + 0.05, theta_ref + 0.01, 0.02]])


def _require(ok: bool, detail: str = "") -> None:
    if not ok:
        raise AssertionError(detail)


def _is_subclass(case: _Case) -> None:
    _require(isinstance(case.cls, type) and issubclass(case.cls, Controller),
             f"{case.cls!r} is not a gustctl.controllers.Controller subclass")


def _registry_name(case: _Case) -> None:
    name = case.cls.name
    _require(isinstance(name, str) and bool(name) and name == name.strip().lower()
             and not any(ch in name for ch in " :,="), f"name = {name!r}")


def _description(case: _Case) -> None:
    d = case.cls.description
    _require(isinstance(d, str) and bool(d.strip()) and "\n" not in d.strip(), f"description = {d!r}")


def _explicit_settings(case: _Case) -> None:
    case.cls.setting_names()          # TypeError on *args / **kwargs


def _settings_stored(case: _Case) -> None:
    names = case.cls.setting_names()
    ctrl = case.build()
    missing = [k for k in names if not hasattr(ctrl, k)]
    _require(not missing, f"__init__ must store each setting as an attribute of the same name; "
             f"missing: {', '.join(missing)}")
    got = ctrl.get_settings()
    for k, v in case.settings.items():
        _require(got[k] == v, f"setting {k!r} was given {v!r} but stored as {got[k]!r}")


def _settings_json(case: _Case) -> None:
    json.dumps(jsonable(case.build().get_settings()), allow_nan=False)   # as a trajectory records them


def _settings_described(case: _Case) -> None:
    rows = case.cls.describe_settings()
    _require([r.name for r in rows] == list(case.cls.setting_names()),
             f"describe_settings names {[r.name for r in rows]}, the signature {list(case.cls.setting_names())}")


def _clone(case: _Case) -> None:
    ctrl = case.build()
    _require(ctrl.clone().get_settings() == ctrl.get_settings(), "clone() changed the settings")


def _command_before_setup(case: _Case) -> None:
    try:
        case.build().command(0.0, np.zeros((1, 3)))
    except RuntimeError:
        return
    raise AssertionError("command() before setup() returned instead of raising ControllerError")


def _setup(case: _Case) -> None:
    ctrl = case.build()
    before = ctrl.get_settings()
    _require(ctrl.setup(case.plant, case.grid, case.sensors) is ctrl, "setup() must return self")
    _require(ctrl.get_settings() == before, "setup() changed the settings")


def _sequence(ctrl: Controller, n_runs: int, rows: np.ndarray) -> np.ndarray:
    ctrl.reset(n_runs)
    return np.array([ctrl.command(0.01 * i, rows) for i in range(5)])


def _command_shape(case: _Case) -> None:
    u = _sequence(case.ready(), 1, case.y())
    _require(u.shape == (5, 1) and bool(np.all(np.isfinite(u))), f"five commands gave {u!r}")


def _reset_repeatable(case: _Case) -> None:
    ctrl = case.ready()
    a, b = _sequence(ctrl, 1, case.y()), _sequence(ctrl, 1, case.y())
    _require(np.allclose(a, b, rtol=1e-12, atol=1e-12), "two runs after reset() differ")


def _batch_rows(case: _Case) -> None:
    ctrl = case.ready()
    one = _sequence(ctrl, 1, case.y())
    three = _sequence(ctrl, 3, np.repeat(case.y(), 3, axis=0))
    _require(three.shape == (5, 3) and np.allclose(three, np.repeat(one, 3, axis=1), rtol=1e-10, atol=1e-12),
             "three identical rows did not each give the single run's commands")


def _continuous(case: _Case) -> None:
    ctrl = case.ready()
    ctrl.reset(1)
    u = ctrl.command_continuous(0.0, case.plant.cl_ref + 0.05, case.plant.params.theta_ref, 0.0)
    _require(isinstance(u, float) and math.isfinite(u), f"command_continuous returned {u!r}")
    rate = ctrl.closed_loop_rate()
    _require(rate is None or (math.isfinite(rate) and rate >= 0), f"closed_loop_rate() = {rate!r}")


def _plan(case: _Case) -> None:
    plan = case.ready().plan()
    _require(plan.shape == (case.grid.n_steps,), f"plan shape {plan.shape}, grid has {case.grid.n_steps} steps")


def _sampled_loop(case: _Case) -> None:
    ctrl = case.ready()
    traj = simulate_closed_loop(case.plant, ctrl, case.grid, sensors=case.sensors)
    _require(bool(np.all(np.isfinite(traj.cl))) and math.isfinite(traj.cost), "non-finite lift or cost")
    _require(traj.meta.get("controller", {}).get("name") == case.cls.name,
             f"meta names {traj.meta.get('controller', {}).get('name')!r}")


def _noisy_reproducible(case: _Case) -> None:
    ctrl = case.ready()
    noisy = Sensors(noise_cl=1e-3, noise_theta=1e-4, noise_theta_dot=1e-3, sample_rate=case.rate, seed=3)
    a = simulate_closed_loop(case.plant, ctrl, case.grid, sensors=noisy)
    b = simulate_closed_loop(case.plant, ctrl, case.grid, sensors=noisy)
    _require(np.array_equal(a.u, b.u), "two runs with the same seed differ")


#: ``(name, check, applies)``: ``applies(cls)`` says whether the check concerns the class.
_CHECKS: tuple[tuple[str, Callable[[_Case], None], Callable[[type], bool]], ...] = (
    ("is a Controller subclass", _is_subclass, lambda cls: True),
    ("has a registry name", _registry_name, lambda cls: True),
    ("has a one-line description", _description, lambda cls: True),
    ("settings are explicit keywords", _explicit_settings, lambda cls: True),
    ("settings are stored unchanged as attributes", _settings_stored, lambda cls: True),
    ("settings are JSON-ready", _settings_json, lambda cls: True),
    ("settings are described", _settings_described, lambda cls: True),
    ("clone round-trips settings", _clone, lambda cls: True),
    ("command before setup raises", _command_before_setup, lambda cls: True),
    ("setup returns self and keeps settings", _setup, lambda cls: True),
    ("command returns (n_runs,) finite values", _command_shape, lambda cls: True),
    ("reset makes runs repeatable", _reset_repeatable, lambda cls: True),
    ("batch rows are independent and equal the single run", _batch_rows, lambda cls: True),
    ("continuous law is finite, closed_loop_rate >= 0", _continuous,
     lambda cls: bool(getattr(cls, "supports_continuous", False))),
    ("plan has one value per grid step", _plan, lambda cls: bool(getattr(cls, "open_loop", False))),
    ("sampled closed loop is finite and names the controller", _sampled_loop, lambda cls: True),
    ("noisy closed loop is reproducible for a seed", _noisy_reproducible, lambda cls: True),
)


def controller_checks(cls: type[Controller], *, settings: dict[str, Any] | None = None,
                      plant: Plant | None = None, grid: TimeGrid | None = None
                      ) -> Iterator[tuple[str, Callable[[], None]]]:
    """The conformance checks that concern ``cls``, one ``(name, check)`` pair at a time.

    Parameters
    ----------
    cls : type
        A :class:`~gustctl.controllers.base.Controller` subclass.
    settings : dict, optional
        Settings to construct it with (default: its defaults).
    plant, grid : optional
        The case to set it up on (default a weak, narrow gust on a uniform 120-step grid).

    Yields
    ------
    name : str
        What the check verifies.
    check : callable
        ``check()`` returns ``None`` or raises ``AssertionError`` naming the check and the
        class, with the original error chained. Checks share one set-up controller, built on
        first use; each may be run alone, in any order.
    """
    case = _Case(cls, settings, plant, grid)
    label = getattr(cls, "__name__", repr(cls))
    subclass = isinstance(cls, type) and issubclass(cls, Controller)
    for name, fn, applies in _CHECKS:
        if subclass and not applies(cls):
            continue

        def check(fn=fn, name=name) -> None:
            try:
                fn(case)
            except Exception as exc:    # noqa: BLE001 (any failure is the check's failure)
                detail = str(exc) if isinstance(exc, AssertionError) else f"{type(exc).__name__}: {exc}"
                raise AssertionError(f"check_controller({label}): check {name!r} failed"
                                     + (f": {detail}" if detail else "")) from exc

        yield name, check
        if not subclass:
            return


def check_controller(cls: type[Controller], *, settings: dict[str, Any] | None = None,
                     plant: Plant | None = None, grid: TimeGrid | None = None) -> list[tuple[str, str]]:
    """Run every check of :func:`controller_checks` on a controller class.

    Returns
    -------
    list of (name, "ok")
        One entry per check that ran (all passed).

    Raises
    ------
    AssertionError
        At the first failing check, naming it.
    """
    report = []
    for name, check in controller_checks(cls, settings=settings, plant=plant, grid=grid):
        check()
        report.append((name, "ok"))
    return report
