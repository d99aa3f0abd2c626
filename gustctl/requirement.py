"""What a run must achieve: a terminal box and, optionally, a pitch envelope held at all times.

A study states its :class:`Requirement` (``docs/problem.md``, "Scores: the requirement and its
yardstick"); every run is checked against it (:meth:`Requirement.check`), and its yardstick,
the *requirement optimum*, is the optimum through the run's own actuator subject to it
(:meth:`Requirement.constraints`): a run that meets the requirement is a feasible point of
that problem, so its cost is never below the optimum's.

Where it is checked. The terminal box at ``t_f``. The envelope at the points where the
requirement optimum holds it: for a sampled run at its sample instants (``theta_samples``,
``theta_dot_samples`` of its trajectory: what the encoders read) and at ``t_f``; for a run
recorded only on its grid (continuous feedback, the uncontrolled wing), at every node. Between
two instants a held command makes the pitch rate linear in time, so its bound then holds at all
times; the pitch, a parabola, can pass its bound by at most ``|u| T^2 / 8`` at a turning point
(1.5e-6 rad at 500 Hz with ``|u| = 3 rad/s^2``). The peaks reported with a check are taken at
the same points, so that they agree with it.

Its resolution (``docs/problem.md``, "A miss at the rig's resolution"). No rig tells an end
state 0.3 urad outside a 1 mrad box from one inside it, so every part is judged at the rig's
resolution: a run meets a part when its value is within the limit plus the resolution of the
quantity. The resolution is, by default, the rig's measurement noise on that quantity (the
standard deviation of the pitch encoder for ``theta``, of the rate signal for ``theta_dot``:
:meth:`Requirement.at_resolution`), and on a noise-free rig :data:`RESOLUTION_FRACTION` of each
limit (the solvers and estimators land on a box to a few micro-radians, far below any encoder);
a study may state its own. Its yardstick solves the widened problem (:meth:`Requirement.constraints`:
every limit plus its resolution), the loosest a run can end and still be judged to meet it, so
that every run judged to meet it is a feasible point of the yardstick's problem. A run that misses
misses by how far it is beyond the limit plus the resolution; its *violation* is the worst such
amount as a fraction of its limit, and misses rank by it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from .optimal.constraints import Envelope, Terminal
from .trajectory import Trajectory
from .validation import check_range

__all__ = ["Requirement", "RequirementCheck", "DEFAULT_TERMINAL_TOL", "MISS_FIELDS", "REQUIREMENT_KEYS",
           "RESOLUTION_FRACTION"]

#: The default terminal box [rad, rad/s]: twice the encoder noise of a realistic rig (0.5 mrad,
#: 5 mrad/s in ``studies/paper.toml``), the smallest end state such a rig can confirm
#: (``docs/problem.md``, "Why this default").
DEFAULT_TERMINAL_TOL = (1e-3, 1e-2)

#: Keys of a requirement table (a study's ``[requirement]``, a case's ``requirement = {...}``).
REQUIREMENT_KEYS = ("terminal_tol", "theta_max", "theta_dot_max", "resolution")

#: The resolution of a part on a rig without noise on its quantity, as a fraction of its limit
#: (module notes): 1 % (10 urad on the default 1 mrad box). The laws that plan a box land on it to
#: a few micro-radians through a model mismatch (well under this), and the judgement does not turn
#: on such a difference; a study that wants a finer one states ``resolution``.
RESOLUTION_FRACTION = 0.01

#: Which quantity each part of a requirement limits: ``theta`` [rad] or ``theta_dot`` [rad/s] (the
#: index of the resolution that applies to it).
_QUANTITY = {"terminal_theta": 0, "terminal_theta_dot": 1, "theta_max": 0, "theta_dot_max": 1}

#: What a run can miss: name -> (what, unit). The columns ``miss_NAME`` of a study's results.
MISS_FIELDS: dict[str, tuple[str, str]] = {
    "terminal_theta": ("|theta(tf) - theta_ref| beyond its tolerance plus the resolution", "rad"),
    "terminal_theta_dot": ("|theta_dot(tf)| beyond its tolerance plus the resolution", "rad/s"),
    "theta_max": ("max |theta - theta_ref| beyond the envelope plus the resolution", "rad"),
    "theta_dot_max": ("max |theta_dot| beyond the envelope plus the resolution", "rad/s"),
}

#: Relative slack of a check: values the optimum itself meets to its solver's tolerance count as met.
_SLACK = 1e-9


@dataclass(frozen=True)
class RequirementCheck:
    """A trajectory against a :class:`Requirement`.

    Attributes
    ----------
    meets : bool
        Whether every part is met.
    misses : dict
        :data:`MISS_FIELDS` name -> by how much it is missed (0 when met), in its unit.
    peak_pitch, peak_theta_dot : float
        ``max |theta - theta_ref|`` [rad] and ``max |theta_dot|`` [rad/s] at the check points.
    worst : str
        The worst miss (relative to its limit) in words,
        ``"|θ(tf) − θref| = 0.00238 rad > 0.001 + 1e-05 (resolution)"``; ``""`` if met.
    violation : float
        The worst miss as a fraction of its limit (0 when met; ``inf`` for a miss of a zero limit
        judged without resolution): misses rank by it.
    values : dict
        :data:`MISS_FIELDS` name -> the value checked (``|theta(tf) - theta_ref|``, ...), in its unit.
    """

    meets: bool
    misses: dict[str, float]
    peak_pitch: float
    peak_theta_dot: float
    worst: str
    violation: float = 0.0
    values: dict[str, float] | None = None


@dataclass(frozen=True)
class Requirement:
    """What every run of a case must achieve.

    Parameters
    ----------
    terminal_tol : (float, float) or None
        ``|theta(tf) - theta_ref| <= EPS_THETA`` [rad] and ``|theta_dot(tf)| <= EPS_OMEGA`` [rad/s],
        each >= 0; ``None`` for a free end. Default :data:`DEFAULT_TERMINAL_TOL`.
    theta_max : float, optional
        The pitch envelope ``|theta - theta_ref| <= theta_max`` [rad], > 0, held at all times.
    theta_dot_max : float, optional
        The pitch-rate envelope ``|theta_dot| <= theta_dot_max`` [rad/s], > 0.
    resolution : (float or None, float or None), optional
        What the rig resolves of ``theta`` [rad] and ``theta_dot`` [rad/s], each >= 0: a part is met
        within its limit plus the resolution of its quantity (module notes). ``None`` (either
        entry, or both) for :data:`RESOLUTION_FRACTION` of each limit: what
        :meth:`at_resolution` gives on a noise-free rig. Default ``None``.
    """

    terminal_tol: tuple[float, float] | None = DEFAULT_TERMINAL_TOL
    theta_max: float | None = None
    theta_dot_max: float | None = None
    resolution: tuple[float | None, float | None] | None = None

    def __post_init__(self) -> None:
        tol = self.terminal_tol
        if tol is not None:
            if isinstance(tol, (str, bytes)) or not hasattr(tol, "__len__") or len(tol) != 2:
                raise ValueError(f"terminal_tol must be [EPS_THETA, EPS_OMEGA] (rad, rad/s) or 'free', got {tol!r}")
            tol = (check_range("terminal_tol[0] (EPS_THETA)", tol[0], ge=0, unit="rad"),
                   check_range("terminal_tol[1] (EPS_OMEGA)", tol[1], ge=0, unit="rad/s"))
        object.__setattr__(self, "terminal_tol", tol)
        for key, unit in (("theta_max", "rad"), ("theta_dot_max", "rad/s")):
            v = getattr(self, key)
            if v is not None:
                object.__setattr__(self, key, check_range(key, v, gt=0, unit=unit))
        res = self.resolution
        if res is not None:
            if isinstance(res, (str, bytes)) or not hasattr(res, "__len__") or len(res) != 2:
                raise ValueError(f"resolution must be [R_THETA, R_OMEGA] (rad, rad/s, each a number >= 0 or "
                                 f"'default'), got {res!r}")
            res = tuple(None if r is None else check_range(f"resolution[{i}] ({name})", r, ge=0, unit=unit)
                        for i, (r, name, unit) in enumerate(zip(res, ("R_THETA", "R_OMEGA"), ("rad", "rad/s"))))
            res = None if res == (None, None) else res
        object.__setattr__(self, "resolution", res)

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], base: "Requirement | None" = None) -> "Requirement":
        """A requirement from a study's table: ``terminal_tol = [EPS_THETA, EPS_OMEGA]`` or ``"free"``,
        ``theta_max``, ``theta_dot_max`` (each a number, or ``"none"`` for no bound), ``resolution =
        [R_THETA, R_OMEGA]`` (each a number, or ``"default"``; or ``"default"`` for both). Keys it
        does not give are ``base``'s (default: the default requirement). ``ValueError`` names a bad key."""
        if not isinstance(table, Mapping):
            raise ValueError(f"expected a table with {', '.join(REQUIREMENT_KEYS)}, got {table!r}")
        unknown = sorted(set(table) - set(REQUIREMENT_KEYS))
        if unknown:
            raise ValueError(f"{unknown[0]}: unknown key; expected one of {', '.join(REQUIREMENT_KEYS)}")
        base = cls() if base is None else base
        values = {k: getattr(base, k) for k in REQUIREMENT_KEYS}
        for key, value in table.items():
            if key == "resolution":
                values[key] = _resolution_value(value)
                continue
            if isinstance(value, str) and value.strip().lower() in (("free",) if key == "terminal_tol" else ("none",)):
                value = None
            elif key == "terminal_tol" and not isinstance(value, (list, tuple)):
                raise ValueError(f"terminal_tol must be [EPS_THETA, EPS_OMEGA] (rad, rad/s) or 'free', got {value!r}")
            values[key] = tuple(value) if isinstance(value, list) else value
        return cls(**values)

    # ---- the resolution -------------------------------------------------------------------
    def at_resolution(self, hardware: Any) -> "Requirement":
        """This requirement judged at the resolution of ``hardware``'s sensors (module notes).

        An entry of :attr:`resolution` that is not stated becomes the standard deviation of the
        sensor of its quantity (``noise_theta`` [rad], ``noise_theta_dot`` [rad/s]) where that is
        above zero, and stays ``None`` (:data:`RESOLUTION_FRACTION` of each limit) on a noise-free
        sensor. Stated entries are kept.
        """
        stated = self.resolution or (None, None)
        noise = (float(getattr(hardware, "noise_theta", 0.0) or 0.0),
                 float(getattr(hardware, "noise_theta_dot", 0.0) or 0.0))
        res = tuple(s if s is not None else (n if n > 0 else None) for s, n in zip(stated, noise))
        return replace(self, resolution=None if res == (None, None) else res)

    def slack(self, part: str, limit: float) -> float:
        """The resolution of a part (a :data:`MISS_FIELDS` name) whose limit is ``limit``: the
        stated resolution of its quantity, else :data:`RESOLUTION_FRACTION` of the limit."""
        r = None if self.resolution is None else self.resolution[_QUANTITY[part]]
        return float(r) if r is not None else RESOLUTION_FRACTION * float(limit)

    def limits(self) -> dict[str, float | None]:
        """:data:`MISS_FIELDS` name -> the limit of that part (``None``: not required)."""
        tol = self.terminal_tol
        return {"terminal_theta": None if tol is None else tol[0],
                "terminal_theta_dot": None if tol is None else tol[1],
                "theta_max": self.theta_max, "theta_dot_max": self.theta_dot_max}

    def judged_limits(self) -> dict[str, float | None]:
        """Each part's limit plus its resolution: what a run must be within to meet it."""
        return {k: None if v is None else v + self.slack(k, v) for k, v in self.limits().items()}

    def limit_to_meet(self, part: str, value: float) -> float:
        """The smallest limit of ``part`` that a run reaching ``value`` there would meet at this
        requirement's resolution (0 if it meets any limit), in the part's unit."""
        value = abs(float(value))
        r = None if self.resolution is None else self.resolution[_QUANTITY[part]]
        if r is not None:
            return max(0.0, value - float(r))
        return value / (1.0 + RESOLUTION_FRACTION)

    # ---- the optimum's side -------------------------------------------------------------
    def terminal(self) -> Terminal:
        """The terminal set of the yardstick: the tolerance box widened by its resolution (module
        notes), or free."""
        if self.terminal_tol is None:
            return Terminal.free()
        judged = self.judged_limits()
        return Terminal.tolerance(judged["terminal_theta"], judged["terminal_theta_dot"])

    def envelope(self) -> Envelope | None:
        """The pitch envelope of the yardstick, widened by its resolution (``None`` without one)."""
        judged = self.judged_limits()
        env = Envelope(judged["theta_max"], judged["theta_dot_max"])
        return None if env.is_empty else env

    def constraints(self) -> list:
        """The constraints of the requirement optimum (:mod:`gustctl.optimal.constraints`): the
        terminal set and the envelope, each widened by its resolution, so that every run that meets
        the requirement is a feasible point."""
        env = self.envelope()
        return [self.terminal(), *([env] if env is not None else [])]

    # ---- a run's side ---------------------------------------------------------------------
    def check(self, traj: Trajectory) -> RequirementCheck:
        """``traj`` against this requirement (module notes: where it is checked)."""
        theta_ref = float((traj.meta.get("params") or {}).get("theta_ref", traj.theta[0]))
        if traj.theta_samples is not None and traj.theta_dot_samples is not None:
            theta = np.r_[traj.theta_samples, traj.theta[-1]]
            theta_dot = np.r_[traj.theta_dot_samples, traj.theta_dot[-1]]
        else:
            theta, theta_dot = np.asarray(traj.theta, float), np.asarray(traj.theta_dot, float)
        peak_pitch = float(np.max(np.abs(theta - theta_ref)))
        peak_rate = float(np.max(np.abs(theta_dot)))
        te = np.abs(np.asarray(traj.terminal_error, float))
        values = {"terminal_theta": float(te[0]), "terminal_theta_dot": float(te[1]),
                  "theta_max": peak_pitch, "theta_dot_max": peak_rate}
        misses, worst, worst_ratio = {}, "", 0.0
        for key, limit in self.limits().items():
            v = values[key]
            judged = None if limit is None else limit + self.slack(key, limit)
            over = 0.0 if judged is None or v <= judged * (1 + _SLACK) + 1e-15 else v - judged
            misses[key] = over
            scale = limit if limit else judged
            ratio = over / scale if over and scale else (math.inf if over else 0.0)
            if over and ratio > worst_ratio:
                worst_ratio, worst = ratio, _miss_text(key, v, limit, judged - limit)
        return RequirementCheck(meets=not any(misses.values()), misses=misses, peak_pitch=peak_pitch,
                                peak_theta_dot=peak_rate, worst=worst, violation=worst_ratio, values=values)

    # ---- how it is shown and stored ----------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``terminal_tol`` as ``[rad, rad/s]`` or ``"free"``, the envelope or ``None``,
        ``resolution`` as ``[rad or None, rad/s or None]`` or ``None`` (``None``: the fraction)."""
        return {"terminal_tol": "free" if self.terminal_tol is None else list(self.terminal_tol),
                "theta_max": self.theta_max, "theta_dot_max": self.theta_dot_max,
                "resolution": None if self.resolution is None else list(self.resolution)}

    @property
    def key(self) -> tuple:
        """A hashable value that tells requirements apart (by value, never by the label)."""
        return (self.terminal_tol, self.theta_max, self.theta_dot_max, self.resolution)

    def spec(self) -> str:
        """ASCII ``"terminal_tol=0.001,0.01;theta_dot_max=0.8;resolution=0.0005,0.005"`` (a results
        table's ``spec``; ``default`` for an entry judged at the fraction of its limits)."""
        parts = ["terminal_tol=free" if self.terminal_tol is None else
                 f"terminal_tol={self.terminal_tol[0]:g},{self.terminal_tol[1]:g}"]
        parts += [f"{k}={getattr(self, k):g}" for k in ("theta_max", "theta_dot_max") if getattr(self, k) is not None]
        if self.resolution is not None:
            parts.append("resolution=" + ",".join("default" if r is None else f"{r:g}" for r in self.resolution))
        return ";".join(parts)

    def text(self) -> str:
        """``"|θ(tf) − θref| ≤ 0.001 rad, |θ̇(tf)| ≤ 0.01 rad/s"`` and the envelope, then the resolution
        it is judged at, ``"(resolution 0.0005 rad, 0.005 rad/s)"`` or ``"(resolution 1 % of each
        limit)"`` (plain text; nothing for a free end without an envelope)."""
        parts = (["free end"] if self.terminal_tol is None else
                 [f"|θ(tf) − θref| ≤ {self.terminal_tol[0]:g} rad", f"|θ̇(tf)| ≤ {self.terminal_tol[1]:g} rad/s"])
        if self.theta_max is not None:
            parts.append(f"|θ − θref| ≤ {self.theta_max:g} rad")
        if self.theta_dot_max is not None:
            parts.append(f"|θ̇| ≤ {self.theta_dot_max:g} rad/s")
        text = ", ".join(parts)
        if all(v is None for v in self.limits().values()):
            return text
        return f"{text} ({self.resolution_text()})"

    def resolution_text(self) -> str:
        """``"resolution 0.0005 rad, 0.005 rad/s"``, ``"resolution 1 % of each limit"`` or a mix."""
        frac = f"{100 * RESOLUTION_FRACTION:g} % of its limit"
        res = self.resolution or (None, None)
        if res == (None, None):
            return f"resolution {100 * RESOLUTION_FRACTION:g} % of each limit"
        return "resolution " + ", ".join(f"{frac} on {q}" if r is None else f"{r:g} {unit}"
                                          for r, q, unit in zip(res, ("θ", "θ̇"), ("rad", "rad/s")))


def _resolution_value(value: Any) -> tuple | None:
    """A study's ``resolution``: ``"default"`` or ``[R_THETA, R_OMEGA]`` (each a number or ``"default"``)."""
    def entry(v: Any) -> Any:
        return None if isinstance(v, str) and v.strip().lower() == "default" else v

    if value is None:
        return None
    if isinstance(value, str):
        if value.strip().lower() == "default":
            return None
        raise ValueError(f"resolution must be [R_THETA, R_OMEGA] (rad, rad/s) or 'default', got {value!r}")
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"resolution must be [R_THETA, R_OMEGA] (rad, rad/s) or 'default', got {value!r}")
    return tuple(entry(v) for v in value)


def _miss_text(key: str, value: float, limit: float, resolution: float) -> str:
    what = {"terminal_theta": "|θ(tf) − θref|", "terminal_theta_dot": "|θ̇(tf)|", "theta_max": "max |θ − θref|",
            "theta_dot_max": "max |θ̇|"}[key]
    return f"{what} = {value:.3g} {MISS_FIELDS[key][1]} > {limit:g} + {resolution:.2g} (resolution)"
