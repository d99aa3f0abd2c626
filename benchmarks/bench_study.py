"""Study-runner benchmark (not part of the test run).

1. ``gustctl run paper`` (the shipped study) end to end from a cold cache (median of
   ``--repeats`` runs, each into a fresh directory), then with a warm cache.
2. A 200-case sweep on a Dask LocalCluster with 1 and with 2 workers, in the same
   run; the clusters are started before the clock starts, the study from a cold cache.

    python benchmarks/bench_study.py [--repeats 3] [--cases 200] [--no-report]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def timed_cli(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gustctl", *args], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def paper(repeats: int, report: bool) -> None:
    extra = [] if report else ["--no-report"]
    cold, warm = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            cold.append(timed_cli(["run", "paper", "--out", tmp, *extra]))
            warm.append(timed_cli(["run", "paper", "--out", tmp, *extra]))
    print(f"paper cold cache: median {statistics.median(cold):.2f} s  (runs: "
          + ", ".join(f"{x:.2f}" for x in cold) + ")  target < 60 s")
    print(f"paper warm cache: median {statistics.median(warm):.2f} s  (runs: "
          + ", ".join(f"{x:.2f}" for x in warm) + ")  target < 5 s")
    print(f"cold / warm ratio: {statistics.median(cold) / statistics.median(warm):.1f}x")


def sweep_study(n_cases: int):
    from gustctl.study import parse_study

    n_gr = 20
    n_w = max(1, n_cases // n_gr)
    grs = [round(0.1 + 1.2 * i / (n_gr - 1), 4) for i in range(n_gr)]
    widths = [round(1.0 + 4.0 * j / max(n_w - 1, 1), 4) for j in range(n_w)]
    # 200 Hz keeps each run's matched bound (a solve per run) in proportion to the run.
    raw = {"name": "dask-sweep", "steps": 500, "sample_rate": 200.0,
           "controllers": [{"name": "proportional", "label": "P", "gain": 100.0}],
           "cases": [{"label": "sweep", "gust_ratios": grs, "gust_widths": widths}]}
    return parse_study(raw, source="benchmark")


def dask(n_cases: int) -> None:
    from distributed import Client, LocalCluster

    from gustctl.study import run_study

    study = sweep_study(n_cases)
    n = len({c.plant_key for c in study.cases})
    times = {}
    for workers in (1, 2):
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            client.run(lambda: __import__("gustctl.optimal"))         # warm the workers' imports
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                res = run_study(study, tmp, scheduler=cluster.scheduler_address)
                times[workers] = time.perf_counter() - t0
                assert res.ok, res.failures[:1]
        print(f"dask LocalCluster, {workers} worker(s): {n} cases, {res.computed} tasks, "
              f"{times[workers]:.2f} s")
    print(f"speed-up 2 workers vs 1: {times[1] / times[2]:.2f}x  (target >= 1.6x)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--no-report", action="store_true", help="time the runs without the HTML/PDF report")
    args = ap.parse_args()
    paper(args.repeats, not args.no_report)
    dask(args.cases)


if __name__ == "__main__":
    main()
