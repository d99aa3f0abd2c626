"""Peer MPC laws for ``bench_mpc.py``: CasADi real-time iteration, warm-started IPOPT and do-mpc.

Each is a :class:`gustctl.controllers.base.Controller` subclass, run inside gustctl's own closed
loop, and sees exactly what gustctl's ``mpc`` sees:

* the same sensors ``[C_L, theta, theta_dot]`` at the same instants, the command the actuator
  applied over the last period (``a_applied_``) for the added mass in ``C_L``;
* the same gust knowledge: a :class:`gustctl.preview.GustProbe` made with the arguments
  ``mpc`` gives it (``beyond="zero"``, noise-free), its chord averages ``G``, ``G_dot`` at the
  lattice nodes and step midpoints read with the same calls (:meth:`GustProbe.averages` on the
  sample lattice, :meth:`GustProbe.averages_at` for the last, cut sample), reading ``j`` only
  from sample ``j`` on, and the first plan made before ``t0`` with the readings taken before it
  (sample "-1"), as ``mpc`` does in ``reset``;
* the same prediction model: one RK4 step per sample (``mpc``'s lattice at these rates:
  ``_MAX_MODEL_STEP`` = 5 ms, so ``substeps_`` = 1 at 200 Hz and above), the command held over
  the step, the stage cost ``h/12 (e1^2 + 2 e2^2 + 2 e3^2 + e4^2)`` on the RK4 stages (what
  :class:`gustctl.optimal.problem.DiscreteProblem` integrates), the mGK equations written once
  in gustctl and bound to CasADi (:func:`gustctl.plant.mgk_terms` with ``xp=casadi``, as
  ``bench_constraints.py`` builds its IPOPT reference);
* the same terminal condition (``mpc``'s default: ``theta(t_f) = theta_ref``,
  ``theta_dot(t_f) = 0``, enforced as the horizon always reaches ``t_f``), the same bound.

**State estimate.** ``mpc`` runs an EKF on ``[C_L, theta, theta_dot]``. The peers take
``theta``, ``theta_dot`` as measured and invert the measured ``C_L`` for ``q`` (``C_L`` is
affine in ``q``) with the probe's ``G`` at the sample and the applied acceleration: with
noise-free sensors and the exact model both are exact up to the probe's interpolation error
(about 1e-5 of ``GR U``). This is the one place where the peers do something different from
``mpc``; it is cheaper than an EKF (microseconds).

The shrinking horizon: CasADi fixes a problem's sparsity when the solver is made (a qrqp or
IPOPT instance per horizon length would be made inside the command: ~4 ms each for qrqp). The
RTI and IPOPT peers make, at setup, one solver per size of a ladder (``m_i = ceil(16 r^i)``,
``r = 1.125``, and the full length) and pad the remaining horizon up to the next size with
zero-length steps (``h = 0``: identity, no cost) whose commands are fixed at 0, so the fixed end
lands on the state at ``t_f``; at most 12.5 % of a problem is padding. do-mpc needs one fixed
horizon: the full encounter length, with the same zero-length padding past ``t_f``
(``h`` is a time-varying parameter), see :class:`DoMPC`.
"""

from __future__ import annotations

import math
import time

import numpy as np
from _common import casadi_rk4, rk4_stage_cost

from gustctl.controllers.base import Controller
from gustctl.estimators import MAX_MODEL_STEP as _MAX_MODEL_STEP
from gustctl.plant import mgk_terms
from gustctl.preview import GustProbe
from gustctl.sensors import sample_instants

SQRT2 = math.sqrt(2.0)
#: Number of stage parameters: h, G(node), G(mid), G(next node), G_dot at the same three.
NP = 7


def ladder(n: int, ratio: float = 1.125, smallest: int = 16) -> list[int]:
    """Problem sizes (samples) made at setup; a horizon of ``m`` samples uses the smallest >= m."""
    sizes, m = [], float(smallest)
    while m < n:
        sizes.append(int(math.ceil(m)))
        m *= ratio
    return sorted(set(sizes + [n]))


class Knowledge:
    """The sample instants, prediction lattice, gust probe and state estimate of the peers."""

    def __init__(self, plant, grid, sensors, preview: float) -> None:
        T = sensors.sample_period
        if T is None:
            raise ValueError("the peers are sampled: give the sensors a sample rate")
        S = max(1, int(math.ceil(T / _MAX_MODEL_STEP - 1e-9)))
        if S != 1:
            raise ValueError(f"peers: one RK4 step per sample only (rate >= {1 / _MAX_MODEL_STEP:g} Hz); "
                             f"mpc would take {S} sub-steps at this rate")
        t0, tf = float(grid.t[0]), float(grid.t[-1])
        inst = sample_instants(t0, tf, T)
        self.n = n = inst.size
        self.period = T
        self.samples = inst
        self.nodes = np.r_[inst, tf]
        self.h = np.diff(self.nodes)
        p = plant.params
        self.plant = plant
        self.coef = plant.coefficients
        self.probe = GustProbe(plant.gust, p.chord, p.speed, preview=preview, period=T, t0=t0,
                               n_samples=n, beyond="zero", noise=0.0)
        self.readings = self.probe.readings(None)
        self.x_ref = np.asarray(plant.reference_state, float)
        self.target = np.asarray(plant.terminal_target, float)
        self.cl_ref = float(plant.cl_ref)

    def sample_of(self, t: float) -> int:
        return int(np.clip(np.floor((t - self.samples[0]) / self.period + 1e-6), 0, self.n - 1))

    def stage_params(self, k: int, j0: int) -> np.ndarray:
        """``(NP, n - j0)``: h and the gust averages of the steps ``j0 .. n - 1`` known at sample ``k``
        (on the lattice as ``mpc._gust`` reads them; the last sample's nodes and midpoint off it)."""
        n, probe, rd = self.n, self.probe, self.readings
        m = n - j0
        G = np.empty(m + 1)
        Gd = np.empty(m + 1)
        Gm = np.empty(m)
        Gdm = np.empty(m)
        on = np.arange(j0, n - 1)                  # nodes before the last sample, and their midpoints
        if on.size:
            G[:on.size], Gd[:on.size] = probe.averages(rd, k, on, 0.0)
            Gm[:on.size], Gdm[:on.size] = probe.averages(rd, k, on, 0.5)
        a, b = self.nodes[n - 1], self.nodes[n]
        Ge, Gde = probe.averages_at(rd, k, [a, b, 0.5 * (a + b)])
        G[-2:], Gd[-2:] = Ge[:2], Gde[:2]
        Gm[-1], Gdm[-1] = Ge[2], Gde[2]
        return np.vstack([self.h[j0:], G[:-1], Gm, G[1:], Gd[:-1], Gdm, Gd[1:]])

    def estimate(self, k: int, y: np.ndarray, a: float) -> np.ndarray:
        """``[theta, theta_dot, q]`` from the measurements at sample ``k``: ``q`` from ``C_L``."""
        G, Gd = self.probe.averages(self.readings, k, np.array([k]))
        th, thd = float(y[1]), float(y[2])
        cl0 = mgk_terms(self.coef, th, thd, 0.0, a, float(G[0]), float(Gd[0]), math).cl
        cl1 = mgk_terms(self.coef, th, thd, 1.0, a, float(G[0]), float(Gd[0]), math).cl
        return np.array([th, thd, (float(y[0]) - cl0) / (cl1 - cl0)])


def casadi_step(plant, ca):
    """Symbols ``x`` (3), ``u``, ``p`` (NP) and one RK4 step's ``x_next``, its cost residual ``r``
    (4, the Gauss-Newton residual: the stage cost is ``|r|^2 / 2``) and the stage cost itself
    (without the square root of ``h``, whose derivative a zero-length step makes infinite), on
    gustctl's own mGK equations bound to CasADi."""
    x, u, p = ca.SX.sym("x", 3), ca.SX.sym("u"), ca.SX.sym("p", NP)
    h = p[0]
    Gs, Gds = (p[1], p[2], p[2], p[3]), (p[4], p[5], p[5], p[6])
    x_next, e = casadi_rk4(plant, ca, x, (u, u, u, u), Gs, Gds, h)
    r = ca.sqrt(h / 6) * ca.vertcat(e[0], SQRT2 * e[1], SQRT2 * e[2], e[3])
    return x, u, p, x_next, r, rk4_stage_cost(h, e)


def has_compiler() -> bool:
    import shutil
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


class _PlanMixin:
    """The plan kept on absolute sample indices: states at nodes 0..n, commands 0..n-1."""

    def _cold_plan(self) -> None:
        kn = self.know_
        self.X_ = np.tile(kn.x_ref, (kn.n + 1, 1))
        self.U_ = np.zeros(kn.n)
        P = kn.stage_params(-1, 0)
        x = kn.x_ref
        for j in range(kn.n):                      # the states of u = 0 (a feasible start)
            x = np.asarray(self.step_(x, 0.0, P[:, j])).ravel()
            self.X_[j + 1] = x
        self.lam_x_ = np.zeros((kn.n + 1, 4))
        self.lam_g_ = np.zeros((kn.n, 3))

    def _window(self, j0: int, M: int):
        """The plan from node ``j0``, padded to ``M`` steps: X (M + 1, 3), U (M,), duals."""
        kn = self.know_
        m = kn.n - j0
        X = np.empty((M + 1, 3))
        X[:m + 1] = self.X_[j0:]
        X[m + 1:] = self.X_[-1]
        U = np.zeros(M)
        U[:m] = self.U_[j0:]
        lx = np.zeros((M + 1, 4))
        lx[:m] = self.lam_x_[j0:-1]
        lx[M] = self.lam_x_[-1]                    # the terminal node's bound multipliers
        lg = np.empty((M, 3))
        lg[:m] = self.lam_g_[j0:]
        lg[m:] = -self.lam_x_[-1, :3]          # padded identity steps pass the terminal multiplier on
        return m, X, U, lx, lg

    def _store(self, j0: int, m: int, X, U, lx, lg) -> None:
        self.X_[j0:] = X[:m + 1]
        self.U_[j0:] = U[:m]
        self.lam_x_[j0:-1] = lx[:m]
        self.lam_x_[-1] = lx[-1]
        self.lam_g_[j0:] = lg[:m]

    def _padded_params(self, k: int, j0: int, M: int) -> np.ndarray:
        P = np.zeros((NP, M))
        Pk = self.know_.stage_params(k, j0)
        P[:, :Pk.shape[1]] = Pk
        return P


class CasadiRTI(_PlanMixin, Controller):
    """CasADi real-time iteration: one Gauss-Newton SQP step per sample on multiple shooting.

    Parameters
    ----------
    preview : float
        Probe distance ahead of the leading edge [chords], as ``mpc``'s.
    qp_solver : {"qrqp", "osqp"}
        CasADi conic plugin for the QP.
    jit : bool
        Compile the linearisation (one RK4 step, its Jacobians and Gauss-Newton blocks) with
        CasADi's JIT (needs a C compiler).
    max_iter_first : int
        Gauss-Newton iterations of the plan made before the encounter (untimed, as ``mpc``'s).
    """

    name = "casadi-rti"
    description = "CasADi RTI: one Gauss-Newton step per sample, multiple shooting, qrqp"
    uses_gust_foreknowledge = True

    def __init__(self, *, preview: float = 1.0, qp_solver: str = "qrqp", jit: bool = True,
                 max_iter_first: int = 50) -> None:
        self.preview = preview
        self.qp_solver = qp_solver
        self.jit = jit
        self.max_iter_first = max_iter_first

    def _setup(self, plant, grid, sensors):
        import casadi as ca

        self.know_ = kn = Knowledge(plant, grid, sensors, self.preview)
        x, u, p, x_next, r, _ = casadi_step(plant, ca)
        Jz = ca.jacobian(r, ca.vertcat(x, u))                 # (4, 4)
        out = ca.vertcat(x_next, ca.vec(ca.jacobian(x_next, x)), ca.jacobian(x_next, u),
                         ca.vec(Jz.T @ Jz), Jz.T @ r)
        opts = {}
        self.jit_used_ = bool(self.jit and has_compiler())
        if self.jit_used_:
            opts = {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"], "verbose": False}}
        self.lin_ = ca.Function("lin", [x, u, p], [out], opts)
        self.step_ = ca.Function("step", [x, u, p], [x_next])
        self.u_max_ = self.actuator_.u_max
        self.sizes_ = ladder(kn.n)
        self.qp_ = {M: self._make_qp(ca, M) for M in self.sizes_}

    def _make_qp(self, ca, M: int):
        """One Gauss-Newton step for ``M`` steps as one CasADi function (the linearisation mapped
        over the steps, the QP assembled on its fixed sparsity, the conic solve), evaluated through
        zero-copy buffers on NumPy arrays (CasADi's NumPy conversions cost ~0.15 us per entry).

        Variables z = [x_0, u_0, ..., x_{M-1}, u_{M-1}, x_M]; inputs the plan ``z``, the stage
        parameters, the absolute bounds on z and the multipliers to warm-start from; outputs the
        new plan and multipliers."""
        nz = 4 * M + 3
        j = np.arange(M)
        # H: a dense 4x4 block on (x_j, u_j) per step; column-major per block is CCS order.
        t = np.arange(16)
        hr = (4 * j[:, None] + (t % 4)[None, :]).ravel()
        hc = (4 * j[:, None] + (t // 4)[None, :]).ravel()
        Hsp = ca.Sparsity.triplet(nz, nz, hr.tolist(), hc.tolist())
        # A: row block j = [-A_j, -B_j, I] on (x_j, u_j, x_{j+1}); per step A_j col-major, B_j, I.
        ar = np.concatenate([np.tile(np.arange(3), 3), np.arange(3), np.arange(3)])
        ac = np.concatenate([np.repeat(np.arange(3), 3), [3, 3, 3], [4, 5, 6]])
        arows = (3 * j[:, None] + ar[None, :]).ravel()
        acols = (4 * j[:, None] + ac[None, :]).ravel()
        order = np.lexsort((arows, acols))                    # CCS: by column, then row
        Asp = ca.Sparsity.triplet(3 * M, nz, arows.tolist(), acols.tolist())
        opts = {"error_on_fail": False}
        if self.qp_solver == "qrqp":
            opts.update({"print_iter": False, "print_header": False, "print_info": False})
        elif self.qp_solver == "osqp":
            opts.update({"osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True,
                                  "max_iter": 20000}, "warm_start_primal": True, "warm_start_dual": True})
        qp = ca.conic(f"qp{M}", self.qp_solver, {"h": Hsp, "a": Asp}, opts)
        Z, P = ca.MX.sym("z", nz), ca.MX.sym("P", NP, M)
        lbz, ubz = ca.MX.sym("lbz", nz), ca.MX.sym("ubz", nz)
        lam_x, lam_a = ca.MX.sym("lam_x", nz), ca.MX.sym("lam_a", 3 * M)
        XU = ca.reshape(Z[:4 * M], 4, M)
        X = ca.horzcat(XU[:3, :], Z[4 * M:])
        out = self.lin_.map(M, "serial")(X[:, :-1], XU[3, :], P)      # (35, M)
        gap = ca.vec(X[:, 1:] - out[0:3, :])
        H = ca.MX(Hsp, ca.vec(out[15:31, :]))
        anz = ca.vec(ca.vertcat(-out[3:12, :], -out[12:15, :], ca.DM.ones(3, M)))
        A = ca.MX(Asp, anz[order.tolist()])
        g = ca.vertcat(ca.vec(out[31:35, :]), ca.DM.zeros(3))
        sol = qp(h=H, g=g, a=A, lba=-gap, uba=-gap, lbx=lbz - Z, ubx=ubz - Z, lam_x0=lam_x, lam_a0=lam_a)
        step = ca.Function(f"rti{M}", [Z, P, lbz, ubz, lam_x, lam_a],
                           [Z + sol["x"], sol["lam_x"], sol["lam_a"], ca.norm_inf(sol["x"])])
        args = [np.zeros(nz), np.zeros(NP * M), np.zeros(nz), np.zeros(nz), np.zeros(nz), np.zeros(3 * M)]
        res = [np.zeros(nz), np.zeros(nz), np.zeros(3 * M), np.zeros(1)]
        buf, trigger = step.buffer()
        for i, a in enumerate(args):
            buf.set_arg(i, memoryview(a))
        for i, r in enumerate(res):
            buf.set_res(i, memoryview(r))
        return step, qp, (buf, trigger), args, res

    def _reset(self, n_runs):
        if n_runs != 1:
            raise ValueError(f"{self.name}: one run at a time")
        self._cold_plan()
        self.fallbacks_ = 0
        for _ in range(self.max_iter_first):      # the plan before the encounter (readings before t0)
            step = self._gn(-1, 0, self.know_.x_ref)
            if step < 1e-10:
                break

    def _gn(self, k: int, j0: int, x0: np.ndarray) -> float:
        """One Gauss-Newton step of the plan from node ``j0`` (state ``x0``), gust known at ``k``;
        returns the step's size (inf if the QP failed: the plan is kept)."""
        kn = self.know_
        M = next(s for s in self.sizes_ if s >= kn.n - j0)
        _, qp, (buf, trigger), (Z, P, lbz, ubz, lam_x, lam_a), (Zn, lxn, lan, size) = self.qp_[M]
        m, X, U, lx, lg = self._window(j0, M)
        XU = Z[:4 * M].reshape(M, 4)
        XU[:, :3], XU[:, 3] = X[:-1], U
        Z[4 * M:] = X[M]
        P[:] = self._padded_params(k, j0, M).ravel(order="F")
        lbz[:], ubz[:] = -np.inf, np.inf
        lbz[0:3] = ubz[0:3] = x0                              # initial-value embedding
        uidx = 4 * np.arange(M) + 3
        if self.u_max_ is not None:
            lbz[uidx[:m]], ubz[uidx[:m]] = -self.u_max_, self.u_max_
        lbz[uidx[m:]] = ubz[uidx[m:]] = 0.0                   # padding: no command
        lbz[4 * M:4 * M + 2] = ubz[4 * M:4 * M + 2] = kn.target
        lam_x[:4 * M], lam_x[4 * M:] = lx[:M].ravel(), lx[M, :3]
        lam_a[:] = lg.ravel()
        trigger()
        ok = np.all(np.isfinite(Zn))                          # (the inner QP's stats are not exposed)
        if ok and self.u_max_ is not None:
            ok = np.max(np.abs(Zn[uidx])) <= self.u_max_ * (1 + 1e-6)
        if not ok:
            self.fallbacks_ += 1
            return np.inf
        XUn = Zn[:4 * M].reshape(M, 4)
        Xn = np.vstack([XUn[:, :3], Zn[4 * M:][None, :]])
        lxs = np.vstack([lxn[:4 * M].reshape(M, 4), np.r_[lxn[4 * M:], 0.0][None, :]])
        self._store(j0, m, Xn, XUn[:, 3], lxs, lan.reshape(M, 3))
        return float(size[0])

    def _command(self, t, y):
        kn = self.know_
        k = kn.sample_of(t)
        x0 = kn.estimate(k, y[0], float(self.a_applied_[0]))
        self._gn(k, k, x0)
        return np.array([self.U_[k]])


class IpoptWarm(_PlanMixin, Controller):
    """The same multiple-shooting NLP solved to convergence by IPOPT at every sample (exact Hessian),
    warm-started from the shifted plan and its multipliers.

    Parameters
    ----------
    preview : float
        Probe distance ahead of the leading edge [chords].
    tol : float
        IPOPT's ``tol``.
    expand : bool
        Expand the NLP's functions to scalar expressions (CasADi's ``expand``: faster evaluation,
        slower setup).
    """

    name = "ipopt-warm"
    description = "IPOPT on the same NLP at every sample, warm-started"
    uses_gust_foreknowledge = True

    def __init__(self, *, preview: float = 1.0, tol: float = 1e-10, expand: bool = True) -> None:
        self.preview = preview
        self.tol = tol
        self.expand = expand

    def _setup(self, plant, grid, sensors):
        import casadi as ca

        self.know_ = kn = Knowledge(plant, grid, sensors, self.preview)
        x, u, p, x_next, _, cost = casadi_step(plant, ca)
        self.stage_ = ca.Function("stage", [x, u, p], [x_next, cost])
        self.step_ = ca.Function("step", [x, u, p], [x_next])
        self.u_max_ = self.actuator_.u_max
        self.sizes_ = ladder(kn.n, ratio=1.25)
        self.nlp_ = {M: self._make_nlp(ca, M) for M in self.sizes_}

    def _make_nlp(self, ca, M: int):
        z = ca.MX.sym("z", 4 * M + 3)
        P = ca.MX.sym("P", NP, M)
        XU = ca.reshape(z[:4 * M], 4, M)
        X = ca.horzcat(XU[:3, :], z[4 * M:])
        xn, J = self.stage_.map(M, "serial")(X[:, :-1], XU[3, :], P)
        nlp = {"x": z, "p": ca.vec(P), "f": ca.sum2(J), "g": ca.vec(X[:, 1:] - xn)}
        opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": self.tol,
                "ipopt.max_iter": 500, "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
                "ipopt.warm_start_slack_bound_push": 1e-9, "ipopt.mu_init": 1e-6, "error_on_fail": False,
                "calc_lam_p": False, "expand": self.expand}
        solver = ca.nlpsol(f"ipopt{M}", "ipopt", nlp, opts)
        nz = 4 * M + 3
        # zero-copy buffers (CasADi's NumPy conversions cost ~0.15 us per entry)
        args = {"x0": np.zeros(nz), "p": np.zeros(NP * M), "lbx": np.zeros(nz), "ubx": np.zeros(nz),
                "lbg": np.zeros(3 * M), "ubg": np.zeros(3 * M), "lam_x0": np.zeros(nz), "lam_g0": np.zeros(3 * M)}
        res = {"x": np.zeros(nz), "f": np.zeros(1), "g": np.zeros(3 * M), "lam_x": np.zeros(nz),
               "lam_g": np.zeros(3 * M), "lam_p": np.zeros(NP * M)}
        buf, trigger = solver.buffer()
        for name, a in args.items():
            buf.set_arg(solver.index_in(name), memoryview(a))
        for name, r in res.items():
            buf.set_res(solver.index_out(name), memoryview(r))
        return solver, (buf, trigger), args, res

    def _reset(self, n_runs):
        if n_runs != 1:
            raise ValueError(f"{self.name}: one run at a time")
        self._cold_plan()
        self.fallbacks_ = 0
        self.iters_ = []
        self._solve(-1, 0, self.know_.x_ref, cold=True)

    def _solve(self, k: int, j0: int, x0, cold: bool = False) -> None:
        kn = self.know_
        M = next(s for s in self.sizes_ if s >= kn.n - j0)
        solver, (buf, trigger), a, res = self.nlp_[M]
        m, X, U, lx, lg = self._window(j0, M)
        z0 = a["x0"]
        XU = z0[:4 * M].reshape(M, 4)
        XU[:, :3], XU[:, 3] = X[:-1], U
        z0[4 * M:] = X[M]
        a["p"][:] = self._padded_params(k, j0, M).ravel(order="F")
        lbz, ubz = a["lbx"], a["ubx"]
        lbz[:], ubz[:] = -np.inf, np.inf
        lbz[:3] = ubz[:3] = x0
        uidx = 4 * np.arange(M) + 3
        if self.u_max_ is not None:
            lbz[uidx[:m]], ubz[uidx[:m]] = -self.u_max_, self.u_max_
        lbz[uidx[m:]] = ubz[uidx[m:]] = 0.0
        lbz[4 * M:4 * M + 2] = ubz[4 * M:4 * M + 2] = kn.target
        lam_x0 = a["lam_x0"]
        lam_x0[:4 * M], lam_x0[4 * M:] = lx[:M].ravel(), lx[M, :3]
        lam_x0[uidx[m:]] = 0.0
        a["lam_g0"][:] = lg.ravel()
        if cold:
            lam_x0[:] = 0.0
        trigger()
        z = res["x"]
        if not np.all(np.isfinite(z)):
            self.fallbacks_ += 1
            return
        self.iters_.append(buf.stats().get("iter_count", -1))
        XU = z[:4 * M].reshape(M, 4)
        X = np.vstack([XU[:, :3], z[4 * M:][None, :]])
        lxn = res["lam_x"]
        lx = np.vstack([lxn[:4 * M].reshape(M, 4), np.r_[lxn[4 * M:], 0.0][None, :]])
        self._store(j0, m, X, XU[:, 3].copy(), lx, res["lam_g"].reshape(M, 3))

    def _command(self, t, y):
        kn = self.know_
        k = kn.sample_of(t)
        x0 = kn.estimate(k, y[0], float(self.a_applied_[0]))
        self._solve(k, k, x0)
        return np.array([self.U_[k]])


class DoMPC(Controller):
    """do-mpc's MPC class on the same model: a discrete-time do-mpc model whose step is the same RK4
    step (gustctl's mGK equations bound to CasADi), the stage cost as do-mpc's ``lterm``, the bound
    in ``bounds``, the fixed end in ``terminal_bounds``, IPOPT (MUMPS) as do-mpc sets it up.

    **The horizon.** do-mpc needs one fixed ``n_horizon``: here the whole encounter (all samples).
    The step length ``h`` and the gust averages are time-varying parameters (the ``tvp`` function
    fills them from the probe at every sample); the stages past ``t_f`` get ``h = 0`` (identity, no
    cost) and a cost ``u^2`` that pins their (otherwise free) command at 0, so the state at the end of
    the horizon is the state at ``t_f`` and the terminal bounds are the fixed end: the same
    problem as the shrinking horizon of the others, but of full size at every sample. Warm start:
    do-mpc's own (the previous solution, not shifted, and its multipliers).

    Parameters
    ----------
    preview : float
        Probe distance ahead of the leading edge [chords].
    max_commands : int
        Solve only the first ``max_commands`` samples (0: all), then play the last plan: for runs
        too long to time whole; the run's J is then not the law's.
    """

    name = "do-mpc"
    description = "do-mpc MPC (IPOPT) on the same discrete model, fixed full-length horizon"
    uses_gust_foreknowledge = True

    def __init__(self, *, preview: float = 1.0, max_commands: int = 0) -> None:
        self.preview = preview
        self.max_commands = max_commands

    def _setup(self, plant, grid, sensors):
        import warnings

        import casadi as ca
        with warnings.catch_warnings():             # do-mpc's notes on its optional features
            warnings.simplefilter("ignore", UserWarning)
            import do_mpc
        warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")

        self.know_ = kn = Knowledge(plant, grid, sensors, self.preview)
        xs, us, ps, x_next, _, cost = casadi_step(plant, ca)
        model = do_mpc.model.Model("discrete")
        th = model.set_variable("_x", "theta")
        thd = model.set_variable("_x", "theta_dot")
        q = model.set_variable("_x", "q")
        u = model.set_variable("_u", "u")
        names = ("h", "G0", "Gm", "G1", "Gd0", "Gdm", "Gd1")
        tv = [model.set_variable("_tvp", nm) for nm in names]
        model.set_variable("_tvp", "pad")                # read back as model.tvp["pad"]
        step = ca.Function("step", [xs, us, ps], [x_next, cost])
        xn, J = step(ca.vertcat(th, thd, q), u, ca.vertcat(*tv))
        model.set_rhs("theta", xn[0])
        model.set_rhs("theta_dot", xn[1])
        model.set_rhs("q", xn[2])
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = kn.n
        mpc.settings.t_step = kn.period
        mpc.settings.use_terminal_bounds = True
        mpc.settings.store_full_solution = False
        mpc.settings.store_lagr_multiplier = False
        mpc.settings.supress_ipopt_output()
        # the objective on the model's own symbols after setup
        _, J = step(ca.vertcat(model.x["theta"], model.x["theta_dot"], model.x["q"]), model.u["u"],
                    ca.vertcat(*[model.tvp[nm] for nm in names]))
        mpc.set_objective(lterm=J + model.tvp["pad"] * model.u["u"] ** 2, mterm=ca.DM(0.0))
        mpc.set_rterm(u=0.0)
        u_max = self.actuator_.u_max
        if u_max is not None:
            mpc.bounds["lower", "_u", "u"] = -u_max
            mpc.bounds["upper", "_u", "u"] = u_max
        mpc.terminal_bounds["lower", "theta"] = mpc.terminal_bounds["upper", "theta"] = kn.target[0]
        mpc.terminal_bounds["lower", "theta_dot"] = mpc.terminal_bounds["upper", "theta_dot"] = kn.target[1]
        self.tvp_ = mpc.get_tvp_template()
        self._ntv = len(names) + 1
        mpc.set_tvp_fun(lambda t_now: self.tvp_)
        mpc.setup()
        self.mpc_ = mpc
        # the tvp structure's vector is stage-major, the variables in declaration order (checked)
        probe = np.arange((kn.n + 1) * self._ntv, dtype=float)
        self.tvp_.master = ca.DM(probe)
        assert float(self.tvp_["_tvp", 1, "h"]) == self._ntv and float(self.tvp_["_tvp", 0, "pad"]) == self._ntv - 1

    def _fill_tvp(self, k: int, j0: int) -> None:
        import casadi as ca

        kn = self.know_
        V = np.zeros((kn.n + 1, self._ntv))
        V[:, -1] = 1.0                                  # pad
        P = kn.stage_params(k, j0)
        V[:P.shape[1], :-1] = P.T
        V[:P.shape[1], -1] = 0.0
        self.tvp_.master = ca.DM(V.ravel())

    def _reset(self, n_runs):
        if n_runs != 1:
            raise ValueError(f"{self.name}: one run at a time")
        mpc, kn = self.mpc_, self.know_
        mpc.reset_history()
        mpc.t0 = kn.samples[0]
        mpc.x0 = kn.x_ref
        mpc.u0 = 0.0
        mpc.set_initial_guess()
        mpc.flags["initial_run"] = False                 # no multipliers of a previous run
        self.commands_ = 0
        self.solve_times_ = []
        self.plan_ = None
        self._fill_tvp(-1, 0)                           # the plan before the encounter
        mpc.make_step(kn.x_ref)

    def _command(self, t, y):
        kn = self.know_
        k = kn.sample_of(t)
        if self.max_commands and self.commands_ >= self.max_commands:
            if self.plan_ is None:                      # the last plan, from sample k on
                scale = float(self.mpc_._u_scaling.cat[0])
                u = np.array([float(v) for v in self.mpc_.opt_x_num["_u", :, 0]]) * scale
                self.plan_ = (k, u)
            k0, u = self.plan_
            return np.array([u[min(k - k0 + 1, u.size - 1)]])
        start = time.perf_counter()
        x0 = kn.estimate(k, y[0], float(self.a_applied_[0]))
        self._fill_tvp(k, k)
        u = float(np.asarray(self.mpc_.make_step(x0)).ravel()[0])
        self.solve_times_.append(time.perf_counter() - start)
        self.commands_ += 1
        return np.array([u])
