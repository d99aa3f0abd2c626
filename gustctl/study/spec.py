"""Study files: a declarative description of cases, controllers and report.

A study is a TOML file (see ``studies/*.toml``)::

    name = "gain-sweep"                 # required
    description = "..."                 # optional
    preset = "xu2022"                   # parameter preset (default xu2022)
    steps = 1000                        # RK4 steps per encounter (default 1000)
    sample_rate = 1000.0                # the study's default sample rate [Hz] or "continuous"
                                        # (default gustctl.sensors.DEFAULT_SAMPLE_RATE, 1000 Hz)
    task_timeout = 600.0                # time limit of one task [s] (default 600; --task-timeout)

    [overrides]                         # optional: any MGKParams field, SI units / radians
    tau1 = 0.4                          # (pitch_axis here, in chords, is the default of pitch_axes)

    [optimal]                           # how the reference optimum J* is computed
    method = "newton"                   # or "bryson-ho"
    tol = 5e-8

    [requirement]                       # what every run must achieve (default: this box, no envelope)
    terminal_tol = [1e-3, 1e-2]         # |theta(tf) - theta_ref| <= 1e-3 rad, |theta_dot(tf)| <= 1e-2 rad/s;
                                        # "free" for none
    theta_max = 0.5                     # optional envelope, held at all times: |theta - theta_ref| <= [rad]
    theta_dot_max = 0.8                 # |theta_dot| <= [rad/s]
    resolution = [5e-4, 5e-3]           # optional: what the rig resolves of theta [rad], theta_dot [rad/s];
                                        # default each sensor's noise, 1 % of each limit if noise-free

    [[controllers]]                     # scored against the optimum (none and optimal always are)
    name = "proportional"               # a registered controller
    label = "P"                         # optional; a list-valued setting makes one label per value
    gain = [10, 100, 1000]              # settings; any list expands into a sweep
    mode = "solved"

    [[cases]]                           # one or more groups, each a Cartesian product
    label = "pitch axis"
    gust_ratios = [0.5]                 # GR
    gust_widths = [3.0]                 # chords
    pitch_axes = [0.0, 0.25, 0.5]       # chords from the leading edge
    gusts = ["sine-squared"]            # profiles with options: "top-hat:edge=0.3", "von-karman:intensity=0.1,seed=3"
    noise_cl = [0.0]                    # std of the C_L sensor noise
    noise_theta = 0.0                   # std of the theta encoder noise [rad]
    noise_theta_dot = 0.0               # [rad/s]
    sample_rate = [500.0, 1000.0]       # Hz or "continuous"; default the study's sample_rate
    u_max = [2.0]                       # actuator bound |u| <= u_max [rad/s^2]; omitted: unbounded
    delay_samples = 0                   # actuator delay [samples]
    seeds = [0]                         # noise seeds (several: mean and spread are reported); also
                                        # the realisation of a turbulent gust given without seed=
    truth = { tau1 = [0.30, 0.38] }     # optional: the wing that flies differs from the design model
    requirement = { theta_dot_max = 1.0 }   # optional: this group's requirement (keys not given: the study's)
    controllers = ["P"]                 # labels or names to run here (default: all)

    [report]
    figures = ["open_loop", "optimal_cl", "optimal_u", "states", "pitch_axis", "gain_sweep", "noise",
               "frontier", "versus:u_max"]

``noise_cl``, ``sample_rate``, ``u_max`` and ``delay_samples`` take a scalar or a list; every
list expands (a Cartesian product with the gust grid and the seeds).

**No list holds a value twice.** Each value of a grid list (``gust_ratios``, ``gust_widths``,
``pitch_axes``, ``gusts``, every hardware key, each ``truth`` list, ``seeds``) is one grid point,
and each value of a swept controller setting one controller: a repeat would be counted twice
(two "seeds" of one run). A group's ``controllers`` and ``report.figures`` list each label and
figure once too. Values are compared as what they mean: ``200`` and ``200.0`` are one sample rate,
``"continuous"`` is one whatever its case, ``"top-hat:edge=0.3"`` and ``"top-hat: edge=0.30"`` are
one gust. A repeat is refused at load by one check (:meth:`.schema.Checker.distinct`), naming the
key, the value and, if written differently, the one it repeats. Two ``[[cases]]`` groups of one label may
not share a case that a controller runs in both (it would be scored twice in one row).

**Labels.** An entry's ``label`` (default its ``name``) labels its runs; a sweep labels each value
``"P gain=10"``, a number to 6 significant digits or to as many more as its sweep needs to read
apart (``gain=1000000``, ``gain=1000001``). Labels must be unique across the study, and ``none``
and ``optimal`` are the reference rows'; a collision is refused naming both entries (and the
swept values) it comes from.

**Model mismatch** (``truth``, ``docs/problem.md``, "Hardware and model mismatch"). Every
controller is designed on the case's model (the preset with ``[overrides]`` and the case's pitch
axis); ``truth`` names the model parameters in which the wing that flies differs from it, any of
:data:`TRUTH_PARAMETERS` (SI units, radians; the task, ``cl_ref`` and ``theta_ref``, stays the
design's), each a scalar or a list (lists expand as a Cartesian product with the rest of the
grid). The truth keeps the design model's gust and time window. The controller runs, the
uncontrolled baseline ``none``, the requirement optimum (the ``optimal`` row), the end-state
bounds and the frontier are all computed on the truth plant (the wing that flies: the yardstick
is the best any controller could do on it, so ``gap >= 1`` still holds for the runs that meet
the requirement); ``J*`` of ``cost_ratio_paper`` stays the design model's optimum. The case id and labels carry the truth values
(``truth tau1=0.3``), and the results have one column ``truth_NAME`` per parameter that any case
of the study mismatches (the design value where a case does not).

**The requirement** (``docs/problem.md``, "Scores: the requirement and its yardstick",
:class:`gustctl.requirement.Requirement`) says what a run must achieve: the terminal box and
an optional pitch envelope. Every row is checked against it (``meets_requirement``) and scored
against the *requirement optimum* of its case and hardware (``requirement_bound``, ``gap``); the
ranking puts the rows that meet it first. A group's ``requirement = {...}`` replaces the keys it
gives; ``theta_max = "none"`` removes a bound, ``terminal_tol = "free"`` the terminal box. Each
case judges it at the resolution of its hardware (:meth:`~gustctl.requirement.Requirement.at_resolution`:
the noise of the pitch sensors, or 1 % of each limit on a noise-free rig, unless ``resolution`` says
otherwise), so that no verdict turns on a miss the rig cannot measure.

**Turbulence realisations.** A turbulent gust (``von-karman:...``, ``dryden:...``) written
without ``seed=`` takes the case's seed: ``seeds = [0, 1, 2, 3]`` draws four realisations, each
with its own plant, optimum, baseline and bounds, and a row reports the mean and spread over
them (as over noise seeds, with which they are drawn together). With an explicit ``seed=`` the
realisation is fixed and the seeds vary only the sensor noise.

**Figures.** ``"versus:AXIS"`` plots the scores against one of :data:`VERSUS_AXES`, against a
truth parameter ``truth_NAME`` (NAME in :data:`TRUTH_PARAMETERS`), or against a controller
setting that a ``[[controllers]]`` entry sweeps (``versus:gain``).

Validation happens on load and raises :class:`StudyError`, whose message names
the file, the key and what was expected. Every value is checked there by the object that uses
it in the run (the gust, the plant and its preset, the time grid and RK4's stability limit, the
sensors, the actuator, the closed loop's sample-count limit, the controller's own settings), so
a study that loads does not fail later, task by task, on a value it holds. The file itself is
limited: UTF-8 text (a UTF-8 byte-order mark, which some editors write, is skipped; one of UTF-16
or UTF-32 is named), a regular file (a FIFO or device is refused without being read) of at most
:data:`MAX_STUDY_BYTES` bytes, whose arrays and tables nest at most :data:`MAX_NESTING` deep and
whose keys have at most :data:`MAX_KEY_PARTS` dotted parts.

This module holds the readers, :func:`load_study` and :func:`parse_study`, and exports the study's
values; each job of reading one is a module of its own:

* :mod:`.values`: the values (:class:`Study`, :class:`StudyCase`, :class:`ControllerEntry`,
  :class:`StudyError`);
* :mod:`.source`: the file's bytes, text and TOML, and its size, nesting and key limits;
* :mod:`.schema`: every key of every section, its kind, bounds and default, and the validator;
* :mod:`.owners`: each value checked by the object that uses it in the run;
* :mod:`.expand`: the grids and sweeps expanded into cases and controllers, and the task bound.
"""

from __future__ import annotations

from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from ..params import TRUTH_PARAMETERS
from ..requirement import Requirement
from . import expand, owners
from .expand import MAX_TASKS
from .schema import CASE, FIGURES, STUDY, VERSUS_AXES, Checker, validate
from .source import MAX_KEY_PARTS, MAX_NESTING, MAX_STUDY_BYTES, parse_toml, read_study_text
from .values import (REFERENCE_HARDWARE, TRUTH_PREFIX, ControllerEntry, Study, StudyCase, StudyError, realised_gust,
                     truth_text)

__all__ = ["StudyError", "Study", "StudyCase", "ControllerEntry", "load_study", "parse_study", "FIGURES",
           "VERSUS_AXES", "MAX_TASKS", "TRUTH_PARAMETERS", "TRUTH_PREFIX", "truth_text",
           "realised_gust", "MAX_STUDY_BYTES", "MAX_NESTING", "MAX_KEY_PARTS", "REFERENCE_HARDWARE"]

#: The keys of a ``[[cases]]`` group (:data:`.schema.CASE`): the physical case, the seeds and
#: controllers, and one per hardware field (:data:`gustctl.hardware.FIELDS`: a value, or a list to sweep).
_CASE_KEYS = set(CASE.keys)


def load_study(path: str | Path | Traversable, *, max_tasks: int | None = MAX_TASKS) -> Study:
    """Read and validate a study file (a path, or a shipped study's resource).

    Parameters
    ----------
    path : path or importlib.resources Traversable
    max_tasks : int or None
        Refuse a study that could plan more tasks than this (``None``: no limit).

    Raises
    ------
    StudyError
        If the file is missing, not a regular file (a folder, FIFO or device is not read), not
        UTF-8 text (a UTF-8 byte-order mark is skipped; one of UTF-16 or UTF-32 is named), larger
        than :data:`MAX_STUDY_BYTES`, nested deeper than :data:`MAX_NESTING` or with keys of more
        than :data:`MAX_KEY_PARTS` parts, not valid TOML, or fails validation.
    """
    if isinstance(path, str):
        path = Path(path)
    text = read_study_text(path)
    raw = parse_toml(text, str(path))
    return parse_study(raw, source=str(path), path=path if isinstance(path, Path) else None, text=text,
                       max_tasks=max_tasks)


def parse_study(raw: dict[str, Any], *, source: str = "<study>", path: Path | None = None,
                text: str | None = None, max_tasks: int | None = MAX_TASKS) -> Study:
    """Validate a parsed study (a dict as from TOML) and expand its grids and sweeps.

    ``text`` is the file's content (stored with the results); ``max_tasks`` as for
    :func:`load_study`: the limit is checked before the grids are expanded.
    """
    ck = Checker(source)
    ck.table("", raw)
    owners.check_numbers(ck, "", raw)
    top = validate(ck, "", raw, STUDY)              # every key of every section, by the schema
    overrides, default_axis = owners.design(ck, top["preset"], top["overrides"])
    requirement = owners.requirement(ck, "requirement", top["requirement"], Requirement())
    controllers = tuple(expand.controllers(ck, top["controllers"], max_tasks))
    defaults = expand.Defaults(preset=top["preset"], overrides=overrides, pitch_axis=default_axis,
                               sample_rate=top["sample_rate"], requirement=requirement, controllers=controllers)
    checked_axes: set[float] = set()
    groups = [expand.group(ck, i, values, defaults, checked_axes) for i, values in enumerate(top["cases"])]
    task_bound = expand.task_bound(ck, groups, max_tasks)
    cases, truth_parameters = expand.cases(ck, groups)
    figures = top["report"]["figures"]
    owners.check_figures(ck, figures, sorted({k for c in controllers for k in c.sweep}))
    study = Study(name=top["name"], description=top["description"], path=path, preset=top["preset"],
                  overrides=overrides, steps=top["steps"], sample_rate=top["sample_rate"], optimal=top["optimal"],
                  controllers=controllers, cases=tuple(cases), figures=tuple(figures), raw=raw, text=text,
                  task_bound=task_bound, truth_parameters=truth_parameters, task_timeout=top["task_timeout"],
                  requirement=requirement)
    owners.check_with_owners(ck, study, groups)
    return study
