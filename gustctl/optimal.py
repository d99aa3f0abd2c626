"""Optimal open-loop pitching: the discrete optimal-control problem and two solvers.

The problem (spec, Section IV; paper Eqs. 14, 24-27)::

    minimise  J(u) = 1/2 int_{t0}^{tf} (C_L - C_L,ref)^2 dt          [s]
    subject to the mGK dynamics, x(t0) = [theta_ref, 0, q_ref],
               psi = [theta(tf) - theta_ref, theta_dot(tf)] = 0      (q(tf) free)

is solved *on its discretisation*: the control is a sequence of ``N`` values held
over the steps of a :class:`~gustctl.simulation.TimeGrid` (zero-order hold), the
states follow the one RK4 integrator :func:`~gustctl.simulation.rk4_run`, and the
cost is the one it integrates alongside the states. Every derivative below is
the exact derivative of that discrete map (chain rule through the four RK4
stages, with the model's own analytic Jacobians :func:`~gustctl.plant.mgk_jacobians`
evaluated at all stages at once), so the discrete co-states are the exact
gradient of the cost a user gets when simulating the control, and a solution
found here reproduces its cost exactly in :func:`~gustctl.simulation.simulate`.

Two solvers share that machinery:

``bryson-ho`` (:func:`bryson_ho`)
    The paper's Alg. I (Bryson & Ho's gradient method for fixed-time problems
    with a partially specified terminal state), with the spec's correction of
    Eq. (23) and the step control it needs to converge (see its docstring).
``newton`` (:func:`newton`)
    A Gauss-Newton SQP method: each step solves the equality-constrained
    linear-quadratic subproblem exactly with one banded LU factorisation of its
    KKT system; converges in a handful of iterations to the same optimum.

The entry point is :func:`solve_optimal`; :data:`METHODS` maps names to solvers.

A structural fact used throughout: the pitch kinematics ``theta_dot' = u``,
``theta' = theta_dot`` are integrated exactly by RK4 with a held ``u``, so the
terminal constraint ``psi`` is *affine* in the control sequence. The influence
co-states ``R`` of Eq. (20) are therefore the same at every iterate, a
constraint correction ``delta psi = -eps psi`` (Alg. I step 5) is achieved
exactly, and ``u = 0`` (the paper's initial guess) is feasible.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy.linalg import solve_banded

from .plant import Plant, mgk_jacobians, mgk_terms
from .simulation import DEFAULT_STEPS, RK4Result, TimeGrid, make_trajectory, rk4_run, time_grid
from .trajectory import Trajectory

__all__ = ["OptimalResult", "DiscreteProblem", "StepDerivatives", "solve_optimal", "bryson_ho",
           "newton", "METHODS", "DEFAULT_TOL"]

#: The paper's stopping tolerance for Alg. I (on |psi| and on I_JJ - I_psiJ I_psipsi^-1 I_psiJ).
DEFAULT_TOL = 5e-8

#: RK4 stage weights of the cost quadrature ``h/6 (e1^2 + 2 e2^2 + 2 e3^2 + e4^2) / 2``.
_STAGE_WEIGHTS = np.array([1.0, 2.0, 2.0, 1.0])


# ---------------------------------------------------------------------------
# The discrete problem and its exact derivatives
# ---------------------------------------------------------------------------
@dataclass
class StepDerivatives:
    """Exact derivatives of one RK4/ZOH step of the state and the cost, for all steps.

    With ``x_{k+1} = F_k(x_k, u_k)`` the RK4 step and ``J = sum_k J_k(x_k, u_k)`` its
    cost quadrature, written as ``J_k = 1/2 |r_k|^2`` with the 4 stage residuals
    ``r_k = sqrt(h w_i / 6) (C_L(stage i) - C_L,ref)``, ``w = (1, 2, 2, 1)``.

    Attributes
    ----------
    A : ndarray, shape (N, 3, 3)
        ``dF_k/dx_k``.
    B : ndarray, shape (N, 3)
        ``dF_k/du_k`` [state units per rad/s^2].
    r : ndarray, shape (N, 4)
        Stage residuals [s^0.5].
    Cx : ndarray, shape (N, 4, 3)
        ``dr_k/dx_k``.
    Cu : ndarray, shape (N, 4)
        ``dr_k/du_k``.
    """

    A: np.ndarray
    B: np.ndarray
    r: np.ndarray
    Cx: np.ndarray
    Cu: np.ndarray

    @property
    def cost_x(self) -> np.ndarray:
        """``dJ_k/dx_k``, shape (N, 3)."""
        return np.einsum("ki,kij->kj", self.r, self.Cx)

    @property
    def cost_u(self) -> np.ndarray:
        """``dJ_k/du_k``, shape (N,)."""
        return np.einsum("ki,ki->k", self.r, self.Cu)


class DiscreteProblem:
    """The optimal-control problem on the RK4/ZOH discretisation of ``grid``.

    Parameters
    ----------
    plant : Plant
    grid : TimeGrid

    Notes
    -----
    Decision variables: ``u`` of shape (N,) [rad/s^2], ``u[k]`` held on
    ``[t_k, t_{k+1})``. Initial state :attr:`Plant.reference_state`; terminal
    constraint ``psi(x_N) = E x_N - [theta_ref, 0]`` with ``E`` selecting
    ``theta`` and ``theta_dot`` (paper Eq. 27).
    """

    #: ``E``: the constrained components of the state (theta, theta_dot), listed first (paper Sec. III).
    E = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

    def __init__(self, plant: Plant, grid: TimeGrid) -> None:
        self.plant = plant
        self.grid = grid
        self.x0 = plant.reference_state
        self.target = plant.terminal_target
        self.n = grid.n_steps
        # Step lengths [s]: the grid may be piecewise uniform (nodes at the gust events).
        dt = getattr(grid, "dt", None)
        self.dt = np.asarray(dt if dt is not None else np.full(self.n, grid.h), dtype=float)
        # Gust averages at the four stages of every step: nodes, midpoint, midpoint, next node.
        self._G = np.column_stack([grid.G[:-1], grid.G_mid, grid.G_mid, grid.G[1:]])
        self._G_dot = np.column_stack([grid.G_dot[:-1], grid.G_dot_mid, grid.G_dot_mid, grid.G_dot[1:]])
        self._sqrt_w = np.sqrt(self.dt[:, None] * _STAGE_WEIGHTS / 6.0)   # (N, 4)
        self._influence: np.ndarray | None = None
        #: The last iterate a solver evaluated (set by :func:`bryson_ho` / :func:`newton`).
        self.last: Any = None

    # ---- evaluation -----------------------------------------------------------
    def rollout(self, u: np.ndarray) -> RK4Result:
        """Forward state solve (Alg. I step 1) with the stage states kept."""
        return rk4_run(self.plant, self.grid, self.x0, u_steps=u, store_stages=True)

    def psi(self, run: RK4Result) -> np.ndarray:
        """Terminal constraint ``[theta_N - theta_ref, theta_dot_N]`` [rad, rad/s] (Eq. 27)."""
        return self.E @ run.x[-1] - self.target

    def derivatives(self, run: RK4Result) -> StepDerivatives:
        """Exact step Jacobians and cost residual Jacobians, vectorised over all steps.

        Chain rule through the RK4 stages ``x1 = x``, ``x2 = x + h/2 k1``,
        ``x3 = x + h/2 k2``, ``x4 = x + h k3`` with ``k_i = f(x_i, u, t_i)``; the
        model derivatives at the ``4 N`` stage points come from one call of
        :func:`~gustctl.plant.mgk_jacobians`.
        """
        c = self.plant.coefficients
        S, Su = run.stages, run.stage_u
        h = self.dt[:, None, None]
        jac = mgk_jacobians(c, S[..., 0], S[..., 1], S[..., 2], Su, self._G, self._G_dot)
        cl = mgk_terms(c, S[..., 0], S[..., 1], S[..., 2], Su, self._G, self._G_dot, xp=np).cl
        fx, fu = jac.f_x, jac.f_u                      # (N, 4, 3, 3), (N, 4, 3)
        n = self.n
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        Xs = [eye]                                     # d x_i / d x_k
        Us = [np.zeros((n, 3))]                        # d x_i / d u_k
        Kx, Ku = [], []
        frac = (0.5 * h, 0.5 * h, h)
        for i in range(4):
            kx = np.matmul(fx[:, i], Xs[i])
            ku = np.einsum("kab,kb->ka", fx[:, i], Us[i]) + fu[:, i]
            Kx.append(kx)
            Ku.append(ku)
            if i < 3:
                Xs.append(eye + frac[i] * kx)
                Us.append(frac[i][:, :, 0] * ku)
        A = eye + (h / 6.0) * (Kx[0] + 2.0 * (Kx[1] + Kx[2]) + Kx[3])
        B = (h[:, :, 0] / 6.0) * (Ku[0] + 2.0 * (Ku[1] + Ku[2]) + Ku[3])
        w = self._sqrt_w
        r = w * (cl - self.plant.cl_ref)
        Xst = np.stack(Xs, axis=1)                     # (N, 4, 3, 3)
        Ust = np.stack(Us, axis=1)                     # (N, 4, 3)
        Cx = w[:, :, None] * np.einsum("kia,kiab->kib", jac.cl_x, Xst)
        Cu = w * (np.einsum("kia,kia->ki", jac.cl_x, Ust) + jac.cl_u)
        return StepDerivatives(A, B, r, Cx, Cu)

    # ---- co-states ------------------------------------------------------------
    def costates(self, d: StepDerivatives) -> tuple[np.ndarray, np.ndarray]:
        """Discrete co-states and the exact gradient ``dJ/du`` (Alg. I step 2).

        ``lambda_N = 0`` (the paper's ``lambda(t_f) = 0``), ``lambda_k = dJ_k/dx_k +
        A_k^T lambda_{k+1}`` (the discrete Eq. 17), and ``dJ/du_k = dJ_k/du_k +
        B_k^T lambda_{k+1}`` (the discrete ``H_u dt``).

        Returns
        -------
        lam : ndarray, shape (N + 1, 3)
        grad : ndarray, shape (N,)
            ``dJ/du_k`` [s^3/rad].
        """
        jx = d.cost_x.tolist()
        At = d.A.tolist()
        n = self.n
        lam = np.zeros((n + 1, 3))
        l0 = l1 = l2 = 0.0
        # Lean scalar loop: 3x3 products on Python floats beat N tiny NumPy calls.
        for k in range(n - 1, -1, -1):
            a = At[k]
            g = jx[k]
            l0, l1, l2 = (g[0] + a[0][0] * l0 + a[1][0] * l1 + a[2][0] * l2,
                          g[1] + a[0][1] * l0 + a[1][1] * l1 + a[2][1] * l2,
                          g[2] + a[0][2] * l0 + a[1][2] * l1 + a[2][2] * l2)
            lam[k] = (l0, l1, l2)
        grad = d.cost_u + np.einsum("ka,ka->k", d.B, lam[1:])
        return lam, grad

    def influence(self, d: StepDerivatives) -> np.ndarray:
        """``dpsi/du_k = B_k^T R_{k+1}``, shape (N, 2), from the influence equation (20).

        ``R_N = E^T`` (unit terminal conditions for theta and theta_dot),
        ``R_k = A_k^T R_{k+1}``. Because the rows of ``A_k`` for theta and theta_dot
        are the exact double-integrator rows, ``R`` does not depend on the iterate;
        it is computed once from the first derivatives and cached.
        """
        if self._influence is None:
            At = d.A.tolist()
            n = self.n
            R = np.zeros((n + 1, 3, 2))
            Rk = self.E.T.copy()
            R[n] = Rk
            for k in range(n - 1, -1, -1):
                Rk = np.asarray(At[k]).T @ Rk
                R[k] = Rk
            self._influence = np.einsum("ka,kaj->kj", d.B, R[1:])
        return self._influence

    def linear_response(self, d: StepDerivatives, du: np.ndarray) -> np.ndarray:
        """Residual change ``(dr/du) du`` of the linearised discrete map, shape (N, 4)."""
        At, Bt, dut = d.A.tolist(), d.B.tolist(), np.asarray(du, float).tolist()
        dx = np.zeros((self.n, 3))
        x0 = x1 = x2 = 0.0
        for k in range(self.n):
            dx[k] = (x0, x1, x2)
            a, b, v = At[k], Bt[k], dut[k]
            x0, x1, x2 = (a[0][0] * x0 + a[0][1] * x1 + a[0][2] * x2 + b[0] * v,
                          a[1][0] * x0 + a[1][1] * x1 + a[1][2] * x2 + b[1] * v,
                          a[2][0] * x0 + a[2][1] * x1 + a[2][2] * x2 + b[2] * v)
        return np.einsum("kia,ka->ki", d.Cx, dx) + d.Cu * du[:, None]

    def gauss_newton_diagonal(self, d: StepDerivatives) -> np.ndarray:
        """Diagonal of the Gauss-Newton Hessian ``(dr/du)^T (dr/du)``, shape (N,) [s^5/rad^2].

        ``diag_k = |Cu_k|^2 + B_k^T S_{k+1} B_k`` with the backward
        Lyapunov recursion ``S_k = Cx_k^T Cx_k + A_k^T S_{k+1} A_k``, ``S_N = 0``
        (``r_k`` does not depend on ``u_j`` for ``j > k``).
        """
        CC = np.einsum("kia,kib->kab", d.Cx, d.Cx)
        At, CCt, Bt = d.A, CC, d.B
        n = self.n
        S = np.zeros((3, 3))
        out = np.empty(n)
        Cu2 = np.einsum("ki,ki->k", d.Cu, d.Cu)
        for k in range(n - 1, -1, -1):
            b = Bt[k]
            out[k] = Cu2[k] + b @ S @ b
            a = At[k]
            S = CCt[k] + a.T @ S @ a
        return out

    # ---- stopping test ----------------------------------------------------------
    def stopping_values(self, grad: np.ndarray, psi_u: np.ndarray, psi: np.ndarray) -> dict[str, float]:
        """The paper's stopping quantities (Alg. I step 4) with the unit weight ``Xi = 1``.

        With ``H_u(t_k) = (dJ/du_k) / h`` and ``R^T f_u (t_k) = (dpsi/du_k) / h`` (the
        discrete co-states divided by the step are the continuous ones), the
        integrals of Eq. (21) become ``I_psipsi = h sum (R^T f_u)(R^T f_u)^T``,
        ``I_psiJ = h sum H_u R^T f_u``, ``I_JJ = h sum H_u^2``, and
        ``I_JJ - I_psiJ I_psipsi^-1 I_psiJ = int (H_u + nu0^T R^T f_u)^2 dt`` with
        ``nu0 = -I_psipsi^-1 I_psiJ``: the squared norm [s^5/rad^2] of the gradient
        projected on the constraint's tangent space. It is evaluated in the
        projected form, which cannot go negative by round-off.
        """
        h = self.dt
        Hu = grad / h
        Fu = psi_u / h[:, None]
        I_pp = (Fu * h[:, None]).T @ Fu
        I_pJ = (Fu * h[:, None]).T @ Hu
        I_JJ = float(h @ (Hu * Hu))
        nu0 = -np.linalg.solve(I_pp, I_pJ)
        proj = Hu + Fu @ nu0
        return {"psi_norm": float(np.linalg.norm(psi)), "projected_gradient": float(h @ (proj * proj)),
                "I_JJ": I_JJ}

    # ---- the Gauss-Newton / SQP subproblem ---------------------------------------
    def _kkt_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """Row/column indices of the banded KKT matrix of :meth:`gauss_newton_step` (cached)."""
        pat = getattr(self, "_pattern", None)
        if pat is not None:
            return pat
        n = self.n
        k = np.arange(n)
        iu = 7 * k                                       # du_k
        il = 7 * k[:, None] + 1 + np.arange(3)           # lambda_{k+1}  (dynamics k)
        ix = 7 * k[:, None] + 4 + np.arange(3)           # dx_{k+1}
        inu = 7 * n + np.arange(2)                       # nu (terminal constraint)
        rows, cols = [], []

        def add(r, c):
            r, c = np.broadcast_arrays(r, c)
            rows.append(r.ravel())
            cols.append(c.ravel())
        # Blocks in the order the values are produced in gauss_newton_step.
        add(iu, iu)                                                   # H_uu
        add(iu[1:, None], ix[:-1])                                    # H_ux (du_k, dx_k), k >= 1
        add(ix[:-1], iu[1:, None])                                    # its transpose
        add(ix[:-1, :, None], ix[:-1, None, :])                       # H_xx (dx_k, dx_k), k = 1..N-1
        add(iu[:, None], il)                                          # B_k^T lambda_{k+1}
        add(il, iu[:, None])                                          # B_k du_k  (dynamics)
        add(il[1:, :, None], ix[:-1, None, :])                        # A_k dx_k (dynamics k >= 1)
        add(ix[:-1, None, :], il[1:, :, None])                        # A_k^T lambda_{k+1}
        add(il, ix)                                                   # -dx_{k+1}
        add(ix, il)                                                   # -lambda_{k+1}
        add(inu, ix[-1][:2])                                          # E dx_N (E selects theta, theta_dot)
        add(ix[-1][:2], inu)                                          # E^T nu
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        self._pattern = (rows, cols)
        return self._pattern

    def gauss_newton_step(self, d: StepDerivatives, psi: np.ndarray, mu: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Solve the equality-constrained LQ subproblem of one Gauss-Newton SQP step.

        ::

            minimise   sum_k 1/2 |r_k + Cx_k dx_k + Cu_k du_k|^2 + mu dt_k du_k^2 / 2
            subject to dx_{k+1} = A_k dx_k + B_k du_k,  dx_0 = 0,  E dx_N = -psi

        Its KKT system is ordered stage by stage ``[du_k, lambda_{k+1}, dx_{k+1}]``,
        then ``nu``, which makes it banded with 6 sub- and 6 super-diagonals; one
        LAPACK ``gbsv`` solve (LU with partial pivoting, the system is indefinite)
        costs ``O(N)``.

        Returns
        -------
        du : ndarray, shape (N,)
            Control step [rad/s^2].
        dr : ndarray, shape (N, 4)
            Predicted residual change ``Cx dx + Cu du``.
        nu : ndarray, shape (2,)
            Multiplier of the linearised terminal constraint.
        """
        n = self.n
        rows, cols = self._kkt_pattern()
        Cx, Cu, r, A, B = d.Cx, d.Cu, d.r, d.A, d.B
        Huu = np.einsum("ki,ki->k", Cu, Cu) + mu * self.dt
        Hux = np.einsum("ki,kia->ka", Cu, Cx)
        Hxx = np.einsum("kia,kib->kab", Cx, Cx)
        vals = np.concatenate([
            Huu, Hux[1:].ravel(), Hux[1:].ravel(), Hxx[1:].ravel(),
            B.ravel(), B.ravel(), A[1:].ravel(), A[1:].ravel(),
            np.full(3 * n, -1.0), np.full(3 * n, -1.0),
            np.ones(2), np.ones(2),
        ])
        m = 7 * n + 2
        band = 6
        ab = np.zeros((2 * band + 1, m))
        ab[band + rows - cols, cols] = vals
        rhs = np.zeros(m)
        rhs[7 * np.arange(n)] = -np.einsum("ki,ki->k", Cu, r)
        gx = np.einsum("ki,kia->ka", r, Cx)
        rhs[(7 * np.arange(n - 1)[:, None] + 4 + np.arange(3)).ravel()] = -gx[1:].ravel()
        rhs[7 * n:] = -psi
        sol = solve_banded((band, band), ab, rhs, overwrite_ab=True, overwrite_b=True,
                           check_finite=False)
        du = sol[7 * np.arange(n)]
        dx = np.zeros((n, 3))
        dx[1:] = sol[(7 * np.arange(n - 1)[:, None] + 4 + np.arange(3))]
        dr = np.einsum("kia,ka->ki", Cx, dx) + Cu * du[:, None]
        return du, dr, sol[7 * n:]


# ---------------------------------------------------------------------------
# Solvers
# ---------------------------------------------------------------------------
@dataclass
class _Iterate:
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


def _evaluate(problem: DiscreteProblem, u: np.ndarray, run: RK4Result | None = None) -> _Iterate:
    """Alg. I steps 1-2 and the stopping quantities of step 4 at the control ``u``."""
    run = problem.rollout(u) if run is None else run
    d = problem.derivatives(run)
    _, grad = problem.costates(d)
    psi_u = problem.influence(d)
    psi = problem.psi(run)
    return _Iterate(u, run, d, grad, psi_u, psi, problem.stopping_values(grad, psi_u, psi))


def _try_rollout(problem: DiscreteProblem, u: np.ndarray) -> RK4Result | None:
    """Forward solve, or ``None`` if the trial control makes the simulation diverge."""
    try:
        return problem.rollout(u)
    except (FloatingPointError, OverflowError, ValueError):
        return None


def _record(history: list, it: int, x: _Iterate, **extra: Any) -> None:
    history.append({"iteration": it, "J": x.cost, "psi_norm": x.stop["psi_norm"],
                    "projected_gradient": x.stop["projected_gradient"], **extra})


def _converged(x: _Iterate, tol: float) -> bool:
    return x.stop["psi_norm"] <= tol and x.stop["projected_gradient"] <= tol


def bryson_ho(problem: DiscreteProblem, u0: np.ndarray, *, tol: float = DEFAULT_TOL,
              max_iter: int = 2000, eps: float = 1.0, conjugate: bool = True,
              armijo: float = 1e-4) -> tuple[np.ndarray, bool, list[dict[str, Any]]]:
    """Bryson & Ho's gradient method, the paper's Alg. I, on the discrete problem.

    Each iteration is the paper's:

    1. forward state solve with the current ``u`` (Eq. 16);
    2. co-states backward from ``lambda(t_f) = 0`` (Eq. 17) and the influence
       co-states ``R`` (Eq. 20) -- here their exact discrete versions, so that
       ``H_u dt`` is the exact gradient of the discrete cost;
    3. the integrals ``I_psipsi``, ``I_psiJ``, ``I_JJ`` (Eq. 21);
    4. stop when ``|psi|`` and ``I_JJ - I_psiJ I_psipsi^-1 I_psiJ`` are below
       ``tol`` (evaluated with ``Xi = 1``: :meth:`DiscreteProblem.stopping_values`);
    5. ``nu = -I_psipsi^-1 (delta_psi + I_psiJ)`` with ``delta_psi = -eps psi``
       (Eq. 22), and ``delta_u = -Xi^-1 (H_u + (lambda + R nu)^T f_u)^T``
       (Eq. 23 with the spec's correction: ``df/du``, not ``dL/du``).

    Step control (what Alg. I leaves to the implementer; a plain fixed step
    oscillates or diverges here):

    * ``Xi`` is a constant ``xi`` (the paper's weight, scalar control), and ``xi``
      is chosen at every iteration by a line search: first the minimiser of the
      Gauss-Newton model of ``J`` along ``delta_u`` (one linearised forward pass,
      :meth:`DiscreteProblem.linear_response`), then Armijo backtracking on the
      true ``J`` (on ``J + rho |psi|_1`` while ``|psi| > tol``). A step is only
      accepted if it lowers that value, so ``J`` decreases monotonically once
      the constraint is met -- from the first iteration with the paper's
      ``u0 = 0``, which is feasible. (A time-varying ``Xi(t)`` scaled by the
      Gauss-Newton diagonal was tried and converges *slower*: it over-weights
      the end of the horizon.)
    * ``eps = 1`` by default: ``psi`` is affine in the discrete control (exact
      double-integrator kinematics), so the requested correction is achieved
      exactly and no schedule ``eps < 1`` is needed; smaller values are allowed.
    * ``conjugate=True`` (default) combines successive Eq. (23) directions by
      Polak-Ribiere+ (the conjugate-gradient extension of the Bryson-Ho method,
      Lasdon, Mitter & Warren 1967), restarting with the plain Eq. (23)
      direction every 100 iterations or when a combined direction is not a
      descent direction. On the pitch-acceleration problem, whose Hessian is an
      ill-conditioned smoothing operator, plain steepest descent needs
      thousands of iterations for the paper's tolerance; CG needs tens.
      ``conjugate=False`` gives the literal method.

    Parameters
    ----------
    problem : DiscreteProblem
    u0 : ndarray, shape (N,)
        Initial guess [rad/s^2].
    tol : float
        Tolerance on ``|psi|`` [rad, rad/s] and on the projected-gradient norm [s^5/rad^2].
    max_iter : int
    eps : float
        Requested fraction of the constraint violation to remove per step, ``0 < eps <= 1``.
    conjugate : bool
    armijo : float
        Sufficient-decrease constant of the line search.

    Returns
    -------
    u : ndarray, converged : bool, history : list of dict
    """
    if not 0.0 < eps <= 1.0:
        raise ValueError(f"eps must be in (0, 1], got {eps!r}")
    x = _evaluate(problem, np.array(u0, dtype=float))
    dt = problem.dt
    history: list[dict[str, Any]] = []
    d_prev = g_prev = None
    since_restart = 0
    converged = False
    for it in range(max_iter + 1):
        if _converged(x, tol):
            converged = True
            _record(history, it, x, step=0.0)
            break
        if it == max_iter:
            _record(history, it, x, step=0.0)
            break
        # Step 3 (Eq. 21) with Xi = 1: continuous co-state quantities are discrete ones / dt.
        Fu = x.psi_u / dt[:, None]                    # R^T f_u  (t_k)
        Hu = x.grad / dt                              # H_u = L_u + lambda^T f_u  (t_k)
        I_pp = (Fu * dt[:, None]).T @ Fu
        I_pJ = (Fu * dt[:, None]).T @ Hu
        # Step 5 (Eqs. 22-23). nu is split into the part that projects H_u on the
        # constraint's tangent space and the part that requests delta_psi; because
        # psi is affine in u the latter achieves delta_psi exactly at full length,
        # so only the tangent part is scaled by the line search (xi^-1 = alpha).
        nu_J = -np.linalg.solve(I_pp, I_pJ)
        nu_psi = -np.linalg.solve(I_pp, -eps * x.psi)
        nu = nu_J + nu_psi                            # Eq. (22)
        g_proj = Hu + Fu @ nu_J                       # projected H_u (Xi = 1)
        correction = -Fu @ nu_psi                     # the delta_psi = -eps psi part of Eq. (23)
        direction = -g_proj
        if conjugate and d_prev is not None and since_restart < 100:
            beta = max(0.0, float(dt @ (g_proj * (g_proj - g_prev))) / float(dt @ (g_prev * g_prev)))
            combined = direction + beta * d_prev
            if x.grad @ combined < 0.0:
                direction = combined
                since_restart += 1
            else:
                since_restart = 0
        else:
            since_restart = 0
        # Line search on xi: the minimiser of the Gauss-Newton model along the
        # direction (one linearised forward pass), then backtracking.
        slope = float(x.grad @ direction)
        dr = problem.linear_response(x.d, direction)
        curv = float(np.sum(dr * dr))
        alpha = -slope / curv if curv > 0.0 and slope < 0.0 else 1.0
        feasible = x.stop["psi_norm"] <= tol
        rho = 0.0 if feasible else 2.0 * float(np.max(np.abs(nu))) + 1.0
        merit0 = x.cost + rho * float(np.sum(np.abs(x.psi)))
        accepted = None
        for _ in range(40):
            u_try = x.u + alpha * direction + correction
            run = _try_rollout(problem, u_try)
            if run is not None:
                merit = run.cost + rho * float(np.sum(np.abs(problem.psi(run))))
                if merit < merit0 and merit <= merit0 + armijo * alpha * min(slope, 0.0):
                    accepted = run
                    break
            alpha *= 0.5
        _record(history, it, x, step=alpha if accepted is not None else 0.0)
        if accepted is None:             # no decrease possible: round-off level
            break
        d_prev, g_prev = direction, g_proj
        x = _evaluate(problem, u_try, accepted)
    problem.last = x
    return x.u, converged, history


def newton(problem: DiscreteProblem, u0: np.ndarray, *, tol: float = DEFAULT_TOL, max_iter: int = 50,
           mu0: float = 1e-8, mu_min: float = 1e-12, mu_max: float = 1e6, armijo: float = 1e-4
           ) -> tuple[np.ndarray, bool, list[dict[str, Any]]]:
    """Gauss-Newton SQP with Levenberg regularisation and a banded KKT solve.

    Why this method: the cost is a sum of squares of the stage lift errors,
    ``J = 1/2 |r(u)|^2``, and at the optimum those residuals are small (the
    optimal manoeuvre holds ``C_L`` nearly at ``C_L,ref``), so the Gauss-Newton
    Hessian ``(dr/du)^T (dr/du)`` is nearly the exact one and the iteration
    converges nearly quadratically (4-6 iterations here) without the second
    derivatives of the model, which :mod:`gustctl.plant` does not provide.
    The terminal constraint is affine in ``u``, so the linearised constraint is
    exact and every full step is feasible.

    Why a banded solve: each step is an equality-constrained LQ problem over
    the states and controls of all stages (:meth:`DiscreteProblem.gauss_newton_step`).
    Kept in stage-wise form (``x`` not eliminated), its KKT matrix has
    bandwidth 6, and one LU with partial pivoting of the ``(7N + 2)``-square
    banded matrix costs ``O(N)`` flops *inside LAPACK*, vectorised assembly
    included (about 2-3 ms at N = 1000). A Riccati recursion does the same
    ``O(N)`` work but as a Python loop over 3x3 blocks with the terminal
    constraint carried by extra influence columns -- several times slower
    here -- and the condensed (dense ``N x N``) Gauss-Newton system costs
    ``O(N^3)``.

    Robustness: the control Hessian is ``Cu^T Cu + mu dt`` per step. With the
    pitch axis at mid-chord the added-mass feed-through ``D`` vanishes and
    ``Cu`` is only what the RK4 stages give (``O(dt^2)``), so the problem is
    nearly singular (the continuous problem's infimum needs impulsive pitch
    acceleration at ``t_f``). The Levenberg term ``mu dt`` (``mu`` [s^4/rad^2],
    adapted: divided by 10 after a full step, multiplied by 10 after a
    backtracked one) and an Armijo line search on ``J + rho |psi|_1`` (``rho``
    above the multipliers) keep every step a descent step.

    Parameters
    ----------
    problem : DiscreteProblem
    u0 : ndarray, shape (N,)
        Initial guess [rad/s^2].
    tol : float
        Tolerance on ``|psi|`` and on the projected-gradient norm (same test as :func:`bryson_ho`).
    max_iter : int
    mu0, mu_min, mu_max : float
        Initial, smallest and largest Levenberg weight.
    armijo : float
        Sufficient-decrease constant.

    Returns
    -------
    u : ndarray, converged : bool, history : list of dict
    """
    x = _evaluate(problem, np.array(u0, dtype=float))
    history: list[dict[str, Any]] = []
    mu = mu0
    converged = False
    for it in range(max_iter + 1):
        if _converged(x, tol):
            converged = True
            _record(history, it, x, step=0.0, mu=mu)
            break
        if it == max_iter:
            _record(history, it, x, step=0.0, mu=mu)
            break
        accepted = None
        for _attempt in range(8):
            du, dr, nu = problem.gauss_newton_step(x.d, x.psi, mu)
            if not np.all(np.isfinite(du)):
                mu = min(mu * 100.0, mu_max)
                continue
            slope = float(x.grad @ du)
            rho = 2.0 * float(np.max(np.abs(nu))) + 1.0
            l1 = float(np.sum(np.abs(x.psi)))
            merit0 = x.cost + rho * l1
            dmerit = slope - rho * l1                 # directional derivative of the l1 merit
            alpha = 1.0
            for _ in range(30):
                run = _try_rollout(problem, x.u + alpha * du)
                if run is not None:
                    merit = run.cost + rho * float(np.sum(np.abs(problem.psi(run))))
                    if merit < merit0 and merit <= merit0 + armijo * alpha * min(dmerit, 0.0):
                        accepted = run
                        break
                alpha *= 0.5
            if accepted is not None:
                break
            mu = min(mu * 100.0, mu_max)
        _record(history, it, x, step=alpha if accepted is not None else 0.0, mu=mu)
        if accepted is None:
            break
        mu = max(mu / 10.0, mu_min) if alpha == 1.0 else min(mu * 10.0, mu_max)
        x = _evaluate(problem, x.u + alpha * du, accepted)
    problem.last = x
    return x.u, converged, history


#: Solver registry: name -> function ``(problem, u0, *, tol, max_iter) -> (u, converged, history)``.
METHODS: dict[str, Callable[..., tuple[np.ndarray, bool, list]]] = {
    "bryson-ho": bryson_ho,
    "newton": newton,
}

_DEFAULT_MAX_ITER = {"bryson-ho": 2000, "newton": 50}


@dataclass
class OptimalResult:
    """An optimal open-loop manoeuvre and how it was found.

    Attributes
    ----------
    u_steps : ndarray, shape (N,)
        Pitch acceleration held on each step [rad/s^2].
    trajectory : Trajectory
        The manoeuvre simulated on the same grid (``meta['controller']`` is
        ``{'name': 'optimal', 'method': ...}``); ``trajectory.cost`` is ``J`` [s].
    method : str
    iterations : int
        Iterations performed (control updates).
    converged : bool
        Whether the stopping test was met within ``max_iter``.
    wall_s : float
        Wall-clock time of the solve [s].
    stopping : dict
        Final stopping values: ``psi_norm`` [rad, rad/s], ``projected_gradient``
        (``I_JJ - I_psiJ I_psipsi^-1 I_psiJ``) [s^5/rad^2], ``I_JJ``, ``tol``.
    history : list of dict
        Per iteration: ``iteration``, ``J``, ``psi_norm``, ``projected_gradient``,
        ``step`` (accepted step length), and ``mu`` for ``newton``.
    """

    u_steps: np.ndarray
    trajectory: Trajectory
    method: str
    iterations: int
    converged: bool
    wall_s: float
    stopping: dict[str, float]
    history: list[dict[str, Any]] = field(default_factory=list)

    @property
    def cost(self) -> float:
        """``J*`` [s]."""
        return float(self.trajectory.cost)

    def solver_info(self) -> dict[str, Any]:
        """JSON-ready summary: method, iterations, converged, wall_s, final stopping values."""
        return {"method": self.method, "iterations": self.iterations, "converged": bool(self.converged),
                "wall_s": self.wall_s, "cost": self.cost, **{k: float(v) for k, v in self.stopping.items()}}


def _method_name(method: Any) -> str:
    key = str(method).strip().lower().replace("_", "-")
    if key not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    return key


def solve_optimal(plant: Plant, grid: TimeGrid | None = None, *, n_steps: int = DEFAULT_STEPS,
                  method: str = "newton", tol: float = DEFAULT_TOL, max_iter: int | None = None,
                  u0: np.ndarray | None = None) -> OptimalResult:
    """Optimal pitch acceleration for a gust encounter (spec, Section IV).

    Parameters
    ----------
    plant : Plant
    grid : TimeGrid, optional
        The discretisation; default ``time_grid(plant, n_steps)``.
    n_steps : int
        Steps ``N`` when ``grid`` is not given.
    method : {"newton", "bryson-ho"}
        Solver (see :data:`METHODS`).
    tol : float
        Stopping tolerance on ``|psi|`` and ``I_JJ - I_psiJ I_psipsi^-1 I_psiJ``;
        the paper's 5e-8 by default.
    max_iter : int, optional
        Iteration limit; default 50 for ``newton``, 2000 for ``bryson-ho``.
    u0 : array of N floats, optional
        Initial guess [rad/s^2]; default zero (the paper's).

    Returns
    -------
    OptimalResult

    Raises
    ------
    ValueError
        On a bad argument, naming it.
    """
    if not isinstance(plant, Plant):
        raise ValueError(f"plant must be a gustctl Plant, got {type(plant).__name__}")
    name = _method_name(method)
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        raise ValueError(f"tol must be a positive number, got {tol!r}") from None
    if not (math.isfinite(tol) and tol > 0.0):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    if max_iter is None:
        max_iter = _DEFAULT_MAX_ITER[name]
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if grid is None:
        try:
            grid = time_grid(plant, n_steps)
        except ValueError as exc:
            raise ValueError(f"n_steps: {exc}") from None
    elif not isinstance(grid, TimeGrid):
        raise ValueError(f"grid must be a TimeGrid, got {type(grid).__name__}")
    n = grid.n_steps
    if u0 is None:
        u_init = np.zeros(n)
    else:
        u_init = np.asarray(u0, dtype=float)
        if u_init.shape != (n,) or not np.all(np.isfinite(u_init)):
            raise ValueError(f"u0 must be {n} finite values (one per step), got shape {u_init.shape}")
    problem = DiscreteProblem(plant, grid)
    t0 = time.perf_counter()
    u, converged, history = METHODS[name](problem, u_init, tol=tol, max_iter=int(max_iter))
    wall = time.perf_counter() - t0
    last = problem.last
    stopping = {**last.stop, "tol": tol}
    traj = make_trajectory(plant, grid, last.run,
                           meta={"controller": {"name": "optimal", "method": name},
                                 "solver": {"method": name, "iterations": len(history) - 1,
                                            "converged": bool(converged), "tol": tol}})
    return OptimalResult(u_steps=np.array(u), trajectory=traj, method=name, iterations=len(history) - 1,
                         converged=bool(converged), wall_s=wall, stopping=stopping, history=history)
