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
one gust. A repeat is refused at load by one check (``_Checker.distinct``), naming the key, the
value and, if written differently, the one it repeats. Two ``[[cases]]`` groups of one label may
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
"""

from __future__ import annotations

import codecs
import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from ..hardware import FIELD_NAMES, Hardware, distinct_labels
from ..hardware import FIELD_NAMES as HARDWARE_NAMES
from ..hardware import FIELDS as HARDWARE_FIELDS
from ..params import TASK_PARAMETERS, TRUTH_PARAMETERS, MGKParams
from ..requirement import Requirement
from ..sensors import CONTINUOUS, DEFAULT_SAMPLE_RATE, Sensors
from ..validation import MAX_INT, check_input_number, check_integer, check_range

__all__ = ["StudyError", "Study", "StudyCase", "ControllerEntry", "load_study", "parse_study", "FIGURES",
           "VERSUS_AXES", "MAX_TASKS", "TRUTH_PARAMETERS", "TRUTH_PREFIX", "truth_text",
           "realised_gust", "MAX_STUDY_BYTES", "MAX_NESTING", "MAX_KEY_PARTS"]

#: Figure kinds a study may ask its report for (besides ``"versus:AXIS"``, AXIS in :data:`VERSUS_AXES`).
FIGURES = ("open_loop", "optimal_cl", "optimal_u", "states", "pitch_axis", "gain_sweep", "noise", "lift", "histories",
           "frontier", "margins", "timing", "spectra")
#: Row fields a ``"versus:AXIS"`` figure may plot the scores against.
VERSUS_AXES = ("gust_ratio", "gust_width", "pitch_axis", *FIELD_NAMES)

#: The hardware of the reference rows (the uncontrolled wing, the paper's optimum): none, continuous.
REFERENCE_HARDWARE = Hardware(sample_rate=CONTINUOUS)

#: Prefix of the results' column (and of the ``versus:`` axis) of a truth parameter: ``truth_tau1``.
TRUTH_PREFIX = "truth_"

_TOP_KEYS = {"name", "description", "preset", "steps", "sample_rate", "overrides", "optimal", "requirement",
             "controllers", "cases", "report", "task_timeout"}
#: A group's keys: the physical case, the seeds and controllers, and one per hardware field
#: (:data:`gustctl.hardware.FIELDS`: a value, or a list to sweep).
_CASE_KEYS = {"label", "gust_ratios", "gust_widths", "pitch_axes", "gusts", "seeds", "controllers", "truth",
              "requirement", *FIELD_NAMES}
_OPTIMAL_KEYS = {"method", "tol", "max_iter"}
#: Most solver iterations a study may ask for (``optimal.max_iter``).
_MAX_ITER = 100_000
#: Combinations of swept controller settings checked at load (each swept value is always checked).
_COMBOS_CHECKED = 64
#: Why a value of a list may appear once, by kind of list (the end of the message refusing a repeat).
_GRID_POINT = "each value is one grid point; a repeat would be counted twice"
_SEED = "each seed is one realisation; a repeat would be counted twice"
_SWEPT = "each value is one controller of the sweep; a repeat would be counted twice"
_LABEL = "each label is one controller to run; list it once"
_UNIQUE_LABEL = ("labels must be unique, and an entry without one is labelled by its name: give each "
                 "[[controllers]] entry a label of its own")
_SHARED_CASE = ("two [[cases]] groups of one label score a case they share twice: give them distinct labels, "
                "or leave the case out of one")
_FIGURE = "each figure is drawn once; list it once"
#: The rows every case has, by label: no controller entry may take their labels.
_REFERENCE_ROWS = {"none": "the uncontrolled wing", "optimal": "the optimum"}
#: Keys that were renamed: old name -> new name (the old one is refused, naming the new one).
_RENAMED_CASE_KEYS = {"noise": "noise_cl"}

#: Default upper limit on the tasks of one study (raise it with ``max_tasks``, ``--max-tasks``):
#: above it a grid is almost always a typo, and would plan and run for hours.
MAX_TASKS = 20_000
#: Largest study file read [bytes] (the shipped studies are about 2 kB).
MAX_STUDY_BYTES = 1 << 20
#: Deepest nesting of arrays and inline tables in a study file.
MAX_NESTING = 16
#: Most dotted parts of one key (``a.b.c`` has three).
MAX_KEY_PARTS = 16


class StudyError(ValueError):
    """An invalid study file; the message names the file, the key and what was expected."""


@dataclass(frozen=True)
class ControllerEntry:
    """One controller entry of a study, with fixed settings (after sweep expansion).

    Attributes
    ----------
    label : str
        Name in tables and figures (unique within the study).
    name : str
        Registry name.
    settings : dict
        Keyword settings.
    sweep : dict
        The swept settings and their values for this label (e.g. ``{"gain": 100}``).
    group : str
        The label of the ``[[controllers]]`` entry it came from.
    """

    label: str
    name: str
    settings: dict[str, Any] = field(default_factory=dict)
    sweep: dict[str, Any] = field(default_factory=dict)
    group: str = ""

    @property
    def spec(self) -> str:
        """The ``name:key=value,...`` form."""
        items = ",".join(f"{k}={v}" for k, v in sorted(self.settings.items()))
        return f"{self.name}:{items}" if items else self.name


@dataclass(frozen=True)
class StudyCase:
    """One physical case and hardware of a study (one grid point and seed).

    Widths and pitch axes in chords; ``hardware`` the sensors and actuator
    (:class:`~gustctl.hardware.Hardware`), ``seed`` the noise seed.
    ``gust`` is the profile as the study wrote it; ``realisation`` the spec the plant is built
    from (a turbulent gust without ``seed=`` with the case's seed added; empty: ``gust``
    itself). ``truth`` holds the model parameters in which the wing that flies differs from
    the design model, ``(name, value)`` pairs sorted by name (SI units, radians).
    ``requirement`` is what every run of the case must achieve (its group's, or the study's).
    """

    group: str
    gust_ratio: float
    gust_width: float
    pitch_axis: float
    gust: str
    seed: int
    controllers: tuple[str, ...]
    hardware: Hardware = Hardware()
    realisation: str = ""
    truth: tuple[tuple[str, float], ...] = ()
    requirement: Requirement = Requirement()

    @property
    def realised_gust(self) -> str:
        """The gust spec the plant is built from (:func:`realised_gust`)."""
        return self.realisation or self.gust

    @property
    def design_key(self) -> tuple:
        """What determines the design plant (and so the optimum ``J*``)."""
        return (self.gust_ratio, self.gust_width, self.pitch_axis, self.realised_gust)

    @property
    def plant_key(self) -> tuple:
        """What determines the plant that flies (the design's, or its truth): the uncontrolled run."""
        return (*self.design_key, self.truth)

    @property
    def truth_overrides(self) -> dict[str, float]:
        """``{name: value}`` of the truth parameters (empty: the truth is the design model)."""
        return dict(self.truth)

    @property
    def case_id(self) -> str:
        """A readable id of the physical case (without sensors); ``_truth_tau1=0.3`` for a truth."""
        base = f"GR{self.gust_ratio:g}_W{self.gust_width:g}c_xC{self.pitch_axis:g}c_{self.gust}"
        text = truth_text(self.truth, digits=15)
        return base + ("_" + text.replace(", ", ",").replace(" ", "_") if self.truth else "")

    @property
    def sensors(self) -> Sensors:
        """The case's sensors, with its noise seed."""
        return self.hardware.sensors(self.seed)


def truth_text(truth: dict[str, float] | tuple[tuple[str, float], ...], digits: int = 6) -> str:
    """``"truth tau1=0.3, tau2=0.14"`` (empty for no mismatch), values to ``digits`` significant
    digits: 6 for labels and titles, more for ids (that two truths must never share)."""
    items = sorted(dict(truth).items())
    return "truth " + ", ".join(f"{k}={v:.{digits}g}" for k, v in items) if items else ""


def realised_gust(gust: str, seed: int) -> str:
    """The spec of the realisation a case flies: a turbulent gust without ``seed=`` takes ``seed``.

    ``"von-karman:intensity=0.1"`` with seed 3 is ``"von-karman:intensity=0.1,seed=3"``; a spec
    with its own ``seed=``, or a discrete profile, is returned as given.
    """
    from ..gusts import TURBULENCE, parse_gust_spec

    name, options = parse_gust_spec(gust)
    if name not in TURBULENCE or "seed" in options:
        return gust
    spec = gust.strip()
    sep = "" if spec.endswith((":", ",")) else ("," if ":" in spec else ":")
    return f"{spec}{sep}seed={seed}"


@dataclass(frozen=True)
class Study:
    """A validated study.

    Attributes
    ----------
    name, description : str
    path : Path or None
        The file it was read from.
    preset : str
    overrides : dict
        MGKParams overrides applied to every case (without ``pitch_axis``, which each
        case sets; an override of it is the default of ``pitch_axes``).
    steps : int
    optimal : dict
        ``method``, ``tol``, ``max_iter`` for the reference optimum.
    controllers : tuple of ControllerEntry
        Expanded (one per swept value).
    cases : tuple of StudyCase
        Expanded (one per grid point and seed).
    task_bound : int
        Upper bound on the tasks the study plans (counted before expansion).
    task_timeout : float or None
        Time limit of one task [s] (top-level ``task_timeout``); ``None``: the runner's default.
    sample_rate : float or "continuous"
        The study's default sample rate [Hz] (top-level ``sample_rate``; 1000 Hz if not given).
    requirement : Requirement
        The study's requirement (top-level ``[requirement]``; a group may override it).
    figures : tuple of str
    truth_parameters : tuple of str
        The model parameters any case's ``truth`` mismatches, in :data:`TRUTH_PARAMETERS` order
        (the results' ``truth_NAME`` columns).
    raw : dict
        The parsed TOML, for provenance.
    text : str or None
        The study file's text (``None`` for a study given as a dict).
    """

    name: str
    description: str
    path: Path | None
    preset: str
    overrides: dict[str, Any]
    steps: int
    optimal: dict[str, Any]
    controllers: tuple[ControllerEntry, ...]
    cases: tuple[StudyCase, ...]
    figures: tuple[str, ...]
    raw: dict[str, Any]
    text: str | None = None
    task_bound: int = 0
    sample_rate: float | str = DEFAULT_SAMPLE_RATE
    truth_parameters: tuple[str, ...] = ()
    requirement: Requirement = Requirement()
    task_timeout: float | None = None

    def design_params(self, case: StudyCase) -> MGKParams:
        """The design model of a case: the preset with the overrides and the case's pitch axis."""
        from ..params import preset

        return preset(self.preset, **{**self.overrides, "pitch_axis": case.pitch_axis})

    def hardware_label(self, hardware: Hardware) -> str:
        """The label of ``hardware`` in this study: :meth:`~gustctl.hardware.Hardware.label` with the
        digits it takes for the study's different hardware (and the references') to read differently."""
        labels = self.__dict__.get("_hardware_labels")
        if labels is None:
            labels = distinct_labels([REFERENCE_HARDWARE, *(c.hardware for c in self.cases)])
            object.__setattr__(self, "_hardware_labels", labels)
        return labels.get(hardware.key) or hardware.label()

    def truth_columns(self, case: StudyCase) -> dict[str, float]:
        """``{"truth_NAME": value}`` for every parameter of :attr:`truth_parameters`: the value the
        case's truth flies with, the design value where the case does not mismatch it."""
        if not self.truth_parameters:
            return {}
        design, truth = self.design_params(case), case.truth_overrides
        return {TRUTH_PREFIX + n: float(truth.get(n, getattr(design, n))) for n in self.truth_parameters}

    def controller(self, label: str) -> ControllerEntry:
        """The controller with this label."""
        for c in self.controllers:
            if c.label == label:
                return c
        raise KeyError(label)


class _Checker:
    """Small helpers that raise StudyError naming file and key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, expected: str, got: Any) -> None:
        raise StudyError(f"{self.source}: {key or 'the study'}: expected {expected}, got {got!r}")

    def distinct(self, key: str, raw: Any, values: list[Any] | None = None, why: str = _GRID_POINT) -> None:
        """Refuse a list that holds a value twice (the one check of every list of a study).

        ``raw`` is the list as written (a value that is not a list has nothing to repeat), ``values``
        what each item means once read (default ``raw`` itself: a sample rate as a number or
        ``"continuous"``, a gust as its profile and options). Values equal as numbers are one value
        (200 and 200.0); a boolean is not a number here. ``why`` ends the message.
        """
        if isinstance(raw, list):
            self.distinct_items([(f"{key}[{j}]", x) for j, x in enumerate(raw)],
                                raw if values is None else values, why)

    def distinct_items(self, items: list[tuple[str, Any]], values: list[Any], why: str = _GRID_POINT, *,
                       name_first: bool = False) -> None:
        """:meth:`distinct` for items named one by one, ``(key, value as written)``, with what each
        means; the message names the first of the two when ``name_first`` or when they are written
        differently (``200`` and ``200.0``)."""
        seen: dict[Any, int] = {}
        for j, ((key, shown), value) in enumerate(zip(items, values)):
            same = ("bool", value) if isinstance(value, bool) else \
                ("number", value) if isinstance(value, (int, float)) else ("other", value)
            i = seen.setdefault(same, j)
            if i != j:
                first_key, first = items[i]
                written_alike = type(first) is type(shown) and first == shown
                also = "" if written_alike and not name_first else \
                    f"the same as {first_key}{'' if written_alike else f', {first!r}'}: "
                raise StudyError(f"{self.source}: {key}: {shown!r} is repeated ({also}{why})")

    def owner(self, key: str, check, *args, **kwargs) -> Any:
        """Call the owner of a value (the check the run applies); its ValueError names ``key``."""
        try:
            return check(*args, **kwargs)
        except ValueError as exc:
            raise StudyError(f"{self.source}: {key}: {' '.join(str(exc).split())}") from None

    def number(self, key: str, v: Any, *, gt: float | None = None, ge: float | None = None) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(key, "a finite number", v)
        if gt is not None and not v > gt:
            self.fail(key, f"a number > {gt:g}", v)
        if ge is not None and not v >= ge:
            self.fail(key, f"a number >= {ge:g}", v)
        return self.owner(key, check_range, key.rsplit(".", 1)[-1], v, gt=gt, ge=ge)

    def integer(self, key: str, v: Any, *, ge: int = 0) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < ge:
            self.fail(key, f"an integer >= {ge}", v)
        return self.owner(key, check_integer, key.rsplit(".", 1)[-1], v, ge=ge)

    def string(self, key: str, v: Any) -> str:
        if not isinstance(v, str) or not v.strip():
            self.fail(key, "a non-empty string", v)
        return v

    def number_list(self, key: str, v: Any, why: str = _GRID_POINT, **bounds) -> list[float]:
        """A value or a non-empty list of numbers, none repeated (:meth:`distinct`)."""
        items = v if isinstance(v, list) else [v]
        if not items:
            self.fail(key, "a non-empty list of numbers", v)
        out = [self.number(f"{key}[{i}]", x, **bounds) for i, x in enumerate(items)]
        self.distinct(key, v, out, why)
        return out

    def string_list(self, key: str, v: Any, why: str = _GRID_POINT) -> list[str]:
        """A string or a non-empty list of strings, none repeated (:meth:`distinct`)."""
        items = v if isinstance(v, list) else [v]
        if not items:
            self.fail(key, "a non-empty list of strings", v)
        out = [self.string(f"{key}[{i}]", x) for i, x in enumerate(items)]
        self.distinct(key, v, out, why)
        return out

    def table(self, key: str, v: Any) -> dict:
        if not isinstance(v, dict):
            self.fail(key, "a table", v)
        return v

    def unknown(self, key: str, d: dict, allowed: set[str]) -> None:
        extra = sorted(set(d) - allowed)
        if extra:
            raise StudyError(f"{self.source}: {key}{'.' if key else ''}{extra[0]}: unknown key; "
                             f"expected one of {', '.join(sorted(allowed))}")


def _setting_texts(values: list[Any]) -> list[str]:
    """How each value of a swept setting reads in its label: a number to 6 significant digits, or
    to as many more (up to 17) as it takes for the sweep's values to read differently
    (``gain = [1000000, 1000001]``: ``gain=1000000``, ``gain=1000001``, not ``gain=1e+06`` twice)."""
    for digits in range(6, 18):
        texts = [f"{v:.{digits}g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else f"{v}"
                 for v in values]
        if len(set(texts)) == len(texts):
            break
    return texts


def _hardware(ck: _Checker, key: str, grp: dict[str, Any], default_rate: Any) -> list[Hardware]:
    """A group's hardware: every combination of its hardware keys (one per field of
    :data:`gustctl.hardware.FIELDS`, a value or a list), each value checked by its owner."""
    values: list[list[Any]] = []
    for f in HARDWARE_FIELDS:
        k = f"{key}.{f.name}"
        if f.name == "sample_rate":
            values.append(_sample_rates(ck, k, grp.get(f.name, default_rate)))
            continue
        raw = grp.get(f.name, f.default)
        items = raw if isinstance(raw, list) else [raw]
        if not items:
            ck.fail(k, f"a value or a non-empty list of values [{f.unit}]"
                    + (' ("none": the effect absent)' if f.default is None else ""), raw)
        out = []
        for j, v in enumerate(items):
            kj = f"{k}[{j}]" if isinstance(raw, list) else k
            if f.default is None and isinstance(v, str) and v.strip().lower() == "none":
                v = None                       # TOML has no null: "none" is the effect absent
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                ck.fail(kj, f"a number [{f.unit}]" + (' or "none"' if f.default is None else ""), v)
            if isinstance(v, float) and f.name == "delay_samples":
                ck.fail(kj, "an integer >= 0 [samples]", v)
            if v is not None:
                ck.owner(kj, check_input_number, f.name, v)
            out.append(ck.owner(kj, f.check, v))
        ck.distinct(k, raw, out)
        values.append(out)
    combos = []
    for combo in itertools.product(*values):
        combos.append(ck.owner(key, Hardware, **dict(zip(HARDWARE_NAMES, combo))))
    return combos


def _sample_rates(ck: _Checker, key: str, v: Any) -> list[float | str]:
    """Sample rates [Hz] > 0, or ``"continuous"``, as a list."""
    items = v if isinstance(v, list) else [v]
    if not items:
        ck.fail(key, 'a non-empty list of sample rates [Hz] or "continuous"', v)
    out: list[float | str] = []
    for j, x in enumerate(items):
        k = f"{key}[{j}]" if isinstance(v, list) else key
        if isinstance(x, str) and x.strip().lower() == CONTINUOUS:
            out.append(CONTINUOUS)
        elif isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x <= 0:
            ck.fail(k, f'a sample rate > 0 [Hz] or "{CONTINUOUS}"', x)
        else:
            out.append(float(x))
    ck.distinct(key, v, out)
    return out


def _requirement(ck: _Checker, key: str, v: Any, base: Requirement) -> Requirement:
    """A requirement table (:meth:`Requirement.from_mapping`, the one validator), its keys merged onto ``base``."""
    table = ck.table(key, v)
    try:
        return Requirement.from_mapping(table, base)
    except ValueError as exc:
        raise StudyError(f"{ck.source}: {key}: {exc}") from None


def _truths(ck: _Checker, key: str, v: Any) -> list[tuple[tuple[str, float], ...]]:
    """The truth plants of a ``truth`` table: one ``((name, value), ...)`` per point of the
    Cartesian product of its lists (``[()]``: no mismatch)."""
    table = ck.table(key, v)
    for name in table:
        if name not in TRUTH_PARAMETERS:
            why = " (the task, not the physics: a truth keeps the design's)" if name in TASK_PARAMETERS else ""
            raise StudyError(f"{ck.source}: {key}.{name}: not a model parameter a truth may change{why}; "
                             f"expected one of {', '.join(TRUTH_PARAMETERS)}")
    names = sorted(table)
    values = [ck.number_list(f"{key}.{n}", table[n]) for n in names]
    return [tuple(zip(names, combo)) for combo in itertools.product(*values)]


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
    data = _read_study_bytes(path)
    if data.startswith(codecs.BOM_UTF8):     # some editors start UTF-8 with one; TOML has no place for it
        data = data[len(codecs.BOM_UTF8):]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        bom = next((name for mark, name in _BYTE_ORDER_MARKS if data.startswith(mark)), None)
        why = f"it starts with the byte-order mark of {bom}; save it as UTF-8" if bom else \
            f"undecodable byte at offset {exc.start}"
        raise StudyError(f"{path}: not a text (UTF-8) study file: {why}") from None
    _check_structure(text, str(path))
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise StudyError(f"{path}: nested too deeply (at most {MAX_NESTING} levels)") from None
    return parse_study(raw, source=str(path), path=path if isinstance(path, Path) else None, text=text,
                       max_tasks=max_tasks)


#: Byte-order marks of the encodings a study file is not in (UTF-32's first: it begins as UTF-16's).
_BYTE_ORDER_MARKS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
                     (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


def _read_study_bytes(path: Path | Traversable) -> bytes:
    """The file's bytes: a regular file of at most MAX_STUDY_BYTES, opened without blocking."""
    import os
    import stat

    too_big = f"{path}: the study file is larger than {MAX_STUDY_BYTES} bytes, the limit for a study"
    if not isinstance(path, Path):                     # a shipped study inside a package
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise StudyError(f"{path}: cannot read study file: {exc.strerror or exc}") from None
        if len(data) > MAX_STUDY_BYTES:
            raise StudyError(too_big)
        return data
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise StudyError(f"{path}: cannot read study file: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) else \
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file"
            raise StudyError(f"{path}: cannot read study file: it is {kind}, not a file")
        if st.st_size > MAX_STUDY_BYTES:
            raise StudyError(too_big)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(MAX_STUDY_BYTES + 1)
    except OSError as exc:
        raise StudyError(f"{path}: cannot read study file: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > MAX_STUDY_BYTES:
        raise StudyError(too_big)
    return data


def _check_structure(text: str, source: str) -> None:
    """Refuse, before parsing, arrays and inline tables nested deeper than MAX_NESTING and keys of
    more than MAX_KEY_PARTS dotted parts (the TOML parser recurses on the first and takes memory
    quadratic in the second). A scan of brackets, braces and dots outside strings and comments."""
    parts = 0
    in_key = True                       # at the start of a line or after '{' / ',' in an inline table
    stack: list[str] = []
    pos, n = 0, len(text)
    while True:
        m = _STRUCTURE.search(text, pos)
        if m is None:
            return
        i, ch = m.start(), m.group()
        pos = i + 1
        if ch in "\"'":
            quote = text[i:i + 3] if text[i:i + 3] in ('"""', "'''") else ch
            end = i + len(quote)
            while True:
                j = text.find(quote, end)
                if j < 0:
                    return                          # unterminated: the parser says so
                if quote[0] == '"' and _escaped(text, j):
                    end = j + 1
                    continue
                break
            pos = j + len(quote)
        elif ch == "#":
            j = text.find("\n", i)
            pos = n if j < 0 else j
        elif ch == "\n":
            if not stack:
                in_key, parts = True, 0
        elif ch in "[{":
            stack.append(ch)
            if len(stack) > MAX_NESTING:
                raise StudyError(f"{source}: arrays or tables nested more than {MAX_NESTING} deep, the limit "
                                 "for a study file")
            in_key, parts = (ch == "{") or (len(stack) <= 2 and in_key and ch == "["), 0
        elif ch in "]}":
            if stack:
                stack.pop()
        elif ch == "=":
            in_key, parts = False, 0
        elif ch == ",":
            if stack and stack[-1] == "{":
                in_key, parts = True, 0
        elif in_key:                                # a dot in a key
            parts += 1
            if parts >= MAX_KEY_PARTS:
                raise StudyError(f"{source}: a key with more than {MAX_KEY_PARTS} dotted parts, the limit for a "
                                 "study file")


_STRUCTURE = re.compile(r"[\"'#\n\[\]{}=,.]")


def _escaped(text: str, j: int) -> bool:
    """Whether the quote at ``text[j]`` is escaped by an odd number of backslashes."""
    k = j - 1
    while k >= 0 and text[k] == "\\":
        k -= 1
    return (j - 1 - k) % 2 == 1


def parse_study(raw: dict[str, Any], *, source: str = "<study>", path: Path | None = None,
                text: str | None = None, max_tasks: int | None = MAX_TASKS) -> Study:
    """Validate a parsed study (a dict as from TOML) and expand its grids and sweeps.

    ``text`` is the file's content (stored with the results); ``max_tasks`` as for
    :func:`load_study`: the limit is checked before the grids are expanded.
    """
    from ..controllers.registry import available_controllers, get_controller, load_errors
    from ..gusts import GUSTS, make_gust, parse_gust_spec
    from ..optimal import METHODS
    from ..params import PRESETS, preset
    from ..simulation import check_steps
    from .limits import check_task_timeout

    ck = _Checker(source)
    ck.table("", raw)
    _check_numbers(ck, "", raw)
    ck.unknown("", raw, _TOP_KEYS)
    if "name" not in raw:
        raise StudyError(f"{source}: name: missing; expected a non-empty string naming the study")
    name = ck.string("name", raw["name"])
    description = raw.get("description", "")
    if not isinstance(description, str):
        ck.fail("description", "a string", description)
    preset_name = raw.get("preset", "xu2022")
    if not isinstance(preset_name, str) or preset_name not in PRESETS:
        ck.fail("preset", f"one of {', '.join(sorted(PRESETS))}", preset_name)
    overrides = dict(ck.table("overrides", raw.get("overrides", {})))
    try:
        preset(preset_name, **overrides)
    except (ValueError, TypeError) as exc:
        raise StudyError(f"{source}: overrides: {exc}") from None
    # Every case sets its own pitch axis, so an override of it can only be the default of
    # pitch_axes; taken out of the overrides so that the results record what was computed.
    default_axis = ck.number("overrides.pitch_axis", overrides.pop("pitch_axis")) \
        if "pitch_axis" in overrides else 0.25
    steps = ck.owner("steps", check_steps, ck.integer("steps", raw.get("steps", 1000), ge=2), "steps")
    if isinstance(raw.get("sample_rate"), list):            # a list of rates is a grid: a group's
        ck.fail("sample_rate", 'one sample rate > 0 [Hz] or "continuous", the default of every group (a list '
                "of them goes in a [[cases]] group)", raw["sample_rate"])
    (default_rate,) = _sample_rates(ck, "sample_rate", raw.get("sample_rate", DEFAULT_SAMPLE_RATE))
    task_timeout = None
    if "task_timeout" in raw:
        v = raw["task_timeout"]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            ck.fail("task_timeout", "a time limit [s], a number > 0", v)
        task_timeout = ck.owner("task_timeout", check_task_timeout, v)

    requirement = _requirement(ck, "requirement", raw.get("requirement", {}), Requirement())
    opt = dict(ck.table("optimal", raw.get("optimal", {})))
    ck.unknown("optimal", opt, _OPTIMAL_KEYS)
    optimal = {"method": opt.get("method", "newton"), "tol": opt.get("tol", 5e-8),
               "max_iter": opt.get("max_iter")}
    if not isinstance(optimal["method"], str) or optimal["method"] not in METHODS:
        ck.fail("optimal.method", f"one of {', '.join(METHODS)}", optimal["method"])
    ck.number("optimal.tol", optimal["tol"], gt=0)
    if optimal["max_iter"] is not None:
        ck.integer("optimal.max_iter", optimal["max_iter"], ge=1)
        ck.owner("optimal.max_iter", check_integer, "max_iter", optimal["max_iter"], ge=1, le=_MAX_ITER)

    controllers: list[ControllerEntry] = []
    combos_checked: list[str] = []
    label_items: list[tuple[str, str]] = []         # (where each label comes from, the label)
    entries = raw.get("controllers", [])
    if not isinstance(entries, list):
        ck.fail("controllers", "an array of tables [[controllers]]", entries)
    for i, entry in enumerate(entries):
        key = f"controllers[{i}]"
        ck.table(key, entry)
        if "name" not in entry:
            raise StudyError(f"{source}: {key}.name: missing; expected one of "
                             f"{', '.join(sorted(available_controllers()))}")
        cname = ck.string(f"{key}.name", entry["name"])
        try:            # by name first: a plugin that failed to load is then named once, here
            cls = get_controller(cname)
        except ValueError:
            cls = None
        registry = available_controllers()
        if cls is None or cname not in registry:         # names are exact here (get_controller folds case)
            why = load_errors().get(cname.strip().lower())
            ck.fail(f"{key}.name", f"a registered controller ({', '.join(sorted(registry))})"
                    + (f"; plugin {cname!r} failed to load: {why}" if why else ""), cname)
        settings = {k: v for k, v in entry.items() if k not in ("name", "label")}
        valid = set(cls.setting_names())
        for k in settings:
            if k not in valid:
                raise StudyError(f"{source}: {key}.{k}: unknown setting of controller {cname!r}; "
                                 f"expected one of {', '.join(sorted(valid)) or '(none)'}")
        group_label = entry.get("label", cname)
        ck.string(f"{key}.label", group_label)
        swept = {k: v for k, v in settings.items() if isinstance(v, list)}
        fixed = {k: v for k, v in settings.items() if not isinstance(v, list)}
        for k, v in {**fixed, **swept}.items():
            for j, x in enumerate(v if isinstance(v, list) else [v]):
                if not isinstance(x, (bool, int, float, str)):
                    ck.fail(f"{key}.{k}" + (f"[{j}]" if isinstance(v, list) else ""),
                            "a number, string or boolean (a list of them sweeps the setting)", x)
        for k, v in swept.items():
            if not v:
                ck.fail(f"{key}.{k}", "a non-empty list (a sweep)", v)
            ck.distinct(f"{key}.{k}", v, why=_SWEPT)
        n_combos = math.prod(len(v) for v in swept.values())
        if max_tasks is not None and len(controllers) + n_combos > max_tasks:
            raise StudyError(f"{source}: {key}: the sweep has {len(controllers) + n_combos} controller settings, "
                             f"each at least one task per case, above the limit of {max_tasks} tasks; shrink "
                             "the sweep or raise the limit (gustctl run --max-tasks N)")
        for k, v in swept.items():          # each swept value checked once, by the controller itself
            for j, x in enumerate(v):
                _build(ck, f"{key}.{k}[{j}]", "invalid setting", cls,
                       {**{f: w[0] for f, w in swept.items()}, **fixed, k: x})
        texts = {k: _setting_texts(v) for k, v in swept.items()}
        origin = f"{key}.label" if "label" in entry else f"{key}.name"      # unlabelled: its name labels it
        for combo in itertools.product(*(range(len(v)) for v in swept.values())):
            sweep = {k: swept[k][j] for k, j in zip(swept, combo)}
            words = " ".join(f"{k}={texts[k][j]}" for k, j in zip(swept, combo))
            label = f"{group_label} {words}" if sweep else group_label
            label_items.append((f"{origin} with {words}" if sweep else origin, label))
            spec = ControllerEntry(label=label, name=cname, settings={**fixed, **sweep}, sweep=sweep,
                                  group=group_label)
            if len(combos_checked) < _COMBOS_CHECKED:     # each value was checked above; combinations, a few
                combos_checked.append(label)
                _build(ck, key, "invalid settings", cls, spec.settings)
            controllers.append(spec)
    labels = [c.label for c in controllers]
    ck.distinct_items(label_items, labels, _UNIQUE_LABEL, name_first=True)
    for where, label in label_items:
        if label in _REFERENCE_ROWS:
            raise StudyError(f"{source}: {where}: label {label!r} names a reference row ({_REFERENCE_ROWS[label]}), "
                             "always computed; do not list it, or give the entry another label")

    groups = raw.get("cases")
    if not isinstance(groups, list) or not groups:
        raise StudyError(f"{source}: cases: expected one or more [[cases]] tables, got {groups!r}")
    known = set(labels) | {c.group for c in controllers}
    cases: list[StudyCase] = []
    checked_axes: set[float] = set()
    grids = []
    rate_keys: list[str] = []
    task_bound = 0
    for i, grp in enumerate(groups):
        key = f"cases[{i}]"
        ck.table(key, grp)
        for old, new in _RENAMED_CASE_KEYS.items():
            if old in grp:
                raise StudyError(f"{source}: {key}.{old}: renamed; write {new} = {grp[old]!r} instead")
        ck.unknown(key, grp, _CASE_KEYS)
        glabel = ck.string(f"{key}.label", grp.get("label", f"group {i + 1}"))
        grs = ck.number_list(f"{key}.gust_ratios", grp.get("gust_ratios", [1.25]))
        widths = ck.number_list(f"{key}.gust_widths", grp.get("gust_widths", [3.0]), gt=0)
        axes = ck.number_list(f"{key}.pitch_axes", grp.get("pitch_axes", [default_axis]))
        gusts = ck.string_list(f"{key}.gusts", grp.get("gusts", ["sine-squared"]))
        profiles = []                     # each gust as read: "top-hat:edge=0.3" and "top-hat: edge=0.30" are one
        for j, gname in enumerate(gusts):
            try:
                profile, options = parse_gust_spec(gname)
                profiles.append((profile, tuple(sorted(options.items()))))
                for name_, value in options.items():   # a number in the spec is a number of the study
                    if isinstance(value, (int, float)) and not isinstance(value, bool):
                        check_input_number(name_, value)
                make_gust(gname, 1.0, 1.0)            # option values checked by the profile itself
            except ValueError as exc:
                ck.fail(f"{key}.gusts[{j}]", f"a gust profile with options ({exc})", gname)
            if profile == "none":
                ck.fail(f"{key}.gusts[{j}]", f"one of {', '.join(k for k in GUSTS if k != 'none')}", gname)
        ck.distinct(f"{key}.gusts", grp.get("gusts"), profiles)
        hardware = _hardware(ck, key, grp, default_rate)
        seeds_raw = grp.get("seeds", [0])
        seeds_raw = seeds_raw if isinstance(seeds_raw, list) else [seeds_raw]
        if not seeds_raw:
            ck.fail(f"{key}.seeds", "a non-empty list of integers >= 0", seeds_raw)
        seeds = [ck.integer(f"{key}.seeds[{j}]", s) for j, s in enumerate(seeds_raw)]
        ck.distinct(f"{key}.seeds", seeds_raw, seeds, _SEED)
        truths = _truths(ck, f"{key}.truth", grp.get("truth", {}))
        group_requirement = _requirement(ck, f"{key}.requirement", grp["requirement"], requirement) \
            if "requirement" in grp else requirement
        chosen = grp.get("controllers")
        if chosen is None:
            run_labels = tuple(labels)
        elif chosen == []:
            run_labels = ()              # only the references: uncontrolled and optimal
        else:
            chosen = ck.string_list(f"{key}.controllers", chosen, _LABEL)
            for j, lab in enumerate(chosen):
                if lab not in known:
                    ck.fail(f"{key}.controllers[{j}]", f"a controller label ({', '.join(labels) or 'none defined'})",
                            lab)
            run_labels = tuple(c.label for c in controllers if c.label in chosen or c.group in chosen)
        for j, xc in enumerate(axes):
            if xc not in checked_axes:
                try:
                    preset(preset_name, **{**overrides, "pitch_axis": xc})
                except ValueError as exc:
                    raise StudyError(f"{source}: {key}.pitch_axes[{j}]: {exc}") from None
                checked_axes.add(xc)
            design = preset(preset_name, **{**overrides, "pitch_axis": xc})
            for pname, value in sorted({item for truth in truths for item in truth}):
                try:
                    design.replace(**{pname: value})
                except ValueError as exc:
                    raise StudyError(f"{source}: {key}.truth.{pname}: {exc}") from None
        # Each plant: its optimum and uncontrolled run, plus one run per controller, sensor set-up and seed.
        n_plants = len(grs) * len(widths) * len(axes) * len(gusts) * len(truths) * (
            len(seeds) if any(realised_gust(gname, 0) != gname for gname in gusts) else 1)
        # A run and its end-state bound per controller, hardware and seed; a requirement
        # optimum and a frontier per hardware.
        n_optima = len({h.optimum_part() for h in hardware})    # noise and delay share the optima
        task_bound += n_plants * (2 + (len(hardware) * len(seeds) * 2 * len(run_labels) + 2 * n_optima
                                         if run_labels else 0))
        grids.append((glabel, grs, widths, axes, gusts, seeds, hardware,
                      run_labels, truths, group_requirement))
        rate_keys.append(f"{key}.sample_rate" if "sample_rate" in grp else "sample_rate")
    if max_tasks is not None and task_bound > max_tasks:
        raise StudyError(f"{source}: cases: the study has up to {task_bound} tasks, above the limit of "
                         f"{max_tasks}; shrink the grid or raise the limit (gustctl run --max-tasks N)")
    mismatched: set[str] = set()
    group_labels = [g[0] for g in grids]
    runs: list[tuple[str, str]] = []              # the runs of groups that share a label: none may repeat
    run_ids: list[tuple] = []
    for i, (glabel, grs, widths, axes, gusts, seeds, hardware, run_labels, truths,
            group_requirement) in enumerate(grids):
        shared = group_labels.count(glabel) > 1
        for gr, w, xc, gname, truth, hw, seed in itertools.product(grs, widths, axes, gusts, truths, hardware,
                                                                  seeds):
            real = realised_gust(gname, seed)
            mismatched.update(n for n, _ in truth)
            case = StudyCase(group=glabel, gust_ratio=gr, gust_width=w, pitch_axis=xc, gust=gname, seed=seed,
                             controllers=run_labels, hardware=hw, realisation="" if real == gname else real,
                             truth=truth, requirement=group_requirement.at_resolution(hw))
            cases.append(case)
            for label in run_labels if shared else ():
                runs.append((f"cases[{i}]", f"{case.case_id}, {hw.label()}, seed {seed}: {label}"))
                run_ids.append((glabel, case.case_id, hw.key, seed, case.requirement.key, label))
    ck.distinct_items(runs, run_ids, _SHARED_CASE, name_first=True)

    rep = dict(ck.table("report", raw.get("report", {})))
    ck.unknown("report", rep, {"figures"})
    figures = rep.get("figures", ["lift"])
    if figures != []:                              # [] asks for no figures
        figures = ck.string_list("report.figures", figures, _FIGURE)
    swept = sorted({k for c in controllers for k in c.sweep})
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
    study = Study(name=name, description=description, path=path, preset=preset_name,
                  overrides=overrides, steps=steps, sample_rate=default_rate, optimal=optimal,
                  controllers=tuple(controllers), cases=tuple(cases), figures=tuple(figures), raw=raw, text=text,
                  task_bound=task_bound, truth_parameters=tuple(n for n in TRUTH_PARAMETERS if n in mismatched),
                  task_timeout=task_timeout, requirement=requirement)
    _check_with_owners(ck, study, grids, rate_keys)
    return study


#: What the owners of a study's values raise for a value they cannot take (a numerical overflow is
#: a bad value too, at load: it names the key instead of surfacing in every task).
_OWNER_ERRORS = (ValueError, TypeError, OverflowError, ZeroDivisionError, FloatingPointError)


def _check_numbers(ck: _Checker, key: str, value: Any) -> None:
    """Every number of the study, wherever it is, of a magnitude the model can hold
    (:func:`gustctl.validation.check_input_number`), before any of them is used."""
    if isinstance(value, dict):
        for k, v in value.items():
            _check_numbers(ck, f"{key}.{k}" if key else str(k), v)
    elif isinstance(value, list):
        for j, v in enumerate(value):
            _check_numbers(ck, f"{key}[{j}]", v)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        if not (isinstance(value, int) and abs(value) <= MAX_INT):
            ck.owner(key, check_input_number, re.sub(r"\[\d+\]$", "", key).rsplit(".", 1)[-1], value)


def _build(ck: _Checker, key: str, what: str, cls: type, settings: dict[str, Any]) -> None:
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


def _check_with_owners(ck: _Checker, study: Study, grids: list, rate_keys: list[str]) -> None:
    """Check every value of every case group with the object the run gives it to: the gust and the
    plant (:func:`gustctl.plant.case_plant`), the time grid and RK4's stability limit on it for the
    design model and each truth, the sensors, the actuator and the closed loop's limits on the
    sample rate. Each value is checked once (alone, with the group's first other values); a failure
    is a StudyError naming the file and the key."""
    import warnings

    from ..closedloop import loop_mode
    from ..controllers.registry import available_controllers
    from ..gusts import check_gust_ratio
    from ..plant import case_plant
    from ..simulation import MAX_STEPS, check_lag_steps, check_stable_step, time_grid
    from ..validation import check_sample_count

    def owner(key: str, check, *args, **kwargs):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)
                return check(*args, **kwargs)
        except _OWNER_ERRORS + (RuntimeWarning,) as exc:
            raise StudyError(f"{ck.source}: {key}: {' '.join(str(exc).split()) or type(exc).__name__}") from None

    grids_of: dict[tuple, Any] = {}
    base = {"preset_name": study.preset, "overrides": study.overrides}
    registry = available_controllers()
    for i, (glabel, grs, widths, axes, gusts, seeds, hardware, run_labels, truths,
            _group_requirement) in enumerate(grids):
        key = f"cases[{i}]"
        for j, gr in enumerate(grs):
            owner(f"{key}.gust_ratios[{j}]", check_gust_ratio, "gust_ratio", gr)
        first = (grs[0], widths[0], axes[0], realised_gust(gusts[0], seeds[0]))
        for name, values, at in (("gust_ratios", grs, 0), ("gust_widths", widths, 1), ("pitch_axes", axes, 2),
                                 ("gusts", [realised_gust(g, seeds[0]) for g in gusts], 3)):
            for j, v in enumerate(values):
                owner(f"{key}.{name}[{j}]", case_plant, *first[:at], v, *first[at + 1:], **base)
        spans, steps_of = [], []
        for j, w in enumerate(widths):
            for gname in gusts:
                plant = case_plant(first[0], w, first[2], realised_gust(gname, seeds[0]), **base)
                cache = (w, gname, first[2])
                if cache not in grids_of:
                    grids_of[cache] = owner(f"{key}.gust_widths[{j}]", time_grid, plant, study.steps)
                grid = grids_of[cache]
                owner("steps", check_stable_step, plant, grid)
                for truth in truths:
                    if truth:
                        names = ", ".join(n for n, _ in truth)
                        truth_plant = owner(f"{key}.truth.{names}", plant.with_model, **dict(truth))
                        owner(f"{key}.truth.{names}", check_stable_step, truth_plant, grid)
                spans.append(float(grid.t[-1] - grid.t[0]))
                steps_of.append(grid.dt)
        for j, v in enumerate(seeds):
            owner(f"{key}.seeds[{j}]", Sensors, seed=v)
        for tau in dict.fromkeys(h.actuator_tau for h in hardware if h.actuator_tau is not None):
            for dt in steps_of:               # the closed loop and the optimum split the steps for the lag
                owner(f"{key}.actuator_tau", check_lag_steps, tau, dt)
        rates = list(dict.fromkeys(h.sample_rate for h in hardware))
        for h in dict.fromkeys(h for h in hardware if h.sample_rate == CONTINUOUS):
            for label in run_labels:            # the closed loop's own decision (loop_mode), at load
                cls = registry[study.controller(label).name]
                try:
                    loop_mode(cls, h.sensors(), h.actuator)
                except ValueError as exc:
                    raise StudyError(f"{ck.source}: {rate_keys[i]}: {label}: {exc}; or run it in another "
                                     "group") from None
        for r in rates:
            if r != CONTINUOUS:
                owner(rate_keys[i], Sensors, sample_rate=r)
                if run_labels:                # feedback runs sample at it
                    for span in spans:
                        owner(rate_keys[i], check_sample_count, "sample_rate", r, span, study.steps, MAX_STEPS)
