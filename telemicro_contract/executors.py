"""Executors: one interface to map a function over many arguments, in this process, on a local
process pool, or on a Dask distributed cluster.

A design study (``telemicro-design sweep``, ``optimize --robust``) and the identification's
multi-start run many independent, picklable tasks.  They call :func:`get_executor` and then

* :meth:`Executor.imap` -- results as they complete (for progress bars and incremental writes),
* :meth:`Executor.map` -- all results in the order of the arguments (deterministic),

with an optional per-task ``timeout`` in seconds (a task that exceeds it is stopped and reported
as ``"timeout"``; the others go on).  A task that raises is reported as ``"error"`` with its
message; nothing raised by a task escapes :meth:`map`.

=================  ===============================================================================
executor           where the tasks run
=================  ===============================================================================
``SerialExecutor`` this process, one after the other (with a timeout: each in a forked child,
                   killed when the time is up)
``LocalPool``      a pool of worker processes on this machine (``pebble.ProcessPool``, all cores
                   by default); a task over its timeout has its worker killed and replaced
``DaskExecutor``   the workers of a Dask distributed scheduler (``tcp://HOST:PORT``); a task with a
                   timeout runs in a forked child of its worker, killed when the time is up
=================  ===============================================================================

:func:`get_executor` picks one: a scheduler address (``--scheduler`` or the environment variable
:data:`SCHEDULER_ENV`) gives Dask, ``workers=1`` the serial executor, otherwise the local pool.
The task function must be importable by module and name (a module-level function); its
arguments and result must pickle.  What a task computes must not depend on where it runs: the
same function on the same arguments gives the same bits on every executor, which
``tests/test_executors.py`` and ``tests/test_studies.py`` check.
"""
from __future__ import annotations

import multiprocessing
import os
import pickle
import select
import signal
import time
from concurrent.futures import FIRST_COMPLETED
from concurrent.futures import TimeoutError as FuturesTimeout
from concurrent.futures import wait as futures_wait
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Sequence

from .errors import InputError

__all__ = ["SCHEDULER_ENV", "TaskResult", "Executor", "SerialExecutor", "LocalPool", "DaskExecutor",
           "get_executor"]

#: Environment variable with a Dask scheduler address, used when no ``--scheduler`` is given.
SCHEDULER_ENV = "TELEMICRO_SCHEDULER"


@dataclass(frozen=True)
class TaskResult:
    """The outcome of one task.

    Attributes
    ----------
    index : int
        Position of the task's argument in the sequence given to :meth:`Executor.map`.
    status : {"ok", "error", "timeout"}
        How it ended.
    value : object
        The function's return value (None unless ``status == "ok"``).
    error : str
        ``"TypeName: message"`` of an error, or what stopped it; empty when ok.
    seconds : float
        Wall time of the call in the process that ran it [s] (the timeout for a stopped task).
    """

    index: int
    status: str
    value: Any = None
    error: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the task returned a value."""
        return self.status == "ok"


def _call(fn: Callable, arg) -> tuple:
    """``fn(arg)`` as ``(status, value or message, seconds)``; an exception becomes a message."""
    t0 = time.perf_counter()
    try:
        value = fn(arg)
    except Exception as exc:  # a task's failure is its result, not the caller's crash
        return "error", f"{type(exc).__name__}: {exc}", time.perf_counter() - t0
    return "ok", value, time.perf_counter() - t0


def _call_in_child(fn: Callable, arg, timeout: float) -> tuple:
    """:func:`_call` in a forked child process that is killed after ``timeout`` seconds.

    A plain ``os.fork`` with a pipe: the child starts in milliseconds with what this process has
    imported, runs the task, writes the pickled outcome and leaves with ``os._exit`` (no exit
    handlers inherited from a Dask worker run in it).  ``multiprocessing`` cannot be used here:
    it refuses children of a daemonic process (a default Dask worker) and starts them with
    ``spawn`` in a Dask worker (~1 s each)."""
    read_fd, write_fd = os.pipe()
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        code = 0
        try:
            os.close(read_fd)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            data = pickle.dumps(_call(fn, arg))
            with os.fdopen(write_fd, "wb") as f:
                f.write(data)
        except BaseException:
            code = 1
        os._exit(code)
    os.close(write_fd)
    chunks, status = [], None
    with os.fdopen(read_fd, "rb") as f:
        while True:
            left = timeout - (time.perf_counter() - t0)
            if left <= 0 or not select.select([f], [], [], left)[0]:
                os.kill(pid, signal.SIGKILL)
                status = ("timeout", f"stopped after {timeout:g} s", float(timeout))
                break
            chunk = os.read(f.fileno(), 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
    _, wait_status = os.waitpid(pid, 0)
    if status is not None:
        return status
    try:
        return pickle.loads(b"".join(chunks))
    except Exception:
        return ("error", f"worker process died (wait status {wait_status}) before returning a result",
                time.perf_counter() - t0)


def _check_timeout(timeout) -> float | None:
    if timeout is None:
        return None
    t = float(timeout)
    if not t > 0:
        raise InputError(f"task timeout must be > 0 s (or None for no limit), got {timeout!r}")
    return t


class Executor:
    """Common interface; see the module docstring.  Use as a context manager to release workers.

    Attributes
    ----------
    name : str
        ``"serial"``, ``"local-pool"`` or ``"dask"``.
    workers : int
        How many tasks run at the same time.
    """

    name = "executor"
    workers = 1

    def imap(self, fn: Callable, args: Iterable, timeout: float | None = None) -> Iterator[TaskResult]:
        """Run ``fn(arg)`` for every ``arg``; yield each :class:`TaskResult` as it completes.

        Parameters
        ----------
        fn : callable
            A module-level function of one argument.
        args : iterable
            The arguments (picklable).
        timeout : float, optional
            Seconds one task may run [s]; None: no limit.

        Yields
        ------
        TaskResult
            In completion order; ``index`` is the argument's position.
        """
        yield from self._imap(fn, args, _check_timeout(timeout))

    def _imap(self, fn, args, timeout):  # the executor's own way; timeout already checked
        raise NotImplementedError

    def map(self, fn: Callable, args: Sequence, timeout: float | None = None) -> list:
        """Run ``fn(arg)`` for every ``arg``; all results in the order of ``args``.

        Parameters
        ----------
        fn : callable
            A module-level function of one argument.
        args : sequence
            The arguments (picklable).
        timeout : float, optional
            Seconds one task may run [s]; None: no limit.

        Returns
        -------
        list of TaskResult
            ``result[i]`` belongs to ``args[i]``.
        """
        out = sorted(self.imap(fn, args, timeout), key=lambda r: r.index)
        return out

    def describe(self) -> dict:
        """``{"executor", "workers"}`` (and the scheduler's address for Dask), for provenance."""
        return {"executor": self.name, "workers": self.workers}

    def close(self) -> None:
        """Release the workers (the executor cannot be used afterwards)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


class SerialExecutor(Executor):
    """Every task in this process, in order (with a timeout: each in a forked child process)."""

    name = "serial"
    workers = 1

    def _imap(self, fn, args, timeout):
        for i, arg in enumerate(args):
            status, value, seconds = _call(fn, arg) if timeout is None else _call_in_child(fn, arg, timeout)
            yield _result(i, status, value, seconds)


def _result(index: int, status: str, value, seconds: float) -> TaskResult:
    if status == "ok":
        return TaskResult(index, "ok", value, "", seconds)
    return TaskResult(index, status, None, str(value), seconds)


def _sliding(submit: Callable, wait_any: Callable, outcome: Callable, args: Iterable, window: int):
    """Keep at most ``window`` tasks in flight; yield :class:`TaskResult` as they complete."""
    pending: dict = {}
    it = enumerate(args)
    exhausted = False
    try:
        while True:
            while not exhausted and len(pending) < window:
                try:
                    i, arg = next(it)
                except StopIteration:
                    exhausted = True
                    break
                pending[submit(arg)] = i
            if not pending:
                return
            for fut in wait_any(list(pending)):
                i = pending.pop(fut)
                yield _result(i, *outcome(fut))
    finally:
        for fut in pending:  # the caller stopped early (an error, Ctrl-C): drop what is queued
            fut.cancel()


class LocalPool(Executor):
    """A pool of worker processes on this machine (``pebble.ProcessPool``).

    Parameters
    ----------
    workers : int, optional
        Worker processes (default: every core, ``os.cpu_count()``).
    context : str, optional
        The multiprocessing start method of the workers (default ``"forkserver"``: each worker
        starts from a clean single-threaded process and imports what the tasks need).
    """

    name = "local-pool"

    def __init__(self, workers: int | None = None, context: str = "forkserver") -> None:
        import pebble

        n = (os.cpu_count() or 1) if workers is None else int(workers)
        if n < 1:
            raise InputError(f"a local pool needs at least 1 worker, got {workers!r}")
        self.workers = n
        self._pool = pebble.ProcessPool(max_workers=n, context=multiprocessing.get_context(context))

    def _imap(self, fn, args, timeout):
        def submit(arg):
            return self._pool.schedule(_call, args=(fn, arg), timeout=timeout)

        def wait_any(futs):
            return futures_wait(futs, return_when=FIRST_COMPLETED).done

        def outcome(fut):
            try:
                return fut.result()
            except FuturesTimeout:
                return "timeout", f"stopped after {timeout:g} s", float(timeout)
            except Exception as exc:  # the worker died (signal, out of memory)
                return "error", f"worker process died: {type(exc).__name__}: {exc}", 0.0

        yield from _sliding(submit, wait_any, outcome, args, 4 * self.workers)

    def close(self):
        self._pool.stop()
        self._pool.join()


class DaskExecutor(Executor):
    """The workers of a Dask distributed scheduler.

    Parameters
    ----------
    address : str or distributed.Client
        ``tcp://HOST:PORT`` of a running scheduler, or a connected client (e.g. of a
        ``dask.distributed.LocalCluster``); a client given is not closed by :meth:`close`.
    connect_timeout : float, optional
        Seconds to wait for the scheduler [s].
    """

    name = "dask"

    def __init__(self, address, connect_timeout: float = 10.0) -> None:
        from distributed import Client

        if isinstance(address, Client):
            self._client, self._own = address, False
        else:
            try:
                self._client, self._own = Client(address, timeout=connect_timeout), True
            except (OSError, ValueError, TypeError) as exc:
                raise InputError(f"--scheduler {address!r}: cannot connect to a Dask scheduler ({exc}): "
                                 "give tcp://HOST:PORT of a running 'dask scheduler'") from None
        self.address = self._client.scheduler.address
        info = self._client.scheduler_info()
        self.workers = max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))

    def _imap(self, fn, args, timeout):
        from distributed import as_completed

        done = as_completed()

        def submit(arg):
            if timeout is None:
                fut = self._client.submit(_call, fn, arg, pure=False)
            else:
                fut = self._client.submit(_call_in_child, fn, arg, timeout, pure=False)
            done.add(fut)
            return fut

        def wait_any(futs):
            return [next(done)]

        def outcome(fut):
            if fut.status == "error":
                exc = fut.exception()
                return "error", f"dask task failed: {type(exc).__name__}: {exc}", 0.0
            return fut.result()

        yield from _sliding(submit, wait_any, outcome, args, 4 * self.workers)

    def describe(self):
        return {"executor": self.name, "workers": self.workers, "scheduler": self.address}

    def close(self):
        if self._own:
            self._client.close()


def get_executor(scheduler: str | None = None, workers: int | None = None) -> Executor:
    """The executor for a command line's ``--scheduler`` / ``--workers`` (module docstring).

    Parameters
    ----------
    scheduler : str, optional
        Dask scheduler address ``tcp://HOST:PORT``; default: the environment variable
        :data:`SCHEDULER_ENV`, else none.
    workers : int, optional
        Local worker processes (default: every core); 1 runs the tasks in this process.

    Returns
    -------
    Executor
    """
    scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if scheduler:
        if workers is not None:
            raise InputError("--workers applies to the local pool; with --scheduler the Dask workers decide")
        return DaskExecutor(scheduler)
    if workers is not None and int(workers) < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if workers == 1:
        return SerialExecutor()
    return LocalPool(workers)
