"""Worker processes that do not outlive their run.

A run killed outright (kill -9, the OOM killer) cannot stop its workers, and they would go on:
render workers finish their drop beside the resumed run, and torch's loader workers wait for
ever on a queue no one reads. Each worker watches its run's process instead, and ends the
moment it does.
"""

from __future__ import annotations

import os
import select
import signal
import threading
import time


def end_with(pid: int) -> None:
    """SIGKILL this process as soon as process `pid` ends, from a daemon thread: a pidfd
    (Linux >= 5.3) becomes readable then; elsewhere the thread polls once a second."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:  # it ended already
        _kill_self()
        return
    except (AttributeError, OSError):
        fd = None

    def watch() -> None:
        if fd is not None:
            select.select([fd], [], [])
        else:
            while _alive(pid):
                time.sleep(1.0)
        _kill_self()

    threading.Thread(target=watch, name="sogt-end-with-run", daemon=True).start()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _kill_self() -> None:
    os.kill(os.getpid(), signal.SIGKILL)
