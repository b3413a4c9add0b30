"""sogt.bop.targets_exr: a target EXR written and read back (crop window, channels, dtype,
header ids), partial reads, and the refusal of EXRs that are not sogt's targets."""

import numpy as np
import OpenEXR
import pytest

from sogt.bop.targets_exr import PARTS, read_target_exr, write_target_exr
from sogt.errors import SogtError
from sogt.gt.targets import InstanceTargets

XYXY = [5, 2, 11, 5]  # inclusive: 7 wide, 4 high
SIZE = (16, 9)


def _target(seed=0) -> InstanceTargets:
    rng = np.random.default_rng(seed)
    h, w = XYXY[3] - XYXY[1] + 1, XYXY[2] - XYXY[0] + 1
    full = rng.random((h, w)) < 0.8
    visib = full & (rng.random((h, w)) < 0.6)
    valid = rng.random((h, w, 3)) < 0.5
    p0 = np.where(full[..., None], rng.uniform(-60, 60, (h, w, 3)), 0.0)
    q6 = np.where(np.repeat(valid, 2, axis=-1), rng.uniform(-60, 60, (h, w, 6)), 0.0)
    return InstanceTargets(3, 12, list(XYXY), p0, full, visib, q6=q6, valid=valid)


def _header(path):
    with OpenEXR.File(str(path)) as exr:
        return dict(exr.header())


@pytest.mark.parametrize("dtype, ftype", [("float32", np.float32), ("float16", np.float16)])
def test_round_trip_in_the_written_float_type(tmp_path, dtype, ftype):
    tg = _target()
    path = tmp_path / "targets" / "000004_000003.exr"
    write_target_exr(path, tg, SIZE, scene_id=7, im_id=4, dtype=dtype)
    back = read_target_exr(path)
    assert (back.gt_id, back.obj_id, back.xyxy, back.image_size) == (3, 12, XYXY, SIZE)
    for name in ("p0", "q6"):
        arr = getattr(back, name)
        assert arr.dtype == ftype
        np.testing.assert_array_equal(arr, getattr(tg, name).astype(ftype))  # exact in the stored type
    for name in ("valid", "mask_full", "mask_visib"):
        assert getattr(back, name).dtype == bool
        np.testing.assert_array_equal(getattr(back, name), getattr(tg, name))
    header = _header(path)
    assert (header["sogt_scene_id"], header["sogt_im_id"], header["sogt_units"]) == (7, 4, "mm")
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # written atomically: no temporary left


def test_reading_some_parts_leaves_the_others_none(tmp_path):
    tg = _target(1)
    path = tmp_path / "t.exr"
    write_target_exr(path, tg, SIZE, 0, 0)
    back = read_target_exr(path, parts=("p0", "mask_visib"))
    assert back.q6 is None and back.valid is None and back.mask_full is None
    np.testing.assert_array_equal(back.p0, tg.p0.astype(np.float32))
    np.testing.assert_array_equal(back.mask_visib, tg.mask_visib)
    assert set(PARTS) == {"p0", "q6", "valid", "mask_full", "mask_visib"}


def test_a_crop_at_the_image_corners(tmp_path):
    # A one-pixel crop in the last pixel, and one spanning the whole image.
    for xyxy in ([SIZE[0] - 1, SIZE[1] - 1, SIZE[0] - 1, SIZE[1] - 1], [0, 0, SIZE[0] - 1, SIZE[1] - 1]):
        h, w = xyxy[3] - xyxy[1] + 1, xyxy[2] - xyxy[0] + 1
        ones = np.ones((h, w), bool)
        tg = InstanceTargets(0, 1, xyxy, np.full((h, w, 3), 2.5), ones, ones, q6=np.zeros((h, w, 6)),
                             valid=np.zeros((h, w, 3), bool))
        write_target_exr(tmp_path / "c.exr", tg, SIZE, 0, 0)
        back = read_target_exr(tmp_path / "c.exr")
        assert back.xyxy == xyxy and back.p0.shape == (h, w, 3) and (back.p0 == 2.5).all()


def _raw_exr(path, channels, **header):
    base = {"compression": OpenEXR.NO_COMPRESSION, "type": OpenEXR.scanlineimage,
            "dataWindow": (np.array([0, 0], np.int32), np.array([3, 2], np.int32)),
            "displayWindow": (np.array([0, 0], np.int32), np.array([3, 2], np.int32)),
            "sogt_units": "mm", "sogt_obj_id": 1, "sogt_gt_id": 0}
    base.update(header)
    with OpenEXR.File(base, channels) as exr:
        exr.write(str(path))


def _channels(drop=()):
    names = ("P.X", "P.Y", "P.Z", "Qx.y", "Qx.z", "Qy.x", "Qy.z", "Qz.x", "Qz.y", "valid.x", "valid.y", "valid.z",
             "mask.full", "mask.visib")
    return {n: np.zeros((3, 4), np.float32) for n in names if n not in drop}


def test_exrs_that_are_not_sogt_targets_are_refused(tmp_path):
    path = tmp_path / "x.exr"
    _raw_exr(path, _channels())
    assert read_target_exr(path).xyxy == [0, 0, 3, 2]  # the hand-made file is a valid target...
    _raw_exr(path, _channels(drop=("P.Z",)))
    with pytest.raises(SogtError, match="lacks the channel P.Z of its crop"):
        read_target_exr(path)
    assert read_target_exr(path, parts=("q6",)).q6.shape == (3, 4, 6)  # ...which only p0 needs
    _raw_exr(path, _channels(), sogt_units="m")
    with pytest.raises(SogtError, match="is not in mm"):
        read_target_exr(path)
    _raw_exr(path, _channels(), displayWindow=(np.array([0, 0], np.int32), np.array([2, 2], np.int32)))
    with pytest.raises(SogtError, match=r"crop \[0, 0, 3, 2\] lies outside its 3x3 image"):
        read_target_exr(path)
    _raw_exr(path, {n: np.zeros((3, 4), np.uint32) if n == "P.X" else c for n, c in _channels().items()})
    with pytest.raises(SogtError, match="lacks the channel P.X of its crop, as float"):
        read_target_exr(path)


def test_a_file_without_ids_or_not_an_exr_cannot_be_read(tmp_path):
    path = tmp_path / "x.exr"
    with OpenEXR.File({"type": OpenEXR.scanlineimage, "sogt_units": "mm"}, _channels()) as exr:
        exr.write(str(path))
    with pytest.raises(SogtError, match="cannot read target EXR"):
        read_target_exr(path)  # no sogt_obj_id / sogt_gt_id
    path.write_bytes(b"v/1\x01" + bytes(200))
    with pytest.raises(SogtError, match="cannot read target EXR"):
        read_target_exr(path)
    with pytest.raises(SogtError):
        read_target_exr(tmp_path / "missing.exr")
