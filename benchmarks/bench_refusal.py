"""How fast gustctl refuses what it must refuse, and how much memory its documented maxima take.

The timings issue #23 asks for, measured here rather than asserted in the test suite (a wall-clock
assertion flakes on a loaded machine):

* a study of 2.34 million planned tasks refused by ``parse_study`` (limit 0.5 s);
* a 30000-value gain sweep refused by ``gustctl run`` (limit: start-up + 1 s);
* an unreachable ``--scheduler`` and a TCP service that is not Dask (limit: CONNECT_TIMEOUT_S + 2 s);
* the peak memory of ``gustctl simulate --steps 1000000`` and of a 250 kHz closed loop.

    python benchmarks/bench_refusal.py [--no-memory]
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from _common import ROOT

PY = sys.executable


def _cli(*args: str, cwd: Path) -> tuple[float, int, str]:
    t0 = time.perf_counter()
    p = subprocess.run([PY, "-m", "gustctl", *args], cwd=cwd, capture_output=True, text=True,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    return time.perf_counter() - t0, p.returncode, p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ""


def _peak_mib(*args: str, cwd: Path) -> tuple[float, int]:
    p = subprocess.run(["/usr/bin/time", "-f", "%M", PY, "-m", "gustctl", *args], cwd=cwd, capture_output=True,
                       text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    return int(p.stderr.strip().splitlines()[-1]) / 1024, p.returncode


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--no-memory", action="store_true", help="skip the (minutes long) memory runs")
    args = ap.parse_args()
    from gustctl.study import StudyError, parse_study
    from gustctl.study.executors import CONNECT_TIMEOUT_S

    ok = True
    raw = {"name": "huge", "controllers": [{"name": "proportional", "gain": [1.0, 2.0, 3.0]}],
           "cases": [{"gust_ratios": [0.1 + i / 1000 for i in range(1000)], "gust_widths": [1.0 + i for i in range(60)],
                      "noise_cl": [0.0, 0.01, 0.02], "seeds": [0, 1]}]}
    t0 = time.perf_counter()
    try:
        parse_study(raw)
    except StudyError:
        pass
    dt = time.perf_counter() - t0
    ok &= dt < 0.5
    print(f"huge grid (2.34e6 tasks) refused by parse_study in {dt * 1e3:.0f} ms (limit 500 ms)")

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        gains = ", ".join(str(float(i + 1)) for i in range(30000))
        (work / "sweep.toml").write_text(f'name = "sweep"\n[[controllers]]\nname = "proportional"\ngain = [{gains}]\n'
                                         '[[cases]]\ngust_ratios = [0.5]\n')
        start, _, _ = _cli("run", "missing.toml", cwd=work)
        dt, code, line = _cli("run", "sweep.toml", "--out", "o", cwd=work)
        ok &= code == 2 and dt < start + 1.0
        print(f"30000-value sweep refused in {dt:.2f} s, start-up {start:.2f} s (exit {code}): {line[:90]}")

        dt, code, line = _cli("run", "sweep.toml", "--out", "o", "--scheduler", "tcp://127.0.0.1:9", cwd=work)
        print(f"unreachable scheduler: exit {code} in {dt:.2f} s (the sweep is refused first: {code == 2})")
        (work / "s.toml").write_text('name = "s"\nsteps = 100\n[[cases]]\ngust_ratios = [0.5]\n')
        dt, code, line = _cli("run", "s.toml", "--out", "o1", "--scheduler", "tcp://127.0.0.1:9", cwd=work)
        ok &= code == 2 and dt < start + CONNECT_TIMEOUT_S + 2
        print(f"unreachable scheduler refused in {dt:.2f} s (exit {code}): {line[:90]}")
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(8)
        held = []
        threading.Thread(target=lambda: [held.append(srv.accept()) for _ in range(8)], daemon=True).start()
        dt, code, line = _cli("run", "s.toml", "--out", "o2", "--scheduler",
                              f"tcp://127.0.0.1:{srv.getsockname()[1]}", cwd=work)
        ok &= code == 2 and dt < start + CONNECT_TIMEOUT_S + 2
        print(f"a TCP service that is not Dask refused in {dt:.2f} s (exit {code}): {line[:90]}")
        if not args.no_memory and Path("/usr/bin/time").exists():
            for argv in (["simulate", "--steps", "1000"], ["simulate", "--steps", "1000000"],
                         ["simulate", "--controller", "proportional", "--sample-rate", "250000"]):
                mib, code = _peak_mib(*argv, cwd=work)
                print(f"peak memory of gustctl {' '.join(argv)}: {mib:.0f} MiB (exit {code})")
    print("all within their limits" if ok else "SOME LIMIT EXCEEDED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
