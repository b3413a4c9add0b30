"""Every bad input: exit code 2, one line on stderr naming the file or option, nothing written.

Each case breaks one thing in a copy of a small dataset (or a render, a results file, a
shard, a checkpoint), runs the command in this process and compares the whole folder, byte
for byte, before and after.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

from sogt.catalog import load_object_set
from sogt.cli import main
from sogt.testing import make_bop_dataset
from conftest import ROOT  # noqa: E402

SCENE = "ds/train_pbr/000000"
PLY_HEAD = "ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
PWNED = "pwned"  # what the crafted files below try to create


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    root = tmp_path_factory.mktemp("pristine") / "ds"
    make_bop_dataset(root, load_object_set("demo"), n_images=2, per_image=3, seed=5)
    return root


def tree(root: Path) -> dict:
    return {str(p.relative_to(root)): "dir" if p.is_dir() else "fifo" if p.is_fifo() else
            hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))}


# Helpers that break one file; `t` is the case's folder, holding the dataset copy in t/ds.
def edit_json(t: Path, rel: str, change) -> None:
    """Load t/rel, let `change` edit it in place, write it back."""
    path = t / rel
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def used_obj(t: Path) -> int:
    return json.loads((t / SCENE / "scene_gt.json").read_text())["0"][0]["obj_id"]


def mesh(t: Path) -> Path:
    return t / "ds" / "models" / f"obj_{used_obj(t):06d}.ply"


def metres(t: Path) -> None:
    import trimesh

    m = trimesh.load(mesh(t), process=False)
    m.vertices = np.asarray(m.vertices) / 1000.0
    m.export(mesh(t), encoding="ascii")


def set_gt(field, value):
    return lambda t: edit_json(t, f"{SCENE}/scene_gt.json", lambda d: d["0"][0].__setitem__(field, value))


def set_cam(field, value):
    return lambda t: edit_json(t, f"{SCENE}/scene_camera.json", lambda d: d["1"].__setitem__(field, value))


def set_info(obj_id_change):
    return lambda t: edit_json(t, "ds/models/models_info.json", lambda d: obj_id_change(d[str(used_obj(t))]))


def mask_of_size(t: Path, kind="mask_visib", size=(320, 240)) -> None:
    import imageio.v3 as iio

    iio.imwrite(t / SCENE / kind / "000001_000001.png", np.zeros(size[::-1], np.uint8))


def write(rel: str, data: bytes | str):
    def setup(t: Path):
        path = t / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return setup


def results_csv(line: str) -> bytes:
    return ("scene_id,im_id,obj_id,score,R,t,time\n" + line + "\n").encode()


GOOD_R = "1 0 0 0 1 0 0 0 1"


class Evil:
    """A pickle payload that would create t/pwned."""

    def __init__(self, where: Path):
        self.where = str(where)

    def __reduce__(self):
        return (os.system, (f"touch {self.where}",))


def evil_checkpoint(rel: str):
    def setup(t: Path):
        import torch

        path = t / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"model": Evil(t / PWNED)}, path)
    return setup


def unfitting_weights(t: Path):
    import torch

    torch.save({"head.weight": torch.zeros(3)}, t / "w.pt")


def shard(members: list[tuple[str, bytes, bytes]]):
    """A shard at t/wds/shard-000000.tar beside a copy of the models: (name, type, data)."""
    def setup(t: Path):
        (t / "wds").mkdir()
        shutil.copytree(t / "ds" / "models", t / "models")
        with tarfile.open(t / "wds" / "shard-000000.tar", "w") as tar:
            for name, kind, data in members:
                info = tarfile.TarInfo(name)
                info.type = kind
                if kind == tarfile.SYMTYPE:
                    info.linkname = "/etc/passwd"
                else:
                    info.size = len(data)
                tar.addfile(info, io.BytesIO(data) if kind == tarfile.REGTYPE else None)
    return setup


def truncated_shard(t: Path) -> None:
    shard([("000000_000000.rgb.png", tarfile.REGTYPE, b"x" * 5000)])(t)
    path = t / "wds" / "shard-000000.tar"
    path.write_bytes(path.read_bytes()[:3000])


def fifo(rel: str):
    """Put a FIFO where t/rel was: a reader that opens it without looking would wait for ever."""
    def setup(t: Path):
        (t / rel).unlink()
        os.mkfifo(t / rel)
    return setup


def duplicate_image_key(t: Path) -> None:
    path = t / SCENE / "scene_gt.json"
    path.write_text(path.read_text().replace('"1":', '"0": [], "1":', 1))


def huge_translation(t: Path) -> None:
    set_gt("cam_t_m2c", [0.0, 0.0, "BIG"])(t)
    path = t / SCENE / "scene_gt.json"
    path.write_text(path.read_text().replace('"BIG"', "9" * 401))


def recipe_edit(name: str, old: str, new: str):
    """t/NAME: the bop preset with one line changed."""
    text = (ROOT / "scenes/bop.toml").read_text()
    assert old in text
    return write(name, text.replace(old, new, 1))


def checkpoint_with(**changes):
    """t/c.pt: a checkpoint of plain data whose fields are those of `sogt train`, changed."""
    def setup(t: Path):
        import torch

        state = {"model": {}, "optimizer": {}, "scheduler": {}, "step": 1, "epoch": 0, "in_epoch": 0, "config": {},
                 "net_config": {"n_objects": 1, "backbone": "resnet18", "in_res": 96, "width": 32, "n_regions": 16,
                                "use_q": True}, "obj_ids": [1]}
        for key, value in changes.items():
            if key == "backbone":
                state["net_config"]["backbone"] = value
            else:
                state[key] = value
        torch.save(state, t / "c.pt")
    return setup


def fragment_without(t: Path, key: str) -> None:
    """Scene 0 of the render in t/r as a killed run leaves it after its last drop: the drop's
    fragment in .parts/, the scene files not yet merged; the fragment lacks `key`."""
    scene = t / "r" / "train_pbr" / "000000"
    coco = json.loads((scene / "scene_gt_coco.json").read_text())
    fragment = {name: json.loads((scene / f"{name}.json").read_text()) for name in ("scene_gt", "scene_camera", "scene_gt_info")}
    fragment.update(coco_images=coco["images"], coco_annotations=coco["annotations"])
    del fragment[key]
    (scene / ".parts").mkdir()
    (scene / ".parts" / "0000.json").write_text(json.dumps(fragment))
    (scene / "scene_gt.json").unlink()


def target_outside_the_image(t: Path) -> None:
    """A target EXR of instance 0 of image 0 whose crop runs past the image's corner."""
    from sogt.bop.targets_exr import write_target_exr
    from sogt.gt.targets import InstanceTargets

    h, w = 30, 70
    (t / SCENE / "targets").mkdir(exist_ok=True)
    ones = np.ones((h, w), bool)
    target = InstanceTargets(0, used_obj(t), [600, 460, 600 + w - 1, 460 + h - 1], np.zeros((h, w, 3)), ones, ones,
                             q6=np.zeros((h, w, 6)), valid=np.zeros((h, w, 3), bool))
    write_target_exr(t / SCENE / "targets" / "000000_000000.exr", target, (640, 480), 0, 0)


def depth_of_size(t: Path) -> None:
    import imageio.v3 as iio

    iio.imwrite(t / SCENE / "depth" / "000000.png", np.zeros((240, 320), np.uint16))


def fast_recipe(t: Path) -> None:
    """t/fast.toml: the BOP recipe with conftest's FAST settings, as the `rendered` fixture used."""
    text = (ROOT / "scenes" / "bop.toml").read_text()
    for old, new in (("targets = [15, 21]", "targets = [3, 5]"), ("distractors = [6, 10]", "distractors = [1, 2]"),
                     ("max_seconds = 4.0", "max_seconds = 1.0"), ("per_scene = 25", "per_scene = 2"),
                     ("crop_spp = 8", "crop_spp = 2"), ("guide_spp = 8", "guide_spp = 1"),
                     ('denoise_quality = "balanced"', 'denoise_quality = "fast"')):
        assert old in text
        text = text.replace(old, new)
    (t / "fast.toml").write_text(text)


def read_only(rel: str):
    def setup(t: Path):
        path = t / rel
        if os.geteuid() == 0:
            if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode:
                pytest.skip("chattr is not available to make a folder read-only")
        else:
            path.chmod(0o555)
    return setup


def undo_read_only(t: Path) -> None:
    for path in t.rglob("*"):
        if path.is_dir():
            subprocess.run(["chattr", "-i", str(path)], capture_output=True)
            path.chmod(0o755)


def targets_then(change):
    """Run `sogt targets` once (so that a report exists), then break something."""
    def setup(t: Path):
        from sogt.jobs.targets import run_targets

        run_targets(t / "ds", show_progress=False)
        if change:
            change(t)
    return setup


DS = "{t}/ds"
OUT = "{t}/out"
R = "{t}/r"
# The arguments of conftest's `rendered` fixture (copied to t/r), with --seed last.
RENDERED = ["render", "--out", R, "--n", "4", "--format", "both", "--images-per-scene", "2",
            "--recipe", "{t}/fast.toml", "--layout", "both", "--seed", "3"]
CASES = [
    # --- models -----------------------------------------------------------------------
    ("corrupt ply", ["targets", DS], lambda t: mesh(t).write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n\x00"), r"obj_0000\d\d\.ply"),
    ("empty mesh", ["targets", DS], lambda t: mesh(t).write_text(PLY_HEAD.format(n=0) + "element face 0\nproperty list uchar int vertex_indices\nend_header\n"), r"obj_0000\d\d\.ply has no triangles"),
    ("NaN vertices", ["targets", DS], lambda t: mesh(t).write_text(PLY_HEAD.format(n=3) + "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\nnan 1 0\n0 1 1\n3 0 1 2\n"), r"obj_0000\d\d\.ply has NaN"),
    ("mesh in metres", ["targets", DS], metres, r"obj_0000\d\d\.ply .*pass --scale 1000"),
    ("models_info a list", ["targets", DS], write("ds/models/models_info.json", "[]"), r"models_info\.json: expected a JSON object, got a list"),
    ("models_info string field", ["targets", DS], set_info(lambda e: e.__setitem__("diameter", "100")), r"models_info\.json obj 5 diameter: expected a number, got a string"),
    ("models_info NaN", ["targets", DS], lambda t: (t / "ds/models/models_info.json").write_text((t / "ds/models/models_info.json").read_text().replace('"diameter": ', '"diameter": NaN, "x": ', 1)), r"models_info\.json: NaN is not JSON"),
    ("models_info lacks size_x", ["targets", DS], set_info(lambda e: e.pop("size_x")), r"models_info\.json obj 5: lacks size_x"),
    ("models_info bad symmetry", ["targets", DS], set_info(lambda e: e.__setitem__("symmetries_discrete", [[1, 0, 0]])), r"models_info\.json obj 5 symmetries_discrete"),
    ("unknown obj_id", ["targets", DS, "--objects", "99"], None, r"unknown obj_id 99"),
    ("obj_id without model", ["targets", DS], set_gt("obj_id", 77), r"obj_id 77, which .*models/models_info.json does not list"),
    # --- scene_gt / scene_camera / camera.json ----------------------------------------
    ("singular K", ["targets", DS], set_cam("cam_K", [0.0] * 9), r"scene_camera\.json image 1: camera K is singular"),
    ("cam_K as a string", ["targets", DS], set_cam("cam_K", "572 0 325 0 573 242 0 0 1"), r"scene_camera\.json image 1 cam_K: expected a list, got a string"),
    ("cam_K of 8 numbers", ["targets", DS], set_cam("cam_K", [1.0] * 8), r"scene_camera\.json image 1 cam_K: expected a list of length >= 9"),
    ("depth_scale as a string", ["targets", DS], set_cam("depth_scale", "0.1"), r"scene_camera\.json image 1 depth_scale: expected a number, got a string"),
    ("depth_scale 0", ["targets", DS], set_cam("depth_scale", 0), r"scene_camera\.json image 1 depth_scale: expected a number > 0"),
    ("depth_scale negative", ["targets", DS], set_cam("depth_scale", -0.1), r"scene_camera\.json image 1 depth_scale: expected a number > 0"),
    ("camera lacks cam_K", ["targets", DS], lambda t: edit_json(t, f"{SCENE}/scene_camera.json", lambda d: d["0"].pop("cam_K")), r"scene_camera\.json image 0: lacks cam_K"),
    ("no camera for an image", ["targets", DS], lambda t: edit_json(t, f"{SCENE}/scene_camera.json", lambda d: d.pop("1")), r"scene_camera\.json has no camera for image 1"),
    ("width as a string", ["targets", DS], lambda t: edit_json(t, "ds/camera.json", lambda d: d.__setitem__("width", "640")), r"camera\.json width: expected a whole number, got a string"),
    ("height 0", ["targets", DS], lambda t: edit_json(t, "ds/camera.json", lambda d: d.__setitem__("height", 0)), r"camera\.json height: expected a whole number >= 1"),
    ("truncated scene_gt", ["targets", DS], lambda t: (t / SCENE / "scene_gt.json").write_text((t / SCENE / "scene_gt.json").read_text()[:200]), r"malformed JSON in .*scene_gt\.json.*truncated"),
    ("non-UTF-8 scene_gt", ["targets", DS], write(f"{SCENE}/scene_gt.json", b'{"0": [\xff\xfe]}'), r"scene_gt\.json is not UTF-8"),
    ("null instance in scene_gt", ["targets", DS], lambda t: edit_json(t, f"{SCENE}/scene_gt.json", lambda d: d["0"].append(None)), r"scene_gt\.json image 0 gt 3: expected a JSON object, got null"),
    ("null image in scene_gt", ["targets", DS], lambda t: edit_json(t, f"{SCENE}/scene_gt.json", lambda d: d.__setitem__("1", None)), r"scene_gt\.json image 1: expected a list, got null"),
    ("obj_id as a string", ["targets", DS], set_gt("obj_id", "5"), r"scene_gt\.json image 0 gt 0 obj_id: expected a whole number, got a string"),
    ("translation of 2 numbers", ["targets", DS], set_gt("cam_t_m2c", [0.0, 500.0]), r"scene_gt\.json image 0 gt 0 cam_t_m2c: expected a list of length >= 3"),
    ("R not a rotation", ["targets", DS], set_gt("cam_R_m2c", [2, 0, 0, 0, 1, 0, 0, 0, 1]), r"scene_gt\.json image 0 gt 0: cam_R_m2c is not a rotation"),
    ("image id not a number", ["targets", DS], lambda t: edit_json(t, f"{SCENE}/scene_gt.json", lambda d: d.__setitem__("x1", [])), r"scene_gt\.json: the key 'x1' is not a valid image id"),
    # --- masks and images ---------------------------------------------------------------
    ("mask of the wrong size", ["targets", DS], mask_of_size, r"mask .*000001_000001\.png is 320x240, the images are 640x480"),
    ("missing mask_visib", ["targets", DS], lambda t: (t / SCENE / "mask_visib" / "000001_000002.png").unlink(), r"missing mask .*mask_visib/000001_000002\.png"),
    ("corrupt mask", ["targets", DS], write(f"{SCENE}/mask_visib/000000_000001.png", b"not a png"), r"cannot read mask .*000000_000001\.png"),
    # --- folders, options ---------------------------------------------------------------------
    ("missing split", ["targets", DS, "--split", "test"], None, r"split 'test' not found .*found: train_pbr"),
    ("missing dataset", ["targets", "{t}/nothing"], None, r"dataset folder not found: .*nothing"),
    ("read-only scene folder", ["targets", DS], read_only(SCENE), r"000000/targets: .*read-only or not permitted"),
    ("read-only split folder", ["targets", DS, "--layout", "sopose"], read_only("ds/train_pbr"), r"train_pbr.*read-only or not permitted"),
    ("targets --workers 0", ["targets", DS, "--workers", "0"], None, r"--workers must be at least 1"),
    ("targets --max-images 0", ["targets", DS, "--max-images", "0"], None, r"--max-images must be at least 1"),
    ("targets --scale -1", ["targets", DS, "--scale", "-1"], None, r"--scale must be a positive number"),
    ("targets --variant bogus", ["targets", DS, "--variant", "bogus"], None, r"unknown variant 'bogus'"),
    ("targets --silhouette-every -1", ["targets", DS, "--silhouette-every", "-1"], None, r"--silhouette-every"),
    ("targets --resume with another dtype", ["targets", DS, "--resume", "--dtype", "float16"], targets_then(None), r"other settings: exr_dtype: 'float32' there, 'float16' now"),
    ("targets --resume with another layout", ["targets", DS, "--resume", "--layout", "sopose"], targets_then(None), r"other settings: .*layout: 'sogt' there, 'sopose' now"),
    ("targets --resume, report truncated", ["targets", DS, "--resume"], targets_then(lambda t: (t / "ds/train_pbr/targets_report.json").write_text("{")), r"malformed JSON in .*targets_report\.json"),
    # --- render ------------------------------------------------------------------------------
    ("render --variant bogus", ["render", "--out", OUT, "--variant", "bogus"], None, r"unknown variant 'bogus'"),
    ("render --n 10**12", ["render", "--out", OUT, "--n", str(10**12)], None, r"--n 1,000,000,000,000 needs .* scene folders"),
    ("render --images-per-scene too many", ["render", "--out", OUT, "--images-per-scene", "2000000"], None, r"--images-per-scene 2000000: at most"),
    ("render --spp 0", ["render", "--out", OUT, "--spp", "0"], None, r"--spp must be at least 1"),
    ("render --guide-spp -1", ["render", "--out", OUT, "--guide-spp", "-1"], None, r"render\.guide_spp = -1, given over recipe .*bop\.toml: expected a whole number >= 0"),
    ("render --workers 0", ["render", "--out", OUT, "--workers", "0"], None, r"--workers must be at least 1"),
    ("render --seed -1", ["render", "--out", OUT, "--seed", "-1"], None, r"--seed must be at least 0"),
    ("render --shard 3/2", ["render", "--out", OUT, "--shard", "3/2"], None, r"--shard 3/2: need 0 <= k < N"),
    ("render --shard x", ["render", "--out", OUT, "--shard", "x"], None, r"--shard takes k/N"),
    ("render --split a path", ["render", "--out", OUT, "--split", "../x"], None, r"--split '\.\./x' must be a plain folder name"),
    ("render missing recipe", ["render", "--out", OUT, "--recipe", "{t}/none.toml"], None, r"unknown recipe .*none\.toml"),
    ("render malformed recipe", ["render", "--out", OUT, "--recipe", "{t}/bad.toml"], write("bad.toml", "[objects\n"), r"malformed recipe .*bad\.toml"),
    ("render missing texture folder", ["render", "--out", OUT, "--recipe", "{t}/tex.toml"], write("tex.toml", (ROOT / "scenes/bop.toml").read_text().replace('textures = "procedural"', 'textures = "/nonexistent/textures"')), r"texture folder not found: /nonexistent/textures"),
    ("render corrupt texture", ["render", "--out", OUT, "--recipe", "{t}/tex.toml"], lambda t: (write("tex.toml", (ROOT / "scenes/bop.toml").read_text().replace('textures = "procedural"', f'textures = "{t}/tx"'))(t), write("tx/wood.jpg", b"\xff\xd8 not a jpeg")(t)), r"cannot read texture .*wood\.jpg"),
    ("render --textures missing folder", ["render", "--out", OUT, "--textures", "{t}/nocc"], None, r"texture folder not found: .*nocc"),
    ("render --textures broken roughness map", ["render", "--out", OUT, "--textures", "{t}/cc"], lambda t: (write("cc/W1/W1_Color.png", (ROOT / "docs/images/demo_000000_000000.png").read_bytes())(t), write("cc/W1/W1_Roughness.jpg", b"\xff\xd8 not a jpeg")(t)), r"cannot read texture .*W1_Roughness\.jpg"),
    ("render recipe tile_size", ["render", "--out", OUT, "--recipe", "{t}/tile.toml"], write("tile.toml", (ROOT / "scenes/bop.toml").read_text().replace("tile_size = [500.0, 2000.0]", "tile_size = [0.0, 10.0]")), r"room\.tile_size\[0\]: expected a number > 0"),
    ("render recipe same_material", ["render", "--out", OUT, "--recipe", "{t}/same.toml"], write("same.toml", (ROOT / "scenes/bop.toml").read_text().replace("same_material = true", "same_material = 1")), r"room\.same_material: expected true or false, got a whole number"),
    ("render unknown object set", ["render", "--out", OUT, "--objects", "{t}/nomodels"], None, r"unknown object set .*nomodels"),
    ("render lmo without BOP root", ["render", "--out", OUT, "--objects", "lmo", "--bop-root", "{t}/bop"], None, r"lmo models not found .*lmo_models\.zip"),
    ("render --out names a file", ["render", "--out", "{t}/file"], write("file", "x"), r"file is a file, not a folder"),
    ("render --out inside a file", ["render", "--out", "{t}/file/out"], write("file", "x"), r"cannot create .*file/out: .*file is a file"),
    ("render --resume, other seed", [*RENDERED, "--resume", "--seed", "4"], fast_recipe, r"other settings: seed: 3 there, 4 now"),
    ("render --resume, other --n", [*RENDERED, "--resume", "--n", "6"], fast_recipe, r"other settings: n: 4 there, 6 now"),
    ("render --resume, other --spp", [*RENDERED, "--resume", "--spp", "5"], fast_recipe, r"other settings: recipe\.render\.spp: 1 there, 5 now"),
    ("render --resume, other layout", [*RENDERED, "--layout", "sogt", "--resume"], fast_recipe, r"other settings: layout: 'both' there, 'sogt' now"),
    ("render into a finished render", RENDERED, fast_recipe, r"r holds this render, complete: nothing to do"),
    ("render into an unfinished render without --resume", RENDERED, lambda t: (fast_recipe(t), fragment_without(t, "coco_images")), r"r/train_pbr/000000 exists: pass --resume"),
    ("render into scene folders of another tool", ["render", "--out", "{t}/ds", "--split", "train_pbr"], None, r"train_pbr holds scene folders but .* has no sogt_render\.json"),
    # --- show, check ---------------------------------------------------------------------------
    ("show with a bad cam_K", ["show", DS, "--out", "{t}/sheets"], set_cam("cam_K", "x"), r"scene_camera\.json image 1 cam_K: expected a list"),
    ("show a target whose crop lies outside the image", ["show", DS, "--out", "{t}/sheets"], target_outside_the_image, r"000000_000000\.exr: its crop \[600, 460, 669, 489\] lies outside its 640x480 image"),
    ("show a mask of the wrong size", ["show", DS, "--out", "{t}/sheets"], mask_of_size, r"mask .*000001_000001\.png is 320x240"),
    ("show --n 0", ["show", DS, "--n", "0"], None, r"--n must be at least 1"),
    ("check --iou-min nan", ["check", DS, "--iou-min", "nan"], None, r"--iou-min must be a number from 0 to 1"),
    ("check --iou-min 2", ["check", DS, "--iou-min", "2"], None, r"--iou-min"),
    ("check a truncated scene_camera", ["check", DS], lambda t: (t / SCENE / "scene_camera.json").write_text("{"), r"malformed JSON in .*scene_camera\.json"),
    # --- eval ------------------------------------------------------------------------------------
    ("eval --results names a folder", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}"], None, r"is a folder, not a results file"),
    ("eval results not UTF-8", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv"], write("r.csv", b"scene_id,im_id\n\xff\n"), r"r\.csv is not UTF-8"),
    ("eval results with NaN", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv", "--no-vsd"], write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},nan 0 500,-1")), r"r\.csv:2 t\[0\]: expected a finite number"),
    ("eval results with inf", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv", "--no-vsd"], write("r.csv", results_csv(f"0,0,1,inf,{GOOD_R},0 0 500,-1")), r"r\.csv:2 score: expected a finite number"),
    ("eval --scenes of a missing scene", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv", "--no-vsd", "--scenes", "5"], write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1")), r"--scenes 5: no scene 000005 in .* \(found: 0\)"),
    ("eval results bad header", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv"], write("r.csv", "a,b\n"), r"r\.csv is not a BOP results CSV"),
    ("eval results short R", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv"], write("r.csv", results_csv("0,0,1,1.0,1 0 0,0 0 0,-1")), r"r\.csv:2 R: expected a list of length >= 9"),
    ("eval results with a word for an id", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv"], write("r.csv", results_csv(f"0,zero,1,1.0,{GOOD_R},0 0 500,-1")), r"r\.csv:2: malformed results line"),
    ("eval gt_info shorter than scene_gt", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv", "--no-vsd"], lambda t: (write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1"))(t), edit_json(t, f"{SCENE}/scene_gt_info.json", lambda d: d["1"].pop())), r"scene_gt_info\.json image 1: does not list one entry per GT instance"),
    ("eval gt_info without visib_fract", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv", "--no-vsd"], lambda t: (write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1"))(t), edit_json(t, f"{SCENE}/scene_gt_info.json", lambda d: d["0"][1].pop("visib_fract"))), r"scene_gt_info\.json image 0 gt 1: lacks visib_fract"),
    ("eval depth_scale 0", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv"], lambda t: (write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1"))(t), set_cam("depth_scale", 0)(t)), r"scene_camera\.json image 1 depth_scale: expected a number > 0"),
    ("eval both sources", ["eval", "--data", DS, "--results", "{t}/r.csv", "--checkpoint", "{t}/c.pt"], None, r"give exactly one of --checkpoint and --results"),
    ("eval --out names a folder", ["eval", "--data", DS, "--results", "{t}/r.csv", "--out", "{t}"], write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1")), r"is a folder; name a file"),
    ("eval malformed detections", ["eval", "--data", DS, "--split", "train_pbr", "--checkpoint", "{t}/c.pt", "--detections", "{t}/d.json"], lambda t: (write("d.json", '[{"scene_id": 0, "image_id": 0, "category_id": 1, "bbox": [1, 2]}]')(t), _fake_checkpoint(t)), r"d\.json detection 0 bbox: expected a list of length >= 4"),
    ("eval a crafted checkpoint", ["eval", "--data", DS, "--split", "train_pbr", "--checkpoint", "{t}/evil.pt"], evil_checkpoint("evil.pt"), r"cannot read checkpoint .*evil\.pt"),
    ("eval a missing checkpoint", ["eval", "--data", DS, "--split", "train_pbr", "--checkpoint", "{t}/none.pt"], None, r"checkpoint not found: .*none\.pt"),
    # --- train -------------------------------------------------------------------------------------
    ("train on an empty folder", ["train", "--data", "{t}/empty", "--out", "{t}/run"], lambda t: (t / "empty").mkdir(), r"split 'train_pbr' not found in .*empty \(found: none\)"),
    ("train --resume a crafted checkpoint", ["train", "--data", DS, "--out", "{t}/run", "--resume", "--preset", "cpu-mini"], evil_checkpoint("run/last.pt"), r"cannot read checkpoint .*run/last\.pt"),
    ("train crafted backbone weights", ["train", "--data", DS, "--out", "{t}/run", "--backbone-weights", "{t}/w.pt", "--preset", "cpu-mini"], evil_checkpoint("w.pt"), r"cannot read backbone weights .*w\.pt"),
    ("train backbone weights of another network", ["train", "--data", DS, "--out", "{t}/run", "--backbone-weights", "{t}/w.pt", "--preset", "cpu-mini"], unfitting_weights, r"backbone weights .*w\.pt do not fit the network: \d+ missing \(bn1\.bias"),
    ("train a shard member ../x", ["train", "--data", "{t}/wds", "--out", "{t}/run", "--preset", "cpu-mini"], shard([("../x", tarfile.REGTYPE, b"abc")]), r"shard-000000\.tar: member name '\.\./x' is a path"),
    ("train a shard member /abs", ["train", "--data", "{t}/wds", "--out", "{t}/run", "--preset", "cpu-mini"], shard([("/etc/cron.d/x", tarfile.REGTYPE, b"abc")]), r"shard-000000\.tar: member name '/etc/cron\.d/x' is a path"),
    ("train a shard member that is a link", ["train", "--data", "{t}/wds", "--out", "{t}/run", "--preset", "cpu-mini"], shard([("000000_000000.rgb.png", tarfile.SYMTYPE, b"")]), r"shard-000000\.tar: member '000000_000000\.rgb\.png' is not a plain file"),
    ("train a truncated shard", ["train", "--data", "{t}/wds", "--out", "{t}/run", "--preset", "cpu-mini"], truncated_shard, r"shard-000000\.tar is truncated"),
    # --- found by a newcomer's hostile inputs (issue 29) -------------------------------------
    ("scene_camera.json is a FIFO", ["targets", DS], fifo(f"{SCENE}/scene_camera.json"), r"scene_camera\.json is a FIFO, not a scene_camera\.json"),
    ("models_info.json is a FIFO", ["targets", DS], fifo("ds/models/models_info.json"), r"models_info\.json is a FIFO"),
    ("a mask is a FIFO", ["targets", DS], fifo(f"{SCENE}/mask_visib/000000_000001.png"), r"000000_000001\.png is a FIFO, not a mask"),
    ("a duplicate image key in scene_gt", ["targets", DS], duplicate_image_key, r"scene_gt\.json: the key '0' appears twice"),
    ("a duplicate key in an instance", ["targets", DS], lambda t: (t / SCENE / "scene_gt.json").write_text((t / SCENE / "scene_gt.json").read_text().replace('"obj_id":', '"obj_id": 1, "obj_id":', 1)), r"the key 'obj_id' appears twice"),
    ("a 401-digit translation", ["targets", DS], huge_translation, r"scene_gt\.json image 0 gt 0 cam_t_m2c\[2\]: out of range"),
    ("a symmetry that scales by 2", ["targets", DS], set_info(lambda e: e.__setitem__("symmetries_discrete", [[2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 1]])), r"models_info\.json obj 5: symmetries_discrete\[0\] is not a rigid motion"),
    ("a symmetry that mirrors", ["targets", DS], set_info(lambda e: e.__setitem__("symmetries_discrete", [[-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]])), r"symmetries_discrete\[0\] is not a rigid motion"),
    ("a path component of 300 bytes", ["targets", DS, "--models", "{t}/" + 'nnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnn'], None, r"a name in the path is too long|File name too long"),
    ("render --out with a 300-byte name", ["render", "--out", "{t}/" + 'nnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnnn'], None, r"File name too long|name in the path is too long"),
    ("render --out a folder of something else", ["render", "--out", "{t}/other"], write("other/notes.txt", "mine"), r"other is not empty \(notes\.txt\) and holds no sogt render"),
    ("render recipe distractor_gt as a string", ["render", "--out", OUT, "--recipe", "{t}/x.toml"], recipe_edit("x.toml", "distractor_gt = false", 'distractor_gt = "false"'), r"objects\.distractor_gt: expected true or false, got a string"),
    ("render recipe with a typo", ["render", "--out", OUT, "--recipe", "{t}/x.toml"], recipe_edit("x.toml", "spp = 1\n", "spp = 1\nsamples = 16\n"), r"unknown key render\.samples; did you mean render\.spp\?"),
    ("render recipe with an unknown table", ["render", "--out", OUT, "--recipe", "{t}/x.toml"], recipe_edit("x.toml", "[render]", "[rendering]"), r"unknown table \[rendering\]; did you mean render\?"),
    ("render recipe is a FIFO", ["render", "--out", OUT, "--recipe", "{t}/x.toml"], lambda t: os.mkfifo(t / "x.toml"), r"x\.toml is a FIFO, not a recipe"),
    ("eval a checkpoint with an unknown backbone", ["eval", "--data", DS, "--split", "train_pbr", "--checkpoint", "{t}/c.pt"], checkpoint_with(backbone="resnet99"), r"c\.pt net_config\.backbone: an unknown value 'resnet99'"),
    ("eval a checkpoint whose obj_ids are not numbers", ["eval", "--data", DS, "--split", "train_pbr", "--checkpoint", "{t}/c.pt"], checkpoint_with(obj_ids=["ape"]), r"c\.pt obj_ids\[0\]: expected a whole number, got a string"),
    ("eval a depth image of the wrong size", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv"], lambda t: (write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1"))(t), depth_of_size(t)), r"depth image .*000000\.png is 320x240, the images are"),
    ("eval --scenes with a huge range end", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv", "--scenes", "1-999999999999999999999"], write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1")), r"--scenes takes scene ids \(0 to 999999\)"),
    ("eval --scenes of a billion", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv", "--scenes", "0-1000000000"], write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1")), r"--scenes takes scene ids"),
    ("eval --scenes 0- (no end)", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv", "--scenes", "0-"], write("r.csv", results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1")), r"--scenes takes scene ids"),
    ("eval results with a byte-order mark", ["eval", "--data", DS, "--split", "train_pbr", "--results", "{t}/r.csv"], write("r.csv", b"\xef\xbb\xbf" + results_csv(f"0,0,1,1.0,{GOOD_R},0 0 500,-1")), r"r\.csv starts with a UTF-8 byte-order mark"),
    ("targets --format wds over another split's shards", ["targets", DS, "--format", "wds"], write("ds/wds/key_to_shard.json", '{"000009_000000": 9}'), r"key_to_shard\.json lists image 000009_000000, which the split lacks"),
    ("targets --format wds without a depth image", ["targets", DS, "--format", "wds"], lambda t: (t / SCENE / "depth" / "000000.png").unlink(), r"missing .*depth/000000\.png: the shards hold every image's depth"),
    ("targets --split as a path", ["targets", DS, "--split", "{t}/ds/train_pbr"], None, r"--split '.*train_pbr' must be a plain folder name"),
    ("show --split /etc", ["show", DS, "--split", "/etc"], None, r"--split '/etc' must be a plain folder name"),
    ("show --out names a file", ["show", DS, "--out", "{t}/afile"], write("afile", "x"), r"afile is a file, not a folder"),
    ("check a model at --scale 1000", ["check", DS, "--scale", "1000"], None, r"wrong units\? pass --scale 1 \(the default\)"),
    ("train --out a dataset folder", ["train", "--data", DS, "--out", DS, "--preset", "cpu-mini"], None, r"ds is not empty \(camera\.json, models, train_pbr\) and holds no sogt run"),
    ("train --val-scenes of a missing scene", ["train", "--data", DS, "--out", "{t}/run", "--preset", "cpu-mini", "--val-scenes", "7"], None, r"--val-scenes 7: no scene 000007 in .* \(found: 0\)"),
    ("train --scenes of a missing scene", ["train", "--data", DS, "--out", "{t}/run", "--preset", "cpu-mini", "--scenes", "0,7"], None, r"--scenes 7: no scene 000007 in .* \(found: 0\)"),
    ("train --val-scenes holding out every scene", ["train", "--data", DS, "--out", "{t}/run", "--preset", "cpu-mini", "--val-scenes", "0"], None, r"--val-scenes holds out every scene"),
    ("train --device cuda:99", ["train", "--data", DS, "--out", "{t}/run", "--device", "cuda:99"], None, r"--device cuda:99: this machine has"),
    ("train --device nonsense", ["train", "--data", DS, "--out", "{t}/run", "--device", "gpu0"], None, r"--device gpu0: not a device"),
    ("train a shard with two members of one name", ["train", "--data", "{t}/wds", "--out", "{t}/run", "--preset", "cpu-mini"], shard([("000000_000000.rgb.png", tarfile.REGTYPE, b"a"), ("000000_000000.rgb.png", tarfile.REGTYPE, b"b")]), r"two members are named '000000_000000\.rgb\.png'"),
    ("render --resume over a fragment without a key", [*RENDERED, "--resume"], lambda t: (fast_recipe(t), fragment_without(t, "coco_images")), r"\.parts/0000\.json: lacks coco_images"),

]


def _fake_checkpoint(t: Path) -> None:
    """A checkpoint file that is never loaded: the detections are checked first."""
    (t / "c.pt").write_bytes(b"unused")


@pytest.mark.parametrize("name, args, setup, pattern", CASES, ids=[c[0] for c in CASES])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(name, args, setup, pattern, pristine, rendered,
                                                          tmp_path, capsys):
    import re

    if args[0] in ("train", "eval") and "--checkpoint" in args or args[0] == "train":
        pytest.importorskip("torch")
    t = tmp_path / "case"
    t.mkdir()
    shutil.copytree(pristine, t / "ds")
    if R in args:
        shutil.copytree(rendered, t / "r")
    if setup is not None:
        setup(t)
    before = tree(t)
    try:
        with pytest.raises(SystemExit) as exc:
            main([a.format(t=t) for a in args])
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2, err
        assert len(err.splitlines()) == 1 and err.startswith("error: "), err
        assert re.search(pattern, err), err
        assert "Traceback" not in err
        assert tree(t) == before, "the command wrote or changed files"
        assert not (t / PWNED).exists(), "a crafted file ran code"
    finally:
        undo_read_only(t)


def test_there_are_enough_cases():
    assert len(CASES) >= 40


def test_a_crafted_target_pickle_is_refused_without_running(pristine, tmp_path):
    """`sogt train --layout sopose` reads the dataset's pickles in its loader workers: one
    that names anything but numpy's arrays stops the run with one line and exit code 2, and
    its code never runs. A command of its own, since the refusal is raised in a worker and
    the process must still end (its worker held by the error's traceback until the exit)."""
    import pickle

    pytest.importorskip("torch")
    from sogt.jobs.targets import run_targets

    t = tmp_path / "case"
    shutil.copytree(pristine, t / "ds")
    run_targets(t / "ds", layout="sopose", show_progress=False)
    victims = sorted((t / "ds" / "train_pbr" / "xyz_crop").rglob("*.pkl"))
    for path in victims:
        path.write_bytes(pickle.dumps({"xyz_crop": Evil(t / PWNED), "xyxy": [0, 0, 1, 1]}))
    done = subprocess.run([sys.executable, str(ROOT / "cli.py"), "train", "--data", str(t / "ds"), "--out",
                           str(t / "run"), "--layout", "sopose", "--preset", "cpu-mini", "--steps", "1", "--batch",
                           "2", "--workers", "1"], capture_output=True, text=True, timeout=240)
    err = done.stderr.strip()
    last = err.splitlines()[-1]  # after the progress bar of the run it stopped
    assert done.returncode == 2 and "Traceback" not in err, err
    assert last.startswith("error: refused pickle") and "-xyz.pkl" in last and "posix.system" in last, err
    assert not (t / PWNED).exists()


def test_resuming_a_finished_render_says_it_is_complete(rendered, tmp_path, capsys):
    t = tmp_path / "case"
    t.mkdir()
    shutil.copytree(rendered, t / "r")
    fast_recipe(t)
    before = tree(t)
    with pytest.raises(SystemExit) as exc:
        main([a.format(t=t) for a in [*RENDERED, "--resume"]])
    out = capsys.readouterr().out.strip().splitlines()[-1]
    assert exc.value.code == 0 and out == f"the render in {t}/r is complete (2 drops): nothing left to do", out
    assert tree(t) == before
