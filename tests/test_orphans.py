"""sogt.orphans: a process that watches another ends when it does, killed outright or not."""

import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT
from killpoints import alive
from sogt.orphans import end_with

WATCHER = """
import os, sys, time
sys.path.insert(0, {root!r})
from sogt.orphans import end_with
end_with(int(sys.argv[1]))
print(os.getpid(), flush=True)
time.sleep(600)
"""


@pytest.mark.parametrize("pidfd", [True, False], ids=["pidfd", "polling"])
def test_a_watcher_ends_with_the_process_it_watches(tmp_path, pidfd):
    """A sleeping process watched by another (not its parent, as with a fork server's
    workers) is killed; the watcher ends within the poll's second where there is no pidfd."""
    if pidfd and not hasattr(os, "pidfd_open"):
        pytest.skip("no pidfd here")
    script = tmp_path / "watch.py"
    script.write_text(("import os\ndel os.pidfd_open\n" if not pidfd else "") + WATCHER.format(root=str(ROOT)))
    run = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    watcher = subprocess.Popen([sys.executable, str(script), str(run.pid)], stdout=subprocess.PIPE, text=True)
    try:
        assert int(watcher.stdout.readline()) == watcher.pid
        time.sleep(0.3)
        assert watcher.poll() is None  # it lives while the run does
        os.kill(run.pid, signal.SIGKILL)
        run.wait(30)
        assert watcher.wait(30) == -signal.SIGKILL
    finally:
        for p in (run, watcher):
            p.kill()


def test_watching_a_process_that_has_ended_ends_at_once():
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait(30)
    child = os.fork()
    if child == 0:  # pragma: no cover (the child)
        try:
            end_with(gone.pid)
            time.sleep(30)
        finally:
            os._exit(0)
    deadline = time.monotonic() + 30
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    _, status = os.waitpid(child, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
