"""jobs.pool: ordered maps over worker processes (lazy, in order, a dead worker is one error),
the early pool, a count shared across processes, and where the work runs."""

import os
import sys

import pytest

from sogt.errors import SogtError
from sogt.jobs.pool import SharedCount, ordered_map, pool_context, ray_map


def _square(x):
    return x * x


def _no_init():
    pass


def test_workers_draw_tasks_lazily():
    """An endless plan: the pool draws only a few tasks ahead of the results taken."""
    import itertools

    drawn = []

    def endless():
        for k in itertools.count():
            drawn.append(k)
            yield k

    results = ordered_map(_square, endless(), 2, _no_init, ())
    assert [next(results) for _ in range(20)] == [k * k for k in range(20)]
    results.close()  # stops the pool; its feeder must not hang
    assert len(drawn) < 20 + 4 * 2 + 2


def _die_on_three(x):
    import os
    import signal

    if x == 3:
        os.kill(os.getpid(), signal.SIGKILL)  # as the kernel's OOM killer would
    return x


def test_a_worker_that_dies_stops_the_map_with_one_error():
    for per_process in (None, 1):
        results = ordered_map(_die_on_three, range(8), 2, _no_init, (), tasks_per_process=per_process)
        with pytest.raises(SogtError, match="a worker process died"):
            list(results)


_early: dict = {}


def _early_boot(tag):
    import os

    _early["boot"] = (tag, os.getpid())


def _early_init(payload):
    _early["payload"] = payload


def _early_task(x):
    import os

    assert _early["boot"][1] == os.getpid()  # booted in this very process
    return x + sum(_early["payload"]), _early["boot"][0]


def test_an_early_pool_boots_before_its_work_and_gets_the_payload_once():
    """Workers start (and boot) at once, receive init's large arguments when the parent has
    them, and map in order; an error before start() stops them instead of leaving them
    waiting, for one worker and for two."""
    from sogt.jobs.pool import EarlyPool

    for workers in (1, 2):
        with EarlyPool(workers, _early_boot, ("booted",)) as pool:
            pool.start(_early_init, (list(range(1000)),))
            assert list(pool.map(_early_task, range(20), chunksize=2)) == [(x + 499500, "booted") for x in range(20)]
            # Mapped again (sogt targets' shards after its images), by the same booted workers.
            assert list(pool.map(_early_task, range(3))) == [(x + 499500, "booted") for x in range(3)]
    with EarlyPool(2, _early_boot, ("booted",)) as pool:  # but not after a map that failed
        pool.start(_early_init, ([1],))
        with pytest.raises(TypeError):
            list(pool.map(_early_task, ["not a number"]))
        with pytest.raises(RuntimeError, match="after a map that failed"):
            list(pool.map(_early_task, range(3)))
    import subprocess
    import time

    # An error after start() handed over a payload larger than a pipe holds: before, the exit
    # waited for ever on the queue's feeder (`sogt targets --workers 2` on a bad split did).
    script = ("import sys\nfrom sogt.jobs.pool import EarlyPool\nfrom test_pool import _early_boot, _early_init\n"
              "if __name__ == '__main__':\n    with EarlyPool(2, _early_boot, ('booted',)) as pool:\n"
              "        pool.start(_early_init, (list(range(2_000_000)),))\n        sys.exit(2)\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=os.path.dirname(__file__), capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": os.path.dirname(__file__)})
    assert proc.returncode == 2, proc.stderr[-2000:]
    start = time.perf_counter()
    with pytest.raises(ValueError):
        with EarlyPool(2, _early_boot, ("booted",)):
            raise ValueError("the split is bad")  # before start(): the workers wait for their payload
    assert time.perf_counter() - start < 30


_state: dict = {}


def _keep_count(count):
    _state["count"] = count


def _count_task(n):
    _state["count"].add(n)
    return os.getpid()


def _mark_here(tag):
    _state["init"] = (tag, os.getpid())


def _pid(x):
    return x, os.getpid()


def test_a_shared_count_counts_across_worker_processes():
    count = SharedCount(pool_context())
    count.add(100)  # the parent's own adds count too
    pids = list(ordered_map(_count_task, range(1, 21), 2, _keep_count, (), shared=(count,)))
    assert count.value == 100 + sum(range(1, 21))
    assert os.getpid() not in pids


def test_the_pool_context_is_a_fork_server_where_there_is_one():
    import multiprocessing as mp

    ctx = pool_context()
    want = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    assert ctx.get_start_method() == want


def test_one_worker_runs_here_unless_processes_are_recycled():
    """workers <= 1: init and the tasks run in this process; with tasks_per_process and more
    tasks than that, in child processes, a fresh one every tasks_per_process tasks."""
    _state.pop("init", None)
    assert list(ordered_map(_pid, range(5), 1, _mark_here, ("here",))) == [(x, os.getpid()) for x in range(5)]
    assert _state["init"] == ("here", os.getpid())
    recycled = list(ordered_map(_pid, range(4), 1, _mark_here, ("child",), tasks_per_process=1))
    assert [x for x, _ in recycled] == list(range(4))
    pids = [pid for _, pid in recycled]
    assert os.getpid() not in pids and len(set(pids)) == 4
    # As many tasks as tasks_per_process: no process to recycle, so here.
    assert {pid for _, pid in ordered_map(_pid, range(3), 1, _mark_here, ("x",), tasks_per_process=3)} == {os.getpid()}


def test_ray_map_without_ray_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    with pytest.raises(SogtError, match=r"--executor ray needs Ray: pip install 'sogt\[ray\]'"):
        list(ray_map(_pid, range(3), _mark_here, ("x",)))


KILLED_RUN = """
import os, sys, time
sys.path.insert(0, {root!r})
from sogt.jobs.pool import EarlyPool, ordered_map

def note_pid(folder):
    open(os.path.join(folder, str(os.getpid())), "w").close()

def sleep(_):
    time.sleep(600)

if __name__ == "__main__":
    folder = sys.argv[1]
    with EarlyPool(2, note_pid, (folder,)) as early:  # sogt targets' pool
        early.start(note_pid, (folder,))
        for _ in ordered_map(sleep, range(4), 2, note_pid, (folder,)):  # sogt render's
            pass
"""


@pytest.mark.skipif(not hasattr(os, "pidfd_open"), reason="without pidfds the workers poll once a second")
def test_the_workers_of_a_run_killed_outright_end_with_it(tmp_path):
    """kill -9 of the run: both kinds of pool's workers end too (they had gone on with their
    drops beside the resumed run, their fork server kept alive by them)."""
    import signal
    import subprocess
    import time

    from conftest import ROOT
    from killpoints import alive

    script, pids = tmp_path / "run.py", tmp_path / "pids"
    pids.mkdir()
    script.write_text(KILLED_RUN.format(root=str(ROOT)))
    run = subprocess.Popen([sys.executable, str(script), str(pids)])
    workers = set()
    try:
        deadline = time.monotonic() + 120
        while len(workers) < 4 and time.monotonic() < deadline:  # 2 early ones, 2 of ordered_map
            workers = {int(p.name) for p in pids.iterdir()}
            time.sleep(0.1)
        assert len(workers) == 4 and run.poll() is None
        os.kill(run.pid, signal.SIGKILL)
        run.wait(30)
        deadline = time.monotonic() + 30
        while any(alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(alive(p) for p in workers)
    finally:
        run.kill()
        for pid in workers:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_workers_import_the_parents_sogt_not_one_in_the_working_directory(tmp_path):
    """The fork server starts on the parent's sys.path: before, it imported a `sogt/` folder
    of the working directory (or an installed sogt beside a checkout's cli.py) for the workers.
    The workers, those that replace recycled ones too, run in the parent's environment and
    working directory."""
    import subprocess

    from conftest import ROOT

    decoy = tmp_path / "work" / "sogt"
    decoy.mkdir(parents=True)
    (decoy / "__init__.py").write_text("# a decoy: no sogt.jobs\n")
    script = tmp_path / "run.py"
    script.write_text(f"""import os
import sys
sys.path.insert(0, {str(ROOT)!r})
import sogt
from sogt.jobs.pool import TARGETS_PRELOAD, EarlyPool, ordered_map


def noop(*args):
    pass


def where(_):
    import os
    import sogt
    return sogt.__file__, os.environ.get("PYTHONSAFEPATH"), os.environ.get("PYTHONPATH"), os.getcwd()


if __name__ == "__main__":
    with EarlyPool(2, noop, (), TARGETS_PRELOAD) as pool:
        pool.start(noop, ())
        early = set(pool.map(where, range(4)))
    recycled = set(ordered_map(where, range(4), 2, noop, (), tasks_per_process=1))
    print(sorted(early | recycled) == [(sogt.__file__, None, None, os.getcwd())], sogt.__file__)
""")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSAFEPATH")}
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path / "work", capture_output=True, text=True,
                          timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["True", str(ROOT / "sogt" / "__init__.py")], proc.stdout
