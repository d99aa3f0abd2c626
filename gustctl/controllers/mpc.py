"""Gust-preview model predictive control: the optimal-control problem re-solved at every sample."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import NumericalError
from ..estimators import MAX_MODEL_STEP, MEASUREMENT_NOISE_FLOOR, ExtendedKalmanEstimator, check_estimator
from ..plant import equations_in, jacobian_entries_in
from ..preview import BEYOND, GustProbe
from ..sensors import sample_instants
from ..simulation import MAX_STEPS, TimeGrid, compile_on_first_call, lag_substeps
from ..validation import ceil_count, check_choice, check_integer, check_range
from .base import Controller

__all__ = ["MPCController"]

#: Longest preview [chords] accepted (the encounter is a few chords long).
MAX_PREVIEW = 1000.0
#: Largest probe noise [m/s] accepted: beyond about 1e9 m/s the estimator's update is singular to
#: working precision (a LinAlgWarning in every run, not a result); 1e6 already makes every run diverge.
MAX_PROBE_NOISE = 1e6
#: Most model steps of all the solves of one run (the receding horizons summed, the sample path's
#: work included): about 5 minutes of one run on a 2-core machine (3.5 us per model step and sample
#: measured at 1000 Hz; 250 kHz, 1.2e8 steps, took 7 min), beyond which a run is a mistake.
MAX_MODEL_WORK = 1e8
#: A sample's own work (the feedback, the estimator's update and prediction) in model steps' time.
_SAMPLE_WORK = 60
#: Probe readings one model step's time correlates (the chord averages of the probe's estimate, a
#: correlation as long as the chord holds readings, 1.7 ns per reading and sample measured at 20 and
#: 250 kHz): the sample path's work grows with the rate beyond the model's.
_READINGS_PER_STEP = 2000
#: Second word of the probe noise's seed: ``default_rng([seed, _PROBE_STREAM])``.
_PROBE_STREAM = 0x9E0B


class MPCController(Controller):
    """Receding-horizon optimal control with a gust preview from an upstream probe.

    The law re-plans the optimal-control problem of ``docs/problem.md`` (Section IV: minimise
    ``1/2 int (C_L - C_L,ref)^2 dt`` with the mGK model) from its state estimate over the horizon
    ``[t, t + H]``, with the actuator's bound, rate limit and lag and the command held over each
    sample, and commands from the plan. Once the horizon reaches ``t_f`` the case's terminal
    condition is enforced (the paper's ``theta(t_f) = theta_ref``, ``theta_dot(t_f) = 0``, or a
    tolerance); before that the horizon's end is free.

    **Real time: two phases** (docs/problem.md, "MPC in real time"). A real-time iteration split
    as in Diehl's RTI scheme:

    * the *feedback* phase, on the sample path (:meth:`command`): the estimator's update with the
      new measurement, then ``u_k = u_plan,k + K_k (x_hat_k - x_pred,k)``: the prepared plan
      corrected through its feedback gain ``K_k`` (the Riccati gain of the plan's Gauss-Newton
      subproblem, with the rows held at the plan stiff and the terminal multipliers' response;
      with a delay of ``d`` samples the deviation is carried to the sample the command acts at).
      About 0.1 ms, whatever the horizon.
    * the *preparation*, off it (:meth:`prepare`, which the closed loop calls after each command
      and times apart; on a rig it runs on a second core): the estimator's prediction to the next
      sample, and every ``M`` samples (``plan_samples_``, ``M = ceil(sample_rate / plan_rate)``:
      a plan's stages are never shorter than ``1 / plan_rate``) one Gauss-Newton iteration of the
      plan from the state predicted ``M`` samples ahead, warm-started from the previous plan and
      its active set. It has ``M`` sample periods to finish (``prepare_budget_s``); the closed
      loop counts the ones that did not. What does not change from plan to plan is kept: the
      window's problem (made once per run, :meth:`~gustctl.optimal.DiscreteProblem.moved`), the
      gust averages that read only readings already taken, the active set's factorisation above
      the stages it changed (docs/problem.md, "MPC in real time").

    The plan's lattice: its first ``M`` samples one stage each (the samples it commands), then a
    stage every ``M`` samples (``plan_rate``, 200 Hz by default: the 200 Hz optimum is within
    5e-5 of J of the 1 kHz one), so a plan costs the same at 1 kHz as at 200 Hz. A plan made after
    sample ``k`` is used from sample ``k + M``; it forecasts the probe's readings up to the middle
    of its use (:meth:`_forecast`).

    **What it knows of the gust.** Only what a probe ``preview`` chords ahead of the leading
    edge has measured (:class:`gustctl.preview.GustProbe`): the frozen field up to
    ``U t_k + preview c``, read at the sensors' rate, optionally noisy (``probe_noise``), joined
    linearly; beyond the probe the assumption ``beyond`` ("hold": the last reading persists;
    "zero": no gust). The chord averages ``G``, ``G_dot`` of that estimate (exact for it) drive
    the prediction. With a preview covering the whole encounter and no noise the law reproduces
    the sampled optimum of the case (the matched bound with the fixed end), up to the probe's
    interpolation error. Declared as ``uses_gust_foreknowledge``: it reads ``plant.gust``, but
    only through the probe's readings, and reading ``j`` only from sample ``j`` on.

    **Estimator.** A component of :mod:`gustctl.estimators` per run, chosen by ``estimator``:
    by default an :class:`~gustctl.estimators.ExtendedKalmanEstimator` on the mGK model with the
    probe's ``G``. Its prediction over a sample (in the preparation, with the command the actuator
    applied) is the window's RK4 prediction and its exact transition ``Phi`` (to first order in the
    estimate's distance from the predicted state, which the window restarts from every ``M``
    samples); its update (on the sample path) takes ``[C_L, theta, theta_dot]`` (``C_L`` measured
    while the applied acceleration is felt, its added-mass term in the measurement model), with the
    exact Jacobian. Measurement noise from the sensors' standard deviations (floored as ``lqr``
    does), process noise ``model_noise**2 T`` per state; it starts at the reference; a lag's
    state ``a`` is known exactly. A user's :class:`~gustctl.estimators.Estimator` gets
    ``predict(u, Q=, run=, k=, model=)`` and ``update(y, R=, run=, k=, a=, model=)``, ``model`` this
    controller, whose :meth:`transition` and :meth:`measurement` (each ``(x, u, context)`` ->
    value and exact Jacobian) are the model it may use.

    **Solver.** The Gauss-Newton SQP of :func:`gustctl.optimal.newton.newton` on the RK4
    discretisation of the plan's lattice (one RK4 step per stage, or more for stages above 5 ms or
    for a lag): ``max_iter_first`` iterations for the plan made before the encounter, then
    ``max_iter`` per plan (one is a real-time iteration). With an actuator delay of ``d`` samples
    the plan starts where the commands in flight end.

    **Cost** (GR 1.25, W 3c, |u| <= 2, horizon to ``t_f``; a 2-core machine on which the previous
    full re-solve per command took 8.4 ms at 200 Hz; docs/problem.md, "MPC in real time"): a
    command 0.09-0.13 ms median, 0.16-0.21 ms p99 at 200-1000 Hz; a plan 2.9-3.5 ms mean (4.2-5 ms
    the longest), every sample at 200 Hz, every third at 500 Hz and every fifth at 1 kHz,
    against a budget of ``M T`` = 5-6 ms. ``benchmarks/bench_mpc.py`` measures both against peer
    MPC codes.

    Parameters
    ----------
    preview : float
        Distance of the gust probe ahead of the leading edge [chords], >= 0 and <= 1000. Default 1.
    horizon : float or "to_end"
        Prediction horizon [chords], > 0 (the distance flown in it, ``U H / c``), or ``"to_end"``
        (up to ``t_f``: the default).
    probe_noise : float
        Standard deviation of the probe's readings [m/s], >= 0 and <= 1e6. Default 0. Run ``i`` draws it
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
    terminal_backoff : float
        Fraction of the box the plans keep clear of [-], >= 0 and <= 0.5: they plan to the inner
        box, ``1 - terminal_backoff`` times ``terminal_tol`` and ``terminal_rate_tol``, so that the
        run lands inside the box it was given although each plan starts from an estimate (through
        a model mismatch, noise-free, the landing misses the planned box by up to 1e-3 of it).
        Default 0.01; 0 plans to the box itself.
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
    estimator : "ekf" or Estimator
        State estimator (class notes, "Estimator"): ``"ekf"`` (default) or a
        :class:`gustctl.estimators.Estimator` object (each run gets its own clone).
    plan_rate : float
        Highest rate of the plan's lattice beyond its first ``M`` samples [Hz], > 0: a plan every
        ``M = ceil(sample_rate / plan_rate)`` samples, its stages ``M`` samples long (at 500 Hz,
        ``M = 3``: 6 ms). Default 200. At or below a sample rate of 200 Hz, a plan every sample.
        A rate below one plan per run (``M`` beyond the run's samples) is one plan for the
        encounter, made before it from the readings then known, followed through its feedback gains.

    Attributes
    ----------
    probe_ : gustctl.preview.GustProbe
        The probe (its tabulated noise-free readings).
    fallbacks_ : int
        Plans whose solve failed numerically (the rest of the previous plan kept instead).
    plan_samples_ : int
        ``M``: samples per plan (and per preparation budget); at most the run's samples plus the
        probe's readings before ``t0`` (every larger ``M`` is one plan for the encounter).
    estimators_ : list of gustctl.estimators.Estimator
        One estimator per run of the current batch (made by ``reset``).
    iterations_ : list of int
        Gauss-Newton iterations of each solve of the last run (run 0 of a batch), the plan made
        before the encounter first.
    """

    name = "mpc"
    description = "receding-horizon optimal control with a gust preview from an upstream probe + EKF"
    uses_gust_foreknowledge = True

    def __init__(self, *, preview: float = 1.0, horizon: Any = "to_end", probe_noise: float = 0.0,
                 beyond: str = "zero", terminal: str = "fixed", terminal_tol: float = 0.0,
                 terminal_rate_tol: float = 0.0, terminal_backoff: float = 0.01, max_iter: int = 1,
                 max_iter_first: int = 50, model_noise: float = 1e-4,
                 tol: float = 5e-8, plan_rate: float = 200.0, estimator: Any = "ekf") -> None:
        self.preview = check_range("preview", preview, ge=0, le=MAX_PREVIEW, unit="chords")
        self.horizon = _check_horizon(horizon)
        self.probe_noise = check_range("probe_noise", probe_noise, ge=0, le=MAX_PROBE_NOISE, unit="m/s")
        self.beyond = check_choice("beyond", beyond, BEYOND)
        self.terminal = check_choice("terminal", terminal, ("fixed", "free"))
        self.terminal_tol = check_range("terminal_tol", terminal_tol, ge=0, unit="rad")
        self.terminal_rate_tol = check_range("terminal_rate_tol", terminal_rate_tol, ge=0, unit="rad/s")
        self.terminal_backoff = check_range("terminal_backoff", terminal_backoff, ge=0, le=0.5)
        self.max_iter = check_integer("max_iter", max_iter, ge=1)
        self.max_iter_first = check_integer("max_iter_first", max_iter_first, ge=1)
        self.model_noise = check_range("model_noise", model_noise, ge=0)
        self.tol = check_range("tol", tol, gt=0)
        self.plan_rate = check_range("plan_rate", plan_rate, gt=0, unit="Hz")
        self.estimator = check_estimator(estimator, ("ekf",))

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
        tau = self.actuator_.actuator_tau
        # Every count below is taken from its float quotient only once that is known to be within
        # its cap (gustctl.validation.ceil_count), so no setting of any magnitude is cast out of range.
        # The plan's lattice: M samples per plan step (a whole number, so plan nodes are instants).
        # From n + j_back samples on (more than a run has, and more than its readings before the
        # first plan) every M behaves alike: one plan for the encounter, made before it.
        most = n + self.probe_.j_back
        quotient = 1.0 / (T * self.plan_rate) - 1e-9
        M = ceil_count(quotient, most, "") if quotient <= most else most
        self.plan_samples_ = M
        steps = lambda span, what: ceil_count(  # noqa: E731
            span / MAX_MODEL_STEP - 1e-9, MAX_STEPS,
            lambda: f"mpc: {what} of {span:g} s needs {span / MAX_MODEL_STEP:.4g} model steps of at most "
                    f"{MAX_MODEL_STEP:g} s, more than the cap of {MAX_STEPS}")
        S_f = steps(T, "a sample period")
        S_c = steps(min(M, n) * T, "a plan step")     # (a plan for the encounter has no coarse stage)
        if tau is not None:                   # resolve the lag as the simulation does
            S_f = max(S_f, int(lag_substeps(np.array([T]), tau)[0]))
            S_c = max(S_c, int(lag_substeps(np.array([min(M, n) * T]), tau)[0]))
        self.substeps_, self.plan_substeps_ = S_f, S_c
        self.samples_, self.n_samples_, self.period_ = inst, n, T
        self._t_first = float(inst[0])
        self.t0_, self.tf_ = t0, tf
        if self.horizon == "to_end":
            self.horizon_samples_ = n
        else:           # a horizon beyond the run is the run's
            reach = self.horizon * p.chord / p.speed / T - 1e-9
            self.horizon_samples_ = ceil_count(reach, n, "") if reach <= n else n
        h = min(self.horizon_samples_, n)
        work = _model_work(n, h, M, S_f, S_c, p.chord / (p.speed * T))
        if work > MAX_MODEL_WORK:
            raise ValueError(f"mpc: sample_rate = {1.0 / T:g} Hz gives {n} samples; with a horizon of {h} samples "
                             f"(a plan every {M} samples, {S_c} model steps per plan step) they make {work:.3g} model "
                             f"steps per run, more than the cap of {MAX_MODEL_WORK:.0e} (hours); lower the sample "
                             "rate or plan_rate, or shorten the horizon")
        if self.terminal == "free":
            self.terminal_ = Terminal.free()
        elif self.terminal_tol > 0:
            inner = 1.0 - self.terminal_backoff          # plan inside the box (terminal_backoff)
            self.terminal_ = Terminal.tolerance(inner * self.terminal_tol, inner * self.terminal_rate_tol or None)
        else:
            self.terminal_ = Terminal.fixed()
        act = self.actuator_
        self.u_max_ = act.u_max
        self.delay_ = int(act.delay_samples)
        self.tau_ = act.actuator_tau
        self.nx_ = 3 if self.tau_ is None else 4
        self.R_ = np.diag(np.maximum(sensors.noise_std, MEASUREMENT_NOISE_FLOOR) ** 2)
        # Process noise on the plant states; a lag's state a is known exactly (no variance).
        self.Q_ = np.diag([self.model_noise ** 2 * T] * 3 + [0.0] * (self.nx_ - 3))
        self._prototype = (ExtendedKalmanEstimator(self.transition, self.measurement, self.Q_, self.R_)
                           if self.estimator == "ekf" else self.estimator)
        # The fine lattice (S_f steps per sample, the last cut at t_f) and the plan's (S_c steps per
        # M samples), both as positions in sample periods from t0 (built once per run).
        self.fine_ = _Lattice(np.arange(n + 1), S_f)

    @property
    def prepare_budget_s(self) -> float | None:
        """Time a preparation may take [s]: the plan made after the command at sample ``k`` is first
        used ``M`` samples later (``plan_samples_``): ``M T``."""
        return getattr(self, "plan_samples_", None) and self.plan_samples_ * self.period_

    def _reset(self, n_runs):
        n, nx = self.n_samples_, self.nx_
        # The probe's noise: its own stream of each run's seed (independent of the sensors' noise).
        rngs = [np.random.default_rng([seed, _PROBE_STREAM]) for seed in self.run_seeds_]
        self.readings_ = [self.probe_.readings(rng) for rng in rngs]
        x_ref = np.r_[self.plant_.reference_state, [0.0] * (nx - 3)]
        P0 = np.diag([1e-12] * 3 + [0.0] * (nx - 3))        # a lag's a is known exactly
        self.estimators_ = []
        for r in range(n_runs):
            est = self._prototype.clone()
            est.reset(x_ref.copy(), P0.copy())
            self.estimators_.append(est)
        self.plan_ = np.full((n_runs, n), np.nan)           # the plan per sample (held per plan step)
        self.gain_ = np.zeros((n_runs, n, nx))              # its feedback gain per sample [rad/s^2 per state]
        # The current window (the samples since the last plan was made and those it predicted
        # through): from sample w0_[r], its predicted states, commands and their transitions.
        W = min(self.plan_samples_ + self.delay_, n) + 1         # a window never holds more than the run
        self.w0_ = np.zeros(n_runs, int)
        self.x_nom_ = np.full((n_runs, W + 1, nx), np.nan)
        self.u_nom_ = np.zeros((n_runs, W))
        self.phi_ = np.zeros((n_runs, W, nx, nx))
        self.gam_ = np.zeros((n_runs, W, nx))
        self.fallbacks_ = 0
        self.iterations_ = []
        self._last_k = self._prepared_k = -1
        self._forecasts = {}
        self._windows = {}
        self._gust_cache = [{} for _ in range(n_runs)]     # per run and phase: (G, G_dot, done) by sample
        self._last_u = np.zeros(n_runs)
        # The first plan is made before the encounter (the wing flies steadily towards the gust
        # with the controller running), from the reference and the readings before t0, so that the
        # first command is a feedback on a prepared plan like every other.
        d = self.delay_
        if d < n:
            for r in range(n_runs):
                self._window(r, -1, 0, x_ref, np.zeros(min(d, n)))
                self._replan(r, -1, d, self.x_nom_[r, d], 0.0)
                W = min(n, self.plan_samples_ + d)
                self._window(r, -1, 0, x_ref, np.r_[np.zeros(d), self.plan_[r, d:W]][:W])

    # ---- the prediction model ----------------------------------------------------
    def _grid(self, r: int, k: int, lattice: "_Lattice", lo: int, hi: int) -> TimeGrid:
        """The lattice's nodes ``lo..hi`` with run ``r``'s gust averages as known at sample ``k``."""
        pos = lattice.pos[lo:hi + 1]
        t = self._times(pos)
        # The nodes, then the midpoints, in one pass.
        G, Gd = self._averages(r, k, np.concatenate((pos, 0.5 * (pos[:-1] + pos[1:]))))
        c = pos.size
        return TimeGrid(t, np.diff(t), G[:c], Gd[:c], G[c:], Gd[c:])

    def _times(self, pos: np.ndarray) -> np.ndarray:
        """Times [s] of positions [sample periods from t0]; the last sample is cut at t_f."""
        n, T = self.n_samples_, self.period_
        last = self.samples_[-1]
        return np.where(pos < n - 1, self.t0_ + pos * T, last + (pos - (n - 1)) * (self.tf_ - last))

    def _forecast(self, r: int, k: int) -> tuple[np.ndarray, int]:
        """Run ``r``'s readings as a plan made after sample ``k`` assumes them.

        The plan is first used ``M`` samples later (``plan_samples_``) and then for ``M`` samples;
        a re-solve at each of them would know the readings up to then. The plan forecasts the
        readings up to the middle of its use (rounded up), ``k + M + M // 2``, on the line fitted to the last
        ``M + 1`` readings (the field is smooth over a few samples; a noisy probe's noise is
        averaged by the fit); beyond them ``beyond`` stands, as for every law with a preview."""
        rd, M, n = self.readings_[r], self.plan_samples_, self.n_samples_
        if k < 0:
            return rd, k
        hit = self._forecasts.get(r)
        if hit is not None and hit[0] == k:
            return hit[1], hit[2]
        jb = self.probe_.j_back
        j = jb + k
        k_f = min(n - 1, k + M + M // 2)
        out = rd
        if k_f > k:
            # Least-squares slope over the last M + 1 readings (past is centred), or all there are
            # when a plan spans more samples than have been read (a plan rate below the run's).
            L = min(M, j)
            past = np.arange(-L, 1.0) + 0.5 * L
            slope = float(past @ rd[j - L:j + 1]) / float(past @ past)
            out = rd.copy()
            out[j + 1:j + 1 + k_f - k] = rd[j] + slope * np.arange(1, k_f - k + 1)
        self._forecasts[r] = (k, out, k_f)
        return out, k_f

    def _averages(self, r: int, k: int, pos: np.ndarray):
        """``G``, ``G_dot`` at positions ``pos`` [sample periods] as a plan made after sample ``k`` by run
        ``r`` knows them (:meth:`_forecast`)."""
        probe, n = self.probe_, self.n_samples_
        rd, k_f = self._forecast(r, k)
        G, Gd = np.empty(pos.size), np.empty(pos.size)
        m = np.floor(pos + 1e-9).astype(int)
        phase = np.round(pos - m, 9)
        on = m < n - 1
        for ph in np.unique(phase[on]):
            sel = np.flatnonzero(on & (phase == ph))
            ms, ph = m[sel], float(ph)
            # Averages that read only the readings of samples up to k are final: kept for the run.
            final = ms - probe.reading_lag(ph) <= k
            cache = self._gust_cache[r].get(ph)
            if cache is None:
                cache = self._gust_cache[r][ph] = (np.empty(n), np.empty(n), np.zeros(n, bool))
            Gc, Gdc, done = cache
            new = ms[final & ~done[ms]]
            if new.size:
                Gc[new], Gdc[new] = probe.averages(rd, k_f, new, ph)
                done[new] = True
            G[sel[final]], Gd[sel[final]] = Gc[ms[final]], Gdc[ms[final]]
            if not final.all():
                G[sel[~final]], Gd[sel[~final]] = probe.averages(rd, k_f, ms[~final], ph)
        if not on.all():
            G[~on], Gd[~on] = probe.averages_at(rd, k_f, self._times(pos[~on]))
        return G, Gd

    def _problem(self, r: int, k: int, lattice: "_Lattice", s0: int, s1: int, x0, terminal,
                 u_prev: float | None = None):
        """The problem on samples ``s0 .. s1 - 1`` of ``lattice`` (its steps there) from state ``x0``,
        with run ``r``'s gust known at ``k``; the rate limit from the command ``u_prev`` before ``s0``."""
        from ..optimal.constraints import RateLimit
        from ..optimal.problem import DiscreteProblem

        lo, hi = lattice.node_of(s0), lattice.node_of(s1)
        grid = self._grid(r, k, lattice, lo, hi)
        sample = lattice.stage[lo:hi] - lattice.stage[lo]
        rate = self.actuator_.u_rate_max
        rows = () if rate is None or u_prev is None else (RateLimit(rate, u_prev),)
        return DiscreteProblem(self.plant_, grid, u_interpolation="previous", sample=sample, terminal=terminal,
                               u_max=self.u_max_, x0=x0, actuator_tau=self.tau_, constraints=rows)

    def _window(self, r: int, k: int, s0: int, x0: np.ndarray, u: np.ndarray) -> None:
        """Predict run ``r`` from ``x0`` at sample ``s0`` under the held commands ``u`` (one per sample):
        the states ``x_nom_``, the commands ``u_nom_`` and the transitions ``phi_``, ``gam_``."""
        from ..optimal.constraints import Terminal

        W = u.size
        self.w0_[r] = s0
        self.x_nom_[r, 0] = x0
        if W == 0:
            return
        # The windows have one structure (W samples of S_f steps; the last sample's cut at t_f):
        # made once per run and moved to each window's gust and state.
        key = (W, s0 + W == self.n_samples_)
        lat = self.fine_
        template = self._windows.get(key)
        if template is None:
            prob = self._windows[key] = self._problem(r, k, lat, s0, s0 + W, x0, Terminal.free())
        else:
            prob = template.moved(self._grid(r, k, lat, lat.node_of(s0), lat.node_of(s0 + W)), x0)
        run = prob.rollout(np.asarray(u, float))
        S = self.substeps_
        X = np.asarray(prob.states(run), float)
        self.x_nom_[r, 1:W + 1] = X[S::S]
        self.u_nom_[r, :W] = u
        d = prob.derivatives(run)
        _transitions(d.A, np.ascontiguousarray(d.B[:, 0]), np.repeat(np.arange(W), S), self.phi_[r, :W],
                     self.gam_[r, :W])
    # ---- the law: feedback on the sample path ---------------------------------------
    def _command(self, t, y):
        T, n = self.period_, self.n_samples_
        # The sample the time falls in (the closed loop calls at the instants themselves).
        at = (t - self._t_first) / T + 1e-6          # compared before it is cast: any finite t is a sample
        k = 0 if not at > 0 else (n - 1 if at >= n - 1 else int(math.floor(at)))
        if k < self._last_k:
            raise ValueError(f"mpc: t = {t!r} s is before the previous command's sample (reset() first)")
        if k == self._last_k:                        # again within the sample: its command
            return self._last_u.copy()
        # A caller that does not call prepare() (the closed loop does) has it done here; a sample
        # without a command holds the last one, its estimate the prediction.
        for j in range(self._last_k, k):
            if j >= 0 and self._prepared_k < j:
                self._prepare_after(j)
        self._last_k = k
        a_now = self.a_applied_                      # the acceleration felt now (u_held without a lag)
        nx, d = self.nx_, self.delay_
        out = np.zeros(self.n_runs_)
        for r in range(self.n_runs_):
            est = self.estimators_[r]
            if nx == 4:
                x = est.x
                x[3] = a_now[r]                     # the lag's state, known exactly
                est.x = x
            est.update(y[r], R=self.R_, run=r, k=k, a=float(a_now[r]), model=self)
            x = est.x
            s = k + d                                # the sample this command acts at
            if s >= n:
                continue
            w = k - self.w0_[r]
            dev = x - self.x_nom_[r, w]
            for j in range(k, s):                    # through the commands in flight
                dev = self.phi_[r, j - self.w0_[r]] @ dev
            out[r] = self.plan_[r, s] + self.gain_[r, s] @ dev
        self._last_u = out
        return out

    # ---- the law: preparation off the sample path -----------------------------------
    def prepare(self) -> None:
        """The preparation after each command (off the sample path: on a second core, or in the rest
        of the period): the estimator's prediction to the next sample and, every ``M`` samples
        (``plan_samples_``), one Gauss-Newton iteration of the plan ``M`` samples ahead and its
        feedback gain."""
        if self.is_setup and getattr(self, "_prepared_k", 0) < self._last_k:
            self._prepare_after(self._last_k)

    def _prepare_after(self, k: int) -> None:
        """:meth:`prepare` after the command at sample ``k``."""
        self._prepared_k = k
        n, M, d = self.n_samples_, self.plan_samples_, self.delay_
        if k + 1 >= n:
            return
        u_app = self.u_applied_
        new_window = (k + d) % M == 0                # a new window, and the plan beyond it
        in_flight = np.array(self.actuator_line_.in_flight(), float).reshape(-1, self.n_runs_) if new_window else None
        for r in range(self.n_runs_):
            x = self.estimators_[r].x
            if new_window:
                W = min(n - k, M + d)
                u = np.concatenate(([u_app[r]], in_flight[:, r], self.plan_[r, k + d + 1:k + W]))[:W]
                self._window(r, k, k, x, u)
                if k + W < n:
                    self._replan(r, k, k + W, self.x_nom_[r, W], float(u[-1]))
            self.estimators_[r].predict(float(u_app[r]), Q=self.Q_, run=r, k=k, model=self)

    # ---- the estimator's model (the callables of its ExtendedKalmanEstimator) ------------
    def transition(self, x, u, context):
        """State after sample ``k`` of run ``r`` (``context``) under the applied command ``u``, from the
        estimate ``x``: the window's prediction and its exact transition, to first order in the
        estimate's distance from it (``x_nom + Phi (x - x_nom_k) + Gamma (u - u_nom_k)``), and
        ``Phi``."""
        r, k = context["run"], context["k"]
        w = k - self.w0_[r]
        F = self.phi_[r, w]
        x_next = self.x_nom_[r, w + 1] + F @ (np.asarray(x, float) - self.x_nom_[r, w]) \
            + self.gam_[r, w] * (float(u) - self.u_nom_[r, w])
        return x_next, F

    def measurement(self, x, u, context):
        """``[C_L, theta, theta_dot]`` at the estimate ``x`` while the acceleration ``a`` is felt, with the
        probe's ``G`` at sample ``k``, and its exact Jacobian (the added mass feels a lag's ``a``)."""
        r, k, a = context["run"], context["k"], context["a"]
        x = np.asarray(x, float)
        G, Gd = self._sample_gust(r, k)
        c = self.plant_.coefficients
        th, thd, q = float(x[0]), float(x[1]), float(x[2])
        cl = equations_in(math)(c, th, thd, q, a, G, Gd)[3]          # the model on floats (plant.py)
        cl0, cl1, cl2 = jacobian_entries_in(math)(c, th, thd, q, a, G, Gd)[3:]
        H = np.zeros((3, self.nx_))
        H[0, :3] = cl0, cl1, cl2
        if self.nx_ == 4:
            H[0, 3] = c.D                            # dC_L/da: the added mass
        H[1, 0] = H[2, 1] = 1.0
        return np.array([cl, th, thd]), H

    def _sample_gust(self, r: int, k: int) -> tuple[float, float]:
        """``G``, ``G_dot`` at sample ``k`` as run ``r``'s probe knows them then (the table of the plans
        when it holds them: an average at a sample reads no later reading unless the probe is at the
        leading edge)."""
        cache = self._gust_cache[r].get(0.0)
        if cache is not None and cache[2][k]:
            return float(cache[0][k]), float(cache[1][k])
        G, Gd = self.probe_.averages(self.readings_[r], k, np.array([k]))
        return float(G[0]), float(Gd[0])

    def _replan(self, r: int, k: int, s0: int, x0: np.ndarray, u_prev: float = 0.0) -> None:
        """One plan of run ``r`` from state ``x0`` at sample ``s0`` with the gust known at sample ``k``
        and the command ``u_prev`` [rad/s^2] applied before ``s0`` (for the rate limit): the plan
        ``plan_[r, s0:]`` and its feedback gain. A cold start (no plan yet) iterates up to
        ``max_iter_first`` times, a warm one ``max_iter``; a solve that fails numerically keeps the
        previous plan (counted in ``fallbacks_``)."""
        from ..optimal.constraints import ActiveSet, Terminal
        from ..optimal.iterate import evaluate
        from ..optimal.newton import newton

        n = self.n_samples_
        M = self.plan_samples_
        lat = _Lattice.plan(s0, M, self.substeps_, self.plan_substeps_, n)
        s1 = lat.boundary_at_least(min(n, s0 + self.horizon_samples_))
        terminal = self.terminal_ if s1 == n else Terminal.free()
        starts = lat.starts(s0, s1)                       # each plan step's first sample
        plan = self.plan_[r]
        first = not np.isfinite(plan[s0])
        u0 = plan[starts].copy()
        finite = np.isfinite(u0)
        if not finite.all():                    # the horizon moved on: extend with the last value
            u0[~finite] = u0[finite][-1] if finite.any() else 0.0
        ends = np.append(starts[1:], s1)
        if not first and s1 == n and terminal.kind == "fixed" and starts.size < 2:
            return      # one held command cannot meet both end conditions: the plan made for them stands
        try:
            prob = self._problem(r, k, lat, s0, s1, x0, terminal, u_prev)
            x = evaluate(prob, prob.clip(u0), tol=self.tol)
            active = None
            if not first and (self.u_max_ is not None or self.actuator_.u_rate_max is not None):
                active = ActiveSet.at(prob, x.values)      # the shifted plan's held rows, held again
            # A warm start is a real-time iteration: Gauss-Newton steps (the hybrid's second-order
            # term pays only over many iterations).
            res = newton(prob, u0, tol=self.tol, active0=active, evaluate_last=first,
                         max_iter=self.max_iter_first if first else self.max_iter,
                         hessian="auto" if first else "gauss-newton", start=x, optimality_test=first)
            u_new = np.asarray(res.u, float)
            if not np.all(np.isfinite(u_new)):
                raise FloatingPointError("non-finite plan")
            gains = _feedback_gains(prob, x.d, res.active_set, min(M, starts.size))[:, :self.nx_]
            if r == 0:
                self.iterations_.append(int(res.iterations))
        except (NumericalError, np.linalg.LinAlgError):     # FloatingPointError included
            self.fallbacks_ += 1
            u_new, gains = u0, np.zeros((1, self.nx_))
        plan[s0:s1] = np.repeat(u_new, ends - starts)
        self.gain_[r, s0:s1] = 0.0
        self.gain_[r, starts[:len(gains)]] = gains


class _Lattice:
    """Steps on samples: stage boundaries ``bounds`` [sample indices], stage ``i`` cut into ``S[i]``
    equal steps; ``pos`` the nodes [sample periods from t0], ``stage`` each step's stage."""

    def __init__(self, bounds: np.ndarray, S) -> None:
        self.bounds = b = np.asarray(bounds, int)
        self.S = S = np.broadcast_to(np.asarray(S, int), (b.size - 1,)).copy()
        if np.all(S == 1):                  # a step per stage (the common case: no sub-steps)
            steps = np.arange(b.size - 1)
            self.pos = b.astype(float)
            first = np.arange(b.size)
        else:
            steps = np.repeat(np.arange(b.size - 1), S)
            first = np.concatenate(([0], np.cumsum(S)))
            frac = (np.arange(steps.size) - first[steps]) / S[steps]
            self.pos = np.append(b[steps] + (b[steps + 1] - b[steps]) * frac, b[-1]).astype(float)
        self.stage = steps
        self._first = first

    @classmethod
    def plan(cls, s0: int, M: int, S_f: int, S_c: int, n: int) -> "_Lattice":
        """A plan's lattice from sample ``s0``: its first ``M`` samples one stage each (the samples
        the plan commands before the next is ready), then a stage every ``M`` samples from the next
        multiple of ``M`` (``S_f`` and ``S_c`` steps), to ``n``."""
        head = np.arange(s0, min(n, s0 + M))
        nxt = -(-(s0 + M) // M) * M
        tail = np.arange(nxt, n, M)
        b = np.concatenate((head, [min(n, s0 + M)], tail, [n]))       # non-decreasing
        b = b[np.append(True, b[1:] != b[:-1])]
        S = np.where(np.diff(b) <= 1, S_f, S_c)
        return cls(b, S)

    def node_of(self, s: int) -> int:
        i = int(np.searchsorted(self.bounds, s))
        if i >= self.bounds.size or self.bounds[i] != s:
            raise KeyError(f"sample {s} is not a stage boundary")
        return int(self._first[i])

    def boundary_at_least(self, s: int) -> int:
        return int(self.bounds[np.searchsorted(self.bounds, s)])

    def starts(self, s0: int, s1: int) -> np.ndarray:
        b = self.bounds
        return b[(b >= s0) & (b < s1)]


@compile_on_first_call
def _transitions(A, b, sample, phi, gam) -> None:
    """Compose the steps of each sample: ``phi[j]`` = d x_end / d x_start, ``gam[j]`` = d x_end / d u_j."""
    nx = A.shape[1]
    j_prev = -1
    tmp = np.empty((nx, nx))
    tg = np.empty(nx)
    for i in range(sample.size):
        j = sample[i]
        if j != j_prev:
            for a in range(nx):
                gam[j, a] = 0.0
                for c in range(nx):
                    phi[j, a, c] = 1.0 if a == c else 0.0
            j_prev = j
        for a in range(nx):
            v = b[i, a]
            for c in range(nx):
                v += A[i, a, c] * gam[j, c]
            tg[a] = v
            for e in range(nx):
                w = 0.0
                for c in range(nx):
                    w += A[i, a, c] * phi[j, c, e]
                tmp[a, e] = w
        for a in range(nx):
            gam[j, a] = tg[a]
            for e in range(nx):
                phi[j, a, e] = tmp[a, e]


def _feedback_gains(prob, d, active, m: int) -> np.ndarray:
    """The first ``m`` stage controls' responses to the state at their stage, ``d v_j / d X_j``
    [rad/s^2 per state unit], shape (m, nx + 1): the Riccati sweep of the Gauss-Newton subproblem
    (:class:`gustctl.optimal.riccati.StageForm`) with the rows held at the plan (the actuator bound,
    the terminal box) as stiff barriers and the terminal equalities through their multipliers:
    ``K_j - kappa_j S_j^-1 E^T Psi_j``, ``Psi_j`` the closed loop from stage ``j`` to the end and
    ``S_j`` the terminal state's response to the multipliers from there."""
    from ..optimal.riccati import _forward, _sensitivity

    st = prob.stages
    out = np.zeros((m, prob.nx + 1))
    if not st.supported:
        return out
    if st.settled is not None and st.settled[0] == active:
        # The subproblem's own factorisation: its held control rows fix their stages exactly, its
        # held terminal rows join the terminal equalities.
        _, data, fac = st.settled
    else:
        data = st.assemble(d, 1e-8)
        scale = float(np.max(np.abs(data[2]))) or 1.0
        held = (active.state != 0) & ~prob.equality
        fac = st.factor(data, np.where(held, 1e8 * scale, 0.0))
        if fac is None:
            return out
    K, Acl, kap, G, Et = fac["K"], fac["Acl"], fac["kap"], data[1], fac["Et"]
    n, M, me = st.n, st.M, Et.shape[1]
    out[:] = K[:m]
    if not me:
        return out
    # Psi_j (the closed loop from stage j to the end) and Xi_j (the end state's response to the
    # multipliers from stage j) at the last stage wanted by forward sweeps, then back to stage 0
    # by Psi_j = Psi_(j+1) Acl_j, Xi_j = Xi_(j+1) + Psi_(j+1) G_j kap_j.
    last = min(m, M) - 1
    steps = M - last
    X, v = np.zeros((steps + 1, n)), np.zeros(steps)
    zf, znu, eye = np.zeros(steps), np.zeros(me), np.eye(n)
    Psi = np.empty((n, n))
    for i in range(n):
        _forward(K[last:], Acl[last:], G[last:], zf, kap[last:], znu, eye[i], X, v)
        Psi[:, i] = X[steps]
    Xi = np.zeros((n, me))
    _sensitivity(Acl[last:], G[last:], kap[last:], np.zeros((n, me)), Xi)
    S, R = np.empty((last + 1, me, me)), np.empty((last + 1, me, n))
    for j in range(last, -1, -1):
        if j < last:
            Xi = Xi + Psi @ np.outer(G[j], kap[j])
            Psi = Psi @ Acl[j]
        S[j], R[j] = Et.T @ Xi, Et.T @ Psi
    # The multipliers' response S_j^-1 R_j: one batched solve, least squares where S_j is singular.
    well = np.linalg.cond(S) < 1e12
    coupling = np.empty((last + 1, me, n))
    if well.all():
        coupling[:] = np.linalg.solve(S, R)
    else:
        for j in range(last + 1):
            coupling[j] = np.linalg.lstsq(S[j], R[j], rcond=1e-12)[0]
    out[:last + 1] = K[:last + 1] - np.einsum("je,jen->jn", kap[:last + 1], coupling)
    return out


def _model_work(n: int, h: int, M: int, S_f: int, S_c: int, chord_periods: float) -> float:
    """Model steps of one run [model steps' time], as a float (no count is cast): its plans, one every
    ``M`` of the ``n`` samples over the horizon's ``h`` samples (``S_c`` steps per plan step), and each
    sample's own work: its ``S_f`` steps, the feedback and the estimator (:data:`_SAMPLE_WORK`) and the
    probe's chord averages (a correlation over ``chord_periods + 5`` readings, the chord's length in
    probe spacings: :data:`_READINGS_PER_STEP`)."""
    plans = (h * (n - h) + h * (h + 1) / 2) * S_c / M ** 2
    return plans + n * (S_f + _SAMPLE_WORK + (chord_periods + 5.0) / _READINGS_PER_STEP)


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
