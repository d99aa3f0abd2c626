"""Wing and mGK model parameters, and the ``xu2022`` preset.

All quantities are SI (metres, seconds, radians) unless a name says otherwise.
Parameter objects are immutable and validated at construction, so a bad value
fails where it was written, naming the field and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

from .validation import check_finite, check_range

__all__ = ["MGKParams", "xu2022", "PRESETS", "preset", "TASK_PARAMETERS", "TRUTH_PARAMETERS"]


@dataclass(frozen=True)
class MGKParams:
    """Parameters of a pitching wing described by the modified Goman-Khrabrov model.

    Parameters
    ----------
    chord : float
        Chord length ``c`` [m].
    speed : float
        Constant surge speed ``U = s_dot = Vbar`` [m/s].
    tau1, tau2 : float
        GK time constants [s] (paper Eq. 10): ``tau1 > 0``, ``tau2 >= 0``.
    a1 : float
        Slope of the fully attached line ``m1(alpha) = a1 alpha`` [1/rad].
    a2 : float
        Slope of the fully separated line ``m2(alpha) = a2 (alpha - alpha0)`` [1/rad].
    alpha0 : float
        Zero-lift angle of the separated line [rad].
    sigma : float
        Width of the Gaussian ``q0(alpha) = exp(-(alpha/sigma)^2)`` [rad], > 0.
    theta_ref : float
        Reference pitch angle [rad].
    q_ref : float
        Reference value of the separation variable q [-], in (0, 1].
    cl_ref : float
        Reference lift coefficient [-].
    pitch_axis : float
        Pitch-axis position ``x_C`` in **chords** from the leading edge
        (0 = leading edge, 0.25 = quarter chord, 0.5 = mid-chord), in [0, 1]: on the chord.
    provenance : mapping
        Where each value comes from (free text per field name).

    Notes
    -----
    Derived quantities: semi-chord ``b = c/2``; ``a = (x_C - b)/b`` (pitch axis in
    semi-chords about mid-chord); ``k = (3b - 2 x_C)/2`` [m], the pitch-rate lever
    arm of the effective angle of attack; the added-mass feed-through
    ``D = -pi a b^2 / U^2`` [s^2/rad] of ``u`` into ``C_L``.
    """

    chord: float
    speed: float
    tau1: float
    tau2: float
    a1: float
    a2: float
    alpha0: float
    sigma: float
    theta_ref: float
    q_ref: float
    cl_ref: float
    pitch_axis: float = 0.25
    provenance: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("chord", check_range("chord", self.chord, gt=0, unit="m"))
        set_("speed", check_range("speed", self.speed, gt=0, unit="m/s"))
        set_("tau1", check_range("tau1", self.tau1, gt=0, unit="s"))
        set_("tau2", check_range("tau2", self.tau2, ge=0, unit="s"))
        set_("sigma", check_range("sigma", self.sigma, gt=0, unit="rad"))
        set_("q_ref", check_range("q_ref", self.q_ref, gt=0, le=1))
        for name in ("a1", "a2", "alpha0", "theta_ref", "cl_ref"):
            set_(name, check_finite(name, getattr(self, name)))
        set_("pitch_axis", check_range("pitch_axis", self.pitch_axis, ge=0, le=1,
                                       unit="chords from the leading edge"))
        set_("provenance", MappingProxyType(dict(self.provenance)))

    # ---- derived geometry -------------------------------------------------
    @property
    def semichord(self) -> float:
        """Semi-chord ``b = c/2`` [m]."""
        return 0.5 * self.chord

    @property
    def x_c(self) -> float:
        """Pitch-axis position ``x_C`` [m] from the leading edge."""
        return self.pitch_axis * self.chord

    @property
    def a(self) -> float:
        """Pitch axis in semi-chords aft of mid-chord, ``a = (x_C - b)/b`` [-]."""
        b = self.semichord
        return (self.x_c - b) / b

    @property
    def k(self) -> float:
        """Pitch-rate lever arm ``k = (3b - 2 x_C)/2 = b(1/2 - a)`` [m]."""
        return 0.5 * (3.0 * self.semichord - 2.0 * self.x_c)

    @property
    def added_mass_gain(self) -> float:
        """Feed-through ``D = -pi a b^2 / U^2`` of ``u`` [rad/s^2] into ``C_L`` [s^2/rad]."""
        b = self.semichord
        return -math.pi * self.a * b * b / self.speed ** 2

    @property
    def convective_time(self) -> float:
        """``c / U`` [s]: one chord of travel; ``t* = t U / c``."""
        return self.chord / self.speed

    def replace(self, **changes: Any) -> "MGKParams":
        """Return a copy with fields changed (validated again); provenance marks them."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(sorted(unknown))}; "
                             f"valid: {', '.join(f.name for f in dataclasses.fields(self) if f.name != 'provenance')}")
        prov = dict(self.provenance)
        for k in changes:
            if k != "provenance":
                prov[k] = "user override"
        changes.setdefault("provenance", prov)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (SI units, radians) plus derived geometry."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "provenance"}
        d.update(semichord=self.semichord, a=self.a, k=self.k,
                 added_mass_gain=self.added_mass_gain)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "MGKParams":
        """Inverse of :meth:`to_dict` (derived entries are ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


#: The task of the problem (the reference the lift is held at, docs/problem.md): a truth plant
#: (model mismatch) keeps the design's.
TASK_PARAMETERS = ("cl_ref", "theta_ref")
#: The parameters a truth plant may change: the fields of :class:`MGKParams` that are physics,
#: not the task (the CLI's ``--truth`` and a study's ``truth`` take these names), the model's
#: own first, then the wing's geometry and speed.
TRUTH_PARAMETERS = ("tau1", "tau2", "a1", "a2", "alpha0", "sigma", "q_ref", "chord", "speed", "pitch_axis")


def xu2022(**overrides: Any) -> MGKParams:
    """The default preset: Xu & Lagor's numbers, completed by a reconstruction (``docs/preset.md``).

    Parameters
    ----------
    **overrides
        Any field of :class:`MGKParams`. ``sigma`` and ``a1`` are derived from the
        (possibly overridden) reference values unless overridden themselves.

    Returns
    -------
    MGKParams

    Notes
    -----
    ``sigma`` and ``a1`` are derived so that the reference state
    ``[theta_ref, 0, q_ref]`` is an exact equilibrium of the model with
    ``C_L = C_L,ref``: ``q0(alpha_ref) = q_ref`` and ``C_L(alpha_ref) = C_L,ref``,
    where ``alpha_ref = sin(theta_ref)`` is the model's own effective angle of
    attack at the reference (``docs/problem.md``, "Effective angle of attack":
    ``alpha_eff = (U sin theta - G cos theta + k theta_dot)/U``). Writing ``theta_ref``
    for ``sin(theta_ref)`` (the small-angle values sigma = 20.10 deg, a1 = 4.6011 /rad)
    would leave the reference off equilibrium (dq/dt = 3.9e-4 /s, C_L - C_L,ref =
    -4.9e-4 there) and bias every cost. Here sigma = 20.075 deg and a1 = 4.6071 /rad
    (``docs/preset.md``, "Why sigma and a1 are derived").
    """
    names = {f.name for f in dataclasses.fields(MGKParams)} - {"provenance"}
    unknown = set(overrides) - names
    if unknown:
        raise ValueError(f"unknown parameter(s) for preset xu2022: {', '.join(sorted(unknown))}; "
                         f"valid: {', '.join(sorted(names))}")
    base: dict[str, Any] = dict(
        theta_ref=math.radians(5.0), q_ref=0.94, cl_ref=0.39, tau1=0.382, tau2=0.107,
        chord=0.1, speed=0.2, a2=1.2, alpha0=math.radians(-5.0), pitch_axis=0.25,
    )
    prov = {
        "theta_ref": "Xu & Lagor (paper): 5 deg",
        "q_ref": "Xu & Lagor (paper): 0.94; fixes sigma",
        "cl_ref": "Xu & Lagor (paper): 0.39; fixes a1",
        "tau1": "Xu & Lagor (paper), from Sedky et al.: 0.382 s",
        "tau2": "Xu & Lagor (paper), from Sedky et al.: 0.107 s",
        "chord": "reconstruction (paper gives no chord): 0.1 m",
        "speed": "reconstruction: 0.2 m/s (c/U = 0.5 s, Re ~ 2e4 in water)",
        "a2": "reconstruction (separated line): 1.2 /rad",
        "alpha0": "reconstruction: -5 deg (gives the post-exit lift undershoot of Fig. 2)",
        "pitch_axis": "default pitch axis: quarter chord (the paper's main cases)",
        "sigma": "derived: q0(sin theta_ref) = q_ref exactly",
        "a1": "derived: C_L(reference) = cl_ref exactly",
    }
    for k in overrides:
        prov[k] = "user override"
    base.update({k: v for k, v in overrides.items() if k not in ("sigma", "a1")})
    theta_ref = check_finite("theta_ref", base["theta_ref"])
    q_ref = check_range("q_ref", base["q_ref"], gt=0, lt=1)
    alpha_ref = math.sin(theta_ref)
    if "sigma" in overrides:
        sigma = overrides["sigma"]
    else:
        if alpha_ref == 0.0:
            raise ValueError("theta_ref must be nonzero to derive sigma from q_ref; give sigma explicitly")
        sigma = abs(alpha_ref) / math.sqrt(-math.log(q_ref))
    if "a1" in overrides:
        a1 = overrides["a1"]
    else:
        if alpha_ref == 0.0:
            raise ValueError("theta_ref must be nonzero to derive a1 from cl_ref; give a1 explicitly")
        a2 = check_finite("a2", base["a2"])
        alpha0 = check_finite("alpha0", base["alpha0"])
        cl_ref = check_finite("cl_ref", base["cl_ref"])
        a1 = (cl_ref - (1.0 - q_ref) * a2 * (alpha_ref - alpha0)) / (q_ref * alpha_ref)
    return MGKParams(sigma=sigma, a1=a1, provenance=prov, **base)


PRESETS = {"xu2022": xu2022}


def preset(name: str = "xu2022", **overrides: Any) -> MGKParams:
    """Look up a preset by name and apply overrides."""
    try:
        factory = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; valid: {', '.join(sorted(PRESETS))}") from None
    return factory(**overrides)
