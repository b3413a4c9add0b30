"""Webdataset shards of BOP scenes: one tar per scene folder, written and read here.

Members are named as in BOP-imagewise (KEY.rgb.jpg, KEY.depth.png, KEY.camera.json,
KEY.gt.json, KEY.gt_info.json, KEY.mask.json, KEY.mask_visib.json), with the targets as extra
members (KEY.target_GGGGGG.exr, or KEY.xyz_GGGGGG.pkl and KEY.q0_GGGGGG.pkl); KEY =
SSSSSS_IIIIII. Every name comes from `paths`.
"""

from __future__ import annotations

import io
import tarfile
from pathlib import Path
from typing import Iterator

from ..errors import SogtError
from ..fileio import MAX_IMAGE_BYTES, MAX_TARGET_BYTES, atomic_path, json_text, read_bytes, regular_file
from . import paths, records
from .rle import binary_mask_to_rle
from .scenewise import read_mask


def _json(obj) -> bytes:
    return json_text(obj).encode()


def _add(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    # Fixed metadata, so the same content always gives the same bytes.
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = len(data), 0, 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    tar.addfile(info, io.BytesIO(data))


def write_scene_shard(split_path: Path, scene_dir: Path, shard_path: Path, layout: str) -> list[str]:
    """Write one scene folder as a shard, atomically; returns the keys it holds."""
    scene = scene_entries(scene_dir)
    keys = []
    with atomic_path(shard_path) as tmp:
        with tarfile.open(tmp, "w", format=tarfile.USTAR_FORMAT) as tar:
            for im in sorted(scene[0], key=int):
                key = paths.image_key(int(scene_dir.name), int(im))
                keys.append(key)
                for suffix, data in image_members(split_path, scene_dir, int(im), scene, layout):
                    _add(tar, paths.member_name(key, suffix), data)
    return keys


def scene_entries(scene_dir: Path) -> tuple[dict, dict, dict]:
    """A scene's scene_gt, scene_camera and scene_gt_info, as plain JSON keyed by image id."""
    return (records.SCENE_GT.read(scene_dir / paths.SCENE_GT, plain=True),
            records.SCENE_CAMERA.read(scene_dir / paths.SCENE_CAMERA, plain=True),
            records.SCENE_GT_INFO.read(scene_dir / paths.SCENE_GT_INFO, plain=True))


def image_members(split_path: Path, scene_dir: Path, im_id: int, scene: tuple[dict, dict, dict],
                  layout: str) -> Iterator[tuple[str, bytes]]:
    """(member suffix, bytes) of one image's members, in shard order, from its folder's files
    and `scene_entries`; the targets of `layout` that exist."""
    gt, cam, info = scene
    im, scene_id = str(im_id), int(scene_dir.name)
    rgb = paths.find_rgb(scene_dir, im_id)
    if rgb is None:
        raise SogtError(f"no image {im_id} in {scene_dir} for its shard")
    yield f"{paths.RGB_MEMBER}{rgb.suffix}", read_bytes(rgb, "RGB image", MAX_IMAGE_BYTES)
    yield paths.DEPTH_MEMBER, read_bytes(paths.depth_path(scene_dir, im_id), "depth image", MAX_IMAGE_BYTES)
    yield paths.CAMERA_MEMBER, _json(cam[im])
    yield paths.GT_MEMBER, _json(gt[im])
    yield paths.GT_INFO_MEMBER, _json(info[im])
    for kind, suffix in paths.MASK_MEMBERS.items():
        rles = {str(g): binary_mask_to_rle(read_mask(paths.mask_path(scene_dir, im_id, g, kind)))
                for g in range(len(gt[im]))}
        yield suffix, _json(rles)
    for g in range(len(gt[im])):
        extra = []
        if paths.has_exr(layout):
            extra.append((paths.target_member(g), paths.target_exr_path(scene_dir, im_id, g)))
        if paths.has_pickles(layout):
            extra += [(paths.xyz_member(g), paths.xyz_pkl_path(split_path, scene_id, im_id, g)),
                      (paths.q0_member(g), paths.q0_pkl_path(split_path, scene_id, im_id, g))]
        for suffix, path in extra:
            if path.exists():
                yield suffix, read_bytes(path, "target", MAX_TARGET_BYTES)


def shards_owner(dataset_dir: Path) -> tuple[str | None, str | None]:
    """(split, layout) of DATASET/wds/'s shards: its shards.json, else a sogt render's
    manifest (renders before shards.json), else (None, None)."""
    info = dataset_dir / paths.WDS_DIR / paths.SHARDS_INFO
    if info.is_file():
        recorded = records.SHARDS_INFO.read(info)
        return recorded.split, recorded.layout
    manifest = dataset_dir / paths.RENDER_MANIFEST
    if manifest.is_file():
        recorded = records.RENDER_MANIFEST.read(manifest)
        if paths.has_shards(str(recorded.get("format", ""))) or (dataset_dir / paths.WDS_DIR).is_dir():
            return recorded.get("split"), recorded.get("layout")
    return None, None


def write_shards_info(wds: Path, split: str, layout: str) -> None:
    records.SHARDS_INFO.write(wds / paths.SHARDS_INFO, {"split": split, "layout": layout})


def write_shards_index(wds: Path, scenes: list) -> int:
    """key_to_shard.json for those of `scenes` (SceneReaders) whose shard is in `wds`;
    returns how many those are."""
    kept = {s.scene_id: s for s in scenes if (wds / paths.shard_name(s.scene_id)).is_file()}
    write_key_to_shard(wds / paths.KEY_TO_SHARD, sorted(kept),
                       lambda scene: [paths.image_key(scene, i) for i in kept[scene].im_ids])
    return len(kept)


def write_key_to_shard(path: Path, scenes, keys_of) -> None:
    """key_to_shard.json: {KEY: shard index} for the scenes (keys_of(scene) lists a scene's
    keys), streamed so that a plan of millions of images needs no dict of them. The bytes are
    those of `write_json` with sorted keys (KEYs sort by scene, then image)."""
    with atomic_path(path) as tmp, open(tmp, "w") as out:
        sep = "{\n"
        for scene in scenes:
            for key in keys_of(scene):
                out.write(f'{sep}  "{key}": {scene}')
                sep = ",\n"
        out.write("{}\n" if sep == "{\n" else "\n}\n")


# The largest member sogt reads (an image, a target EXR); a larger one is not sogt's.
MAX_MEMBER_BYTES = 1 << 28


def _check_member(shard: Path, member: tarfile.TarInfo, seen: set) -> tuple[str, str]:
    """(KEY, suffix) of a shard member; SogtError unless it is a plain file named KEY.SUFFIX,
    of at most MAX_MEMBER_BYTES, whose name is not in `seen` (to which it is added)."""
    name = member.name
    if name in seen:
        raise SogtError(f"{shard}: two members are named '{name}' (a reader would keep either; refused)")
    seen.add(name)
    if member.size > MAX_MEMBER_BYTES:
        raise SogtError(f"{shard}: member '{name}' holds {member.size} bytes, more than a member may "
                        f"({MAX_MEMBER_BYTES})")
    if not member.isfile():
        raise SogtError(f"{shard}: member '{name}' is not a plain file (links and folders are refused)")
    if "/" in name or "\\" in name or ".." in name:
        raise SogtError(f"{shard}: member name '{name}' is a path, not KEY.SUFFIX (refused)")
    key, suffix = paths.split_member(name)
    if paths.parse_key(key) is None or not suffix:
        raise SogtError(f"{shard}: member '{name}' is not named SSSSSS_IIIIII.SUFFIX")
    return key, suffix


def _tar_error(path: Path, exc: Exception) -> SogtError:
    # A missing or special file was refused by regular_file before tarfile opened it.
    return SogtError(f"{path} is truncated or not a tar file ({exc})")


def check_shard(path: str | Path) -> int:
    """Check a shard's member list without reading the members' data (`read_shard`'s rules,
    and every member's data within the file); returns how many members it holds."""
    path = Path(path)
    size = regular_file(path, "shard").stat().st_size
    try:
        with tarfile.open(path, "r:") as tar:
            members = tar.getmembers()
    except (tarfile.TarError, EOFError, OSError) as exc:
        raise _tar_error(path, exc) from None
    seen: set = set()
    for member in members:
        _check_member(path, member, seen)
        if member.offset_data + member.size > size:
            raise SogtError(f"{path} is truncated (member '{member.name}' ends past the end of the file)")
    return len(members)


def read_shard(path: str | Path) -> Iterator[tuple[str, dict[str, bytes]]]:
    """(KEY, {member suffix: bytes}) of each image in a shard, in the shard's order.

    Only plain files named KEY.SUFFIX are accepted: a link, a folder, an absolute name, a
    name with '..' or one that is no sogt key, and a truncated or corrupt tar raise SogtError.
    """
    path = Path(path)
    key, record, seen = None, {}, set()
    regular_file(path, "shard")
    try:
        with tarfile.open(path, "r|") as tar:
            for member in tar:
                member_key, suffix = _check_member(path, member, seen)
                if member_key != key:
                    if key is not None:
                        yield key, record
                    key, record = member_key, {}
                data = tar.extractfile(member).read()
                if len(data) != member.size:
                    raise tarfile.ReadError("unexpected end of data")
                record[suffix] = data
    except (tarfile.TarError, EOFError, OSError) as exc:
        raise _tar_error(path, exc) from None
    if key is not None:
        yield key, record
