"""Each value of a study checked by the object that uses it in the run.

The schema (:mod:`.schema`) reads what a value is (a number, a list, a table) and its bounds;
what a value means belongs to its owner, and is checked here, at load, by that owner: the preset
and its overrides, the requirement, the gust profiles and their options, each controller (its
registry entry, its settings, its constructor), the report's figures, and for every case group the
plant (:func:`gustctl.plant.case_plant`), the time grid and RK4's stability limit for the design
model and each truth, the sensors, the actuator and the closed loop's limits on the sample rate
(:func:`check_with_owners`). A study that loads does not fail later, task by task, on a value it
holds; each failure is a StudyError naming the file and the key.
"""

from __future__ import annotations

import re
import warnings
from typing import TYPE_CHECKING, Any

from ..params import TRUTH_PARAMETERS, preset
from ..requirement import Requirement
from ..sensors import CONTINUOUS, Sensors
from ..validation import MAX_INT, check_input_number
from .schema import FIGURES, VERSUS_AXES
from .values import TRUTH_PREFIX, StudyError, realised_gust

if TYPE_CHECKING:
    from .expand import Group
    from .schema import Checker
    from .values import Study

__all__ = ["check_numbers", "design", "requirement", "check_gusts", "check_design", "controller_class",
           "check_settings", "build", "check_figures", "check_with_owners"]

#: What the owners of a study's values raise for a value they cannot take (a numerical overflow is
#: a bad value too, at load: it names the key instead of surfacing in every task).
_OWNER_ERRORS = (ValueError, TypeError, OverflowError, ZeroDivisionError, FloatingPointError)


def check_numbers(ck: Checker, key: str, value: Any) -> None:
    """Every number of the study, wherever it is, of a magnitude the model can hold
    (:func:`gustctl.validation.check_input_number`), before any of them is used."""
    if isinstance(value, dict):
        for k, v in value.items():
            check_numbers(ck, f"{key}.{k}" if key else str(k), v)
    elif isinstance(value, list):
        for j, v in enumerate(value):
            check_numbers(ck, f"{key}[{j}]", v)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        if not (isinstance(value, int) and abs(value) <= MAX_INT):
            ck.owner(key, check_input_number, re.sub(r"\[\d+\]$", "", key).rsplit(".", 1)[-1], value)


def design(ck: Checker, preset_name: str, overrides: dict[str, Any]) -> tuple[dict[str, Any], float]:
    """The overrides of every case's design model, checked by the preset, and the default of the
    groups' ``pitch_axes``: every case sets its own pitch axis, so an override of it can only be
    that default, and is taken out of the overrides (the results record what was computed)."""
    try:
        preset(preset_name, **overrides)
    except (ValueError, TypeError) as exc:
        ck.refuse("overrides", str(exc))
    axis = ck.number("overrides.pitch_axis", overrides.pop("pitch_axis")) if "pitch_axis" in overrides else 0.25
    return overrides, axis


def requirement(ck: Checker, key: str, table: dict[str, Any], base: Requirement) -> Requirement:
    """A requirement table (:meth:`Requirement.from_mapping`, the one validator), its keys merged onto ``base``."""
    try:
        return Requirement.from_mapping(table, base)
    except ValueError as exc:
        ck.refuse(key, str(exc))


def check_gusts(ck: Checker, key: str, gusts: list[str]) -> None:
    """Each gust a profile with options its profile takes (``"none"`` is no gust to study), none
    repeated as read: ``"top-hat:edge=0.3"`` and ``"top-hat: edge=0.30"`` are one gust."""
    from ..gusts import GUSTS, make_gust, parse_gust_spec

    profiles = []
    for j, gname in enumerate(gusts):
        try:
            profile, options = parse_gust_spec(gname)
            profiles.append((profile, tuple(sorted(options.items()))))
            for name, value in options.items():   # a number in the spec is a number of the study
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    check_input_number(name, value)
            make_gust(gname, 1.0, 1.0)            # option values checked by the profile itself
        except ValueError as exc:
            ck.fail(f"{key}[{j}]", f"a gust profile with options ({exc})", gname)
        if profile == "none":
            ck.fail(f"{key}[{j}]", f"one of {', '.join(k for k in GUSTS if k != 'none')}", gname)
    ck.distinct(key, gusts, profiles)


def check_design(ck: Checker, key: str, preset_name: str, overrides: dict[str, Any], axes: list[float],
                 truths: list[tuple], checked: set[float]) -> None:
    """Each pitch axis of a group a design model of the preset (once per study: ``checked``), and
    each truth value one the design model takes."""
    for j, xc in enumerate(axes):
        if xc not in checked:
            try:
                preset(preset_name, **{**overrides, "pitch_axis": xc})
            except ValueError as exc:
                ck.refuse(f"{key}.pitch_axes[{j}]", str(exc))
            checked.add(xc)
        model = preset(preset_name, **{**overrides, "pitch_axis": xc})
        for name, value in sorted({item for truth in truths for item in truth}):
            try:
                model.replace(**{name: value})
            except ValueError as exc:
                ck.refuse(f"{key}.truth.{name}", str(exc))


def controller_class(ck: Checker, key: str, name: str) -> type:
    """The registered controller of this exact name; a plugin that failed to load is named once, here."""
    from ..controllers.registry import available_controllers, get_controller, load_errors

    try:            # by name first: a plugin that failed to load is then named once, here
        cls = get_controller(name)
    except ValueError:
        cls = None
    registry = available_controllers()
    if cls is None or name not in registry:         # names are exact here (get_controller folds case)
        why = load_errors().get(name.strip().lower())
        ck.fail(key, f"a registered controller ({', '.join(sorted(registry))})"
                + (f"; plugin {name!r} failed to load: {why}" if why else ""), name)
    return cls


def check_settings(ck: Checker, key: str, cls: type, settings: dict[str, Any]) -> None:
    """Each setting one the controller has."""
    valid = set(cls.setting_names())
    for k in settings:
        if k not in valid:
            ck.refuse(f"{key}.{k}", f"unknown setting of controller {cls.name!r}; expected one of "
                                    f"{', '.join(sorted(valid)) or '(none)'}")


def build(ck: Checker, key: str, what: str, cls: type, settings: dict[str, Any]) -> None:
    """Build the controller with these settings (its own checks); any failure names ``key``. A
    plugin's ``__init__`` that raises anything else (even ``SystemExit``) is refused the same way."""
    from ..controllers.registry import make_controller

    name = cls.name
    try:
        make_controller(cls, **settings)
    except (TypeError, ValueError) as exc:
        raise StudyError(f"{ck.source}: {key}: {what} for {name!r}: "
                         f"{str(exc).removeprefix(f'controller {name!r}: ')}") from None
    except KeyboardInterrupt as exc:
        if getattr(exc, "from_signal", False):
            raise
        raise StudyError(f"{ck.source}: {key}: controller {name!r} raised KeyboardInterrupt when built "
                         "with its settings") from None
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a plugin's constructor, named
        raise StudyError(f"{ck.source}: {key}: controller {name!r} failed when built with its settings: "
                         f"{' '.join(f'{type(exc).__name__}: {exc}'.split())}") from None


def check_figures(ck: Checker, figures: list[str], swept: list[str]) -> None:
    """Each figure one the report draws: a kind of :data:`FIGURES`, or ``versus:AXIS`` with AXIS
    one of :data:`VERSUS_AXES`, a truth parameter ``truth_NAME`` or a setting that is ``swept``."""
    for j, fig in enumerate(figures):
        if fig.startswith("versus:"):
            axis = fig[len("versus:"):]
            if axis.startswith(TRUTH_PREFIX):
                if axis[len(TRUTH_PREFIX):] not in TRUTH_PARAMETERS:
                    ck.fail(f"report.figures[{j}]", "versus:truth_NAME with NAME one of "
                            f"{', '.join(TRUTH_PARAMETERS)}", fig)
            elif axis not in VERSUS_AXES and axis not in swept:
                ck.fail(f"report.figures[{j}]", f"versus:AXIS with AXIS one of {', '.join(VERSUS_AXES)}, "
                        "truth_NAME (a truth parameter) or a swept controller setting "
                        f"({', '.join(swept) or 'none in this study'})", fig)
        elif fig not in FIGURES:
            ck.fail(f"report.figures[{j}]", f"one of {', '.join(FIGURES)} or versus:AXIS", fig)


# ---- the run's owners, for every case group ---------------------------------------------------
def _owner(ck: Checker, key: str, check, *args, **kwargs) -> Any:
    """:meth:`Checker.owner` for the run's objects: any of their errors, and a RuntimeWarning (an
    overflow on the way), names ``key``."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            return check(*args, **kwargs)
    except _OWNER_ERRORS + (RuntimeWarning,) as exc:
        raise StudyError(f"{ck.source}: {key}: {' '.join(str(exc).split()) or type(exc).__name__}") from None


def check_with_owners(ck: Checker, study: Study, groups: list[Group]) -> None:
    """Check every value of every case group with the object the run gives it to: the gust and the
    plant, the time grid and RK4's stability limit on it for the design model and each truth, the
    sensors, the actuator and the closed loop's limits on the sample rate. Each value is checked
    once (alone, with the group's first other values)."""
    from ..controllers.registry import available_controllers

    grids: dict[tuple, Any] = {}                    # time grids by (width, gust, pitch axis)
    registry = available_controllers()
    for i, group in enumerate(groups):
        key = f"cases[{i}]"
        spans, steps = _check_plants(ck, key, study, group, grids)
        for j, v in enumerate(group.seeds):
            _owner(ck, f"{key}.seeds[{j}]", Sensors, seed=v)
        _check_hardware(ck, key, study, group, registry, spans, steps)


def _check_plants(ck: Checker, key: str, study: Study, group: Group, grids: dict) -> tuple[list, list]:
    """A group's plants (each value with the group's first others) and time grids, with RK4's
    limit on each for the design model and each truth; the spans and steps of the grids."""
    from ..gusts import check_gust_ratio
    from ..plant import case_plant
    from ..simulation import check_stable_step, time_grid

    base = {"preset_name": study.preset, "overrides": study.overrides}
    grs, widths, axes, seed = group.gust_ratios, group.gust_widths, group.pitch_axes, group.seeds[0]
    for j, gr in enumerate(grs):
        _owner(ck, f"{key}.gust_ratios[{j}]", check_gust_ratio, "gust_ratio", gr)
    first = (grs[0], widths[0], axes[0], realised_gust(group.gusts[0], seed))
    for name, values, at in (("gust_ratios", grs, 0), ("gust_widths", widths, 1), ("pitch_axes", axes, 2),
                             ("gusts", [realised_gust(g, seed) for g in group.gusts], 3)):
        for j, v in enumerate(values):
            _owner(ck, f"{key}.{name}[{j}]", case_plant, *first[:at], v, *first[at + 1:], **base)
    spans, steps = [], []
    for j, w in enumerate(widths):
        for gname in group.gusts:
            plant = case_plant(first[0], w, first[2], realised_gust(gname, seed), **base)
            cache = (w, gname, first[2])
            if cache not in grids:
                grids[cache] = _owner(ck, f"{key}.gust_widths[{j}]", time_grid, plant, study.steps)
            grid = grids[cache]
            _owner(ck, "steps", check_stable_step, plant, grid)
            for truth in group.truths:
                if truth:
                    names = ", ".join(n for n, _ in truth)
                    truth_plant = _owner(ck, f"{key}.truth.{names}", plant.with_model, **dict(truth))
                    _owner(ck, f"{key}.truth.{names}", check_stable_step, truth_plant, grid)
            spans.append(float(grid.t[-1] - grid.t[0]))
            steps.append(grid.dt)
    return spans, steps


def _check_hardware(ck: Checker, key: str, study: Study, group: Group, registry: dict, spans: list,
                    steps: list) -> None:
    """A group's actuator lags on its steps, continuous sampling for each controller that runs on
    it (the closed loop's own decision, at load), and each sample rate's samples over each span."""
    from ..closedloop import loop_mode
    from ..simulation import MAX_STEPS, check_lag_steps
    from ..validation import check_sample_count

    for tau in dict.fromkeys(h.actuator_tau for h in group.hardware if h.actuator_tau is not None):
        for dt in steps:                  # the closed loop and the optimum split the steps for the lag
            _owner(ck, f"{key}.actuator_tau", check_lag_steps, tau, dt)
    for h in dict.fromkeys(h for h in group.hardware if h.sample_rate == CONTINUOUS):
        for label in group.controllers:
            cls = registry[study.controller(label).name]
            try:
                loop_mode(cls, h.sensors(), h.actuator)
            except ValueError as exc:
                ck.refuse(group.rate_key, f"{label}: {exc}; or run it in another group")
    for r in dict.fromkeys(h.sample_rate for h in group.hardware):
        if r != CONTINUOUS:
            _owner(ck, group.rate_key, Sensors, sample_rate=r)
            if group.controllers:         # feedback runs sample at it
                for span in spans:
                    _owner(ck, group.rate_key, check_sample_count, "sample_rate", r, span, study.steps, MAX_STEPS)
