"""Benchmark of `sogt render` (issue 3). Prints ratios against baselines timed in this run.

1. Seconds per 640x480 image at the recipe's default sampling and at plain spp 64, split into
   physics, RGB, GT and writing (quality per second: benchmarks/quality.py).
2. The llvm variant against scalar on the GT pass of one frame (RGB at 8 spp on llvm alone:
   the RGB pass refuses scalar).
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


def timed_drop(overrides: dict, views: int, out: Path) -> dict:
    """Render `views` images of one drop through the real job; per-image stage seconds."""
    from sogt.jobs.render import run_render

    report = run_render(out, n=views, seed=1, show_progress=False,
                        recipe_overrides={"cameras.per_scene": views, **overrides})
    per = {k: v / report.images for k, v in report.stage_seconds.items()}
    per["total"] = report.seconds / report.images
    return per


def gt_pass_ms(n_objects: int = 20, frames: int = 20, passes: int = 3) -> list[float]:
    """Milliseconds per frame of each of `passes` passes over the same `frames` views."""
    from sogt.render.gtpass import frame_gt
    from sogt.render.raycast import RayCaster
    from sogt.scene.cameras import sample_cameras
    from sogt.scene.layout import compose_scene

    objset = load_object_set("demo")
    recipe = load_recipe("bop", {"objects.targets": [n_objects, n_objects], "objects.distractors": [0, 0]})
    rng = np.random.default_rng([7, 0])
    layout = compose_scene(recipe, objset, rng)
    cams = sample_cameras(layout, objset, recipe, (350.0, 1500.0), objset.camera, frames, rng)
    caster = RayCaster(objset.objects)
    frame_gt(caster, layout, *cams[0], objset.K, 640, 480)
    times = []
    for _ in range(passes):
        start = time.perf_counter()
        for R, t in cams:
            frame_gt(caster, layout, R, t, objset.K, 640, 480)
        times.append((time.perf_counter() - start) / frames * 1e3)
    return times


VARIANT_PROBE = """
import sys, time, numpy as np
sys.path.insert(0, {root!r})
from sogt.render.variant import set_variant
set_variant({variant!r})
from sogt.catalog import load_object_set
from sogt.scene.recipe import load_recipe
from sogt.scene.layout import compose_scene
from sogt.scene.cameras import sample_cameras
from sogt.render.rgb import build_scene
from sogt.render.sampling import Sampling, render_view
from sogt.render.gtpass import frame_gt
from sogt.render.raycast import RayCaster
objset = load_object_set("demo")
recipe = load_recipe("bop", {{"objects.targets": [10, 10], "objects.distractors": [0, 0]}})
rng = np.random.default_rng([3, 0])
layout = compose_scene(recipe, objset, rng)
cams = sample_cameras(layout, objset, recipe, (350.0, 1500.0), objset.camera, 2, rng)
rgb = float("nan")
if not {variant!r}.startswith("scalar"):  # the RGB pass refuses scalar (render.variant.require_path_tracer)
    scene = build_scene(layout, objset, cams, objset.camera, recipe, {variant!r})
    render_view(scene, 0, Sampling(8), 0)  # compile
    t = time.perf_counter(); render_view(scene, 1, Sampling(8), 0); rgb = time.perf_counter() - t
caster = RayCaster(objset.objects, {variant!r})
frame_gt(caster, layout, *cams[0], objset.K, 640, 480)  # compile
t = time.perf_counter(); frame_gt(caster, layout, *cams[1], objset.K, 640, 480); gt = time.perf_counter() - t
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
                        recipe_overrides={"physics.max_seconds": 1.5, "render.crop_spp": 0})
    return report.rss_mb, report.peak_rss_mb, report.parent_rss_mb


def first_drop_again(out: Path) -> tuple[float, float]:
    """(resident, peak) MB of the long run's first drop rendered once more after it, by the
    same long-lived process: growth without the spread between scenes. Two drops, because a
    run of one drop renders it in the calling process instead of a worker."""
    resident, peak, _ = long_run_rss(50, out)
    return resident[0][1], peak[0][1]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=5, help="images per timed drop")
    ap.add_argument("--long", type=int, default=500, help="images of the memory run (0: none)")
    ap.add_argument("--skip-scalar", action="store_true")
    ap.add_argument("--skip-images", action="store_true", help="skip the per-image timings")
    ap.add_argument("--only-memory", action="store_true", help="run the memory measurement alone")
    ap.add_argument("--only-gt", action="store_true", help="run the GT pass timing alone")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.only_memory or args.only_gt:
            args.skip_images = args.skip_scalar = True
        rows = (("the recipe's default", {}), ("plain spp 64", {"render.spp": 64, "render.crop_spp": 0,
                                                                "render.denoise": False}))
        for name, overrides in () if args.skip_images else rows:
            per = timed_drop(overrides, args.views, tmp / f"drop{len(name)}")
            parts = ", ".join(f"{k} {v:.2f}" for k, v in per.items() if k != "total")
            print(f"[image] {name}: {per['total']:.2f} s per image ({parts})")
        if not args.only_memory:
            times = gt_pass_ms()
            print(f"[gt] GT pass with 20 objects: {np.median(times):.1f} ms per frame, the median of {len(times)} passes "
                  f"over 20 views ({', '.join(f'{t:.1f}' for t in times)}); goal <= 15 ms")
            if args.only_gt:
                return
        if not args.skip_scalar:
            llvm = variant_times("llvm_ad_rgb")
            scalar = variant_times("scalar_rgb")
            print(f"[variant] RGB 8 spp: llvm {llvm[0]:.2f} s (scalar cannot run the wave-based RGB pass)")
            print(f"[variant] GT pass, 10 objects: llvm {llvm[1] * 1e3:.0f} ms, scalar {scalar[1] * 1e3:.0f} ms "
                  f"-> llvm {scalar[1] / llvm[1]:.0f}x faster")
        if args.long <= 0:  # --long 0: no memory run
            return
        resident, peak, parent = long_run_rss(args.long, tmp / "long")
        print(f"[memory] resident RSS after each drop (MB): {[round(r) for _, r in resident]}")
        print(f"[memory] peak RSS of its process after each drop (MB): {[round(r) for _, r in peak]}")
        print(f"[memory] the run's own process, after each drop (MB): {[round(r) for _, r in parent]}")
        at = lambda rss, k: next((r for i, r in rss if i >= k), rss[-1][1])  # noqa: E731
        first, last = at(parent, 50), parent[-1][1]
        print(f"[memory] the run's own process (alive throughout): {first:.0f} MB after 50 images, {last:.0f} MB "
              f"after {parent[-1][0]} -> growth {100 * (last - first) / first:+.1f}%; goal <= 5%")
        for name, rss in (("resident", resident), ("peak", peak)):
            first, last = at(rss, 50), rss[-1][1]
            print(f"[memory] {name} RSS after 50 images {first:.0f} MB, after {rss[-1][0]} images {last:.0f} MB "
                  f"-> growth {100 * (last - first) / first:+.1f}%; goal <= 5%")
        again = first_drop_again(tmp / "again")
        for name, rss, value in (("resident", resident, again[0]), ("peak", peak, again[1])):
            print(f"[memory] {name} RSS of the first drop: {rss[0][1]:.0f} MB at the start, {value:.0f} MB rendered again "
                  f"after {rss[-1][0]} images -> growth {100 * (value - rss[0][1]) / rss[0][1]:+.1f}%; goal <= 5%")
        # Each drop runs in a fresh process, so what a drop leaves depends on its scene alone
        # (+-10%); a trend over the whole run and the first and last 100 images' medians
        # separate growth from that spread.
        images = np.array([i for i, _ in resident], float)
        if images[-1] < 300:
            print("[memory] (too short a run for a trend: use --only-memory)")
            return
        for name, rss in (("resident", resident), ("peak", peak)):
            values = np.array([r for _, r in rss])
            slope, base = np.polyfit(images, values, 1)
            early = np.median(values[images <= 100])
            late = np.median(values[images > images[-1] - 100])
            rise = 100 * slope * (images[-1] - 50) / (base + 50 * slope)
            print(f"[memory] {name} RSS: least-squares trend {rise:+.1f}% from 50 to {images[-1]:.0f} images; "
                  f"median over the first 100 images {early:.0f} MB, over the last 100 {late:.0f} MB "
                  f"-> {100 * (late - early) / early:+.1f}%; spread over drops {values.min():.0f}-{values.max():.0f} MB "
                  f"(a fresh process every {DROPS_PER_PROCESS} drop(s))")

if __name__ == "__main__":
    main()
