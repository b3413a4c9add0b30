"""`sogt targets` end to end on small BOP datasets, in both layouts."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from sogt.bop.scenewise import SceneReader
from sogt.bop.paths import q0_pkl_path, target_exr_path, xyz_pkl_path
from sogt.bop.sopose import read_pickle
from sogt.bop.targets_exr import read_target_exr
from sogt.catalog import load_object_set
from sogt.errors import SogtError
from sogt.jobs.check import run_check
from sogt.jobs.targets import run_targets
from sogt.testing import make_bop_dataset


def tree_digest(root: Path, parts=("targets", "xyz_crop", "Q0")) -> dict:
    out = {}
    for path in sorted(root.rglob("*")):
        if path.is_file() and any(p in path.parts for p in parts):
            out[str(path.relative_to(root))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def demo_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo_ds")
    return make_bop_dataset(root, load_object_set("demo"), n_scenes=2, n_images=3, per_image=6, seed=7)


@pytest.fixture(scope="module")
def both_run(demo_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("both") / "ds"
    shutil.copytree(demo_dataset, root)
    report = run_targets(root, "train_pbr", layout="both", show_progress=False)
    return root, report


def test_both_layouts_agree_and_follow_sopose_conventions(both_run):
    root, report = both_run
    assert report.images == 6 and report.instances > 20
    assert report.visibility == "mask_visib files" and not report.low_iou
    split = root / "train_pbr"
    for scene_dir in sorted(p for p in split.iterdir() if p.name.isdigit()):
        scene = SceneReader(scene_dir)
        for im_id in scene.im_ids:
            for ins in scene.frame(im_id).instances:
                exr_path = target_exr_path(scene_dir, im_id, ins.gt_id)
                if not exr_path.exists():
                    assert not scene.mask(im_id, ins.gt_id, "mask").any()
                    continue
                tg = read_target_exr(exr_path)
                xyz = read_pickle(xyz_pkl_path(split, scene.scene_id, im_id, ins.gt_id))
                q0 = read_pickle(q0_pkl_path(split, scene.scene_id, im_id, ins.gt_id))
                x1, y1, x2, y2 = tg.xyxy
                assert xyz["xyxy"] == q0["xyxy"] == tg.xyxy
                # Inclusive window, as the loaders paste crop into full[y1:y2+1, x1:x2+1].
                assert xyz["xyz_crop"].shape == (y2 - y1 + 1, x2 - x1 + 1, 3)
                assert xyz["xyz_crop"].dtype == np.float16 and q0["occ_crop"].shape[-1] == 6
                full = scene.mask(im_id, ins.gt_id, "mask")
                visib = scene.mask(im_id, ins.gt_id, "mask_visib")
                # The crop is the full mask's box and both masks match the dataset's.
                ys, xs = np.nonzero(full)
                assert [xs.min(), ys.min(), xs.max(), ys.max()] == tg.xyxy
                assert np.array_equal(tg.mask_full, full[y1:y2 + 1, x1:x2 + 1])
                assert np.array_equal(tg.mask_visib, visib[y1:y2 + 1, x1:x2 + 1])
                # Pickles are in metres.
                p_m = xyz["xyz_crop"].astype(np.float64)
                assert np.abs(p_m * 1000 - tg.p0)[tg.mask_full].max() < 0.1
                # Q0 only at visible pixels and valid planes, zero elsewhere.
                keep = np.repeat(tg.valid & tg.mask_visib[..., None], 2, axis=-1)
                occ = q0["occ_crop"]
                assert np.all(occ[~keep] == 0)
                assert np.allclose(occ[keep] * 1000, tg.q6[keep], atol=1e-3)
                assert keep.any() or not tg.mask_visib.any()


def test_check_accepts_the_targets(both_run):
    root, _ = both_run
    report = run_check(root, "train_pbr", show_progress=False)
    assert report.ok, report.summary()
    assert report.targets > 20 and min(report.iou) == 1.0


def test_check_catches_a_corrupted_target(both_run, tmp_path):
    import OpenEXR

    root = tmp_path / "ds"
    shutil.copytree(both_run[0], root)
    path = next((root / "train_pbr" / "000000" / "targets").glob("*.exr"))
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        header = dict(exr.header())
        ch = {k: np.array(v.pixels) for k, v in exr.channels().items()}
    ch["Qx.y"] = ch["Qx.y"] + np.float32(7.0) * (ch["valid.x"] > 0)
    with OpenEXR.File(header, ch) as exr:
        exr.write(str(path))
    report = run_check(root, "train_pbr", show_progress=False)
    assert not report.ok
    assert any("off the camera ray" in e for e in report.errors)


def test_workers_do_not_change_the_bytes(demo_dataset, both_run, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    run_targets(root, "train_pbr", layout="both", workers=2, show_progress=False)
    assert tree_digest(root) == tree_digest(both_run[0])


def test_without_masks_visibility_is_the_first_hit(demo_dataset, both_run, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    for d in root.glob("train_pbr/*/mask*"):
        shutil.rmtree(d)
    report = run_targets(root, "train_pbr", layout="sogt", show_progress=False)
    assert report.visibility.startswith("first hit")
    # The fixture's masks are exact first hits, so the targets are the same.
    for path in sorted(root.glob("train_pbr/*/targets/*.exr")):
        a = read_target_exr(path)
        b = read_target_exr(both_run[0] / path.relative_to(root))
        assert np.array_equal(a.mask_visib, b.mask_visib) and np.array_equal(a.p0, b.p0)


def test_wrong_pose_is_reported_as_silhouette_disagreement(demo_dataset, tmp_path):
    import json

    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    gt_path = root / "train_pbr" / "000000" / "scene_gt.json"
    gt = json.loads(gt_path.read_text())
    gt["0"][0]["cam_t_m2c"][0] += 40.0
    gt_path.write_text(json.dumps(gt))
    report = run_targets(root, "train_pbr", layout="sogt", show_progress=False)
    assert any(e["im_id"] == 0 and e["gt_id"] == 0 for e in report.low_iou)
    assert not run_check(root, "train_pbr", show_progress=False).ok


def _move(root, im_id, gt_id, change) -> None:
    import json

    gt_path = root / "train_pbr" / "000000" / "scene_gt.json"
    gt = json.loads(gt_path.read_text())
    change(gt[str(im_id)][gt_id])
    gt_path.write_text(json.dumps(gt))


@pytest.mark.parametrize("where", ["behind the camera", "out of view", "beside its mask"])
def test_a_pose_that_contradicts_the_mask_is_an_error_and_leaves_no_target(demo_dataset, tmp_path, capsys, where):
    """The dataset's mask_visib says the instance is visible; its pose says it is not."""
    from sogt.cli import main

    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    run_targets(root, "train_pbr", layout="both", show_progress=False)
    stale = [p for p in (target_exr_path(root / "train_pbr" / "000000", 1, 2),
                         xyz_pkl_path(root / "train_pbr", 0, 1, 2), q0_pkl_path(root / "train_pbr", 0, 1, 2))]
    assert all(p.exists() for p in stale)
    shift = {"behind the camera": lambda g: g.__setitem__("cam_t_m2c", [x * -1 for x in g["cam_t_m2c"]]),
             "out of view": lambda g: g["cam_t_m2c"].__setitem__(0, g["cam_t_m2c"][0] + 5000.0),
             "beside its mask": lambda g: g["cam_t_m2c"].__setitem__(1, g["cam_t_m2c"][1] + 300.0)}[where]
    _move(root, 1, 2, shift)
    with pytest.raises(SystemExit) as exc:
        main(["targets", str(root), "--layout", "both"])
    err = capsys.readouterr().err
    assert exc.value.code == 1
    assert "error: 1 instances got no target" in err and "scene 0 image 1 gt 2" in err, err
    report = json.loads((root / "train_pbr" / "targets_report.json").read_text())
    assert [(e["im_id"], e["gt_id"]) for e in report["errors"]] == [(1, 2)]
    assert "mask_visib" in report["errors"][0]["problem"]
    assert not any(p.exists() for p in stale), "the stale targets of the earlier run must go"


def test_resume_keeps_the_earlier_report_and_does_not_redo_empty_instances(demo_dataset, tmp_path):
    """Low-IoU entries of images a --resume skips stay in the report; an instance with no
    pixel in the image (nor in its mask) is recorded once and its image is not redone."""
    import imageio.v3 as iio

    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    _move(root, 0, 0, lambda g: g["cam_t_m2c"].__setitem__(0, g["cam_t_m2c"][0] + 40.0))  # low IoU
    _move(root, 2, 1, lambda g: g["cam_t_m2c"].__setitem__(0, g["cam_t_m2c"][0] + 5000.0))  # out of view
    scene = root / "train_pbr" / "000000"
    for kind in ("mask", "mask_visib"):  # ... and its masks agree
        iio.imwrite(scene / kind / "000002_000001.png", np.zeros((480, 640), np.uint8))
    first = run_targets(root, "train_pbr", layout="sogt", show_progress=False, silhouette_every=1)
    assert [(e["im_id"], e["gt_id"]) for e in first.low_iou] == [(0, 0)]
    assert [(e["im_id"], e["gt_id"]) for e in first.no_pixels] == [(2, 1)] and not first.errors
    target_exr_path(scene, 1, 0).unlink()  # image 1 must be redone, images 0 and 2 not
    again = run_targets(root, "train_pbr", layout="sogt", show_progress=False, silhouette_every=1, resume=True)
    assert again.images == 1 and again.skipped == 5
    assert [(e["im_id"], e["gt_id"]) for e in again.low_iou] == [(0, 0)]
    assert [(e["im_id"], e["gt_id"]) for e in again.no_pixels] == [(2, 1)]
    report = json.loads((root / "train_pbr" / "targets_report.json").read_text())
    assert report["low_iou"] == first.as_dict()["low_iou"] and report["no_pixels"] == first.as_dict()["no_pixels"]
    # A kill after image 0's files but before the report's next rewrite: the report does not
    # hold image 0, so --resume does it again and its entry comes back.
    path = root / "train_pbr" / "targets_report.json"
    report["done"]["0"].remove(0)
    report["low_iou"] = []
    path.write_text(json.dumps(report))
    third = run_targets(root, "train_pbr", layout="sogt", show_progress=False, silhouette_every=1, resume=True)
    assert third.images == 1 and [(e["im_id"], e["gt_id"]) for e in third.low_iou] == [(0, 0)]
    # --max-images stops early; what earlier runs found for the images after it stays.
    fourth = run_targets(root, "train_pbr", layout="sogt", show_progress=False, resume=True, max_images=1)
    assert fourth.images == 0 and fourth.as_dict()["no_pixels"] == first.as_dict()["no_pixels"]
    assert fourth.as_dict()["low_iou"] == first.as_dict()["low_iou"]


def test_a_mask_broken_past_its_header_is_an_error_and_the_run_goes_on(demo_dataset, tmp_path, capsys):
    from sogt.cli import main

    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    mask = root / "train_pbr" / "000000" / "mask_visib" / "000001_000000.png"
    data = mask.read_bytes()
    mask.write_bytes(data[:33] + b"\0" * (len(data) - 33))  # the header survives, the pixels do not
    with pytest.raises(SystemExit) as exc:
        main(["targets", str(root)])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert f"a mask of their image cannot be read (first: cannot read mask {mask})" in err and "pose" not in err
    report = json.loads((root / "train_pbr" / "targets_report.json").read_text())
    assert {e["im_id"] for e in report["errors"]} == {1}
    problems = {e["gt_id"]: e["problem"] for e in report["errors"]}
    assert problems.pop(0) == f"unreadable: cannot read mask {mask}"
    assert set(problems.values()) == {"unreadable: another mask of its image, 000001_000000.png"}
    assert report["images"] == 6 and report["instances"] > 20


def test_a_split_whose_scenes_disagree_on_having_masks_is_refused(demo_dataset, tmp_path):
    """One scene without mask_visib/ (an unfinished extraction): the other scenes' visibility
    must not silently fall back to the first hit, which misses the distractors' occlusion."""
    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    scenes = sorted(p for p in (root / "train_pbr").iterdir() if p.is_dir())
    assert len(scenes) >= 2
    shutil.rmtree(scenes[-1] / "mask_visib")
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    with pytest.raises(SogtError, match=f"scene {scenes[-1]} has no mask_visib/ but {len(scenes) - 1} other"):
        run_targets(root, "train_pbr", show_progress=False)
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before


def test_shards_hold_the_folders_and_train_as_they_do(demo_dataset, tmp_path):
    """--format wds: a shard per scene whose members are the folder's files (targets, colour,
    depth byte for byte; JSON entry for entry), key_to_shard.json naming every image, and the
    trainer's samples from the shards equal to those from the folders."""
    pytest.importorskip("torch")
    from sogt.bop import records
    from sogt.bop.wds import read_shard
    from sogt.train.dataset import ObjectTable, SceneDataset, ShardDataset
    from sogt.train.sample import SampleConfig

    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    report = run_targets(root, "train_pbr", workers=2, fmt="wds", show_progress=False)
    split, wds = root / "train_pbr", root / "wds"
    shards = sorted(wds.glob("shard-*.tar"))
    assert report.shards_written == 2 and [p.name for p in shards] == ["shard-000000.tar", "shard-000001.tar"]
    index = records.KEY_TO_SHARD.read(wds / "key_to_shard.json")
    assert index == {f"{s:06d}_{i:06d}": s for s in (0, 1) for i in range(3)}
    members = 0
    for shard in shards:
        scene_dir = split / shard.stem.split("-")[1]
        gt = json.loads((scene_dir / "scene_gt.json").read_text())
        for key, record in read_shard(shard):
            im_id = int(key.split("_")[1])
            assert record["rgb.png"] == (scene_dir / "rgb" / f"{im_id:06d}.png").read_bytes()
            assert record["depth.png"] == (scene_dir / "depth" / f"{im_id:06d}.png").read_bytes()
            assert json.loads(record["gt.json"]) == gt[str(im_id)]
            for target in sorted((scene_dir / "targets").glob(f"{im_id:06d}_*.exr")):
                assert record[f"target_{target.stem.split('_')[1]}.exr"] == target.read_bytes()
                members += 1
    assert members == report.instances
    table = ObjectTable.from_models(root / "models", n_regions=4)
    cfg = SampleConfig(in_res=64, out_res=16, augment=False)
    folder = [s for item in SceneDataset(root, "train_pbr", table, cfg, seed=1) for s in item]
    sharded = {tuple(s["ids"]): s for item in ShardDataset([str(p) for p in shards], table, cfg, seed=1) for s in item}
    assert len(folder) == len(sharded) > 10
    for s in folder:
        t = sharded[tuple(s["ids"])]
        assert all(np.array_equal(s[k], t[k]) for k in ("rgb", "xyz", "q", "mask_visib"))
    # --resume with nothing to do keeps the shards; a lost one is written again, the same.
    before = {p.name: p.read_bytes() for p in shards}
    shards[1].unlink()
    again = run_targets(root, "train_pbr", fmt="wds", resume=True, show_progress=False)
    assert again.images == 0 and again.shards_written == 1
    assert {p.name: p.read_bytes() for p in sorted(wds.glob("shard-*.tar"))} == before


def test_targets_that_change_remove_their_shards_and_a_resume_writes_them_again(demo_dataset, tmp_path):
    """A run that redoes a scene's targets removes its shard first (a kill or --format bop then
    leaves it missing, never stale); --format wds --resume writes the missing ones. Another
    split's shards are neither judged by `sogt check` nor written over."""
    import os

    from sogt.bop import records

    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    run_targets(root, "train_pbr", fmt="wds", show_progress=False)
    wds = root / "wds"
    assert records.SHARDS_INFO.read(wds / "shards.json").split == "train_pbr"
    again = run_targets(root, "train_pbr", dtype="float16", show_progress=False)  # new targets, no shards
    assert again.shards_removed == 2 and not list(wds.iterdir())  # nor an index of shards that are gone
    resumed = run_targets(root, "train_pbr", dtype="float16", fmt="wds", resume=True, show_progress=False)
    assert resumed.images == 0 and resumed.shards_written == 2
    report = run_check(root, "train_pbr", show_progress=False)
    assert report.ok and report.shards == 2 and not report.warnings, report.summary()
    # SO-Pose's pickles leave shards of sogt's EXRs as they are (a layout of no target of theirs).
    assert run_targets(root, "train_pbr", layout="sopose", show_progress=False).shards_removed == 0
    assert run_check(root, "train_pbr", show_progress=False).ok
    # A shards.json that cannot be read: one error in the check; --format wds says what to do.
    good = (wds / "shards.json").read_bytes()
    (wds / "shards.json").write_text("{")
    assert len(run_check(root, "train_pbr", show_progress=False).errors) == 1
    with pytest.raises(SogtError, match=r"shards\.json.*; remove it \(shards are copies of the folders"):
        run_targets(root, "train_pbr", fmt="wds", show_progress=False)
    (wds / "shards.json").write_bytes(good)
    # Another split beside it: its check leaves train_pbr's shards alone, and its shards are refused.
    shutil.copytree(root / "train_pbr" / "000001", root / "test" / "000005")
    assert run_check(root, "test", show_progress=False).shards == 0
    with pytest.raises(SogtError, match="holds the shards of split 'train_pbr'"):
        run_targets(root, "test", fmt="wds", show_progress=False)
    # A FIFO in a file's place is a shard's error, not a wait for ever.
    shutil.rmtree(root / "test")
    (wds / "shard-000001.tar").unlink()
    depth = root / "train_pbr" / "000001" / "depth" / "000000.png"
    depth.unlink()
    os.mkfifo(depth)
    # (shards in another layout than theirs: all written again)
    report = run_targets(root, "train_pbr", layout="sopose", fmt="wds", resume=True, show_progress=False)
    assert report.images == 0 and report.shards_removed == 1 and report.shards_written == 1
    assert report.shard_errors == [f"the shard of scene 000001 was not written: {depth} is a FIFO, not a depth image"]


def test_shards_of_another_split_or_an_image_without_depth_are_refused_before_any_write(demo_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    (root / "wds").mkdir()
    (root / "wds" / "key_to_shard.json").write_text('{"000007_000000": 7}\n')
    with pytest.raises(SogtError, match="lists image 000007_000000, which the split lacks"):
        run_targets(root, "train_pbr", fmt="wds", show_progress=False)
    (root / "wds" / "key_to_shard.json").unlink()
    (root / "train_pbr" / "000001" / "depth" / "000002.png").unlink()
    with pytest.raises(SogtError, match=r"missing .*000001/depth/000002.png: the shards hold every image's depth"):
        run_targets(root, "train_pbr", fmt="wds", show_progress=False)
    assert not list(root.rglob("*.exr")) and not list((root / "wds").iterdir())
    assert not (root / "train_pbr" / "targets_report.json").exists()
    # Without shards the depth is not needed.
    assert run_targets(root, "train_pbr", show_progress=False).instances > 0


def test_silhouette_check_sampling(demo_dataset, tmp_path):
    every = {}
    for n in (0, 1, 10):
        root = tmp_path / f"ds{n}"
        shutil.copytree(demo_dataset, root)
        every[n] = run_targets(root, "train_pbr", layout="sogt", show_progress=False, silhouette_every=n)
    assert every[0].silhouettes_checked == 0
    assert every[1].silhouettes_checked == every[1].instances
    # Every 10th image of each scene: the first image of each scene folder here.
    assert 0 < every[10].silhouettes_checked < every[1].instances


def test_objects_filter(demo_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(demo_dataset, root)
    run_targets(root, "train_pbr", obj_ids=[1, 2], layout="sogt", show_progress=False)
    ids = {read_target_exr(p).obj_id for p in root.glob("train_pbr/*/targets/*.exr")}
    assert ids and ids <= {1, 2}


@pytest.mark.slow
def test_kill_and_resume_gives_identical_files(tmp_path):
    objset = load_object_set("demo")
    src = make_bop_dataset(tmp_path / "src", objset, n_images=40, per_image=8, seed=11)
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    shutil.copytree(src, killed)
    shutil.copytree(src, clean)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, str(ROOT / "cli.py"), "targets", "--layout", "both", "--split", "train_pbr"]
    proc = subprocess.Popen(cmd + [str(killed)], env=env, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    targets = killed / "train_pbr" / "000000" / "targets"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(targets.glob("*.exr"))) < 40:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = len(list(targets.glob("*.exr")))
    assert 0 < partial < 320, "the kill must land mid-run"
    # Every file under a final name is complete.
    for path in targets.glob("*.exr"):
        read_target_exr(path)
    subprocess.run(cmd + ["--resume", str(killed)], env=env, check=True, capture_output=True)
    subprocess.run(cmd + [str(clean)], env=env, check=True, capture_output=True)
    assert tree_digest(killed) == tree_digest(clean)
    assert not list(killed.rglob(".*.tmp"))
    import json

    report = json.loads((killed / "train_pbr" / "targets_report.json").read_text())
    assert report["skipped_done"] > 0


def test_real_meshes_end_to_end(real_objects, tmp_path):
    root = make_bop_dataset(tmp_path / "lmo", real_objects, n_images=2, per_image=5, seed=2)
    report = run_targets(root, "train_pbr", layout="both", show_progress=False)
    assert report.instances > 5
    check = run_check(root, "train_pbr", show_progress=False)
    assert check.ok, check.summary()


def test_written_q0_matches_sopose_per_pixel_formula(both_run):
    """SO-Pose's Eq. 5 per pixel (with the object's own box) against the written EXRs."""
    from reference import sopose_q0_per_pixel
    from sogt.catalog.objectset import load_models_dir
    from sogt.gt import q0_channels

    root, _ = both_run
    objset = load_models_dir(root / "models")
    scene = SceneReader(root / "train_pbr" / "000000")
    checked = 0
    for im_id in scene.im_ids[:2]:
        for ins in scene.frame(im_id).instances[:3]:
            path = target_exr_path(scene.path, im_id, ins.gt_id)
            if not path.exists():
                continue
            tg = read_target_exr(path)
            obj = objset[ins.obj_id]
            x1, y1 = tg.xyxy[:2]
            vv, uu = np.nonzero(tg.mask_visib)
            pick = np.random.default_rng(0).choice(len(uu), min(400, len(uu)), replace=False)
            pixels = np.c_[uu[pick] + x1, vv[pick] + y1].astype(float)
            ref, ref_ok = sopose_q0_per_pixel(scene.frame(im_id).K, ins.R, ins.t, pixels, obj.box_min, obj.box_max)
            ok = tg.valid[vv[pick], uu[pick]]
            assert (ok != ref_ok).sum() <= 2  # only points on Ω's walls may flip
            both = np.repeat(ok & ref_ok, 2, axis=1)
            got = tg.q6[vv[pick], uu[pick]].astype(np.float64)
            err = np.abs(got - q0_channels(ref))[both]
            assert err.max() <= 1e-6 * obj.diameter
            checked += both.sum()
    assert checked > 500


NUMPY_1 = "1.23.5"  # SO-Pose's loader needs numpy < 1.24 (np.int); GDRNPP's np.bool too
_OFFLINE = ("NewConnectionError", "ConnectTimeout", "Failed to establish", "Temporary failure in name resolution",
            "Network is unreachable", "Could not fetch URL", "No matching distribution found")


@pytest.fixture(scope="session")
def numpy1_python(tmp_path_factory):
    """The interpreter of a throw-away venv holding numpy 1.23.5 from the package index."""
    venv = tmp_path_factory.mktemp("numpy1") / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = subprocess.run([str(venv / "bin" / "pip"), "install", "-q", f"numpy=={NUMPY_1}"],
                         capture_output=True, text=True)
    if pip.returncode != 0:
        if any(sign in pip.stderr for sign in _OFFLINE):
            pytest.skip(f"no package index reachable to install numpy {NUMPY_1}: {pip.stderr.strip().splitlines()[-1]}")
        raise AssertionError(pip.stderr[-2000:])
    return venv / "bin" / "python"


@pytest.mark.slow
def test_sopose_pickles_load_in_numpy_1(both_run, numpy1_python):
    """SO-Pose's and GDRNPP's loaders run under numpy 1.x; a pickle that names numpy 2's
    `numpy._core` does not load there. Load every pickle with plain pickle.load (as mmcv.load
    does) in a real numpy 1.23.5 interpreter and compare it with numpy 2's reading."""
    import pickletools

    root, _ = both_run
    pickles = sorted((root / "train_pbr").rglob("*.pkl"))
    assert len(pickles) > 20
    for path in pickles:
        globals_named = {arg for op, arg, _ in pickletools.genops(path.read_bytes()) if op.name == "GLOBAL"}
        assert globals_named <= {"numpy.core.multiarray _reconstruct", "numpy ndarray", "numpy dtype"}, globals_named
    code = ("import hashlib, pickle, sys, numpy\n"
            "assert numpy.__version__ == sys.argv[1], numpy.__version__\n"
            "for path in sys.argv[2:]:\n"
            "    d = pickle.load(open(path, 'rb'))\n"
            "    a = d.get('xyz_crop', d.get('occ_crop'))\n"
            "    print(path, a.dtype.str, a.shape, d['xyxy'], hashlib.sha256(a.tobytes()).hexdigest())\n")
    out = subprocess.run([str(numpy1_python), "-c", code, NUMPY_1, *map(str, pickles)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    assert len(lines) == len(pickles)
    for path, line in zip(pickles, lines):
        d = read_pickle(path)
        a = d.get("xyz_crop", d.get("occ_crop"))
        expected = f"{path} {a.dtype.str} {a.shape} {d['xyxy']} {hashlib.sha256(a.tobytes()).hexdigest()}"
        assert line == expected


def test_a_target_exr_with_a_corrupt_attribute_name_is_refused_not_a_crash(tmp_path):
    """The fuzzer's find: one flipped byte in the name of the lineOrder attribute made the older
    OpenEXR binding segfault. Read in a child process, so that a crash fails the test."""
    from sogt.bop.targets_exr import write_target_exr
    from sogt.gt.targets import InstanceTargets

    h, w = 8, 6
    good = tmp_path / "good.exr"
    ones = np.ones((h, w), bool)
    write_target_exr(good, InstanceTargets(0, 1, [10, 20, 10 + w - 1, 20 + h - 1], np.ones((h, w, 3)), ones, ones,
                                           q6=np.ones((h, w, 6)), valid=np.ones((h, w, 3), bool)), (64, 48), 0, 0)
    raw = bytearray(good.read_bytes())
    at = raw.index(b"lineOrder\0") + 6
    raw[at] ^= 0xD3
    bad = tmp_path / "bad.exr"
    bad.write_bytes(bytes(raw))
    code = ("import sys\nfrom sogt.bop.targets_exr import read_target_exr\nfrom sogt.errors import SogtError\n"
            "read_target_exr(sys.argv[1])\ntry:\n    read_target_exr(sys.argv[2])\nexcept SogtError as e:\n    print(e)")
    proc = subprocess.run([sys.executable, "-c", code, str(good), str(bad)], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr[-500:]
    assert proc.stdout.strip() == f"cannot read target EXR {bad}"
