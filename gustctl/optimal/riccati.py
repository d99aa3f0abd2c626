"""The subproblem in stage-wise form, solved by a Riccati recursion in ``O(N)`` with small dense blocks.

The Gauss-Newton subproblem (:mod:`gustctl.optimal.qp`) is an optimal-control problem of its
own. Written per *stage* (a sample of a held control, a step of a piecewise-linear one) it is

    minimise   sum_j 1/2 [X_j; v_j]^T H_j [X_j; v_j] + h_j . [X_j; v_j] + 1/2 X_M^T H_M X_M + h_M . X_M
    subject to X_{j+1} = F_j X_j + G_j v_j,   E X_M = e,   lo <= rows <= hi

with one scalar control ``v_j`` per stage and an augmented state ``X_j = [dx, u_prev]`` (the
state at the stage's first node and the control before it, so that a rate limit is a row of one
stage): for a held control ``v_j = dp_j`` and ``F_j``, ``G_j``, ``H_j`` compose the RK4 steps of
sample ``j``; for a piecewise-linear one ``X_k = [dx_k, dw_k]`` and ``v_k = dw_{k+1}`` (``dw_0``
free). Every built-in constraint row then acts on one stage (:class:`StageForm` maps them; a
row it cannot map leaves the banded KKT system of :mod:`gustctl.optimal.kkt` as the only
solver).

An interior point adds its barrier ``Sigma a a^T`` to the stage Hessians, so each of its
iterations is one backward Riccati sweep (the factorisation, with the terminal multipliers
``nu`` carried along as extra columns) and one forward sweep per right-hand side: for the
3-state model about 0.3 ms for 2000 stages, against 3 ms for an LU of the banded system.
"""

from __future__ import annotations

import numpy as np

from ..simulation import compile_on_first_call

__all__ = ["StageForm"]


@compile_on_first_call
def _map_rows(node, cx, wstep, wc, control_of_step, node_stage, linear, M, stage, coef) -> bool:
    """Each row's stage (``-1``: none) and its coefficients on ``[X_j; v_j]`` (:class:`StageForm`):
    held, ``u_j`` is the stage's control and ``u_(j-1)`` its state's last entry; linear, ``w_k`` is
    stage ``k``'s state entry and ``w_(k+1)`` its control. Returns whether every row has a stage."""
    nx = cx.shape[1]
    n = nx + 1
    all_ok = True
    for r in range(node.size):
        has_node = node[r] >= 0
        ctrl0 = -1
        ctrl1 = -1
        used0 = wstep[r, 0] >= 0 and wc[r, 0] != 0.0
        used1 = wstep[r, 1] >= 0 and wc[r, 1] != 0.0
        if used0:
            ctrl0 = control_of_step[wstep[r, 0]]
        if used1:
            ctrl1 = control_of_step[wstep[r, 1]]
        if has_node:
            j = node_stage[node[r]]
            ok = j >= 0
        elif used0 or used1:
            if linear:
                j = min(ctrl0 if used0 else 1 << 62, ctrl1 if used1 else 1 << 62)
            else:
                j = max(ctrl0, ctrl1)
            ok = True
        else:
            j = -1
            ok = False
        if has_node and ok:
            for a in range(nx):
                coef[r, a] = cx[r, a]
        for m in range(2):
            u = (used0 if m == 0 else used1) and ok
            if not u:
                continue
            c = ctrl0 if m == 0 else ctrl1
            in_state = (c == j) if linear else (c == j - 1)
            is_control = ((c == j + 1) if linear else (c == j)) and not in_state
            if in_state:
                coef[r, nx] += wc[r, m]
            elif is_control:
                coef[r, n] += wc[r, m]
            else:
                ok = False
        if ok and j == M and coef[r, n] != 0.0:
            ok = False
        stage[r] = j if ok else -1
        all_ok = all_ok and ok
    return all_ok


@compile_on_first_call
def _assemble_held(A, B, r, Cx, Cu, Q, first, weight, mu, F, G, H, h):
    """Stage data of a held control: compose the RK4 steps of each sample (module notes); ``Q`` the
    steps' second-order terms (zeros for Gauss-Newton), mapped by ``z_k = (Phi X + Gam v, v, v)``."""
    M = first.size - 1
    nx = A.shape[1]
    n = nx + 1
    Phi = np.zeros((nx, nx))
    Gam = np.zeros(nx)
    Lx = np.zeros((4, nx))
    Lu = np.zeros(4)
    tmp = np.zeros((nx, nx))
    T = np.zeros((nx + 2, n + 1))
    QT = np.zeros((nx + 2, n + 1))
    for j in range(M):
        for a in range(nx):
            Gam[a] = 0.0
            for b in range(nx):
                Phi[a, b] = 1.0 if a == b else 0.0
        for k in range(first[j], first[j + 1]):
            for a in range(nx):
                for b in range(nx):
                    T[a, b] = Phi[a, b]
                T[a, n] = Gam[a]
            T[nx, n] = 1.0
            T[nx + 1, n] = 1.0
            for a in range(nx + 2):
                for b in range(n + 1):
                    v = 0.0
                    for c in range(nx + 2):
                        v += Q[k, a, c] * T[c, b]
                    QT[a, b] = v
            for a in range(n + 1):
                for b in range(n + 1):
                    v = 0.0
                    for c in range(nx + 2):
                        v += T[c, a] * QT[c, b]
                    H[j, a, b] += v
            for i in range(4):
                s = Cu[k, 0, i]
                for b in range(nx):
                    v = 0.0
                    for a in range(nx):
                        v += Cx[k, i, a] * Phi[a, b]
                    Lx[i, b] = v
                    s += Cx[k, i, b] * Gam[b]
                Lu[i] = s
            for i in range(4):
                ri = r[k, i]
                for a in range(nx):
                    h[j, a] += Lx[i, a] * ri
                    H[j, a, n] += Lx[i, a] * Lu[i]
                    for b in range(nx):
                        H[j, a, b] += Lx[i, a] * Lx[i, b]
                h[j, n] += Lu[i] * ri
                H[j, n, n] += Lu[i] * Lu[i]
            for a in range(nx):               # Phi <- A_k Phi, Gam <- A_k Gam + B_k
                g = B[k, 0, a]
                for b in range(nx):
                    g += A[k, a, b] * Gam[b]
                    v = 0.0
                    for c in range(nx):
                        v += A[k, a, c] * Phi[c, b]
                    tmp[a, b] = v
                Lu[a] = g
            for a in range(nx):
                Gam[a] = Lu[a]
                for b in range(nx):
                    Phi[a, b] = tmp[a, b]
        for a in range(nx):
            H[j, n, a] = H[j, a, n]
            G[j, a] = Gam[a]
            for b in range(nx):
                F[j, a, b] = Phi[a, b]
        G[j, nx] = 1.0
        H[j, n, n] += mu * weight[j]


@compile_on_first_call
def _assemble_linear(A, B, r, Cx, Cu, Q, weight, mu, F, G, H, h, HM):
    """Stage data of a piecewise-linear control: stage ``k`` is step ``k`` (module notes); ``Q`` the
    steps' second-order terms, in the stage's own coordinates ``(dx_k, dw_k, dw_{k+1})``."""
    N = A.shape[0]
    nx = A.shape[1]
    n = nx + 1
    L = np.zeros((4, n + 1))
    for k in range(N):
        for i in range(4):
            for a in range(nx):
                L[i, a] = Cx[k, i, a]
            L[i, nx] = Cu[k, 0, i]
            L[i, n] = Cu[k, 1, i]
        for a in range(n + 1):
            s = 0.0
            for i in range(4):
                s += L[i, a] * r[k, i]
            h[k, a] = s
            for b in range(n + 1):
                s = 0.0
                for i in range(4):
                    s += L[i, a] * L[i, b]
                H[k, a, b] = s + Q[k, a, b]
        H[k, nx, nx] += mu * weight[k]
        for a in range(nx):
            for b in range(nx):
                F[k, a, b] = A[k, a, b]
            F[k, a, nx] = B[k, 0, a]
            G[k, a] = B[k, 1, a]
        G[k, nx] = 1.0
    HM[nx, nx] += mu * weight[N]


@compile_on_first_call
def _add_rows(H, HM, stage, coef, weight, M):
    """The interior point's barrier Hessian: ``H += w a a^T`` for each row (``stage == M``: the
    terminal state; ``weight == 0``: not a barrier row)."""
    n1 = coef.shape[1]
    for i in range(stage.size):
        w = weight[i]
        if w == 0.0:
            continue
        j = stage[i]
        if j < M:
            for a in range(n1):
                ca = coef[i, a]
                if ca == 0.0:
                    continue
                for b in range(n1):
                    H[j, a, b] += w * ca * coef[i, b]
        else:
            for a in range(n1 - 1):
                ca = coef[i, a]
                if ca == 0.0:
                    continue
                for b in range(n1 - 1):
                    HM[a, b] += w * ca * coef[i, b]


@compile_on_first_call
def _add_targets(h, hM, stage, coef, weight, target, M):
    """The linear part of :func:`_add_rows`: ``h -= w c a`` only."""
    n1 = coef.shape[1]
    for i in range(stage.size):
        w = weight[i]
        if w == 0.0:
            continue
        j = stage[i]
        c = target[i]
        if j < M:
            for a in range(n1):
                h[j, a] -= w * c * coef[i, a]
        else:
            for a in range(n1 - 1):
                hM[a] -= w * c * coef[i, a]


@compile_on_first_call
def _factor(F, G, H, HM, Et, fixed, L, K, Hvv, Hbx, gpi, Acl, kap, P0, Pi0, Ps, Pis, top):
    """Backward Riccati sweep: feedback ``K``, pivots ``Hvv``, closed loop ``Acl = F + G K`` and the
    terminal multipliers' columns ``kap``; ``P0``, ``Pi0`` the first stage's value function.
    A ``fixed`` stage's control is not chosen but given, ``v_j = L_j X_j + c_j`` (a held row of an
    active set): ``K_j = L_j``, ``kap_j = 0``. ``Hbx``, ``Hvv`` and ``gpi = G_j^T Pi_(j+1)`` are kept
    for the linear sweep and the multipliers, the value function ``Ps[j]``, ``Pis[j]`` of every stage
    to restart from. The sweep runs from stage ``top`` down (``M - 1``: all of it; lower: the stages
    above it are those of an earlier sweep, from ``Ps[top + 1]``, ``Pis[top + 1]``). Returns False if
    a free stage's pivot is not positive (the subproblem is not convex there)."""
    M, n = G.shape
    me = Et.shape[1]
    P = HM.copy() if top == M - 1 else Ps[top + 1].copy()
    Pi = Et.copy() if top == M - 1 else Pis[top + 1].copy()
    for a in range(n):
        for b in range(n):
            Ps[M, a, b] = HM[a, b]
        for m in range(me):
            Pis[M, a, m] = Et[a, m]
    FG = np.zeros((n, n + 1))
    PFG = np.zeros((n, n + 1))
    Hb = np.zeros((n + 1, n + 1))
    Pn = np.zeros((n, n))
    Pin = np.zeros((n, me))
    for j in range(top, -1, -1):
        for a in range(n):
            for b in range(n):
                FG[a, b] = F[j, a, b]
            FG[a, n] = G[j, a]
        for a in range(n):
            for b in range(n + 1):
                s = 0.0
                for c in range(n):
                    s += P[a, c] * FG[c, b]
                PFG[a, b] = s
        for a in range(n + 1):
            for b in range(a, n + 1):
                s = H[j, a, b]
                for c in range(n):
                    s += FG[c, a] * PFG[c, b]
                Hb[a, b] = s
                Hb[b, a] = s
        hvv = Hb[n, n]
        Hvv[j] = hvv
        for a in range(n):
            Hbx[j, a] = Hb[n, a]
        for m in range(me):
            s = 0.0
            for a in range(n):
                s += G[j, a] * Pi[a, m]
            gpi[j, m] = s
        if fixed[j]:
            for a in range(n):
                K[j, a] = L[j, a]
            for a in range(n):
                for b in range(a, n):
                    v = Hb[a, b] + Hb[a, n] * L[j, b] + L[j, a] * Hb[n, b] + L[j, a] * hvv * L[j, b]
                    Pn[a, b] = v
                    Pn[b, a] = v
            for m in range(me):
                kap[j, m] = 0.0
        else:
            if not hvv > 0.0:
                return False
            for a in range(n):
                K[j, a] = -Hb[n, a] / hvv
            for a in range(n):
                for b in range(a, n):
                    v = Hb[a, b] - Hb[a, n] * Hb[n, b] / hvv
                    Pn[a, b] = v
                    Pn[b, a] = v
            for m in range(me):
                kap[j, m] = -gpi[j, m] / hvv
        for a in range(n):
            for b in range(n):
                Acl[j, a, b] = F[j, a, b] + G[j, a] * K[j, b]
        for m in range(me):
            for b in range(n):
                s = 0.0
                for a in range(n):
                    s += Acl[j, a, b] * Pi[a, m]
                Pin[b, m] = s
        for a in range(n):
            for b in range(n):
                P[a, b] = Pn[a, b]
                Ps[j, a, b] = Pn[a, b]
            for m in range(me):
                Pi[a, m] = Pin[a, m]
                Pis[j, a, m] = Pin[a, m]
    for a in range(n):
        for b in range(n):
            P0[a, b] = P[a, b]
        for m in range(me):
            Pi0[a, m] = Pi[a, m]
    return True


@compile_on_first_call
def _linear(G, K, Hvv, Hbx, Acl, fixed, c, h, hM, kff, gp, p0):
    """Backward sweep of the linear terms: ``kff_j`` (with ``nu = 0``; a ``fixed`` stage's ``c_j``),
    ``gp_j = G_j^T p_(j+1)`` and the first stage's ``p0``."""
    M, n = G.shape
    p = hM.copy()
    pn = np.zeros(n)
    for j in range(M - 1, -1, -1):
        hv = h[j, n]
        s = 0.0
        for a in range(n):
            s += G[j, a] * p[a]
        gp[j] = s
        if fixed[j]:
            f = c[j]
            kff[j] = f
            for b in range(n):
                v = h[j, b] + K[j, b] * hv + (Hbx[j, b] + K[j, b] * Hvv[j]) * f
                for a in range(n):
                    v += Acl[j, a, b] * p[a]
                pn[b] = v
        else:
            kff[j] = -(hv + s) / Hvv[j]
            for b in range(n):
                v = h[j, b] + K[j, b] * hv
                for a in range(n):
                    v += Acl[j, a, b] * p[a]
                pn[b] = v
        for b in range(n):
            p[b] = pn[b]
    for a in range(n):
        p0[a] = p[a]


@compile_on_first_call
def _forward(K, Acl, G, kff, kap, nu, X0, X, v):
    """``v_j = K X_j + kff_j + kap_j nu``, ``X_{j+1} = Acl X_j + G (kff_j + kap_j nu)``."""
    M, n = G.shape
    me = kap.shape[1]
    for a in range(n):
        X[0, a] = X0[a]
    for j in range(M):
        f = kff[j]
        for m in range(me):
            f += kap[j, m] * nu[m]
        s = f
        for b in range(n):
            s += K[j, b] * X[j, b]
        v[j] = s
        for a in range(n):
            s = G[j, a] * f
            for b in range(n):
                s += Acl[j, a, b] * X[j, b]
            X[j + 1, a] = s
    return X


@compile_on_first_call
def _sensitivity(Acl, G, kap, Xi0, XiM):
    """``d X_M / d nu``: ``Xi_{j+1} = Acl Xi_j + G kap_j``."""
    M, n = G.shape
    me = kap.shape[1]
    Xi = Xi0.copy()
    Xn = np.zeros((n, me))
    for j in range(M):
        for a in range(n):
            for m in range(me):
                s = G[j, a] * kap[j, m]
                for b in range(n):
                    s += Acl[j, a, b] * Xi[b, m]
                Xn[a, m] = s
        for a in range(n):
            for m in range(me):
                Xi[a, m] = Xn[a, m]
    for a in range(n):
        for m in range(me):
            XiM[a, m] = Xi[a, m]


class StageForm:
    """The stage-wise form of a problem's subproblems (module docstring), or ``supported = False``.

    Parameters
    ----------
    problem : DiscreteProblem
        Its control representation and constraint rows fix the stages and where each row acts.

    Attributes
    ----------
    supported : bool
        Whether every row acts on one stage (equalities on the last state only).
    M : int
        Number of stages.
    """

    def __init__(self, problem) -> None:
        P = problem
        # What the subproblems need of the problem (no reference back to it: the problem holds
        # its stage form, and a cycle would wait for the garbage collector).
        self.n_steps = P.n
        self.weight = np.asarray(P.weight, float)
        nx = P.nx
        self.n = n = nx + 1
        self.linear = P.u_interpolation == "linear"
        R = P.rows
        if self.linear:
            self.M = M = P.n
            node_stage = np.arange(P.n + 1)
            control_of_step = np.arange(P.n + 1)
        else:
            first = np.flatnonzero(np.concatenate(([True], P.j0[1:] != P.j0[:-1])))
            self.first = np.append(first, P.n).astype(np.int64)
            self.M = M = first.size
            node_stage = np.full(P.n + 1, -1)
            node_stage[first] = np.arange(M)
            node_stage[P.n] = M
            control_of_step = np.append(P.j0, -1)
        # Each row's stage and its coefficients on [X_j; v_j] (a row reads at most one node and
        # two step controls).
        stage = np.empty(R.size, np.int64)
        coef = np.zeros((R.size, n + 1))
        ok = _map_rows(np.asarray(R.node, np.int64), np.ascontiguousarray(R.cx, dtype=float),
                       np.ascontiguousarray(R.wstep, dtype=np.int64), np.ascontiguousarray(R.wc, dtype=float),
                       np.asarray(control_of_step, np.int64), np.asarray(node_stage, np.int64), self.linear, M,
                       stage, coef)
        eq = P.equality
        self.supported = bool(ok and np.all(stage[eq] == M))
        self.stage = stage
        self.coef = coef
        self.eq = np.flatnonzero(eq)
        self.Et = np.ascontiguousarray(coef[self.eq, :n].T)          # (n, m_e)
        self._no_curvature = None
        #: The last settled stage-wise active set ``(active, data, factorisation)``
        #: (:func:`gustctl.optimal.qp._pdas_stages`), or ``None``.
        self.settled = None

    # ---- per subproblem -----------------------------------------------------------
    def assemble(self, d, mu: float, *, metric: bool = False, curvature: np.ndarray | None = None):
        """The stage data ``(F, G, H, h, HM, hM)`` of the subproblem at derivatives ``d``.

        ``curvature``: the steps' second-order terms (:meth:`DiscreteProblem.curvature`), added to
        the Gauss-Newton Hessian. ``metric=True``: the Hessian is the control metric ``W`` alone
        (``mu`` ignored), the system of the gradient's projection (the optimality test)."""
        M, n = self.M, self.n
        F, G = np.zeros((M, n, n)), np.zeros((M, n))
        H, h = np.zeros((M, n + 1, n + 1)), np.zeros((M, n + 1))
        HM, hM = np.zeros((n, n)), np.zeros(n)
        if curvature is None or metric:
            if self._no_curvature is None:          # read only by the kernels
                self._no_curvature = np.zeros((self.n_steps, n + 1, n + 1))
            Q = self._no_curvature
        else:
            Q = np.ascontiguousarray(curvature)
        if self.linear:
            _assemble_linear(d.A, d.B, d.r, d.Cx, d.Cu, Q, self.weight, float(mu), F, G, H, h, HM)
        else:
            _assemble_held(d.A, d.B, d.r, d.Cx, d.Cu, Q, self.first, self.weight, float(mu), F, G, H, h)
        if metric:
            H[:] = 0.0
            HM[:] = 0.0
            w = self.weight
            if self.linear:
                H[:, n - 1, n - 1] = w[:-1]
                HM[n - 1, n - 1] = w[-1]
            else:
                H[:, n, n] = w
        return F, G, H, h, HM, hM

    def row_values(self, X: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Each row's value ``a . X_j + b v_j`` on a stage trajectory (the rows' change)."""
        j = self.stage
        vj = np.where(j < self.M, v[np.minimum(j, self.M - 1)], 0.0)
        return np.einsum("ra,ra->r", self.coef[:, :self.n], X[j]) + self.coef[:, self.n] * vj

    def controls(self, X: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The step ``dp`` of the decision variables from a stage trajectory."""
        return np.r_[X[0, self.n - 1], v] if self.linear else v.copy()

    def factor(self, data, barrier: np.ndarray, fixed: np.ndarray | None = None, L: np.ndarray | None = None,
               Et: np.ndarray | None = None, previous: dict | None = None):
        """The Riccati factorisation of the stage data with ``barrier[i] a_i a_i^T`` added for each row
        (0: none; equalities are always held); the stages ``fixed`` (a held row's ``v_j = L_j X_j +
        c_j``) and the terminal rows ``Et`` (default the equalities) as :func:`_factor` takes them.
        ``previous``: a factorisation of the same ``data`` without barriers (an active set's last
        pass), whose sweep is kept above the last stage where ``fixed``, ``L`` or the terminal rows
        differ. Returns ``None`` if not convex."""
        F, G, H, h, HM, hM = data
        if np.any(barrier > 0):
            Hb, HMb = H.copy(), HM.copy()
            _add_rows(Hb, HMb, self.stage, self.coef, np.where(barrier > 0, barrier, 0.0), self.M)
        else:                           # the sweep reads H, HM only
            Hb, HMb = H, HM
        M, n = self.M, self.n
        Et = self.Et if Et is None else Et
        me = Et.shape[1]
        fixed = np.zeros(M, np.bool_) if fixed is None else fixed
        L = np.zeros((M, n)) if L is None else L
        top = M - 1
        if (previous is not None and not np.any(barrier > 0) and not np.any(previous["barrier"] > 0)
                and previous["Et"].shape == Et.shape and np.array_equal(previous["Et"], Et)):
            changed = np.flatnonzero((previous["fixed"] != fixed) | np.any(previous["L"] != L, axis=1))
            top = int(changed[-1]) if changed.size else -1
        if top < M - 1:
            K, Hvv, Acl = previous["K"].copy(), previous["Hvv"].copy(), previous["Acl"].copy()
            Hbx, gpi, kap = previous["Hbx"].copy(), previous["gpi"].copy(), previous["kap"].copy()
            Ps, Pis = previous["Ps"].copy(), previous["Pis"].copy()
            P0, Pi0 = previous["P0"].copy(), previous["Pi0"].copy()
        else:
            K, Hvv, Acl = np.zeros((M, n)), np.zeros(M), np.zeros((M, n, n))
            Hbx, gpi = np.zeros((M, n)), np.zeros((M, me))
            kap, P0, Pi0 = np.zeros((M, me)), np.zeros((n, n)), np.zeros((n, me))
            Ps, Pis = np.zeros((M + 1, n, n)), np.zeros((M + 1, n, me))
        # (top == -1 below M - 1: nothing changed, the previous sweep is the factorisation)
        if (top >= 0 or top == M - 1) and not _factor(F, G, Hb, HMb, Et, fixed, L, K, Hvv, Hbx, gpi, Acl, kap, P0,
                                                      Pi0, Ps, Pis, top):
            return None
        Xi0 = np.zeros((n, me))
        if self.linear:                                 # dw_0 is free: minimise the first value function
            if not P0[n - 1, n - 1] > 0:
                return None
            Xi0[n - 1] = -Pi0[n - 1] / P0[n - 1, n - 1]
        XiM = np.zeros((n, me))
        _sensitivity(Acl, G, kap, Xi0, XiM)
        S = Et.T @ XiM
        return {"K": K, "Hvv": Hvv, "Hbx": Hbx, "gpi": gpi, "Acl": Acl, "kap": kap, "P0": P0, "Pi0": Pi0,
                "Xi0": Xi0, "S": S, "barrier": barrier, "fixed": fixed, "L": L, "Et": Et, "Ps": Ps, "Pis": Pis}

    def solve(self, data, fac, target: np.ndarray, e: np.ndarray, c: np.ndarray | None = None):
        """The stage trajectory for the rows' barrier targets ``target`` (``h -= barrier c a``), the
        terminal rows ``E X_M = e`` (the factorisation's ``Et``) and the fixed stages' ``c``;
        returns ``(X, v, nu)`` (and keeps ``gp`` in ``fac`` for :meth:`multipliers`)."""
        F, G, H, h, HM, hM = data
        if np.any(fac["barrier"] > 0):
            hb, hMb = h.copy(), hM.copy()
            _add_targets(hb, hMb, self.stage, self.coef, np.where(fac["barrier"] > 0, fac["barrier"], 0.0), target,
                         self.M)
        else:
            hb, hMb = h, hM
        M, n = self.M, self.n
        Et = fac["Et"]
        kff, gp, p0 = np.zeros(M), np.zeros(M), np.zeros(n)
        _linear(G, fac["K"], fac["Hvv"], fac["Hbx"], fac["Acl"], fac["fixed"], np.zeros(M) if c is None else c,
                hb, hMb, kff, gp, p0)
        fac["gp"], fac["h"] = gp, hb
        me = Et.shape[1]
        X0 = np.zeros(n)
        if self.linear:
            X0[n - 1] = -p0[n - 1] / fac["P0"][n - 1, n - 1]
        X, v = np.zeros((M + 1, n)), np.zeros(M)
        nu = np.zeros(me)
        if me:
            _forward(fac["K"], fac["Acl"], G, kff, fac["kap"], nu, X0, X, v)
            nu = np.linalg.solve(fac["S"], e - Et.T @ X[M])
            X0 = X0 + fac["Xi0"] @ nu
        _forward(fac["K"], fac["Acl"], G, kff, fac["kap"], nu, X0, X, v)
        return X, v, nu

    def stage_gradient(self, fac, X: np.ndarray, v: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """``d(cost + terminal multipliers' term) / d v_j`` at a solution of :meth:`solve`, per stage: zero
        at a free stage, what a fixed stage's held row must balance (its multiplier times its
        coefficient, with the sign of ``grad + rows^T mult = 0``)."""
        j = np.arange(self.M)
        return (np.einsum("ja,ja->j", fac["Hbx"], X[:-1]) + fac["Hvv"] * v + fac["h"][j, self.n] + fac["gp"]
                + fac["gpi"] @ nu)
