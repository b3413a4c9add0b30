"""The GT-box stand-in for a detector: GT poses in its boxes score exactly 100%."""

from __future__ import annotations

import pytest

pytest.importorskip("torch")

from sogt.bop.scenewise import SceneReader, list_scene_dirs  # noqa: E402
from sogt.catalog import load_object_set  # noqa: E402
from sogt.eval.predict import detection_boxes  # noqa: E402
from sogt.eval.results import Estimate  # noqa: E402
from sogt.eval.score import score_results  # noqa: E402
from sogt.testing import make_bop_dataset  # noqa: E402


def test_gt_poses_in_the_gt_boxes_score_every_recall_at_100_percent(tmp_path):
    """Crowded images: some instances are seen but below BOP's visib_fract 0.1, beside a
    better-seen instance of the same object. Each box gets its own instance's GT pose."""
    objset = load_object_set("demo")
    root = make_bop_dataset(tmp_path, objset, n_images=6, per_image=(12, 16), seed=1,
                            z_range=(700.0, 1300.0), centres=(0.3, 0.7))
    scenes = {int(p.name): SceneReader(p) for p in list_scene_dirs(root / "train_pbr")}
    boxes = detection_boxes(scenes, objset.obj_ids, None, seed=0)
    estimates, faint_beside_seen = [], 0
    for (scene_id, im_id), items in boxes.items():
        scene = scenes[scene_id]
        seen = [(ins, info) for ins, info in zip(scene.frame(im_id).instances, scene.gt_info(im_id))
                if info.px_count_visib > 0]
        assert [ins.obj_id for ins, _ in seen] == [obj_id for obj_id, _, _ in items]
        for (ins, info), (obj_id, _, score) in zip(seen, items):
            estimates.append(Estimate(scene_id, im_id, obj_id, score, ins.R, ins.t))
            faint_beside_seen += info.visib_fract < 0.1 and any(
                o.obj_id == obj_id and i.visib_fract >= 0.1 for o, i in seen)
    assert faint_beside_seen, "the case needs faint instances beside seen ones of their object"
    scores = score_results(estimates, root, "train_pbr", use_vsd=False)
    recalls = {k: v for k, v in scores["overall"].items()
               if k not in ("instances", "estimated", "median_re_deg", "median_te_mm", "AR_VSD", "AR")}
    assert scores["overall"]["estimated"] == scores["overall"]["instances"]
    assert scores["overall"]["median_re_deg"] < 1e-3 and scores["overall"]["median_te_mm"] < 1e-3
    assert recalls and all(v == 1.0 for v in recalls.values()), recalls
    assert scores["overall"]["instances"] == sum(
        info.visib_fract >= 0.1 for s in scenes.values() for im in s.im_ids for info in s.gt_info(im))
