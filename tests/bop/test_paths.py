"""sogt.bop.paths: every name against bop_toolkit's templates (dataset_params.py), the
parsers against the formatters they invert, and what each layout and format occupies."""

from fnmatch import fnmatch
from pathlib import Path

import pytest

from sogt.bop import paths

# bop_toolkit's dataset_params.py templates, as written there (relative to the split folder).
BOP_TEMPLATES = {
    "rgb": "{scene_id:06d}/rgb/{im_id:06d}.{ext}",
    "depth": "{scene_id:06d}/depth/{im_id:06d}.png",
    "mask": "{scene_id:06d}/mask/{im_id:06d}_{gt_id:06d}.png",
    "mask_visib": "{scene_id:06d}/mask_visib/{im_id:06d}_{gt_id:06d}.png",
    "model": "obj_{obj_id:06d}.ply",
}


@pytest.mark.parametrize("scene_id, im_id, gt_id", [(0, 0, 0), (7, 42, 3), (999999, 123456, 17)])
def test_scene_files_are_bop_toolkits_names(scene_id, im_id, gt_id):
    split = Path("ds/train_pbr")
    ids = dict(scene_id=scene_id, im_id=im_id, gt_id=gt_id)
    scene = paths.scene_dir(split, scene_id)
    assert scene == split / f"{scene_id:06d}"
    assert paths.rgb_path(scene, im_id, "jpg") == split / BOP_TEMPLATES["rgb"].format(ext="jpg", **ids)
    assert paths.depth_path(scene, im_id) == split / BOP_TEMPLATES["depth"].format(**ids)
    for kind in paths.MASK_KINDS:
        assert paths.mask_path(scene, im_id, gt_id, kind) == split / BOP_TEMPLATES[kind].format(**ids)
    assert paths.mask_path(scene, im_id, gt_id) == split / BOP_TEMPLATES["mask_visib"].format(**ids)
    assert paths.mesh_path("m", 5) == Path("m") / BOP_TEMPLATES["model"].format(obj_id=5)


def test_target_files_of_each_layout():
    split = Path("s")
    exr = Path("s/000003/targets/000005_000002.exr")
    xyz, q0 = Path("s/xyz_crop/000003/000005_000002-xyz.pkl"), Path("s/Q0/000003/000005_000002-Q0.pkl")
    assert paths.target_exr_path(paths.scene_dir(split, 3), 5, 2) == exr
    assert paths.xyz_pkl_path(split, 3, 5, 2) == xyz and paths.q0_pkl_path(split, 3, 5, 2) == q0
    assert paths.target_paths(split, 3, 5, 2, "sogt") == [exr]
    assert paths.target_paths(split, 3, 5, 2, "sopose") == [xyz, q0]
    assert paths.target_paths(split, 3, 5, 2, "both") == [exr, xyz, q0]
    for layout in paths.LAYOUTS:
        # Every target file lies in one of its layout's folders.
        dirs = paths.target_dirs(split, 3, layout)
        assert [p.parent for p in paths.target_paths(split, 3, 5, 2, layout)] == dirs


def test_layout_and_format_predicates():
    assert [paths.has_exr(x) for x in paths.LAYOUTS] == [True, False, True]
    assert [paths.has_pickles(x) for x in paths.LAYOUTS] == [False, True, True]
    assert [paths.has_shards(x) for x in paths.OUTPUT_FORMATS] == [False, True, True]
    assert not paths.has_exr("exr") and not paths.has_shards("tar")


@pytest.mark.parametrize("k, n", [(0, 1), (3, 8), (12, 100)])
def test_render_lock_names_parse_back_and_match_the_glob(k, n):
    name = paths.render_lock(k, n)
    assert paths.parse_render_lock(name) == (k, n)
    assert fnmatch(name, paths.render_lock_glob())


@pytest.mark.parametrize("name", [".sogt-render-1-of-.lock", ".sogt-render-a-of-2.lock", ".sogt-render-1-2.lock",
                                  "sogt-render-1-of-2.lock", ".sogt-render-1-of-2.lock.tmp", paths.SHARED_LOCK])
def test_other_names_are_no_render_lock(name):
    assert paths.parse_render_lock(name) is None


def test_image_keys_parse_back_and_others_are_refused():
    for scene_id, im_id in [(0, 0), (3, 17), (999999, 999999)]:
        assert paths.parse_key(paths.image_key(scene_id, im_id)) == (scene_id, im_id)
    for bad in ("000001", "1_000002", "000001_2", "000001-000002", "000001_0000023", "abcdef_000001", ""):
        assert paths.parse_key(bad) is None, bad


def test_a_key_with_non_ascii_digits_is_refused():
    arabic_2 = "\u0660" * 5 + "\u0662"  # six Arabic-Indic digits: int() reads them as 2
    assert not paths.is_scene_name(arabic_2)  # the scene part refuses them...
    assert paths.parse_key(f"000001_{arabic_2}") is None  # ...the image part should too


def test_member_names_split_at_the_first_dot():
    key = paths.image_key(2, 9)
    for suffix in ("rgb.jpg", paths.DEPTH_MEMBER, paths.target_member(4), paths.xyz_member(4), paths.q0_member(4),
                   *paths.MASK_MEMBERS.values()):
        assert paths.split_member(paths.member_name(key, suffix)) == (key, suffix)
    assert paths.target_member(4) == "target_000004.exr" and paths.q0_member(11) == "q0_000011.pkl"
    assert paths.split_member("000002_000009") == ("000002_000009", "")
    assert paths.shard_name(12) == "shard-000012.tar" and fnmatch(paths.shard_name(12), paths.SHARD_GLOB)


def test_names_checks():
    assert paths.is_split_name("train_pbr") and paths.is_split_name("test")
    for bad in ("", ".", "..", "a/b", "a\\b", "/abs"):
        assert not paths.is_split_name(bad), bad
    assert paths.is_scene_name("000123")
    for bad in ("00123", "0001234", "00012a", "-00012"):
        assert not paths.is_scene_name(bad), bad
    assert paths.mesh_obj_id(paths.mesh_path("models", 17)) == 17
    assert paths.mesh_obj_id(paths.mesh_path("models", 3, ".obj")) == 3
    assert paths.mesh_obj_id(Path("obj_000003.PLY")) == 3
    for bad in ("obj_000003.stl", "obj_abc.ply", "model_000001.ply", "obj_.ply"):
        assert paths.mesh_obj_id(Path(bad)) is None, bad
    assert paths.fragment_path("sc", 7) == Path("sc/.parts/0007.json")


def test_find_rgb_prefers_rgb_then_jpg_and_eval_models_fall_back(tmp_path):
    scene = tmp_path / "000000"
    assert paths.find_rgb(scene, 4) is None
    (scene / "gray").mkdir(parents=True)
    (scene / "gray" / "000004.png").write_bytes(b"x")
    assert paths.find_rgb(scene, 4) == scene / "gray" / "000004.png"
    (scene / "rgb").mkdir()
    for fmt in ("png", "jpg"):
        paths.rgb_path(scene, 4, fmt).write_bytes(b"x")
    assert paths.find_rgb(scene, 4) == paths.rgb_path(scene, 4, "jpg")
    assert paths.find_rgb(scene, 5) is None
    assert paths.eval_models_dir(tmp_path) == tmp_path / paths.MODELS
    (tmp_path / paths.MODELS_EVAL).mkdir()
    assert paths.eval_models_dir(tmp_path) == tmp_path / paths.MODELS_EVAL


def test_scene_subdirs_hold_every_folder_a_scene_writes():
    scene = Path("s/000001")
    subdirs = paths.scene_subdirs(scene)
    for p in (paths.rgb_path(scene, 0, "png"), paths.depth_path(scene, 0), paths.mask_path(scene, 0, 0, "mask"),
              paths.mask_path(scene, 0, 0), paths.target_exr_path(scene, 0, 0), paths.fragment_path(scene, 0)):
        assert p.parent in subdirs, p
    assert scene in subdirs
