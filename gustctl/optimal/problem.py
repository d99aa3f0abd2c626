"""The optimal-control problem on the RK4 discretisation, and its exact derivatives.

The problem (``docs/problem.md``, Section IV; paper Eqs. 14, 24-27)::

    minimise  J(u) = 1/2 int_{t0}^{tf} (C_L - C_L,ref)^2 dt          [s]
    subject to the mGK dynamics, x(t0) = [theta_ref, 0, q_ref],
               psi = [theta(tf) - theta_ref, theta_dot(tf)] = 0      (q(tf) free)

is solved *on its discretisation*: the states follow the one RK4 integrator
:func:`~gustctl.simulation.rk4_run` and the cost is the one it integrates
alongside the states. Every derivative below is the exact derivative of that
discrete map (chain rule through the four RK4 stages, with the model's own
analytic Jacobians :func:`~gustctl.plant.mgk_jacobians` evaluated at all stages
at once), so a solution found here reproduces its cost exactly in
:func:`~gustctl.simulation.simulate`.

A structural fact used throughout: the pitch kinematics ``theta_dot' = u``,
``theta' = theta_dot`` are integrated exactly by RK4, so the terminal
constraint ``psi`` is *affine* in the control. The influence co-states ``R`` of
Eq. (20) are therefore the same at every iterate, and a linearised constraint
correction is achieved exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from scipy.linalg import solve_banded

from ..plant import Plant, mgk_jacobians, mgk_terms
from ..simulation import RK4Result, TimeGrid, rk4_run

__all__ = ["DiscreteProblem", "StepDerivatives", "Iterate", "evaluate", "backtrack", "converged", "record",
           "DEFAULT_TOL"]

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
        self.dt = np.asarray(grid.dt, dtype=float)      # piecewise uniform: nodes at the gust events
        # Gust averages at the four stages of every step: nodes, midpoint, midpoint, next node.
        self._G = np.column_stack([grid.G[:-1], grid.G_mid, grid.G_mid, grid.G[1:]])
        self._G_dot = np.column_stack([grid.G_dot[:-1], grid.G_dot_mid, grid.G_dot_mid, grid.G_dot[1:]])
        self._sqrt_w = np.sqrt(self.dt[:, None] * _STAGE_WEIGHTS / 6.0)   # (N, 4)
        self._influence: np.ndarray | None = None
        self._pattern: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def n_controls(self) -> int:
        """Number of control values (decision variables)."""
        return self.n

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
        if self._pattern is not None:
            return self._pattern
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


def evaluate(problem: DiscreteProblem, u: np.ndarray, run: RK4Result | None = None) -> Iterate:
    """Alg. I steps 1-2 and the stopping quantities of step 4 at the control ``u``."""
    run = problem.rollout(u) if run is None else run
    d = problem.derivatives(run)
    _, grad = problem.costates(d)
    psi_u = problem.influence(d)
    psi = problem.psi(run)
    return Iterate(u, run, d, grad, psi_u, psi, problem.stopping_values(grad, psi_u, psi))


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
    """Armijo backtracking on the merit ``J + rho |psi|_1``, shared by both solvers.

    ``trial(alpha)`` is the control tried at step length ``alpha``; ``slope`` is the
    merit's directional derivative at ``alpha = 0`` (only its negative part is used).
    A step is accepted only if it strictly lowers the merit, so the merit decreases
    monotonically. Trial controls that make the simulation diverge count as rejected.

    Returns
    -------
    (alpha, u, run) of the accepted step, or ``None`` when halving ``halvings`` times
    found no decrease (round-off level: the iterate cannot be improved).
    """
    merit0 = x.cost + rho * float(np.sum(np.abs(x.psi)))
    for _ in range(halvings):
        u = trial(alpha)
        run = _try_rollout(problem, u)
        if run is not None:
            merit = run.cost + rho * float(np.sum(np.abs(problem.psi(run))))
            if merit < merit0 and merit <= merit0 + armijo * alpha * min(slope, 0.0):
                return alpha, u, run
        alpha *= 0.5
    return None
