"""bop.writer: depth and mask PNGs, COCO entries, per-drop fragments merged into the scene
JSON files, the kill-safe completion of a scene, and models/ read back by trimesh."""

import json

import imageio.v3 as iio
import numpy as np
import pytest
import trimesh

from conftest import box_object, cube_object
from sogt.bop import paths, records, writer
from sogt.bop.rle import rle_to_binary_mask
from sogt.bop.scenewise import SceneReader
from sogt.catalog.models_info import read_models_info
from sogt.errors import SogtError

W, H = 8, 6
K = np.array([[500.0, 0, 4], [0, 500.0, 3], [0, 0, 1]])


def _info(mask: np.ndarray, full: np.ndarray) -> dict:
    """gt_info of a mask, by hand (BOP's xywh boxes, width = max - min + 1)."""
    def box(m):
        if not m.any():
            return [-1, -1, -1, -1]
        ys, xs = np.nonzero(m)
        return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]
    return {"bbox_obj": box(full), "bbox_visib": box(mask), "px_count_all": int(full.sum()),
            "px_count_valid": int(full.sum()), "px_count_visib": int(mask.sum()),
            "visib_fract": float(mask.sum() / full.sum()) if full.any() else 0.0}


@pytest.mark.parametrize("max_mm, scale", [(6553.5, 0.1), (6553.6, 0.2), (13107.0, 0.2), (65535.0, 1.0),
                                            (655350.0, 10.0)])
def test_depth_scale_is_the_finest_that_holds_the_depth(max_mm, scale):
    assert writer.depth_scale_for(max_mm) == scale
    assert max_mm / scale <= 65535


def test_a_depth_beyond_every_scale_is_refused():
    with pytest.raises(SogtError, match="does not fit a uint16"):
        writer.depth_scale_for(655351.0)


def test_depth_and_masks_are_bops_pngs(tmp_path):
    rng = np.random.default_rng(0)
    depth = rng.uniform(300, 2000, (H, W))
    full = [rng.random((H, W)) < 0.5 for _ in range(2)]
    visib = [f & (rng.random((H, W)) < 0.5) for f in full]
    writer.write_gt_images(tmp_path, 7, depth, 0.1, full, visib)
    stored = iio.imread(paths.depth_path(tmp_path, 7))
    assert stored.dtype == np.uint16
    np.testing.assert_array_equal(stored, np.round(depth / 0.1))
    for gt_id in range(2):
        for kind, masks in ((paths.MASK_FULL, full), (paths.MASK_VISIB, visib)):
            png = iio.imread(paths.mask_path(tmp_path, 7, gt_id, kind))
            assert png.dtype == np.uint8 and set(np.unique(png)) <= {0, 255}
            np.testing.assert_array_equal(png == 255, masks[gt_id])


def test_coco_entries_follow_calc_gt_coco():
    """The visible mask as RLE, bbox_visib as the box, invisible instances left out, and
    those under 10% visible marked ignore."""
    full = np.zeros((H, W), bool)
    full[1:5, 1:7] = True
    seen = full.copy()
    seen[1:5, 2:7] = False  # 4 of 24 pixels visible; faint below: 2 of 24, under 10%
    faint = full.copy()
    faint[1:5, :] = False
    faint[1, 1:3] = True
    masks = [seen, np.zeros((H, W), bool), faint]
    infos = [_info(m, full) for m in masks]
    image, anns = writer.coco_entries(3, [5, 6, 7], masks, infos, W, H, "rgb/000003.jpg", 3000)
    assert image == {"id": 3, "file_name": "rgb/000003.jpg", "width": W, "height": H}
    assert [a["id"] for a in anns] == [3000, 3002] and [a["category_id"] for a in anns] == [5, 7]
    for ann, mask, info in zip(anns, (seen, faint), (infos[0], infos[2])):
        np.testing.assert_array_equal(rle_to_binary_mask(ann["segmentation"]), mask)
        assert ann["bbox"] == info["bbox_visib"] and ann["area"] == mask.sum() and ann["image_id"] == 3
    assert [a["ignore"] for a in anns] == [False, True]


def _fragment(im_ids, obj_id):
    frag = records.empty_fragment()
    mask = np.zeros((H, W), bool)
    mask[2:4, 2:5] = True
    for im_id in im_ids:
        R = np.eye(3)
        t = np.array([0.0, 0.0, 500.0 + im_id])
        info = _info(mask, mask)
        image, anns = writer.coco_entries(im_id, [obj_id], [mask], [info], W, H, f"rgb/{im_id:06d}.jpg", im_id * 1000)
        records.add_frame(frag, im_id, [records.gt_entry(R, t, obj_id)], records.camera_entry(K, 0.1), [info],
                          image, anns)
    return frag


def test_fragments_merge_into_scene_files_in_image_order(tmp_path):
    """Drops finished out of order give scene files holding every image, read back by the
    scene-wise reader in numeric image order as written."""
    scene = tmp_path / "000000"
    writer.write_fragment(scene, 1, _fragment([10, 11], obj_id=2))
    assert writer.missing_drops(scene, 2) == [0]
    writer.write_fragment(scene, 0, _fragment([9, 2], obj_id=1))
    assert writer.missing_drops(scene, 2) == [] and not writer.scene_complete(scene)
    writer.merge_scene(scene, 2, {1: "duck", 2: "cup"})
    assert not writer.scene_complete(scene)  # until the fragments are retired
    writer.retire_fragments(scene)
    assert writer.scene_complete(scene) and not (scene / paths.PARTS).exists()
    gt = json.loads((scene / paths.SCENE_GT).read_text())
    assert sorted(gt, key=int) == ["2", "9", "10", "11"]
    assert gt["10"] == [{"cam_R_m2c": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "cam_t_m2c": [0.0, 0.0, 510.0], "obj_id": 2}]
    coco = json.loads((scene / paths.SCENE_GT_COCO).read_text())
    assert [c["name"] for c in coco["categories"]] == ["duck", "cup"]
    assert sorted(i["id"] for i in coco["images"]) == [2, 9, 10, 11] and len(coco["annotations"]) == 4
    reader = SceneReader(scene)
    assert reader.im_ids == [2, 9, 10, 11]
    frame = reader.frame(11)
    np.testing.assert_array_equal(frame.K, K)
    assert frame.depth_scale == 0.1 and frame.instances[0].obj_id == 2
    np.testing.assert_allclose(frame.instances[0].t, [0, 0, 511.0])


def test_a_fragment_that_breaks_its_schema_is_not_written(tmp_path):
    frag = _fragment([0], obj_id=1)
    frag["scene_gt_info"]["0"][0]["visib_fract"] = 1.5
    with pytest.raises(SogtError, match="visib_fract"):
        writer.write_fragment(tmp_path, 0, frag)
    assert writer.missing_drops(tmp_path, 1) == [0]


def test_a_killed_write_leaves_only_temporaries_that_are_cleared(tmp_path):
    scene = tmp_path / "train_pbr" / "000004"
    for folder in (scene / paths.DEPTH_DIR, scene / paths.MASK_VISIB, scene / paths.TARGETS_DIR):
        folder.mkdir(parents=True)
        (folder / ".000000.png.abc123.tmp").write_bytes(b"half")
        (folder / "000000.png").write_bytes(b"kept")
    (scene / writer.RETIRED_PARTS).mkdir()
    writer.clear_killed_writes(scene)
    assert sorted(p.name for p in scene.rglob("*") if p.is_file()) == ["000000.png"] * 3
    assert not (scene / writer.RETIRED_PARTS).exists()


def test_models_are_plys_in_mm_that_trimesh_reads_back(tmp_path):
    objects = {1: cube_object(1, side=80.0), 4: box_object(4, (30.0, 60.0, 90.0))}
    writer.write_models(tmp_path, objects)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["models_info.json", "obj_000001.ply", "obj_000004.ply"]
    for obj_id, obj in objects.items():
        mesh = trimesh.load(paths.mesh_path(tmp_path, obj_id), process=False)
        np.testing.assert_allclose(mesh.vertices, obj.vertices, rtol=1e-6)
        np.testing.assert_array_equal(mesh.faces, obj.faces)
    info = read_models_info(tmp_path / paths.MODELS_INFO)
    assert sorted(info) == [1, 4]
    assert info[4]["diameter"] == pytest.approx(np.sqrt(30**2 + 60**2 + 90**2))
