"""Benchmark of a split's index start-up (issue 29): the time to open and check every scene's
JSON records (scene_gt, scene_camera, scene_gt_info) as `sogt train` and `sogt targets` do
before their first image.

The split is synthetic and JSON-only: SCENES folders of 1,000 images with 20 instances each
(as a BOP PBR scene). Run the same command on two trees (`git worktree`) in the same minutes
to compare them; the script prints its own figures and the share spent in plain JSON parsing.

Run: python3 benchmarks/index.py [--images 3000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sogt.bop import paths  # noqa: E402
from sogt.bop.scenewise import SceneReader, list_scene_dirs  # noqa: E402

IMAGES_PER_SCENE = 1000
INSTANCES = 20


def write_split(root: Path, n_images: int, seed: int = 0) -> Path:
    """A JSON-only BOP split of n_images in scenes of 1,000, with valid random records."""
    rng = np.random.default_rng(seed)
    split = root / "train_pbr"
    for scene_id in range(-(-n_images // IMAGES_PER_SCENE)):
        ims = range(min(IMAGES_PER_SCENE, n_images - scene_id * IMAGES_PER_SCENE))
        gt, cam, info = {}, {}, {}
        for im in ims:
            q, _ = np.linalg.qr(rng.normal(size=(INSTANCES, 3, 3)))
            gt[str(im)] = [{"cam_R_m2c": q[k].ravel().tolist(), "cam_t_m2c": rng.uniform(-200, 900, 3).tolist(),
                            "obj_id": int(rng.integers(1, 16))} for k in range(INSTANCES)]
            cam[str(im)] = {"cam_K": [572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0], "depth_scale": 0.1}
            info[str(im)] = [{"bbox_obj": [10, 20, 30, 40], "bbox_visib": [10, 20, 30, 40], "px_count_all": 900,
                              "px_count_valid": 900, "px_count_visib": 800, "visib_fract": 0.88}
                             for _ in range(INSTANCES)]
        folder = split / f"{scene_id:06d}"
        folder.mkdir(parents=True)
        for name, record in ((paths.SCENE_GT, gt), (paths.SCENE_CAMERA, cam), (paths.SCENE_GT_INFO, info)):
            (folder / name).write_text(json.dumps(record, indent=2))
    return split


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"# machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        split = write_split(Path(tmp), args.images)
        scenes = list_scene_dirs(split)
        index, parse = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            readers = [SceneReader(s) for s in scenes]
            for r in readers:
                for im in r.im_ids:
                    r.gt_info(im)
            index.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for s in scenes:
                for name in (paths.SCENE_GT, paths.SCENE_CAMERA, paths.SCENE_GT_INFO):
                    json.loads((s / name).read_bytes())
            parse.append(time.perf_counter() - t0)
    best, plain = min(index), min(parse)
    print(f"index of {args.images} images ({len(scenes)} scenes x {INSTANCES} instances): best {best:.2f} s of "
          f"{args.repeat} (all: {', '.join(f'{x:.2f}' for x in index)}); plain json.loads of the same files "
          f"{plain:.2f} s, so checking costs {best / plain:.2f}x the parse")


if __name__ == "__main__":
    main()
