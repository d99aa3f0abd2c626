"""The constraints of the discrete optimal-control problem, stated as linear rows.

Every constraint of the problem is a family of rows (:class:`Rows`)

    lo_i <= c_i . x[node_i] + sum_m d_im w[step_im] <= hi_i

on the decision variables of the stage-wise problem: the state ``x`` at a grid node and the
control ``w`` seen at the start of a step (``w[k]`` is ``p[k]``, the node value, for a piecewise
linear control; the value of the sample step ``k`` belongs to, for a held one). A row touches at
most one node and two steps, so the KKT system of a Gauss-Newton step keeps its band
(:mod:`gustctl.optimal.kkt`). The constraint objects below are what a user states; each makes
its rows for a given :class:`~gustctl.optimal.problem.DiscreteProblem` (:meth:`rows`):

:class:`Terminal`
    The terminal set ``lo <= [theta(tf) - theta_ref, theta_dot(tf)] <= hi`` (paper Eq. 27 and
    its family: fixed, a tolerance box, a target, free).
:class:`ControlBound`
    The actuator bound ``|u| <= u_max`` [rad/s^2] on every control value.
:class:`RateLimit`
    ``|u_j - u_(j-1)| <= u_rate_max T_j`` [rad/s^3] between successive controls (``u_(-1) = 0``;
    ``T_j`` the sample period, or the step for a piecewise-linear control, where it bounds the
    slope).
:class:`Envelope`
    The pitch envelope held at every node: ``|theta - theta_ref| <= theta_max`` [rad] and
    ``|theta_dot| <= theta_dot_max`` [rad/s].

All of them act on the pitch kinematics ``theta'' = u``, which RK4 integrates as a linear map
of the controls, so every row is *affine* in ``p``: a linearised step meets the rows it holds
exactly, and the problem's feasible set is a polyhedron.

:class:`ActiveSet` says which rows a subproblem holds at a bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, Sequence

import numpy as np

from ..validation import check_range

if TYPE_CHECKING:                                  # pragma: no cover
    from .problem import DiscreteProblem

__all__ = ["Rows", "Constraint", "Terminal", "ControlBound", "RateLimit", "Envelope", "ActiveSet",
           "stack_rows", "THETA", "THETA_DOT"]

#: State components of the pitch kinematics.
THETA, THETA_DOT = 0, 1


@dataclass(frozen=True)
class Rows:
    """A family of linear rows ``lo <= cx . x[node] + sum_m wc[:, m] w[wstep[:, m]] <= hi``.

    Attributes
    ----------
    name : str
        What the rows are (``"terminal"``, ``"u_max"``, ``"u_rate_max"``, ``"theta_max"``,
        ``"theta_dot_max"``); the name of the constraint in messages and results.
    unit : str
        Unit of the row values and bounds.
    node : ndarray of int, shape (R,)
        Grid node of the state term, ``-1`` for none.
    cx : ndarray, shape (R, nx)
        State coefficients.
    wstep : ndarray of int, shape (R, 2)
        Steps whose control ``w`` the row reads (``-1``: unused slot).
    wc : ndarray, shape (R, 2)
        Their coefficients.
    lo, hi : ndarray, shape (R,)
        Bounds (``-inf``/``inf`` for a one-sided row; ``lo == hi`` an equality).
    """

    name: str
    unit: str
    node: np.ndarray
    cx: np.ndarray
    wstep: np.ndarray
    wc: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def size(self) -> int:
        return int(self.node.size)

    def values(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Row values at the states ``x`` (N + 1, nx) and step controls ``w`` (N + 1,)."""
        v = np.einsum("rj,rj->r", self.cx, x[np.maximum(self.node, 0)]) * (self.node >= 0)
        used = self.wstep >= 0
        return v + np.sum(np.where(used, self.wc * w[np.maximum(self.wstep, 0)], 0.0), axis=1)


def _rows(name: str, unit: str, nx: int, node=None, cx=None, wstep=None, wc=None, lo=None, hi=None) -> Rows:
    """A :class:`Rows` with defaults for the parts a family does not use."""
    size = len(lo)
    node = np.full(size, -1, int) if node is None else np.asarray(node, int)
    cx = np.zeros((size, nx)) if cx is None else np.asarray(cx, float)
    wstep = np.full((size, 2), -1, int) if wstep is None else np.asarray(wstep, int).reshape(size, 2)
    wc = np.zeros((size, 2)) if wc is None else np.asarray(wc, float).reshape(size, 2)
    return Rows(name, unit, node, cx, wstep, wc, np.asarray(lo, float), np.asarray(hi, float))


def stack_rows(families: Sequence[Rows]) -> Rows:
    """All rows of the families in one :class:`Rows` (named ``"all"``)."""
    if not families:
        raise ValueError("no rows to stack")
    cat = lambda attr: np.concatenate([getattr(f, attr) for f in families])  # noqa: E731
    return Rows("all", "", cat("node"), cat("cx"), cat("wstep"), cat("wc"), cat("lo"), cat("hi"))


class Constraint(Protocol):
    """What the problem takes as a constraint: an object that makes its rows.

    ``name`` names it in messages; :meth:`rows` returns its :class:`Rows` for a problem (its grid,
    its control representation and its state size ``problem.nx``), or ``None`` when it holds no
    row there (a free terminal state).
    """

    name: str

    def rows(self, problem: "DiscreteProblem") -> Rows | None: ...


def _control_steps(problem: "DiscreteProblem") -> np.ndarray:
    """The step whose ``w`` is each control value ``p[j]``: the node for a piecewise-linear
    control, the first step of its sample for a held one."""
    if problem.u_interpolation == "linear":
        return np.arange(problem.n + 1)
    return np.flatnonzero(np.concatenate(([True], problem.j0[1:] != problem.j0[:-1])))


# ---------------------------------------------------------------------------
# Terminal conditions
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Terminal:
    """The terminal set ``lo <= psi <= hi``, ``psi = [theta(tf) - theta_ref, theta_dot(tf)]`` [rad, rad/s].

    Build one with :meth:`fixed` (the paper's ``psi = 0``), :meth:`tolerance`
    (a box), :meth:`target` (``psi = [d_theta, omega]``) or :meth:`free`.
    """

    kind: str
    lo: tuple[float, float]
    hi: tuple[float, float]

    name = "terminal"

    @classmethod
    def fixed(cls) -> "Terminal":
        """``theta(tf) = theta_ref``, ``theta_dot(tf) = 0`` (paper Eq. 27)."""
        return cls("fixed", (0.0, 0.0), (0.0, 0.0))

    @classmethod
    def free(cls) -> "Terminal":
        """No terminal condition."""
        return cls("free", (-math.inf, -math.inf), (math.inf, math.inf))

    @classmethod
    def tolerance(cls, eps_theta: float, eps_omega: float | None = None) -> "Terminal":
        """``|theta(tf) - theta_ref| <= eps_theta`` [rad], ``|theta_dot(tf)| <= eps_omega`` [rad/s]
        (``eps_omega=None``: ``theta_dot(tf)`` free)."""
        e0 = check_range("eps_theta", eps_theta, ge=0)
        e1 = math.inf if eps_omega is None else check_range("eps_omega", eps_omega, ge=0)
        return cls("tolerance", (-e0, -e1), (e0, e1))

    @classmethod
    def target(cls, d_theta: float, omega: float) -> "Terminal":
        """``theta(tf) - theta_ref = d_theta`` [rad], ``theta_dot(tf) = omega`` [rad/s]."""
        d = check_range("d_theta", d_theta)
        w = check_range("omega", omega)
        return cls("target", (d, w), (d, w))

    @property
    def is_fixed(self) -> bool:
        return self.lo == (0.0, 0.0) and self.hi == (0.0, 0.0)

    @property
    def is_free(self) -> bool:
        return all(math.isinf(v) for v in (*self.lo, *self.hi))

    def settings(self) -> dict[str, Any]:
        """JSON-ready description (infinite bounds as ``None``)."""
        fin = lambda v: [None if math.isinf(x) else x for x in v]  # noqa: E731
        return {"kind": self.kind, "lo": fin(self.lo), "hi": fin(self.hi)}

    def rows(self, problem: "DiscreteProblem") -> Rows | None:
        """One row per bounded component, at the last node (``[theta, theta_dot]`` absolute)."""
        keep = [i for i in (THETA, THETA_DOT) if not (math.isinf(self.lo[i]) and math.isinf(self.hi[i]))]
        if not keep:
            return None
        cx = np.zeros((len(keep), problem.nx))
        cx[np.arange(len(keep)), keep] = 1.0
        target = problem.target
        return _rows("terminal", "rad, rad/s", problem.nx, node=[problem.n] * len(keep), cx=cx,
                     lo=[target[i] + self.lo[i] for i in keep], hi=[target[i] + self.hi[i] for i in keep])


# ---------------------------------------------------------------------------
# The actuator: bound and rate
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ControlBound:
    """``|u| <= u_max`` [rad/s^2] on every control value (the actuator bound), > 0."""

    u_max: float
    name = "u_max"

    def __post_init__(self) -> None:
        object.__setattr__(self, "u_max", check_range("u_max", self.u_max, gt=0, unit="rad/s^2"))

    def rows(self, problem: "DiscreteProblem") -> Rows:
        steps = _control_steps(problem)
        if problem.u_interpolation == "previous":
            steps = steps[steps < problem.n]
        m = steps.size
        return _rows("u_max", "rad/s^2", problem.nx, wstep=np.column_stack([steps, np.full(m, -1)]),
                     wc=np.column_stack([np.ones(m), np.zeros(m)]), lo=np.full(m, -self.u_max),
                     hi=np.full(m, self.u_max))


@dataclass(frozen=True)
class RateLimit:
    """``|u_j - u_(j-1)| <= u_rate_max T_j`` between successive controls, ``u_(-1) = u_prev``.

    ``u_rate_max`` [rad/s^3], > 0. For a held control ``T_j`` is the length of sample ``j - 1``
    (the period; the first sample's own length for ``j = 0``); for a piecewise-linear control the
    row bounds the slope on each step, ``|u_(k+1) - u_k| <= u_rate_max h_k`` (and
    ``|u_0 - u_prev| <= u_rate_max h_0``). ``u_prev`` [rad/s^2] is the command applied before the
    problem's first (0: the wing at rest; a receding-horizon solve gives the last one applied).
    """

    u_rate_max: float
    u_prev: float = 0.0
    name = "u_rate_max"

    def __post_init__(self) -> None:
        object.__setattr__(self, "u_rate_max", check_range("u_rate_max", self.u_rate_max, gt=0, unit="rad/s^3"))
        object.__setattr__(self, "u_prev", check_range("u_prev", self.u_prev, unit="rad/s^2"))

    def rows(self, problem: "DiscreteProblem") -> Rows:
        first = _control_steps(problem)
        if problem.u_interpolation == "previous":
            first = first[first < problem.n]
            period = problem.weight                          # sample lengths [s]
            length = np.r_[period[0], period[:-1]]           # T_j: the sample that precedes control j
            prev = np.r_[-1, first[1:] - 1]                  # the last step of the previous sample
        else:
            length = np.r_[problem.dt[0], problem.dt]
            prev = np.r_[-1, first[:-1]]
        m = first.size
        wc = np.column_stack([np.ones(m), np.where(prev >= 0, -1.0, 0.0)])
        bound = self.u_rate_max * length
        shift = np.zeros(m)
        shift[0] = self.u_prev
        return _rows("u_rate_max", "rad/s^2", problem.nx, wstep=np.column_stack([first, prev]), wc=wc,
                     lo=shift - bound, hi=shift + bound)


# ---------------------------------------------------------------------------
# The pitch envelope
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Envelope:
    """The pitch envelope, held at the problem's check points (its sample instants and ``t_f``).

    For a held control the rows are at the sample instants after the first and at ``t_f``
    (where the sensors read the wing): between two instants the held command makes the pitch
    rate linear in time, so its bound holds at all times, and the pitch a parabola, which can
    pass its bound by at most ``|u| T^2 / 8`` at a turning point (1.5e-6 rad at 500 Hz with
    ``|u| = 3 rad/s^2``). One row per sample also keeps the rows independent along an arc where
    the envelope binds (each sample adds one control and one row). For a piecewise-linear
    control the rows are at every node after the first.

    Parameters
    ----------
    theta_max : float, optional
        ``|theta - theta_ref| <= theta_max`` [rad], > 0; ``None``: no bound on the pitch.
    theta_dot_max : float, optional
        ``|theta_dot| <= theta_dot_max`` [rad/s], > 0; ``None``: no bound on the pitch rate.
    """

    theta_max: float | None = None
    theta_dot_max: float | None = None
    name = "envelope"

    def __post_init__(self) -> None:
        for key, unit in (("theta_max", "rad"), ("theta_dot_max", "rad/s")):
            v = getattr(self, key)
            if v is not None:
                object.__setattr__(self, key, check_range(key, v, gt=0, unit=unit))

    @property
    def is_empty(self) -> bool:
        return self.theta_max is None and self.theta_dot_max is None

    def settings(self) -> dict[str, Any]:
        return {"theta_max": self.theta_max, "theta_dot_max": self.theta_dot_max}

    def families(self, problem: "DiscreteProblem") -> list[Rows]:
        """One family per bounded component (``theta_max``, ``theta_dot_max``), a row at each of
        :attr:`~gustctl.optimal.problem.DiscreteProblem.check_nodes` (the last left out where the
        terminal set bounds that component at least as tightly: the two rows would be one)."""
        out = []
        term = problem.terminal
        for comp, limit, name, unit, centre in ((THETA, self.theta_max, "theta_max", "rad",
                                                 problem.plant.params.theta_ref),
                                                (THETA_DOT, self.theta_dot_max, "theta_dot_max", "rad/s", 0.0)):
            if limit is None:
                continue
            nodes = problem.check_nodes
            if max(abs(term.lo[comp]), abs(term.hi[comp])) <= limit:
                nodes = nodes[nodes < problem.n]
            cx = np.zeros((nodes.size, problem.nx))
            cx[:, comp] = 1.0
            out.append(_rows(name, unit, problem.nx, node=nodes, cx=cx, lo=np.full(nodes.size, centre - limit),
                             hi=np.full(nodes.size, centre + limit)))
        return out

    def rows(self, problem: "DiscreteProblem") -> Rows | None:
        fams = self.families(problem)
        return stack_rows(fams) if fams else None


# ---------------------------------------------------------------------------
# Which rows are held
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ActiveSet:
    """Which rows a subproblem holds at a bound: ``+1`` upper, ``-1`` lower, ``0`` free.

    ``state`` has one entry per row of the problem's constraints (in the order of
    ``problem.rows``); equality rows are always held and carry ``+1``.
    """

    state: np.ndarray = field(repr=False)
    #: The interior point's last slacks and multipliers (scaled), when it found this set: a warm
    #: start for the next subproblem's interior point (:mod:`gustctl.optimal.qp`).
    duals: tuple | None = field(default=None, repr=False)

    @classmethod
    def empty(cls, problem: "DiscreteProblem") -> "ActiveSet":
        """Only the equalities held."""
        return cls(np.where(problem.equality, 1, 0).astype(np.int8))

    @classmethod
    def at(cls, problem: "DiscreteProblem", values: np.ndarray, rel: float = 1e-12) -> "ActiveSet":
        """The rows whose ``values`` lie on a bound (within ``rel`` of its magnitude): a warm start
        from a point, e.g. a shifted plan."""
        lo, hi = problem.rows.lo, problem.rows.hi
        up = values >= hi - rel * np.abs(hi)
        down = values <= lo + rel * np.abs(lo)
        s = np.where(up, 1, np.where(down, -1, 0))
        return cls(np.where(problem.equality, 1, s).astype(np.int8))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ActiveSet) and np.array_equal(self.state, other.state)

    def __hash__(self) -> int:
        return hash(self.state.tobytes())

    @property
    def held(self) -> np.ndarray:
        """Indices of the rows held."""
        return np.flatnonzero(self.state)

    def count(self, problem: "DiscreteProblem", name: str) -> int:
        """Inequality rows of the family ``name`` held."""
        sel = (problem.row_family == problem.family_index(name)) & ~problem.equality
        return int(np.count_nonzero(self.state[sel]))

    def bounds(self, problem: "DiscreteProblem", values: np.ndarray) -> np.ndarray:
        """The bound each held row is held at (0 for free rows)."""
        lo, hi = problem.rows.lo, problem.rows.hi
        s = self.state
        return np.where(problem.equality, lo, np.where(s > 0, hi, np.where(s < 0, lo, 0.0)))

    def update(self, new_values: np.ndarray, mult: np.ndarray, problem: "DiscreteProblem") -> "ActiveSet":
        """One primal-dual active-set step (Hintermueller, Ito & Kunisch 2002).

        A held row whose multiplier has the wrong sign (``mult`` in the convention ``grad +
        rows^T mult = 0``: >= 0 at an upper bound, <= 0 at a lower one) is released; a free row
        that ``new_values`` (the rows after the step) violate is held at the bound it crosses.
        """
        lo, hi = problem.rows.lo, problem.rows.hi
        s = self.state.astype(int)
        keep = np.where(s > 0, mult >= 0, mult <= 0) & (s != 0)
        s = np.where(keep, s, 0)
        over = new_values > hi + 1e-12 * np.abs(hi) + 1e-15
        under = new_values < lo - 1e-12 * np.abs(lo) - 1e-15
        s = np.where(s == 0, np.where(over, 1, np.where(under, -1, 0)), s)
        return ActiveSet(np.where(problem.equality, 1, s).astype(np.int8))
