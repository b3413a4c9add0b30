"""sogt.jobs.drop: one drop rendered in this process from its DropConfig, as a worker does."""

import numpy as np

from conftest import FAST
from sogt.bop import paths, records
from sogt.jobs import drop
from sogt.jobs.render import RenderSettings, prepare_render


def test_a_drop_writes_its_views_and_reports_them(tmp_path):
    job = prepare_render(tmp_path / "out", RenderSettings(n=3, seed=5, recipe_overrides=FAST, images_per_scene=2))
    assert job.drop.plan.per_drop == 2 and job.drop.plan.views(1) == 1
    drop.init_worker(job.drop, objset=job.objset)
    result = drop.render_drop(1)  # the second drop: scene 1, one view
    assert isinstance(result, drop.DropResult) and (result.drop, result.images) == (1, 1)
    assert set(result.stages) == set(drop.STAGES) and all(v >= 0 for v in result.stages.values())
    assert result.rss_mb > 0 and result.peak_rss_mb >= result.rss_mb * 0.5
    scene = paths.scene_dir(job.split_path, 1)
    assert paths.find_rgb(scene, 0) is not None and paths.find_rgb(scene, 1) is None
    (fragment,) = (scene / paths.PARTS).glob("*.json")
    frag = records.FRAGMENT.read(fragment)
    assert list(frag.scene_gt) == [0] and list(frag.scene_camera) == [0]
    cam = frag.scene_camera[0]
    assert np.allclose(np.reshape(cam.cam_K, (3, 3)), job.objset.K)
    assert len(frag.scene_gt[0]) == len(frag.scene_gt_info[0]) > 0
