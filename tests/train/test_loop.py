"""Training for real: an overfit on 2 rendered images, resume, and render -> train -> eval."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import ROOT  # noqa: E402
from sogt.errors import SogtError  # noqa: E402
from sogt.testing import gt_box_pose_errors  # noqa: E402
from sogt.train.events import NOT_SCALARS, OPTIM_SCALARS  # noqa: E402
from sogt.train.loop import TrainConfig, train  # noqa: E402

# cpu-mini at 64x64 input: the overfit below takes about 70 s on 2 cores.
MINI = dict(preset="cpu-mini", batch=8, workers=0, augment=False, checkpoint_every=1000, net={"in_res": 64})




def test_overfit_two_images(rendered, tmp_path):
    """A small gate 2 (issue 14), at cpu-mini's defaults but for augmentation and DZI jitter,
    which are off: on scene 0's 2 images the loss falls by >= 70% and the network learns their
    poses, scored in the GT boxes: median rotation error <= 10 deg and translation error <= 30 mm.

    Measured (2026-12-24): 130 deg and 350 mm after 5 steps; at 200 steps 2.0 deg, 2.8 mm and a
    loss down 88% on two torch threads, 0.8 deg and 0.4 mm on one. With the defaults' jitter
    (strength 0.4) 300 steps gave 10.0 deg and 16.5 mm on two threads, 5.1 deg and 24.5 mm on
    one: too near the bounds for a test, since the rotation error falls in jumps (148 deg at
    step 100, 5 deg at 150 without jitter)."""
    torch.manual_seed(0)
    run = tmp_path / "run"
    # batch 8: the two images hold few instances.
    cfg = TrainConfig(data=str(rendered), out=str(run), scenes=[0], steps=5, **MINI)
    assert cfg.lr == 1e-2 and cfg.augment == cfg.jitter == 0
    train(cfg, show_progress=False, log_every=1)
    t_before, r_before = pose_errors(run, rendered, tmp_path)
    report = train(TrainConfig(**{**cfg.__dict__, "steps": 200}), resume=True, show_progress=False, log_every=1)
    t_after, r_after = pose_errors(run, rendered, tmp_path)
    rows = list(csv.DictReader(open(run / "log.csv")))
    first = np.mean([float(r["loss"]) for r in rows[:3]])
    last = np.mean([float(r["loss"]) for r in rows[-3:]])
    assert report["steps"] == 200 and len(rows) == 200
    assert r_before > 60.0 and t_before > 50.0, (t_before, r_before)
    assert r_after <= 10.0 and t_after <= 30.0, (t_after, r_after)
    assert last <= 0.3 * first, (first, last)


def pose_errors(run, data, tmp_path) -> tuple[float, float]:
    """Median translation error (mm) and rotation error (deg) on scene 0's instances, each in
    its exact visible box."""
    errors = gt_box_pose_errors(run / "last.pt", data, "train_pbr", [0])
    return float(np.median(errors["t_mm"])), float(np.median(errors["rot_deg"]))


def train_killed_at(cfg: TrainConfig, kill_at: int, monkeypatch, **kw) -> None:
    """Train cfg until it dies (KeyboardInterrupt) right after its checkpoint of step kill_at."""
    from sogt.train import loop

    save = loop.save_checkpoint

    def save_then_die(path, **state):
        save(path, **state)
        if state["step"] == kill_at:
            raise KeyboardInterrupt

    monkeypatch.setattr(loop, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, show_progress=False, **kw)
    monkeypatch.setattr(loop, "save_checkpoint", save)


def test_a_killed_run_resumes_to_the_same_weights(rendered, tmp_path, monkeypatch):
    """Killed right after its checkpoint at step 3 of 7 and resumed, a run ends with the same
    weights as one never stopped: the checkpoint keeps the shuffle buffer's samples and rng."""

    def run(out, kill_at=None):
        cfg = TrainConfig(data=str(rendered), out=str(out), steps=7, **{**MINI, "batch": 2, "checkpoint_every": 3})
        if kill_at is not None:
            train_killed_at(cfg, kill_at, monkeypatch)
            state = torch.load(out / "last.pt", weights_only=True)
            assert state["step"] == kill_at and len(state["shuffle"]["pool"]) > 0
            train(cfg, resume=True, show_progress=False)
        else:
            train(cfg, show_progress=False)
        return torch.load(out / "last.pt", weights_only=True)["model"]

    torch.manual_seed(0)
    straight = run(tmp_path / "straight")
    torch.manual_seed(0)
    resumed = run(tmp_path / "resumed", kill_at=3)
    assert straight.keys() == resumed.keys()
    assert all(torch.equal(straight[k], resumed[k]) for k in straight)


def test_the_augmentation_ramp_sets_each_epoch_s_strength_and_a_resume_keeps_it(rendered, tmp_path, monkeypatch):
    """--augment-ramp: each epoch samples at the strength of the step it began at, which log.csv
    shows; a run killed mid-epoch and resumed (by a call without the ramp: the run keeps its
    own) draws the same samples and ends with the same weights."""
    from dataclasses import replace

    from sogt.train.dataset import SceneDataset
    from sogt.train.defaults import ramped_strength

    seen = []
    set_epoch = SceneDataset.set_epoch
    monkeypatch.setattr(SceneDataset, "set_epoch", lambda self, e: seen.append((e, self.cfg.augment)) or set_epoch(self, e))

    def run(out, kill_at=None):
        seen.clear()
        cfg = TrainConfig(data=str(rendered), out=str(out), scenes=[0], steps=12,
                          **{**MINI, "batch": 2, "checkpoint_every": 4, "augment": 0.9, "augment_ramp": 8})
        if kill_at is None:
            train(cfg, show_progress=False, log_every=1)
        else:
            train_killed_at(cfg, kill_at, monkeypatch, log_every=1)
            train(replace(cfg, augment_ramp=0), resume=True, show_progress=False, log_every=1)
        with open(out / "log.csv") as f:
            rows = list(csv.DictReader(f))
        epochs = [int(row["epoch"]) for row in rows]
        assert [float(row["augment"]) for row in rows] == [dict(seen)[e] for e in epochs]
        return torch.load(out / "last.pt", weights_only=True)["model"], list(seen), epochs

    straight, strengths, epochs = run(tmp_path / "straight")
    starts = {e: epochs.index(e) for e in sorted(set(epochs))}  # the step each epoch began at (log_every 1)
    assert len(starts) >= 3, "too few epochs to show a ramp"
    assert strengths == [(e, ramped_strength(0.9, 8, s)) for e, s in starts.items()]
    assert strengths[0] == (0, 0.0) and strengths[-1][1] == 0.9
    kill_at = next(s for s in (8, 4) if s not in starts.values())  # a checkpoint inside an epoch
    resumed, again, _ = run(tmp_path / "resumed", kill_at=kill_at)
    begun = sum(s < kill_at for s in starts.values())
    assert again == strengths[:begun] + strengths[begun - 1:]  # the resumed epoch at its own strength again
    assert all(torch.equal(straight[k], resumed[k]) for k in straight)


def test_a_run_stopped_between_checkpoints_logs_each_step_once(rendered, tmp_path, monkeypatch):
    """Stopped at step 6 before its checkpoint, with last.pt from step 3: the resumed run logs
    steps 4 to 6 again, and log.csv keeps one row per step. Its seconds go on from the
    checkpoint's, so they rise step by step across the two sittings (each step made to take
    at least 0.1 s)."""
    import time

    from sogt.train import loop

    cfg = TrainConfig(data=str(rendered), out=str(tmp_path / "run"), steps=7,
                      **{**MINI, "batch": 2, "checkpoint_every": 3})
    save, total_loss = loop.save_checkpoint, loop.total_loss

    def slow_loss(*args):
        time.sleep(0.1)
        return total_loss(*args)

    monkeypatch.setattr(loop, "total_loss", slow_loss)

    def die_at_six(path, **state):
        if state["step"] == 6:
            raise KeyboardInterrupt
        save(path, **state)

    monkeypatch.setattr(loop, "save_checkpoint", die_at_six)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, show_progress=False, log_every=1)
    log = tmp_path / "run" / "log.csv"
    assert [int(r["step"]) for r in csv.DictReader(open(log))] == [1, 2, 3, 4, 5, 6]
    monkeypatch.setattr(loop, "save_checkpoint", save)
    checkpoint_seconds = torch.load(tmp_path / "run" / "last.pt", weights_only=True)["seconds"]
    train(cfg, resume=True, show_progress=False, log_every=1)
    rows = list(csv.DictReader(open(log)))
    assert [int(r["step"]) for r in rows] == list(range(1, 8))
    seconds = [float(r["seconds"]) for r in rows]
    assert all(b - a >= 0.1 for a, b in zip(seconds, seconds[1:])), seconds
    assert seconds[2] == pytest.approx(checkpoint_seconds, abs=0.05) and seconds[0] >= 0.1


def test_a_run_whose_loss_runs_away_stops_and_keeps_a_checkpoint_from_before(rendered, tmp_path, monkeypatch):
    """The loss made 1000x larger from step 9 on: with a 4-step guard the run stops at step
    11, and since last.pt (step 10) is inside the alarm's window, previous.pt (step 5) takes
    its place. Resumed with a lower --lr (and past L_cl's start, which the first call's first
    row was not), RAdam steps at the new lr from the first step on, and every log.csv column
    holds its own term."""
    from sogt.train import loop
    from sogt.train.divergence import DivergenceGuard

    class ShortGuard(DivergenceGuard):
        def __init__(self, window=4, *rest):
            super().__init__(window, *rest)

    total_loss, clip, radam_step, cfg = loop.total_loss, torch.nn.utils.clip_grad_norm_, torch.optim.RAdam.step, None

    def runaway_loss(out, batch, points, weights, progress, *rest):
        loss, terms = total_loss(out, batch, points, weights, progress, *rest)
        return (loss * 1000 if round(progress * cfg.steps) >= 9 else loss), terms

    monkeypatch.setattr(loop, "DivergenceGuard", ShortGuard)
    monkeypatch.setattr(loop, "total_loss", runaway_loss)
    run = tmp_path / "run"
    cfg = TrainConfig(data=str(rendered), out=str(run), steps=30, lr=1e-3, **{**MINI, "batch": 2, "checkpoint_every": 5})
    with pytest.raises(SogtError, match=r"ran away at step 11: .*last.pt is now step 5's checkpoint"):
        train(cfg, show_progress=False, log_every=1)
    state = torch.load(run / "last.pt", weights_only=True)
    assert state["step"] == 5 and not (run / "previous.pt").exists()
    assert len(state["guard"]["recent"]) == 4 and state["guard"]["window"] == 4

    seen = {"terms": [], "norm": [], "lr": []}

    def recorded_loss(*args):
        loss, terms = total_loss(*args)
        seen["terms"].append({"loss": loss.item(), **terms})
        return loss, terms

    def recorded_clip(params, max_norm):
        seen["norm"].append(float(clip(params, max_norm)))
        return torch.tensor(seen["norm"][-1])

    def recorded_step(opt, *args, **kwargs):
        seen["lr"].append(opt.param_groups[0]["lr"])
        return radam_step(opt, *args, **kwargs)

    monkeypatch.setattr(loop, "total_loss", recorded_loss)
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", recorded_clip)
    monkeypatch.setattr(torch.optim.RAdam, "step", recorded_step)
    cfg = TrainConfig(**{**cfg.__dict__, "steps": 12, "lr": 2e-4})
    report = train(cfg, resume=True, show_progress=False, log_every=1)
    assert report["steps"] == 12
    assert seen["lr"] == pytest.approx([2e-4 * loop.lr_factor(s, 12) for s in range(5, 12)], rel=1e-12)
    rows = list(csv.DictReader(open(run / "log.csv")))[-7:]  # steps 6..12 of the resumed run
    assert [int(r["step"]) for r in rows] == list(range(6, 13))
    assert all("cl2d" in terms for terms in seen["terms"])
    assert len(seen["terms"]) == len(seen["norm"]) == len(rows)
    for row, terms, norm in zip(rows, seen["terms"], seen["norm"]):
        assert {k: float(row[k]) for k in terms} == terms and float(row["grad_norm"]) == norm, row
    assert torch.load(run / "previous.pt", weights_only=True)["step"] == 10


def test_a_checkpoint_keeps_the_one_it_replaces_and_lands_when_that_fails(tmp_path, monkeypatch):
    """previous.pt is the replaced checkpoint, by hard link or, where links fail, by copy; when
    the copy fails too (a full disk) the new checkpoint still lands and previous.pt stays."""
    import errno
    import os
    import shutil

    from sogt.errors import SogtWarning
    from sogt.train.loop import checkpoint_step, save_checkpoint

    last, previous = tmp_path / "last.pt", tmp_path / "previous.pt"
    save_checkpoint(last, step=1)
    assert checkpoint_step(last) == 1 and not previous.exists()
    save_checkpoint(last, step=2)
    assert checkpoint_step(last) == 2 and checkpoint_step(previous) == 1

    def refuse(*args):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "link", refuse)
    save_checkpoint(last, step=3)  # the copy fallback
    assert checkpoint_step(last) == 3 and checkpoint_step(previous) == 2 and not previous.samefile(last)
    monkeypatch.setattr(shutil, "copyfile", refuse)
    with pytest.warns(SogtWarning, match="no space left.*previous.pt is left as it was"):
        save_checkpoint(last, step=4)
    assert checkpoint_step(last) == 4 and checkpoint_step(previous) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt", "previous.pt"]  # no temporaries


def test_log_csv_keeps_its_header_across_resumes(tmp_path):
    """A resumed run appends under the header it finds, whatever its first row holds; a log
    from before grad_norm was logged keeps its columns."""
    from sogt.train.loop import log_columns

    row = {"step": 1, "epoch": 0, "lr": 1e-3, "loss": 2.0, "xyz": 0.5, "q1": 0.1, "q_def": 3.0, "grad_norm": 4.0}
    fresh = log_columns(tmp_path / "log.csv", row)
    assert fresh == ["step", "epoch", "lr", "loss", "xyz", "q1", "q_def", "cl2d", "cl3d", "grad_norm"]
    old = "step,epoch,lr,loss,xyz,q1,q_def,cl2d,cl3d\n1,0,0.001,2.0,0.5,0.1,3.0,,\n"
    (tmp_path / "log.csv").write_text(old)
    assert log_columns(tmp_path / "log.csv", {**row, "cl2d": 1.0, "cl3d": 2.0}) == old.splitlines()[0].split(",")


def test_the_gradients_are_clipped_to_their_global_norm(rendered, tmp_path):
    """RAdam's first step moves the weights by lr x the gradient (its rectification is not on
    yet; centralisation only shortens it), so one step clipped at c moves them by at most
    lr * c in L2 over all parameters. log.csv's grad_norm is the norm before the clip."""
    from sogt.train.loop import net_config
    from sogt.train.model import SOPoseNet

    def one_step(clip):
        cfg = TrainConfig(data=str(rendered), out=str(tmp_path / f"clip{clip}"), scenes=[0], steps=1, lr=1e-2,
                          clip_grad=clip, **MINI)
        train(cfg, show_progress=False, log_every=1)
        state = torch.load(tmp_path / f"clip{clip}" / "last.pt", weights_only=True)
        torch.manual_seed(cfg.seed)  # the weights train() started from
        start = dict(SOPoseNet(net_config(cfg, len(state["obj_ids"]))).named_parameters())
        end = state["model"]
        moved = sum(float((end[n] - p.detach()).double().pow(2).sum()) for n, p in start.items()) ** 0.5
        (row,) = csv.DictReader(open(tmp_path / f"clip{clip}" / "log.csv"))
        return moved, float(row["grad_norm"])

    clipped, norm = one_step(1e-3)
    free, norm_free = one_step(0.0)
    assert norm == pytest.approx(norm_free, rel=1e-5) and norm > 0.1, (norm, norm_free)
    assert 0 < clipped <= 1e-2 * 1e-3 * (1 + 1e-4), clipped
    assert free > 100 * clipped, (free, clipped)


def test_amp_clips_the_unscaled_gradients(rendered, tmp_path):
    """Under AMP the clip and log.csv's grad_norm see the true gradients, not ones scaled by
    the loss scale (65536 at the start). float16 autocast runs on a CPU too, only slowly."""
    def first_norm(amp):
        out = tmp_path / f"amp{amp}"
        # Sigmoid heads: the linear ones' first float16 backward overflows at a scale of
        # 65536 on this tiny network, and GradScaler skips that step (inf norm, scale halved).
        net = {**MINI["net"], "dense_head": "sigmoid"}
        train(TrainConfig(data=str(rendered), out=str(out), scenes=[0], steps=1, amp=amp, **{**MINI, "net": net}),
              show_progress=False, log_every=1)
        (row,) = csv.DictReader(open(out / "log.csv"))
        return float(row["grad_norm"]), torch.load(out / "last.pt", weights_only=True)["scaler"]

    (norm_amp, scaler), (norm, no_scaler) = first_norm(True), first_norm(False)
    assert norm > 0.1 and norm_amp == pytest.approx(norm, rel=0.05), (norm_amp, norm)
    assert scaler["scale"] == 65536.0 and no_scaler == {}


def test_a_run_resumes_with_amp_switched_on_and_keeps_its_loss_scale(rendered, tmp_path):
    """A checkpoint saved without AMP (a CPU run) resumes with it (a GPU): before, its empty
    scaler state made the resume fail. The loss scale a checkpoint holds is the one resumed."""
    out = tmp_path / "run"

    def run(steps, amp):
        cfg = TrainConfig(data=str(rendered), out=str(out), scenes=[0], steps=steps, amp=amp,
                          **{**MINI, "checkpoint_every": 1})
        train(cfg, resume=steps > 1, show_progress=False)
        return torch.load(out / "last.pt", weights_only=True)

    assert run(1, amp=False)["scaler"] == {}
    state = run(2, amp=True)
    # A fresh scaler: 65536, or half of it where that first float16 step overflowed.
    assert state["step"] == 2 and state["scaler"]["scale"] in (65536.0, 32768.0)
    state["scaler"]["scale"] = 1024.0
    torch.save(state, out / "last.pt")
    assert run(3, amp=True)["scaler"]["scale"] in (1024.0, 512.0)  # 512: that step overflowed


def test_existing_run_needs_resume_and_matching_config(rendered, tmp_path):
    cfg = TrainConfig(data=str(rendered), out=str(tmp_path / "r"), scenes=[0], steps=1, **MINI)
    train(cfg, show_progress=False)
    with pytest.raises(SogtError, match="--resume"):
        train(cfg, show_progress=False)
    with pytest.raises(SogtError, match="another preset"):
        train(TrainConfig(**{**cfg.__dict__, "use_q": False}), resume=True, show_progress=False)


def test_a_run_folder_takes_one_process_at_a_time(rendered, tmp_path):
    """While a process trains in a run folder, a second `sogt train` there (fresh or --resume)
    stops with one line naming it, before it writes anything; once the first lets go, the
    resume goes on, and no lock is left behind."""
    from sogt import locks
    from sogt.train.loop import RUN_LOCK

    busy = r"another `sogt train` \(pid \d+\) is running in"
    run, starting = tmp_path / "r", tmp_path / "starting"  # starting: no checkpoint yet
    cfg = TrainConfig(data=str(rendered), out=str(run), scenes=[0], steps=1, **MINI)
    train(cfg, show_progress=False)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    starting.mkdir()
    with locks.hold(run / RUN_LOCK, "held by the test"), locks.hold(starting / RUN_LOCK, "held by the test"):
        with pytest.raises(SogtError, match=busy):
            train(TrainConfig(**{**cfg.__dict__, "steps": 2}), resume=True, show_progress=False)
        with pytest.raises(SogtError, match=busy):
            train(TrainConfig(**{**cfg.__dict__, "out": str(starting)}), show_progress=False)
        assert {p.name: p.read_bytes() for p in run.iterdir() if p.name != RUN_LOCK} == before
        assert [p.name for p in starting.iterdir()] == [RUN_LOCK]
    assert train(TrainConfig(**{**cfg.__dict__, "steps": 2}), resume=True, show_progress=False)["steps"] == 2
    assert not (run / RUN_LOCK).exists()


def test_trains_from_webdataset_shards(rendered, tmp_path):
    """--data DIR/wds finds the shards and ../models, and yields exactly the scene folders'
    instances; a short run on it trains."""
    from sogt.train.dataset import ShardDataset
    from sogt.train.loop import make_dataset
    from sogt.train.sample import SampleConfig

    cfg_s = SampleConfig(96, 24, False)
    table_s, shards = make_dataset(TrainConfig(data=str(rendered / "wds"), out=""), cfg_s, 16)
    table_f, folders = make_dataset(TrainConfig(data=str(rendered), out=""), cfg_s, 16)
    assert isinstance(shards, ShardDataset) and table_s.obj_ids == table_f.obj_ids
    ids = lambda items: sorted(tuple(s["ids"]) for item in items for s in item)  # noqa: E731
    assert ids(shards) == ids(folders[i] for i in range(len(folders)))
    mini = {**MINI, "batch": 4, "workers": 2}
    report = train(TrainConfig(data=str(rendered / "wds"), out=str(tmp_path / "s"), steps=2, **mini), show_progress=False)
    assert report["steps"] == 2 and torch.load(tmp_path / "s" / "last.pt", weights_only=False)["step"] == 2


def run_cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *map(str, args)], capture_output=True, text=True)


@pytest.mark.slow
def test_render_train_eval_end_to_end(tmp_path):
    data = tmp_path / "data"
    r = run_cli("render", "--objects", "demo", "--obj-ids", "1,2", "--n", "4", "--out", data, "--spp", "2",
                "--images-per-scene", "2")
    assert r.returncode == 0, r.stderr
    run = tmp_path / "run"
    r = run_cli("train", "--data", data, "--out", run, "--preset", "cpu-mini", "--batch", "4", "--steps", "6",
                "--workers", "2", "--scenes", "0", "--checkpoint-every", "3")
    assert r.returncode == 0, r.stderr
    assert len(list(csv.DictReader(open(run / "log.csv")))) >= 1
    out = tmp_path / "scores.json"
    r = run_cli("eval", "--checkpoint", run / "last.pt", "--data", data, "--split", "train_pbr", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "from the GT visible boxes with 10% noise (seed 0;" in r.stdout  # what was scored
    scores = json.loads(out.read_text())
    keys = {"ADD(-S)_0.02d", "ADD(-S)_0.05d", "ADD(-S)_0.1d", "2deg2cm", "5deg5cm", "AUC_ADD-S", "AUC_ADD(-S)",
            "AR_VSD", "AR_MSSD", "AR_MSPD", "AR"}
    assert keys <= set(scores["overall"]) and set(scores["per_object"]) <= {"1", "2"}
    assert all(0.0 <= scores["overall"][k] <= 1.0 for k in keys)
    # The CSV it wrote scores the same through --results.
    r2 = run_cli("eval", "--results", run / "results_train_pbr.csv", "--data", data, "--split", "train_pbr",
                 "--out", tmp_path / "again.json")
    assert r2.returncode == 0, r2.stderr
    assert json.loads((tmp_path / "again.json").read_text())["overall"] == pytest.approx(scores["overall"], nan_ok=True)


def test_cli_errors_exit_2(tmp_path, rendered):
    r = run_cli("eval", "--checkpoint", tmp_path / "none.pt", "--data", rendered, "--split", "train_pbr")
    assert r.returncode == 2 and "checkpoint not found" in r.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n0,0,1,1.0,1 0 0,0 0 0,-1\n")
    r = run_cli("eval", "--results", bad, "--data", rendered, "--split", "train_pbr")
    assert r.returncode == 2 and "bad.csv:2 R: expected a list of length >= 9" in r.stderr
    r = run_cli("train", "--data", tmp_path / "nothing", "--out", tmp_path / "run")
    assert r.returncode == 2 and r.stderr.startswith("error:")


@pytest.mark.slow
def test_ddp_under_torchrun_on_cpu(rendered, tmp_path):
    """Two Gloo ranks train together; rank 0 alone writes the log and the checkpoint."""
    run = tmp_path / "ddp"
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        str(ROOT / "cli.py"), "train", "--data", str(rendered), "--out", str(run), "--preset",
                        "cpu-mini", "--batch", "4", "--steps", "3", "--workers", "0", "--device", "cpu"],
                       capture_output=True, text=True, env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-2000:]
    state = torch.load(run / "last.pt", weights_only=False)
    assert state["step"] == 3
    rows = list(csv.DictReader(open(run / "log.csv")))
    assert len(rows) == 1  # step 3 (every 10, and the last)
    # log.csv's loss is the mean over the ranks, the value the divergence guard watched
    assert float(rows[0]["loss"]) == pytest.approx(state["guard"]["recent"][-1], rel=1e-6)


def test_tensorboard_reads_the_runs_events(rendered, tmp_path):
    """The event files beside log.csv open in TensorBoard's own reader and hold log.csv's rows;
    a resume from step 2 drops what the first run logged after it."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    cfg = TrainConfig(data=str(rendered), out=str(run), scenes=[0], steps=3, **{**MINI, "checkpoint_every": 2})
    train(cfg, show_progress=False, log_every=1)
    (run / "previous.pt").replace(run / "last.pt")  # as if killed after logging step 3, before its checkpoint
    train(TrainConfig(**{**cfg.__dict__, "steps": 4}), resume=True, show_progress=False, log_every=1)
    rows = list(csv.DictReader(open(run / "log.csv")))
    events = EventAccumulator(str(run))
    events.Reload()
    tags = events.Tags()["scalars"]
    assert {"loss/loss", "optim/lr", "optim/grad_norm", "optim/augment"} <= set(tags)
    assert {f"loss/{k}" for k in rows[0] if k not in (*NOT_SCALARS, *OPTIM_SCALARS) and rows[0][k]} <= set(tags)
    loss = events.Scalars("loss/loss")
    assert [e.step for e in loss] == [int(r["step"]) for r in rows] == [1, 2, 3, 4]
    assert [e.value for e in loss] == pytest.approx([float(r["loss"]) for r in rows], rel=1e-6)


def test_val_scenes_are_held_out_scored_and_the_best_kept(rendered, tmp_path, capsys):
    """--val-scenes 1: scene 1 is never trained on, is scored at each checkpoint (TensorBoard's
    val/ tags, the same numbers as `sogt eval` of that checkpoint), and best.pt is the best."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from sogt.cli import main
    from sogt.train.loop import training_scenes

    assert training_scenes(TrainConfig(data=str(rendered), out="x", val_scenes=[1])) == [0]
    with pytest.raises(SogtError, match="share scene 1"):
        training_scenes(TrainConfig(data=str(rendered), out="x", scenes=[0, 1], val_scenes=[1]))
    run = tmp_path / "run"
    args = ["train", "--data", str(rendered), "--out", str(run), "--preset", "cpu-mini", "--steps", "4",
            "--batch", "4", "--workers", "0", "--checkpoint-every", "2", "--val-scenes", "1", "--lr", "1e-2"]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "best held-out ADD(-S) 0.1d" in out and str(run / "best.pt") in out
    events = EventAccumulator(str(run))
    events.Reload()
    rot = {e.step: e.value for e in events.Scalars("val/median_re_deg")}
    add = {e.step: e.value for e in events.Scalars("val/ADD(-S)_0.1d")}
    assert sorted(rot) == sorted(add) == [2, 4]
    state = torch.load(run / "last.pt", weights_only=True)
    best = state["best"]
    assert best["step"] == max(add, key=lambda s: (add[s], -rot[s]))
    assert torch.load(run / "best.pt", weights_only=True)["step"] == best["step"]
    # The logged score is what `sogt eval` gives the checkpoint of that step.
    from sogt.eval.predict import predict
    from sogt.eval.score import score_results

    scores = score_results(predict(run / "last.pt", rendered, "train_pbr", scenes=[1], show_progress=False),
                           rendered, "train_pbr", use_vsd=False, scenes=[1])["overall"]
    assert scores["median_re_deg"] == pytest.approx(rot[4], rel=1e-5)


def test_a_held_out_score_that_fails_keeps_the_steps_before_it(rendered, tmp_path):
    """The scorer failing at step 4 (of checkpoints every 2): the error goes up, and last.pt
    holds step 4, not step 2 (a long run lost 1,845 steps so, to an import error in its scorer)."""
    calls = []

    def scorer(net, obj_ids):
        calls.append(1)
        if len(calls) == 2:
            raise OSError("the held-out scene went away")
        return {"ADD(-S)_0.1d": 0.0, "median_re_deg": 90.0}

    cfg = TrainConfig(data=str(rendered), out=str(tmp_path / "run"), scenes=[0], steps=6,
                      **{**MINI, "batch": 2, "checkpoint_every": 2})
    with pytest.raises(OSError, match="went away"):
        train(cfg, show_progress=False, held_out=scorer)
    assert torch.load(tmp_path / "run" / "last.pt", weights_only=True)["step"] == 4


def test_each_preset_fills_in_its_own_defaults():
    """Options left out take the preset's TRAIN_DEFAULTS; cpu-mini's augmentation grows with
    the run's length up to full strength; what is given is kept."""
    from sogt.train.defaults import TRAIN_DEFAULTS

    mini = TrainConfig(data="d", out="o", preset="cpu-mini", steps=1500)
    assert (mini.lr, mini.batch) == (TRAIN_DEFAULTS["cpu-mini"].lr, TRAIN_DEFAULTS["cpu-mini"].batch) == (1e-2, 16)
    assert mini.augment == 1500 / 40000
    long = TrainConfig(data="d", out="o", preset="cpu-mini", steps=80000)
    assert (long.augment, long.lr) == (1.0, 2e-3)  # gate 3 diverged at 1e-2 past ~7,300 steps
    assert TrainConfig(data="d", out="o", preset="cpu-mini", steps=5000).lr == 2e-3
    full = TrainConfig(data="d", out="o", steps=1500)
    assert (full.lr, full.batch, full.augment) == (1e-4, 24, 1.0)
    given = TrainConfig(data="d", out="o", preset="cpu-mini", lr=3e-3, batch=4, augment=False)
    assert (given.lr, given.batch, given.augment) == (3e-3, 4, 0.0)
    # DZI's jitter: at least the floor by default, the augmentation's when that is given.
    assert (mini.jitter, long.jitter, full.jitter) == (0.4, 1.0, 1.0)
    assert given.jitter == 0.0
    assert TrainConfig(data="d", out="o", preset="cpu-mini", augment=0.1, jitter=0.3).jitter == 0.3
    with pytest.raises(SogtError, match="--jitter must be a strength from 0 to 1"):
        TrainConfig(data="d", out="o", jitter=1.5).check()
    with pytest.raises(SogtError, match="--loss-mask"):
        TrainConfig(data="d", out="o", loss_mask="eroded").check()


def test_dz_follows_the_run_length_unless_net_names_it():
    """δz at out_res from cpu-mini's site_out_res_from (5,000 steps) on, SITE_RES below."""
    from dataclasses import replace

    from sogt.train.loop import net_config

    short = TrainConfig(data="d", out="o", steps=4999, **MINI)
    out_res = net_config(short, 1).out_res
    assert net_config(short, 1).site_res == 64 and out_res != 64
    assert net_config(replace(short, steps=5000), 1).site_res == out_res
    assert net_config(replace(short, steps=5000, net={**MINI["net"], "site_res": 64}), 1).site_res == 64


def test_a_resumed_run_keeps_what_it_was_trained_with(rendered, tmp_path, monkeypatch):
    """A resume builds its config from the call, with today's defaults, so what the call cannot
    say must come from the checkpoint: the erosion and mask term (no CLI option), sigmoid heads
    (runs from before linear heads became the default) and the δz res, which a new --steps
    could switch (here at 3 steps instead of 5,000). A checkpoint from before erosion and
    mask_loss existed goes on with the behaviour of then (output erosion, BCE)."""
    from dataclasses import replace

    from sogt.train import defaults
    from sogt.train.loop import RUN_CHOICES, read_checkpoint

    assert TrainConfig(data="d", out="o").erosion != RUN_CHOICES["erosion"]  # else this test shows nothing
    monkeypatch.setitem(defaults.TRAIN_DEFAULTS, "cpu-mini", replace(defaults.TRAIN_DEFAULTS["cpu-mini"], site_out_res_from=3))
    run = tmp_path / "run"
    train(TrainConfig(data=str(rendered), out=str(run), scenes=[0], steps=2, erosion="output", mask_loss="bce",
                      **{**MINI, "net": {**MINI["net"], "dense_head": "sigmoid"}}), show_progress=False)
    train(TrainConfig(data=str(rendered), out=str(run), scenes=[0], steps=3, **MINI), resume=True, show_progress=False)
    state = read_checkpoint(run / "last.pt")
    assert state["step"] == 3 and (state["config"]["erosion"], state["config"]["mask_loss"]) == ("output", "bce")
    assert (state["net_config"].dense_head, state["net_config"].site_res) == ("sigmoid", 64)
    assert json.loads((run / "config.json").read_text())["erosion"] == "output"
    # A fresh run of the same call gets today's defaults.
    fresh = tmp_path / "fresh"
    train(TrainConfig(data=str(rendered), out=str(fresh), scenes=[0], steps=3, **MINI), show_progress=False)
    state = read_checkpoint(fresh / "last.pt")
    assert (state["net_config"].dense_head, state["net_config"].site_res) == ("linear", state["net_config"].out_res)
    assert (state["config"]["erosion"], state["config"]["mask_loss"]) == ("image", "l1")
    # An older checkpoint, whose config lacks erosion and mask_loss.
    raw = torch.load(fresh / "last.pt", weights_only=True)
    for name in RUN_CHOICES:
        del raw["config"][name]
    torch.save(raw, fresh / "last.pt")
    train(TrainConfig(data=str(rendered), out=str(fresh), scenes=[0], steps=4, **MINI), resume=True, show_progress=False)
    assert {k: read_checkpoint(fresh / "last.pt")["config"][k] for k in RUN_CHOICES} == RUN_CHOICES
