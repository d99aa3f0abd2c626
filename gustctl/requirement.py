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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .optimal.constraints import Envelope, Terminal
from .trajectory import Trajectory
from .validation import check_range

__all__ = ["Requirement", "RequirementCheck", "DEFAULT_TERMINAL_TOL", "MISS_FIELDS", "REQUIREMENT_KEYS"]

#: The default terminal box [rad, rad/s]: twice the encoder noise of a realistic rig (0.5 mrad,
#: 5 mrad/s in ``studies/paper.toml``), the smallest end state such a rig can confirm
#: (``docs/problem.md``, "Why this default").
DEFAULT_TERMINAL_TOL = (1e-3, 1e-2)

#: Keys of a requirement table (a study's ``[requirement]``, a case's ``requirement = {...}``).
REQUIREMENT_KEYS = ("terminal_tol", "theta_max", "theta_dot_max")

#: What a run can miss: name -> (what, unit). The columns ``miss_NAME`` of a study's results.
MISS_FIELDS: dict[str, tuple[str, str]] = {
    "terminal_theta": ("|theta(tf) - theta_ref| beyond its tolerance", "rad"),
    "terminal_theta_dot": ("|theta_dot(tf)| beyond its tolerance", "rad/s"),
    "theta_max": ("max |theta - theta_ref| beyond the envelope", "rad"),
    "theta_dot_max": ("max |theta_dot| beyond the envelope", "rad/s"),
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
        The worst miss (relative to its limit) in words, ``"|θ(tf) − θref| = 0.00238 rad > 0.001"``;
        ``""`` if met.
    """

    meets: bool
    misses: dict[str, float]
    peak_pitch: float
    peak_theta_dot: float
    worst: str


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
    """

    terminal_tol: tuple[float, float] | None = DEFAULT_TERMINAL_TOL
    theta_max: float | None = None
    theta_dot_max: float | None = None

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

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], base: "Requirement | None" = None) -> "Requirement":
        """A requirement from a study's table: ``terminal_tol = [EPS_THETA, EPS_OMEGA]`` or ``"free"``,
        ``theta_max``, ``theta_dot_max`` (each a number, or ``"none"`` for no bound). Keys it does
        not give are ``base``'s (default: the default requirement). ``ValueError`` names a bad key."""
        if not isinstance(table, Mapping):
            raise ValueError(f"expected a table with {', '.join(REQUIREMENT_KEYS)}, got {table!r}")
        unknown = sorted(set(table) - set(REQUIREMENT_KEYS))
        if unknown:
            raise ValueError(f"{unknown[0]}: unknown key; expected one of {', '.join(REQUIREMENT_KEYS)}")
        base = cls() if base is None else base
        values = {k: getattr(base, k) for k in REQUIREMENT_KEYS}
        for key, value in table.items():
            if isinstance(value, str) and value.strip().lower() in (("free",) if key == "terminal_tol" else ("none",)):
                value = None
            elif key == "terminal_tol" and not isinstance(value, (list, tuple)):
                raise ValueError(f"terminal_tol must be [EPS_THETA, EPS_OMEGA] (rad, rad/s) or 'free', got {value!r}")
            values[key] = tuple(value) if isinstance(value, list) else value
        return cls(**values)

    # ---- the optimum's side -------------------------------------------------------------
    def terminal(self) -> Terminal:
        """The terminal set: the tolerance box, or free."""
        return Terminal.free() if self.terminal_tol is None else Terminal.tolerance(*self.terminal_tol)

    def envelope(self) -> Envelope | None:
        """The pitch envelope (``None`` without one)."""
        env = Envelope(self.theta_max, self.theta_dot_max)
        return None if env.is_empty else env

    def constraints(self) -> list:
        """The constraints of the requirement optimum (:mod:`gustctl.optimal.constraints`): the
        terminal set and the envelope."""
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
        limits = {"terminal_theta": None if self.terminal_tol is None else self.terminal_tol[0],
                  "terminal_theta_dot": None if self.terminal_tol is None else self.terminal_tol[1],
                  "theta_max": self.theta_max, "theta_dot_max": self.theta_dot_max}
        values = {"terminal_theta": float(te[0]), "terminal_theta_dot": float(te[1]),
                  "theta_max": peak_pitch, "theta_dot_max": peak_rate}
        misses, worst, worst_ratio = {}, "", 0.0
        for key, limit in limits.items():
            v = values[key]
            over = 0.0 if limit is None or v <= limit * (1 + _SLACK) + 1e-15 else v - limit
            misses[key] = over
            ratio = over / limit if over and limit else (math.inf if over else 0.0)
            if over and ratio > worst_ratio:
                worst_ratio, worst = ratio, _miss_text(key, v, limit)
        return RequirementCheck(meets=not any(misses.values()), misses=misses, peak_pitch=peak_pitch,
                                peak_theta_dot=peak_rate, worst=worst)

    # ---- how it is shown and stored ----------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``terminal_tol`` as ``[rad, rad/s]`` or ``"free"``, the envelope or ``None``."""
        return {"terminal_tol": "free" if self.terminal_tol is None else list(self.terminal_tol),
                "theta_max": self.theta_max, "theta_dot_max": self.theta_dot_max}

    @property
    def key(self) -> tuple:
        """A hashable value that tells requirements apart (by value, never by the label)."""
        return (self.terminal_tol, self.theta_max, self.theta_dot_max)

    def spec(self) -> str:
        """ASCII ``"terminal_tol=0.001,0.01;theta_dot_max=0.8"`` (a results table's ``spec``)."""
        parts = ["terminal_tol=free" if self.terminal_tol is None else
                 f"terminal_tol={self.terminal_tol[0]:g},{self.terminal_tol[1]:g}"]
        parts += [f"{k}={getattr(self, k):g}" for k in ("theta_max", "theta_dot_max") if getattr(self, k) is not None]
        return ";".join(parts)

    def text(self) -> str:
        """``"|θ(tf) − θref| ≤ 0.001 rad, |θ̇(tf)| ≤ 0.01 rad/s"`` and the envelope (plain text)."""
        parts = (["free end"] if self.terminal_tol is None else
                 [f"|θ(tf) − θref| ≤ {self.terminal_tol[0]:g} rad", f"|θ̇(tf)| ≤ {self.terminal_tol[1]:g} rad/s"])
        if self.theta_max is not None:
            parts.append(f"|θ − θref| ≤ {self.theta_max:g} rad")
        if self.theta_dot_max is not None:
            parts.append(f"|θ̇| ≤ {self.theta_dot_max:g} rad/s")
        return ", ".join(parts)


def _miss_text(key: str, value: float, limit: float) -> str:
    what = {"terminal_theta": "|θ(tf) − θref|", "terminal_theta_dot": "|θ̇(tf)|", "theta_max": "max |θ − θref|",
            "theta_dot_max": "max |θ̇|"}[key]
    return f"{what} = {value:.3g} {MISS_FIELDS[key][1]} > {limit:g}"
