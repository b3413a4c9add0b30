"""Quality per second of the RGB pass: the benchmark that decides `sogt render`'s sampling defaults.

1. Views: 12 BOP-recipe views of the demo set, two for each procedural room family (wood,
   marble, plaster, tiles, fabric, metal, the second of each with other objects and lights)
   and two more with a cc_textures-style folder in place of two of them: 1K maps written as
   ambientCG names them (NAME_2K-PNG_Color.png, _Roughness, _NormalGL), read back by sogt's
   folder loader.
2. Reference: each view path traced at --reference-spp (1024) samples per pixel, cached on
   disk (~/.cache/sogt/quality, keyed by the view and by the code that draws it).
3. Candidates: plain 16/64 spp, denoised 1/2/4/8/16 spp, sampling that puts more samples in
   the objects' training windows or on the visible objects (`--crop-spp`, `--crop-region`),
   Open Image Denoise's quality modes, and the denoiser's guides from a first-hit pass of
   their own (`--guide-spp`) instead of the colour's samples. Each is scored against the reference:
   PSNR of the 8-bit sRGB image over the whole image and inside the GT instances' visible
   masks (what a trainer's crops show), and SSIM (scikit-image) over both. Seconds per view
   of the RGB pass (both cores, this process).
4. The whole command: `sogt render --objects demo --n N --workers 2` for plain 64 spp (the
   default before issue 28), for the recipe's default, and for any --command rows, in fresh processes:
   seconds per image, and the default's ratio against plain 64 spp.

Run: python3 benchmarks/quality.py [--views 12] [--command-images 50] [--skip-command]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sogt.camera import Camera  # noqa: E402
from sogt.render.sampling import Sampling  # noqa: E402

CACHE = Path(os.environ.get("SOGT_QUALITY_CACHE", Path.home() / ".cache" / "sogt" / "quality"))
WIDTH, HEIGHT = 640, 480


@dataclass(frozen=True)
class Candidate:
    name: str
    sampling: Sampling

    @property
    def flags(self) -> list[str]:
        s = self.sampling
        return ["--spp", str(s.spp), "--crop-spp", str(s.crop_spp), "--denoise" if s.denoise else "--no-denoise",
                "--denoise-quality", s.quality, "--guide-spp", str(s.guide_spp),
                "--crop-region", s.crop_region]


def candidates(default: Sampling) -> list[Candidate]:
    rows = [Candidate(f"plain {n} spp", Sampling(n)) for n in (16, 64)]
    # The denoiser's guides (albedo, normals) from the colour's own samples ...
    rows += [Candidate(f"denoised {n} spp", Sampling(n, denoise=True)) for n in (1, 2, 4, 8, 16)]
    rows += [Candidate("denoised 4 spp, fast denoiser", Sampling(4, denoise=True, quality="fast"))]
    rows += [Candidate("denoised 1 spp, 8 in crops", Sampling(1, 8, denoise=True))]
    # ... or from a first-hit pass of their own, clean (OIDN's cleanAux).
    rows += [Candidate(f"denoised {a} spp, {b} in crops, guides {g} spp", Sampling(a, b, True, guide_spp=g))
             for a, b, g in ((1, 0, 8), (1, 8, 8), (4, 16, 16))]
    rows += [Candidate(f"denoised 1 spp, 8 in crops, guides 8 spp, {q} denoiser", Sampling(1, 8, True, q, 8))
             for q in ("balanced", "fast")]
    # The extra samples on the visible objects and a few pixels around them alone.
    rows += [Candidate(f"denoised {a} spp, {b} on the objects, guides {g} spp, {q} denoiser",
                       Sampling(a, b, True, q, g, "objects"))
             for q in ("high", "balanced", "fast") for a, b, g in ((1, 8, 8), (1, 12, 8), (1, 16, 8))]
    # BlenderProc renders at most 50 samples (adaptively) and denoises with guides of the same
    # samples: 50 everywhere plus the denoiser bounds what it reaches.
    rows += [Candidate("denoised 50 spp (BlenderProc's budget, not adaptive)", Sampling(50, denoise=True))]
    if all(c.sampling != default for c in rows):
        rows.append(Candidate("the recipe's default", default))
    return [Candidate(c.name.replace(", 0 in crops", ""), c.sampling) for c in rows]


def cc_textures_folder(root: Path) -> Path:
    """A cc_textures-style folder of two 1K materials (tiles, wood) as ambientCG names them."""
    import imageio.v3 as iio

    from sogt.scene.procedural import GENERATORS

    for name, family, seed in (("Tiles101", "tiles", 1), ("Wood067", "wood", 2)):
        color, roughness, height, _, _, bump = GENERATORS[family](np.random.default_rng(seed), 1024)
        from sogt.scene.material import normal_map

        folder = root / name
        folder.mkdir(parents=True, exist_ok=True)
        maps = {"Color": color, "Roughness": roughness, "NormalGL": normal_map(height, bump)}
        for kind, data in maps.items():
            iio.imwrite(folder / f"{name}_2K-PNG_{kind}.png", (np.clip(data, 0, 1) * 255 + 0.5).astype(np.uint8))
    return root


@dataclass
class View:
    label: str
    scene: object
    masks: np.ndarray  # (H, W) bool, the union of the GT instances' visible masks
    regions: dict  # crop_region -> flat pixel indices that get crop_spp
    key: str


def fingerprint(scene, max_depth: int) -> str:
    """A digest of everything the view's look depends on: every parameter of the Mitsuba scene
    (meshes, textures, BSDFs, lights, the camera), the path depth and Mitsuba's version. It
    keys the reference's cache."""
    import mitsuba as mi

    sha = hashlib.sha256(f"{mi.__version__};{max_depth};".encode())
    params = mi.traverse(scene)
    entries = []
    for key in params.keys():
        try:
            array = np.asarray(params[key])
        except Exception:
            continue
        if array.dtype.kind in "biuf":  # numbers only: objects' bytes would be addresses
            # Objects loaded on their own are named by their address: drop it.
            entries.append(re.sub(r"object_\d+", "object", key).encode() + b"=" + array.tobytes())
    for entry in sorted(entries):
        sha.update(entry)
    return sha.hexdigest()[:20]


def make_views(n_views: int, tmp: Path):
    """The benchmark's views, one at a time: a process holding many Mitsuba scenes traces
    every one's BSDFs and shapes into each kernel (drjit's registry is global), so each view
    is built when needed and dropped after."""
    import gc

    from sogt.catalog import load_object_set
    from sogt.render.gtpass import frame_gt
    from sogt.render.raycast import RayCaster
    from sogt.render.rgb import build_scene, texture_atlas
    from sogt.scene.cameras import sample_cameras
    from sogt.scene.layout import compose_scene
    from sogt.scene.material_folder import load_material, material_library
    from sogt.scene.procedural import FAMILIES, procedural_material
    from sogt.scene.recipe import CROP_REGIONS, load_recipe

    objset = load_object_set("demo")
    atlas = texture_atlas(list(objset.objects.values()))
    recipe = load_recipe("bop")
    library = material_library(cc_textures_folder(tmp / "cc_textures"))
    for k in range(n_views):
        family = FAMILIES[k % len(FAMILIES)]
        folder = k in (5, 10)  # in place of the second metal view and of marble's second
        rng = np.random.default_rng([100 + k, 0])
        layout = compose_scene(recipe, objset, rng)
        look = np.random.default_rng([200 + k])
        if folder:
            material = load_material(library.materials[k % len(library.materials)], float(look.uniform(500, 2000)))
        else:
            material = procedural_material(look, family=family)
        layout.materials = [material] * 5
        (R, t), = sample_cameras(layout, objset, recipe, (350.0, 1500.0), Camera(objset.K, WIDTH, HEIGHT), 1, rng)
        caster = RayCaster({**objset.objects, **layout.distractors})
        gt = frame_gt(caster, layout, R, t, objset.K, WIDTH, HEIGHT)
        del caster
        gc.collect()
        masks = np.any(np.stack(gt.masks_visib), axis=0) if gt.masks_visib else np.zeros((HEIGHT, WIDTH), bool)
        regions = {r: Sampling(1, crop_region=r).region(gt.infos, gt.masks_visib, (WIDTH, HEIGHT)) for r in CROP_REGIONS}
        scene = build_scene(layout, objset, [(R, t)], Camera(objset.K, WIDTH, HEIGHT), recipe, atlas=atlas)
        label = f"{k:2d} {'cc_textures ' + material.name.split('/')[-1] if folder else family}"
        yield View(label, scene, masks, regions, f"{k}-{fingerprint(scene, recipe['render']['max_depth'])}")
        del scene
        gc.collect()


def render(view: View, sampling: Sampling, seed: int) -> tuple[np.ndarray, float]:
    from sogt.render.sampling import render_view

    start = time.perf_counter()
    image = render_view(view.scene, 0, sampling, seed, view.regions[sampling.crop_region])
    return image, time.perf_counter() - start


def reference(view: View, spp: int) -> np.ndarray:
    """The view at `spp` samples per pixel, in passes of 64, cached on disk."""
    from sogt.render.sampling import render_linear, srgb8

    path = CACHE / f"{view.key}-{spp}.npy"
    if path.exists():
        return np.load(path)
    linear = np.zeros((HEIGHT, WIDTH, 3))
    passes = max(1, spp // 64)
    for k in range(passes):
        linear += render_linear(view.scene, 0, Sampling(spp // passes), 10_000 + k)
    image = srgb8(linear / passes)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.save(path, image)
    return image


def scores(image: np.ndarray, ref: np.ndarray, masks: np.ndarray) -> dict:
    """PSNR (dB) and SSIM over the whole image and inside the masks."""
    from skimage.metrics import structural_similarity

    err = (image.astype(float) - ref.astype(float)) ** 2
    psnr = lambda e: 10 * np.log10(255.0 ** 2 / max(float(np.mean(e)), 1e-12))  # noqa: E731
    ssim, ssim_map = structural_similarity(ref, image, channel_axis=2, data_range=255, full=True)
    ssim_map = ssim_map.mean(axis=2)
    return {"psnr": psnr(err), "psnr_obj": psnr(err[masks]) if masks.any() else float("nan"),
            "ssim": float(ssim), "ssim_obj": float(ssim_map[masks].mean()) if masks.any() else float("nan")}


def whole_command(flags: list[str], n: int, out: Path) -> float:
    """Seconds per image of `sogt render --objects demo --n n --workers 2 FLAGS`, from start to end."""
    cmd = [sys.executable, str(ROOT / "cli.py"), "render", "--objects", "demo", "--n", str(n), "--workers", "2",
           "--out", str(out), *flags]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return (time.perf_counter() - start) / n


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=12)
    ap.add_argument("--reference-spp", type=int, default=1024)
    ap.add_argument("--command-images", type=int, default=50, help="images of each whole-command timing")
    ap.add_argument("--skip-command", action="store_true", help="no whole-command timings")
    ap.add_argument("--command-only", action="store_true", help="only the whole-command timings")
    ap.add_argument("--only", nargs="*", default=None, help="score only candidates whose name contains one of these")
    args = ap.parse_args()
    from sogt.scene.recipe import load_recipe

    default = Sampling.of_recipe(load_recipe("bop")["render"])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}; the recipe's default: {default}")
    rows = candidates(default)
    if args.only:
        rows = [c for c in rows if any(o in c.name for o in args.only) or c.sampling in (default, Sampling(64))]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plain64 = next(c for c in rows if c.sampling == Sampling(64))
        chosen = next(c for c in rows if c.sampling == default)
        if args.command_only:  # today's default, the recipe's, and the rows --only names
            extra = [c for c in rows if args.only and c not in (plain64, chosen)]
            return time_commands([plain64, chosen, *extra], plain64, chosen, args.command_images, tmp)
        per_view: dict = {c: [] for c in rows}
        covered: dict = {"crops": [], "objects": [], "masks": []}
        for k, view in enumerate(make_views(args.views, tmp)):
            for region, pixels in view.regions.items():
                covered[region].append(len(pixels) / (WIDTH * HEIGHT))
            covered["masks"].append(view.masks.mean())
            start = time.perf_counter()
            ref = reference(view, args.reference_spp)
            print(f"view {view.label}: training crops {100 * covered['crops'][-1]:.0f}% of the image, objects and "
                  f"their margin {100 * covered['objects'][-1]:.0f}%, visible objects {100 * covered['masks'][-1]:.0f}%; "
                  f"reference at {args.reference_spp} spp in {time.perf_counter() - start:.0f} s ({CACHE})", flush=True)
            render(view, Sampling(1, 2, denoise=True), 0)  # compile the kernels, start the denoiser
            for c in rows:
                image, seconds = render(view, c.sampling, 1 + k)
                per_view[c].append({**scores(image, ref, view.masks), "seconds": seconds})
            best = max(rows, key=lambda c: per_view[c][-1]["psnr_obj"])
            print(f"    objects PSNR: plain 64 spp {per_view[plain64][-1]['psnr_obj']:.2f} dB, the default "
                  f"{per_view[chosen][-1]['psnr_obj']:.2f} dB, best {best.name} {per_view[best][-1]['psnr_obj']:.2f} dB",
                  flush=True)
            del view
        fraction = {region: float(np.mean(values)) for region, values in covered.items()}
        print(f"{len(covered['masks'])} views; training crops cover {100 * fraction['crops']:.1f}% of the image, "
              f"the objects and their margin {100 * fraction['objects']:.1f}%, the visible objects "
              f"{100 * fraction['masks']:.1f}% (means)")
        results = {}
        for c in rows:
            results[c] = {key: float(np.mean([p[key] for p in per_view[c]])) for key in per_view[c][0]}
            results[c]["worst_psnr_obj"] = float(min(p["psnr_obj"] for p in per_view[c]))
            r = results[c]
            print(f"  {c.name:52s} PSNR {r['psnr']:5.2f} dB, objects {r['psnr_obj']:5.2f} dB (worst view "
                  f"{r['worst_psnr_obj']:5.2f}); SSIM {r['ssim']:.4f}, objects {r['ssim_obj']:.4f}; "
                  f"{r['seconds']:.2f} s per view", flush=True)
        print("\n| sampling | mean spp | PSNR dB | objects PSNR dB | SSIM | objects SSIM | RGB s/view |")
        print("|---|---|---|---|---|---|---|")
        for c, r in results.items():
            mark = " **(default)**" if c is chosen else ""
            print(f"| {c.name}{mark} | {c.sampling.mean_spp(fraction[c.sampling.crop_region]):.1f} | {r['psnr']:.2f} | "
                  f"{r['psnr_obj']:.2f} | {r['ssim']:.4f} | {r['ssim_obj']:.4f} | {r['seconds']:.2f} |")
        d, p = results[chosen], results[plain64]
        ok = d["psnr_obj"] >= p["psnr_obj"] and d["ssim_obj"] >= p["ssim_obj"]
        print(f"\n[default] {chosen.name}: objects PSNR {d['psnr_obj']:.2f} dB against plain 64 spp's "
              f"{p['psnr_obj']:.2f}, objects SSIM {d['ssim_obj']:.4f} against {p['ssim_obj']:.4f} -> "
              f"{'at least' if ok else 'BELOW'} plain 64 spp")
        if not args.skip_command:
            time_commands([plain64, chosen], plain64, chosen, args.command_images, tmp)


def time_commands(rows: list, plain64: Candidate, chosen: Candidate, n: int, tmp: Path) -> None:
    """Seconds per image of the whole command for each row, and the default's ratio."""
    timed = {}
    for c in rows:
        timed[c] = whole_command(c.flags, n, tmp / f"cmd{len(timed)}")
        print(f"[command] sogt render --objects demo --n {n} --workers 2 {' '.join(c.flags)}: "
              f"{timed[c]:.2f} s per image ({c.name})", flush=True)
    ratio = timed[plain64] / timed[chosen]
    print(f"[command] the default: {timed[chosen]:.2f} s per image, {ratio:.1f}x faster than plain 64 spp "
          f"({timed[plain64]:.2f} s), timed in this run; goal <= 1.0 s: {'met' if timed[chosen] <= 1.0 else 'NOT met'}; "
          f"10,000 images in {timed[chosen] * 10000 / 3600:.1f} h")


if __name__ == "__main__":
    main()
