"""The one trajectory type of gustctl, and its JSON / NPZ forms.

Used alike by the CLI, the study cache and the reports.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .fileio import atomic_path, jsonable, write_json_atomic

__all__ = ["Trajectory", "ARRAY_FIELDS", "U_UNITS"]

#: Arrays sampled on the time grid, with their units.
ARRAY_FIELDS: dict[str, str] = {
    "t": "s",
    "t_star": "chords (convective time U t / c)",
    "u": "rad/s^2 (pitch acceleration at t[k]; see u_interpolation)",
    "theta": "rad",
    "theta_dot": "rad/s",
    "q": "- (GK separation variable)",
    "cl": "- (lift coefficient, added mass included)",
    "alpha_eff": "rad",
}

#: ``units.u`` in words, by ``u_interpolation`` (the ``scipy.interpolate.interp1d`` kinds).
U_UNITS: dict[str, str] = {
    "previous": "rad/s^2 (pitch acceleration; u[k] is held from t[k] to t[k+1])",
    "linear": "rad/s^2 (pitch acceleration; piecewise linear between the nodes t[k])",
}


@dataclass
class Trajectory:
    """A simulated gust encounter on a time grid of ``N + 1`` nodes.

    Attributes
    ----------
    t : ndarray
        Time [s].
    t_star : ndarray
        Convective time ``U t / c`` [chords].
    u : ndarray
        Pitch acceleration [rad/s^2]; ``u[k]`` is the command at ``t[k]`` (for
        sampled or open-loop controls, the value held over ``[t[k], t[k+1])``;
        the last entry repeats the last held value).
    theta, theta_dot, q : ndarray
        States [rad], [rad/s], [-].
    cl : ndarray
        Lift coefficient ``C_L(x[k], u[k])`` [-].
    alpha_eff : ndarray
        Effective angle of attack [rad].
    cost : float
        ``J = 1/2 int (C_L - C_L,ref)^2 dt`` [s], integrated to 4th order inside
        each step alongside the states.
    cl_ref : float
        Reference lift coefficient.
    terminal_error : ndarray
        ``[theta(tf) - theta_ref, theta_dot(tf)]`` [rad, rad/s].
    meta : dict
        Every parameter used (model, gust, grid, controller), JSON-ready.
    u_interpolation : {"previous", "linear"}
        How ``u`` is played between the nodes (JSON key ``u_interpolation``).
    """

    t: np.ndarray
    t_star: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    q: np.ndarray
    cl: np.ndarray
    alpha_eff: np.ndarray
    cost: float
    cl_ref: float
    terminal_error: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    u_interpolation: str = "previous"

    def __repr__(self) -> str:
        ctrl = self.meta.get("controller", {})
        name = ctrl.get("spec") or ctrl.get("name") or "none"
        cl = np.asarray(self.cl, float)
        head = (f"Trajectory({self.n_steps} steps on [{self.t[0]:g}, {self.t[-1]:g}] s, J = {self.cost:.6g} s, "
                f"C_L {np.min(cl):.4g}..{np.max(cl):.4g} (ref {self.cl_ref:g}), controller {name!r})")
        return head

    @property
    def states(self) -> np.ndarray:
        """States as an ``(N + 1, 3)`` array ``[theta, theta_dot, q]``."""
        return np.column_stack([self.theta, self.theta_dot, self.q])

    @property
    def n_steps(self) -> int:
        """Number of steps ``N`` of the grid."""
        return self.t.size - 1

    @property
    def lift_error(self) -> np.ndarray:
        """``C_L - C_L,ref`` on the grid."""
        return self.cl - self.cl_ref

    def summary(self) -> dict[str, float]:
        """Headline numbers: peak/min ``C_L``, cost and terminal errors."""
        return {
            "cl_max": float(np.max(self.cl)),
            "cl_min": float(np.min(self.cl)),
            "cost": float(self.cost),
            "theta_error_rad": float(self.terminal_error[0]),
            "theta_dot_error_rad_s": float(self.terminal_error[1]),
        }

    # ---- serialisation ------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (lists of floats, SI units, radians)."""
        d: dict[str, Any] = {k: np.asarray(getattr(self, k), float).tolist() for k in ARRAY_FIELDS}
        d["cost"] = float(self.cost)
        d["cl_ref"] = float(self.cl_ref)
        d["terminal_error"] = [float(v) for v in self.terminal_error]
        d["u_interpolation"] = self.u_interpolation
        d["units"] = dict(ARRAY_FIELDS, u=U_UNITS[self.u_interpolation], cost="s", terminal_error="[rad, rad/s]")
        d["meta"] = jsonable(self.meta)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Trajectory":
        """Inverse of :meth:`to_dict`."""
        missing = [k for k in (*ARRAY_FIELDS, "cost", "cl_ref", "terminal_error") if k not in d]
        if missing:
            raise ValueError(f"trajectory is missing field(s): {', '.join(missing)}")
        kind = str(d.get("u_interpolation", "previous"))
        if kind not in U_UNITS:
            raise ValueError(f"u_interpolation must be one of {', '.join(U_UNITS)}, got {kind!r}")
        arrays = {k: np.asarray(d[k], dtype=float) for k in ARRAY_FIELDS}
        return cls(**arrays, cost=float(d["cost"]), cl_ref=float(d["cl_ref"]),
                   terminal_error=np.asarray(d["terminal_error"], float), meta=dict(d.get("meta", {})),
                   u_interpolation=kind)

    def to_json(self, path: str | os.PathLike, extra: dict[str, Any] | None = None) -> None:
        """Write the JSON form atomically (``extra`` keys are added at top level)."""
        d = self.to_dict()
        if extra:
            d.update(jsonable(extra))
        write_json_atomic(path, d)

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> "Trajectory":
        """Read a trajectory written by :meth:`to_json`."""
        with open(path, encoding="utf-8") as fh:
            return cls.from_dict(json.load(fh))

    def to_npz(self, path: str | os.PathLike) -> None:
        """Write arrays and a JSON header into one ``.npz`` file."""
        head = json.dumps({"cost": float(self.cost), "cl_ref": float(self.cl_ref),
                           "terminal_error": [float(v) for v in self.terminal_error],
                           "meta": jsonable(self.meta), "u_interpolation": self.u_interpolation})
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, header=np.array(head), **{k: np.asarray(getattr(self, k), float)
                                                     for k in ARRAY_FIELDS})

    @classmethod
    def from_npz(cls, path: str | os.PathLike) -> "Trajectory":
        """Read a trajectory written by :meth:`to_npz`."""
        with np.load(path, allow_pickle=False) as z:
            head = json.loads(str(z["header"]))
            return cls.from_dict({**head, **{k: z[k] for k in ARRAY_FIELDS}})
