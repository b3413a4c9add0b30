"""Benchmark of `sogt targets` (issue 2). Prints ratios against baselines timed in this run.

1. Q0 for one 640x480 instance of about 6k visible pixels: sogt's vectorised maths against a
   per-pixel Python loop with the structure of SO-Pose's generate_pbr_Q0_fast.py.
2. Whole `sogt targets` images/s on an LMO-like split (8-15 instances per image).
3. Bytes per instance in both layouts, and the error of float16 EXRs.

Run: python3 benchmarks/targets.py [--images 60] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sogt.camera import camera_center_in_model  # noqa: E402
from sogt.catalog import load_object_set  # noqa: E402
from sogt.catalog.objectset import ObjectSet  # noqa: E402
from sogt.gt import q0_channels, q0_from_p0  # noqa: E402
from sogt.render.raycast import RayCaster  # noqa: E402
from sogt.testing import make_bop_dataset  # noqa: E402


def sopose_loop_q0(K, R, t, mask, box_min, box_max):
    """SO-Pose's per-pixel loop (their generate_pbr_Q0_fast.py's structure): every pixel of
    the image, skip those outside the mask, then three ray-plane intersections and a box test
    in the model frame. Returns (3, 3, H, W) Q0 like their Q0_x/Q0_y/Q0_z stacks."""
    height, width = mask.shape
    Kinv = np.linalg.inv(K)
    t = t.reshape(3, 1)
    normals = [np.array([[1.0], [0.0], [0.0]]), np.array([[0.0], [1.0], [0.0]]), np.array([[0.0], [0.0], [1.0]])]
    rnt = [np.matmul(np.matmul(R, n).T, t) for n in normals]
    out = np.zeros((3, 3, height, width))
    for i in range(height):
        for j in range(width):
            point = np.array([[j], [i], [1]])
            if mask[i][j] < 1:
                continue
            for a in range(3):
                q_cam = (rnt[a] / np.matmul(np.matmul(R, normals[a]).T, np.matmul(Kinv, point))) * np.matmul(Kinv, point)
                q = np.matmul(R.T, q_cam) - np.matmul(R.T, t)
                if all(box_min[c] < q[c, 0] < box_max[c] for c in range(3)):
                    out[a, :, i, j] = q[:, 0]
    return out


def bench_q(objset: ObjectSet, caster: RayCaster):
    obj_id = max(objset.obj_ids, key=lambda i: objset[i].diameter)
    obj = objset[obj_id]
    K = objset.K
    # Place the object so that about 6k pixels are visible.
    R = np.eye(3)
    for z in np.linspace(400, 3000, 60):
        t = np.array([0.0, 0.0, z])
        hits = caster.cast_frame(K, [(R, t)], [obj_id], 640, 480)
        if len(hits.u) <= 6500:
            break
    n = len(hits.u)
    mask = np.zeros((480, 640), bool)
    mask[hits.v, hits.u] = True

    start = time.perf_counter()
    ref = sopose_loop_q0(K, R, t, mask, obj.box_min, obj.box_max)
    t_loop = time.perf_counter() - start

    def sogt_q():
        q0, valid = q0_from_p0(hits.p0, camera_center_in_model(R, t), obj.box_min, obj.box_max)
        x1, y1 = hits.u.min(), hits.v.min()
        crop = np.zeros((hits.v.max() - y1 + 1, hits.u.max() - x1 + 1, 6))
        crop[hits.v - y1, hits.u - x1] = q0_channels(q0)
        return q0, valid

    reps = 50
    start = time.perf_counter()
    for _ in range(reps):
        q0, valid = sogt_q()
    t_sogt = (time.perf_counter() - start) / reps
    start = time.perf_counter()
    for _ in range(reps):
        caster.cast_frame(K, [(R, t)], [obj_id], 640, 480)
        sogt_q()
    t_sogt_cast = (time.perf_counter() - start) / reps
    # Same answer (their Q from the pixel ray, ours from the ray through P0).
    ref_q = ref[:, :, hits.v, hits.u].transpose(2, 0, 1)
    both = valid & np.any(ref_q != 0, axis=2)
    err = np.abs(ref_q[both] - q0[both]).max() if both.any() else float("nan")
    print(f"[Q] instance of {n} visible pixels (obj {obj_id}, diameter {obj.diameter:.1f} mm)")
    print(f"    SO-Pose per-pixel loop : {t_loop * 1e3:9.1f} ms")
    print(f"    sogt Q0 (vectorised)   : {t_sogt * 1e3:9.3f} ms   -> {t_loop / t_sogt:8.0f}x faster")
    print(f"    sogt Q0 + its ray cast : {t_sogt_cast * 1e3:9.3f} ms   -> {t_loop / t_sogt_cast:8.0f}x faster")
    print(f"    max |Q0 sogt - Q0 loop| = {err:.2e} mm")
    return t_loop / t_sogt


def lmo_like_objects() -> ObjectSet:
    """The shared real meshes when present (LMO-sized), else the demo set."""
    shared = Path(__file__).resolve().parents[2] / "shared" / "meshes"
    demo = load_object_set("demo")
    if not shared.exists():
        return demo
    from sogt.catalog.mesh import load_mesh, object_from_mesh

    objects = dict(demo.objects)
    ape = load_mesh(shared / "linemod_ape" / "ape.ply")
    v = np.asarray(ape.vertices)
    ape.vertices = v - (v.min(0) + v.max(0)) / 2
    objects[7] = object_from_mesh(ape, 7, name="ape")
    for k, rel in ((8, "obj_000001.ply"), (9, "obj_000002.ply")):
        objects[k] = object_from_mesh(load_mesh(shared / "ycbv_bop" / rel), k)
    return ObjectSet("lmo-like", objects, K=demo.K, width=640, height=480)


def bench_targets(objset: ObjectSet, n_images: int, workers: list[int], tmp: Path):
    """Time the real command line, in a fresh process, as a user runs it."""
    import json
    import subprocess

    src = make_bop_dataset(tmp / "src", objset, n_images=n_images, per_image=(8, 15), seed=1,
                           z_range=(700.0, 1300.0))
    cli = Path(__file__).resolve().parents[1] / "cli.py"
    sizes, rates = {}, {}
    # The first run with an empty cache, as on a new machine: the models are parsed (trimesh)
    # instead of read from sogt's mesh cache, which every later run here uses.
    root = tmp / "run_cold"
    shutil.copytree(src, root)
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp / "empty_cache"))
    start = time.perf_counter()
    subprocess.run([sys.executable, str(cli), "targets", str(root), "--workers", str(max(workers))], check=True,
                   capture_output=True, env=env)
    wall = time.perf_counter() - start
    report = json.loads((root / "train_pbr" / "targets_report.json").read_text())
    cold = (n_images / wall, wall - report["seconds"] + report["first_image_s"])
    shutil.rmtree(root)
    for w in workers:
        for layout in ("sogt", "sopose"):
            root = tmp / f"run_{w}_{layout}"
            shutil.copytree(src, root)
            start = time.perf_counter()
            subprocess.run([sys.executable, str(cli), "targets", str(root), "--layout", layout,
                            "--workers", str(w)], check=True, capture_output=True)
            wall = time.perf_counter() - start
            report = json.loads((root / "train_pbr" / "targets_report.json").read_text())
            # Command to first finished image: the checks before the workers' first task, then the first result.
            startup = wall - report["seconds"] + report["first_image_s"]
            rates[(w, layout)] = (n_images / wall, report["steady_images_per_s"], startup)
            files = [p for d in ("targets", "xyz_crop", "Q0") for p in root.rglob(f"{d}/**/*") if p.is_file()]
            sizes[layout] = (sum(p.stat().st_size for p in files), report["instances"])
            shutil.rmtree(root)
    n_inst = sizes["sogt"][1]
    print(f"[targets] LMO-like split: {n_images} images of 640x480, {n_inst / n_images:.1f} instances per image")
    base = rates[(workers[0], "sogt")][1]
    for (w, layout), (r, steady, startup) in rates.items():
        print(f"    sogt targets --workers {w} --layout {layout:6s}: {steady:6.1f} images/s steady, "
              f"{r:6.1f} counting the whole command ({steady / base:4.2f}x of workers={workers[0]} sogt); "
              f"start-up (command to first image) {startup:.2f} s")
    print(f"    the first run with an empty mesh cache (a new machine), --workers {max(workers)} --layout sogt: "
          f"{cold[0]:.1f} images/s for the whole command, start-up {cold[1]:.2f} s")
    print("    goals: >= 60 images/s for the whole command with 2 workers, start-up <= 1.0 s")
    print("[bytes] per instance")
    for layout, (b, n) in sizes.items():
        print(f"    {layout:6s}: {b / n / 1024:7.1f} KiB")
    return src


def bench_exr_precision(src: Path):
    from sogt.bop.targets_exr import read_target_exr
    from sogt.jobs.targets import run_targets

    errs = {}
    sizes = {}
    for dtype in ("float32", "float16"):
        root = src.parent / f"prec_{dtype}"
        shutil.copytree(src, root)
        run_targets(root, "train_pbr", layout="sogt", dtype=dtype, show_progress=False, max_images=10)
        files = sorted(root.rglob("targets/*.exr"))
        sizes[dtype] = sum(p.stat().st_size for p in files) / len(files)
        errs[dtype] = [read_target_exr(p) for p in files]
    worst_p = worst_q = 0.0
    for a, b in zip(errs["float32"], errs["float16"]):
        m = a.mask_full
        worst_p = max(worst_p, float(np.abs(a.p0.astype(float) - b.p0.astype(float))[m].max(initial=0)))
        worst_q = max(worst_q, float(np.abs(a.q6.astype(float) - b.q6.astype(float))[m].max(initial=0)))
    print("[EXR dtype] float16 against float32 targets")
    print(f"    size per instance: float32 {sizes['float32'] / 1024:.1f} KiB, float16 {sizes['float16'] / 1024:.1f} KiB")
    print(f"    max error of float16: P0 {worst_p:.4f} mm, Q0 {worst_q:.4f} mm")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=60)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    objset = lmo_like_objects()
    caster = RayCaster(objset.objects)
    print(f"variant: {caster.variant}")
    bench_q(objset, caster)
    with tempfile.TemporaryDirectory() as tmp:
        src = bench_targets(objset, args.images, args.workers, Path(tmp))
        bench_exr_precision(src)


if __name__ == "__main__":
    main()
