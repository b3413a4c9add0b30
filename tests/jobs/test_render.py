"""`sogt render` end to end: exact GT on rendered images, determinism, shards, resume, shards."""

import hashlib
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

from conftest import FAST, ROOT, another_cpu, digest, render
from sogt.camera import Camera
from sogt.bop.scenewise import SceneReader, list_scene_dirs
from sogt.jobs.check import run_check



@pytest.fixture(scope="module")
def base(rendered):
    return rendered


def test_rendered_gt_passes_check(base):
    report = run_check(base, "train_pbr", show_progress=False)
    assert report.ok, report.summary()
    # No warning either: px_count_all equals the cast silhouette, margin included.
    assert not report.warnings, report.warnings[:3]
    assert report.targets > 5 and min(report.iou) == 1.0
    # Every instance without a target file casts no pixel in the image, and the summary says so.
    assert report.targets_missing == 0 and report.targets + report.no_pixels == report.instances
    if report.no_pixels:
        assert f"{report.no_pixels} cast no pixel in the image" in report.summary()


def test_visible_pixels_are_first_hits_and_depth_is_exact(base):
    from sogt.render.raycast import RayCaster
    from sogt.catalog.objectset import load_models_dir

    objset = load_models_dir(base / "models")
    caster = RayCaster(objset.objects)
    for scene_dir in list_scene_dirs(base / "train_pbr"):
        scene = SceneReader(scene_dir)
        for im_id in scene.im_ids:
            frame = scene.frame(im_id)
            depth = scene.depth(im_id)
            scale = frame.depth_scale
            raw = depth / scale
            assert raw.max() < 65535  # never clipped
            assert (depth > 0).all()  # the room closes every ray
            hits = caster.cast_frame(frame.K, [(i.R, i.t) for i in frame.instances],
                                     [i.obj_id for i in frame.instances], 640, 480)
            union = np.zeros((480, 640), int)
            for k, ins in enumerate(frame.instances):
                visib = scene.mask(im_id, ins.gt_id, "mask_visib")
                full = scene.mask(im_id, ins.gt_id, "mask")
                assert not (visib & ~full).any()
                union += visib
                info = scene.gt_info(im_id)[k]
                assert info.px_count_visib == visib.sum()
                assert info.visib_fract == pytest.approx(visib.sum() / max(info.px_count_all, 1))
                sl = hits.of(k)
                own = np.zeros((480, 640))
                own[hits.v[sl], hits.u[sl]] = hits.z[sl]
                # A visible pixel shows this instance's own surface: the depth is its depth.
                assert np.all(np.abs(depth[visib] - own[visib]) <= scale / 2 + 1e-6)
                # Elsewhere in its silhouette something is in front of it.
                hidden = full & ~visib
                assert np.all(depth[hidden] <= own[hidden] + scale / 2 + 1e-6)
            assert union.max() <= 1


def test_scene_files_and_coco(base):
    scene = base / "train_pbr" / "000000"
    cams = json.loads((scene / "scene_camera.json").read_text())
    assert set(cams["0"]) >= {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"}
    coco = json.loads((scene / "scene_gt_coco.json").read_text())
    from sogt.bop.rle import rle_to_binary_mask
    from sogt.bop.scenewise import read_mask

    ann = coco["annotations"][0]
    mask = read_mask(scene / "mask_visib" / f"{ann['image_id']:06d}_{ann['id'] % 1000:06d}.png")
    assert np.array_equal(rle_to_binary_mask(ann["segmentation"]), mask)
    assert (base / "models" / "models_info.json").exists() and (base / "camera.json").exists()


def test_same_seed_same_bytes(base, tmp_path):
    render(tmp_path / "again")
    assert digest(tmp_path / "again") == digest(base)


def test_shards_and_workers_give_the_same_bytes(base, tmp_path):
    out = tmp_path / "sharded"
    render(out, shard=(1, 2))
    render(out, shard=(0, 2), resume=True)
    assert digest(out) == digest(base)
    render(tmp_path / "workers", workers=2)
    assert digest(tmp_path / "workers") == digest(base)


def test_another_cpu_gives_the_same_bytes(base, tmp_path):
    """Shards rendered on different machines must merge byte for byte: poses and cameras may
    not depend on which BLAS kernels or SIMD loops the CPU selects (`sogt.linalg`)."""
    out = tmp_path / "other_cpu"
    code = f"import sys; sys.path.insert(0, {str(ROOT / 'tests')!r}); from conftest import render; render(sys.argv[1])"
    env = dict(os.environ, PYTHONPATH=str(ROOT), **another_cpu())
    subprocess.run([sys.executable, "-c", code, str(out)], env=env, check=True, capture_output=True)
    assert digest(out) == digest(base)


# sitecustomize for the render's processes (the render runs in worker processes): after
# sogt starts the LLVM backend, make drjit compile for the CPU's next lower instruction set
# and SIMD width, with drjit-core's jit_llvm_set_target (the Python package does not bind it).
_LOWER_SIMD = """
import ctypes, os
import sogt.render.variant as variant

started = variant.set_variant
lowered = []


def set_variant(prefer=None):
    name = started(prefer)
    if lowered:
        return name
    lowered.append(name)
    import drjit as dr

    core = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
    try:
        width, features = core._Z21jit_llvm_vector_widthv, core._Z24jit_llvm_target_featuresv
        set_target = core._Z19jit_llvm_set_targetPKcS0_j
    except AttributeError:  # another drjit-core: the test skips
        return name
    width.restype, features.restype = ctypes.c_uint32, ctypes.c_char_p
    native = width()
    if name == "llvm_ad_rgb" and native > 4:
        # AVX2 on an AVX-512 CPU, SSE4.2 (with FMA kept: without it LLVM lowers Dr.Jit's fma
        # intrinsics to libm calls, which Dr.Jit refuses) on an AVX2 one
        tier = ("+avx512", "+evex512", "+avx10", "+amx") if native >= 16 else ("+avx", "+f16c")
        lower = ",".join("-" + f[1:] if f.startswith(tier) else f for f in features().decode().split(","))
        set_target(b"x86-64", lower.encode(), ctypes.c_uint32(native // 2))
        with open(os.environ["SIMD_LOG"], "a") as log:
            log.write(f"{native} {width()}\\n")
    return name


variant.set_variant = set_variant
"""


def test_another_simd_width_changes_the_rgb_noise_but_no_gt(base, tmp_path):
    """On a CPU with other SIMD (AVX2 against AVX-512) Mitsuba's LLVM backend compiles other
    instructions: the path-traced noise changes, the GT must not (docs/cluster.md)."""
    import platform

    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the instruction sets named here are x86's")
    site, out, log = tmp_path / "site", tmp_path / "lower_simd", tmp_path / "simd.log"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_LOWER_SIMD)
    code = f"import sys; sys.path.insert(0, {str(ROOT / 'tests')!r}); from conftest import render; render(sys.argv[1])"
    env = dict(os.environ, PYTHONPATH=f"{site}{os.pathsep}{ROOT}", SIMD_LOG=str(log))
    done = subprocess.run([sys.executable, "-c", code, str(out)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    if not log.exists():
        pytest.skip("no LLVM backend, a drjit without jit_llvm_set_target, or one at its narrowest width")
    assert {tuple(int(w) for w in line.split()) for line in log.read_text().splitlines()} in \
        ({(16, 8)}, {(8, 4)})
    theirs, mine = digest(out), digest(base)
    assert theirs.keys() == mine.keys()
    rgb = [name for name in mine if Path(name).parent.name == "rgb"]
    assert any(theirs[name] != mine[name] for name in rgb), \
        "the RGB no longer depends on the SIMD: docs/cluster.md and docs/ablation.md can say so"
    shards = [name for name in mine if name.endswith(".tar")]
    assert shards
    keep = set(mine) - set(rgb) - set(shards)
    assert {k: theirs[k] for k in keep} == {k: mine[k] for k in keep}
    for name in shards:  # the shards carry the RGB too: compare their other members
        assert _members_but_rgb(out / name) == _members_but_rgb(base / name)


def _members_but_rgb(shard: Path) -> dict:
    with tarfile.open(shard) as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers()
                if m.isfile() and not m.name.endswith(".rgb.jpg")}


# The GT of the conftest render (every file but the RGB and the manifest, the shards' members
# too): any change to the GT's bytes fails here. The GT is the same on AVX2 and AVX-512 x86 (the
# SIMD test above). It changed once on purpose, from 8ce53a75002992d8 (137e32d and before):
# the room now occludes like any other surface, so 3 pixels of an object resting 1-5 mm into
# the floor (pybullet's contact) left its visible mask in one of the 4 images (docs/format.md).
# And from 283b40c40b6e3e0b (e74bacc and before): the cameras look at the drawn target nearest
# the targets' mean, as BlenderProc's compute_poi (recipe cameras.poi = "mean" gives the old bytes).
# And from a9c7f9ba0c0c88c5 (89eca53 and before): a model's vertices are those its PLY stores
# (float32), so the render solves the triangles `sogt targets` solves (P0 moved by up to 1.3e-4
# mm); the physics sees the rounded meshes too, so every drop lands a little elsewhere.
GT_DIGEST = "054d31db839703b7f57a7e1443f0ec70ad16d1b980e73fda9bdbd6ce248942bc"


def gt_digest(root: Path) -> str:
    files = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if not p.is_file() or "/rgb/" in rel or rel.endswith(("sogt_render.json", "wds/shards.json")):  # not GT
            continue
        if rel.endswith(".tar"):
            with tarfile.open(p) as tar:
                for m in tar.getmembers():
                    if m.isfile() and not m.name.endswith(".rgb.jpg"):
                        files[rel + ":" + m.name] = hashlib.sha256(tar.extractfile(m).read()).hexdigest()
            continue
        files[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return hashlib.sha256(json.dumps(files, sort_keys=True).encode()).hexdigest()


def test_the_gt_bytes_are_those_sogt_has_always_made(base):
    import platform

    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the digest was taken on x86")
    assert gt_digest(base) == GT_DIGEST


def test_sogt_targets_on_a_render_writes_the_render_s_targets_to_the_byte(base, tmp_path):
    """The render's GT and `sogt targets` (from the render's models/ PLYs, scene_gt.json and
    masks) are one computation: every target file comes out the same bytes."""
    import shutil

    from sogt.bop import paths
    from sogt.jobs.targets import run_targets

    copy = tmp_path / "copy"
    shutil.copytree(base, copy)
    rendered = {k: v for k, v in digest(copy).items() if k.startswith("train_pbr/") and "/rgb/" not in k}
    targets = [k for k in rendered if f"/{paths.TARGETS_DIR}/" in k or k.endswith(".pkl")]
    assert len(targets) > 10
    for name in targets:
        (copy / name).unlink()
    report = run_targets(copy, "train_pbr", layout="both", show_progress=False)
    assert report.instances > 5 and report.errors == []
    again = digest(copy)
    assert [k for k in targets if again.get(k) != rendered[k]] == []
    assert {k: again[k] for k in rendered} == rendered


def test_webdataset_shards_read_back(base):
    import webdataset as wds
    from sogt.bop.rle import rle_to_binary_mask
    from sogt.bop.scenewise import read_mask

    key_to_shard = json.loads((base / "wds" / "key_to_shard.json").read_text())
    assert len(key_to_shard) == 4
    seen = 0
    for sample in wds.WebDataset(str(base / "wds" / "shard-{000000..000001}.tar"), shardshuffle=False):
        scene_id, im_id = (int(x) for x in sample["__key__"].split("_"))
        scene = base / "train_pbr" / f"{scene_id:06d}"
        assert sample["rgb.jpg"] == (scene / "rgb" / f"{im_id:06d}.jpg").read_bytes()
        assert json.loads(sample["gt.json"]) == json.loads((scene / "scene_gt.json").read_text())[str(im_id)]
        masks = json.loads(sample["mask_visib.json"])
        for g, rle in masks.items():
            assert np.array_equal(rle_to_binary_mask(rle), read_mask(scene / "mask_visib" / f"{im_id:06d}_{int(g):06d}.png"))
        assert any(k.startswith("target_") for k in sample)
        assert key_to_shard[sample["__key__"]] == scene_id
        seen += 1
    assert seen == 4


def test_a_finished_output_is_not_rendered_over(base):
    """A finished render says it is complete; the --resume hint is for unfinished ones
    (test_bad_input: "render into an unfinished render without --resume")."""
    from sogt.errors import SogtError

    with pytest.raises(SogtError, match="holds this render, complete: nothing to do"):
        render(base)


def test_lmo_preset_renders_from_a_bop_models_folder(tmp_path, monkeypatch, real_objects):
    from sogt.bop.writer import write_models

    write_models(tmp_path / "bop" / "lmo" / "models", real_objects.objects)
    monkeypatch.setenv("SOGT_BOP_ROOT", str(tmp_path / "bop"))
    report = render(tmp_path / "out", objects="lmo", n=2, fmt="bop", layout="sogt")
    assert report.images == 2
    gt = json.loads((tmp_path / "out" / "train_pbr" / "000000" / "scene_gt.json").read_text())
    assert {g["obj_id"] for g in gt["0"]} <= {1, 5, 6}
    assert run_check(tmp_path / "out", "train_pbr", show_progress=False).ok


@pytest.mark.parametrize("libllvm", [True, False])
@pytest.mark.parametrize("asked", ["--variant", "SOGT_VARIANT"])
def test_the_scalar_variant_is_refused_before_a_byte_is_written(tmp_path, capsys, monkeypatch, libllvm, asked):
    """The RGB pass traces a view as one wave of lanes, which scalar_rgb cannot: the render
    stops with one line naming the fix for this machine, and nothing is made."""
    from sogt.cli import main
    from sogt.render import variant

    monkeypatch.setattr(variant, "find_libllvm", lambda: "/usr/lib/libLLVM-19.so" if libllvm else None)
    args = ["render", "--n", "1", "--out", str(tmp_path / "o")]
    if asked == "SOGT_VARIANT":
        monkeypatch.setenv("SOGT_VARIANT", "scalar_rgb")
    else:
        args += ["--variant", "scalar_rgb"]
    with pytest.raises(SystemExit) as exc:
        main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1, err
    assert ("--variant llvm_ad_rgb" if libllvm else "apt-get install libllvm19") in err[0], err
    assert not (tmp_path / "o").exists()


def test_lmo_without_models_fails_with_download_hint(tmp_path, monkeypatch, capsys):
    from sogt.cli import main

    monkeypatch.delenv("SOGT_BOP_ROOT", raising=False)
    with pytest.raises(SystemExit) as exc:
        main(["render", "--objects", "lmo", "--n", "1", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert "lmo_models.zip" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_rgb_and_gt_share_pixel_centres(tmp_path):
    """A bright object on a dark floor: its rendered silhouette sits on its GT mask."""
    from scipy.spatial.transform import Rotation

    from conftest import sphere_object
    from sogt.catalog.objectset import ObjectSet
    from sogt.render.gtpass import frame_gt
    from sogt.render.raycast import RayCaster
    from sogt.render.rgb import build_scene
    from sogt.render.sampling import Sampling, render_view
    from sogt.scene.layout import Placement, SceneLayout
    from sogt.scene.material import RoomMaterial
    from sogt.scene.recipe import load_recipe

    K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
    objset = ObjectSet("one", {1: sphere_object(1, radius=40.0)}, K=K)
    black = [RoomMaterial("black", np.zeros((8, 8, 3), np.float32), np.full((8, 8), 0.8, np.float32),
                          None, None, 1000.0)] * 5
    layout = SceneLayout([Placement(1, np.eye(3), np.array([60.0, -30.0, 40.0]), 1.0, 0.0, True)], {},
                         2000.0, 2500.0, black, np.full(3, 3.0), np.array([0.0, 0.0, 2000.0]), np.zeros(3))
    R_c2w = Rotation.from_euler("x", 180, degrees=True).as_matrix()  # looking straight down
    R_w2c = R_c2w.T
    t_w2c = -R_w2c @ np.array([0.0, 0.0, 900.0])
    recipe = load_recipe("bop", {"render.spp": 64, "render.max_depth": 2})
    scene = build_scene(layout, objset, [(R_w2c, t_w2c)], Camera(K, 640, 480), recipe)
    rgb = render_view(scene, 0, Sampling(64), 1).astype(float).mean(axis=2)
    gt = frame_gt(RayCaster(objset.objects), layout, R_w2c, t_w2c, K, 640, 480)
    mask = gt.masks_visib[0]
    # The floor still reflects the ceiling: split object from floor half-way between them.
    lit = rgb > (np.median(rgb[mask]) + np.median(rgb[~mask])) / 2
    assert abs(lit.sum() - mask.sum()) < 0.05 * mask.sum()
    vy, vx = np.nonzero(mask)
    ly, lx = np.nonzero(lit)
    assert abs(lx.mean() - vx.mean()) < 0.25 and abs(ly.mean() - vy.mean()) < 0.25


@pytest.mark.slow
def test_ray_executor_gives_the_same_bytes(base, tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        render(tmp_path / "ray", executor="ray")
    finally:
        ray.shutdown()
    assert digest(tmp_path / "ray") == digest(base)


def test_distractors_get_gt_only_when_asked(base, tmp_path):
    def obj_ids(root):
        return set().union(*(SceneReader(d).obj_ids for d in list_scene_dirs(root / "train_pbr")))

    assert max(obj_ids(base)) < 100000  # the default: distractors are occluders only
    overrides = {**FAST, "objects.distractors": [2, 2]}
    out = tmp_path / "with_gt"
    render(out, fmt="bop", layout="sogt", recipe_overrides=overrides, distractor_gt=True)
    ids = obj_ids(out)
    extra = {i for i in ids if i >= 100000}
    assert extra and ids - extra
    info = json.loads((out / "models" / "models_info.json").read_text())
    assert extra <= {int(k) for k in info}
    assert all((out / "models" / f"obj_{i:06d}.ply").exists() for i in extra)
    # Their masks, depth and targets pass the same checks as the targets' (poses against models/).
    report = run_check(out, "train_pbr", show_progress=False)
    assert report.ok, report.summary()
    assert min(report.iou) == 1.0
    # Every shard lists the distractors of the whole run, so shards merge into one models/.
    shard = tmp_path / "shard"
    render(shard, fmt="bop", layout="sogt", recipe_overrides=overrides, distractor_gt=True, shard=(1, 2))
    assert digest(shard / "models") == digest(out / "models")


def test_room_depth_matches_a_per_pixel_slab_test(analytic_objects):
    from scipy.spatial.transform import Rotation
    from sogt.render.gtpass import room_depth
    from sogt.render.raycast import RayCaster

    device = RayCaster(analytic_objects.objects)
    half, height = 2000.0, 2500.0
    rng = np.random.default_rng(5)
    for skew in (0.0, 3.0):
        K = np.array([[572.4, skew, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
        R_w2c = Rotation.random(random_state=int(rng.integers(1000))).as_matrix()
        position = np.array([rng.uniform(-1500, 1500), rng.uniform(-1500, 1500), rng.uniform(100, 2400)])
        t_w2c = -R_w2c @ position
        depth = room_depth(K, R_w2c, t_w2c, half, height, 64, 48)
        # The same expression in one device kernel: equal to rounding.
        on_device = room_depth(K, R_w2c, t_w2c, half, height, 64, 48, device)
        assert device.variant != "scalar_rgb" and np.allclose(on_device, depth, rtol=1e-14, atol=0)
        Kinv = np.linalg.inv(K)
        for v, u in zip(rng.integers(0, 48, 40), rng.integers(0, 64, 40)):
            d = R_w2c.T @ (Kinv @ [u, v, 1.0])
            exits = []
            for axis, (lo, hi) in enumerate(((-half, half), (-half, half), (0.0, height))):
                if d[axis] != 0:
                    exits.append(((hi if d[axis] > 0 else lo) - position[axis]) / d[axis])
            assert depth[v, u] == pytest.approx(min(exits), rel=1e-12)


def _psnr(a, b):
    return 10 * np.log10(255.0 ** 2 / np.mean((a.astype(float) - b.astype(float)) ** 2))


def _small_view(seed=11, max_depth=3):
    """A 160 x 120 BOP-recipe view of the demo set: (scene, its GT, K)."""
    from sogt.catalog import load_object_set
    from sogt.render.gtpass import frame_gt
    from sogt.render.raycast import RayCaster
    from sogt.render.rgb import build_scene
    from sogt.scene.cameras import sample_cameras
    from sogt.scene.layout import compose_scene
    from sogt.scene.recipe import load_recipe

    objset = load_object_set("demo")
    K = objset.K * np.array([[0.25], [0.25], [1.0]])  # a 160 x 120 view, for speed
    rng = np.random.default_rng([seed, 0])
    recipe = load_recipe("bop", {**FAST, "render.max_depth": max_depth})
    layout = compose_scene(recipe, objset, rng)
    cameras = sample_cameras(layout, objset, recipe, (350.0, 1500.0), Camera(K, 160, 120), 1, rng)
    gt = frame_gt(RayCaster({**objset.objects, **layout.distractors}), layout, *cameras[0], K, 160, 120)
    return build_scene(layout, objset, cameras, Camera(K, 160, 120), recipe), gt, K


def test_denoise_brings_a_few_samples_close_to_many():
    """Open Image Denoise on a 2-spp render lands nearer a 256-spp reference than the noise."""
    from sogt.render.sampling import Sampling, render_view

    plain = _small_view()[0]
    reference = render_view(plain, 0, Sampling(256), 1)
    noisy = render_view(plain, 0, Sampling(2), 2)
    denoised = render_view(plain, 0, Sampling(2, denoise=True), 2)
    assert denoised.shape == reference.shape == (120, 160, 3) and denoised.dtype == np.uint8
    assert _psnr(denoised, reference) > _psnr(noisy, reference) + 4.0


def test_waves_give_each_pixel_its_samples(monkeypatch):
    """spp in every pixel and crop_spp in the window's, in waves of at most WAVE_LANES lanes
    that never split a pixel's samples."""
    from sogt.render import sampling

    monkeypatch.setattr(sampling, "WAVE_LANES", 10)
    window = np.array([3, 4, 10, 11])
    counts, lanes = np.zeros(12), []
    for wave in sampling.waves(12, window, sampling.Sampling(2, 7)):
        for pixels, spp in wave:
            np.add.at(counts, pixels, spp)
        lanes.append(sum(len(p) * spp for p, spp in wave))
    expected = np.full(12, 2)
    expected[window] = 7
    assert (counts == expected).all() and lanes == [10, 10, 9, 10, 5]
    assert sampling.Sampling(8, 4).samples(True) == 8  # crop_spp is a floor, never fewer samples
    big = list(sampling.waves(12, window, sampling.Sampling(64)))  # more samples than a wave holds
    assert [[(len(p), spp) for p, spp in w] for w in big] == [[(1, 64)]] * 12
    monkeypatch.setattr(sampling, "WAVE_LANES", 1 << 21)
    assert len(list(sampling.waves(640 * 480, np.arange(1000), sampling.Sampling(2, 8)))) == 1


def test_window_pixels_are_the_union_of_centred_zoom_boxes():
    from sogt.gt.dzi import window_pixels, zoom_box

    boxes = [[10, 20, 30, 12], [-5, 100, 20, 30], [150, 110, 40, 40], [-1, -1, -1, -1]]
    got = window_pixels(boxes, (160, 120))
    inside = np.zeros((120, 160), bool)
    for box in boxes[:3]:  # pixel by pixel: inside the square of side s whose first pixel is c - (s - 1) / 2
        center, side = zoom_box(box, None, (160, 120))
        for v in range(120):
            for u in range(160):
                first = center - (side - 1) / 2
                inside[v, u] |= first[0] <= u < first[0] + side and first[1] <= v < first[1] + side
    assert (got == np.flatnonzero(inside)).all()


def test_crop_samples_change_only_the_windows_and_bring_them_closer():
    """The same seed draws the same samples everywhere; the window's extra samples only add to
    its own pixels, and bring them nearer a 256-spp reference."""
    from sogt.gt.dzi import window_pixels
    from sogt.render.sampling import Sampling, render_linear

    scene, gt, _ = _small_view(seed=12)
    window = window_pixels([info["bbox_visib"] for info in gt.infos], (160, 120))
    assert 0 < len(window) < 160 * 120
    base = render_linear(scene, 0, Sampling(2), 5).reshape(-1, 3)
    more = render_linear(scene, 0, Sampling(2, 16), 5, window).reshape(-1, 3)
    reference = render_linear(scene, 0, Sampling(256), 6).reshape(-1, 3)
    outside = np.ones(len(base), bool)
    outside[window] = False
    assert (base[outside] == more[outside]).all()
    err = lambda a: np.mean((a[window] - reference[window]) ** 2)  # noqa: E731
    assert err(more) < 0.5 * err(base)


def test_the_rgb_does_not_depend_on_drjit_s_thread_count():
    """Each pixel's samples are summed by numpy in lane order, never by atomic adds."""
    import drjit as dr

    from sogt.render.sampling import Sampling, render_linear

    scene = _small_view(seed=13)[0]
    before = dr.thread_count()
    try:
        dr.set_thread_count(1)
        one = render_linear(scene, 0, Sampling(8), 3)
        dr.set_thread_count(max(2, before))
        many = render_linear(scene, 0, Sampling(8), 3)
    finally:
        dr.set_thread_count(before)
    assert one.tobytes() == many.tobytes()


def _lit_sphere(bsdf_of_mesh, specular: float) -> np.ndarray:
    """A sphere under a point light, through `object_meshes` (per-vertex specular), its BSDF
    replaced by bsdf_of_mesh(specular) unless that is None: (H, W, 3) linear."""
    import mitsuba as mi

    from conftest import sphere_object
    from sogt.catalog.objectset import ObjectSet
    from sogt.render.rgb import object_meshes
    from sogt.render.variant import set_variant
    from sogt.scene.layout import Placement, SceneLayout
    from sogt.testing import render_shapes

    set_variant(None)
    sphere = sphere_object(1, radius=50.0)
    sphere.vertex_colors = np.full((len(sphere.vertices), 3), 0.4, np.float32)
    layout = SceneLayout([Placement(1, np.eye(3), np.zeros(3), 0.3, specular, True)], {}, 2000.0, 2500.0, [],
                         np.zeros(3), np.zeros(3), np.zeros(3))
    meshes = object_meshes(layout, ObjectSet("one", {1: sphere}))
    if bsdf_of_mesh is not None:
        for mesh in meshes.values():
            mesh.set_bsdf(mi.load_dict(bsdf_of_mesh(specular)))
    K = np.array([[300.0, 0, 40], [0, 300.0, 40], [0, 0, 1]])
    light = {"light": {"type": "point", "position": [0.3, -0.2, -0.4], "intensity": {"type": "rgb", "value": [0.2] * 3}}}
    return render_shapes(meshes, light, (np.eye(3), np.array([0.0, 0.0, 400.0])), Camera(K, 80, 80), spp=256)


def test_the_specular_blend_equals_the_principled_bsdf():
    """Objects share one BSDF whose specular comes per vertex, as a blend of specular 0 and 1:
    it renders as Mitsuba's principled BSDF with that specular (Schlick F0 = 0.08 s is linear
    in s), while specular 0 and 1 differ far more."""
    def principled(specular):
        return {"type": "twosided", "material": {
            "type": "principled", "base_color": {"type": "mesh_attribute", "name": "vertex_color"},
            "roughness": 0.3, "specular": specular}}

    blended = _lit_sphere(None, 0.6)
    apart = np.abs(_lit_sphere(principled, 0.0) - _lit_sphere(principled, 1.0)).mean()
    assert np.abs(blended - _lit_sphere(principled, 0.6)).mean() < 0.02 * apart  # measured: 0.002
    assert np.abs(blended - _lit_sphere(principled, 0.3)).mean() > 0.1 * apart  # measured: 0.3


def test_the_texture_atlas_holds_each_texture_at_its_uv():
    """Every model texel read through the atlas's uv is the model's own texel."""
    from dataclasses import replace

    from sogt.catalog import load_object_set
    from sogt.render.rgb import texture_atlas

    demo = load_object_set("demo")
    textured = [m for m in demo.objects.values() if m.texture is not None]
    big = replace(textured[0], obj_id=99, texture=np.random.default_rng(0).integers(0, 255, (1500, 700, 3), np.uint8))
    atlas = texture_atlas(list(demo.objects.values()) + [big])
    assert set(atlas.rects) == {m.obj_id for m in textured} | {99}
    assert max(atlas.rects[99][2:]) == 1024  # shrunk to MAX_OBJECT_TEXELS
    rng = np.random.default_rng(1)
    for model in textured:
        h, w = model.texture.shape[:2]
        texel = rng.integers(0, [w, h], size=(200, 2))
        uv = np.stack([(texel[:, 0] + 0.5) / w, 1.0 - (texel[:, 1] + 0.5) / h], axis=1)  # OBJ's v runs up
        at = atlas.uv(model.obj_id, uv) * np.array([atlas.image.shape[1], atlas.image.shape[0]])
        got = atlas.image[np.floor(at[:, 1]).astype(int), np.floor(at[:, 0]).astype(int)]
        assert (got == model.texture[texel[:, 1], texel[:, 0]]).all()


def test_the_gt_does_not_depend_on_the_sampling(tmp_path):
    """Masks, depth, gt_info and targets are the same bytes at any spp, crop_spp, crop region,
    guides or denoiser."""
    render(tmp_path / "a", n=2, fmt="bop", layout="sogt")
    a = digest(tmp_path / "a")
    for k, other in enumerate(({"render.spp": 3, "render.crop_spp": 0, "render.denoise": False},
                               {"render.crop_spp": 4, "render.crop_region": "crops", "render.guide_spp": 0,
                                "render.denoise_quality": "high"})):
        render(tmp_path / f"b{k}", n=2, fmt="bop", layout="sogt", recipe_overrides={**FAST, **other})
        b = digest(tmp_path / f"b{k}")
        assert a.keys() == b.keys()
        for name in a:
            assert (a[name] != b[name]) == ("/rgb/" in name or name == "sogt_render.json"), name


def test_denoised_renders_are_deterministic_across_workers(tmp_path):
    overrides = {**FAST, "render.denoise": True}
    # Two drops, so that two workers (one thread each) do share the work of one (two threads).
    render(tmp_path / "one", n=4, recipe_overrides=overrides, fmt="bop", layout="sogt")
    render(tmp_path / "two", n=4, recipe_overrides=overrides, fmt="bop", layout="sogt", workers=2)
    assert digest(tmp_path / "one") == digest(tmp_path / "two")
    # Denoising changes the colour images only: GT, targets and metadata keep their bytes.
    render(tmp_path / "plain", n=4, fmt="bop", layout="sogt", recipe_overrides={**FAST, "render.denoise": False})
    denoised, plain = digest(tmp_path / "one"), digest(tmp_path / "plain")
    assert denoised.keys() == plain.keys()
    for name in denoised:
        # The manifest records the setting; the denoised colour is all that differs.
        assert (denoised[name] != plain[name]) == ("/rgb/" in name or name == "sogt_render.json"), name


def test_a_plan_of_twenty_million_images_starts_at_once(tmp_path, monkeypatch):
    """--n 20,000,000 makes no folder before its first drop and holds no plan in memory."""
    import sogt.jobs.render as job
    from sogt.errors import SogtError

    rendered_drops = []

    def first_drop(g):
        rendered_drops.append(g)
        raise SogtError("stopped after the first drop")

    monkeypatch.setattr(job, "DROPS_PER_PROCESS", None)
    monkeypatch.setattr(job, "render_drop", first_drop)
    with pytest.raises(SogtError, match="stopped after the first drop"):
        render(tmp_path / "big", n=20_000_000, images_per_scene=1000, fmt="bop")
    assert rendered_drops == [0]
    assert not (tmp_path / "big" / "train_pbr").exists()


def test_a_scene_size_that_drops_cannot_fill_is_announced(tmp_path):
    """Drops hold cameras.per_scene views: folders of another size are said, in one line."""
    from sogt.errors import SogtWarning

    with pytest.warns(SogtWarning, match=r"--images-per-scene 3 is not a multiple of the 2 views of a drop "
                                         r"\(cameras.per_scene\): scene folders will hold 2 images"):
        render(tmp_path / "odd", n=2, images_per_scene=3, fmt="bop", layout="sogt")
    assert sorted(p.name for p in (tmp_path / "odd" / "train_pbr").iterdir() if p.is_dir()) == ["000000"]


def test_workers_beyond_the_drops_are_not_started(tmp_path, monkeypatch):
    """One drop and --workers 2: one worker on every thread, not one thread while the other idles."""
    import sogt.jobs.render as job

    seen = []

    def recording(func, tasks, workers, init, initargs, *rest, **kw):
        seen.append((workers, initargs[1]))
        return job_map(func, tasks, workers, init, initargs, *rest, **kw)

    job_map = job.ordered_map
    monkeypatch.setattr(job, "ordered_map", recording)
    render(tmp_path / "one_drop", n=2, workers=2, fmt="bop", layout="sogt")
    render(tmp_path / "two_drops", n=4, workers=2, fmt="bop", layout="sogt")
    assert seen == [(1, None), (2, 1)]
