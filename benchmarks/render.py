"""Benchmark of `sogt render` (issue 3). Prints ratios against baselines timed in this run.

1. Seconds per 640x480 image at spp 16 and 64, split into physics, RGB, GT and writing.
2. The llvm variant against scalar (RGB at 8 spp on one view, the GT pass on one frame).
3. Milliseconds per frame of the GT pass with 20 objects.
4. Resident and peak RSS after 50 and after --long images (flat memory over long runs).

Run: python3 benchmarks/render.py [--views 5] [--long 500]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sogt.catalog import load_object_set  # noqa: E402
from sogt.scene.recipe import load_recipe  # noqa: E402
from sogt.jobs.render import DROPS_PER_PROCESS  # noqa: E402


def timed_drop(spp: int, views: int, out: Path) -> dict:
    """Render `views` images of one drop through the real job; per-image stage seconds."""
    from sogt.jobs.render import run_render

    report = run_render(out, n=views, seed=1, spp=spp, show_progress=False,
                        recipe_overrides={"cameras.per_scene": views})
    per = {k: v / report.images for k, v in report.stage_seconds.items()}
    per["total"] = report.seconds / report.images
    return per


def gt_pass_ms(n_objects: int = 20, frames: int = 20) -> float:
    from sogt.render.gtpass import frame_gt
    from sogt.render.raycast import RayCaster
    from sogt.scene.cameras import sample_cameras
    from sogt.scene.layout import compose_scene

    objset = load_object_set("demo")
    recipe = load_recipe("bop", {"objects.targets": [n_objects, n_objects], "objects.distractors": [0, 0]})
    rng = np.random.default_rng([7, 0])
    layout = compose_scene(recipe, objset, rng)
    cams = sample_cameras(layout, objset, recipe, (350.0, 1500.0), objset.K, 640, 480, frames, rng)
    caster = RayCaster(objset.objects)
    frame_gt(caster, layout, objset, *cams[0], objset.K, 640, 480)
    start = time.perf_counter()
    for R, t in cams:
        frame_gt(caster, layout, objset, R, t, objset.K, 640, 480)
    return (time.perf_counter() - start) / frames * 1e3


VARIANT_PROBE = """
import sys, time, numpy as np
sys.path.insert(0, {root!r})
from sogt.render.variant import set_variant
set_variant({variant!r})
from sogt.catalog import load_object_set
from sogt.scene.recipe import load_recipe
from sogt.scene.layout import compose_scene
from sogt.scene.cameras import sample_cameras
from sogt.render.rgb import build_scene, render_view
from sogt.render.gtpass import frame_gt
from sogt.render.raycast import RayCaster
objset = load_object_set("demo")
recipe = load_recipe("bop", {{"objects.targets": [10, 10], "objects.distractors": [0, 0]}})
rng = np.random.default_rng([3, 0])
layout = compose_scene(recipe, objset, rng)
cams = sample_cameras(layout, objset, recipe, (350.0, 1500.0), objset.K, 640, 480, 2, rng)
scene = build_scene(layout, objset, cams, objset.K, 640, 480, recipe, {variant!r})
render_view(scene, 0, 8, 0)  # compile
t = time.perf_counter(); render_view(scene, 1, 8, 0); rgb = time.perf_counter() - t
caster = RayCaster(objset.objects, {variant!r})
frame_gt(caster, layout, objset, *cams[0], objset.K, 640, 480)  # compile
t = time.perf_counter(); frame_gt(caster, layout, objset, *cams[1], objset.K, 640, 480); gt = time.perf_counter() - t
print(rgb, gt)
"""


def variant_times(variant: str) -> tuple[float, float]:
    code = VARIANT_PROBE.format(root=str(Path(__file__).resolve().parents[1]), variant=variant)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    rgb, gt = (float(x) for x in out.stdout.split()[-2:])
    return rgb, gt


def long_run_rss(n: int, out: Path) -> list:
    from sogt.jobs.render import run_render

    report = run_render(out, n=n, seed=2, spp=1, show_progress=False,
                        recipe_overrides={"physics.max_seconds": 1.5})
    return report.rss_mb, report.peak_rss_mb


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=5, help="images per timed drop")
    ap.add_argument("--long", type=int, default=500, help="images of the memory run")
    ap.add_argument("--skip-scalar", action="store_true")
    ap.add_argument("--skip-images", action="store_true", help="skip the spp 16/64 timings")
    ap.add_argument("--only-memory", action="store_true", help="run the memory measurement alone")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.only_memory:
            args.skip_images = args.skip_scalar = True
        for spp in () if args.skip_images else (16, 64):
            per = timed_drop(spp, args.views, tmp / f"spp{spp}")
            parts = ", ".join(f"{k} {v:.2f}" for k, v in per.items() if k != "total")
            print(f"[image] spp {spp:3d}: {per['total']:.2f} s per image ({parts}); goal <= 1.5 s at spp 64")
        if not args.only_memory:
            print(f"[gt] GT pass with 20 objects: {gt_pass_ms():.1f} ms per frame; goal <= 30 ms")
        if not args.skip_scalar:
            llvm = variant_times("llvm_ad_rgb")
            scalar = variant_times("scalar_rgb")
            print(f"[variant] RGB 8 spp: llvm {llvm[0]:.2f} s, scalar {scalar[0]:.2f} s -> llvm {scalar[0] / llvm[0]:.1f}x faster")
            print(f"[variant] GT pass, 10 objects: llvm {llvm[1] * 1e3:.0f} ms, scalar {scalar[1] * 1e3:.0f} ms "
                  f"-> llvm {scalar[1] / llvm[1]:.0f}x faster")
        resident, peak = long_run_rss(args.long, tmp / "long")
        print(f"[memory] resident RSS after each drop (MB): {[round(r) for _, r in resident]}")
        at = lambda rss, k: next((r for i, r in rss if i >= k), rss[-1][1])  # noqa: E731
        for name, rss in (("resident", resident), ("peak", peak)):
            first, last = at(rss, 50), rss[-1][1]
            print(f"[memory] {name} RSS after 50 images {first:.0f} MB, after {rss[-1][0]} images {last:.0f} MB "
                  f"-> growth {100 * (last - first) / first:+.1f}%; goal <= 5%")
        # One drop's figure swings by +-10% with its scene (what its allocations leave behind),
        # so compare the first and last 100 images' medians as well.
        early = np.median([r for i, r in resident if i <= 100])
        late = np.median([r for i, r in resident if i > resident[-1][0] - 100])
        print(f"[memory] resident RSS, median over the first 100 images {early:.0f} MB, over the last 100 "
              f"{late:.0f} MB -> growth {100 * (late - early) / early:+.1f}% (render processes are replaced "
              f"every {DROPS_PER_PROCESS} drops)")

if __name__ == "__main__":
    main()
