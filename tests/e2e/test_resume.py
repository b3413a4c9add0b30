"""Kill -9 at injected points, then --resume: the bytes of an uninterrupted run. And runs
that would mix two datasets in one folder are refused while the first one lives.

A kill point is a file-system change (os.replace, link, rename, unlink, rmdir): the run is
killed just before its k-th one. Drops render in the run's own process here, so the order
of the changes, and so each point, is the same in every run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import FAST, ROOT, TESTS, digest
from killpoints import count_changes

# One scene folder of two drops, so that the merge joins several fragments.
SETTINGS = dict(n=4, seed=3, fmt="both", layout="both", show_progress=False, recipe_overrides=FAST,
                images_per_scene=4)
# Runs run_render(**json argv[1]) in one process, killed before file-system change argv[2]
# (0: never); writes the list of changes to argv[3]. With finish=false, scenes are not merged.
DRIVER = r"""
import json, sys
sys.path.insert(0, %r)
from killpoints import count_changes
import sogt.jobs.render as job

settings, kill_at, log = json.loads(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
job.DROPS_PER_PROCESS = None
if not settings.pop("finish", True):
    job._finish_scene = lambda *args: None
changes = count_changes(kill_at)
job.run_render(**settings)
json.dump(changes, open(log, "w"))
""" % (str(TESTS),)


def drive(out, kill_at: int = 0, finish: bool = True, resume: bool = False, **extra) -> list:
    """Run the driver in a new process; the file-system changes it made (empty when killed)."""
    settings = {**SETTINGS, **extra, "out": str(out), "resume": resume, "finish": finish}
    log = out.parent / f"{out.name}.changes.json"
    log.unlink(missing_ok=True)
    proc = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(settings), str(kill_at), str(log)],
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True)
    if kill_at:
        assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
        return []
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(log.read_text())


def resume_here(out) -> None:
    from sogt.jobs.render import run_render

    run_render(out, resume=True, **SETTINGS)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An uninterrupted run, and the same run stopped after its last drop, before any merge."""
    root = tmp_path_factory.mktemp("kill")
    changes = drive(root / "whole")
    drive(root / "unmerged", finish=False)
    return root, changes


def test_the_driver_sees_every_kind_of_change(runs):
    root, changes = runs
    kinds = {name for name, _ in changes}
    assert {"replace", "link", "rename", "unlink", "rmdir"} <= kinds, kinds
    assert any(".parts/0001.json" in p for _, p in changes), "scenes must merge several fragments"


def test_a_kill_before_any_change_of_the_merges_then_resume_gives_the_same_bytes(runs, tmp_path):
    """Every point of finishing the scenes: the JSON files, the shard, retiring .parts."""
    root, _ = runs
    whole = digest(root / "whole")
    # The changes a resume of the unmerged run makes: it only merges and shards.
    probe = tmp_path / "probe"
    _copy(root / "unmerged", probe)
    changes = _fork_and_count(probe, kill_at=0)
    assert digest(probe) == whole
    merge_points = [k for k, (name, path) in enumerate(changes, 1)
                    if "scene_" in path or "shard-" in path or ".parts" in path]
    finished = {Path(changes[k - 1][1]).name for k in merge_points}
    assert {"scene_gt.json", "scene_camera.json", "scene_gt_info.json", "scene_gt_coco.json", "shard-000000.tar",
            ".parts.merged"} <= finished, changes
    for k in range(merge_points[0], len(changes) + 1):
        trial = tmp_path / f"k{k}"
        _copy(root / "unmerged", trial)
        _fork_and_count(trial, kill_at=k)
        resume_here(trial)
        assert digest(trial) == whole, f"killed before change {k}: {changes[k - 1]}"


def test_resuming_a_finished_run_renders_nothing_and_says_all_is_done(runs, tmp_path):
    root, _ = runs
    _copy(root / "whole", tmp_path / "copy")
    from sogt.jobs.render import run_render

    report = run_render(tmp_path / "copy", resume=True, **SETTINGS)
    assert report.images == 0 and report.skipped_drops == 2, report
    assert digest(tmp_path / "copy") == digest(root / "whole")


def test_a_kill_inside_a_drop_then_resume_gives_the_same_bytes(runs, tmp_path):
    """Between the files of an image of the second drop, and just before its fragment."""
    root, changes = runs
    whole = digest(root / "whole")
    paths = [p for _, p in changes]
    mid_masks = next(k for k, p in enumerate(paths, 1) if "/mask_visib/000002_" in p)
    fragment = next(k for k, p in enumerate(paths, 1) if p.endswith(".parts/0001.json"))
    for k in (mid_masks, fragment):
        trial = tmp_path / f"k{k}"
        drive(trial, kill_at=k)
        assert (trial / "train_pbr" / "000000" / ".parts" / "0000.json").exists()
        assert not (trial / "train_pbr" / "000000" / "scene_gt.json").exists()
        drive(trial, resume=True)
        assert digest(trial) == whole, f"killed before change {k}: {changes[k - 1]}"


def _copy(src, dst) -> None:
    import shutil

    shutil.copytree(src, dst, symlinks=True)


def _fork_and_count(out, kill_at: int) -> list:
    """Resume `out` in a forked child killed before its kill_at-th change (0: never); returns
    the changes of an unkilled child."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.close(read_end)
            changes = count_changes(kill_at)
            resume_here(out)
            with os.fdopen(write_end, "w") as pipe:
                json.dump(changes, pipe)
            code = 0
        finally:
            os._exit(code)
    os.close(write_end)
    with os.fdopen(read_end) as pipe:
        text = pipe.read()
    _, status = os.waitpid(pid, 0)
    if kill_at:
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, status
        return []
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status
    return json.loads(text)


def test_a_second_run_into_the_same_output_fails_at_once_while_the_first_lives(tmp_path, capsys):
    from sogt.bop import paths
    from sogt.cli import main
    from sogt.locks import holder

    out = tmp_path / "out"
    base = ["render", "--out", str(out), "--n", "100", "--spp", "1", "--images-per-scene", "25"]
    first = subprocess.Popen([sys.executable, str(ROOT / "cli.py"), *base, "--seed", "1", "--shard", "0/2"],
                             env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        lock = out / paths.render_lock(0, 2)
        deadline = time.time() + 120
        while time.time() < deadline and not (holder(lock) and (out / paths.RENDER_MANIFEST).exists()):
            time.sleep(0.05)
        assert holder(lock) == str(first.pid)
        for args, pattern in ((["--seed", "1", "--shard", "0/2"], f"another `sogt render` (pid {first.pid}) is writing shard 0/2"),
                              (["--seed", "1", "--shard", "0/2", "--resume"], f"(pid {first.pid})"),
                              (["--seed", "2", "--shard", "1/2"], "other settings: seed: 1 there, 2 now"),
                              (["--seed", "1"], f"shard 0/2 of another `sogt render` (pid {first.pid}) is writing")):
            started = time.time()
            with pytest.raises(SystemExit) as exc:
                main(base + args)
            err = capsys.readouterr().err.strip()
            assert exc.value.code == 2 and len(err.splitlines()) == 1, err
            assert pattern in err, err
            assert time.time() - started < 30, "it must fail at once, not wait"
        assert first.poll() is None, "the first run goes on"
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
    # Once it and its workers are dead (the kernel may take a moment), its lock is free again.
    deadline = time.time() + 30
    while time.time() < deadline and holder(out / paths.render_lock(0, 2)) is not None:
        time.sleep(0.1)
    assert holder(out / paths.render_lock(0, 2)) is None


def test_two_shards_started_together_into_one_folder_make_one_run(rendered, tmp_path):
    """Shards 0/2 and 1/2 of one run, started at the same moment into the same --out, both
    finish and leave the bytes of a single run (they share models/, camera.json, the manifest
    and key_to_shard.json, and neither clears the other's temporaries)."""
    out = tmp_path / "shared"
    code = ("import sys; from sogt.jobs.render import run_render; "
            f"run_render(sys.argv[1], n=4, seed=3, fmt='both', layout='both', show_progress=False, "
            f"recipe_overrides={FAST!r}, images_per_scene=2, shard=(int(sys.argv[2]), 2))")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    runs = [subprocess.Popen([sys.executable, "-c", code, str(out), str(k)], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True) for k in (0, 1)]
    for run in runs:
        _, err = run.communicate(timeout=600)
        assert run.returncode == 0, err[-2000:]
    assert digest(out) == digest(rendered)
