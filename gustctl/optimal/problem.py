"""The optimal-control problem on the RK4 discretisation, and its exact derivatives.

The problem (``docs/problem.md``, Section IV and "The family of problems a bound
needs"; paper Eqs. 14, 24-27)::

    minimise  J(u) = 1/2 int_{t0}^{tf} (C_L - C_L,ref)^2 dt          [s]
    subject to the mGK dynamics, x(t0) = [theta_ref, 0, q_ref],
               lo <= psi = [theta(tf) - theta_ref, theta_dot(tf)] <= hi   (q(tf) free)
               |u(t)| <= u_max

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
``u``, so ``psi`` is *affine* in ``p``: every constraint of the problem is linear
in the decision variables, the influence co-states ``R`` of Eq. (20) are the same
at every iterate, and a linearised constraint correction is achieved exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..plant import Plant, in_namespace, mgk_equations, mgk_jacobian_entries
from ..simulation import RK4Result, TimeGrid, code_hash, compile_on_first_call, rk4_run
from ..sensors import sample_instants
from ..validation import check_range

__all__ = ["DiscreteProblem", "Terminal", "ActiveSet", "StepDerivatives", "Iterate", "evaluate", "backtrack",
           "converged", "record", "sampled_grid", "DEFAULT_TOL"]

#: The paper's stopping tolerance for Alg. I (on |psi| and on I_JJ - I_psiJ I_psipsi^-1 I_psiJ).
DEFAULT_TOL = 5e-8

#: RK4 stage weights of the cost quadrature ``h/6 (e1^2 + 2 e2^2 + 2 e3^2 + e4^2) / 2``.
_STAGE_WEIGHTS = np.array([1.0, 2.0, 2.0, 1.0])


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

    def settings(self) -> dict[str, Any]:
        """JSON-ready description (infinite bounds as ``None``)."""
        fin = lambda v: [None if math.isinf(x) else x for x in v]  # noqa: E731
        return {"kind": self.kind, "lo": fin(self.lo), "hi": fin(self.hi)}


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
    n_samples = int(math.ceil((tf - t0) / period - 1e-9))
    if n_samples > 200_000:
        raise ValueError(f"sample_rate {rate:g} Hz gives {n_samples} samples on the horizon; at most 200000")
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
# The discrete problem
# ---------------------------------------------------------------------------
@compile_on_first_call
def _costate_recursion(A: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``lambda_N = 0``, ``lambda_k = g_k + A_k^T lambda_{k+1}``, shape (N + 1, 3)."""
    n = A.shape[0]
    lam = np.zeros((n + 1, 3))
    l0 = l1 = l2 = 0.0
    for k in range(n - 1, -1, -1):
        a = A[k]
        l0, l1, l2 = (g[k, 0] + a[0, 0] * l0 + a[1, 0] * l1 + a[2, 0] * l2,
                      g[k, 1] + a[0, 1] * l0 + a[1, 1] * l1 + a[2, 1] * l2,
                      g[k, 2] + a[0, 2] * l0 + a[1, 2] * l1 + a[2, 2] * l2)
        lam[k, 0], lam[k, 1], lam[k, 2] = l0, l1, l2
    return lam


@compile_on_first_call
def _sensitivity_recursion(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``dx_0 = 0``, ``dx_{k+1} = A_k dx_k + b_k``: the states ``dx_0 .. dx_{N-1}``, shape (N, 3)."""
    n = A.shape[0]
    dx = np.zeros((n, 3))
    x0 = x1 = x2 = 0.0
    for k in range(n):
        dx[k, 0], dx[k, 1], dx[k, 2] = x0, x1, x2
        a = A[k]
        x0, x1, x2 = (a[0, 0] * x0 + a[0, 1] * x1 + a[0, 2] * x2 + b[k, 0],
                      a[1, 0] * x0 + a[1, 1] * x1 + a[1, 2] * x2 + b[k, 1],
                      a[2, 0] * x0 + a[2, 1] * x1 + a[2, 2] * x2 + b[k, 2])
    return dx


def _derivatives_keyed(code_hash: str):
    """The derivative kernel of :meth:`DiscreteProblem.derivatives`, a closure over ``code_hash``
    (numba's cache key, see :func:`~gustctl.simulation._kernel`); ``_entries`` and ``_equations``
    are the compiled :func:`~gustctl.plant.mgk_jacobian_entries` and :func:`~gustctl.plant.mgk_equations`."""

    def _step_derivatives(c, S, Su, G, G_dot, h, sqrt_w, sw, cl_ref, A, B, r, Cx, Cu):
        code_hash  # noqa: B018  (a closure cell: numba's cache key)
        n = S.shape[0]
        fx = np.zeros((3, 3))
        fu = np.zeros(3)
        clx = np.zeros(3)
        fx[0, 1] = 1.0
        fu[1] = 1.0
        Xs = np.zeros((4, 3, 3))     # d x_i / d x_k at the stages
        Us = np.zeros((4, 2, 3))     # d x_i / d p[j0], d p[j1]
        Kx = np.zeros((4, 3, 3))
        Ku = np.zeros((4, 2, 3))
        for k in range(n):
            hk = h[k]
            frac = (0.5 * hk, 0.5 * hk, hk)
            for a in range(3):
                for b in range(3):
                    Xs[0, a, b] = 1.0 if a == b else 0.0
            Us[0] = 0.0
            for i in range(4):
                th, thd, q, u = S[k, i, 0], S[k, i, 1], S[k, i, 2], Su[k, i]
                f20, f21, fu2, cl0, cl1, cl2 = _entries(c, th, thd, q, u, G[k, i], G_dot[k, i])
                cl = _equations(c, th, thd, q, u, G[k, i], G_dot[k, i])[3]
                fx[2, 0], fx[2, 1], fx[2, 2], fu[2] = f20, f21, -c.inv_tau1, fu2
                clx[0], clx[1], clx[2] = cl0, cl1, cl2
                w = sqrt_w[k, i]
                r[k, i] = w * (cl - cl_ref)
                for b in range(3):
                    Cx[k, i, b] = w * (clx[0] * Xs[i, 0, b] + clx[1] * Xs[i, 1, b] + clx[2] * Xs[i, 2, b])
                for j in range(2):
                    Cu[k, j, i] = w * ((clx[0] * Us[i, j, 0] + clx[1] * Us[i, j, 1] + clx[2] * Us[i, j, 2])
                                       + sw[j, i] * c.D)
                for a in range(3):
                    for b in range(3):
                        Kx[i, a, b] = fx[a, 0] * Xs[i, 0, b] + fx[a, 1] * Xs[i, 1, b] + fx[a, 2] * Xs[i, 2, b]
                    for j in range(2):
                        Ku[i, j, a] = ((fx[a, 0] * Us[i, j, 0] + fx[a, 1] * Us[i, j, 1] + fx[a, 2] * Us[i, j, 2])
                                       + sw[j, i] * fu[a])
                if i < 3:
                    f = frac[i]
                    for a in range(3):
                        for b in range(3):
                            Xs[i + 1, a, b] = (1.0 if a == b else 0.0) + f * Kx[i, a, b]
                        for j in range(2):
                            Us[i + 1, j, a] = f * Ku[i, j, a]
            h6 = hk / 6.0
            for a in range(3):
                for b in range(3):
                    A[k, a, b] = (1.0 if a == b else 0.0) + h6 * (Kx[0, a, b] + 2.0 * (Kx[1, a, b] + Kx[2, a, b])
                                                                  + Kx[3, a, b])
                for j in range(2):
                    B[k, j, a] = h6 * (Ku[0, j, a] + 2.0 * (Ku[1, j, a] + Ku[2, j, a]) + Ku[3, j, a])

    return _step_derivatives


_DERIVATIVE_KERNEL: list = []


def _derivative_kernel():
    """The derivative kernel compiled by numba on first use (cached, keyed like the RK4 kernel)."""
    if not _DERIVATIVE_KERNEL:
        from numba import njit

        equations = njit(in_namespace(mgk_equations, np))
        entries = njit(in_namespace(mgk_jacobian_entries, np, mgk_equations=equations))
        kernel = in_namespace(_derivatives_keyed(code_hash(mgk_equations, mgk_jacobian_entries)), np,
                              _entries=entries, _equations=equations)
        _DERIVATIVE_KERNEL.append(njit(cache=True)(kernel))
    return _DERIVATIVE_KERNEL[0]


@compile_on_first_call
def _scatter_add(index: np.ndarray, values: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[index] += values`` with repeated indices summed in order (``np.bincount``, without its
    pass over the mostly empty band storage)."""
    for i in range(index.size):
        out[index[i]] += values[i]
    return out


@compile_on_first_call
def _band_solve(ab: np.ndarray, kl: int, ku: int, b: np.ndarray) -> int:
    """LAPACK ``gbsv`` in place: LU with partial pivoting of the band matrix ``ab`` (``gbsv`` storage,
    ``kl`` spare rows on top), then ``b`` overwritten by the solution. Returns ``info`` (``j > 0``:
    the pivot ``U[j-1, j-1]`` is exactly zero, ``b`` not solved).

    The unblocked algorithm LAPACK itself uses for a band this narrow (``dgbtf2``, ``dgbtrs``),
    compiled: the ~8 N columns cost four small BLAS calls each in LAPACK."""
    m = ab.shape[1]
    kv = kl + ku
    ipiv = np.empty(m, np.int64)
    rows = np.empty(kl + 1, np.int64)
    ju = 0
    info = 0
    for j in range(m):
        if j + kv < m:
            for i in range(kl):
                ab[i, j + kv] = 0.0                 # fill-in space of a later column
        km = min(kl, m - 1 - j)
        jp = 0
        best = abs(ab[kv, j])
        for i in range(1, km + 1):
            v = abs(ab[kv + i, j])
            if v > best:
                best = v
                jp = i
        ipiv[j] = j + jp
        if ab[kv + jp, j] != 0.0:
            ju = max(ju, min(j + ku + jp, m - 1))
            if jp != 0:
                for c in range(j, ju + 1):
                    t = ab[kv + jp + j - c, c]
                    ab[kv + jp + j - c, c] = ab[kv + j - c, c]
                    ab[kv + j - c, c] = t
            if km > 0:
                rp = 1.0 / ab[kv, j]
                nnz = 0                              # the KKT band is itself sparse: skip zero multipliers
                for i in range(1, km + 1):
                    ab[kv + i, j] *= rp
                    if ab[kv + i, j] != 0.0:
                        rows[nnz] = i
                        nnz += 1
                for c in range(j + 1, ju + 1):
                    t = ab[kv + j - c, c]
                    if t != 0.0:
                        for r in range(nnz):
                            i = rows[r]
                            ab[kv + i + j - c, c] -= ab[kv + i, j] * t
        elif info == 0:
            info = j + 1
    if info > 0:
        return info
    for j in range(m - 1):                          # L y = P b
        lm = min(kl, m - 1 - j)
        p = ipiv[j]
        if p != j:
            t = b[p]
            b[p] = b[j]
            b[j] = t
        t = b[j]
        for i in range(1, lm + 1):
            b[j + i] -= ab[kv + i, j] * t
    for j in range(m - 1, -1, -1):                  # U x = y
        if b[j] != 0.0:
            b[j] /= ab[kv, j]
            t = b[j]
            for i in range(max(0, j - kv), j):
                b[i] -= t * ab[kv + i - j, j]
    return 0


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
        Actuator bound ``|u| <= u_max`` [rad/s^2]; default none.
    x0 : array of 3 floats, optional
        Initial state ``[theta, theta_dot, q]`` [rad, rad/s, -] at ``grid.t[0]``; default
        the reference ``plant.reference_state`` (Eq. 24). A receding-horizon controller starts
        each solve from its state estimate.
    """

    #: ``E``: the constrained components of the state (theta, theta_dot) (paper Sec. III).
    E = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

    def __init__(self, plant: Plant, grid: TimeGrid, *, u_interpolation: str = "linear",
                 sample: np.ndarray | None = None, terminal: Terminal | None = None,
                 u_max: float | None = None, x0: np.ndarray | None = None) -> None:
        if u_interpolation not in ("linear", "previous"):
            raise ValueError(f"u_interpolation must be 'linear' or 'previous', got {u_interpolation!r}")
        self.plant = plant
        self.grid = grid
        self.u_interpolation = u_interpolation
        self.terminal = Terminal.fixed() if terminal is None else terminal
        self.u_max = None if u_max is None else check_range("u_max", u_max, gt=0)
        self.x0 = plant.reference_state if x0 is None else np.array(x0, dtype=float).reshape(3)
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
        self.lo = np.array(self.terminal.lo, dtype=float)
        self.hi = np.array(self.terminal.hi, dtype=float)
        # Gust averages at the four stages of every step: nodes, midpoint, midpoint, next node.
        self._G = np.column_stack([grid.G[:-1], grid.G_mid, grid.G_mid, grid.G[1:]])
        self._G_dot = np.column_stack([grid.G_dot[:-1], grid.G_dot_mid, grid.G_dot_mid, grid.G_dot[1:]])
        self._sqrt_w = np.sqrt(self.dt[:, None] * _STAGE_WEIGHTS / 6.0)   # (N, 4)
        self._influence: np.ndarray | None = None
        self._kkt: _KKTPattern | None = None
        self._runs: list[tuple[bytes, RK4Result]] = []

    @property
    def n_controls(self) -> int:
        """Number of control values ``p`` (decision variables)."""
        return self.weight.size

    def expand(self, p: np.ndarray) -> np.ndarray:
        """The control as :func:`~gustctl.simulation.rk4_run` plays it (N + 1 nodes or N steps)."""
        return np.asarray(p, float) if self.u_interpolation == "linear" else np.asarray(p, float)[self.j0]

    # ---- evaluation -----------------------------------------------------------
    def rollout(self, p: np.ndarray) -> RK4Result:
        """Forward state solve (Alg. I step 1) with the stage states kept.

        The last few controls' runs are remembered (the solvers and :func:`solve_optimal`
        ask again for the run of an iterate they have already simulated)."""
        key = np.asarray(p, dtype=float).tobytes()
        for k, run in self._runs:
            if k == key:
                return run
        run = rk4_run(self.plant, self.grid, self.x0, u_steps=self.expand(p), store_stages=True,
                      u_interpolation=self.u_interpolation)
        self._runs = [(key, run), *self._runs[:2]]
        return run

    def psi(self, run: RK4Result) -> np.ndarray:
        """``[theta_N - theta_ref, theta_dot_N]`` [rad, rad/s] (Eq. 27)."""
        return self.E @ run.x[-1] - self.target

    def violation(self, psi: np.ndarray) -> np.ndarray:
        """Distance of ``psi`` to the terminal set, per component [rad, rad/s]."""
        return np.maximum(0.0, np.maximum(psi - self.hi, self.lo - psi))

    def derivatives(self, run: RK4Result) -> StepDerivatives:
        """Exact step Jacobians and cost residual Jacobians, vectorised over all steps.

        Chain rule through the RK4 stages ``x1 = x``, ``x2 = x + h/2 k1``,
        ``x3 = x + h/2 k2``, ``x4 = x + h k3`` with ``k_i = f(x_i, u_i, t_i)`` and
        ``du_i/dp = stage_w[:, i]``; the model derivatives at the ``4 N`` stage points
        are :func:`~gustctl.plant.mgk_jacobian_entries`. Compiled (:func:`_derivative_kernel`).
        """
        n = self.n
        A, B = np.empty((n, 3, 3)), np.empty((n, 2, 3))
        r, Cx, Cu = np.empty((n, 4)), np.empty((n, 4, 3)), np.empty((n, 2, 4))
        _derivative_kernel()(self.plant.coefficients, np.ascontiguousarray(run.stages, dtype=float),
                             np.ascontiguousarray(run.stage_u, dtype=float), self._G, self._G_dot, self.dt,
                             self._sqrt_w, self.stage_w, self.plant.cl_ref, A, B, r, Cx, Cu)
        return StepDerivatives(A, B, r, Cx, Cu)

    def to_controls(self, per_input: np.ndarray) -> np.ndarray:
        """Sum per-step values for the two inputs of each step, shape (N, 2), onto ``p``."""
        m = self.n_controls
        return (np.bincount(self.j0, weights=per_input[:, 0], minlength=m)
                + np.bincount(self.j1, weights=per_input[:, 1], minlength=m))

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
        if self._influence is None:
            lever = (self.grid.t[-1] - self.grid.t[1:])[:, None]         # t_f - t_{k+1}
            d_theta = d.B[:, :, 0] + lever * d.B[:, :, 1]
            d_omega = d.B[:, :, 1]
            self._influence = np.column_stack([self.to_controls(d_theta), self.to_controls(d_omega)])
        return self._influence

    def linear_response(self, d: StepDerivatives, dp: np.ndarray) -> np.ndarray:
        """Residual change ``(dr/dp) dp`` of the linearised discrete map, shape (N, 4)."""
        v = np.column_stack([dp[self.j0], dp[self.j1]])          # (N, 2)
        dx = _sensitivity_recursion(d.A, np.einsum("kja,kj->ka", d.B, v))
        return np.einsum("kia,ka->ki", d.Cx, dx) + np.einsum("kji,kj->ki", d.Cu, v)

    # ---- first-order optimality -------------------------------------------------
    def stopping_values(self, p: np.ndarray, grad: np.ndarray, psi_u: np.ndarray, psi: np.ndarray,
                        tol: float = DEFAULT_TOL) -> dict[str, float]:
        """First-order optimality of ``p``: the paper's stopping quantities, with bounds.

        With ``H_u = (dJ/dp) / w`` and ``R^T f_u = (dpsi/dp) / w`` (``w``: the
        control's quadrature weight, the step for a held control; discrete co-states
        divided by it are the continuous ones), the paper's
        ``I_JJ - I_psiJ I_psipsi^-1 I_psiJ = int (H_u + nu^T R^T f_u)^2 dt`` is the
        squared norm [s^5/rad^2] of the gradient projected on the constraints'
        tangent space. Here the projection is on the *active* constraints: the
        terminal components on their bound (within ``tol``) and the controls on
        ``+-u_max``; ``nu`` are least-squares multipliers over the free controls,
        and a constraint whose multiplier has the wrong sign is released (its
        gradient then counts), so a zero value is the KKT conditions, complementarity
        included.

        Returns
        -------
        dict
            ``psi_norm`` (distance to the terminal set) [rad, rad/s],
            ``projected_gradient`` [s^5/rad^2], ``active_bounds`` (controls on the bound).
        """
        viol = self.violation(psi)
        w = self.weight
        on_bound = np.zeros(p.size) if self.u_max is None else \
            np.where(p >= self.u_max * (1 - 1e-12), 1.0, np.where(p <= -self.u_max * (1 - 1e-12), -1.0, 0.0))
        term = np.where(psi >= self.hi - tol, 1.0, 0.0) + np.where(psi <= self.lo + tol, -1.0, 0.0)
        equality = self.lo == self.hi
        for _ in range(4):
            free = on_bound == 0
            act = np.flatnonzero((term != 0) | equality)
            nu = np.zeros(2)
            if act.size:
                Gf = psi_u[free][:, act] / np.sqrt(w[free])[:, None]
                nu[act] = np.linalg.lstsq(Gf, -grad[free] / np.sqrt(w[free]), rcond=None)[0]
            resid = grad + psi_u @ nu                        # = -(bound multipliers) where on a bound
            wrong_bound = (on_bound != 0) & (on_bound * resid > 0)        # multiplier -resid must have sign on_bound
            wrong_term = (~equality) & (term != 0) & (term * nu < 0)
            if not wrong_bound.any() and not wrong_term.any():
                break
            on_bound[wrong_bound] = 0.0
            term[wrong_term] = 0.0
        free = on_bound == 0
        return {"psi_norm": float(np.linalg.norm(viol)),
                "projected_gradient": float(np.sum(resid[free] ** 2 / w[free])),
                "active_bounds": int(np.count_nonzero(on_bound))}

    # ---- the Gauss-Newton / SQP subproblem ---------------------------------------
    def gauss_newton_step(self, d: StepDerivatives, p: np.ndarray, psi: np.ndarray, mu: float,
                          active: "ActiveSet") -> tuple[np.ndarray, np.ndarray, "ActiveSet", float]:
        """Solve the linear-quadratic subproblem of one Gauss-Newton SQP step, inequalities included.

        ::

            minimise   sum_k 1/2 |r_k + Cx_k dx_k + Cu_k dp|^2 + mu w dp^2 / 2
            subject to dx_{k+1} = A_k dx_k + B_k dp,  dx_0 = 0,
                       lo <= psi + E dx_N <= hi,  |p + dp| <= u_max

        by a primal-dual active-set method (Hintermueller, Ito & Kunisch 2002): solve
        the equality problem with the active constraints held at their bounds, then
        activate the violated inactive ones and release the active ones with a
        wrong-signed multiplier, until the set repeats (usually 1-3 solves, starting
        from the previous step's set). Each solve is one LU of the banded KKT system
        (:class:`_KKTPattern`), ``O(N)``. The method converges for diagonally dominant
        Hessians but can cycle on this ill-conditioned one when many bounds change at
        once; every 5 passes without settling the Levenberg weight ``mu`` is raised
        tenfold (a shorter, still descending step), which makes it settle.

        Returns
        -------
        dp : ndarray
            Control step [rad/s^2].
        nu : ndarray, shape (2,)
            Terminal multipliers.
        active : ActiveSet
            The final active set (if it has not settled after 40 passes, the last pass's
            step is clipped to the bounds and the line search takes it from there).
        mu : float
            The Levenberg weight used.
        """
        pat = self._kkt if self._kkt is not None else _KKTPattern(self)
        self._kkt = pat
        vals, rhs = pat.values(self, d, mu)
        for passes in range(1, 41):
            sol = pat.solve(vals, rhs, active, p, psi, self)
            dw = sol[pat.iw[:-1] if self.u_interpolation == "previous" else pat.iw]
            dp = dw if self.u_interpolation == "linear" else dw[pat.rep]
            nu = sol[pat.inu]
            mult = pat.bound_multipliers(vals, rhs, sol, active)
            new = active.update(p + dp, psi + sol[pat.ix_end], nu, mult, self)
            if new == active:
                break
            active = new
            if passes % 5 == 0:
                mu *= 10.0
                vals, rhs = pat.values(self, d, mu)
        if self.u_max is not None:
            dp = np.clip(p + dp, -self.u_max, self.u_max) - p
        return dp, nu, active, mu


@dataclass(frozen=True)
class ActiveSet:
    """Which inequalities a subproblem holds at a bound: ``+1`` upper, ``-1`` lower, ``0`` free.

    ``bounds`` per control (``u_max``), ``term`` per terminal component (equalities
    ``lo == hi`` are always held).
    """

    bounds: tuple
    term: tuple

    @classmethod
    def empty(cls, problem: DiscreteProblem) -> "ActiveSet":
        return cls(tuple([0] * problem.n_controls), (0, 0))

    def update(self, p_new, psi_new, nu, mult, problem: DiscreteProblem) -> "ActiveSet":
        """One primal-dual active-set update (the multipliers' sign convention: ``grad + mult = 0``)."""
        b = np.array(self.bounds)
        if problem.u_max is not None:
            um = problem.u_max * (1 + 1e-12)
            keep = np.where(b > 0, mult >= 0, mult <= 0) & (b != 0)
            b = np.where(keep, b, 0)
            b = np.where((b == 0) & (p_new > um), 1, np.where((b == 0) & (p_new < -um), -1, b))
        t = np.array(self.term)
        for i in range(2):
            if problem.lo[i] == problem.hi[i]:
                continue
            if t[i] != 0 and t[i] * nu[i] < 0:
                t[i] = 0
            elif t[i] == 0 and psi_new[i] > problem.hi[i] * (1 + 1e-12) + 1e-15:
                t[i] = 1
            elif t[i] == 0 and psi_new[i] < problem.lo[i] * (1 + 1e-12) - 1e-15:
                t[i] = -1
        return ActiveSet(tuple(b.astype(int).tolist()), tuple(t.astype(int).tolist()))


class _KKTPattern:
    """The banded KKT matrix of the subproblem: sparsity pattern (built once) and per-iterate values.

    Kept in stage-wise form (``x`` not eliminated), variables ordered step by step
    ``[w_k, t_k, lambda_{k+1}, dx_{k+1}]`` then ``w_N``, ``nu``: ``w_k`` the control
    seen at the start of step ``k`` (the node value, or the step's sample value),
    ``t_k`` the multiplier tying ``w_k = w_{k-1}`` inside a sample (an identity row
    elsewhere), ``lambda`` the dynamics multipliers. The matrix is banded with about
    11 sub- and super-diagonals, so one LAPACK ``gbsv`` (LU with partial pivoting; the
    system is indefinite) costs ``O(N)``. An active inequality replaces its row:
    ``dw_j = bound - w_j`` for a control, ``E_i dx_N = bound - psi_i`` for a terminal
    component (an inactive one has ``nu_i = 0``).
    """

    def __init__(self, P: DiscreteProblem) -> None:
        n = P.n
        k = np.arange(n)
        self.m = m = 8 * n + 3
        self.iw = np.r_[8 * k, 8 * n]                  # w_0 .. w_N
        it = 8 * k + 1
        il = 8 * k[:, None] + 2 + np.arange(3)
        ix = 8 * k[:, None] + 5 + np.arange(3)         # dx_{k+1}
        self.inu = 8 * n + 1 + np.arange(2)
        self.ix_end = ix[-1][:2]
        linear = P.u_interpolation == "linear"
        if linear:
            self.tie = np.zeros(n)
            self.rep = None
            self.bound_rows = self.iw
        else:
            s = P.j0
            self.tie = np.r_[0.0, (np.diff(s) == 0).astype(float)]
            first = np.flatnonzero(np.r_[True, np.diff(s) > 0])     # the first step of each sample
            self.rep = first
            self.bound_rows = self.iw[first]
        iw0, iw1 = self.iw[:-1], self.iw[1:]
        rows, cols = [], []

        def add(r, c):
            r, c = np.broadcast_arrays(r, c)
            rows.append(r.ravel())
            cols.append(c.ravel())
        # Order as the values are produced in `values`.
        add(iw0, iw0); add(iw1, iw1); add(iw0, iw1); add(iw1, iw0)              # noqa: E702  H_ww
        add(iw0[1:, None], ix[:-1]); add(ix[:-1], iw0[1:, None])                 # noqa: E702  H_wx, w_k
        add(iw1[1:, None], ix[:-1]); add(ix[:-1], iw1[1:, None])                 # noqa: E702  H_wx, w_{k+1}
        add(ix[:-1, :, None], ix[:-1, None, :])                                  # H_xx
        add(self.iw, self.iw)                                                    # Levenberg
        add(iw0[:, None], il); add(il, iw0[:, None])                             # noqa: E702  B0
        add(iw1[:, None], il); add(il, iw1[:, None])                             # noqa: E702  B1
        add(il[1:, :, None], ix[:-1, None, :]); add(ix[:-1, None, :], il[1:, :, None])   # noqa: E702  A
        add(il, ix); add(ix, il)                                                 # noqa: E702  -I
        add(self.inu, self.ix_end); add(self.ix_end, self.inu)                   # noqa: E702  E
        add(it, iw0); add(iw0, it); add(it[1:], iw0[:-1]); add(iw0[:-1], it[1:]); add(it, it)  # noqa: E702 ties
        add(self.inu, self.inu)                                                  # zero unless inactive
        self.rows, self.cols = np.concatenate(rows), np.concatenate(cols)
        self.band = int(np.max(np.abs(self.rows - self.cols)))
        # Flat index of each entry in LAPACK gbsv band storage (row 2 band + i - j of a (3 band + 1, m)
        # array), column-major: LAPACK's own order, so gbsv does not copy the matrix (half its time).
        self.lin_gbsv = (3 * self.band + 1) * self.cols + 2 * self.band + self.rows - self.cols
        self.irhs_x = ix[:-1].ravel()
        self.reg_w = P.weight if linear else np.r_[P.dt, 0.0]
        self.dummy = None if linear else 8 * n     # w_N of a held control: an identity row

    def values(self, P: DiscreteProblem, d: StepDerivatives, mu: float) -> tuple[np.ndarray, np.ndarray]:
        Cx, Cu, r, A, B = d.Cx, d.Cu, d.r, d.A, d.B
        H00 = np.einsum("ki,ki->k", Cu[:, 0], Cu[:, 0])
        H11 = np.einsum("ki,ki->k", Cu[:, 1], Cu[:, 1])
        H01 = np.einsum("ki,ki->k", Cu[:, 0], Cu[:, 1])
        Hw0x = np.einsum("ki,kia->ka", Cu[:, 0], Cx)[1:].ravel()
        Hw1x = np.einsum("ki,kia->ka", Cu[:, 1], Cx)[1:].ravel()
        Hxx = np.einsum("kia,kib->kab", Cx, Cx)[1:].ravel()
        reg = mu * self.reg_w
        if self.dummy is not None:
            reg = reg.copy()
            reg[-1] = 1.0
        n = P.n
        tie = self.tie
        vals = np.concatenate([
            H00, H11, H01, H01, Hw0x, Hw0x, Hw1x, Hw1x, Hxx, reg,
            B[:, 0].ravel(), B[:, 0].ravel(), B[:, 1].ravel(), B[:, 1].ravel(),
            A[1:].ravel(), A[1:].ravel(), np.full(3 * n, -1.0), np.full(3 * n, -1.0),
            np.ones(2), np.ones(2),
            tie, tie, -tie[1:], -tie[1:], 1.0 - tie, np.zeros(2),
        ])
        rhs = np.zeros(self.m)
        gw = np.einsum("kji,ki->kj", Cu, r)
        rhs[self.iw[:-1]] -= gw[:, 0]
        rhs[self.iw[1:]] -= gw[:, 1]
        rhs[self.irhs_x] = -np.einsum("ki,kia->ka", r, Cx)[1:].ravel()
        return vals, rhs

    def _matrix(self, vals: np.ndarray) -> np.ndarray:
        """The band matrix in LAPACK ``gbsv`` storage: ``band`` spare rows on top for the LU's fill-in."""
        b = self.band
        return _scatter_add(self.lin_gbsv, vals, np.zeros((3 * b + 1) * self.m)).reshape(self.m, 3 * b + 1).T

    def _replace_rows(self, ab: np.ndarray, rows: np.ndarray) -> None:
        """Make ``rows`` identity rows of the band matrix ``ab``."""
        if rows.size == 0:
            return
        b = self.band
        offs = np.arange(-b, b + 1)
        c = rows[:, None] + offs[None, :]
        ok = (c >= 0) & (c < self.m)
        ab[(2 * b - offs)[None, :].repeat(rows.size, 0)[ok], c[ok]] = 0.0
        ab[2 * b, rows] = 1.0

    def solve(self, vals, rhs, active: ActiveSet, p, psi, P: DiscreteProblem) -> np.ndarray:
        ab = self._matrix(vals)
        rhs = rhs.copy()
        bnd = np.array(active.bounds)
        on = np.flatnonzero(bnd)
        if on.size:
            rows = self.bound_rows[on]
            self._replace_rows(ab, rows)
            rhs[rows] = bnd[on] * P.u_max - p[on]
        for i in range(2):
            held = P.lo[i] == P.hi[i] or active.term[i] != 0
            if held:
                bound = P.lo[i] if (P.lo[i] == P.hi[i] or active.term[i] < 0) else P.hi[i]
                rhs[self.inu[i]] = bound - psi[i]
            else:
                self._replace_rows(ab, self.inu[i:i + 1])
                rhs[self.inu[i]] = 0.0
        if _band_solve(ab, self.band, self.band, rhs) > 0:   # singular: let the caller raise the regularisation
            return np.full(self.m, np.nan)
        return rhs

    def bound_multipliers(self, vals, rhs, sol, active: ActiveSet) -> np.ndarray:
        """Multipliers of the held control bounds (convention ``grad + mult = 0``): the residual of
        their dropped stationarity rows. For a held control that row stands for the whole sample:
        the sample's other rows are solved exactly and its ties cancel in the sum."""
        on = np.flatnonzero(np.array(active.bounds))
        mult = np.zeros(len(active.bounds))
        if on.size:
            rows = self.bound_rows[on]
            held = np.zeros(self.m, dtype=bool)
            held[rows] = True
            sel = held[self.rows]                  # np.isin(self.rows, rows), without its sort
            Ksol = np.bincount(self.rows[sel], weights=vals[sel] * sol[self.cols[sel]], minlength=self.m)
            mult[on] = rhs[rows] - Ksol[rows]
        return mult


# ---------------------------------------------------------------------------
# What both solvers share: an evaluated iterate, the stopping test, the line search
# ---------------------------------------------------------------------------
@dataclass
class Iterate:
    """One evaluated control: the forward solve, derivatives, co-states and stopping values."""

    u: np.ndarray
    run: RK4Result
    d: StepDerivatives
    grad: np.ndarray
    psi_u: np.ndarray
    psi: np.ndarray
    stop: dict[str, float]

    @property
    def cost(self) -> float:
        return float(self.run.cost)


def evaluate(problem: DiscreteProblem, u: np.ndarray, run: RK4Result | None = None,
             tol: float = DEFAULT_TOL) -> Iterate:
    """Alg. I steps 1-2 and the stopping quantities of step 4 at the control ``u``."""
    run = problem.rollout(u) if run is None else run
    d = problem.derivatives(run)
    _, grad = problem.costates(d)
    psi_u = problem.influence(d)
    psi = problem.psi(run)
    return Iterate(u, run, d, grad, psi_u, psi, problem.stopping_values(u, grad, psi_u, psi, tol))


def _try_rollout(problem: DiscreteProblem, u: np.ndarray) -> RK4Result | None:
    """Forward solve, or ``None`` if the trial control makes the simulation diverge."""
    try:
        return problem.rollout(u)
    except (FloatingPointError, OverflowError, ValueError):
        return None


def record(history: list, it: int, x: Iterate, **extra: Any) -> None:
    history.append({"iteration": it, "J": x.cost, "psi_norm": x.stop["psi_norm"],
                    "projected_gradient": x.stop["projected_gradient"], **extra})


def converged(x: Iterate, tol: float) -> bool:
    return x.stop["psi_norm"] <= tol and x.stop["projected_gradient"] <= tol


def backtrack(problem: DiscreteProblem, x: Iterate, trial: Callable[[float], np.ndarray], *, alpha: float,
              slope: float, rho: float, armijo: float = 1e-4, halvings: int = 40
              ) -> tuple[float, np.ndarray, RK4Result] | None:
    """Armijo backtracking on the merit ``J + rho |violation(psi)|_1``, shared by both solvers.

    ``trial(alpha)`` is the control tried at step length ``alpha``; ``slope`` is the
    merit's directional derivative at ``alpha = 0`` (only its negative part is used).
    A step is accepted only if it strictly lowers the merit, so the merit decreases
    monotonically. Trial controls that make the simulation diverge count as rejected.

    Returns
    -------
    (alpha, u, run) of the accepted step, or ``None`` when halving ``halvings`` times
    found no decrease (round-off level: the iterate cannot be improved).
    """
    merit0 = x.cost + rho * float(np.sum(problem.violation(x.psi)))
    for _ in range(halvings):
        u = trial(alpha)
        run = _try_rollout(problem, u)
        if run is not None:
            merit = run.cost + rho * float(np.sum(problem.violation(problem.psi(run))))
            if merit < merit0 and merit <= merit0 + armijo * alpha * min(slope, 0.0):
                return alpha, u, run
        alpha *= 0.5
    return None
