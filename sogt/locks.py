"""Locks that keep two runs from writing one output at once.

A lock is a file held with flock(2): the kernel releases it when its process dies, so a
killed run never leaves a stale lock behind, and the next run simply takes it. Linux maps
flock onto NFS's own locks, so the locks hold across the machines of a cluster too. A forked
child (a DataLoader worker) closes its copies of the held locks: the lock is the process's
that took it, so a child orphaned by a kill -9 cannot keep it from the next run.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path
from typing import Iterator

from .errors import SogtError

try:
    import fcntl
except ImportError:  # not POSIX: runs are not locked
    fcntl = None

_held: set[int] = set()  # descriptors of the locks this process holds


def _close_held_in_child() -> None:
    for fd in _held:
        with contextlib.suppress(OSError):
            os.close(fd)
    _held.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_held_in_child)


def _try_lock(path: Path, tries: int = 10, wait: bool = False) -> int | None:
    """A descriptor holding an exclusive flock on `path` (created if needed), or None while
    another process holds it (wait: block until it lets go instead). A few tries, since
    another run's `holder` probe holds the lock shared for an instant."""
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise SogtError(f"cannot create the lock {path}: {exc.strerror or exc}") from None
        for attempt in range(tries):
            try:
                fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                time.sleep(0.02 * (attempt + 1))
        else:
            os.close(fd)
            return None
        # The previous holder removes the file as it lets go; a lock on a removed file
        # guards nothing, so take the new file instead.
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                return fd
        except FileNotFoundError:
            pass
        os.close(fd)


def holder(path: str | os.PathLike) -> str | None:
    """The pid written in a lock that a live process holds, '?' if it wrote none, or None
    when nobody holds it."""
    if fcntl is None:
        return None
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


@contextlib.contextmanager
def hold(path: str | os.PathLike, busy: str = "", wait: bool = False) -> Iterator[None]:
    """Hold the lock at `path` for the block; if a live process holds it, raise SogtError
    with `busy` (which may name the holder's {pid}), or with `wait`, wait for it."""
    if fcntl is None:
        yield
        return
    path = Path(path)
    fd = _try_lock(path, wait=wait)
    if fd is None:
        raise SogtError(busy.format(pid=holder(path) or "?"))
    _held.add(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)  # while still held, so nobody can take the removed file
        _held.discard(fd)
        os.close(fd)
