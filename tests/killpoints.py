"""Kill points for crash tests: count the file-system changes a process makes and SIGKILL it
just before the k-th one. Imported by the tests and by the processes they start."""

from __future__ import annotations

import os
import signal

CHANGES = ("replace", "link", "rename", "unlink", "rmdir")


def count_changes(kill_at: int = 0) -> list:
    """Wrap os's changing calls in this process; returns the list they append (name, path)
    to. kill_at: SIGKILL this process just before that change (1-based; 0: never)."""
    changes: list = []

    def counted(name, real):
        def change(*args, **kw):
            target = args[-1] if name in ("replace", "rename", "link") else args[0]
            changes.append((name, os.fspath(target)))
            if len(changes) == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            return real(*args, **kw)
        return change

    for name in CHANGES:
        setattr(os, name, counted(name, getattr(os, name)))
    return changes


def alive(pid: int) -> bool:
    """Whether process pid runs (a zombie, dead but not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
