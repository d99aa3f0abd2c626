"""The one trajectory type of gustctl, and its JSON / NPZ forms.

Used alike by the CLI, the study cache and the reports.

The control is recorded exactly as applied, so that replaying it reproduces ``C_L``. The
top-level ``u_interpolation`` says how (the ``scipy.interpolate.interp1d`` kinds;
``"previous"``: each value held until the next instant). A run on the grid (open loop,
continuous feedback) replays ``u`` on ``t``. A sampled run switches its command at the sample
instants ``t0 + k T``, which generally fall between the nodes of ``t``: it also stores the
samples as arrays of their own, ``t_samples`` [s] and ``u_samples`` [rad/s^2] (the command
applied from each instant, saturated and delayed as the actuator did), held to the next instant
and the last one to ``t[-1]``; replay those. ``timing`` reports the wall time of the
controller's ``command()`` calls (real-time feasibility).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .fileio import atomic_path, jsonable, write_json_atomic

__all__ = ["Trajectory", "ARRAY_FIELDS", "U_UNITS", "SAMPLE_UNITS"]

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

#: Units of the sample arrays of a sampled run (``units.u`` then points to them).
SAMPLE_UNITS: dict[str, str] = {
    "t_samples": "s (the sample instants t0 + k T, where the applied command switches)",
    "u_samples": "rad/s^2 (command applied from t_samples[j], held to t_samples[j+1], the last to t[-1])",
    "u": "rad/s^2 (pitch acceleration applied at t[k]; the command switches at t_samples, between "
         "the nodes: replay u_samples, held (u_interpolation 'previous'))",
    "theta_samples": "rad (the pitch at t_samples[j], as the encoders would read it without noise)",
    "theta_dot_samples": "rad/s (the pitch rate at t_samples[j], without noise)",
}

#: Units of the applied acceleration of a run through a lagging actuator (``u`` is then the command).
A_UNITS: dict[str, str] = {
    "a": "rad/s^2 (pitch acceleration the wing feels at t[k], theta'' = a: the actuator lag's output, "
         "a' = (u - a) / actuator_tau, a(t0) = 0)",
    "u": "rad/s^2 (the command at t[k], sent to the actuator's lag; the wing feels a, its output)",
    "u_samples": "rad/s^2 (command applied from t_samples[j], held to t_samples[j+1], the last to t[-1]; "
                 "the input of the actuator's lag, whose output a the wing feels)",
}

#: The optional sample arrays, recorded together with ``t_samples``.
_SAMPLE_ARRAYS = ("t_samples", "u_samples", "theta_samples", "theta_dot_samples")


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
        Every parameter used (model, gust, grid, controller, sensors, actuator), JSON-ready.
    u_interpolation : {"previous", "linear"}
        How the control is played between its instants (JSON key ``u_interpolation``).
    t_samples, u_samples : ndarray or None
        Sampled runs: the sample instants [s] and the command applied from each [rad/s^2],
        held to the next (the record to replay); ``None`` when ``u`` on ``t`` is the record.
    theta_samples, theta_dot_samples : ndarray or None
        Sampled runs: the pitch [rad] and pitch rate [rad/s] at each sample instant (the true
        state, without sensor noise): where a requirement's envelope is checked
        (:mod:`gustctl.requirement`).
    a : ndarray or None
        Through an actuator with a lag: the pitch acceleration the wing feels at ``t[k]``
        [rad/s^2] (``theta'' = a``, the lag's output); ``u`` is then the command. ``None``: the
        wing feels the command itself.
    timing : dict or None
        Wall time of the controller's ``command()`` calls: ``command_median_s``,
        ``command_p99_s``, ``command_max_s`` [s] and ``samples`` (calls measured);
        ``sample_period_s`` [s] and ``deadline_misses`` (calls longer than one period; ``None``
        without a period); ``setup_s`` [s]; ``prepare_median_s``, ``prepare_p99_s``,
        ``prepare_max_s`` [s] and ``prepare_deadline_misses`` of the controller's
        :meth:`~gustctl.controllers.Controller.prepare` calls (``None`` when it has none).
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
    t_samples: np.ndarray | None = None
    u_samples: np.ndarray | None = None
    timing: dict[str, Any] | None = None
    theta_samples: np.ndarray | None = None
    theta_dot_samples: np.ndarray | None = None
    a: np.ndarray | None = None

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
    def sampled(self) -> bool:
        """Whether the control is recorded as samples of its own (``t_samples``, ``u_samples``)."""
        return self.t_samples is not None

    def applied_control(self) -> tuple[np.ndarray, np.ndarray]:
        """``(instants [s], commands [rad/s^2])``: the control as applied, each command held
        from its instant to the next (``u_interpolation "previous"``; for ``"linear"``, the
        node values)."""
        if self.sampled:
            return np.asarray(self.t_samples, float), np.asarray(self.u_samples, float)
        return np.asarray(self.t, float), np.asarray(self.u, float)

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
        if self.sampled:
            for k in _SAMPLE_ARRAYS:
                if getattr(self, k) is not None:
                    d[k] = np.asarray(getattr(self, k), float).tolist()
            d["units"].update({k: v for k, v in SAMPLE_UNITS.items() if k in d or k == "u"})
        if self.a is not None:
            d["a"] = np.asarray(self.a, float).tolist()
            d["units"].update({k: v for k, v in A_UNITS.items() if k != "u_samples" or "u_samples" in d})
        if self.timing is not None:
            d["timing"] = jsonable(self.timing)
            d["units"]["timing"] = "s (wall time of one command() call: median, max; samples: calls measured)"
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
        if ("t_samples" in d) != ("u_samples" in d):
            raise ValueError("trajectory has one of t_samples, u_samples but not the other")
        if ("theta_samples" in d or "theta_dot_samples" in d) and "t_samples" not in d:
            raise ValueError("trajectory has states at sample instants but no t_samples")
        samples = {k: np.asarray(d[k], dtype=float) for k in _SAMPLE_ARRAYS if k in d}
        for k, v in samples.items():
            if v.shape != samples["t_samples"].shape:
                raise ValueError(f"trajectory: {k} has {v.size} values for {samples['t_samples'].size} sample instants")
        timing = d.get("timing")
        a = None
        if "a" in d:
            a = np.asarray(d["a"], dtype=float)
            if a.shape != arrays["t"].shape:
                raise ValueError(f"trajectory: a has {a.size} values for {arrays['t'].size} nodes")
        return cls(**arrays, cost=float(d["cost"]), cl_ref=float(d["cl_ref"]),
                   terminal_error=np.asarray(d["terminal_error"], float), meta=dict(d.get("meta", {})),
                   u_interpolation=kind, **samples, timing=None if timing is None else dict(timing), a=a)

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
                           "meta": jsonable(self.meta), "u_interpolation": self.u_interpolation,
                           **({} if self.timing is None else {"timing": jsonable(self.timing)})})
        arrays = {k: np.asarray(getattr(self, k), float) for k in ARRAY_FIELDS}
        arrays.update({k: np.asarray(getattr(self, k), float) for k in (*_SAMPLE_ARRAYS, "a")
                       if getattr(self, k) is not None})
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, header=np.array(head), **arrays)

    @classmethod
    def from_npz(cls, path: str | os.PathLike) -> "Trajectory":
        """Read a trajectory written by :meth:`to_npz`."""
        with np.load(path, allow_pickle=False) as z:
            head = json.loads(str(z["header"]))
            return cls.from_dict({**head, **{k: z[k] for k in (*ARRAY_FIELDS, *_SAMPLE_ARRAYS, "a") if k in z.files}})
