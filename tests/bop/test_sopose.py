"""sogt.bop.sopose: SO-Pose's pickles written and read back (units, dtypes, boxes), their
numpy-1 class names, the targets rebuilt from them, and the refusal of pickles that could
run code or are not target pickles."""

import os
import pickle
import pickletools

import imageio.v3 as iio
import numpy as np
import pytest

from sogt.bop import paths, records
from sogt.bop.scenewise import SceneReader
from sogt.bop.sopose import (pickle_targets, read_crop, read_pickle, sopose_pickle, sopose_target,
                             write_sopose_pickles)
from sogt.errors import SogtError

XYXY = [3, 1, 6, 3]  # inclusive: a 4 x 3 crop
IMAGE = (10, 5)  # width, height


def _crop(channels, seed=0, zero_first_column=True):
    h, w = XYXY[3] - XYXY[1] + 1, XYXY[2] - XYXY[0] + 1
    crop = np.random.default_rng(seed).uniform(-80.0, 80.0, (h, w, channels))
    if zero_first_column:
        crop[:, 0] = 0.0  # outside the mask
    return crop


def _write(tmp_path, p0=None, q6=None):
    p0 = _crop(3) if p0 is None else p0
    q6 = _crop(6, 1) if q6 is None else q6
    xyz, q0 = tmp_path / "xyz_crop" / "a-xyz.pkl", tmp_path / "Q0" / "a-Q0.pkl"
    write_sopose_pickles(xyz, q0, [np.int64(a) for a in XYXY], p0, q6)
    return xyz, q0, p0, q6


def _globals(data: bytes) -> list[str]:
    return [arg for op, arg, _ in pickletools.genops(data) if op.name == "GLOBAL"]


def test_pickles_read_back_in_metres_and_loaders_dtypes(tmp_path):
    xyz, q0, p0, q6 = _write(tmp_path)
    xyxy, crop = read_crop(xyz, "xyz", IMAGE)
    assert xyxy == XYXY and all(type(a) is int for a in xyxy)
    assert crop.dtype == np.float16 and crop.shape == (3, 4, 3)
    np.testing.assert_allclose(crop, p0 / 1000.0, atol=1e-4)
    xyxy, occ = read_crop(q0, "q0", IMAGE)
    assert xyxy == XYXY and occ.dtype == np.float32
    np.testing.assert_array_equal(occ, (q6 * 1e-3).astype(np.float32))
    # As SO-Pose's loader reads them: a plain pickle.load of a dict with its keys.
    with open(q0, "rb") as f:
        raw = pickle.load(f)
    assert set(raw) == {"occ_crop", "xyxy"} and raw["xyxy"] == XYXY


def test_pickles_name_numpy_1_classes():
    data = sopose_pickle({"xyz_crop": np.zeros((2, 2, 3), np.float16), "xyxy": [0, 0, 1, 1]})
    names = _globals(data)
    assert names and all(not n.startswith("numpy._core") for n in names)
    assert "numpy.core.multiarray _reconstruct" in names
    out = read_pickle(data, "mem")
    np.testing.assert_array_equal(out["xyz_crop"], np.zeros((2, 2, 3), np.float16))


class _RunsCode:
    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):
        return os.mkdir, (str(self.flag),)


def test_a_pickle_that_would_run_code_is_refused_unrun(tmp_path):
    flag = tmp_path / "ran"
    data = pickle.dumps({"xyz_crop": _RunsCode(flag), "xyxy": [0, 0, 0, 0]}, protocol=3)
    with pytest.raises(SogtError, match=r"refused pickle evil.pkl: it names (posix|nt)\.mkdir"):
        read_pickle(data, "evil.pkl")
    assert not flag.exists()
    path = tmp_path / "evil.pkl"
    path.write_bytes(data)
    with pytest.raises(SogtError, match="refused pickle"):
        read_crop(path, "xyz")
    assert not flag.exists()


def test_object_arrays_and_junk_are_refused():
    data = pickle.dumps({"xyz_crop": np.array([1, "x"], dtype=object), "xyxy": [0, 0, 0, 0]}, protocol=3)
    with pytest.raises(SogtError, match="object array"):
        read_pickle(data, "obj.pkl")
    with pytest.raises(SogtError, match="refused pickle junk"):
        read_pickle(b"\x80\x03not a pickle", "junk")
    with pytest.raises(SogtError, match="cannot read pickle empty"):
        read_pickle(b"", "empty")


@pytest.mark.parametrize("obj, words", [
    ({"occ_crop": np.zeros((3, 4, 6), np.float32), "xyxy": XYXY}, "not a xyz target pickle"),  # the other kind
    ({"xyz_crop": np.zeros((3, 4, 6), np.float32), "xyxy": XYXY}, "not a xyz target pickle"),  # 6 channels
    ({"xyz_crop": np.zeros((3, 4, 3), np.int32), "xyxy": XYXY}, "not a xyz target pickle"),
    ({"xyz_crop": np.zeros((3, 4, 3), np.float16), "xyxy": [3, 1, 6]}, "not a xyz target pickle"),
    ({"xyz_crop": np.zeros((3, 4, 3), np.float16), "xyxy": [True, 1, 6, 3]}, "not a xyz target pickle"),
    ([np.zeros((3, 4, 3))], "not a xyz target pickle"),
    ({"xyz_crop": np.zeros((3, 4, 3), np.float16), "xyxy": [3, 1, 12, 3]}, "is not inside the 10x5 image"),
    ({"xyz_crop": np.zeros((3, 4, 3), np.float16), "xyxy": [6, 1, 3, 3]}, "is not inside"),
    ({"xyz_crop": np.zeros((2, 4, 3), np.float16), "xyxy": XYXY}, "does not fill its xyxy box"),
    ({"xyz_crop": np.full((3, 4, 3), np.nan, np.float16), "xyxy": XYXY}, "NaN"),
])
def test_read_crop_refuses_what_is_not_a_target(obj, words):
    with pytest.raises(SogtError, match=words):
        read_crop(sopose_pickle(obj), "xyz", IMAGE, "t.pkl")


def test_pickle_targets_rebuild_masks_and_validity(tmp_path):
    p0 = _crop(3)
    q6 = _crop(6, 1, zero_first_column=False)
    q6[0, 1, 2:4] = 0.0  # the y plane invalid at one pixel
    xyz, q0, _, _ = _write(tmp_path, p0, q6)
    visible = np.zeros(IMAGE[::-1], bool)
    visible[1:3, :] = True  # rows 1, 2 of the image: the crop's first two rows
    tg = pickle_targets(xyz.read_bytes(), q0.read_bytes(), visible, 4, 9, ("x.pkl", "q.pkl"))
    assert (tg.gt_id, tg.obj_id, tg.xyxy, tg.image_size) == (4, 9, XYXY, IMAGE)
    full = np.ones((3, 4), bool)
    full[:, 0] = False
    np.testing.assert_array_equal(tg.mask_full, full)
    np.testing.assert_array_equal(tg.mask_visib, full & (np.arange(3) < 2)[:, None])
    np.testing.assert_allclose(tg.p0, p0, atol=0.05)  # float16 metres back in mm
    np.testing.assert_allclose(tg.q6, q6, atol=1e-4)
    valid = np.ones((3, 4, 3), bool)
    valid[0, 1, 1] = False
    np.testing.assert_array_equal(tg.valid, valid)


def test_pickle_targets_refuse_boxes_that_differ(tmp_path):
    xyz, _, _, _ = _write(tmp_path)
    other = sopose_pickle({"occ_crop": np.zeros((3, 4, 6), np.float32), "xyxy": [2, 1, 5, 3]})
    with pytest.raises(SogtError, match=r"q\.pkl: its box \[2, 1, 5, 3\] is not the xyz crop's \[3, 1, 6, 3\]"):
        pickle_targets(xyz, other, np.ones(IMAGE[::-1], bool), 0, 1, ("", "q.pkl"))
    with pytest.raises(SogtError, match="not inside the 5x5 image"):
        pickle_targets(xyz, other, np.ones((5, 5), bool), 0, 1)


def test_sopose_target_reads_the_splits_pickles_and_mask_visib(tmp_path):
    split = tmp_path / "train_pbr"
    sdir = paths.scene_dir(split, 2)
    records.SCENE_CAMERA.write(sdir / paths.SCENE_CAMERA, {"5": records.camera_entry(np.diag([50.0, 50.0, 1.0]), 1.0)})
    records.SCENE_GT.write(sdir / paths.SCENE_GT, {"5": [records.gt_entry(np.eye(3), [0, 0, 500], 3)]})
    visible = np.zeros(IMAGE[::-1], bool)
    visible[2:, 4:] = True
    mask = paths.mask_path(sdir, 5, 0)
    mask.parent.mkdir(parents=True)
    iio.imwrite(mask, visible.astype(np.uint8) * 255)
    p0, q6 = _crop(3), _crop(6, 1)
    write_sopose_pickles(paths.xyz_pkl_path(split, 2, 5, 0), paths.q0_pkl_path(split, 2, 5, 0), XYXY, p0, q6)
    tg = sopose_target(split, SceneReader(sdir), 5, 0, 3)
    assert tg.xyxy == XYXY and tg.obj_id == 3 and tg.image_size == IMAGE
    np.testing.assert_array_equal(tg.mask_visib, visible[1:4, 3:7] & tg.mask_full)
