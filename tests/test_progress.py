"""sogt.progress: a bar that follows a count raised in other processes."""

import io
import time

from sogt.jobs.pool import SharedCount, pool_context
from sogt.progress import follow, progress


def _raise(count, n):
    for _ in range(n):
        count.add(1)


def test_follow_moves_the_bar_while_workers_count_and_ends_at_their_total():
    bar = progress(10, "test", enabled=True)
    bar.fp = io.StringIO()
    count = SharedCount()
    seen = []
    with follow(bar, count, every=0.01):
        proc = pool_context().Process(target=_raise, args=(count, 7))
        proc.start()
        proc.join()
        deadline = time.time() + 5
        while bar.n < 7 and time.time() < deadline:  # the thread catches up on its own
            time.sleep(0.01)
        seen.append(bar.n)
    assert seen == [7] and bar.n == count.value == 7
    bar.close()


def test_without_a_count_follow_does_nothing_and_a_disabled_bar_is_silent(capsys):
    bar = progress(3, "quiet", enabled=False)
    with follow(bar, None):
        bar.update(2)
    bar.close()
    assert capsys.readouterr().err == ""
    shown = progress(4, "shown", unit="step")
    shown.update(4)
    shown.close()
    err = capsys.readouterr().err
    assert "shown" in err and "4/4" in err and "step/s" in err  # rate and count, per unit
