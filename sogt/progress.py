"""Progress bars for long jobs: images/s and ETA on stderr, moved per image even while the
images are made in other processes."""

from __future__ import annotations

import contextlib
import sys
import threading

from tqdm import tqdm


def progress(total: int, desc: str, enabled: bool = True, unit: str = "img", initial: int = 0):
    """A tqdm bar counting `unit`s, showing rate and ETA; silent when not enabled. initial:
    units done before (a resumed run), which count towards the total but not the rate."""
    return tqdm(
        total=total, desc=desc, unit=unit, disable=not enabled, file=sys.stderr,
        dynamic_ncols=True, smoothing=0.1, initial=initial,
    )


@contextlib.contextmanager
def follow(bar, count, every: float = 0.25):
    """Keep `bar` at count.value (a `jobs.pool.SharedCount`) from a background thread during
    the block (nothing when count is None)."""
    if count is None:
        yield
        return

    def sync():
        if count.value > bar.n:
            bar.update(count.value - bar.n)

    stop = threading.Event()

    def loop():
        while not stop.wait(every):
            sync()

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        sync()
