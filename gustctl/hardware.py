"""The hardware of a run as one value: :class:`Hardware`, and the one table of its fields.

A run's hardware is its sensors (:class:`~gustctl.sensors.Sensors`: the sample rate and three noise
levels) and its actuator (:class:`~gustctl.sensors.Actuator`: bound, rate limit, delay and lag), the
same for every controller of a case. :data:`FIELDS` lists each field once, with its unit, default,
meaning, how it is shown and whether it constrains the optimum; everything past the physics is
derived from that table:

* the CLI options of ``gustctl simulate`` (``--sample-rate``, ``--u-max``, ``--u-rate-max``,
  ``--delay-samples``, ``--actuator-tau``, ``--noise-cl``, ...: :func:`add_arguments`);
* the study keys of a ``[[cases]]`` group (each field's name, a value or a list to sweep) and the
  ``versus:`` axes of the report;
* the columns of ``results.csv`` (each field's name, in table order) and the report's hardware table;
* the label of a row (:meth:`Hardware.label`), the key that groups rows and figures
  (:attr:`Hardware.key`, built from :meth:`Hardware.to_dict`: two rigs that differ in the fourth
  digit of their sample rate are two groups, whatever their labels), and the cache keys of the tasks
  (their payloads hold :meth:`Hardware.to_dict`).

Each field is validated by its owner, the physics class it configures (``Sensors`` or
``Actuator``), so that the study file, the CLI and the run refuse a value with the same message.
Adding a field: the physics in its owner (and whatever models it), and one row here.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from .sensors import CONTINUOUS, DEFAULT_SAMPLE_RATE, Actuator, Sensors

__all__ = ["Hardware", "HardwareField", "FIELDS", "FIELD_NAMES", "OPTIMUM_FIELDS", "field", "distinct_labels",
           "add_arguments", "from_arguments"]


def _fmt(v: float, digits: int) -> str:
    return f"{float(v):.{digits}g}"


@dataclass(frozen=True)
class HardwareField:
    """One field of :class:`Hardware`.

    Attributes
    ----------
    name : str
        The field, study key, ``results.csv`` column and ``to_dict`` key; the CLI option is
        ``--`` + ``name`` with dashes.
    unit : str
        Its unit (``"-"`` dimensionless).
    default : Any
        The value of a run that names none (``None``: the effect is absent).
    meaning : str
        One line for ``--help``, the docs and the report's hardware table.
    owner : {"sensors", "actuator"}
        The physics class it configures, and validates it.
    heading : str
        Column heading of the report's hardware table.
    show : callable ``(value, digits) -> str or None``
        Its part of a row's label; ``None`` where the field is at its default (left out).
    optimum : bool
        Whether it constrains the optimum (the requirement yardstick and the matched bounds are
        solved through it): the sample rate, the bound, the rate limit and the lag. A delay moves
        when a command acts, not which commands the actuator can apply, and noise is no
        constraint, so neither is in the optimum (a relaxation: the yardstick still bounds).
    metavar : str
        The CLI option's metavar.
    absent : str
        How a figure or a table cell says the effect is absent (``None``; ``"continuous"`` for the
        sample rate).
    absent_side : {"right", "left"}
        Where a figure's axis puts the absent effect: right of the largest value (an infinite
        bound, continuous sampling) or left of the smallest (a lag of zero).
    """

    name: str
    unit: str
    default: Any
    meaning: str
    owner: str
    heading: str
    show: Callable[[Any, int], str | None]
    optimum: bool
    metavar: str
    absent: str = "—"
    absent_side: str = "right"

    @property
    def option(self) -> str:
        """The CLI option, ``--u-rate-max``."""
        return "--" + self.name.replace("_", "-")

    def check(self, value: Any) -> Any:
        """The value as its owner stores it (``ValueError`` naming the field and the bad value)."""
        cls = Sensors if self.owner == "sensors" else Actuator
        return getattr(cls(**{self.name: value}), self.name)


def _show_rate(v, digits):
    return CONTINUOUS if v == CONTINUOUS else f"{_fmt(v, digits)} Hz"


def _show_noise(name):
    return lambda v, digits: f"{name} {_fmt(v, digits)}" if v else None


#: The fields of :class:`Hardware`, in the order of its labels, columns and options.
FIELDS: tuple[HardwareField, ...] = (
    HardwareField("sample_rate", "Hz", DEFAULT_SAMPLE_RATE,
                  "sample rate of the sensors and the actuator (instants t0 + k/rate, the command held in "
                  "between); 'continuous': the law at every RK4 stage, noise-free, for controllers that "
                  "implement it", "sensors", "sample rate [Hz]", _show_rate, True, "HZ|continuous", "continuous"),
    HardwareField("u_max", "rad/s^2", None, "actuator bound |u| <= u_max on the applied command; commands "
                  "saturate", "actuator", "u_max [rad/s²]",
                  lambda v, d: None if v is None else f"|u| <= {_fmt(v, d)} rad/s^2", True, "U", "∞"),
    HardwareField("u_rate_max", "rad/s^3", None, "actuator rate limit |u_k - u_(k-1)| <= u_rate_max T between "
                  "successive samples (the first against 0)", "actuator", "rate limit [rad/s³]",
                  lambda v, d: None if v is None else f"|du/dt| <= {_fmt(v, d)} rad/s^3", True, "R", "∞"),
    HardwareField("delay_samples", "samples", 0, "actuator delay: the command computed at sample k is applied "
                  "from sample k + N, zero before", "actuator", "delay [samples]",
                  lambda v, d: f"delay {v}" if v else None, False, "N"),
    HardwareField("actuator_tau", "s", None, "actuator lag: the wing feels a, a' = (u - a) / actuator_tau, "
                  "a(t0) = 0 (u the applied command)", "actuator", "lag τ [s]",
                  lambda v, d: None if v is None else f"lag {_fmt(v, d)} s", True, "S", "none", "left"),
    HardwareField("noise_cl", "-", 0.0, "standard deviation of the Gaussian noise on the measured C_L",
                  "sensors", "noise σ C_L [-]", _show_noise("noise_cl"), False, "SIGMA_CL"),
    HardwareField("noise_theta", "rad", 0.0, "standard deviation of the noise on the pitch encoder",
                  "sensors", "noise σ θ [rad]", _show_noise("noise_theta"), False, "RAD"),
    HardwareField("noise_theta_dot", "rad/s", 0.0, "standard deviation of the noise on the pitch-rate signal",
                  "sensors", "noise σ θ̇ [rad/s]", _show_noise("noise_theta_dot"), False, "RAD_S"),
)
#: The field names, in table order.
FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in FIELDS)
#: The fields that constrain the optimum (``HardwareField.optimum``).
OPTIMUM_FIELDS: tuple[str, ...] = tuple(f.name for f in FIELDS if f.optimum)
_BY_NAME = {f.name: f for f in FIELDS}
_NOISES = tuple(f.name for f in FIELDS if f.name.startswith("noise_"))


def field(name: str) -> HardwareField:
    """The field ``name`` (``KeyError`` naming the known ones)."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"no hardware field {name!r}; the fields: {', '.join(FIELD_NAMES)}") from None


@dataclass(frozen=True)
class Hardware:
    """The sensors and the actuator of a run (:data:`FIELDS`; the noise seed is not hardware).

    Parameters
    ----------
    sample_rate : float or "continuous"
        [Hz]; default :data:`~gustctl.sensors.DEFAULT_SAMPLE_RATE`.
    u_max : float or None
        Actuator bound [rad/s^2].
    u_rate_max : float or None
        Actuator rate limit [rad/s^3].
    delay_samples : int
        Actuator delay [samples].
    actuator_tau : float or None
        Actuator lag [s].
    noise_cl, noise_theta, noise_theta_dot : float
        Sensor noise standard deviations [-, rad, rad/s].

    Each is validated by its owner (:class:`~gustctl.sensors.Sensors`, :class:`~gustctl.sensors.Actuator`);
    continuous feedback takes noise-free sensors and an actuator that counts no samples and has no lag.
    """

    sample_rate: float | str = DEFAULT_SAMPLE_RATE
    u_max: float | None = None
    u_rate_max: float | None = None
    delay_samples: int = 0
    actuator_tau: float | None = None
    noise_cl: float = 0.0
    noise_theta: float = 0.0
    noise_theta_dot: float = 0.0

    def __post_init__(self) -> None:
        for f in FIELDS:
            object.__setattr__(self, f.name, f.check(getattr(self, f.name)))
        if self.sample_rate == CONTINUOUS:
            for name in ("delay_samples", "u_rate_max", "actuator_tau", *_NOISES):
                if getattr(self, name) != field(name).default:
                    raise ValueError(f"{name} = {getattr(self, name)!r} needs a sample rate: continuous feedback "
                                     "has no samples, no held command to lag and noise-free sensors")

    @classmethod
    def from_parts(cls, sensors: Sensors | None = None, actuator: Actuator | None = None) -> "Hardware":
        """The hardware of a :class:`~gustctl.sensors.Sensors` and an :class:`~gustctl.sensors.Actuator`."""
        sensors = Sensors() if sensors is None else sensors
        actuator = Actuator() if actuator is None else actuator
        return cls(**{f.name: getattr(sensors if f.owner == "sensors" else actuator, f.name) for f in FIELDS})

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "Hardware":
        """From :meth:`to_dict` (missing fields at their defaults; an unknown one is refused)."""
        unknown = set(values) - set(FIELD_NAMES)
        if unknown:
            raise ValueError(f"unknown hardware field {sorted(unknown)[0]!r}; the fields: {', '.join(FIELD_NAMES)}")
        return cls(**values)

    def sensors(self, seed: int = 0) -> Sensors:
        """The :class:`~gustctl.sensors.Sensors` of this hardware, with the noise seed ``seed``."""
        return Sensors(**{f.name: getattr(self, f.name) for f in FIELDS if f.owner == "sensors"}, seed=seed)

    @property
    def actuator(self) -> Actuator:
        """The :class:`~gustctl.sensors.Actuator` of this hardware."""
        return Actuator(**{f.name: getattr(self, f.name) for f in FIELDS if f.owner == "actuator"})

    def replace(self, **changes: Any) -> "Hardware":
        """A copy with fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """``{field: value}`` in :data:`FIELDS` order (JSON-ready)."""
        return {f.name: getattr(self, f.name) for f in FIELDS}

    @property
    def key(self) -> str:
        """What groups rows and figures: :meth:`to_dict` as JSON (floats exact), equal exactly for
        equal hardware."""
        return json.dumps(self.to_dict())

    def label(self, digits: int = 6) -> str:
        """``"1000 Hz, |u| <= 2 rad/s^2, delay 1, lag 0.02 s, noise_cl 0.01"``: each field that is
        not at its default, numbers to ``digits`` significant digits; ``"noise-free"`` without noise.
        Different hardware may share a label at few digits (:func:`distinct_labels`)."""
        parts = [text for f in FIELDS if (text := f.show(getattr(self, f.name), digits)) is not None]
        if not any(getattr(self, n) for n in _NOISES):
            parts.append("noise-free")
        return ", ".join(parts)

    def optimum_kwargs(self) -> dict[str, Any]:
        """The actuator's constraints as :func:`gustctl.optimal.solve_optimal` takes them
        (:data:`OPTIMUM_FIELDS`; ``sample_rate=None`` for continuous feedback)."""
        out = {name: getattr(self, name) for name in OPTIMUM_FIELDS}
        if out.get("sample_rate") == CONTINUOUS:
            out["sample_rate"] = None
        return out

    def optimum_part(self) -> "Hardware":
        """This hardware with the fields that do not constrain the optimum at their defaults (what a
        yardstick or a matched bound is keyed on)."""
        return self.replace(**{f.name: f.default for f in FIELDS if not f.optimum})


def distinct_labels(hardware: Iterable[Hardware]) -> dict[str, str]:
    """``{key: label}`` for the distinct hardware given, each label with as many digits (6 to 17)
    as it takes for different hardware to read differently."""
    unique = {h.key: h for h in hardware}
    for digits in range(6, 18):
        labels = {k: h.label(digits) for k, h in unique.items()}
        if len(set(labels.values())) == len(labels):
            return labels
    return {k: f"{h.label(17)} [{i}]" for i, (k, h) in enumerate(unique.items())}


def add_arguments(parser, *, title: str = "hardware (closed loop)") -> None:
    """Add one option per field of :data:`FIELDS` (``--sample-rate``, ``--u-max``, ...) to an
    argparse ``parser``; each value is checked by its owner (the message names it)."""
    import argparse

    group = parser.add_argument_group(title)
    for f in FIELDS:
        def parse(text: str, f=f):
            try:
                return f.check(_text_value(f, text))
            except ValueError as exc:      # argparse names the option; the message quotes the text given
                msg = str(exc).removeprefix(f"{f.name} ")
                head, got, _ = msg.rpartition(", got ")
                raise argparse.ArgumentTypeError(f"{head}, got {text!r}" if got else msg) from None

        parse.__name__ = f.name.replace("_", " ")
        default = "none" if f.default is None else f.default
        group.add_argument(f.option, type=parse, default=f.default, metavar=f.metavar,
                           help=f"{f.meaning} [{f.unit}] (default {default})")


def _text_value(f: HardwareField, text: str) -> Any:
    """A CLI text as the field's value (``none`` for an absent effect, ``continuous``, an integer or a number)."""
    t = text.strip()
    if t.lower() == "none" and f.default is None:
        return None
    if f.name == "sample_rate" and t.lower() == CONTINUOUS:
        return CONTINUOUS
    from .validation import check_input_number

    if f.name == "delay_samples":
        try:
            return int(t)
        except ValueError:
            return t                   # refused by the owner, naming the field
    try:
        value = float(t)
    except ValueError:
        return t
    return check_input_number(f.name, value)


def from_arguments(args) -> Hardware:
    """The :class:`Hardware` of parsed options (:func:`add_arguments`); ``ValueError`` for a combination
    the hardware refuses (noise with continuous feedback, ...)."""
    return Hardware(**{f.name: getattr(args, f.name) for f in FIELDS})
