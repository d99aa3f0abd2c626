"""Bryson & Ho's gradient method (the paper's Alg. I) on the discrete problem."""

from __future__ import annotations

from typing import Any

import numpy as np

from .iterate import backtrack, converged, evaluate, record
from .problem import DEFAULT_TOL, DiscreteProblem
from .result import OptimalResult

__all__ = ["bryson_ho"]


def bryson_ho(problem: DiscreteProblem, u0: np.ndarray, *, tol: float = DEFAULT_TOL,
              max_iter: int = 2000, eps: float = 1.0, conjugate: bool = True,
              armijo: float = 1e-4) -> OptimalResult:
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
       (Eq. 23 corrected as in ``docs/problem.md``: ``df/du``, not ``dL/du``).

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
    OptimalResult
        ``u``, ``converged``, ``iterations``, ``history`` (``iteration``, ``J``,
        ``psi_norm``, ``projected_gradient``, ``step``), ``message`` and ``stopping``.
    """
    if not 0.0 < eps <= 1.0:
        raise ValueError(f"eps must be in (0, 1], got {eps!r}")
    if not problem.terminal.is_fixed or len(problem.constraints) > 1:
        extra = ", ".join(c.name for c in problem.constraints[1:])
        raise ValueError("method 'bryson-ho' is the paper's Alg. I: fixed terminal condition and no other "
                         "constraint only; use method 'newton' for terminal tolerances, targets, free ends"
                         + (f" and {extra}" if extra else ", u_max, rate limits or an envelope"))
    x = evaluate(problem, np.array(u0, dtype=float), tol=tol)
    dt = problem.weight               # the control's quadrature weight: the step for a held control
    history: list[dict[str, Any]] = []
    d_prev = g_prev = None
    since_restart = 0
    done = False
    message = f"iteration limit {max_iter} reached"
    for it in range(max_iter + 1):
        if converged(x, tol):
            done, message = True, "stopping test met"
            record(history, it, x, step=0.0)
            break
        if it == max_iter:
            record(history, it, x, step=0.0)
            break
        # Step 3 (Eq. 21) with Xi = 1: continuous co-state quantities are discrete ones / weight.
        Fu = problem.influence(x.d) / dt[:, None]     # R^T f_u  (t_k)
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
        u_cur = x.u
        step = backtrack(problem, x, lambda a: u_cur + a * direction + correction, alpha=alpha,
                         slope=slope, rho=rho, armijo=armijo)
        record(history, it, x, step=step[0] if step is not None else 0.0)
        if step is None:                 # no decrease possible: round-off level
            message = "line search found no decrease (round-off level)"
            break
        d_prev, g_prev = direction, g_proj
        x = evaluate(problem, step[1], step[2], tol=tol)
    return OptimalResult(u=x.u, converged=done, iterations=len(history) - 1, history=history,
                         message=message, stopping={**x.stop, "tol": tol})


