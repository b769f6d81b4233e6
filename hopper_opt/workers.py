"""Local worker processes: the pool of `sweep` and of a multi-start `tune`.

Workers are started fresh (``spawn``: no state of the parent is inherited, whatever
threads it runs) and ignore Ctrl-C, which is the parent's to handle: on any error or
interrupt in the parent the pool's own workers are ended by their process objects, and a
worker whose parent is gone (killed, crashed) exits by itself.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any

from .errors import ProblemFileError


def ignore_sigint() -> None:
    """Pool workers: Ctrl-C is the parent's to handle (it ends the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _end_with_parent(parent: int, every_s: float = 0.5) -> None:
    """Exit this worker as soon as the parent process is gone (killed, crashed): a pool's
    workers hold both ends of its task queue, so they would wait for tasks forever."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every_s)
        os._exit(1)

    threading.Thread(target=watch, name="end-with-parent", daemon=True).start()


def _init_worker(parent: int, initializer: Callable | None, initargs: tuple) -> None:
    """The set-up of a pool worker: Ctrl-C ignored, an exit with its parent, then the
    caller's own ``initializer(*initargs)``."""
    ignore_sigint()
    _end_with_parent(parent)
    if initializer is not None:
        initializer(*initargs)


def process_pool(
    workers: int, initializer: Callable | None = None, initargs: tuple[Any, ...] = ()
) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes that ignore Ctrl-C and end with this
    process, each set up once by ``initializer(*initargs)``."""
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(os.getpid(), initializer, initargs),
    )


def stop_pool(pool: ProcessPoolExecutor, futures) -> None:
    """Cancel what has not started and end the pool's workers (after an error or Ctrl-C)."""
    for f in futures:
        f.cancel()
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:  # the pool's own workers, by their process objects
        if p.is_alive():
            p.terminate()
    pool.shutdown(wait=True, cancel_futures=True)
    if any(p.exitcode == -signal.SIGTERM for p in procs):
        from .codegen import sweep_stale

        sweep_stale()  # what a worker ended while it compiled left in the cache (never raises)


@contextmanager
def _sigint_ignored():
    """SIGINT ignored here while the block starts worker processes, which inherit that
    (Python keeps an ignored SIGINT ignored): a Ctrl-C to the whole process group while a
    worker is still starting up, before its initializer runs, would end it with a
    traceback.  (Only in the main thread, where signal handlers can be set; a Ctrl-C
    within the few milliseconds of the block is lost.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


def run_pool(
    workers: int,
    calls: list[tuple],
    done: Callable[[int, Any], None],
    broken: Exception,
    initializer: Callable | None = None,
    initargs: tuple[Any, ...] = (),
) -> None:
    """Each ``(fn, *args)`` of calls run as fn(*args) by a pool of ``workers`` processes
    (process_pool), ``done(index, result)`` called in the parent as each ends.  An error
    of a call is raised here as it was raised there; a worker that dies raises ``broken``;
    on any error or Ctrl-C the workers are ended (stop_pool)."""
    pool = process_pool(workers, initializer, initargs)
    futures: dict = {}
    try:
        with _sigint_ignored():  # the workers start (at submit) ignoring Ctrl-C
            for i, (fn, *args) in enumerate(calls):
                futures[pool.submit(fn, *args)] = i
        for f in as_completed(futures):
            done(futures[f], f.result())
    except BrokenProcessPool:
        stop_pool(pool, futures)
        raise broken from None
    except BaseException:
        stop_pool(pool, futures)
        raise
    pool.shutdown()


def check_jobs(jobs: Any, where: str = "--jobs") -> None:
    """Refuse a number of worker processes that is not a whole number >= 1: a
    ProblemFileError naming ``where`` (the option or keyword that gave it)."""
    if isinstance(jobs, bool) or not isinstance(jobs, int):
        raise ProblemFileError(where, "", f"{jobs!r}: expected a whole number of processes >= 1")
    if jobs < 1:
        raise ProblemFileError(
            where, "", f"{jobs}: at least one process is needed (a whole number of processes >= 1)"
        )


def default_jobs() -> int:
    """The CPUs this process may run on (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
