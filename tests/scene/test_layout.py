"""scene.layout: a composed scene follows its recipe's counts and ranges, is seeded, and its
look (materials, lights) never moves a pose; distractor draws and their GT switch."""

import numpy as np
import pytest

from conftest import analytic_set, box_object
from sogt.scene.distractors import DISTRACTOR_ID_BASE
from sogt.scene.layout import compose_scene, distractors_have_gt, draw_objects, room_materials, run_distractors
from sogt.scene.material_folder import material_library
from sogt.scene.recipe import load_recipe
from sogt.testing import make_material_folder

SMALL = {"objects.targets": [3, 5], "objects.distractors": [1, 2], "physics.max_seconds": 1.0}


class CubePool:
    """A stand-in distractor pool of four shapes: cubes whose box diagonal is the diameter."""

    size = 4

    def draw(self, rng):
        return int(rng.integers(self.size))

    def load(self, index, diameter, colour):
        return box_object(DISTRACTOR_ID_BASE + index, (diameter / np.sqrt(3),) * 3)


def upright_recipe(**overrides):
    return load_recipe("lm_upright", {**SMALL, **overrides})


def poses(scene):
    return [(p.key, p.R, p.t) for p in scene.placements]


def same_poses(a, b) -> bool:
    return len(a) == len(b) and all(ka == kb and np.array_equal(Ra, Rb) and np.array_equal(ta, tb)
                                    for (ka, Ra, ta), (kb, Rb, tb) in zip(a, b))


def test_a_scene_follows_the_recipe_s_counts_and_ranges():
    recipe = upright_recipe()
    objset = analytic_set()
    scene = compose_scene(recipe, objset, np.random.default_rng([1, 0]), CubePool())
    targets = [p for p in scene.placements if p.is_target]
    others = [p for p in scene.placements if not p.is_target]
    assert targets == scene.targets and 3 <= len(targets) <= 5 and 1 <= len(others) <= 2
    assert {p.key for p in targets} <= set(objset.obj_ids)
    assert {p.key for p in others} == set(scene.distractors) and min(scene.distractors) >= DISTRACTOR_ID_BASE
    cfg = recipe["objects"]
    for p in scene.placements:
        assert cfg["roughness"][0] <= p.roughness <= cfg["roughness"][1]
        assert cfg["specular"][0] <= p.specular <= cfg["specular"][1]
        assert cfg["grey"][0] <= p.grey <= cfg["grey"][1]
        model = scene.model(objset, p.key)
        assert model is (scene.distractors[p.key] if p.key in scene.distractors else objset[p.key])
        assert (model.vertices @ p.R.T + p.t)[:, 2].min() == pytest.approx(0.0, abs=1e-9)  # upright: on the floor
        assert scene.has_gt(p) == p.is_target  # distractor_gt is off
    assert len(scene.materials) == 5 and all(m is scene.materials[0] for m in scene.materials)  # same_material
    lights = recipe["lights"]
    lo = lights["ceiling_strength"][0] * lights["ceiling_color"][0]
    hi = lights["ceiling_strength"][1] * lights["ceiling_color"][1]
    assert ((lo <= scene.ceiling_radiance) & (scene.ceiling_radiance <= hi)).all()
    assert scene.light_position[2] <= recipe["room"]["height"] - 100
    assert np.linalg.norm(scene.light_position) <= lights["point_shell"][1] + 1e-9
    assert (scene.room_half, scene.room_height, scene.physics_seconds) == (2000.0, 2500.0, 0.0)


def test_the_same_generator_gives_the_same_scene_and_leaves_it_in_the_same_state():
    recipe, objset = load_recipe("bop", SMALL), analytic_set()  # drop mode: physics too
    rng_a, rng_b = np.random.default_rng([4, 2]), np.random.default_rng([4, 2])
    a = compose_scene(recipe, objset, rng_a, CubePool())
    b = compose_scene(recipe, objset, rng_b, CubePool())
    assert same_poses(poses(a), poses(b)) and a.physics_seconds == b.physics_seconds > 0
    assert np.array_equal(a.light_position, b.light_position)
    assert np.array_equal(a.materials[0].color, b.materials[0].color)
    assert rng_a.random() == rng_b.random()  # the cameras then draw the same views
    other = compose_scene(recipe, objset, np.random.default_rng([4, 3]), CubePool())
    assert not same_poses(poses(a), poses(other))


def test_the_look_never_moves_a_pose(tmp_path):
    """Materials from a folder instead of procedural ones, other material ranges, separate
    materials per plane: the poses, and the generator the cameras go on with, stay the same."""
    objset = analytic_set()
    library = material_library(make_material_folder(tmp_path / "cc", {"A": ("Color",), "B": ("Color", "Roughness")}))
    runs = [(upright_recipe(), None),
            (upright_recipe(), library),
            (upright_recipe(**{"objects.roughness": [0.9, 1.0], "room.same_material": False}), None)]
    scenes, nexts = [], []
    for recipe, lib in runs:
        rng = np.random.default_rng([8, 1])
        scenes.append(compose_scene(recipe, objset, rng, CubePool(), lib))
        nexts.append(rng.random())
    for scene in scenes[1:]:
        assert same_poses(poses(scene), poses(scenes[0]))
    assert len(set(nexts)) == 1
    assert scenes[1].materials[0].name in {"A/A_2K-PNG", "B/B_2K-PNG"}
    assert all(p.roughness >= 0.9 for p in scenes[2].placements)


def test_room_materials_one_or_five(tmp_path):
    room = load_recipe("bop")["room"]
    same = room_materials(room, np.random.default_rng(0))
    apart = room_materials({**room, "same_material": False}, np.random.default_rng(0))
    assert len(same) == len(apart) == 5
    assert len({id(m) for m in same}) == 1 and len({id(m) for m in apart}) == 5
    assert all(m.name.startswith("procedural:") for m in same)
    library = material_library(make_material_folder(tmp_path / "cc", {"A": ("Color",)}))
    tiled = room_materials({**room, "same_material": False}, np.random.default_rng(0), library)
    assert all(room["tile_size"][0] <= m.tile_mm <= room["tile_size"][1] for m in tiled)
    assert len({m.tile_mm for m in tiled}) == 5  # each plane its own tile size


def test_distractor_gt_makes_a_distractor_s_size_and_colour_its_index_s():
    """With objects.distractor_gt the same index always gets the same diameter and colour (one
    mesh per obj_id in models/); the draws taken are the same either way, so the targets and
    indices do not change."""
    objset = analytic_set()
    plain_recipe = load_recipe("bop", {"objects.distractors": [3, 4]})
    gt_recipe = load_recipe("bop", {"objects.distractors": [3, 4], "objects.distractor_gt": True})
    assert not distractors_have_gt(plain_recipe) and distractors_have_gt(gt_recipe)
    by_index: dict = {}
    varied = False
    for g in range(12):
        keys, specs = draw_objects(plain_recipe, objset, np.random.default_rng([2, g]), CubePool())
        keys_gt, specs_gt = draw_objects(gt_recipe, objset, np.random.default_rng([2, g]), CubePool())
        assert keys == keys_gt and [s[0] for s in specs] == [s[0] for s in specs_gt]
        for (index, diameter, colour), (_, d_gt, c_gt) in zip(specs, specs_gt):
            lo, hi = plain_recipe["objects"]["distractor_diameter"]
            assert lo <= diameter <= hi and lo <= d_gt <= hi
            if index in by_index:
                assert by_index[index][0] == d_gt and np.array_equal(by_index[index][1], c_gt)
                varied |= diameter != by_index[index][0]
            by_index.setdefault(index, (d_gt, c_gt))
    assert varied  # without the switch the same index gets other sizes


def test_run_distractors_lists_every_drawn_index_once():
    recipe = load_recipe("bop", {"objects.distractors": [1, 2], "objects.distractor_gt": True})
    objset = analytic_set()
    drawn = set()
    for g in range(5):
        drawn |= {s[0] for s in draw_objects(recipe, objset, np.random.default_rng([6, g]), CubePool())[1]}
    models = run_distractors(recipe, objset, 6, range(5), CubePool())
    assert list(models) == sorted(DISTRACTOR_ID_BASE + i for i in drawn)
    assert all(m.obj_id == key for key, m in models.items())
