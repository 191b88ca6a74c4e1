"""An ordered, bounded map over worker processes (for the streaming pass of analyze_video).

``concurrent.futures.ProcessPoolExecutor.map`` and ``multiprocessing.Pool.imap`` both
consume their whole input ahead of the workers: over a video's chunks that would read
the video into memory.  Here at most ``window`` tasks are in flight, results come back
in input order, and the pool is torn down (pending tasks cancelled) when the consumer
stops early or a task raises.  Where the platform has ``fork`` (Linux), workers are
forked: they start in milliseconds with the parent's imports, compiled kernels
and the ``initargs`` objects, which are not pickled; elsewhere they are spawned.
"""

import multiprocessing
import os
import warnings
from collections import deque
from concurrent.futures import ProcessPoolExecutor

__all__ = ["available_cores", "ordered_map"]


def available_cores():
    """Cores this process may run on (its CPU affinity where the platform tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


def _context():
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


def ordered_map(fn, items, *, processes, initializer=None, initargs=(), window=None):
    """Yield ``fn(*item)`` for each item of ``items``, computed in ``processes`` workers, in order.

    Parameters
    ----------
    fn : callable
        A module-level function (it is sent to the workers by reference).
    items : iterable of tuples
        Arguments of each call; read lazily, at most ``window`` ahead of the results.
    processes : int
        Worker processes (>= 1).
    initializer, initargs
        Run once in each worker (e.g. to install the state every task shares).
    window : int, optional
        Tasks in flight; default ``2 * processes`` (each worker has its next task queued).
    """
    window = window or 2 * processes
    pool = ProcessPoolExecutor(processes, mp_context=_context(), initializer=initializer, initargs=initargs)
    pending = deque()
    try:
        for item in items:
            pending.append(_submit(pool, fn, item))
            if len(pending) >= window:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _submit(pool, fn, item):
    # the pool forks its workers on demand, inside submit; Python >= 3.12 warns when a
    # process with threads forks (tqdm, OpenCV, pyarrow start some): the workers only
    # run numpy/OpenCV/numba code on their own data and never touch the parent's threads
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*fork\\(\\) may lead to deadlocks", category=DeprecationWarning)
        return pool.submit(fn, *item)
