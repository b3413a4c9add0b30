"""sogt.bop.wds: a scene folder written as a shard and read back (member names, bytes, the
JSON and RLE members against the scene's files), reproducible bytes, key_to_shard.json, and
the refusal of shards a reader must not trust."""

import io
import json
import tarfile

import imageio.v3 as iio
import numpy as np
import pytest

from sogt.bop import paths, records
from sogt.bop.rle import rle_to_binary_mask
from sogt.bop.wds import MAX_MEMBER_BYTES, check_shard, read_shard, write_key_to_shard, write_scene_shard
from sogt.errors import SogtError
from sogt.fileio import json_bytes

W, H = 6, 4


def _scene(split, scene_id=3, images=None):
    """A scene folder with images {im_id: n instances}: PNG rgb/depth/masks and, as opaque
    bytes, each instance's targets in both layouts except gt 1's pickles."""
    images = images or {0: 2, 7: 1}
    sdir = paths.scene_dir(split, scene_id)
    rng = np.random.default_rng(scene_id)
    gt, cam, info = {}, {}, {}
    for im_id, n in images.items():
        rgb = paths.rgb_path(sdir, im_id, "png")
        for path, image in ((rgb, rng.integers(0, 256, (H, W, 3), dtype=np.uint8)),
                            (paths.depth_path(sdir, im_id), rng.integers(0, 9999, (H, W), dtype=np.uint16))):
            path.parent.mkdir(parents=True, exist_ok=True)
            iio.imwrite(path, image)
        for g in range(n):
            for kind in paths.MASK_KINDS:
                p = paths.mask_path(sdir, im_id, g, kind)
                p.parent.mkdir(parents=True, exist_ok=True)
                iio.imwrite(p, (rng.random((H, W)) < 0.5).astype(np.uint8) * 255)
            for p in paths.target_paths(split, scene_id, im_id, g, "both" if g != 1 else "sogt"):
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(f"{p.name} bytes".encode())
        gt[str(im_id)] = [records.gt_entry(np.eye(3), [g, 0, 500], g + 1) for g in range(n)]
        cam[str(im_id)] = records.camera_entry(np.diag([50.0, 50.0, 1.0]), 0.1)
        info[str(im_id)] = [{"bbox_obj": [0, 0, 2, 2], "bbox_visib": [0, 0, 1, 1], "px_count_all": 4,
                             "px_count_valid": 4, "px_count_visib": 1, "visib_fract": 0.25}] * n
    records.SCENE_CAMERA.write(sdir / paths.SCENE_CAMERA, cam)
    records.SCENE_GT_INFO.write(sdir / paths.SCENE_GT_INFO, info)
    records.SCENE_GT.write(sdir / paths.SCENE_GT, gt)
    return sdir


def test_a_shard_holds_every_file_of_the_scene_under_its_member_names(tmp_path):
    split = tmp_path / "train_pbr"
    sdir = _scene(split, images={7: 1, 0: 2, 12: 0})
    shard = tmp_path / "wds" / paths.shard_name(3)
    keys = write_scene_shard(split, sdir, shard, "both")
    assert keys == ["000003_000000", "000003_000007", "000003_000012"]
    got = dict(read_shard(shard))
    assert list(got) == keys
    per_image = ["rgb.png", "depth.png", "camera.json", "gt.json", "gt_info.json", "mask.json", "mask_visib.json"]
    assert sorted(got["000003_000000"]) == sorted(per_image + ["target_000000.exr", "xyz_000000.pkl",
                                                                "q0_000000.pkl", "target_000001.exr"])
    assert sorted(got["000003_000012"]) == sorted(per_image)
    assert check_shard(shard) == sum(len(r) for r in got.values())
    for key, record in got.items():
        scene_id, im_id = paths.parse_key(key)
        assert record["rgb.png"] == paths.rgb_path(sdir, im_id, "png").read_bytes()
        assert record["depth.png"] == paths.depth_path(sdir, im_id).read_bytes()
        gt = records.IMAGE_GT.decode(record["gt.json"], key)
        assert [g.obj_id for g in gt] == [g + 1 for g in range(len(gt))]
        assert records.IMAGE_CAMERA.decode(record["camera.json"], key).depth_scale == 0.1
        assert len(records.IMAGE_GT_INFO.decode(record["gt_info.json"], key)) == len(gt)
        for kind, suffix in paths.MASK_MEMBERS.items():
            rles = records.IMAGE_MASKS.decode(record[suffix], key)
            assert sorted(rles) == list(range(len(gt)))
            for g, rle in rles.items():
                png = iio.imread(paths.mask_path(sdir, im_id, g, kind)) > 0
                np.testing.assert_array_equal(rle_to_binary_mask({"counts": rle.counts, "size": rle.size}), png)
        for suffix, data in record.items():
            if suffix.startswith(("target_", "xyz_", "q0_")):
                assert data.endswith(b" bytes")  # the target file's own bytes


def test_each_layout_carries_only_its_targets_and_bytes_repeat(tmp_path):
    split = tmp_path / "train_pbr"
    sdir = _scene(split)
    for layout, extra in (("sogt", {"target_000000.exr", "target_000001.exr"}),
                          ("sopose", {"xyz_000000.pkl", "q0_000000.pkl"})):
        shard = tmp_path / f"{layout}.tar"
        write_scene_shard(split, sdir, shard, layout)
        record = dict(read_shard(shard))["000003_000000"]
        assert {s for s in record if s.startswith(("target_", "xyz_", "q0_"))} == extra
    write_scene_shard(split, sdir, tmp_path / "again.tar", "sopose")
    # Fixed member metadata: the same scene gives the same bytes.
    assert (tmp_path / "again.tar").read_bytes() == (tmp_path / "sopose.tar").read_bytes()


def test_a_scene_without_an_image_file_is_refused(tmp_path):
    split = tmp_path / "train_pbr"
    sdir = _scene(split)
    paths.rgb_path(sdir, 7, "png").unlink()
    shard = tmp_path / "s.tar"
    with pytest.raises(SogtError, match="no image 7 in .* for its shard"):
        write_scene_shard(split, sdir, shard, "sogt")
    assert not shard.exists()


def test_key_to_shard_is_write_jsons_bytes(tmp_path):
    keys = {0: ["000000_000000", "000000_000001"], 1: [], 2: ["000002_000005"]}
    path = tmp_path / paths.KEY_TO_SHARD
    write_key_to_shard(path, range(3), keys.__getitem__)
    expected = {k: s for s, ks in keys.items() for k in ks}
    assert path.read_bytes() == json_bytes(expected)
    write_key_to_shard(path, range(0), keys.__getitem__)
    assert path.read_bytes() == json_bytes({}) and json.loads(path.read_text()) == {}


def _tar(path, members):
    """A tar of (TarInfo fields, data) pairs, written by hand."""
    with tarfile.open(path, "w") as tar:
        for fields, data in members:
            info = tarfile.TarInfo(fields.pop("name"))
            for k, v in fields.items():
                setattr(info, k, v)
            info.size = len(data) if info.isfile() else 0
            tar.addfile(info, io.BytesIO(data) if info.isfile() else None)
    return path


KEY = "000001_000002"


@pytest.mark.parametrize("members, words", [
    ([({"name": f"{KEY}.gt.json"}, b"[]"), ({"name": f"{KEY}.gt.json"}, b"[]")], "two members are named"),
    ([({"name": f"{KEY}.rgb.png", "type": tarfile.SYMTYPE, "linkname": "/etc/passwd"}, b"")], "not a plain file"),
    ([({"name": f"{KEY}.d", "type": tarfile.DIRTYPE}, b"")], "not a plain file"),
    ([({"name": f"../{KEY}.gt.json"}, b"[]")], "is a path"),
    ([({"name": f"x/{KEY}.gt.json"}, b"[]")], "is a path"),
    ([({"name": "1_2.gt.json"}, b"[]")], "not named SSSSSS_IIIIII.SUFFIX"),
    ([({"name": KEY}, b"[]")], "not named SSSSSS_IIIIII.SUFFIX"),
])
def test_members_a_reader_must_not_trust_are_refused(tmp_path, members, words):
    shard = _tar(tmp_path / "bad.tar", members)
    with pytest.raises(SogtError, match=words):
        check_shard(shard)
    with pytest.raises(SogtError, match=words):
        list(read_shard(shard))


def test_truncated_oversized_and_non_tar_shards(tmp_path):
    good = _tar(tmp_path / "good.tar", [({"name": f"{KEY}.rgb.png"}, bytes(3000)), ({"name": f"{KEY}.gt.json"}, b"[]")])
    assert check_shard(good) == 2
    assert [(k, sorted(r)) for k, r in read_shard(good)] == [(KEY, ["gt.json", "rgb.png"])]
    cut = tmp_path / "cut.tar"
    cut.write_bytes(good.read_bytes()[:2048])  # inside the first member's data
    with pytest.raises(SogtError, match="truncated"):
        check_shard(cut)
    with pytest.raises(SogtError, match="truncated or not a tar file"):
        list(read_shard(cut))
    # A header that claims more than a member may hold is refused before its data is read.
    info = tarfile.TarInfo(f"{KEY}.rgb.png")
    info.size = MAX_MEMBER_BYTES + 1
    big = tmp_path / "big.tar"
    with open(big, "wb") as f:
        f.write(info.tobuf(format=tarfile.USTAR_FORMAT))
        f.truncate(512 + MAX_MEMBER_BYTES + 512 + 1024)  # sparse: its data, padded, and the end blocks
    with pytest.raises(SogtError, match="more than a member may"):
        check_shard(big)
    with pytest.raises(SogtError, match="more than a member may"):
        list(read_shard(big))
    junk = tmp_path / "junk.tar"
    junk.write_bytes(b"not a tar" * 100)
    with pytest.raises(SogtError, match="truncated or not a tar file"):
        check_shard(junk)
    with pytest.raises(SogtError):
        list(read_shard(tmp_path / "missing.tar"))
