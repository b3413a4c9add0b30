"""sogt.train.stop, and a run stopped by a signal: it ends its step, checkpoints there, and
resumes to the same weights as a run never stopped."""

import os
import signal
import subprocess
import sys
import time

import pytest

torch = pytest.importorskip("torch")

from conftest import ROOT  # noqa: E402
from sogt.train.loop import TrainConfig, train  # noqa: E402
from killpoints import alive  # noqa: E402
from sogt.train.stop import LoaderWorkers, stop_requests  # noqa: E402

MINI = dict(preset="cpu-mini", batch=2, workers=0, augment=False, checkpoint_every=3, net={"in_res": 64})


def test_a_stop_signal_is_recorded_and_a_second_one_goes_through():
    before = signal.getsignal(signal.SIGINT)
    with stop_requests() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.signal == signal.SIGTERM  # and this process lives on
        with pytest.raises(KeyboardInterrupt):  # the second goes to Python's own handler
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before
    with stop_requests(enabled=False) as stop:
        assert signal.getsignal(signal.SIGTERM) is not stop._handle and stop.signal is None


def _a_worker(workers, ready):
    workers.init_worker(0)
    ready.set()
    while True:
        time.sleep(0.05)


def test_loader_workers_outlive_stop_signals_until_the_run_has_ended():
    """A worker ignores SIGINT and SIGTERM during the run; after `release`, SIGTERM (what
    multiprocessing's exit sends left-over daemon workers before it waits for them) ends it."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    workers, ready = LoaderWorkers(), ctx.Event()
    worker = ctx.Process(target=_a_worker, args=(workers, ready), daemon=True)
    worker.start()
    try:
        assert ready.wait(30)
        for s in (signal.SIGINT, signal.SIGTERM):
            os.kill(worker.pid, s)
        worker.join(1.0)
        assert worker.is_alive()
        workers.release()
        worker.terminate()
        worker.join(30)
        assert worker.exitcode == -signal.SIGTERM
    finally:
        if worker.is_alive():
            worker.kill()


KILLED_RUN = """
import multiprocessing as mp, signal, sys, time
sys.path.insert(0, {root!r})
from sogt.train.stop import LoaderWorkers

def work(workers):
    workers.init_worker()
    time.sleep(600)

if __name__ == "__main__":
    worker = mp.get_context("fork").Process(target=work, args=(LoaderWorkers(),), daemon=True)
    worker.start()
    print(worker.pid, flush=True)
    time.sleep(600)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_worker_dies_with_its_run_killed_outright(tmp_path):
    """kill -9 of the run: its worker, which ignores SIGTERM, is killed too (orphaned, torch's
    workers had slept on for ever, holding the run's files)."""

    script = tmp_path / "run.py"
    script.write_text(KILLED_RUN.format(root=str(ROOT)))
    run = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    worker_pid = None
    try:
        worker_pid = int(run.stdout.readline())
        time.sleep(0.5)  # the worker is past init_worker
        os.kill(run.pid, signal.SIGKILL)
        run.wait(30)
        deadline = time.monotonic() + 30
        while alive(worker_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not alive(worker_pid)
    finally:
        run.kill()
        if worker_pid is not None and alive(worker_pid):
            os.kill(worker_pid, signal.SIGKILL)



def test_a_run_stopped_by_sigterm_checkpoints_its_step_and_resumes_exactly(rendered, tmp_path, monkeypatch):
    """SIGTERM during step 5 of 7 (checkpoints every 3): the run ends step 5, writes last.pt at
    step 5 (not 3) and says so; resumed, it ends with the weights of a run never stopped."""
    from sogt.train import loop

    def run(out, stop_at=None):
        cfg = TrainConfig(data=str(rendered), out=str(out), steps=7, **MINI)
        if stop_at is None:
            return train(cfg, show_progress=False)
        total_loss, calls = loop.total_loss, []

        def loss_then_signal(*args):
            calls.append(1)
            if len(calls) == stop_at:
                os.kill(os.getpid(), signal.SIGTERM)
            return total_loss(*args)

        monkeypatch.setattr(loop, "total_loss", loss_then_signal)
        before = signal.getsignal(signal.SIGTERM)
        report = train(cfg, show_progress=False)
        monkeypatch.setattr(loop, "total_loss", total_loss)
        assert (report["stopped"], report["steps"]) == ("SIGTERM", stop_at)
        assert torch.load(out / "last.pt", weights_only=True)["step"] == stop_at
        assert signal.getsignal(signal.SIGTERM) is before  # the handler is gone with the run
        return train(cfg, resume=True, show_progress=False)

    torch.manual_seed(0)
    straight = run(tmp_path / "straight")
    torch.manual_seed(0)
    resumed = run(tmp_path / "resumed", stop_at=5)
    assert straight["stopped"] is None and resumed["stopped"] is None
    a, b = (torch.load(tmp_path / name / "last.pt", weights_only=True)["model"] for name in ("straight", "resumed"))
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_ctrl_c_on_the_cli_with_loader_workers(rendered, tmp_path):
    """Ctrl-C reaches the whole process group, DataLoader workers too: `sogt train` ends its
    step, checkpoints it, says how to go on and exits 130; --resume then finishes the run."""
    run = tmp_path / "run"
    args = [sys.executable, str(ROOT / "cli.py"), "train", "--data", str(rendered), "--out", str(run),
            "--preset", "cpu-mini", "--batch", "2", "--steps", "400", "--workers", "2", "--checkpoint-every", "2"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 240
    while not (run / "last.pt").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 130, err[-2000:]
    line = err.strip().splitlines()[-1]
    step = torch.load(run / "last.pt", weights_only=True)["step"]
    assert line.startswith(f"stopped by SIGINT at step {step} of 400;") and line.endswith("add --resume to go on")
    assert 2 <= step < 400
    done = subprocess.run(args[:-6] + ["--steps", str(step + 2), "--resume"], capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    assert torch.load(run / "last.pt", weights_only=True)["step"] == step + 2
    assert done.stdout.startswith(f"steps {step} to {step + 2} (2 in this run) in ")
