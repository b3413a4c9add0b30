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

from conftest import FAST, ROOT, another_cpu, render
from sogt.bop.scenewise import SceneReader, list_scene_dirs
from sogt.jobs.check import run_check



def digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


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
                assert info["px_count_visib"] == visib.sum()
                assert info["visib_fract"] == pytest.approx(visib.sum() / max(info["px_count_all"], 1))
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
        # AVX2 on an AVX-512 CPU, SSE4.2 on an AVX2 one
        tier = ("+avx512", "+evex512", "+avx10", "+amx") if native >= 16 else ("+avx", "+fma", "+f16c")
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


def test_existing_output_needs_resume(base):
    from sogt.errors import SogtError

    with pytest.raises(SogtError, match="--resume"):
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
    from sogt.render.rgb import build_scene, render_view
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
    scene = build_scene(layout, objset, [(R_w2c, t_w2c)], K, 640, 480, recipe)
    rgb = render_view(scene, 0, 64, 1).astype(float).mean(axis=2)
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


def test_denoise_brings_a_few_samples_close_to_many():
    """Open Image Denoise on a 2-spp render lands nearer a 256-spp reference than the noise."""
    from sogt.catalog import load_object_set
    from sogt.render.rgb import build_scene, render_view
    from sogt.scene.cameras import sample_cameras
    from sogt.scene.layout import compose_scene
    from sogt.scene.recipe import load_recipe

    objset = load_object_set("demo")
    K = objset.K * np.array([[0.25], [0.25], [1.0]])  # a 160 x 120 view, for speed
    rng = np.random.default_rng([11, 0])
    recipe = load_recipe("bop", {**FAST, "render.max_depth": 3})
    layout = compose_scene(recipe, objset, rng)
    cameras = sample_cameras(layout, objset, recipe, (350.0, 1500.0), K, 160, 120, 1, rng)
    plain = build_scene(layout, objset, cameras, K, 160, 120, recipe)
    reference = render_view(plain, 0, 256, 1)
    noisy = render_view(plain, 0, 2, 2)
    denoised = render_view(plain, 0, 2, 2, denoised=True)
    assert denoised.shape == reference.shape == (120, 160, 3) and denoised.dtype == np.uint8
    assert _psnr(denoised, reference) > _psnr(noisy, reference) + 4.0


def test_denoised_renders_are_deterministic_across_workers(tmp_path):
    overrides = {**FAST, "render.denoise": True}
    render(tmp_path / "one", n=2, recipe_overrides=overrides, fmt="bop", layout="sogt")
    render(tmp_path / "two", n=2, recipe_overrides=overrides, fmt="bop", layout="sogt", workers=2)
    assert digest(tmp_path / "one") == digest(tmp_path / "two")
    # Denoising changes the colour images only: GT, targets and metadata keep their bytes.
    render(tmp_path / "plain", n=2, fmt="bop", layout="sogt")
    denoised, plain = digest(tmp_path / "one"), digest(tmp_path / "plain")
    assert denoised.keys() == plain.keys()
    for name in denoised:
        # The manifest records the setting; the denoised colour is all that differs.
        assert (denoised[name] != plain[name]) == ("/rgb/" in name or name == "sogt_render.json"), name


def _square(x):
    return x * x


def _no_init():
    pass


def test_workers_draw_tasks_lazily():
    """An endless plan: the pool draws only a few tasks ahead of the results taken."""
    import itertools

    from sogt.jobs.pool import ordered_map

    drawn = []

    def endless():
        for k in itertools.count():
            drawn.append(k)
            yield k

    results = ordered_map(_square, endless(), 2, _no_init, ())
    assert [next(results) for _ in range(20)] == [k * k for k in range(20)]
    results.close()  # stops the pool; its feeder must not hang
    assert len(drawn) < 20 + 4 * 2 + 2


def _die_on_three(x):
    import os
    import signal

    if x == 3:
        os.kill(os.getpid(), signal.SIGKILL)  # as the kernel's OOM killer would
    return x


def test_a_worker_that_dies_stops_the_map_with_one_error():
    from sogt.errors import SogtError
    from sogt.jobs.pool import ordered_map

    for per_process in (None, 1):
        results = ordered_map(_die_on_three, range(8), 2, _no_init, (), tasks_per_process=per_process)
        with pytest.raises(SogtError, match="a worker process died"):
            list(results)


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
