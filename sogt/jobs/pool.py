"""Local worker processes that give the same results as one process."""

from __future__ import annotations

import collections
import itertools
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterable, Iterator


_PRELOAD = ["numpy", "scipy.spatial", "trimesh", "sogt.jobs.render", "sogt.jobs.targets"]


def pool_context():
    """The multiprocessing context of `ordered_map`'s workers (objects shared with them, such
    as a progress count, must come from it): a fork server where there is one, else spawn.
    Forking the calling process is unsafe once drjit has started threads in it, and the
    executor's replacement of workers needs a context that does not fork it."""
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        return ctx
    return mp.get_context("spawn")


def ordered_map(func: Callable, tasks: Iterable, workers: int, init: Callable, initargs: tuple,
                shared: tuple = (), chunksize: int = 1, tasks_per_process: int | None = None) -> Iterator:
    """func over tasks, in order, in `workers` processes (or here when workers <= 1).

    tasks may be a lazy iterable: only a few tasks per worker are handed out ahead of the
    results taken, so a plan of millions of tasks never sits in memory.
    init(*initargs, *shared) runs once per process; `shared` holds the large objects (sent to
    each worker once). chunksize: how many tasks per worker may wait ahead of it.
    tasks_per_process: replace each worker process after this many tasks, so that what native
    libraries keep (caches, heap fragments) cannot pile up over a long run; with it, even one
    worker runs in a child process once there are more tasks than that.
    A worker that dies (killed for memory, a crash in native code) stops the map with a
    SogtError instead of a wait without end.
    """
    tasks = iter(tasks)
    first = list(itertools.islice(tasks, (tasks_per_process or 0) + 1))
    tasks = itertools.chain(first, tasks)
    recycle = tasks_per_process is not None and len(first) > tasks_per_process
    if workers <= 1 and not recycle:
        init(*initargs, *shared)
        yield from map(func, tasks)
        return
    executor = ProcessPoolExecutor(max(workers, 1), mp_context=pool_context(), initializer=init,
                                   initargs=(*initargs, *shared),
                                   max_tasks_per_child=tasks_per_process if recycle else None)
    pending: collections.deque = collections.deque()
    finished = False
    try:
        for task in tasks:
            pending.append(executor.submit(func, task))
            if len(pending) >= 2 * max(workers, 1) * chunksize:
                yield _result(pending.popleft())
        while pending:
            yield _result(pending.popleft())
        finished = True
    finally:
        if not finished:  # an error or an abandoned map: stop the workers now
            for future in pending:
                future.cancel()
            for process in list(getattr(executor, "_processes", {}).values()):
                process.terminate()
        executor.shutdown(wait=True, cancel_futures=True)


def _result(future):
    try:
        return future.result()
    except BrokenProcessPool:
        from ..errors import SogtError

        raise SogtError("a worker process died (killed, perhaps for lack of memory, or crashed); "
                        "--resume continues the run") from None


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
