"""Issue 30's check of the trainer's defaults: `sogt train --preset cpu-mini --steps N` with no
other option, on 25 `sogt render` images of the duck, scored on those images as `sogt eval
--checkpoint` scores them (GT boxes with 10% noise, no VSD).

The aims: a median rotation error below 30° at N = 1,500, and ADD(-S) 0.1d >= 50% at some
N <= 5,000. CI checks a small version (tests/train/test_loop.py::test_overfit_two_images, at
cpu-mini's defaults with augmentation and jitter off). About 20 minutes per 5,000 steps alone on
the 2-core AVX-512 EPYC (2026-12-24): 12.9° at 1,500 steps, 55.3% at 5,000 (docs/training.md).

Run: python3 benchmarks/duck_defaults.py [--steps 1500 5000] [--data DIR (reuse a render)]
     [--set FIELD=JSON (an A/B arm: one TrainConfig field changed)]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from sogt.eval.predict import predict  # noqa: E402
from sogt.eval.score import score_results  # noqa: E402
from sogt.jobs.render import run_render  # noqa: E402
from sogt.testing import gt_box_pose_errors, pose_figures  # noqa: E402
from sogt.train.loop import TrainConfig, train  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, nargs="+", default=[1500])
    ap.add_argument("--data", type=Path, help="a duck render to reuse (default: render one into a temporary folder)")
    ap.add_argument("--jitter", type=float, default=None, help="DZI jitter strength (default: the preset's)")
    ap.add_argument("--keep", type=Path, help="keep the render and the runs in this folder")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=JSON",
                    help='one TrainConfig field changed, for an A/B arm: --set erosion=\'"image"\' '
                         '--set net=\'{"site_res": 24}\' (repeatable)')
    args = ap.parse_args()
    changed = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.set)}
    arm = "".join(f"_{k}" for k in changed)
    print(f"machine: {platform.machine()}, {platform.processor() or '?'}, {os.cpu_count()} cores, torch {torch.__version__}"
          + (f"; changed: {changed}" if changed else ""))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = args.keep or Path(tmp)
        data = args.data
        if data is None:  # the command of docs/training.md: the default render, duck only
            data = tmp / "duck"
            run_render(data, objects="demo", obj_ids=[1], n=25, seed=2, show_progress=False)
        print(f"{'steps':>6} {'minutes':>8} {'median rot':>11} {'median trans':>13} {'ADD(-S) 0.1d':>13} {'MSSD, MSPD AR':>14}"
              "   in exact boxes (gate 2's protocol)", flush=True)
        for steps in args.steps:
            run = tmp / f"run{steps}{arm}"
            start = time.perf_counter()
            train(TrainConfig(data=str(data), out=str(run), preset="cpu-mini", steps=steps, jitter=args.jitter,
                              **changed), show_progress=False)
            minutes = (time.perf_counter() - start) / 60
            estimates = predict(run / "last.pt", data, "train_pbr", show_progress=False)
            s = score_results(estimates, data, "train_pbr", use_vsd=False)["overall"]
            exact = pose_figures(gt_box_pose_errors(run / "last.pt", data, "train_pbr", [0]))
            print(f"{steps:>6} {minutes:>8.1f} {s['median_re_deg']:>10.1f}° {s['median_te_mm']:>10.1f} mm "
                  f"{100 * s['ADD(-S)_0.1d']:>12.1f}% {50 * (s['AR_MSSD'] + s['AR_MSPD']):>14.1f}   {exact['rot_deg']:.1f}°, "
                  f"{exact['t_mm']:.1f} mm, {100 * exact['add_01d']:.1f}%", flush=True)


if __name__ == "__main__":
    main()
