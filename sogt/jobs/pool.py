"""Local worker processes that give the same results as one process."""

from __future__ import annotations

import collections
import itertools
import multiprocessing as mp
import sys
import threading
from typing import Callable, Iterable, Iterator


def pool_context():
    """The multiprocessing context of `ordered_map`'s workers (objects shared with them, such
    as a progress count, must come from it). Forking is only safe before drjit has started
    threads in this process."""
    forkable = "drjit" not in sys.modules and "fork" in mp.get_all_start_methods()
    return mp.get_context("fork" if forkable else "spawn")


def ordered_map(func: Callable, tasks: Iterable, workers: int, init: Callable, initargs: tuple,
                shared: tuple = (), chunksize: int = 1, tasks_per_process: int | None = None) -> Iterator:
    """func over tasks, in order, in `workers` processes (or here when workers <= 1).

    tasks may be a lazy iterable: at most a few chunks per worker are drawn ahead of the
    results taken, so a plan of millions of tasks never sits in memory.
    init(*initargs, *shared) runs once per process. `shared` holds large objects that
    forked workers inherit for free; started interpreters get `None`s and load their own.
    chunksize: tasks sent to a worker at a time (more for many short tasks).
    tasks_per_process: replace each worker process after this many tasks, so that what native
    libraries keep (caches, heap fragments) cannot pile up over a long run; with it, even one
    worker runs in a child process once there are more tasks than that.
    """
    tasks = iter(tasks)
    first = list(itertools.islice(tasks, (tasks_per_process or 0) + 1))
    tasks = itertools.chain(first, tasks)
    recycle = tasks_per_process is not None and len(first) > tasks_per_process
    if workers <= 1 and not recycle:
        init(*initargs, *shared)
        yield from map(func, tasks)
        return
    ctx = pool_context()
    passed = shared if ctx.get_start_method() == "fork" else tuple(None for _ in shared)
    ahead, stop = threading.Semaphore(4 * max(workers, 1) * chunksize), threading.Event()

    def paced():
        for task in tasks:
            ahead.acquire()  # the pool's feeder thread waits here until results are taken
            if stop.is_set():
                return
            yield task

    with ctx.Pool(max(workers, 1), initializer=init, initargs=(*initargs, *passed),
                  maxtasksperchild=tasks_per_process) as pool:
        try:
            for result in pool.imap(func, paced(), chunksize=chunksize):
                ahead.release()
                yield result
        finally:
            stop.set()  # a feeder left waiting would hang the pool's shutdown
            ahead.release()


def _ray_call(func: Callable, init: Callable, initargs: tuple, task):
    # Ray keeps worker processes between tasks: initialise each one once per job config.
    key = (init.__module__, init.__qualname__, repr(initargs))
    if _ray_state.get("key") != key:
        init(*initargs)
        _ray_state["key"] = key
    return func(task)


_ray_state: dict = {}


def ray_map(func: Callable, tasks: Iterable, init: Callable, initargs: tuple, address: str | None = None,
            tasks_per_process: int | None = None) -> Iterator:
    """func over tasks as Ray tasks on a cluster (or a local Ray instance), yielded in order.

    Each task's result depends on the task alone, so the bytes equal a local run's.
    tasks_per_process: Ray's max_calls, as in ordered_map.
    """
    try:
        import ray
    except ImportError:
        from ..errors import SogtError

        raise SogtError("--executor ray needs Ray: pip install 'sogt[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        remote = ray.remote(num_cpus=1, max_calls=tasks_per_process or 0)(_ray_call)
        # A window of tasks in flight, twice the cluster's CPUs: lazy plans stay lazy.
        window = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
        pending: collections.deque = collections.deque()
        for task in tasks:
            pending.append(remote.remote(func, init, initargs, task))
            if len(pending) >= window:
                yield ray.get(pending.popleft())
        while pending:
            yield ray.get(pending.popleft())
    finally:
        if started:
            ray.shutdown()
