"""Local worker processes that give the same results as one process."""

from __future__ import annotations

import multiprocessing as mp
import sys
from typing import Callable, Iterable, Iterator


def ordered_map(func: Callable, tasks: list, workers: int, init: Callable, initargs: tuple,
                shared: tuple = ()) -> Iterator:
    """func over tasks, in order, in `workers` processes (or here when workers <= 1).

    init(*initargs, *shared) runs once per process. `shared` holds large objects that
    forked workers inherit for free; started interpreters get `None`s and load their own.
    Forking is only safe before drjit has started threads in this process.
    """
    if workers <= 1:
        init(*initargs, *shared)
        yield from map(func, tasks)
        return
    forkable = "drjit" not in sys.modules and "fork" in mp.get_all_start_methods()
    ctx = mp.get_context("fork" if forkable else "spawn")
    passed = shared if forkable else tuple(None for _ in shared)
    with ctx.Pool(workers, initializer=init, initargs=(*initargs, *passed)) as pool:
        yield from pool.imap(func, tasks, chunksize=1)
