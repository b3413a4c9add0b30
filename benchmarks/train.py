"""Benchmark of the trainer (issue 4). Prints ratios against baselines timed in this run.

1. Input pipeline, samples/s on ONE core: sogt's image-grouped SceneDataset (each RGB decoded
   once for all of its instances) against a per-instance pipeline that decodes the image for
   every instance (the usual map-style instance dataset). Goal: >= 300 samples/s per core.
   Also the cost of the batch-side augmentation that the workers hand to the device.
2. Train step time at batch 24 on the CPU (forward, backward, Ranger step) for cpu-mini and
   full ResNet-34, and on a GPU when one is present.
3. (--part radam) Ranger's inner RAdam step: the per-tensor loop the trainer uses against
   torch's foreach form, and how far their weights drift apart.

Run: python3 benchmarks/train.py [--data DIR] [--images 40] [--steps 3] [--part radam]
(without --data, a small demo dataset is rendered first).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sogt.bop.scenewise import read_rgb, rgb_file  # noqa: E402
from sogt.train.dataset import ObjectTable, SceneDataset  # noqa: E402
from sogt.train.augment import augment_batch  # noqa: E402
from sogt.train.loop import collate  # noqa: E402
from sogt.train.model import PRESETS, NetConfig, SOPoseNet  # noqa: E402
from sogt.train.objective import LossWeights, crop_coords, total_loss  # noqa: E402
from sogt.train.ranger import ranger  # noqa: E402
from sogt.train.sample import SampleConfig  # noqa: E402


def render_demo(out: Path, n: int) -> Path:
    from sogt.jobs.render import run_render

    run_render(out, n=n, seed=0, show_progress=False, images_per_scene=n,
               recipe_overrides={"render.spp": 2, "render.crop_spp": 0, "render.denoise": False, "cameras.per_scene": 5})
    return out


def best_rate(make, repeats: int) -> float:
    """Samples/s of the fastest of `repeats` passes (shared machines are noisy)."""
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        n = make()
        best = max(best, n / (time.perf_counter() - start))
    return best


def bench_pipeline(data: Path, n_images: int, preset: str, repeats: int = 3):
    p = PRESETS[preset]
    cfg = SampleConfig(in_res=p["in_res"], out_res=p["in_res"] // 4, augment=True)
    table = ObjectTable.from_models(data / "models", n_regions=p.get("n_regions", 64))
    ds = SceneDataset(data, "train_pbr", table, cfg)
    idx = list(range(min(n_images, len(ds))))
    ds[0]
    grouped = best_rate(lambda: sum(len(ds[i]) for i in idx), repeats)

    def per_instance():  # baseline: one decode per instance
        m = 0
        for i in idx:
            scene_dir, im_id, chosen = ds.images[i]
            frame = ds._scene(scene_dir).frame(im_id)
            for gt_id, obj_id, bbox in chosen:
                rgb = read_rgb(rgb_file(scene_dir, im_id))
                ins = frame.instances[gt_id]
                table.sample(rgb, frame.K, (ins.R, ins.t), bbox, ds.target(scene_dir, im_id, gt_id, obj_id),
                             (frame.scene_id, im_id, gt_id, obj_id), (0, 0), cfg)
                m += 1
        return m

    baseline = best_rate(per_instance, repeats)
    n = sum(len(ds.images[i][2]) for i in idx)
    # What the workers no longer do: the batch-side colour jitter and erosion, timed here on
    # one CPU thread (on a GPU it is a few kernels).
    samples = [s for i in idx[:4] for s in ds[i]][:24]
    batch = collate(samples)
    augment_batch(dict(batch))
    start = time.perf_counter()
    for _ in range(5):
        augment_batch(dict(batch))
    aug_ms = (time.perf_counter() - start) / 5 * 1e3
    print(f"[pipeline {preset}: {cfg.in_res}x{cfg.in_res} in, {cfg.out_res}x{cfg.out_res} out, "
          f"{n / len(idx):.1f} instances/image, {len(idx)} images, 1 core, best of {repeats}]")
    print(f"    per-instance decoding (baseline): {baseline:7.1f} samples/s")
    print(f"    sogt image-grouped              : {grouped:7.1f} samples/s  -> {grouped / baseline:4.2f}x"
          f"  (goal >= 300: {'met' if grouped >= 300 else 'NOT met'})")
    print(f"    batch-side augmentation, batch 24 on 1 CPU thread: {aug_ms:6.1f} ms ({aug_ms / 24:4.2f} ms per sample)")


def bench_step(data: Path, preset: str, device: str, steps: int, batch: int = 24):
    p = PRESETS[preset]
    table = ObjectTable.from_models(data / "models", n_regions=p.get("n_regions", 64))
    net = SOPoseNet(NetConfig(n_objects=len(table.obj_ids), **p)).to(device)
    cfg = SampleConfig(in_res=net.cfg.in_res, out_res=net.cfg.out_res, augment=False)
    ds = SceneDataset(data, "train_pbr", table, cfg)
    samples = [s for i in range(min(len(ds), 3)) for s in ds[i]]
    samples = (samples * (batch // len(samples) + 1))[:batch]
    b = {k: v.to(device) for k, v in collate(samples).items()}
    points = torch.as_tensor(table.points * 1e-3, dtype=torch.float32, device=device)
    opt = ranger(net.parameters())
    amp = device.startswith("cuda")
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    times = []
    for _ in range(steps + 1):
        if amp:
            torch.cuda.synchronize()
        start = time.perf_counter()
        with torch.autocast(device.split(":")[0], dtype=torch.float16, enabled=amp):
            out = net(b["rgb"], b["obj_index"], crop_coords(b))
        loss, _ = total_loss({k: v.float() for k, v in out.items()}, b, points, LossWeights(), 1.0)
        opt.zero_grad()
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
        if amp:
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return float(np.median(times[1:]))


def bench_radam(preset: str, steps: int = 40) -> tuple[float, float, float]:
    """Ranger's inner step, torch's RAdam as the trainer builds it (per-tensor loop) against
    its foreach form, on a preset's parameters with fixed random gradients: (loop s/step,
    foreach s/step, largest weight difference after `steps` steps)."""
    torch.manual_seed(0)
    params = list(SOPoseNet(NetConfig(n_objects=1, **PRESETS[preset])).parameters())
    grads = [[torch.randn_like(p) * 1e-2 for p in params] for _ in range(8)]
    seconds, weights = [], []
    for foreach in (False, True):
        mine = [p.detach().clone() for p in params]
        opt = torch.optim.RAdam(mine, lr=3e-3, betas=(0.95, 0.999), eps=1e-5, foreach=foreach)
        start = time.perf_counter()
        for s in range(steps):
            for p, g in zip(mine, grads[s % 8]):
                p.grad = g
            opt.step()
        seconds.append((time.perf_counter() - start) / steps)
        weights.append(mine)
    diff = max(float((a - b).abs().max()) for a, b in zip(*weights))
    return seconds[0], seconds[1], diff


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--part", choices=("all", "radam"), default="all", help="radam: only the optimiser step")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}")
    if args.part == "radam":
        torch.set_num_threads(os.cpu_count())
        loop, foreach, diff = bench_radam("cpu-mini")
        print(f"[RAdam step, cpu-mini's parameters, {os.cpu_count()} CPU threads] per-tensor loop (the trainer's) "
              f"{loop * 1e3:.1f} ms, foreach {foreach * 1e3:.1f} ms -> {loop / foreach:.2f}x; "
              f"largest weight difference after 40 steps {diff:.2g}")
        return
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or render_demo(Path(tmp) / "demo", 10)
        bench_pipeline(data, args.images, "full")
        bench_pipeline(data, args.images, "cpu-mini")
        torch.set_num_threads(os.cpu_count())
        print(f"[train step, batch 24, {os.cpu_count()} CPU threads]")
        mini = bench_step(data, "cpu-mini", "cpu", args.steps)
        print(f"    cpu-mini (ResNet-18, 96x96) : {mini:7.2f} s/step  ({24 / mini:6.1f} samples/s)")
        full = bench_step(data, "full", "cpu", max(1, args.steps - 1))
        print(f"    full (ResNet-34, 256x256)   : {full:7.2f} s/step  ({24 / full:6.1f} samples/s) -> {full / mini:5.1f}x cpu-mini")
        if torch.cuda.is_available():
            gpu = bench_step(data, "full", "cuda", 10)
            print(f"    full on {torch.cuda.get_device_name()}: {gpu:7.3f} s/step -> {full / gpu:6.1f}x the CPU")
        else:
            print("    no GPU here: the cuda step was not timed")


if __name__ == "__main__":
    main()
