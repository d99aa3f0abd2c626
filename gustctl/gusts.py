"""Non-deforming transverse gust profiles and their chord-weighted averages.

A gust is a frozen pattern of vertical velocity that the wing flies through at
speed ``U``. With chordwise station ``x = b (1 - cos theta0)`` and gust
coordinate ``s = (U t - x) / W`` (docs/problem.md, Eq. 13)::

    u_z(theta0, t) = -V_max * shape(s)   for 0 <= s <= 1, else 0,   V_max = GR * U

so the leading edge meets the gust front at ``t = 0`` and the trailing edge leaves
it at ``t_exit = (c + W)/U``. The minus sign is the paper's: positive ``GR``
raises the effective angle of attack.

The plant needs only two chord-weighted averages, functions of time alone::

    G(t)     = (1/pi) int_0^pi u_z(theta0, t)       (1 - cos theta0) dtheta0   [m/s]
    G_dot(t) = (1/pi) int_0^pi du_z/dt(theta0, t)   (1 - cos theta0) dtheta0   [m/s^2]

The integrand is smooth between the chord stations where ``s`` crosses a
breakpoint of the shape (0, 1 and any interior kinks), so the integral is split
there and each piece is done by Gauss-Legendre quadrature: exact to round-off.

A new profile subclasses :class:`GustProfile` and implements ``shape``,
``shape_slope`` and (if it has interior kinks) ``interior_breakpoints``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, Sequence

import numpy as np

from .validation import check_range

__all__ = [
    "MAX_GUST_RATIO", "check_gust_ratio", "GustProfile", "SineSquaredGust", "TopHatGust", "TurbulentGust", "TabulatedGust",
    "NoGust", "GUSTS", "TURBULENCE", "make_gust", "parse_gust_spec", "gust_options", "gust_spec",
]


#: Times per block of the chord quadrature (memory: about 200 doubles per time per array).
_CHUNK = 4096

#: Largest gust ratio ``|GR| = |V_max| / U`` a user may give: a million times the flight speed is
#: beyond any gust, and beyond it the lift (``~ GR``) and the cost (``~ GR^2``) keep no digits of the flow.
MAX_GUST_RATIO = 1e6


def check_gust_ratio(name: str, value: Any) -> float:
    """A gust ratio given by a user (the command line, a study file): finite, ``|GR| <=``
    :data:`MAX_GUST_RATIO`. (:class:`GustProfile` itself takes any finite ratio, so that a run
    blown up on purpose can be asked for.)"""
    return check_range(name, value, ge=-MAX_GUST_RATIO, le=MAX_GUST_RATIO)


class GustProfile(ABC):
    """Base class of gust profiles.

    Parameters
    ----------
    gust_ratio : float
        ``GR = V_max / U`` [-]. Negative values give a downward gust, zero no gust (a user's value
        is checked by :func:`check_gust_ratio`).
    width : float
        Gust width ``W`` [m], > 0.

    Notes
    -----
    A subclass must provide

    1. ``shape(s)``: the dimensionless profile on ``0 <= s <= 1`` (vectorised; it is
       only called there). It must vanish at ``s = 0`` and ``s = 1`` so that the
       velocity field is continuous;
    2. ``shape_slope(s)``: ``d shape / ds`` (continuous, so that ``G_dot`` is);
    3. ``interior_breakpoints``: the ``s`` values in (0, 1) where shape or slope
       is not smooth (default: none);
    4. optionally ``oscillations``: about how many half-waves the shape has, used
       to choose the number of quadrature nodes.
    """

    name: str = "gust"
    oscillations: float = 1.0

    def __init__(self, gust_ratio: float, width: float) -> None:
        self.gust_ratio = check_range("gust_ratio", gust_ratio)
        self.width = check_range("gust_width", width, gt=0, unit="m")

    # ---- to implement -----------------------------------------------------
    @abstractmethod
    def shape(self, s: np.ndarray) -> np.ndarray:
        """Dimensionless gust shape on ``0 <= s <= 1``."""

    @abstractmethod
    def shape_slope(self, s: np.ndarray) -> np.ndarray:
        """``d shape / d s`` on ``0 <= s <= 1``."""

    @property
    def interior_breakpoints(self) -> Sequence[float]:
        """Values of ``s`` in (0, 1) where the shape is not smooth."""
        return ()

    # ---- provided ---------------------------------------------------------
    def settings(self) -> dict[str, Any]:
        """JSON-ready description of the gust (for trajectories' ``meta``)."""
        return {"profile": self.name, "gust_ratio": self.gust_ratio, "width_m": self.width}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.settings().items() if k != "profile")
        return f"{type(self).__name__}({args})"

    def velocity(self, x: np.ndarray, t: np.ndarray, speed: float) -> np.ndarray:
        """Vertical gust velocity ``u_z`` [m/s] at chord station ``x`` [m] and time ``t`` [s]."""
        s = (speed * np.asarray(t, float) - np.asarray(x, float)) / self.width
        inside = (s >= 0.0) & (s <= 1.0)
        sc = np.clip(s, 0.0, 1.0)
        return np.where(inside, -self.gust_ratio * speed * self.shape(sc), 0.0)

    def air_velocity(self, xi: np.ndarray, chord: float, speed: float) -> np.ndarray:
        """The frozen field ``u_z`` [m/s] at air position ``xi`` [m]: the gust front is at
        ``xi = 0`` and the leading edge at ``xi = U t`` (what an upstream probe measures).

        ``chord`` [m] is unused by a discrete profile (frozen turbulence needs it)."""
        xi = np.asarray(xi, float)
        return self.velocity(np.zeros_like(xi), xi / speed, speed)

    def velocity_rate(self, x: np.ndarray, t: np.ndarray, speed: float) -> np.ndarray:
        """``du_z/dt`` [m/s^2] at chord station ``x`` [m] and time ``t`` [s] (frozen gust)."""
        s = (speed * np.asarray(t, float) - np.asarray(x, float)) / self.width
        inside = (s >= 0.0) & (s <= 1.0)
        sc = np.clip(s, 0.0, 1.0)
        return np.where(inside, -self.gust_ratio * speed * self.shape_slope(sc) * speed / self.width, 0.0)

    def event_times(self, chord: float, speed: float) -> np.ndarray:
        """Times [s] when a breakpoint of the shape is at the leading or trailing edge.

        Between these instants ``G`` and ``G_dot`` are smooth functions of time
        (every kink of the integrand moves smoothly inside the chord); at them they
        are not (the chord measure is singular at the edges). A time grid with
        nodes at these instants keeps RK4 4th-order accurate.
        """
        s = np.array([0.0, *self.interior_breakpoints, 1.0])
        return np.unique(np.concatenate([s * self.width / speed, (s * self.width + chord) / speed]))

    def quadrature_nodes(self, chord: float) -> int:
        """Gauss-Legendre nodes per smooth piece: enough for round-off at this width."""
        waves = self.oscillations * chord / self.width
        return int(min(200, 24 + math.ceil(6.0 * waves)))

    def chord_averages(self, t: np.ndarray, chord: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """Chord-weighted averages ``G(t)`` [m/s] and ``G_dot(t)`` [m/s^2] (docs/problem.md, Eqs. 8-9).

        Parameters
        ----------
        t : array_like
            Times [s].
        chord, speed : float
            Chord ``c`` [m] and surge speed ``U`` [m/s].

        Returns
        -------
        G, G_dot : ndarray
            Same shape as ``t``.
        """
        t = np.asarray(t, dtype=float)
        shape = t.shape
        t = t.ravel()
        G, G_dot = np.zeros(t.size), np.zeros(t.size)
        if self.gust_ratio == 0.0:
            return G.reshape(shape), G_dot.reshape(shape)
        # The gust is on the chord only between the front reaching the leading edge and the tail
        # leaving the trailing edge; elsewhere both averages are exactly zero.
        on = np.flatnonzero((speed * t > 0.0) & (speed * t - self.width < chord))
        for i in range(0, on.size, _CHUNK):     # in blocks: the quadrature holds (times, pieces, nodes) arrays
            idx = on[i:i + _CHUNK]
            G[idx], G_dot[idx] = self._chord_averages(t[idx], chord, speed)
        return G.reshape(shape), G_dot.reshape(shape)

    def _chord_averages(self, t: np.ndarray, chord: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`chord_averages` of a 1-D array of times (one block)."""
        b = 0.5 * chord
        s_breaks = np.array([0.0, *self.interior_breakpoints, 1.0])
        # Chord stations where s crosses a breakpoint: x = U t - s_i W, inside (0, c).
        x_breaks = speed * t[:, None] - s_breaks[None, :] * self.width
        x_breaks = np.clip(x_breaks, 0.0, chord)
        theta_breaks = np.arccos(np.clip(1.0 - x_breaks / b, -1.0, 1.0))
        edges = np.concatenate([np.zeros((t.size, 1)), theta_breaks, np.full((t.size, 1), math.pi)], axis=1)
        edges.sort(axis=1)
        lo, hi = edges[:, :-1], edges[:, 1:]                     # (M, P) pieces
        n = self.quadrature_nodes(chord)
        nodes, weights = np.polynomial.legendre.leggauss(n)
        half = 0.5 * (hi - lo)
        th = (0.5 * (hi + lo))[..., None] + half[..., None] * nodes   # (M, P, n)
        w = half[..., None] * weights                                   # (M, P, n)
        x = b * (1.0 - np.cos(th))
        s = (speed * t[:, None, None] - x) / self.width
        # Each piece lies wholly inside or outside the gust; decide at its midpoint
        # so that round-off at an edge cannot flip a node.
        s_mid = (speed * t[:, None] - b * (1.0 - np.cos(0.5 * (lo + hi)))) / self.width
        inside = ((s_mid >= 0.0) & (s_mid <= 1.0) & (hi > lo))[..., None]
        sc = np.clip(s, 0.0, 1.0)
        weight = (1.0 - np.cos(th)) * w / math.pi
        vmax = self.gust_ratio * speed
        G = -vmax * np.sum(np.where(inside, self.shape(sc), 0.0) * weight, axis=(1, 2))
        G_dot = -vmax * (speed / self.width) * np.sum(
            np.where(inside, self.shape_slope(sc), 0.0) * weight, axis=(1, 2))
        return G, G_dot


class NoGust(GustProfile):
    """Uniform flow: ``u_z = 0`` everywhere."""

    name = "none"

    def __init__(self, gust_ratio: float = 0.0, width: float = 1.0) -> None:
        super().__init__(0.0, width)

    def shape(self, s):
        return np.zeros_like(s)

    def shape_slope(self, s):
        return np.zeros_like(s)

    def event_times(self, chord, speed):
        return np.empty(0)

    def settings(self):
        return {"profile": self.name, "gust_ratio": 0.0, "width_m": self.width}


class SineSquaredGust(GustProfile):
    """The paper's sine-squared gust, ``shape(s) = sin^2(pi s)`` (docs/problem.md, Eq. 13). The default."""

    name = "sine-squared"

    def shape(self, s):
        return np.sin(np.pi * s) ** 2

    def shape_slope(self, s):
        return np.pi * np.sin(2.0 * np.pi * s)


class TopHatGust(GustProfile):
    """A top-hat gust whose edges are smoothed by sine-squared ramps.

    ``shape`` rises from 0 to 1 over the first fraction ``edge`` of the width,
    stays at 1, and falls over the last ``edge``; the ramps are
    ``sin^2(pi s / (2 edge))``, so the velocity and its slope are continuous.

    Parameters
    ----------
    gust_ratio : float
    width : float
        Total width ``W`` [m], ramps included.
    edge : float, optional
        Ramp length as a fraction of ``W``, in (0, 0.5]. Default 0.1.
    """

    name = "top-hat"

    def __init__(self, gust_ratio: float, width: float, edge: float = 0.1) -> None:
        super().__init__(gust_ratio, width)
        self.edge = check_range("edge", edge, gt=0, le=0.5)
        self.oscillations = 0.5 / self.edge

    @property
    def interior_breakpoints(self):
        return tuple(sorted({self.edge, 1.0 - self.edge}))

    def shape(self, s):
        e = self.edge
        r = np.minimum(s, 1.0 - s) / e
        return np.where(r < 1.0, np.sin(0.5 * np.pi * np.minimum(r, 1.0)) ** 2, 1.0)

    def shape_slope(self, s):
        e = self.edge
        r = np.minimum(s, 1.0 - s) / e
        sign = np.where(s <= 0.5, 1.0, -1.0)
        return np.where(r < 1.0, sign * (0.5 * np.pi / e) * np.sin(np.pi * np.minimum(r, 1.0)), 0.0)

    def settings(self):
        return {**super().settings(), "edge": self.edge}


class TabulatedGust(GustProfile):
    """A gust from user arrays (e.g. a measured profile), interpolated by PCHIP.

    Parameters
    ----------
    position : array_like
        Gust coordinate ``s`` in [0, 1] (fraction of the width from the front),
        strictly increasing, starting at 0 and ending at 1.
    shape : array_like
        Profile values at ``position``, normalised so that ``u_z = -GR U shape``.
        Must be 0 at both ends (a jump at a gust edge has no finite ``G_dot``).
    gust_ratio : float
    width : float
        Gust width ``W`` [m].

    Notes
    -----
    The interpolant is the shape-preserving piecewise-cubic Hermite (PCHIP), which
    is C1, so ``G`` and ``G_dot`` are continuous; every knot is a breakpoint of the
    chord integral, so the averages are exact for the interpolant.
    """

    name = "tabulated"

    def __init__(self, position: Sequence[float], shape: Sequence[float], gust_ratio: float,
                 width: float) -> None:
        from scipy.interpolate import PchipInterpolator

        super().__init__(gust_ratio, width)
        s = np.asarray(position, dtype=float)
        f = np.asarray(shape, dtype=float)
        if s.ndim != 1 or f.shape != s.shape or s.size < 3:
            raise ValueError("position and shape must be 1-D arrays of equal length >= 3, "
                             f"got shapes {s.shape} and {f.shape}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(f))):
            raise ValueError("position and shape must be finite")
        if s[0] != 0.0 or s[-1] != 1.0 or np.any(np.diff(s) <= 0):
            raise ValueError("position must increase strictly from 0 to 1 (fraction of the gust width)")
        if abs(f[0]) > 1e-12 or abs(f[-1]) > 1e-12:
            raise ValueError(f"shape must be 0 at both gust edges, got {f[0]!r} and {f[-1]!r}")
        self.position = s
        self.values = f
        self._interp = PchipInterpolator(s, f)
        self._slope = self._interp.derivative()
        self.oscillations = 1.0

    @property
    def interior_breakpoints(self):
        return tuple(self.position[1:-1])

    def quadrature_nodes(self, chord: float) -> int:
        # Pieces are short (one knot interval each): a cubic in s is smooth in theta0.
        return int(min(64, 12 + math.ceil(2.0 * chord / self.width)))

    def shape(self, s):
        return self._interp(s)

    def shape_slope(self, s):
        return self._slope(s)

    def settings(self):
        return {**super().settings(), "position": self.position.tolist(), "shape": self.values.tolist()}


class TurbulentGust(GustProfile):
    """Frozen turbulence (:mod:`gustctl.turbulence`) on top of a discrete gust.

    ``u_z = u_z,base + w``: the discrete profile ``base`` with the case's gust ratio and width
    (``gust_ratio = 0`` for turbulence alone), plus a seeded von Karman or Dryden field. The
    width also fixes the time window (``t_exit = (c + W)/U``), as for any gust.

    Parameters
    ----------
    gust_ratio : float
        ``GR`` of the discrete gust [-].
    width : float
        Width ``W`` of the discrete gust [m], > 0.
    spectrum : {"von-karman", "dryden"}
    intensity : float
        ``sigma_w / U`` [-].
    length_scale : float
        Turbulence length scale ``L`` [chords].
    seed : int
        Seed of the realisation.
    cutoff : float
        Shortest resolved wavelength [chords].
    base : str
        Discrete profile under the turbulence (a name of :data:`GUSTS` without options).
    """

    name = "turbulence"

    def __init__(self, gust_ratio: float, width: float, *, spectrum: str = "von-karman",
                 intensity: float = 0.1, length_scale: float = 4.0, seed: int = 0, cutoff: float = 0.25,
                 base: str = "sine-squared") -> None:
        from .turbulence import FrozenTurbulence

        super().__init__(gust_ratio, width)
        if base not in GUSTS or GUSTS[base] is TurbulentGust or base in TURBULENCE:
            valid = [k for k, v in GUSTS.items() if k not in TURBULENCE]
            raise ValueError(f"base must be one of {', '.join(valid)}, got {base!r}")
        self.base = make_gust(base, gust_ratio, width)
        self.field = FrozenTurbulence(spectrum, intensity, length_scale, seed, cutoff)
        self.name = spectrum
        self.oscillations = self.base.oscillations

    def shape(self, s):
        return self.base.shape(s)

    def shape_slope(self, s):
        return self.base.shape_slope(s)

    @property
    def interior_breakpoints(self):
        return self.base.interior_breakpoints

    def event_times(self, chord, speed):
        return self.base.event_times(chord, speed)

    def chord_averages(self, t, chord, speed):
        G, G_dot = self.base.chord_averages(t, chord, speed)
        Gt, Gt_dot = self.field.chord_averages(t, chord, speed)
        return G + Gt, G_dot + Gt_dot

    def velocity(self, x, t, speed):
        raise NotImplementedError("TurbulentGust.velocity needs the chord; use "
                                  "gust.field.velocity(U t - x, chord, speed) plus gust.base.velocity")

    def air_velocity(self, xi, chord, speed):
        return self.base.air_velocity(xi, chord, speed) + self.field.velocity(xi, chord, speed)

    def settings(self):
        field = self.field.settings()
        return {**self.base.settings(), **field, "profile": self.name, "base": self.base.name}


GUSTS = {
    "sine-squared": SineSquaredGust,
    "top-hat": TopHatGust,
    "von-karman": TurbulentGust,
    "dryden": TurbulentGust,
    "none": NoGust,
}
#: Profiles that are frozen turbulence; the name is the spectrum.
TURBULENCE = ("von-karman", "dryden")

#: Why a profile name is not there (said when someone asks for it).
_REMOVED = {"1-cosine": "the 1-cosine gust is the sine-squared shape by identity "
                        "((1 - cos 2 pi s)/2 = sin^2 pi s): use sine-squared with W = 2 H"}


def gust_options(profile: str) -> dict[str, Any]:
    """The options a profile takes (name -> default), from its constructor's signature."""
    import inspect

    cls = GUSTS[profile]
    params = list(inspect.signature(cls.__init__).parameters.values())[3:]
    return {p.name: p.default for p in params
            if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and not (p.name == "spectrum")}


def parse_gust_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """Split ``"name:key=value,key=value"`` into the profile name and its options.

    Numbers are parsed as numbers, other values kept as text; unknown profiles and options get
    a ``ValueError`` listing the valid ones (``"top-hat:edge=0.3"``,
    ``"von-karman:intensity=0.1,length_scale=4,seed=3"``).
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"a gust is a profile name with optional options, e.g. top-hat:edge=0.3; got {spec!r}")
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    if name not in GUSTS:
        why = f" ({_REMOVED[name]})" if name in _REMOVED else ""
        raise ValueError(f"unknown gust profile {name!r}; valid: {', '.join(GUSTS)}{why}")
    valid = gust_options(name)
    options: dict[str, Any] = {}
    for item in filter(None, (part.strip() for part in rest.split(","))):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key or not value:
            raise ValueError(f"gust {name!r}: options are key=value, got {item!r}")
        if key not in valid:
            listed = ", ".join(valid) if valid else "none"
            raise ValueError(f"gust {name!r} has no option {key!r}; valid: {listed}")
        if key in options:
            raise ValueError(f"gust {name!r}: option {key!r} given twice")
        try:
            number = float(value)
        except ValueError:
            options[key] = value
        else:
            options[key] = int(number) if key == "seed" and number.is_integer() else number
    return name, options


def gust_spec(gust: GustProfile) -> str:
    """The ``name:key=value`` spec of a gust built by :func:`make_gust` (its options only)."""
    settings = gust.settings()
    options = gust_options(settings["profile"]) if settings["profile"] in GUSTS else {}
    names = {"length_scale": "length_scale_chords", "cutoff": "cutoff_chords"}
    parts = [f"{k}={settings[names.get(k, k)]:g}" if isinstance(settings[names.get(k, k)], float)
             else f"{k}={settings[names.get(k, k)]}" for k in options if names.get(k, k) in settings]
    return settings["profile"] + (":" + ",".join(parts) if parts else "")


def make_gust(profile: str = "sine-squared", gust_ratio: float = 1.25, width: float = 0.3,
              **options: Any) -> GustProfile:
    """Build a gust by profile name or spec.

    Parameters
    ----------
    profile : str
        A name of :data:`GUSTS` (``"sine-squared"``, ``"top-hat"``, ``"von-karman"``,
        ``"dryden"``, ``"none"``), optionally with options: ``"top-hat:edge=0.3"``,
        ``"von-karman:intensity=0.1,length_scale=4,seed=3"`` (see :func:`parse_gust_spec`).
    gust_ratio : float
        ``GR`` [-].
    width : float
        Gust width [m].
    **options
        More profile options (given twice, in the spec and here, is an error).
    """
    name, spec_options = parse_gust_spec(profile)
    twice = sorted(set(spec_options) & set(options))
    if twice:
        raise ValueError(f"gust {name!r}: option(s) {', '.join(twice)} given twice")
    unknown = sorted(set(options) - set(gust_options(name)))
    if unknown:
        valid = ", ".join(gust_options(name)) or "none"
        raise ValueError(f"gust {name!r} has no option {unknown[0]!r}; valid: {valid}")
    options = {**spec_options, **options}
    cls = GUSTS[name]
    if cls is NoGust:
        return NoGust(width=width)
    if cls is TurbulentGust:
        return TurbulentGust(gust_ratio, width, spectrum=name, **options)
    return cls(gust_ratio, width, **options)
