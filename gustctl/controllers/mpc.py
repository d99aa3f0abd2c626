"""Gust-preview model predictive control: the optimal-control problem re-solved at every sample."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import NumericalError
from ..preview import BEYOND, GustProbe
from ..sensors import sample_instants
from ..simulation import TimeGrid, lag_substeps
from ..validation import check_choice, check_integer, check_range
from .base import Controller

__all__ = ["MPCController"]

#: Longest RK4 step of the prediction model [s]: a sample period longer than this is split.
_MAX_MODEL_STEP = 0.005
#: Measurement-noise floor of the estimator (as lqr): C_L [-], theta [rad], theta_dot [rad/s].
_NOISE_FLOOR = np.array([1e-4, 1e-5, 1e-4])
#: Longest preview [chords] accepted (the encounter is a few chords long).
MAX_PREVIEW = 1000.0
#: Most model steps of all the solves of one run (the receding horizons summed): about 10 minutes
#: of commands on a 2-core machine (3.5 us per model step and sample measured at 1000 Hz).
MAX_MODEL_WORK = 2e8
#: Second word of the probe noise's seed: ``default_rng([seed, _PROBE_STREAM])``.
_PROBE_STREAM = 0x9E0B


class MPCController(Controller):
    """Receding-horizon optimal control with a gust preview from an upstream probe.

    At every sample ``t_k`` the law solves the optimal-control problem of ``docs/problem.md``
    (Section IV: minimise ``1/2 int (C_L - C_L,ref)^2 dt`` with the mGK model) from its state
    estimate over the horizon ``[t_k, t_k + H]``, with the actuator's bound and the command held
    over each sample, applies the first command and repeats. Once the horizon reaches ``t_f`` the
    case's terminal condition is enforced (the paper's ``theta(t_f) = theta_ref``,
    ``theta_dot(t_f) = 0``, or a tolerance); before that the horizon's end is free.

    **What it knows of the gust.** Only what a probe ``preview`` chords ahead of the leading
    edge has measured (:class:`gustctl.preview.GustProbe`): the frozen field up to
    ``U t_k + preview c``, read at the sensors' rate, optionally noisy (``probe_noise``), joined
    linearly; beyond the probe the assumption ``beyond`` ("hold": the last reading persists;
    "zero": no gust). The chord averages ``G``, ``G_dot`` of that estimate (exact for it) drive
    the prediction. With a preview covering the whole encounter and no noise the law reproduces
    the sampled optimum of the case (the matched bound with the fixed end), up to the probe's
    interpolation error. Declared as ``uses_gust_foreknowledge``: it reads ``plant.gust``, but
    only through the probe's readings, and reading ``j`` only from sample ``j`` on.

    **Estimator.** An extended Kalman filter on the mGK model with the probe's ``G``: the state
    ``[theta, theta_dot, q]`` is predicted over each sample with the command the actuator
    applied (the same RK4 step as the prediction), and updated with ``[C_L, theta, theta_dot]``
    (``C_L`` measured while that command is held, its added-mass term included in the
    measurement model). Measurement noise from the sensors' standard deviations (floored as
    ``lqr`` does), process noise ``model_noise**2 T`` per state; it starts at the reference.

    **Solver.** The Gauss-Newton SQP of :func:`gustctl.optimal.newton.newton` on the RK4
    discretisation of the horizon (one RK4 step per sample, or more for periods above 5 ms),
    warm-started from the previous sample's plan shifted by one sample and its active set:
    ``max_iter_first`` iterations at the first sample, then ``max_iter`` per sample (one is a
    real-time iteration). With an actuator delay of ``d`` samples the problem starts at
    ``t_{k+d}`` from the state predicted through the commands already in flight.

    **Cost.** Each command is one Gauss-Newton step on the horizon (a banded KKT solve, linear
    in the horizon's samples): on a 2-core machine with the horizon to ``t_f``, about 3 ms per
    command at 200 Hz (a run of a 3c gust: 2.5 s) and 7 ms at 1000 Hz (40 s), see
    ``benchmarks/bench_mpc.py``; a finite ``horizon`` costs less.

    Parameters
    ----------
    preview : float
        Distance of the gust probe ahead of the leading edge [chords], >= 0 and <= 1000. Default 1.
    horizon : float or "to_end"
        Prediction horizon [chords], > 0 (the distance flown in it, ``U H / c``), or ``"to_end"``
        (up to ``t_f``: the default).
    probe_noise : float
        Standard deviation of the probe's readings [m/s], >= 0. Default 0. Run ``i`` draws it
        from ``numpy.random.default_rng([seed_i, 0x9E0B])`` (its noise seed, ``run_seeds_``).
    beyond : {"hold", "zero"}
        What the law assumes beyond the probe. Default ``"zero"`` (no gust beyond it; "hold" assumes
        the last reading persists, which makes the law over-react to a gust still rising).
    terminal : {"fixed", "free"}
        Terminal condition enforced once the horizon reaches ``t_f``. Default ``"fixed"``.
    terminal_tol : float
        Tolerance on the end pitch [rad], >= 0. Above zero, with ``terminal="fixed"``, the box
        ``|theta(t_f) - theta_ref| <= terminal_tol`` replaces the fixed end (``theta_dot(t_f)``
        free unless ``terminal_rate_tol`` bounds it). Default 0.
    terminal_rate_tol : float
        Tolerance on the end pitch rate ``|theta_dot(t_f)|`` [rad/s], >= 0, with a
        ``terminal_tol`` above zero (a study's requirement box); 0 (the default) leaves it free.
    max_iter : int
        Gauss-Newton iterations per sample after the first, >= 1. Default 1.
    max_iter_first : int
        Iterations of the first solve (a cold start), >= 1. Default 50. It is made when the run
        starts (``reset``), before the first sample: the wing flies steadily towards the gust
        with the law running, and the probe's readings before ``t0`` are known.
    model_noise : float
        Process-noise intensity of the estimator [state units/s^0.5], >= 0. Default 1e-4.
    tol : float
        Stopping tolerance of each solve (:func:`gustctl.optimal.newton.newton`), > 0.
        Default 5e-8.

    Attributes
    ----------
    probe_ : gustctl.preview.GustProbe
        The probe (its tabulated noise-free readings).
    fallbacks_ : int
        Samples whose solve failed numerically and that replayed the previous plan instead.
    iterations_ : list of int
        Gauss-Newton iterations of each solve of the last run (run 0 of a batch), the plan made
        before the encounter first.
    """

    name = "mpc"
    description = "receding-horizon optimal control with a gust preview from an upstream probe + EKF"
    uses_gust_foreknowledge = True

    def __init__(self, *, preview: float = 1.0, horizon: Any = "to_end", probe_noise: float = 0.0,
                 beyond: str = "zero", terminal: str = "fixed", terminal_tol: float = 0.0,
                 terminal_rate_tol: float = 0.0, max_iter: int = 1, max_iter_first: int = 50, model_noise: float = 1e-4,
                 tol: float = 5e-8) -> None:
        self.preview = check_range("preview", preview, ge=0, le=MAX_PREVIEW, unit="chords")
        self.horizon = _check_horizon(horizon)
        self.probe_noise = check_range("probe_noise", probe_noise, ge=0, unit="m/s")
        self.beyond = check_choice("beyond", beyond, BEYOND)
        self.terminal = check_choice("terminal", terminal, ("fixed", "free"))
        self.terminal_tol = check_range("terminal_tol", terminal_tol, ge=0, unit="rad")
        self.terminal_rate_tol = check_range("terminal_rate_tol", terminal_rate_tol, ge=0, unit="rad/s")
        self.max_iter = check_integer("max_iter", max_iter, ge=1)
        self.max_iter_first = check_integer("max_iter_first", max_iter_first, ge=1)
        self.model_noise = check_range("model_noise", model_noise, ge=0)
        self.tol = check_range("tol", tol, gt=0)

    # ---- design ------------------------------------------------------------------
    def _setup(self, plant, grid, sensors):
        from ..optimal import Terminal

        T = sensors.sample_period
        if T is None:
            raise ValueError("the mpc controller is sampled: give the sensors a sample rate")
        t0, tf = float(grid.t[0]), float(grid.t[-1])
        inst = sample_instants(t0, tf, T)
        n = inst.size
        p = plant.params
        self.probe_ = GustProbe(plant.gust, p.chord, p.speed, preview=self.preview, period=T, t0=t0,
                                n_samples=n, beyond=self.beyond, noise=self.probe_noise)
        S = max(1, int(math.ceil(T / _MAX_MODEL_STEP - 1e-9)))
        tau = self.actuator_.actuator_tau
        if tau is not None:                   # resolve the lag as the simulation does
            S = max(S, int(lag_substeps(np.array([T]), tau)[0]))
        self.substeps_ = S
        # The prediction lattice: S steps per sample, the last sample cut at t_f.
        frac = np.arange(S) / S
        ends = np.r_[inst[1:], tf]
        nodes = (inst[:, None] + (ends - inst)[:, None] * frac[None, :]).ravel()
        self.nodes_ = np.r_[nodes, tf]
        self.samples_ = inst
        self.n_samples_ = n
        self.period_ = T
        if self.horizon == "to_end":
            self.horizon_samples_ = n
        else:
            self.horizon_samples_ = max(1, int(math.ceil(self.horizon * p.chord / p.speed / T - 1e-9)))
        h = min(self.horizon_samples_, n)
        work = (h * (n - h) + h * (h + 1) / 2) * S          # model steps over all the run's solves
        if work > MAX_MODEL_WORK:
            raise ValueError(f"mpc: {n} samples with a horizon of {h} samples ({S} model steps each) make "
                             f"{work:.3g} model steps per run, more than the cap of {MAX_MODEL_WORK:.0e} "
                             "(hours); lower the sample rate or shorten the horizon")
        if self.terminal == "free":
            self.terminal_ = Terminal.free()
        elif self.terminal_tol > 0:
            self.terminal_ = Terminal.tolerance(self.terminal_tol, self.terminal_rate_tol or None)
        else:
            self.terminal_ = Terminal.fixed()
        act = self.actuator_
        self.u_max_ = act.u_max
        self.delay_ = int(act.delay_samples)
        self.tau_ = act.actuator_tau
        self.nx_ = 3 if self.tau_ is None else 4
        self.R_ = np.diag(np.maximum(sensors.noise_std, _NOISE_FLOOR) ** 2)
        # Process noise on the plant states; a lag's state a is known exactly (no variance).
        self.Q_ = np.diag([self.model_noise ** 2 * T] * 3 + [0.0] * (self.nx_ - 3))

    def _reset(self, n_runs):
        n = self.n_samples_
        # The probe's noise: its own stream of each run's seed (independent of the sensors' noise).
        rngs = [np.random.default_rng([seed, _PROBE_STREAM]) for seed in self.run_seeds_]
        self.readings_ = [self.probe_.readings(rng) for rng in rngs]
        x_ref = np.r_[self.plant_.reference_state, [0.0] * (self.nx_ - 3)]
        self.x_est_ = np.tile(x_ref, (n_runs, 1))
        self.P_ = np.tile(np.diag([1e-12] * 3 + [0.0] * (self.nx_ - 3)), (n_runs, 1, 1))
        self.plan_ = np.full((n_runs, n), np.nan)
        self.fallbacks_ = 0
        self.iterations_ = []
        self._last_k = 0
        # The first plan is made before the encounter (the wing flies steadily towards the gust
        # with the controller running), from the reference and the readings taken before t0, so
        # that the first command is a warm-started iteration like every other.
        if self.delay_ < n:
            for r in range(n_runs):
                x0 = x_ref
                for j in range(self.delay_):
                    x0, _ = self._propagate(r, -1, j, x0, 0.0)
                self._replan(r, -1, self.delay_, x0, 0.0)

    # ---- the prediction model ----------------------------------------------------
    def _gust(self, r: int, k: int, lo: int, hi: int) -> tuple[np.ndarray, ...]:
        """``G``, ``G_dot`` at the lattice nodes ``lo..hi`` and the midpoints of the steps between,
        as known at sample ``k`` by run ``r``."""
        S, n, probe, rd = self.substeps_, self.n_samples_, self.probe_, self.readings_[r]
        q = np.arange(lo, hi + 1)
        out = [np.empty(q.size), np.empty(q.size), np.empty(q.size - 1), np.empty(q.size - 1)]
        last = (n - 1) * S                                   # first node of the cut last sample
        for which, shift in ((0, 0.0), (2, 0.5)):          # the nodes, then the step midpoints
            qq = q if which == 0 else q[:-1]
            on = qq < last                                   # on the lattice t0 + (m + phase) T
            for s in range(S):
                sel = on & (qq % S == s)
                if sel.any():
                    G, Gd = probe.averages(rd, k, qq[sel] // S, (s + shift) / S)
                    out[which][sel], out[which + 1][sel] = G, Gd
            off = ~on
            if off.any():
                t = self.nodes_[qq[off]] if shift == 0.0 else 0.5 * (self.nodes_[qq[off]] + self.nodes_[qq[off] + 1])
                G, Gd = probe.averages_at(rd, k, t)
                out[which][off], out[which + 1][off] = G, Gd
        return tuple(out)

    def _grid(self, r: int, k: int, lo: int, hi: int) -> TimeGrid:
        t = self.nodes_[lo:hi + 1]
        G, Gd, Gm, Gdm = self._gust(r, k, lo, hi)
        return TimeGrid(t, np.diff(t), G, Gd, Gm, Gdm)

    def _problem(self, r: int, k: int, j0: int, j1: int, x0, terminal, u_prev: float | None = None):
        """The problem on samples ``j0 .. j1 - 1`` from state ``x0``, with run ``r``'s gust known at ``k``;
        with the actuator's rate limit from the command ``u_prev`` applied before ``j0``."""
        from ..optimal.constraints import RateLimit
        from ..optimal.problem import DiscreteProblem

        S = self.substeps_
        grid = self._grid(r, k, j0 * S, j1 * S)
        sample = np.repeat(np.arange(j1 - j0), S)
        rate = self.actuator_.u_rate_max
        rows = () if rate is None or u_prev is None else (RateLimit(rate, u_prev),)
        return DiscreteProblem(self.plant_, grid, u_interpolation="previous", sample=sample, terminal=terminal,
                               u_max=self.u_max_, x0=x0, actuator_tau=self.tau_, constraints=rows)

    def _propagate(self, r: int, k: int, j: int, x: np.ndarray, u: float, P: np.ndarray | None = None):
        """State after sample ``j`` under the held command ``u`` (and the covariance, if given)."""
        from ..optimal.constraints import Terminal

        prob = self._problem(r, k, j, j + 1, x, Terminal.free())
        run = prob.rollout(np.array([u]))
        x_next = np.array(prob.states(run)[-1], dtype=float)
        if P is None:
            return x_next, None
        F = np.eye(self.nx_)
        for A in prob.derivatives(run).A:
            F = A @ F
        return x_next, F @ P @ F.T + self.Q_

    # ---- law ---------------------------------------------------------------------
    def _command(self, t, y):
        T, n = self.period_, self.n_samples_
        # The sample the time falls in (the closed loop calls at the instants themselves).
        k = int(np.clip(np.floor((t - self.samples_[0]) / T + 1e-6), 0, n - 1))
        if k < self._last_k:
            raise ValueError(f"mpc: t = {t!r} s is before the previous command's sample (reset() first)")
        steps, self._last_k = k - max(self._last_k, 0), k
        plant = self.plant_
        u_held = self.u_applied_
        a_now = self.a_applied_                     # the acceleration felt now (u_held without a lag)
        in_flight = [np.asarray(v, float) for v in self.actuator_line_.in_flight()]
        nx = self.nx_
        out = np.zeros(self.n_runs_)
        for r in range(self.n_runs_):
            x, P = self.x_est_[r], self.P_[r]
            for j in range(k - steps, k):           # EKF predict over the samples since the last
                x, P = self._propagate(r, k, j, x, float(u_held[r]), P)
            if nx == 4:
                x = np.r_[x[:3], a_now[r]]          # the lag's state, known exactly
            G, Gd = self.probe_.averages(self.readings_[r], k, np.array([k]))
            h = plant.terms(x[:3], float(a_now[r]), G=G[0], G_dot=Gd[0])
            jac = plant.jacobians(x[:3], float(a_now[r]), G=G[0], G_dot=Gd[0])
            H = np.zeros((3, nx))
            H[0, :3] = jac.cl_x
            if nx == 4:
                H[0, 3] = float(jac.cl_u)           # the added mass feels a
            H[1, 0] = H[2, 1] = 1.0
            innov = y[r] - np.array([float(h.cl), x[0], x[1]])
            Sm = H @ P @ H.T + self.R_
            K = np.linalg.solve(Sm, H @ P).T
            x = x + K @ innov
            IKH = np.eye(nx) - K @ H
            P = IKH @ P @ IKH.T + K @ self.R_ @ K.T          # Joseph form
            self.x_est_[r], self.P_[r] = x, P
            # Plan from the sample the command will act at.
            j0 = k + self.delay_
            if j0 >= n:
                continue
            x0 = x
            u_prev = float(u_held[r])
            for m, u_next in enumerate(in_flight):
                x0, _ = self._propagate(r, k, k + m, x0, float(u_next[r]))
                u_prev = float(u_next[r])
            out[r] = self._replan(r, k, j0, x0, u_prev)
        return out

    def _replan(self, r: int, k: int, j0: int, x0: np.ndarray, u_prev: float = 0.0) -> float:
        """Re-solve run ``r``'s plan from state ``x0`` at sample ``j0`` with the gust known at sample
        ``k`` and the command ``u_prev`` [rad/s^2] applied before ``j0`` (for the rate limit);
        returns the command for sample ``j0``. A cold start (no plan yet) iterates up to
        ``max_iter_first`` times, a warm one ``max_iter``; a solve that fails numerically replays
        the previous plan (counted in ``fallbacks_``)."""
        from ..optimal.constraints import ActiveSet, Terminal
        from ..optimal.newton import newton

        n = self.n_samples_
        j1 = min(n, j0 + self.horizon_samples_)
        terminal = self.terminal_ if j1 == n else Terminal.free()
        plan = self.plan_[r]
        first = not np.isfinite(plan[j0])
        u0 = plan[j0:j1].copy()
        finite = np.isfinite(u0)
        if not finite.all():                    # the horizon moved on: extend with the last value
            u0[~finite] = u0[finite][-1] if finite.any() else 0.0
        try:
            prob = self._problem(r, k, j0, j1, x0, terminal, u_prev)
            active = None
            if not first and (self.u_max_ is not None or self.actuator_.u_rate_max is not None):
                # the shifted plan's held rows, held again
                active = ActiveSet.at(prob, prob.row_values(u0, prob.rollout(u0)))
            res = newton(prob, u0, tol=self.tol, active0=active, evaluate_last=first,
                         max_iter=self.max_iter_first if first else self.max_iter)
            u_new = np.asarray(res.u, float)
            if not np.all(np.isfinite(u_new)):
                raise FloatingPointError("non-finite plan")
            if r == 0:
                self.iterations_.append(int(res.iterations))
        except (NumericalError, FloatingPointError, ValueError, np.linalg.LinAlgError):
            self.fallbacks_ += 1
            u_new = u0
        plan[j0:j1] = u_new
        return float(u_new[0])


def _check_horizon(horizon: Any) -> Any:
    """``"to_end"`` or a number of chords > 0 (also given as text)."""
    if isinstance(horizon, str):
        if horizon.strip().lower() in ("to_end", "to-end"):
            return "to_end"
        try:
            horizon = float(horizon)
        except ValueError:
            raise ValueError(f"horizon must be a number of chords > 0 or 'to_end', got {horizon!r}") from None
    return check_range("horizon", horizon, gt=0, unit="chords")
