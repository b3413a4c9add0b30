"""Gate 3 of issue 14, generalisation: cpu-mini trained on renders of one object, scored on
held-out scenes.

`sogt render` BOP-recipe scenes of demo object 1 (the duck; 15-21 of it per scene among
distractors), the last `--test-scenes` scene folders held out. `sogt train --preset cpu-mini`
with augmentation on the others; every held-out instance with visib_fract >= 0.1 is
predicted in its exact visible box (sogt.testing.gt_box_pose_errors) and scored: ADD 0.1d
and 0.05d, median rotation and translation errors, against the chance level (a random
rotation: 132.3 deg median). Training runs at the preset's defaults unless --lr, --batch,
--augment, --augment-ramp or --jitter is given. Every --eval-every steps the held-out scenes and the first training scene
are scored the same way; the run folder keeps those rows as curve.csv and draws them as
curve.png (the learning curve).

Run: python3 benchmarks/gate_generalise.py [--images 600] [--images-per-scene 100] [--steps 2000]
     [--data DIR (reuse a render of this script)] [--run DIR (keep the run; a stopped one resumes)]
     [--augment S] [--augment-ramp STEPS] [--jitter S] [--eval-every 2000] [--threads 2]
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sogt.bop.scenewise import list_scene_dirs, split_dir  # noqa: E402
from sogt.jobs.render import run_render  # noqa: E402
from sogt.testing import gt_box_pose_errors, pose_figures, pose_summary  # noqa: E402
from sogt.train.events import NOT_SCALARS, OPTIM_SCALARS  # noqa: E402
from sogt.train.loop import TrainConfig, train  # noqa: E402

OBJECT = 1  # the duck: asymmetric


CURVE_COLUMNS = ("step", "held_add_01d", "held_add_005d", "held_rot_deg", "held_t_mm",
                 "seen_add_01d", "seen_add_005d", "seen_rot_deg", "seen_t_mm")


class CurvePoint:
    """train's held_out hook: at each checkpoint, scores the network in exact boxes on the
    held-out scenes and a training scene, appends a row to RUN/curve.csv, and returns the
    held-out figures under the names --val-scenes ranks by (so best.pt is the best held out)."""

    def __init__(self, run: Path, data: Path, seen_scenes: list[int], held_scenes: list[int]):
        self.run, self.data, self.seen, self.held = run, data, seen_scenes, held_scenes
        self.errors: dict = {}  # the last point's gt_box_pose_errors, by "held" and "seen"

    def __call__(self, net, obj_ids) -> dict:
        log = list(csv.DictReader(open(self.run / "log.csv")))  # log_every divides eval_every: its last row is this step's
        row = {"step": int(log[-1]["step"])}
        for name, scenes in (("held", self.held), ("seen", self.seen)):
            self.errors[name] = gt_box_pose_errors((net, obj_ids), self.data, "train_pbr", scenes)
            row |= {f"{name}_{k}": v for k, v in pose_figures(self.errors[name]).items()}
        net.train()
        rows = [r for r in read_curve(self.run) if r["step"] < row["step"]] + [row]  # a resumed run redoes its tail
        text = ",".join(CURVE_COLUMNS) + "\n" + "".join(",".join(f"{r[c]:g}" for c in CURVE_COLUMNS) + "\n" for r in rows)
        (self.run / "curve.csv").write_text(text)
        print(f"\n[curve] step {row['step']}: held out ADD 0.1d {100 * row['held_add_01d']:.1f}%, "
              f"rotation {row['held_rot_deg']:.1f} deg; training scene {100 * row['seen_add_01d']:.1f}%", flush=True)
        return {"ADD(-S)_0.1d": row["held_add_01d"], "median_re_deg": row["held_rot_deg"]}


def read_curve(run: Path) -> list[dict]:
    path = run / "curve.csv"
    if not path.is_file():
        return []
    return [{k: (int(v) if k == "step" else float(v)) for k, v in r.items()} for r in csv.DictReader(open(path))]


def draw_curve(rows: list[dict], path: Path, size=(720, 420)) -> None:
    """ADD 0.1d (%) against the step, held out and on a training scene, with the 30% aim."""
    from PIL import Image, ImageDraw

    if not rows:
        return
    width, height = size
    left, right, top, bottom = 60, 20, 30, 50
    image = Image.new("RGB", size, "white")
    draw = ImageDraw.Draw(image)
    last = max(r["step"] for r in rows)

    def xy(step, percent):
        return (left + (width - left - right) * step / last, height - bottom - (height - top - bottom) * percent / 100)

    for percent in range(0, 101, 20):
        draw.line([xy(0, percent), xy(last, percent)], fill=(225, 225, 225))
        draw.text((8, xy(0, percent)[1] - 6), f"{percent}%", fill="black")
    for i in range(5):
        step = last * i / 4
        draw.text((xy(step, 0)[0] - 15, height - bottom + 8), f"{step:,.0f}", fill="black")
    draw.line([xy(0, 30), xy(last, 30)], fill=(120, 120, 120), width=1)
    draw.text((xy(0, 30)[0] + 4, xy(0, 30)[1] - 14), "aim: 30% held out", fill=(90, 90, 90))
    for k, (key, colour, label) in enumerate((("held_add_01d", (200, 40, 40), "held-out scene"),
                                              ("seen_add_01d", (40, 90, 200), "a training scene"))):
        points = [xy(r["step"], 100 * r[key]) for r in rows]
        if len(points) > 1:
            draw.line(points, fill=colour, width=3)
        for x, y in points:
            draw.ellipse([x - 4, y - 4, x + 4, y + 4], fill=colour)
        draw.line([(width - 190, 12 + 16 * k), (width - 165, 12 + 16 * k)], fill=colour, width=3)
        draw.text((width - 158, 6 + 16 * k), label, fill=colour)
    draw.text((left, 8), "gate 3: ADD 0.1d of cpu-mini in exact boxes", fill="black")
    draw.text((width // 2 - 20, height - 20), "step", fill="black")
    image.save(path)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=600)
    ap.add_argument("--images-per-scene", type=int, default=100)
    ap.add_argument("--test-scenes", type=int, default=1)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, help="default: the preset's")
    ap.add_argument("--lr", type=float, help="default: the preset's for this many steps")
    ap.add_argument("--augment", type=float, help="strength 0..1; default: the preset's for this many steps")
    ap.add_argument("--augment-ramp", type=int, default=0, help="steps over which the augmentation rises from 0 (0: none)")
    ap.add_argument("--jitter", type=float, help="DZI's jitter strength 0..1; default: --augment's if given, else the preset's")
    ap.add_argument("--eval-every", type=int, default=2000, help="steps between points of the learning curve")
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--data", type=Path)
    ap.add_argument("--run", type=Path, help="train here and keep the run (default: a temporary folder)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = args.data or tmp / "data"
        start = time.perf_counter()
        if not (data / "models").is_dir():
            run_render(data, n=args.images, seed=0, obj_ids=[OBJECT], spp=args.spp, denoise=False,
                       images_per_scene=args.images_per_scene, workers=args.workers, show_progress=False,
                       recipe_overrides={"render.crop_spp": 0})  # plain spp, as the recorded runs
        scenes = [int(p.name) for p in list_scene_dirs(split_dir(data, "train_pbr"))]  # the plan rounds to whole drops
        train_scenes, test_scenes = scenes[:-args.test_scenes], scenes[-args.test_scenes:]
        print(f"data: {data}, scenes {train_scenes} to train, {test_scenes} held out ({time.perf_counter() - start:.0f} s)")
        run = args.run or tmp / "run"
        cfg = TrainConfig(data=str(data), out=str(run), scenes=train_scenes, preset="cpu-mini", batch=args.batch,
                          lr=args.lr, steps=args.steps, workers=1, augment=args.augment, jitter=args.jitter,
                          augment_ramp=args.augment_ramp, checkpoint_every=args.eval_every)
        ramp = f", rising over {cfg.augment_ramp} steps" if cfg.augment_ramp else ""
        print(f"cpu-mini: batch {cfg.batch}, lr {cfg.lr:g}, augmentation strength {cfg.augment:g}{ramp}, "
              f"DZI jitter {cfg.jitter:g}, {cfg.steps} steps")
        start = time.perf_counter()
        # a kept run stopped part-way goes on from its checkpoint (exactly, as sogt train --resume)
        curve = CurvePoint(run, data, train_scenes[:1], test_scenes)
        report = train(cfg, resume=(run / "last.pt").is_file(), show_progress=True, log_every=math.gcd(10, args.eval_every),
                       held_out=curve)
        minutes = (time.perf_counter() - start) / 60
        if report["stopped"]:  # Ctrl-C or SIGTERM: the checkpoint holds the step reached
            if rows := read_curve(run):
                draw_curve(rows, run / "curve.png")
            sys.exit(f"stopped by {report['stopped']} at step {report['steps']}; run the same command to go on")
        # the last step is always a point of the curve; a run already finished is scored afresh
        held = curve.errors.get("held") or gt_box_pose_errors(run / "last.pt", data, "train_pbr", test_scenes)
        seen = curve.errors.get("seen") or gt_box_pose_errors(run / "last.pt", data, "train_pbr", train_scenes[:1])
        draw_curve(read_curve(run), run / "curve.png")
        log = list(csv.DictReader(open(run / "log.csv")))
    for term in [k for k in log[0] if k not in (*NOT_SCALARS, *OPTIM_SCALARS)]:
        values = np.array([float(r[term] or "nan") for r in log])  # a row every 10 steps; L_cl starts late
        curve = "  ".join(f"{np.nanmean(part):.3f}" if np.isfinite(part).any() else "-"
                          for part in np.array_split(values, 5))
        print(f"  {term:>8s} by fifths of the run: {curve}")
    print(f"[gate 3] training scene {train_scenes[0]}: {pose_summary(seen)}")
    print(f"[gate 3] held-out scenes {test_scenes}: {pose_summary(held)} -> "
          f"{'meets' if np.mean(held['add_d'] < 0.1) >= 0.3 else 'below'} the 30% aim at 0.1d")
    print(f"  learning curve: {run / 'curve.csv'}, {run / 'curve.png'}")
    print(f"  {report['steps']} steps of batch {cfg.batch} in {minutes:.1f} CPU minutes ({args.threads} threads)")


if __name__ == "__main__":
    main()
