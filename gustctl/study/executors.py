"""Where a study's tasks run: :data:`EXECUTORS` maps a name to a function.

Each executor is called as ``run(tasks, on_result, jobs=..., scheduler=..., compute=...)``,
computes every task with ``compute(kind, payload)`` (normally
:func:`~gustctl.study.compute.execute_task`) and calls ``on_result(task, result)`` in
this process as each task finishes, so that a result is saved the moment it exists.

serial
    In this process, one task after the other.
local
    Worker processes on this machine, each fed one task at a time through its own
    pipe. A worker that dies (a plugin calling ``os._exit``, a crash in native code)
    fails only its task, and a new worker takes its place. Workers ignore SIGINT and
    die with this process; on an interrupt this process kills them before passing
    the ``KeyboardInterrupt`` on.
dask
    A Dask ``LocalCluster``, or an existing scheduler given by its address.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import re
import signal
import sys
from collections import deque
from multiprocessing.connection import wait as connection_wait
from typing import Any, Callable

from .compute import execute_task, failed_result
from .plan import Task

__all__ = ["EXECUTORS", "ExecutorError", "run_serial", "run_pool", "run_dask", "check_scheduler_address",
           "CONNECT_TIMEOUT_S"]

OnResult = Callable[[Task, dict[str, Any]], None]
Compute = Callable[[str, dict[str, Any]], dict[str, Any]]

#: How long to try reaching an existing Dask scheduler before giving up [s].
CONNECT_TIMEOUT_S = 3.0

_ADDRESS = re.compile(r"^(?:(?:tcp|tls|ucx|ws|wss)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):\d{1,5}$")


class ExecutorError(ValueError):
    """An executor cannot be used as asked (bad scheduler address, unreachable scheduler, dask missing)."""


def check_scheduler_address(address: str) -> str:
    """Return ``address`` if it reads as a Dask scheduler address (``[tcp://]host:port``)."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise ExecutorError(f"scheduler: expected an address such as tcp://host:8786, got {address!r}")
    return address.strip()


def run_serial(tasks: list[Task], on_result: OnResult, *, compute: Compute = execute_task, **_: Any) -> None:
    """Compute the tasks in this process."""
    for t in tasks:
        on_result(t, compute(t.kind, t.payload))


# ---- process pool ------------------------------------------------------------------------
def _ignore_interrupts() -> None:
    # Ctrl-C reaches the whole process group: the parent alone handles it (and stops the
    # workers), so that no worker dies holding a lock of the pool's queues. A forked worker
    # inherits the CLI's SIGTERM-as-interrupt handler; it must simply end.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()


def _die_with_parent() -> None:
    """On Linux, have the kernel kill this worker if the parent dies (even by SIGKILL)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)         # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class _Worker:
    """One worker process and its private pipe; ``task`` is what it is computing, if anything."""

    def __init__(self, ctx, compute: Compute, number: int) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_loop, args=(child, compute), daemon=True,
                                name=f"gustctl-worker-{number}")
        self.proc.start()
        child.close()            # only the worker holds its end: its death is EOF here
        self.task: Task | None = None
        self.dead = False

    def give(self, task: Task) -> None:
        self.task = task
        self.conn.send((task.kind, task.payload))

    def receive(self) -> dict[str, Any]:
        """The result of its task, or a failed result if the worker died computing it."""
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            self.proc.join()
            self.dead = True
            return failed_result(f"WorkerDied: the process computing this task died "
                                 f"(exit code {self.proc.exitcode})")

    def stop(self) -> None:
        self.proc.kill()          # it holds nothing worth saving: results are written here
        self.proc.join()
        self.conn.close()


def _worker_loop(conn, compute: Compute) -> None:
    _ignore_interrupts()
    while True:
        try:
            kind, payload = conn.recv()
        except EOFError:          # the parent has gone
            return
        conn.send(compute(kind, payload))


def run_pool(tasks: list[Task], on_result: OnResult, *, jobs: int, compute: Compute = execute_task,
             **_: Any) -> None:
    """Compute the tasks on ``jobs`` local worker processes, surviving dying workers.

    Each worker has a pipe of its own and computes one task at a time, so a worker that
    dies is known with its task: that task is recorded as failed and a new worker takes
    its place. No threads are involved, so nothing can be left waiting on a dead worker.
    """
    ctx = multiprocessing.get_context()
    queue = deque(tasks)
    workers: list[_Worker] = []
    try:
        for n in range(min(jobs, len(queue))):
            workers.append(_Worker(ctx, compute, n))
            workers[-1].give(queue.popleft())
        started = len(workers)
        while any(w.task is not None for w in workers):
            busy = {w.conn: w for w in workers if w.task is not None}
            ready = connection_wait([*busy, *(w.proc.sentinel for w in busy.values())])
            for w in list(busy.values()):
                if w.conn not in ready and w.proc.sentinel not in ready:
                    continue
                task, result = w.task, w.receive()
                w.task = None
                if w.dead:
                    w.stop()
                    workers[workers.index(w)] = w = _Worker(ctx, compute, started)
                    started += 1
                on_result(task, result)
                if queue:
                    w.give(queue.popleft())
    finally:
        for w in workers:
            w.stop()


# ---- dask ----------------------------------------------------------------------------------
def run_dask(tasks: list[Task], on_result: OnResult, *, jobs: int, scheduler: str | None = None,
             compute: Compute = execute_task, **_: Any) -> None:
    """Compute the tasks on Dask: a LocalCluster of ``jobs`` workers, or the given scheduler."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:  # pragma: no cover - dask is an optional extra
        raise ExecutorError("the dask executor needs dask.distributed: pip install 'gustctl[dask]'") from None
    cluster = None
    if scheduler:
        address = check_scheduler_address(scheduler)
        try:
            client = Client(address, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"cannot reach the Dask scheduler at {address} within "
                                f"{CONNECT_TIMEOUT_S:g} s ({type(exc).__name__})") from None
        except Exception as exc:  # noqa: BLE001 - something answered, but not a Dask scheduler
            raise ExecutorError(f"cannot connect to the Dask scheduler at {address}: it does not answer "
                                f"as one ({type(exc).__name__})") from None
    else:
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = {client.submit(compute, t.kind, t.payload, key=f"gustctl-{t.key}", pure=False): t
                   for t in tasks}
        try:
            for fut in as_completed(list(futures)):
                try:
                    result = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the task killed its workers
                    result = failed_result(f"{type(exc).__name__}: {exc}")
                on_result(futures[fut], result)
        except BaseException:
            client.cancel(list(futures))
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


#: Executor name -> function.
EXECUTORS: dict[str, Callable[..., None]] = {"serial": run_serial, "local": run_pool, "dask": run_dask}
