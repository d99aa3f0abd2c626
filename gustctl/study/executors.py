"""Where a study's tasks run: :data:`EXECUTORS` maps a name to a function.

Each executor is called as ``run(tasks, on_result, jobs=..., scheduler=..., compute=...)``,
computes every task with ``compute(kind, payload)`` (normally
:func:`~gustctl.study.compute.execute_task`) and calls ``on_result(task, result)`` in
this process as each task finishes, so that a result is saved the moment it exists.

serial
    In this process, one task after the other.
local
    A process pool. A worker that dies (a plugin calling ``os._exit``, a crash in
    native code) breaks the pool: the tasks it was running are re-run one by one in
    their own process, the one that kills its process again is recorded as failed,
    and the pool is restarted for the rest. Workers ignore SIGINT; on an interrupt
    this process stops them before passing the ``KeyboardInterrupt`` on.
dask
    A Dask ``LocalCluster``, or an existing scheduler given by its address.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import re
import signal
import sys
import tempfile
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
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


def _run_marked(marks: str, compute: Compute, kind: str, payload: dict[str, Any], key: str) -> dict[str, Any]:
    """Compute a task in a pool worker, leaving a file in ``marks`` while it runs."""
    mark = os.path.join(marks, key)
    open(mark, "w").close()
    result = compute(kind, payload)
    os.unlink(mark)
    return result


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what has not started, kill the workers, reap them.

    Workers hold nothing worth saving (results are written by this process), so SIGKILL.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        p.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.join()


def _pool_pass(tasks: list[Task], on_result: OnResult, jobs: int, marks: str, compute: Compute) -> list[Task]:
    """Run tasks on a fresh pool; return those lost to a broken pool (not run or not finished)."""
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), initializer=_ignore_interrupts)
    pending = {pool.submit(_run_marked, marks, compute, t.kind, t.payload, t.key): t for t in tasks}
    lost: list[Task] = []
    try:
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                task = pending.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    lost.append(task)
                    continue
                except Exception as exc:  # noqa: BLE001 - e.g. a result that cannot be pickled
                    result = failed_result(f"{type(exc).__name__}: {exc}")
                on_result(task, result)
    except BaseException:
        _stop(pool)
        raise
    if lost:
        _stop(pool)
    else:
        pool.shutdown(wait=True)
    return lost


def _isolated_child(conn, compute: Compute, kind: str, payload: dict[str, Any]) -> None:
    _ignore_interrupts()
    conn.send(compute(kind, payload))
    conn.close()


def _run_isolated(task: Task, compute: Compute) -> dict[str, Any]:
    """Compute one task in a process of its own; a result saying so if that process dies."""
    ctx = multiprocessing.get_context()
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_isolated_child, args=(send, compute, task.kind, task.payload), daemon=True,
                       name=f"gustctl-task-{task.key}")
    proc.start()
    send.close()
    try:
        try:
            result = receive.recv()
        except EOFError:
            result = None
        proc.join()
    except BaseException:
        proc.kill()
        proc.join()
        raise
    finally:
        receive.close()
    if result is None:
        return failed_result(f"WorkerDied: the process computing this task died (exit code {proc.exitcode})")
    return result


def run_pool(tasks: list[Task], on_result: OnResult, *, jobs: int, compute: Compute = execute_task,
             **_: Any) -> None:
    """Compute the tasks on a local process pool of ``jobs`` workers, surviving dying workers."""
    remaining = list(tasks)
    with tempfile.TemporaryDirectory(prefix="gustctl-running-") as marks:
        while remaining:
            lost = _pool_pass(remaining, on_result, jobs, marks, compute)
            # The tasks that were running when the pool broke left their mark; one of them
            # killed its worker. Re-run each alone: the culprit fails again, only itself.
            suspects = [t for t in lost if os.path.exists(os.path.join(marks, t.key))] or lost[:1]
            for t in suspects:
                try:
                    os.unlink(os.path.join(marks, t.key))
                except FileNotFoundError:
                    pass
                on_result(t, _run_isolated(t, compute))
            remaining = [t for t in lost if t not in suspects]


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
