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


def test_a_resumed_bar_rates_only_the_units_of_this_run():
    """100 steps done before, 2 now in 0.2 s: 10 steps/s and 0.8 s left, not the 510 steps/s
    that counting the resumed steps as just done gives."""
    bar = progress(110, "resumed", unit="step", initial=100)
    bar.fp = io.StringIO()
    bar.update(2)
    shown = bar.format_meter(**{**bar.format_dict, "elapsed": 0.2, "rate": None})
    assert bar.n == 102 and "10.00step/s" in shown and "<00:00" in shown, shown
    bar.close()
