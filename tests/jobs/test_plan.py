"""sogt.jobs.plan: where each image of a render goes, and the shard argument."""

import pytest

from sogt.bop import paths
from sogt.errors import SogtError
from sogt.jobs.plan import MAX_SCENES, RenderPlan, parse_shard


def test_a_plan_places_every_image_once_in_six_digit_folders():
    plan = RenderPlan(n=60, per_drop=25, images_per_scene=50)
    assert (plan.n_drops, plan.drops_per_scene, plan.n_scenes) == (3, 2, 2)
    assert [plan.views(g) for g in range(3)] == [25, 25, 10]  # the last drop holds the rest
    assert [plan.scene_of(g) for g in range(3)] == [(0, 0), (0, 1), (1, 0)]
    assert plan.drops(0) == [0, 1] and plan.drops(1) == [2]
    assert plan.im_id(1, 3) == 28 and plan.im_id(2, 9) == 9
    keys = [k for s in range(plan.n_scenes) for k in plan.keys(s)]
    assert len(keys) == len(set(keys)) == 60
    assert keys[0] == paths.image_key(0, 0) and keys[-1] == paths.image_key(1, 9)


def test_a_scene_size_below_a_drop_holds_one_drop():
    assert RenderPlan(n=5, per_drop=25, images_per_scene=3).drops_per_scene == 1


def test_plans_beyond_bops_six_digits_are_refused():
    with pytest.raises(SogtError, match="--images-per-scene 1000001"):
        RenderPlan(10, 25, 1_000_001).check()
    with pytest.raises(SogtError, match="scene folders"):
        RenderPlan((MAX_SCENES + 1) * 25, 25, 25).check()
    RenderPlan(MAX_SCENES * 25, 25, 25).check()


def test_parse_shard():
    assert parse_shard(None) == (0, 1) and parse_shard("2/4") == (2, 4)
    for bad, message in (("4/4", "0 <= k < N"), ("-1/2", "0 <= k < N"), ("1-2", "k/N"), ("a/b", "k/N")):
        with pytest.raises(SogtError, match=message):
            parse_shard(bad)
