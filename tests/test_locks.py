"""sogt.locks: a held lock refuses a second holder (in this process or another), names the
holder's pid, and is free again once its holder lets go or is killed."""

import contextlib
import os
import subprocess
import sys
from types import SimpleNamespace

import pytest

from conftest import ROOT
from sogt import locks
from sogt.errors import SogtError

# Holds the lock at argv[1], says so, and waits to be killed.
HOLDER = """
import sys
from sogt.locks import hold
with hold(sys.argv[1]):
    print("held", flush=True)
    sys.stdin.read()
"""


@pytest.fixture(autouse=True)
def no_retry_wait(monkeypatch):
    # _try_lock retries a busy lock for about a second; the tries themselves still run.
    monkeypatch.setattr(locks, "time", SimpleNamespace(sleep=lambda s: None))


def test_a_second_hold_on_the_same_path_is_refused_naming_the_holder(tmp_path):
    path = tmp_path / "run.lock"
    assert locks.holder(path) is None  # no file yet
    with locks.hold(path, busy="busy: run {pid} writes here"):
        assert locks.holder(path) == str(os.getpid())
        with pytest.raises(SogtError, match=rf"^busy: run {os.getpid()} writes here$"):
            with locks.hold(path, busy="busy: run {pid} writes here"):
                pytest.fail("held twice")
        assert locks.holder(path) == str(os.getpid())  # the refused try took nothing away
    assert not path.exists() and locks.holder(path) is None
    with locks.hold(path):  # free again
        pass


def test_the_lock_is_released_when_the_block_raises(tmp_path):
    path = tmp_path / "run.lock"
    with pytest.raises(RuntimeError):
        with locks.hold(path):
            raise RuntimeError
    assert locks.holder(path) is None
    with locks.hold(path):
        pass


def test_a_lock_held_by_a_killed_process_is_free_at_once(tmp_path):
    """Another process holds it: refused, with that process's pid; once it is killed (no
    chance to clean up, the file stays) the next run takes the lock."""
    path = tmp_path / "run.lock"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, env=env, text=True)
    try:
        assert proc.stdout.readline() == "held\n"
        assert locks.holder(path) == str(proc.pid)
        with pytest.raises(SogtError, match=rf"^pid {proc.pid}$"):
            with locks.hold(path, busy="pid {pid}"):
                pass
    finally:
        proc.kill()
        proc.wait()
    assert path.exists()  # killed: the file is left behind, but nobody holds it
    assert locks.holder(path) is None
    with locks.hold(path):
        assert locks.holder(path) == str(os.getpid())


def test_a_lock_file_without_a_pid_reads_as_question_mark(tmp_path):
    import fcntl

    path = tmp_path / "bare.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        assert locks.holder(path) == "?"
        with pytest.raises(SogtError, match=r"^held by \?$"):
            with locks.hold(path, busy="held by {pid}"):
                pass
    finally:
        os.close(fd)


# Holds the lock at argv[1], forks a child that outlives it (as a DataLoader worker orphaned
# by a kill -9 does), prints the child's pid and waits to be killed.
FORKING_HOLDER = """
import os, sys, time
from sogt.locks import hold
with hold(sys.argv[1]):
    child = os.fork()
    # one write per line: print's text and newline can be two writes, which the two
    # processes interleave ("forked12895")
    if child == 0:
        os.write(1, b"forked\\n")  # after its fork hooks have run
        time.sleep(60)
        os._exit(0)
    os.write(1, f"{child}\\n".encode())
    sys.stdin.read()
"""


def test_a_forked_child_does_not_keep_the_lock_of_its_killed_parent(tmp_path):
    path = tmp_path / "run.lock"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", FORKING_HOLDER, str(path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, env=env, text=True)
    lines = {proc.stdout.readline().strip() for _ in range(2)}  # the two processes, in either order
    assert "forked" in lines
    child = int(next(line for line in lines if line != "forked"))
    try:
        assert locks.holder(path) == str(proc.pid)
        proc.kill()
        proc.wait()
        os.kill(child, 0)  # the orphan lives on
        assert locks.holder(path) is None
        with locks.hold(path):
            assert locks.holder(path) == str(os.getpid())
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(child, 9)
