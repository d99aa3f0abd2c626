"""Study files: a declarative description of cases, controllers and report.

A study is a TOML file (see ``studies/*.toml``)::

    name = "gain-sweep"                 # required
    description = "..."                 # optional
    preset = "xu2022"                   # parameter preset (default xu2022)
    steps = 1000                        # RK4 steps per encounter (default 1000)
    sample_rate = 1000.0                # the study's default sample rate [Hz] or "continuous"
                                        # (default gustctl.sensors.DEFAULT_SAMPLE_RATE, 1000 Hz)

    [overrides]                         # optional: any MGKParams field, SI units / radians
    tau1 = 0.4                          # (pitch_axis here, in chords, is the default of pitch_axes)

    [optimal]                           # how the reference optimum J* is computed
    method = "newton"                   # or "bryson-ho"
    tol = 5e-8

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
    seeds = [0]                         # noise seeds (several: mean and spread are reported); also the
                                        # realisation of a turbulent gust given without seed=
    truth = { tau1 = [0.30, 0.38] }     # optional: the wing that flies differs from the design model
    controllers = ["P"]                 # labels or names to run here (default: all)

    [report]
    figures = ["open_loop", "optimal_cl", "optimal_u", "states", "pitch_axis", "gain_sweep", "noise",
               "frontier", "versus:u_max"]

``noise_cl``, ``sample_rate``, ``u_max`` and ``delay_samples`` take a scalar or a list; every
list expands (a Cartesian product with the gust grid and the seeds).

**Model mismatch** (``truth``, ``docs/problem.md``, "Hardware and model mismatch"). Every
controller is designed on the case's model (the preset with ``[overrides]`` and the case's pitch
axis); ``truth`` names the model parameters in which the wing that flies differs from it, any of
:data:`TRUTH_PARAMETERS` (SI units, radians; the task, ``cl_ref`` and ``theta_ref``, stays the
design's), each a scalar or a list (lists expand as a Cartesian product with the rest of the
grid). The truth keeps the design model's gust and time window. The controller runs, the
uncontrolled baseline ``none``, the matched bounds and the frontier are all computed on the
truth plant (the wing that flies: the bound is the best any controller could do on it, so
``optimality_gap >= 1`` still holds); ``J*`` of ``cost_ratio_paper`` and the ``optimal`` row
stay the design model's optimum. The case id and labels carry the truth values
(``truth tau1=0.3``), and the results have one column ``truth_NAME`` per parameter that any case
of the study mismatches (the design value where a case does not).

**Turbulence realisations.** A turbulent gust (``von-karman:...``, ``dryden:...``) written
without ``seed=`` takes the case's seed: ``seeds = [0, 1, 2, 3]`` draws four realisations, each
with its own plant, optimum, baseline and bounds, and a row reports the mean and spread over
them (as over noise seeds, with which they are drawn together). With an explicit ``seed=`` the
realisation is fixed and the seeds vary only the sensor noise.

**Figures.** ``"versus:AXIS"`` plots the scores against one of :data:`VERSUS_AXES`, against a
truth parameter ``truth_NAME`` (NAME in :data:`TRUTH_PARAMETERS`), or against a controller
setting that a ``[[controllers]]`` entry sweeps (``versus:gain``).

Validation happens on load and raises :class:`StudyError`, whose message names
the file, the key and what was expected.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from ..params import TASK_PARAMETERS, TRUTH_PARAMETERS, MGKParams
from ..sensors import CONTINUOUS, DEFAULT_SAMPLE_RATE

__all__ = ["StudyError", "Study", "StudyCase", "ControllerEntry", "load_study", "parse_study", "FIGURES",
           "VERSUS_AXES", "MAX_TASKS", "hardware_label", "TRUTH_PARAMETERS", "TRUTH_PREFIX", "truth_text",
           "realised_gust"]

#: Figure kinds a study may ask its report for (besides ``"versus:AXIS"``, AXIS in :data:`VERSUS_AXES`).
FIGURES = ("open_loop", "optimal_cl", "optimal_u", "states", "pitch_axis", "gain_sweep", "noise", "lift",
           "frontier", "margins", "timing", "spectra")
#: Row fields a ``"versus:AXIS"`` figure may plot the scores against.
VERSUS_AXES = ("gust_ratio", "gust_width", "pitch_axis", "noise_cl", "sample_rate", "u_max", "delay_samples")

#: Prefix of the results' column (and of the ``versus:`` axis) of a truth parameter: ``truth_tau1``.
TRUTH_PREFIX = "truth_"

_TOP_KEYS = {"name", "description", "preset", "steps", "sample_rate", "overrides", "optimal", "controllers", "cases", "report"}
_CASE_KEYS = {"label", "gust_ratios", "gust_widths", "pitch_axes", "gusts", "noise_cl", "noise_theta",
              "noise_theta_dot", "sample_rate", "u_max", "delay_samples", "seeds", "controllers", "truth"}
_OPTIMAL_KEYS = {"method", "tol", "max_iter"}
#: Keys that were renamed: old name -> new name (the old one is refused, naming the new one).
_RENAMED_CASE_KEYS = {"noise": "noise_cl"}

#: Default upper limit on the tasks of one study (raise it with ``max_tasks``, ``--max-tasks``):
#: above it a grid is almost always a typo, and would plan and run for hours.
MAX_TASKS = 20_000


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
    """One physical case and sensor set-up of a study (one grid point and seed).

    Widths and pitch axes in chords; ``noise_cl`` is the standard deviation of the
    C_L sensor noise; ``sample_rate`` in Hz or ``"continuous"``; ``u_max`` the actuator
    bound [rad/s^2] or ``None``; ``delay_samples`` the actuator delay [samples].
    ``gust`` is the profile as the study wrote it; ``realisation`` the spec the plant is built
    from (a turbulent gust without ``seed=`` with the case's seed added; empty: ``gust``
    itself). ``truth`` holds the model parameters in which the wing that flies differs from
    the design model, ``(name, value)`` pairs sorted by name (SI units, radians).
    """

    group: str
    gust_ratio: float
    gust_width: float
    pitch_axis: float
    gust: str
    noise_cl: float
    noise_theta: float
    noise_theta_dot: float
    sample_rate: float | str
    seed: int
    controllers: tuple[str, ...]
    u_max: float | None = None
    delay_samples: int = 0
    realisation: str = ""
    truth: tuple[tuple[str, float], ...] = ()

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
    def hardware(self) -> str:
        """The sensors and actuator (without the seed) as a short label (:func:`hardware_label`)."""
        return hardware_label(self.sample_rate, self.u_max, self.delay_samples, self.noise_cl,
                              self.noise_theta, self.noise_theta_dot)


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


def hardware_label(sample_rate: float | str, u_max: float | None, delay_samples: int = 0,
                   noise_cl: float = 0.0, noise_theta: float = 0.0, noise_theta_dot: float = 0.0) -> str:
    """``"1000 Hz, |u| <= 2 rad/s^2, delay 1, noise_cl 0.01"``: equal exactly for equal hardware.

    Only what is there is named (no bound, no delay, no noise: left out; all noise-free:
    ``"noise-free"``).
    """
    parts = ["continuous" if sample_rate == "continuous" else f"{float(sample_rate):g} Hz"]
    if u_max is not None:
        parts.append(f"|u| <= {u_max:g} rad/s^2")
    if delay_samples:
        parts.append(f"delay {delay_samples}")
    noises = [f"{k} {v:g}" for k, v in (("noise_cl", noise_cl), ("noise_theta", noise_theta),
                                         ("noise_theta_dot", noise_theta_dot)) if v]
    parts.extend(noises or ["noise-free"])
    return ", ".join(parts)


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
    sample_rate : float or "continuous"
        The study's default sample rate [Hz] (top-level ``sample_rate``; 1000 Hz if not given).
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

    def design_params(self, case: StudyCase) -> MGKParams:
        """The design model of a case: the preset with the overrides and the case's pitch axis."""
        from ..params import preset

        return preset(self.preset, **{**self.overrides, "pitch_axis": case.pitch_axis})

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
        raise StudyError(f"{self.source}: {key}: expected {expected}, got {got!r}")

    def number(self, key: str, v: Any, *, gt: float | None = None, ge: float | None = None) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(key, "a finite number", v)
        if gt is not None and not v > gt:
            self.fail(key, f"a number > {gt:g}", v)
        if ge is not None and not v >= ge:
            self.fail(key, f"a number >= {ge:g}", v)
        return float(v)

    def integer(self, key: str, v: Any, *, ge: int = 0) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < ge:
            self.fail(key, f"an integer >= {ge}", v)
        return int(v)

    def string(self, key: str, v: Any) -> str:
        if not isinstance(v, str) or not v.strip():
            self.fail(key, "a non-empty string", v)
        return v

    def number_list(self, key: str, v: Any, **bounds) -> list[float]:
        if not isinstance(v, list):
            v = [v]
        if not v:
            self.fail(key, "a non-empty list of numbers", v)
        return [self.number(f"{key}[{i}]", x, **bounds) for i, x in enumerate(v)]

    def string_list(self, key: str, v: Any) -> list[str]:
        if not isinstance(v, list):
            v = [v]
        if not v:
            self.fail(key, "a non-empty list of strings", v)
        return [self.string(f"{key}[{i}]", x) for i, x in enumerate(v)]

    def table(self, key: str, v: Any) -> dict:
        if not isinstance(v, dict):
            self.fail(key, "a table", v)
        return v

    def unknown(self, key: str, d: dict, allowed: set[str]) -> None:
        extra = sorted(set(d) - allowed)
        if extra:
            raise StudyError(f"{self.source}: {key}{'.' if key else ''}{extra[0]}: unknown key; "
                             f"expected one of {', '.join(sorted(allowed))}")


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
    return out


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
        If the file is missing, not UTF-8 text, not valid TOML, too large, or fails validation.
    """
    if isinstance(path, str):
        path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise StudyError(f"{path}: cannot read study file: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StudyError(f"{path}: not a text (UTF-8) study file: undecodable byte at offset {exc.start}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    return parse_study(raw, source=str(path), path=path if isinstance(path, Path) else None, text=text,
                       max_tasks=max_tasks)


def parse_study(raw: dict[str, Any], *, source: str = "<study>", path: Path | None = None,
                text: str | None = None, max_tasks: int | None = MAX_TASKS) -> Study:
    """Validate a parsed study (a dict as from TOML) and expand its grids and sweeps.

    ``text`` is the file's content (stored with the results); ``max_tasks`` as for
    :func:`load_study`: the limit is checked before the grids are expanded.
    """
    from ..controllers.registry import available_controllers
    from ..gusts import GUSTS, make_gust, parse_gust_spec
    from ..optimal import METHODS
    from ..params import PRESETS, preset

    ck = _Checker(source)
    ck.table("", raw)
    ck.unknown("", raw, _TOP_KEYS)
    if "name" not in raw:
        raise StudyError(f"{source}: name: missing; expected a non-empty string naming the study")
    name = ck.string("name", raw["name"])
    description = raw.get("description", "")
    if not isinstance(description, str):
        ck.fail("description", "a string", description)
    preset_name = raw.get("preset", "xu2022")
    if preset_name not in PRESETS:
        ck.fail("preset", f"one of {', '.join(sorted(PRESETS))}", preset_name)
    overrides = dict(ck.table("overrides", raw.get("overrides", {})))
    try:
        preset(preset_name, **overrides)
    except ValueError as exc:
        raise StudyError(f"{source}: overrides: {exc}") from None
    # Every case sets its own pitch axis, so an override of it can only be the default of
    # pitch_axes; taken out of the overrides so that the results record what was computed.
    default_axis = ck.number("overrides.pitch_axis", overrides.pop("pitch_axis")) \
        if "pitch_axis" in overrides else 0.25
    steps = ck.integer("steps", raw.get("steps", 1000), ge=2)
    (default_rate,) = _sample_rates(ck, "sample_rate", [raw.get("sample_rate", DEFAULT_SAMPLE_RATE)])

    opt = dict(ck.table("optimal", raw.get("optimal", {})))
    ck.unknown("optimal", opt, _OPTIMAL_KEYS)
    optimal = {"method": opt.get("method", "newton"), "tol": opt.get("tol", 5e-8),
               "max_iter": opt.get("max_iter")}
    if optimal["method"] not in METHODS:
        ck.fail("optimal.method", f"one of {', '.join(METHODS)}", optimal["method"])
    ck.number("optimal.tol", optimal["tol"], gt=0)
    if optimal["max_iter"] is not None:
        ck.integer("optimal.max_iter", optimal["max_iter"], ge=1)

    registry = available_controllers()
    controllers: list[ControllerEntry] = []
    entries = raw.get("controllers", [])
    if not isinstance(entries, list):
        ck.fail("controllers", "an array of tables [[controllers]]", entries)
    for i, entry in enumerate(entries):
        key = f"controllers[{i}]"
        ck.table(key, entry)
        if "name" not in entry:
            raise StudyError(f"{source}: {key}.name: missing; expected one of {', '.join(sorted(registry))}")
        cname = ck.string(f"{key}.name", entry["name"])
        if cname not in registry:
            ck.fail(f"{key}.name", f"a registered controller ({', '.join(sorted(registry))})", cname)
        cls = registry[cname]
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
        for k, v in swept.items():
            if not v:
                ck.fail(f"{key}.{k}", "a non-empty list (a sweep)", v)
        combos = list(itertools.product(*swept.values())) if swept else [()]
        for combo in combos:
            sweep = dict(zip(swept, combo))
            label = group_label if not sweep else group_label + " " + " ".join(
                f"{k}={v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else f"{k}={v}"
                for k, v in sweep.items())
            spec = ControllerEntry(label=label, name=cname, settings={**fixed, **sweep}, sweep=sweep,
                                  group=group_label)
            try:
                cls(**spec.settings)
            except (TypeError, ValueError) as exc:
                raise StudyError(f"{source}: {key}: invalid settings for {cname!r}: {exc}") from None
            controllers.append(spec)
    labels = [c.label for c in controllers]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise StudyError(f"{source}: controllers: labels must be unique, {dup[0]!r} appears twice "
                         "(give each entry a distinct label)")
    reserved = {"none", "optimal"} & set(labels)
    if reserved:
        raise StudyError(f"{source}: controllers: {sorted(reserved)[0]!r} is always computed as the baseline; "
                         "do not list it (or give it another label)")

    groups = raw.get("cases")
    if not isinstance(groups, list) or not groups:
        raise StudyError(f"{source}: cases: expected one or more [[cases]] tables, got {groups!r}")
    known = set(labels) | {c.group for c in controllers}
    cases: list[StudyCase] = []
    checked_axes: set[float] = set()
    grids = []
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
        for j, gname in enumerate(gusts):
            try:
                profile, _ = parse_gust_spec(gname)
                make_gust(gname, 1.0, 1.0)            # option values checked by the profile itself
            except ValueError as exc:
                ck.fail(f"{key}.gusts[{j}]", f"a gust profile with options ({exc})", gname)
            if profile == "none":
                ck.fail(f"{key}.gusts[{j}]", f"one of {', '.join(k for k in GUSTS if k != 'none')}", gname)
        noises = ck.number_list(f"{key}.noise_cl", grp.get("noise_cl", [0.0]), ge=0)
        n_theta = ck.number(f"{key}.noise_theta", grp.get("noise_theta", 0.0), ge=0)
        n_theta_dot = ck.number(f"{key}.noise_theta_dot", grp.get("noise_theta_dot", 0.0), ge=0)
        rates = _sample_rates(ck, f"{key}.sample_rate", grp.get("sample_rate", default_rate))
        bounds = [None] if "u_max" not in grp else ck.number_list(f"{key}.u_max", grp["u_max"], gt=0)
        delays_raw = grp.get("delay_samples", [0])
        delays_raw = delays_raw if isinstance(delays_raw, list) else [delays_raw]
        if not delays_raw:
            ck.fail(f"{key}.delay_samples", "a non-empty list of integers >= 0", delays_raw)
        delays = [ck.integer(f"{key}.delay_samples[{j}]", d) for j, d in enumerate(delays_raw)]
        if "continuous" in rates and any(delays):
            ck.fail(f"{key}.delay_samples", "0 with sample_rate 'continuous' (a delay counts samples)", delays_raw)
        if "continuous" in rates and (any(noises) or n_theta or n_theta_dot):
            ck.fail(f"{key}.sample_rate", "a rate [Hz] for noisy sensors (noise is drawn per sample), "
                    "not 'continuous'", grp.get("sample_rate"))
        hardware = list(itertools.product(rates, bounds, delays))
        seeds_raw = grp.get("seeds", [0])
        seeds_raw = seeds_raw if isinstance(seeds_raw, list) else [seeds_raw]
        if not seeds_raw:
            ck.fail(f"{key}.seeds", "a non-empty list of integers >= 0", seeds_raw)
        seeds = [ck.integer(f"{key}.seeds[{j}]", s) for j, s in enumerate(seeds_raw)]
        truths = _truths(ck, f"{key}.truth", grp.get("truth", {}))
        chosen = grp.get("controllers")
        if chosen is None:
            run_labels = tuple(labels)
        elif chosen == []:
            run_labels = ()              # only the references: uncontrolled and optimal
        else:
            chosen = ck.string_list(f"{key}.controllers", chosen)
            for j, lab in enumerate(chosen):
                if lab not in known:
                    ck.fail(f"{key}.controllers[{j}]", f"a controller label ({', '.join(labels) or 'none defined'})",
                            lab)
            run_labels = tuple(c.label for c in controllers if c.label in chosen or c.group in chosen)
        for xc in axes:
            if xc not in checked_axes:
                try:
                    preset(preset_name, **{**overrides, "pitch_axis": xc})
                except ValueError as exc:
                    raise StudyError(f"{source}: {key}.pitch_axes: {exc}") from None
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
        # A run and its matched bound per controller, hardware, noise and seed; a frontier per hardware.
        task_bound += n_plants * (2 + (len(hardware) * (len(noises) * len(seeds) * 2 * len(run_labels) + 1)
                                         if run_labels else 0))
        grids.append((glabel, grs, widths, axes, gusts, noises, seeds, n_theta, n_theta_dot, hardware,
                      run_labels, truths))
    if max_tasks is not None and task_bound > max_tasks:
        raise StudyError(f"{source}: cases: the study has up to {task_bound} tasks, above the limit of "
                         f"{max_tasks}; shrink the grid or raise the limit (gustctl run --max-tasks N)")
    mismatched: set[str] = set()
    for glabel, grs, widths, axes, gusts, noises, seeds, n_theta, n_theta_dot, hardware, run_labels, truths in grids:
        for gr, w, xc, gname, truth, (rate, u_max, delay), noise, seed in itertools.product(
                grs, widths, axes, gusts, truths, hardware, noises, seeds):
            real = realised_gust(gname, seed)
            mismatched.update(n for n, _ in truth)
            cases.append(StudyCase(group=glabel, gust_ratio=gr, gust_width=w, pitch_axis=xc, gust=gname,
                                   noise_cl=noise, noise_theta=n_theta, noise_theta_dot=n_theta_dot,
                                   sample_rate=rate, seed=seed, controllers=run_labels, u_max=u_max,
                                   delay_samples=delay, realisation="" if real == gname else real, truth=truth))

    rep = dict(ck.table("report", raw.get("report", {})))
    ck.unknown("report", rep, {"figures"})
    figures = ck.string_list("report.figures", rep.get("figures", ["lift"])) if "figures" in rep else ["lift"]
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
    return Study(name=name, description=description, path=path, preset=preset_name,
                 overrides=overrides, steps=steps, sample_rate=default_rate, optimal=optimal, controllers=tuple(controllers),
                 cases=tuple(cases), figures=tuple(figures), raw=raw, text=text, task_bound=task_bound,
                 truth_parameters=tuple(n for n in TRUTH_PARAMETERS if n in mismatched))
