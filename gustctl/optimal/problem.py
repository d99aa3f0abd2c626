"""The optimal-control problem on the RK4 discretisation, and its exact derivatives.

The problem (``docs/problem.md``, Section IV and "The family of problems a bound
needs"; paper Eqs. 14, 24-27)::

    minimise  J(u) = 1/2 int_{t0}^{tf} (C_L - C_L,ref)^2 dt          [s]
    subject to the mGK dynamics, x(t0) = [theta_ref, 0, q_ref],
               lo <= psi = [theta(tf) - theta_ref, theta_dot(tf)] <= hi   (q(tf) free)
               and the constraints' rows: |u| <= u_max, a rate limit, a pitch envelope

is solved *on its discretisation*: the states follow the one RK4 integrator
:func:`~gustctl.simulation.rk4_run` and the cost is the one it integrates
alongside the states, so a solution reproduces its cost exactly in
:func:`~gustctl.simulation.simulate`. The control is a vector ``p`` of
:attr:`DiscreteProblem.n_controls` values, played in one of two ways:

``"linear"`` (the continuous-time yardstick)
    ``p`` holds the N + 1 node values, ``u`` is linear in between; the RK4
    midpoint stages see the mean of the two node values.
``"previous"`` (a sampled actuator)
    ``p[j]`` is held over sample ``j``, a run of grid steps (one step each when
    the problem is not sampled; see :func:`sampled_grid`).

Every derivative below is the exact derivative of that discrete map (chain rule
through the four RK4 stages, with the model's analytic Jacobians
:func:`~gustctl.plant.mgk_jacobian_entries` at all stages, in one compiled loop).

A structural fact used throughout: the pitch kinematics ``theta_dot' = u``,
``theta' = theta_dot`` are integrated exactly by RK4 with a held or linear
``u``, so ``psi``, the pitch and the pitch rate at every node are *affine* in ``p``:
every constraint of the problem (:mod:`gustctl.optimal.constraints`) is linear in the
decision variables, and a linearised constraint correction is achieved exactly.

The modules of :mod:`gustctl.optimal`: this one (the problem: discretisation, derivatives,
co-states), :mod:`~gustctl.optimal.constraints` (the rows and the active set),
:mod:`~gustctl.optimal.kkt` (the banded KKT linear algebra), :mod:`~gustctl.optimal.iterate`
(an evaluated iterate, the optimality test, the line search), :mod:`~gustctl.optimal.newton` and
:mod:`~gustctl.optimal.bryson_ho` (the iterations).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..plant import Plant, make_equations, make_jacobian_entries, mgk_equations, mgk_jacobian_entries
from ..simulation import (RK4Result, TimeGrid, code_hash, compile_on_first_call, held_step, jitable, rk4_run,
                          stage_accelerations)
from ..sensors import sample_instants
from ..validation import ceil_count, check_range
from .constraints import ControlBound, Rows, Terminal, stack_rows
from .kkt import KKTSystem
from .riccati import StageForm

__all__ = ["DiscreteProblem", "Terminal", "StepDerivatives", "sampled_grid", "DEFAULT_TOL"]

#: The paper's stopping tolerance for Alg. I (on |psi| and on I_JJ - I_psiJ I_psipsi^-1 I_psiJ).
DEFAULT_TOL = 5e-8

#: Most samples of a sampled optimum (:func:`sampled_grid`): its banded systems and active sets grow
#: with them, and beyond this a solve takes hours.
MAX_OPTIMUM_SAMPLES = 200_000

#: RK4 stage weights of the cost quadrature ``h/6 (e1^2 + 2 e2^2 + 2 e3^2 + e4^2) / 2``.
_STAGE_WEIGHTS = np.array([1.0, 2.0, 2.0, 1.0])


# ---------------------------------------------------------------------------
# Grids with nodes at the sample instants
# ---------------------------------------------------------------------------
def sampled_grid(plant: Plant, grid: TimeGrid, sample_rate: float) -> tuple[TimeGrid, np.ndarray]:
    """The grid with a node at every sample instant ``t0 + j T``, ``T = 1 / sample_rate``.

    Nodes of ``grid`` closer than a third of the local step to a sample instant are
    dropped (so that no step is much shorter than its neighbours); the RK4 steps
    between two instants are the plant's sub-steps within the sample.

    Returns
    -------
    grid : TimeGrid
    sample : ndarray of int, shape (N,)
        The sample each step belongs to (the last sample is cut at ``t_f``).
    """
    rate = check_range("sample_rate", sample_rate, gt=0)
    t = grid.t
    t0, tf = float(t[0]), float(t[-1])
    period = 1.0 / rate
    # The count checked as a float before it is cast (a rate of 1e30 Hz is refused, not cast).
    ceil_count((tf - t0) / period - 1e-9, MAX_OPTIMUM_SAMPLES,
               lambda: f"sample_rate {rate:g} Hz gives {(tf - t0) * rate:.6g} samples on the {tf - t0:.6g} s horizon; "
                       f"at most {MAX_OPTIMUM_SAMPLES} (use sample_rate <= {MAX_OPTIMUM_SAMPLES / (tf - t0):.6g} Hz)")
    instants = sample_instants(t0, tf, period)          # the closed loop's instants, exactly
    n_samples = instants.size
    step = np.interp(t, 0.5 * (t[:-1] + t[1:]), grid.dt)
    j = np.searchsorted(instants, t)
    nearest = np.minimum(np.abs(t - instants[np.clip(j, 0, n_samples - 1)]),
                         np.abs(t - instants[np.clip(j - 1, 0, n_samples - 1)]))
    keep = nearest >= step / 3.0
    keep[-1] = True
    nodes = np.unique(np.concatenate([t[keep], instants]))
    out = TimeGrid.from_nodes(plant, nodes)
    sample = np.searchsorted(instants, nodes[:-1] + 1e-9 * period, side="right") - 1
    return out, sample


# ---------------------------------------------------------------------------
# The derivative kernels
# ---------------------------------------------------------------------------
@compile_on_first_call
def _costate_recursion(A: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``lambda_N = 0``, ``lambda_k = g_k + A_k^T lambda_{k+1}``, shape (N + 1, nx)."""
    n, nx = A.shape[0], A.shape[1]
    lam = np.zeros((n + 1, nx))
    nxt = np.zeros(nx)
    for k in range(n - 1, -1, -1):
        a = A[k]
        for b in range(nx):
            v = g[k, b]
            for c in range(nx):
                v += a[c, b] * lam[k + 1, c]
            nxt[b] = v
        for b in range(nx):
            lam[k, b] = nxt[b]
    return lam


@compile_on_first_call
def _sensitivity_recursion(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``dx_0 = 0``, ``dx_{k+1} = A_k dx_k + b_k``: the states ``dx_0 .. dx_{N-1}``, shape (N, nx)."""
    n, nx = A.shape[0], A.shape[1]
    dx = np.zeros((n, nx))
    x = np.zeros(nx)
    nxt = np.zeros(nx)
    for k in range(n):
        for c in range(nx):
            dx[k, c] = x[c]
        a = A[k]
        for r in range(nx):
            v = b[k, r]
            for c in range(nx):
                v += a[r, c] * x[c]
            nxt[r] = v
        for c in range(nx):
            x[c] = nxt[c]
    return dx


def make_derivative_kernel(equations, entries, stamp: str):
    """The derivative kernel of :meth:`DiscreteProblem.derivatives`, to be compiled: ``equations``
    and ``entries`` are :func:`~gustctl.plant.make_equations` and
    :func:`~gustctl.plant.make_jacobian_entries` on NumPy, callable from compiled code
    (:func:`~gustctl.simulation.jitable`); ``stamp``, a hash of their code, is numba's cache key
    (see :func:`~gustctl.simulation.make_kernel`)."""

    def _step_derivatives(c, S, Su, G, G_dot, h, sqrt_w, sw, alpha, nx, cl_ref, A, B, r, Cx, Cu):
        stamp  # noqa: B018  (a closure cell: numba's cache key)
        n = S.shape[0]
        fx = np.zeros((3, 3))
        fu = np.zeros(3)
        clx = np.zeros(3)
        fx[0, 1] = 1.0
        fu[1] = 1.0
        Xs = np.zeros((4, 3, nx))    # d (theta, theta_dot, q)_i / d x_k at the stages
        Us = np.zeros((4, 2, 3))     # d (theta, theta_dot, q)_i / d p[j0], d p[j1]
        Kx = np.zeros((4, 3, nx))
        Ku = np.zeros((4, 2, 3))
        lag = nx == 4                # x_k = (theta, theta_dot, q, a): the stage accelerations follow a_k
        for k in range(n):
            hk = h[k]
            frac = (0.5 * hk, 0.5 * hk, hk)
            for a in range(3):
                for b in range(nx):
                    Xs[0, a, b] = 1.0 if a == b else 0.0
            Us[0] = 0.0
            for i in range(4):
                th, thd, q, u = S[k, i, 0], S[k, i, 1], S[k, i, 2], Su[k, i]
                f20, f21, fu2, cl0, cl1, cl2 = entries(c, th, thd, q, u, G[k, i], G_dot[k, i])
                cl = equations(c, th, thd, q, u, G[k, i], G_dot[k, i])[3]
                fx[2, 0], fx[2, 1], fx[2, 2], fu[2] = f20, f21, -c.inv_tau1, fu2
                clx[0], clx[1], clx[2] = cl0, cl1, cl2
                w = sqrt_w[k, i]
                r[k, i] = w * (cl - cl_ref)
                for b in range(nx):
                    Cx[k, i, b] = w * (clx[0] * Xs[i, 0, b] + clx[1] * Xs[i, 1, b] + clx[2] * Xs[i, 2, b])
                if lag:
                    Cx[k, i, 3] += w * c.D * alpha[k, i]
                for j in range(2):
                    Cu[k, j, i] = w * ((clx[0] * Us[i, j, 0] + clx[1] * Us[i, j, 1] + clx[2] * Us[i, j, 2])
                                       + sw[k, j, i] * c.D)
                for a in range(3):
                    for b in range(nx):
                        Kx[i, a, b] = fx[a, 0] * Xs[i, 0, b] + fx[a, 1] * Xs[i, 1, b] + fx[a, 2] * Xs[i, 2, b]
                    if lag:
                        Kx[i, a, 3] += fu[a] * alpha[k, i]
                    for j in range(2):
                        Ku[i, j, a] = ((fx[a, 0] * Us[i, j, 0] + fx[a, 1] * Us[i, j, 1] + fx[a, 2] * Us[i, j, 2])
                                       + sw[k, j, i] * fu[a])
                if i < 3:
                    f = frac[i]
                    for a in range(3):
                        for b in range(nx):
                            Xs[i + 1, a, b] = (1.0 if a == b else 0.0) + f * Kx[i, a, b]
                        for j in range(2):
                            Us[i + 1, j, a] = f * Ku[i, j, a]
            h6 = hk / 6.0
            for a in range(3):
                for b in range(nx):
                    A[k, a, b] = (1.0 if a == b else 0.0) + h6 * (Kx[0, a, b] + 2.0 * (Kx[1, a, b] + Kx[2, a, b])
                                                                  + Kx[3, a, b])
                for j in range(2):
                    B[k, j, a] = h6 * (Ku[0, j, a] + 2.0 * (Ku[1, j, a] + Ku[2, j, a]) + Ku[3, j, a])
            if lag:                  # a_{k+1}: the lag's exact response, the step's last stage value
                for b in range(3):
                    A[k, 3, b] = 0.0
                A[k, 3, 3] = alpha[k, 3]
                for j in range(2):
                    B[k, j, 3] = sw[k, j, 3]

    return _step_derivatives


_DERIVATIVE_KERNEL: list = []


def _derivative_kernel():
    """The derivative kernel compiled by numba on first use (cached, keyed like the RK4 kernel)."""
    if not _DERIVATIVE_KERNEL:
        from numba import njit

        stamp = code_hash(make_equations, make_jacobian_entries, make_derivative_kernel)
        kernel = make_derivative_kernel(jitable(mgk_equations), jitable(mgk_jacobian_entries), stamp)
        _DERIVATIVE_KERNEL.append(njit(cache=True)(kernel))
    return _DERIVATIVE_KERNEL[0]



@compile_on_first_call
def _row_adjoints(A: np.ndarray, B: np.ndarray, nodes: np.ndarray, cx: np.ndarray) -> np.ndarray:
    """``d (cx_r . x[nodes_r]) / d w``, shape (R, N + 1), for rows on the state at a node:
    ``mu = cx_r`` at the node, ``mu_k = A_k^T mu_{k+1}`` backwards, and step ``k`` adds
    ``B_k0 . mu_{k+1}`` to ``w_k`` and ``B_k1 . mu_{k+1}`` to ``w_{k+1}``."""
    n_rows, nx = cx.shape
    out = np.zeros((n_rows, A.shape[0] + 1))
    lam = np.zeros(nx)
    nxt = np.zeros(nx)
    for r in range(n_rows):
        for a in range(nx):
            lam[a] = cx[r, a]
        for k in range(nodes[r] - 1, -1, -1):
            s0 = 0.0
            s1 = 0.0
            for a in range(nx):
                s0 += B[k, 0, a] * lam[a]
                s1 += B[k, 1, a] * lam[a]
            out[r, k] += s0
            out[r, k + 1] += s1
            for b in range(nx):
                v = 0.0
                for a in range(nx):
                    v += A[k, a, b] * lam[a]
                nxt[b] = v
            for b in range(nx):
                lam[b] = nxt[b]
    return out


@compile_on_first_call
def _simple_rows(node, wstep, wc, control_of_step, simple, control, sign) -> None:
    """Rows on one control value and no state (a bound on it): ``simple``, that control
    (``control_of_step`` of the step the row reads; -1 for other rows) and the sign of its coefficient."""
    last = control_of_step.size - 1
    for r in range(node.size):
        used = 0
        m = -1
        for i in range(2):
            if wstep[r, i] >= 0 and wc[r, i] != 0.0:
                used += 1
                if m < 0:
                    m = i
        simple[r] = node[r] < 0 and used == 1
        if simple[r]:
            control[r] = control_of_step[min(wstep[r, m], last)]
            sign[r] = 1.0 if wc[r, m] > 0 else -1.0
        else:
            control[r] = -1
            sign[r] = 0.0


# ---------------------------------------------------------------------------
# The discrete problem
# ---------------------------------------------------------------------------
@dataclass
class StepDerivatives:
    """Exact derivatives of one RK4 step of the state and the cost, for all ``N`` steps.

    With ``x_{k+1} = F_k(x_k, p)`` the RK4 step and ``J = sum_k 1/2 |r_k|^2`` its cost
    quadrature, ``r_k = sqrt(h w_i / 6) (C_L(stage i) - C_L,ref)``, ``w = (1, 2, 2, 1)``.
    Step ``k`` depends on two controls, ``p[j0[k]]`` and ``p[j1[k]]`` (the two node
    values for ``"linear"``; the same sample twice, the second with zero weight, for
    ``"previous"``).

    Attributes
    ----------
    A : ndarray, shape (N, 3, 3)
        ``dF_k/dx_k``.
    B : ndarray, shape (N, 2, 3)
        ``dF_k/dp[j0[k]]``, ``dF_k/dp[j1[k]]``.
    r : ndarray, shape (N, 4)
        Stage residuals [s^0.5].
    Cx : ndarray, shape (N, 4, 3)
        ``dr_k/dx_k``.
    Cu : ndarray, shape (N, 2, 4)
        ``dr_k/dp[j0[k]]``, ``dr_k/dp[j1[k]]``.
    """

    A: np.ndarray
    B: np.ndarray
    r: np.ndarray
    Cx: np.ndarray
    Cu: np.ndarray



class DiscreteProblem:
    """The optimal-control problem on the RK4 discretisation of ``grid``.

    Parameters
    ----------
    plant : Plant
    grid : TimeGrid
    u_interpolation : {"linear", "previous"}
        How the control is played (module docstring).
    sample : array of int, shape (N,), optional
        For ``"previous"``: the sample of each step (:func:`sampled_grid`);
        default one sample per step.
    terminal : Terminal, optional
        Default :meth:`Terminal.fixed`.
    u_max : float, optional
        Actuator bound ``|u| <= u_max`` [rad/s^2]; default none. The same as a
        :class:`~gustctl.optimal.constraints.ControlBound` among ``constraints``.
    constraints : sequence of Constraint, optional
        Further constraints (:mod:`gustctl.optimal.constraints`: ``ControlBound``,
        ``RateLimit``, ``Envelope``, or any object with ``name`` and ``rows(problem)``).
    x0 : array of 3 (or, with a lag, 4) floats, optional
        Initial state ``[theta, theta_dot, q]`` [rad, rad/s, -] at ``grid.t[0]`` (and the applied
        acceleration ``a`` [rad/s^2], default 0); default the reference ``plant.reference_state``
        (Eq. 24). A receding-horizon controller starts each solve from its state estimate.
    actuator_tau : float, optional
        First-order actuator lag [s] between the control and the acceleration the wing feels,
        ``a' = (u - a) / actuator_tau`` (:class:`~gustctl.sensors.Actuator`); the state gains
        ``a`` as a fourth component (``nx = 4``), integrated exactly over each step
        (:func:`~gustctl.simulation.stage_accelerations`). Default none.

    Attributes
    ----------
    rows : Rows
        Every constraint row, the terminal set's first (:func:`~gustctl.optimal.constraints.stack_rows`).
    families : tuple of str
        The name of each constraint family, in the order of their rows.
    row_family : ndarray of int
        The family of each row (an index into ``families``).
    equality : ndarray of bool
        Rows with ``lo == hi`` (always held).
    kkt : KKTSystem
        The subproblems' banded KKT system (built on first use).
    """

    def __init__(self, plant: Plant, grid: TimeGrid, *, u_interpolation: str = "linear",
                 sample: np.ndarray | None = None, terminal: Terminal | None = None,
                 u_max: float | None = None, constraints: Sequence[Any] = (),
                 x0: np.ndarray | None = None, actuator_tau: float | None = None) -> None:
        if u_interpolation not in ("linear", "previous"):
            raise ValueError(f"u_interpolation must be 'linear' or 'previous', got {u_interpolation!r}")
        self.plant = plant
        self.grid = grid
        self.u_interpolation = u_interpolation
        self.terminal = Terminal.fixed() if terminal is None else terminal
        if not isinstance(self.terminal, Terminal):
            raise ValueError(f"terminal must be a Terminal, got {type(self.terminal).__name__}")
        self.actuator_tau = None if actuator_tau is None else check_range("actuator_tau", actuator_tau, gt=0,
                                                                           unit="s")
        self.inv_tau = 0.0 if actuator_tau is None else 1.0 / self.actuator_tau
        #: The state size: ``[theta, theta_dot, q]``, with a lag also the applied acceleration ``a``.
        self.nx = nx = 3 if actuator_tau is None else 4
        #: ``E``: the constrained components of the state (theta, theta_dot) (paper Sec. III).
        self.E = np.eye(2, nx)
        self.x0 = self._initial_state(plant.reference_state if x0 is None else x0)
        self.target = plant.terminal_target
        n = self.n = grid.n_steps
        self.dt = np.asarray(grid.dt, dtype=float)
        k = np.arange(n)
        if u_interpolation == "linear":
            if sample is not None:
                raise ValueError("sample is for u_interpolation='previous' only")
            self.j0, self.j1 = k, k + 1
            self.stage_w = np.array([[1.0, 0.5, 0.5, 0.0], [0.0, 0.5, 0.5, 1.0]])   # (input, stage)
            self.weight = 0.5 * (np.r_[self.dt, 0.0] + np.r_[0.0, self.dt])         # node quadrature [s]
        else:
            s = k if sample is None else np.asarray(sample, dtype=int)
            if s.shape != (n,) or s[0] != 0 or np.any(np.diff(s) < 0) or np.any(np.diff(s) > 1):
                raise ValueError("sample must number the steps' samples 0, 0, ..., 1, 1, ... consecutively")
            self.j0 = self.j1 = s
            self.stage_w = np.array([[1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
            self.weight = np.bincount(s, weights=self.dt)                          # sample lengths [s]
        self._stage_weights()
        self.lo = np.array(self.terminal.lo, dtype=float)
        self.hi = np.array(self.terminal.hi, dtype=float)
        self.constraints = self._collect(u_max, constraints)
        bound = [c for c in self.constraints if isinstance(c, ControlBound)]
        self.u_max = min(c.u_max for c in bound) if bound else None
        self._set_rows()
        self._G, self._G_dot = self._stage_gusts(grid)
        self._sqrt_w = np.sqrt(self.dt[:, None] * _STAGE_WEIGHTS / 6.0)   # (N, 4)
        self._influence: np.ndarray | None = None
        self._kkt = None
        self._stages = None
        self._cone_duals = None          # the optimality test's last projection duals (a warm start)
        self._runs: list[tuple[bytes, RK4Result]] = []

    def moved(self, grid: TimeGrid, x0: np.ndarray) -> "DiscreteProblem":
        """The same problem (its rows, stage structure and quadrature weights) on ``grid``, a grid of
        the same steps with other times and gust averages, from the initial state ``x0``: a
        receding-horizon controller's next window without rebuilding what does not change.

        Raises
        ------
        ValueError
            If ``grid``'s steps differ from this problem's (beyond round-off), or ``x0`` is not
            ``nx`` finite values.
        """
        dt = np.asarray(grid.dt, float)
        if dt.shape != self.dt.shape or float(np.max(np.abs(dt - self.dt), initial=0.0)) > 1e-9 * float(
                np.max(self.dt, initial=0.0)):
            raise ValueError("moved: the grid's steps differ from the problem's")
        x = self._initial_state(x0)
        out = copy.copy(self)
        out.grid, out.x0 = grid, x
        out._G, out._G_dot = self._stage_gusts(grid)
        out._runs, out._cone_duals, out._stages, out._kkt, out._influence = [], None, None, None, None
        return out

    def _initial_state(self, x0) -> np.ndarray:
        """``x0`` checked: ``nx`` finite values (three with a lag: ``a = 0`` appended)."""
        x = np.array(x0, dtype=float).ravel()
        if x.size == 3 and self.nx == 4:
            x = np.append(x, 0.0)
        if x.shape != (self.nx,) or not np.all(np.isfinite(x)):
            names = "[theta, theta_dot, q, a]" if self.nx == 4 else "[theta, theta_dot, q]"
            raise ValueError(f"x0 must be {self.nx} finite values {names}, got {x0!r}")
        return x

    @staticmethod
    def _stage_gusts(grid: TimeGrid) -> tuple[np.ndarray, np.ndarray]:
        """Gust averages at the four RK4 stages of every step (node, midpoint, midpoint, next node)."""
        return (np.column_stack([grid.G[:-1], grid.G_mid, grid.G_mid, grid.G[1:]]),
                np.column_stack([grid.G_dot[:-1], grid.G_dot_mid, grid.G_dot_mid, grid.G_dot[1:]]))

    def _stage_weights(self) -> None:
        """``sw`` (N, 2, 4): d (stage acceleration) / d (the step's two control inputs), and ``alpha``
        (N, 4): d (stage acceleration) / d a_k, at the four RK4 stages of every step.

        Without a lag the stages see the control itself (``stage_w``, ``alpha = 0``); with one the
        lag's exact response to a command linear from ``u0`` to ``u1`` over a step of length ``h``
        (:func:`~gustctl.simulation.stage_accelerations`): with ``e = exp(-h / (2 tau))``, the
        midpoint sees ``e a + (1 - e - c) u0 + c u1``, ``c = (h/2 - tau (1 - e)) / h``, and the end
        ``e^2 a + (tau (1 - e^2) / h - e^2) u0 + (1 - tau (1 - e^2) / h) u1``.
        """
        n = self.n
        sw = np.broadcast_to(self.stage_w, (n, 2, 4)).copy()
        alpha = np.zeros((n, 4))
        if self.inv_tau:
            tau, h = self.actuator_tau, self.dt
            one_e = -np.expm1(-0.5 * h / tau)                 # 1 - e
            e = 1.0 - one_e
            one_e2 = -np.expm1(-h / tau)                      # 1 - e^2
            alpha[:] = np.column_stack([np.ones(n), e, e, e * e])
            if self.u_interpolation == "previous":
                sw[:, 0] = np.column_stack([np.zeros(n), one_e, one_e, one_e2])
                sw[:, 1] = 0.0
            else:
                cm = (0.5 * h - tau * one_e) / h
                ce = tau * one_e2 / h
                sw[:, 0] = np.column_stack([np.zeros(n), one_e - cm, one_e - cm, ce - e * e])
                sw[:, 1] = np.column_stack([np.zeros(n), cm, cm, 1.0 - ce])
        self._sw, self._alpha = sw, alpha

    def _collect(self, u_max, constraints) -> tuple:
        """The terminal set, then the bound ``u_max``, then ``constraints``, each checked."""
        out: list = [self.terminal]
        if u_max is not None:
            out.append(ControlBound(u_max))
        for c in constraints:
            if c is None:
                continue
            if not (hasattr(c, "rows") and hasattr(c, "name")):
                raise ValueError(f"a constraint must have a name and rows(problem), got {type(c).__name__}")
            out.append(c)
        return tuple(out)

    def _set_rows(self) -> None:
        families: list[Rows] = []
        for c in self.constraints:
            fams = c.families(self) if hasattr(c, "families") else [c.rows(self)]
            families.extend(f for f in fams if f is not None and f.size)
        for f in families:
            if np.any((f.node == 0) | (f.node > self.n)):
                raise ValueError(f"constraint {f.name!r}: rows must act on nodes 1 .. {self.n} "
                                 "(the initial state is given)")
            if np.any(f.lo > f.hi):
                raise ValueError(f"constraint {f.name!r}: a row has lo > hi")
        if not families:            # a free end and nothing else: one row that never binds
            families = [Rows("none", "", np.array([-1]), np.zeros((1, self.nx)), np.array([[0, -1]]),
                             np.array([[1.0, 0.0]]), np.array([-np.inf]), np.array([np.inf]))]
        self.families = tuple(f.name for f in families)
        self.rows = stack_rows(families)
        self.row_family = np.concatenate([np.full(f.size, i) for i, f in enumerate(families)])
        self.equality = self.rows.lo == self.rows.hi
        # State rows test their activity to the solver's tolerance, control rows to round-off.
        self.state_row = self.rows.node >= 0
        # Bounds on one control value (|u| <= u_max, the first rate row): the optimality test
        # projects them out by dropping their control.
        R = self.rows
        self.simple_row = np.empty(R.size, np.bool_)
        self.simple_control = np.empty(R.size, np.int64)
        self.simple_sign = np.empty(R.size)
        j0 = np.arange(self.n + 1) if self.u_interpolation == "linear" else np.asarray(self.j0, np.int64)
        _simple_rows(np.asarray(R.node, np.int64), np.ascontiguousarray(R.wstep, dtype=np.int64),
                     np.ascontiguousarray(R.wc, dtype=float), j0, self.simple_row, self.simple_control,
                     self.simple_sign)

    @property
    def check_nodes(self) -> np.ndarray:
        """The nodes where state rows (the envelope) are checked: for a held control the first node
        of every sample after the first, and the last node (the sample instants and ``t_f``); for
        a piecewise-linear control every node after the first."""
        if self.u_interpolation == "linear":
            return np.arange(1, self.n + 1)
        return np.r_[np.flatnonzero(np.diff(self.j0) > 0) + 1, self.n]

    def family_index(self, name: str) -> int:
        """Index of the family ``name`` in :attr:`families` (-1 if the problem has none)."""
        return self.families.index(name) if name in self.families else -1

    @property
    def kkt(self):
        if self._kkt is None:
            self._kkt = KKTSystem(self)
        return self._kkt

    @property
    def stages(self):
        """The subproblems' stage-wise form (:class:`~gustctl.optimal.riccati.StageForm`, built on first use)."""
        if self._stages is None:
            self._stages = StageForm(self)
        return self._stages

    @property
    def n_controls(self) -> int:
        """Number of control values ``p`` (decision variables)."""
        return self.weight.size

    def expand(self, p: np.ndarray) -> np.ndarray:
        """The control as :func:`~gustctl.simulation.rk4_run` plays it (N + 1 nodes or N steps)."""
        return np.asarray(p, float) if self.u_interpolation == "linear" else np.asarray(p, float)[self.j0]

    def step_controls(self, p: np.ndarray) -> np.ndarray:
        """``w``: the control seen at the start of each step, N + 1 values (for a held control
        the last, a placeholder, is 0)."""
        p = np.asarray(p, float)
        return p if self.u_interpolation == "linear" else np.append(p[self.j0], 0.0)

    def clip(self, p: np.ndarray) -> np.ndarray:
        """``p`` clipped to the actuator bound (unchanged without one)."""
        return p if self.u_max is None else np.clip(p, -self.u_max, self.u_max)

    # ---- evaluation -----------------------------------------------------------
    def rollout(self, p: np.ndarray) -> RK4Result:
        """Forward state solve (Alg. I step 1) with the stage states kept.

        The last few controls' runs are remembered (the solvers and :func:`solve_optimal`
        ask again for the run of an iterate they have already simulated)."""
        key = np.asarray(p, dtype=float).tobytes()
        for k, run in self._runs:
            if k == key:
                return run
        run = rk4_run(self.plant, self.grid, self.x0[:3], u_steps=self.expand(p), store_stages=True,
                      u_interpolation=self.u_interpolation, actuator_tau=self.actuator_tau,
                      a0=float(self.x0[3]) if self.nx == 4 else 0.0)
        self._runs = [(key, run), *self._runs[:2]]
        return run

    def states(self, run: RK4Result) -> np.ndarray:
        """The problem's state at every node, shape (N + 1, nx): ``run.x``, with a lag and the
        applied acceleration ``run.a`` as a fourth column."""
        return run.x if self.nx == 3 else np.column_stack([run.x, run.a])

    def psi(self, run: RK4Result) -> np.ndarray:
        """``[theta_N - theta_ref, theta_dot_N]`` [rad, rad/s] (Eq. 27)."""
        return run.x[-1, :2] - self.target

    def row_values(self, p: np.ndarray, run: RK4Result) -> np.ndarray:
        """Every constraint row's value at the control ``p`` and its run."""
        return self.rows.values(self.states(run), self.step_controls(p))

    def violation(self, values: np.ndarray) -> np.ndarray:
        """Distance of each row's value to its bounds (in the row's unit)."""
        return np.maximum(0.0, np.maximum(values - self.rows.hi, self.rows.lo - values))

    def terminal_violation(self, psi: np.ndarray) -> np.ndarray:
        """Distance of ``psi`` to the terminal set, per component [rad, rad/s]."""
        return np.maximum(0.0, np.maximum(psi - self.hi, self.lo - psi))

    def derivatives(self, run: RK4Result) -> StepDerivatives:
        """Exact step Jacobians and cost residual Jacobians, vectorised over all steps.

        Chain rule through the RK4 stages ``x1 = x``, ``x2 = x + h/2 k1``,
        ``x3 = x + h/2 k2``, ``x4 = x + h k3`` with ``k_i = f(x_i, u_i, t_i)`` and
        ``du_i/dp = stage_w[:, i]``; the model derivatives at the ``4 N`` stage points
        are :func:`~gustctl.plant.mgk_jacobian_entries`. Compiled (:func:`_derivative_kernel`).
        """
        return self._derivatives_at(run.stages, run.stage_u)

    def curvature(self, run: RK4Result, d: StepDerivatives, lam: np.ndarray, *, convex: bool = False) -> np.ndarray:
        """The second-order term the Gauss-Newton Hessian leaves out, per step, shape (N, nx + 2, nx + 2).

        For step ``k``, with ``z = (x_k, u_k0, u_k1)`` (the state and the step's two control
        inputs), the Hessian of the Lagrangian ``1/2 |r_k(z)|^2 + lambda_{k+1} . F_k(z)`` is
        ``Cr^T Cr + Q_k``; ``Q_k = d/dz (Cr(z)^T r_k + dF_k(z)^T lambda_{k+1})`` at fixed ``r_k``,
        ``lambda_{k+1}``, by central differences of the exact step Jacobians (steps re-integrated from
        the perturbed ``z``, all steps at once). Large where the lift error is large (a binding
        envelope), where Gauss-Newton alone converges only linearly. ``convex=True`` keeps each
        ``Q_k``'s non-negative eigenvalues only (a convex subproblem whatever the term; but it is
        the negative curvature that Gauss-Newton misses where the envelope binds).
        """
        n, nx = self.n, self.nx
        c = self.plant.coefficients
        x = self.states(run)[:-1]
        u0 = run.u[:-1]                  # the command over each step (from its start: held or linear)
        u1 = run.u[1:] if self.u_interpolation == "linear" else u0
        G, Gd = self._G, self._G_dot
        Q = np.zeros((n, nx + 2, nx + 2))
        held = self.u_interpolation == "previous"
        step = held_step(np)
        for a in range(nx + 2):
            if held and a == nx + 1:
                continue                          # a held step has one input
            scale = np.maximum(1.0, np.abs(x[:, a])) if a < nx else np.maximum(1.0, np.abs(u0 if a == nx else u1))
            eps = 1e-5 * scale
            cols = []
            for sign in (1.0, -1.0):
                xs = [x[:, b] + (sign * eps if b == a else 0.0) for b in range(nx)]
                v0 = u0 + (sign * eps if a == nx else 0.0)
                v1 = (v0 if held else u1 + (sign * eps if a == nx + 1 else 0.0))
                s0, sm, s1 = stage_accelerations(v0, v1, xs[3] if nx == 4 else 0.0, self.dt, self.inv_tau)
                *_, stages, _ = step(c, 0.0, self.dt, *xs[:3], (s0, sm, s1), self.dt, G[:, 0], Gd[:, 0], G[:, 1],
                                     Gd[:, 1], G[:, 3], Gd[:, 3], self.plant.cl_ref)
                S = np.stack([np.stack(st, axis=-1) for st in stages], axis=1)      # (N, 4, 3)
                SU = np.stack([s0, sm, sm, s1], axis=1)
                dd = self._derivatives_at(S, SU)
                cols.append(self._stage_gradient(dd, d.r, lam))
            Q[:, :, a] = (cols[0] - cols[1]) / (2.0 * eps[:, None])
        Q = 0.5 * (Q + np.swapaxes(Q, 1, 2))
        if not convex:
            return Q
        lam_q, V = np.linalg.eigh(Q)
        return np.einsum("kab,kb,kcb->kac", V, np.maximum(lam_q, 0.0), V)

    def _stage_gradient(self, d: StepDerivatives, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """``Cr^T r + dF^T lambda_{k+1}`` per step, shape (N, nx + 2), at fixed ``r`` and ``lambda``."""
        lam1 = lam[1:]
        gx = np.einsum("kia,ki->ka", d.Cx, r) + np.einsum("kab,ka->kb", d.A, lam1)
        gu = np.einsum("kji,ki->kj", d.Cu, r) + np.einsum("kja,ka->kj", d.B, lam1)
        return np.concatenate([gx, gu], axis=1)

    def _derivatives_at(self, stages: np.ndarray, stage_u: np.ndarray) -> StepDerivatives:
        n, nx = self.n, self.nx
        A, B = np.empty((n, nx, nx)), np.empty((n, 2, nx))
        r, Cx, Cu = np.empty((n, 4)), np.empty((n, 4, nx)), np.empty((n, 2, 4))
        _derivative_kernel()(self.plant.coefficients, np.ascontiguousarray(stages, dtype=float),
                             np.ascontiguousarray(stage_u, dtype=float), self._G, self._G_dot, self.dt,
                             self._sqrt_w, self._sw, self._alpha, nx, self.plant.cl_ref, A, B, r, Cx, Cu)
        return StepDerivatives(A, B, r, Cx, Cu)

    def to_controls(self, per_input: np.ndarray) -> np.ndarray:
        """Sum per-step values for the two inputs of each step, shape (N, 2), onto ``p``."""
        m = self.n_controls
        return (np.bincount(self.j0, weights=per_input[:, 0], minlength=m)
                + np.bincount(self.j1, weights=per_input[:, 1], minlength=m))

    def step_to_controls(self, per_step: np.ndarray) -> np.ndarray:
        """Values per step control ``w`` (..., N + 1) summed onto ``p`` (..., n_controls)."""
        if self.u_interpolation == "linear":
            return per_step
        out = np.zeros(per_step.shape[:-1] + (self.n_controls,))
        np.add.at(out, (..., self.j0), per_step[..., :-1])
        return out

    # ---- co-states ------------------------------------------------------------
    def costates(self, d: StepDerivatives) -> tuple[np.ndarray, np.ndarray]:
        """Discrete co-states and the exact gradient ``dJ/dp`` (Alg. I step 2).

        ``lambda_N = 0`` (the paper's ``lambda(t_f) = 0``), ``lambda_k = dJ_k/dx_k +
        A_k^T lambda_{k+1}`` (the discrete Eq. 17), and ``dJ/dp`` collects
        ``dJ_k/dp + B_k^T lambda_{k+1}`` (the discrete ``H_u dt``) over the steps.

        Returns
        -------
        lam : ndarray, shape (N + 1, 3)
        grad : ndarray, shape (n_controls,)
            ``dJ/dp`` [s^3/rad].
        """
        lam = _costate_recursion(d.A, np.einsum("ki,kij->kj", d.r, d.Cx))
        per_input = np.einsum("kji,ki->kj", d.Cu, d.r) + np.einsum("kja,ka->kj", d.B, lam[1:])
        return lam, self.to_controls(per_input)

    def influence(self, d: StepDerivatives) -> np.ndarray:
        """``dpsi/dp``, shape (n_controls, 2), from the influence equation (20).

        ``R_N = E^T``, ``R_k = A_k^T R_{k+1}``. The theta and theta_dot rows of ``A_k``
        are the exact double-integrator rows ``[[1, h_k, 0], [0, 1, 0]]``, so ``R_k``
        is ``[[1, 0], [t_f - t_k, 1], [0, 0]]`` at every iterate: ``theta_N`` gains
        ``(t_f - t_{k+1})`` per unit of ``theta_dot_{k+1}``. Computed once and cached.
        """
        if self._influence is None and self.nx == 4:      # with a lag: the adjoint of E x_N
            gw = _row_adjoints(d.A, d.B, np.full(2, self.n, np.int64), np.ascontiguousarray(self.E))
            self._influence = self.step_to_controls(gw).T
        if self._influence is None:
            lever = (self.grid.t[-1] - self.grid.t[1:])[:, None]         # t_f - t_{k+1}
            d_theta = d.B[:, :, 0] + lever * d.B[:, :, 1]
            d_omega = d.B[:, :, 1]
            self._influence = np.column_stack([self.to_controls(d_theta), self.to_controls(d_omega)])
        return self._influence

    def row_gradients(self, d: StepDerivatives, rows: np.ndarray) -> np.ndarray:
        """``d row_i / d p`` for the rows ``rows`` (indices), shape (len(rows), n_controls)."""
        R = self.rows
        rows = np.asarray(rows, int)
        on_x = rows[R.node[rows] >= 0]
        gw = np.zeros((rows.size, self.n + 1))
        if on_x.size:
            gx = _row_adjoints(d.A, d.B, R.node[on_x].astype(np.int64), np.ascontiguousarray(R.cx[on_x]))
            gw[R.node[rows] >= 0] = gx
        for m in range(2):
            step = R.wstep[rows, m]
            used = step >= 0
            gw[np.flatnonzero(used), step[used]] += R.wc[rows[used], m]
        return self.step_to_controls(gw)

    def linear_response(self, d: StepDerivatives, dp: np.ndarray) -> np.ndarray:
        """Residual change ``(dr/dp) dp`` of the linearised discrete map, shape (N, 4)."""
        v = np.column_stack([dp[self.j0], dp[self.j1]])          # (N, 2)
        dx = _sensitivity_recursion(d.A, np.einsum("kja,kj->ka", d.B, v))
        return np.einsum("kia,ka->ki", d.Cx, dx) + np.einsum("kji,kj->ki", d.Cu, v)
