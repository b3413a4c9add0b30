"""Benchmark of the room materials (issue 15). Prints ratios against a baseline timed in this run.

The same layout and cameras are path traced with three kinds of room material, interleaved:
- baseline: what sogt rendered before issue 15, a principled BSDF with a colour bitmap and
  constant roughness 0.8 / specular 0.3 (the 256x256 two-colour procedural texture);
- procedural: today's default, 512x512 colour, roughness and normal maps (some metalness);
- cc folder: a 1024x1024 ambientCG-style material (colour, roughness, NormalGL), the size
  sogt reads at most.
Also the milliseconds to make one material (once per scene: 25 images), and how often the
BOP recipe's cameras see the walls (ray casts of a pixel grid against the room's box).

Run: python3 benchmarks/materials.py [--spp 16] [--views 3] [--repeats 3] [--scenes 12]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sogt.catalog import load_object_set  # noqa: E402
from sogt.render import rgb  # noqa: E402
from sogt.render.sampling import Sampling, render_view  # noqa: E402
from sogt.scene.cameras import sample_cameras  # noqa: E402
from sogt.scene.layout import compose_scene  # noqa: E402
from sogt.scene.material import RoomMaterial  # noqa: E402
from sogt.scene.material_folder import load_material, material_library  # noqa: E402
from sogt.scene.procedural import procedural_material  # noqa: E402
from sogt.scene.recipe import load_recipe  # noqa: E402
from sogt.testing import make_material_folder  # noqa: E402

PLANE_BSDF = rgb.plane_bsdf


def baseline_bsdf(material: RoomMaterial, repeat) -> dict:
    """The room BSDF before issue 15: colour bitmap repeated 4 times, constant roughness."""
    import mitsuba as mi

    return {"type": "principled", "roughness": 0.8, "specular": 0.3,
            "base_color": {"type": "bitmap", "bitmap": mi.Bitmap(material.color), "raw": False,
                           "to_uv": mi.ScalarTransform4f().scale([4.0, 4.0, 1.0])}}


def seconds_per_image(layout, objset, cams, recipe, spp: int, old: bool) -> float:
    rgb.plane_bsdf = baseline_bsdf if old else PLANE_BSDF
    try:
        scene = rgb.build_scene(layout, objset, cams, objset.camera, recipe)
    finally:
        rgb.plane_bsdf = PLANE_BSDF
    render_view(scene, 0, Sampling(1), 0)  # compile
    start = time.perf_counter()
    for view in range(len(cams)):
        render_view(scene, view, Sampling(spp), view)
    return (time.perf_counter() - start) / len(cams)


def wall_fractions(n_scenes: int) -> np.ndarray:
    """For each camera of n_scenes BOP-recipe scenes of the demo set (25 each), the fraction
    of a 64 x 48 pixel grid whose ray meets a wall before the floor or the ceiling."""
    from sogt.camera import camera_center_in_model, pixel_rays

    objset = load_object_set("demo")
    recipe = load_recipe("bop")
    room = recipe["room"]
    half, height = float(room["half_size"]), float(room["height"])
    u, v = np.meshgrid(np.linspace(0, 639, 64), np.linspace(0, 479, 48))
    rays = pixel_rays(objset.K, u.ravel(), v.ravel())
    out = []
    for g in range(n_scenes):
        rng = np.random.default_rng([0, g])
        layout = compose_scene(recipe, objset, rng)
        for R, t in sample_cameras(layout, objset, recipe, (350.0, 1500.0), objset.camera, 25, rng):
            o, d = camera_center_in_model(R, t), rays @ R  # world directions: R^T d
            with np.errstate(divide="ignore", invalid="ignore"):
                floor_ceiling = np.where(d[:, 2] < 0, -o[2] / d[:, 2], (height - o[2]) / d[:, 2])
                walls = np.min([np.where(d[:, k] > 0, (half - o[k]) / d[:, k], (-half - o[k]) / d[:, k])
                                for k in (0, 1)], axis=0)
            out.append(float(np.mean(walls < floor_ceiling)))
    return np.array(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenes", type=int, default=12)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.processor() or '?'}, {os.cpu_count()} cores")
    seen = wall_fractions(args.scenes)
    print(f"walls in view: {np.mean(seen > 0):.0%} of {len(seen)} BOP-recipe views show a wall, "
          f"{np.mean(seen > 0.1):.0%} one over a tenth of the image (mean share {seen.mean():.1%})")
    objset = load_object_set("demo")
    recipe = load_recipe("bop")
    rng = np.random.default_rng([21, 0])
    layout = compose_scene(recipe, objset, rng)
    cams = sample_cameras(layout, objset, recipe, (350.0, 1500.0), objset.camera, args.views, rng)
    with tempfile.TemporaryDirectory() as tmp:
        folder = make_material_folder(Path(tmp), {"Big01": ("Color", "Roughness", "NormalGL")}, size=1024)
        cc = load_material(material_library(folder).materials[0], 1000.0)
        make = {"procedural": lambda k: procedural_material(np.random.default_rng([k])),
                "cc folder": lambda k: load_material(material_library(folder, check=False).materials[0], 1000.0)}
        for name, fn in make.items():
            fn(0)
            start = time.perf_counter()
            for k in range(5):
                fn(k)
            print(f"make one {name} material: {(time.perf_counter() - start) / 5 * 1e3:.0f} ms (once per scene of 25 images)")
    kinds = {"baseline": (layout.materials, True), "procedural": (layout.materials, False), "cc folder": ([cc] * 5, False)}
    best = {k: float("inf") for k in kinds}
    for _ in range(args.repeats):
        for name, (materials, old) in kinds.items():
            layout.materials = materials
            best[name] = min(best[name], seconds_per_image(layout, objset, cams, recipe, args.spp, old))
    for name, s in best.items():
        print(f"{name:>10}: {s:.2f} s per 640x480 image at {args.spp} spp "
              f"({s / best['baseline']:.2f}x baseline; best of {args.repeats})")


if __name__ == "__main__":
    main()
