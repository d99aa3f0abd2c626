"""Where a study's tasks run: :data:`EXECUTORS` maps a name to a function.

Each executor is called as ``run(tasks, on_result, jobs=..., scheduler=..., compute=...,
timeout=...)``, computes every task with ``compute(kind, payload)`` (normally
:func:`~gustctl.study.compute.execute_task`) and calls ``on_result(task, result)`` in
this process as each task finishes, so that a result is saved the moment it exists.

Every task runs under a time limit (``timeout`` [s], :data:`.limits.DEFAULT_TASK_TIMEOUT_S` unless the
study or ``--task-timeout`` says otherwise): a task still running after it is stopped and
recorded as failed (``TaskTimeout``), and the rest go on. Whatever a task raises, even
``SystemExit`` or ``KeyboardInterrupt`` from a plugin's own code, is its failure, not the run's.

serial
    In this process, one task after the other. A task that runs plugin code (a controller that
    is not built in) runs in a worker process of its own, as in ``local``, so that a plugin that
    exits, crashes or hangs cannot end or stall gustctl; built-in tasks run here, their time
    limit kept by a timer signal.
local
    Worker processes on this machine, each fed one task at a time through its own
    pipe. A worker that dies (a plugin calling ``os._exit``, a crash in native code) or
    overruns the time limit (it is killed) fails only its task, and a new worker takes its
    place. Workers ignore SIGINT and die with this process; on an interrupt this process
    kills them before passing the ``KeyboardInterrupt`` on.
dask
    A Dask ``LocalCluster``, or an existing scheduler given by its address (one that does not
    answer as a Dask scheduler within :data:`CONNECT_TIMEOUT_S` is refused). A task past its
    time limit fails and its worker is restarted. A cluster that goes away mid-run ends the run
    with :class:`ClusterLost` (one line): the scheduler's connection lost, or no worker left for
    :data:`NO_WORKER_GRACE_S` (a LocalCluster's worker that its nanny is restarting is not
    gone). What finished is stored, so a re-run resumes. distributed's and tornado's own
    logging is kept off stderr for the run (:func:`quiet_dask_logs`): what went wrong is the
    one line.

A time limit of any size is kept without a traceback: one too small for the task to start
fails the task with the same reason (``time limit of ... s reached``), and the rest go on.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import re
import signal
import sys
import threading
import time
import traceback
from collections import deque
from multiprocessing.connection import wait as connection_wait
from typing import Any, Callable

from .compute import execute_task, failed_result
from .limits import DEFAULT_TASK_TIMEOUT_S, MAX_TASK_TIMEOUT_S, check_task_timeout
from .plan import Task

__all__ = ["EXECUTORS", "ExecutorError", "ClusterLost", "run_serial", "run_pool", "run_dask",
           "check_scheduler_address", "check_task_timeout", "quiet_dask_logs", "CONNECT_TIMEOUT_S",
           "DEFAULT_TASK_TIMEOUT_S", "MAX_TASK_TIMEOUT_S", "NO_WORKER_GRACE_S"]

OnResult = Callable[[Task, dict[str, Any]], None]
Compute = Callable[[str, dict[str, Any]], dict[str, Any]]

#: How long to try reaching an existing Dask scheduler before giving up [s].
CONNECT_TIMEOUT_S = 3.0
#: How long a Dask run waits with no worker connected before it stops [s]: the connect timeout,
#: since a cluster without workers is one that cannot be reached for work.
NO_WORKER_GRACE_S = CONNECT_TIMEOUT_S
#: How often a Dask run looks at its cluster (finished tasks, time limits, workers left) [s].
_DASK_POLL_S = 0.25
#: The loggers of distributed and what it runs on, kept off stderr during a Dask run.
_DASK_LOGGERS = ("distributed", "tornado")

_ADDRESS = re.compile(r"^(?:(?:tcp|tls|ucx|ws|wss)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):\d{1,5}$")


class ExecutorError(ValueError):
    """An executor cannot be used as asked (bad scheduler address, unreachable scheduler, dask missing)."""


class ClusterLost(ExecutorError):
    """The Dask cluster went away mid-run (its scheduler, or every worker); finished tasks are stored."""


def check_scheduler_address(address: str) -> str:
    """Return ``address`` if it reads as a Dask scheduler address (``[tcp://]host:port``)."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise ExecutorError(f"scheduler: expected an address such as tcp://host:8786, got {address!r}")
    return address.strip()


def _timed_out(timeout: float) -> dict[str, Any]:
    """The failed result of a task stopped by its time limit (also one that never got to start)."""
    return failed_result(f"TaskTimeout: time limit of {timeout:g} s reached; the task was stopped (raise the "
                         "limit with task_timeout in the study or --task-timeout)", wall_s=timeout)


def _guarded(compute: Compute, kind: str, payload: dict[str, Any]) -> dict[str, Any]:
    """``compute`` with anything it raises (``KeyboardInterrupt`` from a task's own code, in a
    process where SIGINT is ignored) returned as the task's failure."""
    try:
        return compute(kind, payload)
    except BaseException as exc:  # noqa: BLE001 - a worker's task may not end the worker's loop
        return failed_result(" ".join(f"{type(exc).__name__}: {exc}".split()), tb=traceback.format_exc())


def _runs_plugin(task: Task) -> bool:
    from .identity import plugin_name

    return plugin_name(task.kind, task.payload) is not None


# ---- serial ------------------------------------------------------------------------------
class _Expired(BaseException):
    """Raised by the timer signal in a task past its time limit (a BaseException, so that no
    ``except Exception`` in the task swallows it)."""


def _in_process(compute: Compute, task: Task, timeout: float | None) -> dict[str, Any]:
    """Compute in this process, stopped by SIGALRM after ``timeout`` (main thread only).

    The timer's handler raises only while ``armed``, which is set inside the ``try`` and cleared
    first thing in its ``finally``: the signal may arrive at any instant, even before the task
    starts (a limit of 1e-30 s) or while the timer is being disarmed, and it is then always
    inside the ``try`` that turns it into the task's failure, never a traceback. ITIMER_REAL is
    one-shot, so once fired it cannot fire again; a signal that arrives after ``armed`` is
    cleared (the task finished in time) is ignored.
    """
    use_timer = timeout is not None and threading.current_thread() is threading.main_thread()
    if not use_timer:
        return compute(task.kind, task.payload)
    armed = False

    def expire(signum, frame):
        nonlocal armed
        if armed:
            armed = False
            raise _Expired

    previous = signal.signal(signal.SIGALRM, expire)
    try:
        try:
            armed = True
            signal.setitimer(signal.ITIMER_REAL, timeout)
            return compute(task.kind, task.payload)
        finally:
            armed = False
            signal.setitimer(signal.ITIMER_REAL, 0)
    except _Expired:
        return _timed_out(timeout)
    finally:
        signal.signal(signal.SIGALRM, previous)


def run_serial(tasks: list[Task], on_result: OnResult, *, compute: Compute = execute_task,
               timeout: float | None = None, **_: Any) -> None:
    """Compute the tasks in this process; plugin tasks in a worker process of their own."""
    ctx = multiprocessing.get_context()
    worker: _Worker | None = None
    started = 0
    try:
        for t in tasks:
            if not _runs_plugin(t):
                on_result(t, _in_process(compute, t, timeout))
                continue
            if worker is None:
                worker = _Worker(ctx, compute, started)
                started += 1
            worker.give(t)
            result = worker.wait(timeout)
            if worker.dead:
                worker.stop()
                worker = None
            on_result(t, result)
    finally:
        if worker is not None:
            worker.stop()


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
        self.since = 0.0
        self.dead = False

    def give(self, task: Task) -> None:
        self.task = task
        self.since = time.monotonic()
        self.conn.send((task.kind, task.payload))

    def overdue(self, timeout: float | None, now: float) -> bool:
        return timeout is not None and self.task is not None and now - self.since > timeout

    def receive(self) -> dict[str, Any]:
        """The result of its task, or a failed result if the worker died computing it."""
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            self.proc.join()
            self.dead = True
            code = self.proc.exitcode
            how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
            return failed_result(f"WorkerDied: the process computing this task died ({how})")
        except Exception as exc:  # noqa: BLE001 - a result that cannot be unpickled
            return failed_result(f"WorkerError: the task's result could not be read back ({type(exc).__name__})")

    def expire(self, timeout: float) -> dict[str, Any]:
        """Kill the worker whose task overran its time limit; its task's failed result."""
        self.stop()
        self.dead = True
        return _timed_out(timeout)

    def wait(self, timeout: float | None) -> dict[str, Any]:
        """Wait for the result of its task, at most ``timeout`` seconds."""
        remaining = None if timeout is None else max(0.0, timeout - (time.monotonic() - self.since))
        ready = connection_wait([self.conn, self.proc.sentinel], remaining)
        result = self.receive() if ready else self.expire(timeout)
        self.task = None
        return result

    def stop(self) -> None:
        self.proc.kill()          # it holds nothing worth saving: results are written here
        self.proc.join()
        self.conn.close()


def _worker_loop(conn, compute: Compute) -> None:
    _ignore_interrupts()
    while True:
        try:
            kind, payload = conn.recv()
        except (EOFError, OSError):          # the parent has gone
            return
        result = _guarded(compute, kind, payload)
        try:
            conn.send(result)
        except (EOFError, OSError):
            return
        except Exception as exc:  # noqa: BLE001 - e.g. a result that cannot be pickled
            conn.send(failed_result(f"WorkerError: the task's result could not be sent back "
                                    f"({type(exc).__name__}: {exc})"))


def run_pool(tasks: list[Task], on_result: OnResult, *, jobs: int, compute: Compute = execute_task,
             timeout: float | None = None, **_: Any) -> None:
    """Compute the tasks on ``jobs`` local worker processes, surviving dying and hanging workers.

    Each worker has a pipe of its own and computes one task at a time, so a worker that
    dies or overruns ``timeout`` is known with its task: that task is recorded as failed and
    a new worker takes its place. No threads are involved, so nothing can be left waiting on
    a dead worker.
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
            wait_s = None
            if timeout is not None:
                now = time.monotonic()
                wait_s = max(0.0, min(w.since + timeout - now for w in busy.values()))
            ready = connection_wait([*busy, *(w.proc.sentinel for w in busy.values())], wait_s)
            now = time.monotonic()
            for w in list(busy.values()):
                if w.conn in ready or w.proc.sentinel in ready:
                    task, result = w.task, w.receive()
                elif w.overdue(timeout, now):
                    task, result = w.task, w.expire(timeout)
                else:
                    continue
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
def _connect(address: str):
    """A Client of the scheduler at ``address``, or ExecutorError within about CONNECT_TIMEOUT_S.

    The connection is made in a thread joined with a deadline: a TCP service that accepts the
    connection but never speaks Dask's protocol must not hang the run.
    """
    from distributed import Client

    box: dict[str, Any] = {}

    def attempt() -> None:
        try:
            box["client"] = Client(address, timeout=CONNECT_TIMEOUT_S)
        except BaseException as exc:  # noqa: BLE001 - reported below
            box["error"] = exc

    thread = threading.Thread(target=attempt, daemon=True, name="gustctl-dask-connect")
    thread.start()
    thread.join(CONNECT_TIMEOUT_S + 0.25)
    if "client" in box:
        return box["client"]
    exc = box.get("error")
    if exc is None:
        raise ExecutorError(f"cannot connect to the Dask scheduler at {address}: no answer as one within "
                            f"{CONNECT_TIMEOUT_S:g} s (is it a Dask scheduler?)")
    if isinstance(exc, (OSError, TimeoutError)):
        raise ExecutorError(f"cannot reach the Dask scheduler at {address} within "
                            f"{CONNECT_TIMEOUT_S:g} s ({type(exc).__name__})")
    raise ExecutorError(f"cannot connect to the Dask scheduler at {address}: it does not answer "
                        f"as one ({type(exc).__name__})")


def _executing(dask_worker) -> list[str]:
    """The keys a Dask worker is executing now (run on each worker through ``Client.run``)."""
    try:
        return [str(ts.key) for ts in dask_worker.state.executing]
    except AttributeError:              # an older distributed: no time limit there
        return []


@contextlib.contextmanager
def quiet_dask_logs():
    """Keep the logging of distributed and tornado (:data:`_DASK_LOGGERS`) off stderr while the block runs.

    distributed logs to stderr from its own threads (a lost scheduler is some thirty lines of
    tracebacks); a run says what went wrong in one line of its own instead. Each of these loggers
    gets a ``NullHandler`` and does not propagate, so that nothing reaches the root logger or
    :data:`logging.lastResort`; a child logger with handlers of its own loses them and passes its
    records up to its silenced parent. All is restored after the block. Enter it after
    distributed is imported (the import installs its handlers).
    """
    saved: list[tuple[logging.Logger, list[logging.Handler], bool]] = []
    prefixes = tuple(f"{name}." for name in _DASK_LOGGERS)
    children = [lg for name, lg in list(logging.Logger.manager.loggerDict.items())
                if name.startswith(prefixes) and isinstance(lg, logging.Logger) and lg.handlers]
    for logger in [*map(logging.getLogger, _DASK_LOGGERS), *children]:
        saved.append((logger, logger.handlers[:], logger.propagate))
        top = logger.name in _DASK_LOGGERS
        logger.handlers = [logging.NullHandler()] if top else []
        logger.propagate = not top           # a child passes its records to its silenced parent
    try:
        yield
    finally:
        for logger, handlers, propagate in reversed(saved):
            logger.handlers, logger.propagate = handlers, propagate


def _nannies_alive(cluster) -> bool:
    """Whether a LocalCluster of ours still has a worker's nanny running (it restarts a worker
    that died, so no worker connected for a moment is not a cluster without workers)."""
    if cluster is None:
        return False
    alive = {"created", "init", "starting", "running", "paused"}
    return any(getattr(getattr(w, "status", None), "name", "") in alive for w in dict(cluster.workers).values())


def run_dask(tasks: list[Task], on_result: OnResult, *, jobs: int, scheduler: str | None = None,
             compute: Compute = execute_task, timeout: float | None = None, **_: Any) -> None:
    """Compute the tasks on Dask: a LocalCluster of ``jobs`` workers, or the given scheduler.

    Raises
    ------
    ExecutorError
        dask.distributed missing, or a scheduler that cannot be reached.
    ClusterLost
        The scheduler's connection was lost mid-run, or no worker was left for
        :data:`NO_WORKER_GRACE_S`; the tasks that finished were passed to ``on_result``.
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - dask is an optional extra
        raise ExecutorError("the dask executor needs dask.distributed: pip install 'gustctl[dask]'") from None
    with quiet_dask_logs():
        cluster = None
        if scheduler:
            address = check_scheduler_address(scheduler)
            client, where = _connect(address), f"the Dask scheduler at {address}"
        else:
            # The workers' own processes log at CRITICAL only: they write to this process's stderr.
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.CRITICAL)
            client, where = Client(cluster), "the Dask LocalCluster"
        try:
            _run_on_dask(client, cluster, where, tasks, on_result, compute, timeout)
        finally:
            # A client or cluster whose scheduler is gone may fail to close: the run's own error stands.
            with contextlib.suppress(Exception):
                client.close()
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close()


def _run_on_dask(client, cluster, where: str, tasks: list[Task], on_result: OnResult, compute: Compute,
                 timeout: float | None) -> None:
    """Submit the tasks and pass each result on as it comes; every :data:`_DASK_POLL_S` look at the
    cluster: the scheduler's connection, the workers left, the tasks past their time limit."""
    from distributed import wait

    futures = {client.submit(_guarded, compute, t.kind, t.payload, key=f"gustctl-{t.key}", pure=False): t
               for t in tasks}
    by_key = {f.key: f for f in futures}
    pending = set(futures)
    started: dict[str, float] = {}
    alone_since: float | None = None            # when no worker was first seen connected

    def lost(why: str) -> ClusterLost:
        return ClusterLost(f"{where} {why}, {len(pending)} of {len(futures)} tasks unfinished; the finished ones "
                           "are saved: run again to resume")

    def connected() -> None:
        # distributed cancels every future of a client that lost its scheduler: the work is gone.
        if client.status != "running" or any(f.cancelled() for f in pending):
            raise lost("is gone: the connection to it was lost mid-run")

    try:
        while pending:
            try:
                wait(pending, timeout=_DASK_POLL_S, return_when="FIRST_COMPLETED")
            except Exception:  # noqa: BLE001 - a timeout, or futures cancelled with the scheduler's connection
                pass
            connected()
            for fut in [f for f in pending if f.done()]:
                pending.discard(fut)
                try:
                    result = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the task killed its workers
                    result = failed_result(" ".join(f"{type(exc).__name__}: {exc}".split()))
                on_result(futures[fut], result)
            if not pending:
                break
            now = time.monotonic()
            try:
                workers = client.scheduler_info().get("workers", {})    # maybe a few: empty only if none is left
            except Exception:  # noqa: BLE001 - the scheduler going away mid-call: connected() says so
                connected()
                continue
            if not workers and not _nannies_alive(cluster):
                alone_since = now if alone_since is None else alone_since
                if now - alone_since > NO_WORKER_GRACE_S:
                    raise lost(f"has no worker left (none connected for {NO_WORKER_GRACE_S:g} s)")
                continue
            alone_since = None
            if timeout is None:
                continue
            try:
                running = client.run(_executing)
            except Exception:  # noqa: BLE001 - a worker going away mid-call: look again next time
                continue
            for address, keys in running.items():
                for key in keys:
                    started.setdefault(key, now)
                    fut = by_key.get(key)
                    if fut in pending and now - started[key] > timeout:
                        pending.discard(fut)
                        client.cancel([fut])
                        on_result(futures[fut], _timed_out(timeout))
                        try:                  # the task's thread cannot be stopped: its process can
                            client.restart_workers([address], timeout=30)
                        except Exception:  # noqa: BLE001 - a worker without a nanny keeps running
                            pass
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(list(pending))
        raise


#: Executor name -> function.
EXECUTORS: dict[str, Callable[..., None]] = {"serial": run_serial, "local": run_pool, "dask": run_dask}
