"""Gate 3 of issue 14, generalisation: cpu-mini trained on renders of one object, scored on
held-out scenes.

`sogt render` BOP-recipe scenes of demo object 1 (the duck; 15-21 of it per scene among
distractors), the last `--test-scenes` scene folders held out. `sogt train --preset cpu-mini`
with augmentation on the others; every held-out instance with visib_fract >= 0.1 is
predicted in its exact visible box (sogt.testing.gt_box_pose_errors) and scored: ADD 0.1d
and 0.05d, median rotation and translation errors, against the chance level (a random
rotation: 132.3 deg median).

Run: python3 benchmarks/gate_generalise.py [--images 600] [--images-per-scene 100] [--steps 2000]
     [--data DIR (reuse a render of this script)] [--run DIR (keep the run; a stopped one resumes)]
     [--threads 2]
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

OBJECT = 1  # the duck: asymmetric


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=600)
    ap.add_argument("--images-per-scene", type=int, default=100)
    ap.add_argument("--test-scenes", type=int, default=1)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=16)
    # 1e-2 (the short runs' lr) diverged at step ~7,300 of a 20,000-step run; 3e-3 learns faster and stays stable
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--data", type=Path)
    ap.add_argument("--run", type=Path, help="train here and keep the run (default: a temporary folder)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}")
    n_scenes = -(-args.images // args.images_per_scene)
    train_scenes = list(range(n_scenes - args.test_scenes))
    test_scenes = list(range(n_scenes - args.test_scenes, n_scenes))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = args.data or tmp / "data"
        start = time.perf_counter()
        if not (data / "models").is_dir():
            run_render(data, n=args.images, seed=0, obj_ids=[OBJECT], spp=args.spp, denoise=False,
                       images_per_scene=args.images_per_scene, workers=args.workers, show_progress=False,
                       recipe_overrides={"render.crop_spp": 0})  # plain spp, as the recorded runs
        print(f"data: {data}, scenes {train_scenes} to train, {test_scenes} held out ({time.perf_counter() - start:.0f} s)")
        run = args.run or tmp / "run"
        cfg = TrainConfig(data=str(data), out=str(run), scenes=train_scenes, preset="cpu-mini", batch=args.batch,
                          lr=args.lr, steps=args.steps, workers=1, augment=True, checkpoint_every=500)
        start = time.perf_counter()
        # a kept run stopped part-way goes on from its checkpoint (exactly, as sogt train --resume)
        report = train(cfg, resume=(run / "last.pt").is_file(), show_progress=True, log_every=10)
        minutes = (time.perf_counter() - start) / 60
        held = gt_box_pose_errors(run / "last.pt", data, "train_pbr", test_scenes, tmp / "held.json")
        seen = gt_box_pose_errors(run / "last.pt", data, "train_pbr", train_scenes[:1], tmp / "seen.json")
        log = list(csv.DictReader(open(run / "log.csv")))
    for term in [k for k in log[0] if k not in ("step", "epoch", "lr", "seconds")]:
        values = np.array([float(r[term] or "nan") for r in log])  # a row every 10 steps; L_cl starts late
        curve = "  ".join(f"{np.nanmean(part):.3f}" if np.isfinite(part).any() else "-"
                          for part in np.array_split(values, 5))
        print(f"  {term:>8s} by fifths of the run: {curve}")
    print(f"[gate 3] training scene {train_scenes[0]}: {pose_summary(seen)}")
    print(f"[gate 3] held-out scenes {test_scenes}: {pose_summary(held)} -> "
          f"{'meets' if np.mean(held['add_d'] < 0.1) >= 0.3 else 'below'} the 30% aim at 0.1d")
    print(f"  {report['steps']} steps of batch {args.batch} in {minutes:.1f} CPU minutes ({args.threads} threads)")


if __name__ == "__main__":
    main()
