"""The values a study file is read into: :class:`Study`, its :class:`StudyCase` and
:class:`ControllerEntry` rows, and :class:`StudyError`, which refuses a file.

These are the study's public types (:mod:`gustctl.study.spec` exports them with the readers);
they sit below the schema (:mod:`.schema`), the grid expansion (:mod:`.expand`) and the owners'
checks (:mod:`.owners`), which all build or raise them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..hardware import Hardware, distinct_labels
from ..params import MGKParams
from ..requirement import Requirement
from ..sensors import CONTINUOUS, DEFAULT_SAMPLE_RATE, Sensors

__all__ = ["StudyError", "Study", "StudyCase", "ControllerEntry", "truth_text", "realised_gust",
           "REFERENCE_HARDWARE", "TRUTH_PREFIX"]

#: The hardware of the reference rows (the uncontrolled wing, the paper's optimum): none, continuous.
REFERENCE_HARDWARE = Hardware(sample_rate=CONTINUOUS)

#: Prefix of the results' column (and of the ``versus:`` axis) of a truth parameter: ``truth_tau1``.
TRUTH_PREFIX = "truth_"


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
        The model parameters any case's ``truth`` mismatches, in
        :data:`~gustctl.params.TRUTH_PARAMETERS` order (the results' ``truth_NAME`` columns).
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
