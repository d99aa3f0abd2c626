"""The KKT linear algebra of a Gauss-Newton step: one banded system, its pattern built once.

The subproblem of a step (:func:`gustctl.optimal.newton.newton`) is the linear-quadratic
problem

    minimise   sum_k 1/2 |r_k + Cx_k dx_k + Cu_k dw|^2 + mu/2 sum w dw^2
    subject to dx_{k+1} = A_k dx_k + B_k0 dw_k + B_k1 dw_{k+1},   dx_0 = 0,
               dw_k = dw_(k-1) inside a sample (a held control),
               each held row i of the constraints at its bound:  row_i(x + dx, w + dw) = bound_i

kept in stage-wise form (``x`` not eliminated), so that its KKT matrix is banded with a band of
about a dozen and one LU costs ``O(N)``. Variables are ordered step by step,
``[w_k, t_k, (rows of step k), lambda_{k+1}, dx_{k+1}, (rows of node k+1)]``, then ``w_N`` and its
rows: ``w_k`` the control seen at the start of step ``k``, ``t_k`` the multiplier of the tie
``dw_k = dw_(k-1)`` (an identity row where there is none), ``lambda`` the dynamics multipliers.
Each constraint row (:mod:`gustctl.optimal.constraints`) has a multiplier slot placed just after
the last variable it touches; a row that is not held has an identity row there (multiplier 0),
so the pattern never changes with the active set.

The same matrix with the Gauss-Newton Hessian replaced by the control metric ``W`` solves the
projection of the gradient on the held rows' tangent space (the first-order optimality test,
:meth:`KKTSystem.values` with ``gauss_newton=False``).
"""

from __future__ import annotations

import numpy as np

from ..simulation import compile_on_first_call
from .constraints import ActiveSet

__all__ = ["KKTSystem"]


@compile_on_first_call
def _scatter_add(index: np.ndarray, values: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[index] += values`` with repeated indices summed in order (``np.bincount``, without its
    pass over the mostly empty band storage)."""
    for i in range(index.size):
        out[index[i]] += values[i]
    return out


@compile_on_first_call
def _band_factor(ab: np.ndarray, kl: int, ku: int, ipiv: np.ndarray) -> int:
    """LAPACK ``gbtrf`` in place: LU with partial pivoting of the band matrix ``ab`` (``gbsv``
    storage, ``kl`` spare rows on top), pivots in ``ipiv``. Returns ``info`` (``j > 0``: the pivot
    ``U[j-1, j-1]`` is exactly zero).

    The unblocked algorithm LAPACK itself uses for a band this narrow (``dgbtf2``), compiled: the
    ~8 N columns cost four small BLAS calls each in LAPACK."""
    m = ab.shape[1]
    kv = kl + ku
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
    return info


@compile_on_first_call
def _band_substitute(ab: np.ndarray, kl: int, ku: int, ipiv: np.ndarray, b: np.ndarray) -> None:
    """LAPACK ``gbtrs``: ``b`` overwritten by the solution, from the factors of :func:`_band_factor`."""
    m = ab.shape[1]
    kv = kl + ku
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


class KKTSystem:
    """The banded KKT matrix of a problem's subproblems: pattern (built once) and per-iterate values.

    Parameters
    ----------
    problem : DiscreteProblem
        Its grid, control representation, state size and constraint rows fix the pattern.
    """

    def __init__(self, problem) -> None:
        P = problem
        n, nx = P.n, P.nx
        rows = P.rows
        n_rows = rows.size
        blk = 2 + 2 * nx
        k = np.arange(n)
        base_w = np.r_[blk * k, blk * n]
        base_t = blk * k + 1
        base_lam = blk * k[:, None] + 2 + np.arange(nx)           # lambda_{k+1}
        base_dx = blk * k[:, None] + 2 + nx + np.arange(nx)       # dx_{k+1}
        n_base = blk * n + 1
        # A row's slot follows the last variable it touches.
        anchor = np.full(n_rows, -1)
        has_x = rows.node >= 1
        anchor[has_x] = base_dx[rows.node[has_x] - 1, nx - 1]
        for m in range(2):
            used = (rows.wstep[:, m] >= 0) & (rows.wc[:, m] != 0)
            anchor[used] = np.maximum(anchor[used], base_w[rows.wstep[used, m]])
        if np.any(anchor < 0):
            raise ValueError("a constraint row touches no decision variable")
        keys = np.r_[2 * np.arange(n_base), 2 * anchor + 1]
        order = np.argsort(keys, kind="stable")
        pos = np.empty(n_base + n_rows, dtype=int)
        pos[order] = np.arange(n_base + n_rows)
        self.m = n_base + n_rows
        self.iw = pos[base_w]                                     # w_0 .. w_N
        it = pos[base_t]
        il = pos[base_lam]
        ix = pos[base_dx]                                         # dx_1 .. dx_N
        self.ix = ix
        self.islot = pos[n_base + np.arange(n_rows)]
        self.nx = nx
        linear = P.u_interpolation == "linear"
        self.linear = linear
        if linear:
            self.tie = np.zeros(n)
            self.first = np.arange(n + 1)
        else:
            s = P.j0
            self.tie = np.r_[0.0, (np.diff(s) == 0).astype(float)]
            self.first = np.flatnonzero(np.r_[True, np.diff(s) > 0])   # the first step of each sample
        iw0, iw1 = self.iw[:-1], self.iw[1:]
        r_list, c_list = [], []

        def add(r, c):
            r, c = np.broadcast_arrays(r, c)
            r_list.append(r.ravel())
            c_list.append(c.ravel())
        # Order as the values are produced in `values`.
        add(iw0, iw0); add(iw1, iw1); add(iw0, iw1); add(iw1, iw0)              # noqa: E702  H_ww
        add(iw0[1:, None], ix[:-1]); add(ix[:-1], iw0[1:, None])                 # noqa: E702  H_wx, w_k
        add(iw1[1:, None], ix[:-1]); add(ix[:-1], iw1[1:, None])                 # noqa: E702  H_wx, w_{k+1}
        add(ix[:-1, :, None], ix[:-1, None, :])                                  # H_xx
        add(self.iw, self.iw)                                                    # Levenberg / metric
        add(iw0[:, None], il); add(il, iw0[:, None])                             # noqa: E702  B0
        add(iw1[:, None], il); add(il, iw1[:, None])                             # noqa: E702  B1
        add(il[1:, :, None], ix[:-1, None, :]); add(ix[:-1, None, :], il[1:, :, None])   # noqa: E702  A
        add(il, ix); add(ix, il)                                                 # noqa: E702  -I
        add(it, iw0); add(iw0, it); add(it[1:], iw0[:-1]); add(iw0[:-1], it[1:]); add(it, it)  # noqa: E702 ties
        self._n_fixed = sum(r.size for r in r_list)
        # Constraint rows: (slot, var) entries (masked by the active set), (var, slot), slot diagonals.
        e_row, e_var, e_coef = [], [], []
        for a in range(nx):
            sel = np.flatnonzero(has_x & (rows.cx[:, a] != 0))
            e_row.append(sel)
            e_var.append(ix[rows.node[sel] - 1, a])
            e_coef.append(rows.cx[sel, a])
        for m in range(2):
            sel = np.flatnonzero((rows.wstep[:, m] >= 0) & (rows.wc[:, m] != 0))
            e_row.append(sel)
            e_var.append(self.iw[rows.wstep[sel, m]])
            e_coef.append(rows.wc[sel, m])
        self.e_row, self.e_var, self.e_coef = (np.concatenate(v) for v in (e_row, e_var, e_coef))
        e_slot = self.islot[self.e_row]
        add(e_slot, self.e_var); add(self.e_var, e_slot); add(self.islot, self.islot)   # noqa: E702
        self.rows_, self.cols_ = np.concatenate(r_list), np.concatenate(c_list)
        self.band = int(np.max(np.abs(self.rows_ - self.cols_)))
        # Flat index of each entry in LAPACK gbsv band storage (row 2 band + i - j of a (3 band + 1, m)
        # array), column-major: LAPACK's own order, so gbsv does not copy the matrix (half its time).
        self.lin_gbsv = (3 * self.band + 1) * self.cols_ + 2 * self.band + self.rows_ - self.cols_
        self.irhs_x = ix[:-1].ravel()
        self.reg_w = P.weight if linear else np.r_[P.dt, 0.0]
        self.dummy = None if linear else self.iw[-1]         # w_N of a held control: an identity row
        ne = self.e_row.size
        self._i_row_part = self._n_fixed + np.arange(ne)
        self._i_diag = self._n_fixed + 2 * ne + np.arange(n_rows)
        self._fixed_rows = self._constant_values()

    def _constant_values(self) -> np.ndarray:
        """The values of the row entries (before the active-set mask) and the tie entries."""
        return np.concatenate([self.e_coef, self.e_coef, np.zeros(self.islot.size)])

    # ---- values -------------------------------------------------------------------
    def values(self, P, d, mu: float, *, gauss_newton: bool = True, curvature: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Matrix values (pattern order) and right-hand side of the subproblem at derivatives ``d``.

        ``curvature``: the second-order term per step (:meth:`DiscreteProblem.curvature`), added to
        the Gauss-Newton Hessian (a Newton step). ``gauss_newton=False``: the Hessian is the control
        metric ``W`` alone (``mu`` ignored): the system of the gradient's projection on the held rows."""
        Cx, Cu, r, A, B = d.Cx, d.Cu, d.r, d.A, d.B
        n, nx = P.n, self.nx
        if gauss_newton:
            H00 = np.einsum("ki,ki->k", Cu[:, 0], Cu[:, 0])
            H11 = np.einsum("ki,ki->k", Cu[:, 1], Cu[:, 1])
            H01 = np.einsum("ki,ki->k", Cu[:, 0], Cu[:, 1])
            Hw0x = np.einsum("ki,kia->ka", Cu[:, 0], Cx)
            Hw1x = np.einsum("ki,kia->ka", Cu[:, 1], Cx)
            Hxx = np.einsum("kia,kib->kab", Cx, Cx)
            if curvature is not None:
                Q = curvature
                H00, H11, H01 = H00 + Q[:, nx, nx], H11 + Q[:, nx + 1, nx + 1], H01 + Q[:, nx, nx + 1]
                Hw0x, Hw1x, Hxx = Hw0x + Q[:, nx, :nx], Hw1x + Q[:, nx + 1, :nx], Hxx + Q[:, :nx, :nx]
            Hw0x, Hw1x, Hxx = Hw0x[1:].ravel(), Hw1x[1:].ravel(), Hxx[1:].ravel()
            reg = mu * self.reg_w
        else:
            H00 = H11 = H01 = np.zeros(n)
            Hw0x = Hw1x = np.zeros((n - 1) * nx)
            Hxx = np.zeros((n - 1) * nx * nx)
            reg = np.asarray(self.reg_w, float)
        if self.dummy is not None:
            reg = reg.copy()
            reg[-1] = 1.0
        tie = self.tie
        vals = np.concatenate([
            H00, H11, H01, H01, Hw0x, Hw0x, Hw1x, Hw1x, Hxx, reg,
            B[:, 0].ravel(), B[:, 0].ravel(), B[:, 1].ravel(), B[:, 1].ravel(),
            A[1:].ravel(), A[1:].ravel(), np.full(nx * n, -1.0), np.full(nx * n, -1.0),
            tie, tie, -tie[1:], -tie[1:], 1.0 - tie, self._fixed_rows,
        ])
        rhs = np.zeros(self.m)
        gw = np.einsum("kji,ki->kj", Cu, r)
        rhs[self.iw[:-1]] -= gw[:, 0]
        rhs[self.iw[1:]] -= gw[:, 1]
        rhs[self.irhs_x] = -np.einsum("ki,kia->ka", r, Cx)[1:].ravel()
        return vals, rhs

    # ---- solve ----------------------------------------------------------------------
    def factor(self, vals: np.ndarray, included: np.ndarray, slot_diag: np.ndarray):
        """LU factors of the matrix with the rows ``included`` (bool per row) coupled to the
        variables and ``slot_diag`` on their slots' diagonal (0: an equality; ``-1/Sigma``: an
        interior point's barrier); a row not included has an identity row (its multiplier 0).
        Returns ``None`` when the LU meets an exactly zero pivot."""
        v = vals.copy()
        v[self._i_row_part] *= included[self.e_row]
        v[self._i_diag] = np.where(included, slot_diag, 1.0)
        b = self.band
        buf = np.zeros((3 * b + 1) * self.m)
        ab = _scatter_add(self.lin_gbsv, v, buf).reshape(self.m, 3 * b + 1).T
        ipiv = np.empty(self.m, np.int64)
        if _band_factor(ab, b, b, ipiv) > 0:
            return None
        return ab, ipiv, included

    def substitute(self, factors, rhs: np.ndarray, slot_rhs: np.ndarray) -> np.ndarray:
        """The solution for the right-hand side ``rhs`` with ``slot_rhs`` in the included rows' slots
        (0, a zero multiplier, in the others)."""
        ab, ipiv, included = factors
        x = rhs.copy()
        x[self.islot] = np.where(included, slot_rhs, 0.0)
        _band_substitute(ab, self.band, self.band, ipiv, x)
        return x

    def solve(self, vals: np.ndarray, rhs: np.ndarray, active: ActiveSet, gap: np.ndarray) -> np.ndarray | None:
        """The solution of the system with the held rows of ``active`` at ``row + gap = 0``
        (``gap`` per row: bound minus current value; 0 for a tangent-space projection).

        Returns ``None`` when the LU meets an exactly zero pivot."""
        held = active.state != 0
        factors = self.factor(vals, held, np.zeros(held.size))
        if factors is None:
            return None
        return self.substitute(factors, rhs, np.where(held, gap, 0.0))

    def control_step(self, sol: np.ndarray) -> np.ndarray:
        """The step ``dp`` of the decision variables (one per control value)."""
        return sol[self.iw[self.first]]

    def multipliers(self, sol: np.ndarray) -> np.ndarray:
        """The rows' multipliers (0 for free rows), convention ``grad + rows^T mult = 0``."""
        return sol[self.islot]

    def row_change(self, sol: np.ndarray) -> np.ndarray:
        """The change of each row's value along the step (the rows are linear in the variables)."""
        return np.bincount(self.e_row, weights=self.e_coef * sol[self.e_var], minlength=self.islot.size)
