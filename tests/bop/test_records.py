"""sogt.bop.records: the entry builders read back through their declared records, and the
declarations refuse bad entries with messages that name the file, image, instance and field."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sogt.bop import records
from sogt.errors import SogtError
from sogt.schema import plain

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def _info(**changes) -> dict:
    entry = {"bbox_obj": [1, 2, 30, 40], "bbox_visib": [3, 4, 10, 20], "px_count_all": 900,
             "px_count_valid": 880, "px_count_visib": 450, "visib_fract": 0.5}
    return {**entry, **changes}


def _model_info(**changes) -> dict:
    entry = {"diameter": 120.0, "min_x": -50.0, "min_y": -50.0, "min_z": -20.0,
             "size_x": 100.0, "size_y": 100.0, "size_z": 40.0}
    return {**entry, **changes}


def _refused(schema, obj, *words):
    with pytest.raises(SogtError) as exc:
        schema.decode(json.dumps(obj), "f.json")
    for word in words:
        assert word in str(exc.value), str(exc.value)


def test_gt_entry_reads_back_row_major():
    R = Rotation.from_euler("xyz", [10, -40, 75], degrees=True).as_matrix()
    t = np.array([12.5, -3.0, 812.25])
    gt = records.SCENE_GT.decode(json.dumps({"4": [records.gt_entry(R, t, 7)]}), "scene_gt.json")
    (inst,) = gt[4]
    assert inst.obj_id == 7
    # BOP's cam_R_m2c is R row by row: its second number is R[0, 1].
    assert inst.cam_R_m2c[1] == R[0, 1] and inst.cam_R_m2c[3] == R[1, 0]
    np.testing.assert_array_equal(np.reshape(inst.cam_R_m2c, (3, 3)), R)
    np.testing.assert_array_equal(inst.cam_t_m2c, t)


def test_camera_entry_and_camera_file_read_back():
    cam = records.SCENE_CAMERA.decode(json.dumps({"0": records.camera_entry(K, 0.1)}), "scene_camera.json")[0]
    np.testing.assert_array_equal(np.reshape(cam.cam_K, (3, 3)), K)
    assert cam.depth_scale == 0.1
    R_w2c, t_w2c = np.eye(3)[[1, 2, 0]], np.array([1.0, 2.0, 3.0])
    entry = records.camera_entry(K, 1.0, R_w2c, t_w2c)
    assert entry["cam_R_w2c"] == R_w2c.ravel().tolist() and entry["cam_t_w2c"] == [1.0, 2.0, 3.0]
    # scene_camera is an open format: the world pose is kept in the JSON and ignored by the record.
    assert records.IMAGE_CAMERA.decode(json.dumps(entry), "camera member").cam_K == K.ravel().tolist()
    f = records.CAMERA.decode(json.dumps(records.camera_file(K, 640, 480, 0.25)), "camera.json")
    assert (f.fx, f.fy, f.cx, f.cy) == (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    assert (f.width, f.height, f.depth_scale) == (640, 480, 0.25)


def test_empty_fragment_is_a_fragment_with_every_field():
    frag = records.empty_fragment()
    assert set(frag) == set(records.Fragment.__struct_fields__)
    assert plain(records.FRAGMENT.convert(frag, "fragment")) == frag
    frag["scene_gt_info"]["3"] = [_info()]
    assert records.FRAGMENT.decode(json.dumps(frag), "fragment").scene_gt_info[3][0].visib_fract == 0.5


def test_bad_scene_gt_entries_are_refused_where_they_are():
    good = records.gt_entry(np.eye(3), [0, 0, 500], 1)
    _refused(records.SCENE_GT, {"0": [good, {**good, "obj_id": -1}]}, "f.json", "image 0 gt 1", "obj_id")
    _refused(records.SCENE_GT, {"2": [{**good, "cam_t_m2c": [0, 0]}]}, "image 2 gt 0", "cam_t_m2c")
    _refused(records.SCENE_GT, {"0": [{**good, "cam_t_m2c": [0, 0, 1e300]}]}, "finite")
    _refused(records.SCENE_GT, {"img": [good]}, "'img'", "not a valid image id")
    _refused(records.SCENE_GT, {"0": [{k: v for k, v in good.items() if k != "obj_id"}]}, "lacks", "obj_id")
    with pytest.raises(SogtError, match="NaN"):
        records.SCENE_GT.decode('{"0": [{"cam_R_m2c": [1,0,0,0,1,0,0,0,1], "cam_t_m2c": [0,0,NaN], "obj_id": 1}]}',
                                "f.json")
    # An open record ignores keys it does not use.
    assert records.SCENE_GT.decode(json.dumps({"0": [{**good, "note": "x"}]}), "f.json")[0][0].obj_id == 1


def test_bad_gt_info_and_camera_entries_are_refused():
    _refused(records.SCENE_GT_INFO, {"0": [_info(visib_fract=1.5)]}, "image 0 gt 0", "visib_fract")
    _refused(records.SCENE_GT_INFO, {"0": [_info(bbox_visib=[0, 0, 1])]}, "bbox_visib")
    _refused(records.SCENE_GT_INFO, {"0": [_info(px_count_all=-1)]}, "px_count_all")
    _refused(records.SCENE_GT_INFO, {"0": [_info(px_count_visib=2.5)]}, "px_count_visib")
    _refused(records.SCENE_CAMERA, {"1": {"cam_K": K.ravel().tolist(), "depth_scale": 0}}, "image 1", "depth_scale")
    _refused(records.CAMERA, {"width": 0, "height": 480}, "width")
    _refused(records.IMAGE_SIZE, [640, records.MAX_IMAGE_SIDE + 1], "<= 65536")


def test_rigid_motion_problem_by_hand():
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("z", 120, degrees=True).as_matrix()
    m[:3, 3] = [1.0, 2.0, 3.0]
    assert records.rigid_motion_problem(m) is None
    # BOP's 6-decimal files: a rotation off by 1e-5 is still one.
    assert records.rigid_motion_problem(np.round(m, 6)) is None
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    assert "determinant" in records.rigid_motion_problem(mirror)
    assert "orthonormal" in records.rigid_motion_problem(np.diag([2.0, 1.0, 1.0, 1.0]))
    last = np.eye(4)
    last[3, 0] = 1.0
    assert "0 0 0 1" in records.rigid_motion_problem(last)


def test_models_info_symmetries():
    flip = np.diag([-1.0, -1.0, 1.0, 1.0]).ravel().tolist()  # 180 degrees about z
    info = records.MODELS_INFO.decode(json.dumps({"1": _model_info(symmetries_discrete=[flip]),
                                                  "2": _model_info()}), "models_info.json")
    assert info[1].symmetries_discrete == [flip] and info[2].symmetries_discrete == []
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0]).ravel().tolist()
    _refused(records.MODELS_INFO, {"1": _model_info(symmetries_discrete=[flip, mirror])},
             "obj 1", "symmetries_discrete[1]", "rotation")
    _refused(records.MODELS_INFO, {"4": _model_info(symmetries_continuous=[{"axis": [0, 0, 0], "offset": [0, 0, 0]}])},
             "obj 4", "axis must not be all zero")
    _refused(records.MODELS_INFO, {"1": _model_info(diameter=0.0)}, "diameter")


def test_rle_record_counts_must_cover_the_image():
    assert records.IMAGE_MASKS.decode(json.dumps({"0": {"counts": [1, 2, 3], "size": [2, 3]}}), "m")[0].size == [2, 3]
    _refused(records.IMAGE_MASKS, {"3": {"counts": [1, 2], "size": [2, 2]}}, "gt 3", "counts cover 3 pixels")
    _refused(records.IMAGE_MASKS, {"0": {"counts": [4], "size": [4]}}, "size")


def test_sogts_own_records_refuse_unknown_keys():
    with pytest.raises(SogtError, match="unknown key extra"):
        records.FRAGMENT.convert({**records.empty_fragment(), "extra": 1}, "fragment")
    report = {"settings": {}, "done": {"0": [1, 2]}, "errors": [], "low_iou": [], "no_pixels": []}
    assert records.TARGETS_REPORT.decode(json.dumps(report), "r").done == {0: [1, 2]}
    _refused(records.TARGETS_REPORT, {**report, "imgaes": 3}, "unknown key imgaes")
    entry = {"scene_id": 0, "im_id": 1, "gt_id": 2, "obj_id": 3, "iou": 1.2}
    _refused(records.TARGETS_REPORT, {**report, "low_iou": [entry]}, "iou")
    assert records.KEY_TO_SHARD.decode('{"000003_000001": 3}', "k") == {"000003_000001": 3}
    _refused(records.KEY_TO_SHARD, {"000003_000001": -3}, "000003_000001")
    _refused(records.KEY_TO_SHARD, {"000003_000001": "3"}, "expected a whole number")


def test_write_checks_before_writing(tmp_path):
    path = tmp_path / "scene_gt.json"
    with pytest.raises(SogtError, match="sogt would write a wrong"):
        records.SCENE_GT.write(path, {"0": [records.gt_entry(np.eye(3), [0, 0, 500], -2)]})
    assert not path.exists()
    entry = records.gt_entry(np.eye(3), [0, 0, 500], 2)
    records.SCENE_GT.write(path, {"0": [entry]})
    assert records.SCENE_GT.read(path, plain=True) == {"0": [entry]}
