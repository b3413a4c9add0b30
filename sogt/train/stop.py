"""Stopping a training run cleanly: Ctrl-C (SIGINT) or a scheduler's SIGTERM lets the step
under way finish, and the loop then writes a checkpoint at that step, so `--resume` goes on
exactly from there instead of from the last `--checkpoint-every` step."""

from __future__ import annotations

import contextlib
import signal
import threading

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """Which stop signal arrived (None: none yet). A second one goes to the handler from
    before, so a second Ctrl-C stops at once as it always would."""

    def __init__(self):
        self.signal: signal.Signals | None = None
        self.before: dict = {}

    def _handle(self, signum, frame) -> None:
        if self.signal is not None:
            signal.signal(signum, self.before[signum])
            signal.raise_signal(signum)
            return
        self.signal = signal.Signals(signum)


@contextlib.contextmanager
def stop_requests(enabled: bool = True):
    """A StopRequest that SIGINT and SIGTERM set while the block runs (the handlers before it
    come back after). Disabled, or outside the main thread, the signals keep their handlers
    and the request never fires."""
    request = StopRequest()
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield request
        return
    request.before = {s: signal.signal(s, request._handle) for s in STOP_SIGNALS}
    try:
        yield request
    finally:
        for s, handler in request.before.items():
            signal.signal(s, handler)


def ignore_stop_signals(worker_id: int = 0) -> None:
    """A DataLoader worker's init: Ctrl-C reaches the whole process group, and a worker that
    died of it would break the step the main process is finishing."""
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)
