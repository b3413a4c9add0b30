"""Stopping a training run cleanly: Ctrl-C (SIGINT) or a scheduler's SIGTERM lets the step
under way finish, and the loop then writes a checkpoint at that step, so `--resume` goes on
exactly from there instead of from the last `--checkpoint-every` step."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading

from ..orphans import end_with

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


class LoaderWorkers:
    """How a run's DataLoader workers take the stop signals (`init_worker` is their
    worker_init_fn). While the run lasts they ignore SIGINT and SIGTERM: a Ctrl-C, a
    `pkill -f` or a scheduler's SIGTERM reaches the workers too, and one that died of it would
    break the step the main process is finishing. Once the run has ended (`release`, success
    or error) SIGTERM ends them again, since multiprocessing's exit terminates the daemon
    workers left over (those an error's traceback still holds) and then waits for them.
    A worker whose run was killed outright (kill -9, the OOM killer) is killed with it: torch's
    workers would otherwise wait for ever on a queue no one reads."""

    def __init__(self):
        self._released = multiprocessing.Event()
        self._run_pid = os.getpid()

    def init_worker(self, worker_id: int = 0) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, self._on_sigterm)
        end_with(self._run_pid)

    def _on_sigterm(self, signum, frame) -> None:
        if self._released.is_set():
            signal.signal(signum, signal.SIG_DFL)
            signal.raise_signal(signum)

    def release(self) -> None:
        self._released.set()

