"""sogt.catalog.presets: the BOP datasets' objects, cameras and download hints, against the
values BOP publishes (camera.json of lm and ycbv, the LM-O object list)."""

import numpy as np
import pytest

from sogt.catalog.presets import PRESETS


def test_cameras_are_bops():
    # BOP's lm/camera.json and ycbv/camera.json (fx, fy, cx, cy), typed in from the datasets.
    published = {"lm": (572.4114, 573.57043, 325.2611, 242.04899), "ycbv": (1066.778, 1067.487, 312.9869, 241.3109)}
    for name, (fx, fy, cx, cy) in published.items():
        K = PRESETS[name].K_array
        np.testing.assert_array_equal(K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
        assert K.dtype == np.float64 and (PRESETS[name].width, PRESETS[name].height) == (640, 480)
    np.testing.assert_array_equal(PRESETS["lmo"].K_array, PRESETS["lm"].K_array)


def test_k_array_is_a_fresh_array_each_time():
    K = PRESETS["lm"].K_array
    K[0, 0] = 1.0
    assert PRESETS["lm"].K_array[0, 0] == pytest.approx(572.4114)


def test_object_lists():
    lm, lmo, ycbv = PRESETS["lm"], PRESETS["lmo"], PRESETS["ycbv"]
    assert lm.obj_ids == list(range(1, 16)) and ycbv.obj_ids == list(range(1, 22))
    assert lmo.obj_ids == [1, 5, 6, 8, 9, 10, 11, 12]  # LM-O's eight annotated objects
    assert all(lmo.names[i] == lm.names[i] for i in lmo.obj_ids)
    assert (lm.names[1], lm.names[10], ycbv.names[1], ycbv.names[21]) == (
        "ape", "eggbox", "002_master_chef_can", "061_foam_brick")
    for preset in PRESETS.values():
        assert set(preset.symmetric_ids) <= set(preset.obj_ids), preset.name
        lo, hi = preset.camera_radius_mm
        assert 0 < lo < hi
    assert [PRESETS[n].names[i] for n in ("lm", "lmo") for i in PRESETS[n].symmetric_ids] == [
        "bowl", "cup", "eggbox", "glue", "eggbox", "glue"]


def test_download_hint_names_the_zip_and_where_to_unzip_it():
    hint = PRESETS["ycbv"].download_hint("/data/bop")
    assert "download ycbv_models.zip from https://bop.felk.cvut.cz/datasets/" in hint
    assert "/data/bop/ycbv/models/models_info.json exists" in hint
    assert "$SOGT_BOP_ROOT/lm/models/models_info.json" in PRESETS["lm"].download_hint(None)
    assert "\n" not in hint


def test_presets_are_frozen():
    with pytest.raises(AttributeError):
        PRESETS["lm"].width = 1
