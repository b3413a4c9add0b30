"""Small BOP datasets built on the fly, for tests and benchmarks (like numpy.testing)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from scipy.spatial.transform import Rotation

from .bop import paths, records
from .bop.writer import write_models
from .camera import Camera, pixel_rays
from .catalog.objectset import ObjectSet
from .eval.metrics import RANDOM_ROTATION_MEDIAN_DEG
from .gt import first_hit, gt_infos, instance_masks


def random_poses(rng, n: int, K: np.ndarray, width: int, height: int, z_range=(500.0, 1000.0),
                 centres=(0.15, 0.85)):
    """n (R, t) poses at depths z_range (mm) whose origins project at (u, v) drawn from
    centres = (lo, hi), fractions of the image's width and height (beyond [0, 1]: off it)."""
    poses = []
    lo, hi = centres
    for _ in range(n):
        R = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
        z = rng.uniform(*z_range)
        u, v = rng.uniform(lo * width, hi * width), rng.uniform(lo * height, hi * height)
        poses.append((R, pixel_rays(K, [u], [v])[0] * z))
    return poses


@dataclass(frozen=True)
class RandomScenes:
    """What `make_bop_dataset` draws: n_scenes of n_images each, per_image instances per
    image (or an inclusive (low, high) range), from `seed`; z_range, centres: as for
    `random_poses`; with_masks: write mask/ and mask_visib/; depth_scale: mm per depth unit."""

    n_scenes: int = 1
    n_images: int = 3
    per_image: int | tuple[int, int] = 4
    seed: int = 0
    with_masks: bool = True
    depth_scale: float = 0.1
    z_range: tuple[float, float] = (500.0, 1000.0)
    centres: tuple[float, float] = (0.15, 0.85)


def make_bop_dataset(root: str | Path, objset: ObjectSet, split: str = paths.DEFAULT_SPLIT, **scenes) -> Path:
    """Write a BOP scene-wise dataset of random poses of `objset`'s objects, with exact
    masks, depth and gt_info from sogt's own ray caster; scenes: `RandomScenes` fields.
    Returns the dataset folder."""
    from .render.raycast import RayCaster

    spec = RandomScenes(**scenes)
    n_scenes, n_images, per_image, seed = spec.n_scenes, spec.n_images, spec.per_image, spec.seed
    with_masks, depth_scale, z_range, centres = spec.with_masks, spec.depth_scale, spec.z_range, spec.centres

    root = Path(root)
    write_models(root / paths.MODELS, objset.objects)
    K = objset.K
    W, H = objset.width, objset.height
    records.CAMERA.write(root / paths.CAMERA, records.camera_file(K, W, H, depth_scale))
    caster = RayCaster(objset.objects)
    rng = np.random.default_rng(seed)
    ids = objset.obj_ids
    for scene_id in range(n_scenes):
        sdir = paths.scene_dir(root / split, scene_id)
        scene_gt, scene_cam, scene_info = {}, {}, {}
        for im_id in range(n_images):
            n = per_image if isinstance(per_image, int) else int(rng.integers(per_image[0], per_image[1] + 1))
            obj_ids = [int(rng.choice(ids)) for _ in range(n)]
            poses = random_poses(rng, n, K, W, H, z_range, centres)
            hits = caster.cast_frame(K, poses, obj_ids, W, H, margin=1)
            inst_ids, zmap = first_hit(hits.inst, hits.u, hits.v, hits.z, W, H)
            depth = np.round(zmap / depth_scale).astype(np.uint16)
            iio.imwrite(_mk(paths.depth_path(sdir, im_id)), depth)
            gray = (40 + 30 * (inst_ids + 1) % 200).astype(np.uint8)
            iio.imwrite(_mk(paths.rgb_path(sdir, im_id, "png")), np.repeat(gray[..., None], 3, axis=2))
            scene_gt[str(im_id)] = [records.gt_entry(R, t, o) for (R, t), o in zip(poses, obj_ids)]
            scene_cam[str(im_id)] = records.camera_entry(K, depth_scale)
            full, visib, full_px, visib_px = instance_masks(hits.inst, hits.u, hits.v, inst_ids, list(range(n)), W, H,
                                                            hits.margin)
            if with_masks:
                for k in range(n):
                    iio.imwrite(_mk(paths.mask_path(sdir, im_id, k, paths.MASK_FULL)), full[k].astype(np.uint8) * 255)
                    iio.imwrite(_mk(paths.mask_path(sdir, im_id, k, paths.MASK_VISIB)), visib[k].astype(np.uint8) * 255)
            infos = gt_infos(full_px, visib_px, n, W, H, depth > 0)
            scene_info[str(im_id)] = infos
        records.SCENE_CAMERA.write(sdir / paths.SCENE_CAMERA, scene_cam)
        records.SCENE_GT_INFO.write(sdir / paths.SCENE_GT_INFO, scene_info)
        records.SCENE_GT.write(sdir / paths.SCENE_GT, scene_gt)
    return root


def _mk(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def gt_box_pose_errors(model, data: str | Path, split: str, scene_ids, min_visib: float = 0.1) -> dict:
    """The network's pose errors on the instances of `scene_ids` with visib_fract >= min_visib,
    each predicted in its exact visible box (no box noise) and matched to its own instance.
    model: a checkpoint path, or a (network, obj_ids) pair as the trainer holds it. Returns
    arrays over the instances: rot_deg, t_mm, and add_d, the ADD (ADD-S for objects with
    symmetries) error in units of the object's diameter; "ADD(-S) 0.1d" is the fraction of
    add_d < 0.1."""
    from .bop.scenewise import SceneReader, split_dir
    from .catalog.objectset import load_models_dir
    from .eval.metrics import add, adi, is_symmetric, rotation_error_deg, translation_error_mm
    from .eval.predict import predict_net, predictor

    data = Path(data)
    models = load_models_dir(data / paths.MODELS).objects
    boxes = {}
    for scene_id in scene_ids:
        scene = SceneReader(paths.scene_dir(split_dir(data, split), scene_id))
        for im_id in scene.im_ids:
            for ins, info in zip(scene.frame(im_id).instances, scene.gt_info(im_id)):
                if info.visib_fract >= min_visib:
                    boxes[(scene_id, im_id, ins.obj_id, tuple(info.bbox_visib))] = ins
    if isinstance(model, (str, Path)):
        model = predictor(model, "cpu")
    listed = [((s, i), obj, list(box), 1.0) for s, i, obj, box in boxes]
    estimates = predict_net(*model, data, split, listed, scenes=list(scene_ids), show_progress=False)
    if len(estimates) != len(boxes):
        raise AssertionError(f"{len(estimates)} estimates for {len(boxes)} boxes")
    rot, trans, add_d = [], [], []
    for e, g in zip(estimates, boxes.values()):  # predict keeps the order of an image's boxes
        obj = models[g.obj_id]
        distance = adi if is_symmetric(obj.info) else add
        rot.append(rotation_error_deg(e.R, g.R))
        trans.append(translation_error_mm(e.t, g.t))
        add_d.append(distance(e.R, e.t, g.R, g.t, obj.vertices) / obj.diameter)
    return {"rot_deg": np.array(rot), "t_mm": np.array(trans), "add_d": np.array(add_d)}


def dome_height(size: int) -> np.ndarray:
    """(size, size) float64: 1 - 4 r^2 around the tile's centre, 0 beyond r = 0.5 (r in tiles)."""
    yy, xx = np.mgrid[0:size, 0:size] / (size - 1)
    return np.clip(1.0 - 4.0 * ((xx - 0.5) ** 2 + (yy - 0.5) ** 2), 0.0, None)


def render_shapes(shapes: dict, emitters: dict, pose_w2c: tuple[np.ndarray, np.ndarray], camera: Camera,
                  spp: int = 64, seed: int = 0) -> np.ndarray:
    """(height, width, 3) float64 linear RGB of Mitsuba shape and emitter dicts (metres) seen
    by the OpenCV camera (its K and size) at pose_w2c (R, t mm), path traced with 3 bounces."""
    R_w2c, t_w2c = pose_w2c
    from .render.rgb import sensor_dict
    from .render.variant import set_variant

    set_variant(None)
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": 3},
                          "sensor": sensor_dict(R_w2c, t_w2c, camera.K, camera.width, camera.height, spp),
                          **shapes, **emitters})
    return np.asarray(mi.render(scene, spp=spp, seed=seed), np.float64)


def make_material_folder(root: str | Path, materials: dict[str, tuple[str, ...]], size: int = 32, seed: int = 0) -> Path:
    """A cc_textures/ambientCG-style folder: root/NAME/NAME_2K-PNG_MAP.png for each NAME and
    each MAP of materials[NAME] (Color, Roughness, NormalGL, NormalDX, Metalness, Displacement),
    filled with small seeded maps: a colour gradient, mid roughness, a dome of normals."""
    from .scene.material import normal_map

    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / (size - 1)
    dome = dome_height(size)
    gl = normal_map(dome, size / 4)
    dx = gl.copy()
    dx[..., 1] = 1.0 - dx[..., 1]
    maps = {
        "Color": lambda: np.stack([xx, yy, np.full_like(xx, rng.uniform(0.2, 0.8))], -1),
        "Roughness": lambda: np.full((size, size), rng.uniform(0.3, 0.7)),
        "NormalGL": lambda: gl, "NormalDX": lambda: dx,
        "Metalness": lambda: (xx > 0.5).astype(float), "Displacement": lambda: dome,
    }
    root = Path(root)
    for name, kinds in materials.items():
        for kind in kinds:
            path = _mk(root / name / f"{name}_2K-PNG_{kind}.png")
            iio.imwrite(path, (np.clip(maps[kind](), 0, 1) * 255 + 0.5).astype(np.uint8))
    return root




def pose_figures(errors: dict) -> dict:
    """gt_box_pose_errors' figures: median rotation (deg) and translation (mm) errors, and
    the ADD(-S) recalls (fractions) at 0.1 and 0.05 diameters."""
    return {"rot_deg": float(np.median(errors["rot_deg"])), "t_mm": float(np.median(errors["t_mm"])),
            "add_01d": float(np.mean(errors["add_d"] < 0.1)), "add_005d": float(np.mean(errors["add_d"] < 0.05))}


def pose_summary(errors: dict) -> str:
    """One line of `pose_figures`, with the chance level and the instance count."""
    f = pose_figures(errors)
    return (f"median rotation {f['rot_deg']:6.2f} deg (chance {RANDOM_ROTATION_MEDIAN_DEG:.1f}), translation "
            f"{f['t_mm']:6.1f} mm, ADD(-S) 0.1d {100 * f['add_01d']:5.1f}%, "
            f"0.05d {100 * f['add_005d']:5.1f}% over {len(errors['add_d'])} instances")
