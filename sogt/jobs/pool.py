"""Local worker processes that give the same results as one process."""

from __future__ import annotations

import collections
import itertools
import json
import multiprocessing as mp
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterable, Iterator

from ..orphans import end_with


# What the fork server imports once for all the workers it forks (never drjit or Mitsuba:
# they start threads, which a fork does not carry). A process's first pool sets it.
RENDER_PRELOAD = ("numpy", "scipy.spatial", "trimesh", "sogt.jobs.drop", "sogt.jobs.targets")
TARGETS_PRELOAD = ("numpy", "sogt.jobs.targets", "sogt.render.raycast", "sogt.bop.targets_out")


def pool_context(preload: tuple = RENDER_PRELOAD):
    """The multiprocessing context of `ordered_map`'s workers (objects shared with them, such
    as a progress count, must come from it): a fork server where there is one, else spawn.
    Forking the calling process is unsafe once drjit has started threads in it, and the
    executor's replacement of workers needs a context that does not fork it."""
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload([__name__, *preload])  # this module first: `_restore_environment`
        return ctx
    return mp.get_context("spawn")


def _start_forkserver(ctx) -> None:
    """Start ctx's fork server, if it has one and it is not running, on this process's
    sys.path. Python 3.11's server imports its preloads on its own default path, with the
    working directory first (it runs `python -c`): the workers of a checkout's cli.py beside
    an installed sogt ran the installed one, and a `sogt/` folder in the working directory
    would have won over both."""
    from multiprocessing import forkserver

    if ctx.get_start_method() != "forkserver":
        return
    wanted = {"PYTHONPATH": os.pathsep.join(os.path.abspath(p or os.curdir) for p in sys.path if isinstance(p, str)),
              "PYTHONSAFEPATH": "1"}  # no working directory first (Python >= 3.11)
    before = {k: os.environ.get(k) for k in wanted}
    # The server gives its environment back (`_restore_environment`) once its path is set.
    wanted[_RESTORE] = json.dumps(before)
    os.environ.update(wanted)
    try:
        forkserver.ensure_running()
    finally:
        _restore(before)
        os.environ.pop(_RESTORE, None)


_RESTORE = "SOGT_FORKSERVER_ENVIRONMENT"


def _restore(values: dict) -> None:
    for key, value in values.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def _restore_environment() -> None:
    """In the fork server, at the import of this module (the first of its preloads): the
    parent's PYTHONPATH and PYTHONSAFEPATH again, so that the workers, and what they start,
    run in the user's environment."""
    saved = os.environ.pop(_RESTORE, None)
    if saved is not None:
        _restore(json.loads(saved))


_restore_environment()


class SharedCount:
    """A count that worker processes raise (`add`) and the parent reads; ctx: the workers'
    multiprocessing context."""

    def __init__(self, ctx=None):
        self._value = (ctx or pool_context()).Value("q", 0)

    def add(self, n: int = 1) -> None:
        with self._value.get_lock():
            self._value.value += n

    @property
    def value(self) -> int:
        return self._value.value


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
    ctx = pool_context()
    _start_forkserver(ctx)
    executor = ProcessPoolExecutor(max(workers, 1), mp_context=ctx, initializer=_start_worker,
                                   initargs=(os.getpid(), init, *initargs, *shared),
                                   max_tasks_per_child=tasks_per_process if recycle else None)
    yield from _in_order(executor, func, tasks, workers, chunksize)


def _in_order(executor: ProcessPoolExecutor, func: Callable, tasks: Iterator, workers: int, chunksize: int,
              shutdown: bool = True) -> Iterator:
    """func over tasks in the executor's processes, yielded in order; stops the processes
    when the map ends early (an error, or a caller that stops taking), and shuts the executor
    down when it ends (unless not `shutdown`: its owner maps again)."""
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
        if not finished:
            _stop(executor, pending)
        if shutdown or not finished:
            executor.shutdown(wait=True, cancel_futures=True)


def _stop(executor: ProcessPoolExecutor, pending=()) -> None:
    """Stop an executor's processes now: an error, or a map that ends early."""
    for future in pending:
        future.cancel()
    for process in list(getattr(executor, "_processes", {}).values()):
        process.terminate()


def _ready() -> None:
    """A task that does nothing: submitted to start a worker process at once."""


def _start_worker(run_pid: int, init: Callable, *initargs) -> None:
    """A pool worker's first act: end with the run (`orphans.end_with`), then init."""
    end_with(run_pid)
    init(*initargs)


def _boot(handoff, run_pid: int, boot: Callable, bootargs: tuple) -> None:
    end_with(run_pid)
    boot(*bootargs)
    init, initargs = handoff.get()
    init(*initargs)


def targets_pool(workers: int, variant: str | None = None) -> "EarlyPool":
    """The workers of `sogt targets`, started now: each starts Mitsuba's device (one thread
    each, since one process per core) while the parent reads the split."""
    from ..render.variant import start_device

    return EarlyPool(workers, start_device, (variant, 1 if workers > 1 else None), TARGETS_PRELOAD)


class EarlyPool:
    """Worker processes started at once, before their work is known, so that their start-up
    (interpreter, imports, Mitsuba's device) runs while the parent checks the input.

    Each runs boot(*bootargs) as it starts, then waits for `start(init, initargs)` to hand
    it init's arguments (large objects too: each worker receives them once). `map` then
    runs func over tasks as `ordered_map` does, as many times as needed. With workers <= 1
    all runs in this process. Leaving the `with` block before a map has ended, or after one
    ended in an error, stops the processes.
    """

    def __init__(self, workers: int, boot: Callable, bootargs: tuple = (), preload: tuple = RENDER_PRELOAD):
        self.workers = workers
        self._boot = (boot, bootargs)
        self._executor = None
        self._mapped = False
        if workers > 1:
            ctx = pool_context(preload)
            _start_forkserver(ctx)
            self._handoff = ctx.Queue()
            self._executor = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_boot,
                                                 initargs=(self._handoff, os.getpid(), boot, bootargs))
            for _ in range(workers):  # the executor starts a process per task waiting
                self._executor.submit(_ready)

    def start(self, init: Callable, initargs: tuple) -> None:
        if self._executor is None:
            boot, bootargs = self._boot
            boot(*bootargs)
            init(*initargs)
            return
        for _ in range(self.workers):
            self._handoff.put((init, initargs))

    def map(self, func: Callable, tasks: Iterable, chunksize: int = 1) -> Iterator:
        if self._executor is None:
            if self.workers > 1:  # an earlier map ended in an error, which stopped the workers
                raise RuntimeError("EarlyPool.map after a map that failed: its workers are gone")
            yield from map(func, tasks)
            return
        self._mapped = True
        finished = False
        try:
            yield from _in_order(self._executor, func, iter(tasks), self.workers, chunksize, shutdown=False)
            finished = True
        finally:
            if not finished:  # _in_order has shut it down
                self._executor = None

    def __enter__(self) -> "EarlyPool":
        return self

    def __exit__(self, *exc) -> None:
        if self._executor is not None:
            if not self._mapped:  # the workers may wait for start()
                _stop(self._executor)
                # A payload start() queued for workers now gone would hold the exit for ever
                # (the queue's feeder thread blocks on a pipe nobody reads).
                self._handoff.cancel_join_thread()
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None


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
