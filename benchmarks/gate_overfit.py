"""Gate 2 of issue 14, the overfit: the whole network (cpu-mini) trained on one object's ~50
rendered training images reaches >= 90% ADD(-S) 0.1d on those images.

The images are `sogt render` PBR scenes with ONE target object each (demo object 1, the
duck, among the recipe's distractors), so 50 images hold about 50 instances. The network
sees them without augmentation, as an overfit should; each pose is predicted in the
instance's exact visible box (sogt.testing.gt_box_pose_errors) and matched to its own
instance. Chance level: a random rotation, 132.3 deg median.

Run: python3 benchmarks/gate_overfit.py [--images 50] [--steps 1500] [--data DIR (reuse a render)]
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sogt.jobs.render import run_render  # noqa: E402
from sogt.testing import gt_box_pose_errors, pose_summary  # noqa: E402
from sogt.train.loop import TrainConfig, train  # noqa: E402

OBJECT = 1  # the duck: asymmetric, so ADD(-S) is ADD and the rotation error is plain


def render_one_object(out: Path, n_images: int, spp: int, workers: int) -> Path:
    """n_images PBR images with one OBJECT each, in one scene folder."""
    run_render(out, n=n_images, seed=0, obj_ids=[OBJECT], spp=spp, images_per_scene=n_images, workers=workers,
               show_progress=False, denoise=False,  # plain spp, as the recorded runs
               recipe_overrides={"objects.targets": [1, 1], "render.crop_spp": 0})
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=50)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-2, help="RAdam warms up slowly: short runs need a high lr")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch CPU threads")
    ap.add_argument("--data", type=Path, help="a render of this script to reuse (default: render into a temporary folder)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {platform.machine()}, {platform.processor() or '?'}, {os.cpu_count()} cores, torch {torch.__version__}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        start = time.perf_counter()
        data = args.data or render_one_object(tmp / "data", args.images, args.spp, args.workers)
        print(f"data: {data} ({time.perf_counter() - start:.0f} s)")
        run = tmp / "run"
        cfg = TrainConfig(data=str(data), out=str(run), preset="cpu-mini", batch=args.batch, lr=args.lr,
                          steps=5, workers=1, augment=False, checkpoint_every=10**9)
        train(cfg, show_progress=False, log_every=1)
        before = gt_box_pose_errors(run / "last.pt", data, "train_pbr", [0])
        start = time.perf_counter()
        report = train(TrainConfig(**{**cfg.__dict__, "steps": args.steps}), resume=True, show_progress=True)
        minutes = (time.perf_counter() - start) / 60
        after = gt_box_pose_errors(run / "last.pt", data, "train_pbr", [0])
        rows = list(csv.DictReader(open(run / "log.csv")))
    losses = [float(r["loss"]) for r in rows]
    print(f"  loss: {np.mean(losses[:3]):.3f} (first steps) -> {np.mean(losses[-3:]):.3f} (last)")
    print(f"[gate 2] after 5 steps:   {pose_summary(before)}")
    print(f"[gate 2] after {report['steps']} steps: {pose_summary(after)} -> "
          f"{'PASS' if np.mean(after['add_d'] < 0.1) >= 0.9 else 'FAIL'} (>= 90% at 0.1d)")
    print(f"  {report['steps'] - 5} steps of batch {args.batch} in {minutes:.1f} CPU minutes")


if __name__ == "__main__":
    main()
