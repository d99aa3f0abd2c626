"""MPC command time against peers (CasADi RTI, warm-started IPOPT, do-mpc) and against one sample period.

Run from the repository root (peers: ``pip install ".[bench]"``, i.e. casadi and do-mpc)::

    python benchmarks/bench_mpc.py [--rate 200|500|1000] [--preview 4 1.5] [--repeat 3]
                                   [--peers casadi-rti,ipopt-warm,do-mpc] [--dompc-commands 40]
                                   [--no-baseline] [--quick]

**Against peers** (tracker issue 21 item 5). GR 1.25, W 3c, x_C 0.25c, |u| <= 2 rad/s^2 held
at ``--rate``, noise-free, the horizon to the end with the fixed end (gustctl's ``mpc``
default), the probe ``--preview`` chords ahead. Every law is a Controller run in gustctl's own
closed loop (``simulate_closed_loop``, ``Sensors(sample_rate=...)``, ``Actuator(u_max=2)``) and
sees what ``mpc`` sees (``benchmarks/_peers.py`` says how, and the one difference: the peers
invert the measured C_L for q where ``mpc`` runs an EKF). Runs are interleaved (for each repeat,
every law once) and each peer's median command time is divided by gustctl's of the same repeat;
the ratio printed is the median of those. Per law: J, J / J_mpc - 1, J / J* - 1 against the
sampled optimum ``solve_optimal(plant, grid, sample_rate=rate, u_max=2)``, median / p99 / max
command time (the closed loop's own ``timing``; medians over repeats, max of the maxima).

do-mpc solves the full-length problem at every sample (one fixed horizon; see ``DoMPC``), a
few hundred ms per command on two cores: by default it solves only the first
``--dompc-commands`` samples of each run and then plays its last plan; its times are those
commands' and its J (marked ``*``) is not the law's. ``--dompc-commands 0`` runs it whole.

**Baseline** (as before): per case (bounded actuator, 1.5 chords of preview, noise-free and
noisy), gustctl's median and max command time, their ratio to the sample period (the issue:
below 1 at 200 Hz) and to one cold ``solve_optimal`` of the whole encounter at the same rate; J
against its matched bound and saturated LQR.

``--quick``: one repeat, no warm-up run, ``--dompc-commands 10``, the baseline's first case only.
The exit status is 0 when every run completed (a missed period is reported, not an error).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import warnings

# One BLAS/OpenMP thread per process (unless the caller sets otherwise): on two cores the idle worker
# threads a peer's IPOPT or LAPACK leaves spinning otherwise slow the law measured after it (the
# gustctl baseline's commands took 0.44 ms after the peers, 0.13 ms alone).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from _common import ROOT  # noqa: F401  (puts the project on the path)

import gustctl as g
from gustctl.controllers.mpc import MPCController
from gustctl.optimal import Terminal
from gustctl.sensors import Actuator, Sensors, sample_instants

PEERS = ("casadi-rti", "ipopt-warm", "do-mpc")


def make_law(name: str, preview: float, dompc_commands: int):
    if name == "mpc":
        return MPCController(preview=preview)
    import _peers

    if name == "casadi-rti":
        return _peers.CasadiRTI(preview=preview)
    if name == "ipopt-warm":
        return _peers.IpoptWarm(preview=preview)
    if name == "do-mpc":
        return _peers.DoMPC(preview=preview, max_commands=dompc_commands)
    raise ValueError(f"unknown law {name!r}; peers are {', '.join(PEERS)}")


def timing_of(law, traj) -> tuple[float, float, float, float, float]:
    """Median, p99 and max command time [s] of a run (a truncated do-mpc run: its solved commands),
    and the preparation's mean and p99 [s] (gustctl's mpc prepares off the sample path; 0 for the
    peers, which do all their work in the command)."""
    times = getattr(law, "solve_times_", None)
    if getattr(law, "max_commands", 0) and times:
        d = np.asarray(times)
        return float(np.median(d)), float(np.percentile(d, 99)), float(np.max(d)), 0.0, 0.0
    t = traj.timing
    return (t["command_median_s"], t["command_p99_s"], t["command_max_s"], t.get("prepare_mean_s") or 0.0,
            t.get("prepare_p99_s") or 0.0)


def against_peers(args, preview: float) -> bool:
    rate = args.rate
    plant = g.case_plant(gust_ratio=1.25, gust_width=3.0, pitch_axis=0.25)
    grid = g.time_grid(plant, args.steps)
    sensors, actuator = Sensors(sample_rate=rate), Actuator(u_max=2.0)
    names = ["mpc"] + list(args.peers)
    laws, setup_s = {}, {}
    for name in names:                      # set up once (solver construction is not a command)
        law = make_law(name, preview, args.dompc_commands)
        start = time.perf_counter()
        try:
            law.setup(plant, grid, sensors, actuator)
        except ModuleNotFoundError as exc:
            print(f"  {name}: not run ({exc.name} is not installed: pip install '.[bench]')")
            continue
        setup_s[name] = time.perf_counter() - start
        laws[name] = law
    run = lambda law: g.simulate_closed_loop(plant, law, grid=grid, sensors=sensors, actuator=actuator)  # noqa: E731
    if not args.quick:                      # warm-up: compiled kernels and caches
        for name, law in laws.items():
            if name != "do-mpc":
                run(law)
    res = {n: {"J": [], "med": [], "p99": [], "max": [], "wall": [], "prep": [], "prep99": []} for n in laws}
    for _ in range(args.repeat):            # interleaved: the machine's load hits every law alike
        for name, law in laws.items():
            start = time.perf_counter()
            traj = run(law)
            res[name]["wall"].append(time.perf_counter() - start)
            med, p99, mx, prep, prep99 = timing_of(law, traj)
            r = res[name]
            r["prep"].append(prep)
            r["prep99"].append(prep99)
            r["J"].append(traj.cost)
            r["med"].append(med)
            r["p99"].append(p99)
            r["max"].append(mx)
            r["err"] = traj.terminal_error
    optimum = g.solve_optimal(plant, grid, sample_rate=rate, u_max=2.0)
    j_star, j_mpc = optimum.cost, res["mpc"]["J"][-1]
    n_samples = len(sample_instants(float(grid.t[0]), float(grid.t[-1]), 1.0 / rate))
    print(f"\nGR 1.25, W 3c, x_C 0.25c, |u| <= 2 rad/s^2 held at {rate:g} Hz ({n_samples} samples, period "
          f"{1e3 / rate:.2f} ms), preview {preview:g} chords, noise-free, horizon to t_f, fixed end; "
          f"{args.repeat} interleaved repeat(s)")
    print(f"sampled optimum J* = {j_star:.9e} s ({'converged' if optimum.converged else 'NOT CONVERGED'})")
    print(f"{'law':>11} | {'J [s]':>15} {'J/J_mpc-1':>10} {'J/J*-1':>10} {'|end err|':>9} | {'median ms':>9} "
          f"{'p99 ms':>8} {'max ms':>8} {'x mpc':>7} | {'prep ms':>7} {'prep99':>7} {'work/T':>6} | "
          f"{'setup s':>7} {'run s':>7}")
    for name in laws:
        r = res[name]
        J = r["J"][-1]
        spread = max(r["J"]) - min(r["J"])
        ratio = statistics.median(m / g0 for m, g0 in zip(r["med"], res["mpc"]["med"]))
        mark = "*" if getattr(laws[name], "max_commands", 0) else " "
        print(f"{name:>11} | {J:15.9e}{mark}{J / j_mpc - 1:+10.2e} {J / j_star - 1:+10.2e} "
              f"{float(np.max(np.abs(r['err']))):9.1e} | {statistics.median(r['med']) * 1e3:9.3f} "
              f"{statistics.median(r['p99']) * 1e3:8.2f} {max(r['max']) * 1e3:8.2f} {ratio:7.2f} | "
              f"{statistics.median(r['prep']) * 1e3:7.3f} {statistics.median(r['prep99']) * 1e3:7.2f} "
              f"{(statistics.median(r['med']) + statistics.median(r['prep'])) * rate:6.2f} | "
              f"{setup_s[name]:7.2f} {statistics.median(r['wall']):7.1f}"
              + (f"  (J varies by {spread:.1e} over repeats)" if spread > 1e-12 * abs(J) else ""))
    notes = {
        "mpc": "gustctl: feedback on the sample path (EKF update, the plan through its Riccati gain); off it "
               "(prep: mean per sample, p99) the EKF prediction and every M samples one Gauss-Newton iteration "
               "of the plan; work/T = (command median + prep mean) / period",
        "casadi-rti": "multiple shooting, 1 Gauss-Newton step per sample, qrqp, warm start from the shifted plan "
                      f"and multipliers, linearisation {'JIT-compiled (gcc)' if getattr(laws.get('casadi-rti'), 'jit_used_', False) else 'not compiled (no C compiler)'}",
        "ipopt-warm": "the same NLP solved by IPOPT (MUMPS, exact Hessian, tol 1e-10) at every sample, warm start",
        "do-mpc": f"do-mpc {_dompc_version()} MPC, IPOPT, fixed horizon of all {n_samples} samples, zero-length "
                  "stages past t_f, do-mpc's own warm start",
    }
    for name, law in laws.items():
        extra = ""
        if name == "do-mpc" and law.max_commands:
            extra = (f"; * only the first {law.max_commands} samples solved (times are theirs), then its last "
                     "plan played: J is not the law's")
        if name in ("ipopt-warm",) and getattr(law, "iters_", None):
            extra = f"; IPOPT iterations per sample: median {statistics.median(law.iters_[1:]):g}, max {max(law.iters_[1:])}"
        fb = getattr(law, "fallbacks_", 0)
        if fb:
            extra += f"; {fb} failed solve(s) replayed the plan"
        print(f"  {name}: {notes[name]}{extra}")
    print("  state: the peers take theta, theta_dot as measured and q from inverting the measured C_L with the "
          "probe's G (noise-free, exact model)")
    return True


def _dompc_version() -> str:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import do_mpc
        return do_mpc.__version__
    except ModuleNotFoundError:
        return "(not installed)"


def baseline(args) -> bool:
    """Today's baseline: the command time against one sample period and a cold solve."""
    period = 1.0 / args.rate
    cases = [(1.25, 3.0, 2.0, 0.0, 0.0), (0.75, 5.0, 1.0, 0.0, 0.0), (1.25, 3.0, 2.0, 0.01, 0.004)]
    if args.quick:
        cases = cases[:1]
    repeat = args.repeat
    print(f"\nBaseline: MPC at {args.rate:g} Hz (period {period * 1e3:.2f} ms), preview 1.5 chords, horizon to the "
          f"end; medians of {repeat} runs")
    ok = True
    for gr, width, u_max, noise_cl, probe_noise in cases:
        plant = g.case_plant(gust_ratio=gr, gust_width=width)
        grid = g.time_grid(plant, args.steps)
        sensors = Sensors(sample_rate=args.rate, noise_cl=noise_cl)
        actuator = Actuator(u_max=u_max)
        spec = f"mpc:preview=1.5,probe_noise={probe_noise}"
        medians, maxima, walls = [], [], []
        for _ in range(repeat):
            start = time.perf_counter()
            traj = g.simulate_closed_loop(plant, spec, grid=grid, sensors=sensors, actuator=actuator)
            walls.append(time.perf_counter() - start)
            medians.append(traj.timing["command_median_s"])
            maxima.append(traj.timing["command_max_s"])
        solves = []
        for _ in range(repeat):
            start = time.perf_counter()
            g.solve_optimal(plant, grid, sample_rate=args.rate, u_max=u_max)
            solves.append(time.perf_counter() - start)
        med, solve = statistics.median(medians), statistics.median(solves)
        e = traj.terminal_error
        bound = g.solve_optimal(plant, grid, sample_rate=args.rate, u_max=u_max,
                                terminal=Terminal.target(float(e[0]), float(e[1]))).cost
        lqr = g.simulate_closed_loop(plant, "lqr", grid=grid, sensors=sensors, actuator=actuator).cost
        ok &= med < period
        print(f"GR {gr:g}, W {width:g}c, |u| <= {u_max:g}, noise_cl {noise_cl:g}, probe {probe_noise:g} m/s: "
              f"command median {med * 1e3:.2f} ms (max {statistics.median(maxima) * 1e3:.1f} ms), "
              f"{med / period:.2f} of a period, {med / solve:.3f} of a cold solve ({solve * 1e3:.1f} ms); "
              f"run {statistics.median(walls):.2f} s; J {traj.cost:.5g} s = {traj.cost / bound:.4f} x bound, "
              f"{traj.cost / lqr:.3f} x saturated LQR")
    print("median command below one sample period in every case" if ok else
          "SLOWER THAN ONE SAMPLE PERIOD (on this machine, under its current load)")
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=200.0, help="sample rate [Hz] (>= 200: one RK4 step per sample)")
    ap.add_argument("--preview", type=float, nargs="+", default=[4.0, 1.5], help="probe distance(s) [chords]")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved repeats")
    ap.add_argument("--peers", default=",".join(PEERS),
                    help=f"comma-separated subset of {','.join(PEERS)} ('' or 'none': gustctl alone)")
    ap.add_argument("--dompc-commands", type=int, default=None,
                    help="do-mpc solves this many samples per run, then plays its plan (0: all; default 40, "
                         "10 with --quick)")
    ap.add_argument("--steps", type=int, default=1000, help="grid steps of the case")
    ap.add_argument("--no-baseline", action="store_true", help="leave out the baseline cases")
    ap.add_argument("--no-peers", action="store_true", help="only the baseline")
    ap.add_argument("--quick", action="store_true", help="one repeat, no warm-up, fewer do-mpc commands and cases")
    args = ap.parse_args(argv)
    peers = [p.strip() for p in args.peers.split(",") if p.strip() and p.strip() != "none"]
    bad = [p for p in peers if p not in PEERS]
    if bad:
        ap.error(f"unknown peer(s) {', '.join(bad)}; choose from {', '.join(PEERS)}")
    args.peers = peers
    if args.quick:
        args.repeat = 1
    if args.dompc_commands is None:
        args.dompc_commands = 10 if args.quick else 40
    if args.rate < 200:
        ap.error("--rate below 200 Hz: gustctl's mpc would take several RK4 steps per sample, the peers one")
    print(f"gustctl {g.__version__ if hasattr(g, '__version__') else ''} MPC benchmark; numpy {np.__version__}"
          + "".join(f", {m} {v}" for m, v in _versions()))
    if not args.no_peers:
        for preview in args.preview:
            against_peers(args, preview)
    if not args.no_baseline:
        baseline(args)
    return 0


def _versions():
    out = []
    try:
        import casadi
        out.append(("casadi", casadi.__version__))
    except ModuleNotFoundError:
        pass
    v = _dompc_version()
    if "not" not in v:
        out.append(("do-mpc", v))
    return out


if __name__ == "__main__":
    sys.exit(main())
