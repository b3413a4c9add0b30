"""Benchmark of `sogt eval` (issue 13). Prints ratios against baselines timed in this run.

1. MSSD and MSPD over every vertex of a 20k-vertex can with a continuous symmetry and a flip
   (630 symmetry transformations, as bop_toolkit samples them): sogt's vectorised, chunked
   functions against a loop over the symmetries (bop_toolkit's structure), same results.
2. Seconds per estimate of the whole scorer on a small split: without VSD, with VSD in the
   OpenCV convention (one ray cast per render), and in bop_toolkit's (a cast of the
   subpixel-snapped mesh per render).

Run: python3 benchmarks/eval.py [--images 8]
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
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sogt.camera import project, transform  # noqa: E402
from sogt.eval import metrics as M  # noqa: E402


def loop_mssd_mspd(R_e, t_e, R_g, t_g, K, pts, syms):
    """The baseline: one symmetry at a time, as bop_toolkit's pose_error.mssd / mspd."""
    est, est_uv = transform(R_e, t_e, pts), project(K, transform(R_e, t_e, pts))
    e_3d = e_2d = np.inf
    for Rs, ts in syms:
        moved = transform(R_g @ Rs, R_g @ ts + t_g, pts)
        e_3d = min(e_3d, float(np.linalg.norm(est - moved, axis=1).max()))
        e_2d = min(e_2d, float(np.linalg.norm(est_uv - project(K, moved), axis=1).max()))
    return e_3d, e_2d


def bench_symmetric_errors(repeats: int = 3):
    can = trimesh.creation.cylinder(radius=40.0, height=100.0, sections=400)
    can = can.subdivide().subdivide()
    pts = np.asarray(can.vertices)
    info = {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
            "symmetries_discrete": [[1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]]}
    syms = M.symmetry_transformations(info)
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1.0]])
    rng = np.random.default_rng(0)
    R_g = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
    t_g = np.array([10.0, -20.0, 800.0])
    R_e = trimesh.transformations.rotation_matrix(0.05, [1, 0, 0])[:3, :3] @ R_g
    t_e = t_g + [3.0, 1.0, 5.0]

    def timed(fn):
        best = np.inf
        for _ in range(repeats):
            start = time.perf_counter()
            out = fn()
            best = min(best, time.perf_counter() - start)
        return best, out

    t_loop, (l3, l2) = timed(lambda: loop_mssd_mspd(R_e, t_e, R_g, t_g, K, pts, syms))
    t_vec, (v3, v2) = timed(lambda: (M.mssd(R_e, t_e, R_g, t_g, pts, syms), M.mspd(R_e, t_e, R_g, t_g, K, pts, syms)))
    print(f"[MSSD+MSPD] {len(pts)} vertices x {len(syms)} symmetry transformations, best of {repeats}")
    print(f"    loop over the symmetries (baseline): {t_loop * 1e3:8.1f} ms")
    print(f"    sogt, vectorised and chunked       : {t_vec * 1e3:8.1f} ms  -> {t_loop / t_vec:5.2f}x faster")
    print(f"    largest difference: MSSD {abs(l3 - v3):.2e} mm, MSPD {abs(l2 - v2):.2e} px")


def bench_scoring(n_images: int, tmp: Path):
    from sogt.catalog import load_object_set
    from sogt.eval.results import Estimate
    from sogt.eval.score import score_results
    from sogt.testing import make_bop_dataset

    demo = load_object_set("demo")
    root = make_bop_dataset(tmp / "ds", demo, split="test", n_images=n_images, per_image=(4, 6), seed=3)
    from sogt.bop.scenewise import SceneReader

    scene = SceneReader(root / "test" / "000000")
    rng = np.random.default_rng(1)
    ests = []
    for im_id in scene.im_ids:
        for ins in scene.frame(im_id).instances:
            R = trimesh.transformations.rotation_matrix(rng.normal(0, 0.05), rng.normal(size=3))[:3, :3] @ ins.R
            ests.append(Estimate(0, im_id, ins.obj_id, float(rng.random()), R, ins.t + rng.normal(0, 3.0, 3)))
    times = {}
    for name, kw in (("no VSD", {"use_vsd": False}), ("VSD, OpenCV centres", {"pixel_centres": "opencv"}),
                     ("VSD, bop_toolkit's", {"pixel_centres": "bop"})):
        start = time.perf_counter()
        score_results(ests, root, "test", **kw)
        times[name] = (time.perf_counter() - start) / len(ests)
    print(f"[sogt eval] {len(ests)} estimates on {n_images} images of the demo set (symmetric torus, sphere, brick among them)")
    base = times["no VSD"]
    for name, s in times.items():
        print(f"    {name:22s}: {s * 1e3:7.1f} ms per estimate ({s / base:4.1f}x of no VSD)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=8)
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    bench_symmetric_errors()
    with tempfile.TemporaryDirectory() as tmp:
        bench_scoring(args.images, Path(tmp))


if __name__ == "__main__":
    main()
