"""Gate 1 of issue 14, the geometry chain: Patch-PnP trained alone on ground-truth geometry.

Patch-PnP gets the GT maps a perfect geometry head would give (xyz and Q0 normalised, region
one-hot, all zero outside the visible mask, and the crop coordinates), is trained with
L_pose alone (sogt.train.objective.pose_terms: point matching, centroid, z) with the trainer's
flat-then-cosine lr, on `--crops` dynamic zoom-in crops of each training instance (GDR-Net's
DZI, as the trainer draws them), and its poses, decoded by sogt's own decode_pose, are scored
on held-out scenes in their exact boxes. It passes when the median
rotation error is <= 10 deg and ADD(-S) 0.1d >= 50% there (with the defaults, about 47 minutes
on one core and 5 GB). Each pose is also scored with the GT translation and with the GT
rotation in its place, which shows the half that limits ADD.

The RGB is no input of this chain, so the scenes are sogt.testing's ray-cast ones (random
poses of demo objects 1-3, exact masks and depth) with `sogt targets`' targets. The chance
level, a random rotation, is 132.3 deg median.

Run: python3 benchmarks/gate_geometry.py [--train-images 6000] [--crops 3] [--steps 30000]
     [--preset cpu-mini] [--coords crop|image] [--threads N] [--keep DIR]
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sogt.catalog import load_object_set  # noqa: E402
from sogt.catalog.objectset import ObjectSet, load_models_dir  # noqa: E402
from sogt.eval.metrics import add, rotation_error_deg  # noqa: E402
from sogt.jobs.targets import run_targets  # noqa: E402
from sogt.testing import make_bop_dataset  # noqa: E402
from sogt.train.dataset import ObjectTable, SceneDataset  # noqa: E402
from sogt.train.loop import collate, lr_factor  # noqa: E402
from sogt.train.model import PRESETS, PatchPnP  # noqa: E402
from sogt.train.objective import crop_coords, pose_terms  # noqa: E402
from sogt.train.ranger import ranger  # noqa: E402
from sogt.train.sample import SampleConfig  # noqa: E402

OBJECTS = [1, 2, 3]  # duck, bunny, teddy: asymmetric, so ADD and the rotation error are plain


def make_split(root: Path, n_images: int, seed: int) -> Path:
    demo = load_object_set("demo")
    objset = ObjectSet("gate", {i: demo[i] for i in OBJECTS}, K=demo.K, width=demo.width, height=demo.height)
    make_bop_dataset(root, objset, n_images=n_images, per_image=(3, 6), seed=seed, z_range=(600.0, 1200.0))
    run_targets(root, "train_pbr", show_progress=False)
    return root


IMAGE_WH = (640.0, 480.0)  # the demo set's camera


def geometry_inputs(batch: dict, n_regions: int, coords: str = "crop") -> torch.Tensor:
    """(B, 3 + 6 + R + 2, S, S): what a perfect geometry head feeds Patch-PnP. coords: the 2D
    channels, sogt's crop-relative ones or the reference's image coordinates / image size."""
    mask = batch["mask_visib"][:, None]
    regions = torch.nn.functional.one_hot(batch["region"], n_regions + 1).permute(0, 3, 1, 2)[:, 1:].float()
    xy = crop_coords(batch) if coords == "crop" else batch["uv"] / torch.tensor(IMAGE_WH)[None, :, None, None]
    return torch.cat([batch["xyz"] * mask, batch["q"] * batch["q_valid"] * mask, regions * mask, xy], 1)


# what geometry_inputs, pose_terms and evaluate read: the RGB and the in_res masks stay out of
# memory, so that tens of thousands of scenes fit
USED = ("xyz", "q", "q_valid", "mask_visib", "region", "uv", "center", "scale", "K", "R", "t", "obj_index",
        "box_min", "box_size")


def load_all(root: Path, table: ObjectTable, cfg: SampleConfig, epochs: int = 1) -> dict:
    """Every instance's sample, once per epoch (with cfg.augment, each epoch its own DZI crop)."""
    ds = SceneDataset(root, "train_pbr", table, cfg)
    samples = []
    for epoch in range(epochs):
        ds.set_epoch(epoch)
        samples += [{k: s[k] for k in USED} for i in range(len(ds)) for s in ds[i]]
    return collate(samples)


def evaluate(net, data: dict, table: ObjectTable, n_regions: int, models, coords: str) -> dict:
    net.eval()
    points = torch.as_tensor(table.points * 1e-3).float()
    R, t = [], []
    with torch.no_grad():  # in chunks: tens of thousands of instances at once exhaust the memory
        for start in range(0, len(data["R"]), 2048):
            chunk = {k: v[start:start + 2048] for k, v in data.items()}
            rot6d, site = net(geometry_inputs(chunk, n_regions, coords))
            R_c, t_c, _ = pose_terms({"rot6d": rot6d, "site": site}, chunk, points)
            R.append(R_c)
            t.append(t_c)
    R, t = torch.cat(R), torch.cat(t)
    rot, add_ok, add_gt_t, add_gt_r, dz, dxy = [], [], [], [], [], []
    for k in range(len(R)):
        obj = models[table.obj_ids[int(data["obj_index"][k])]]
        Re, te = R[k].double().numpy(), t[k].double().numpy() * 1000.0
        Rg, tg = data["R"][k].double().numpy(), data["t"][k].double().numpy() * 1000.0
        rot.append(rotation_error_deg(Re, Rg))
        bound = 0.1 * obj.diameter  # OBJECTS are asymmetric: ADD, not ADD-S
        add_ok.append(add(Re, te, Rg, tg, obj.vertices) < bound)
        # which half limits ADD: each scored again with the other half set to the GT
        add_gt_t.append(add(Re, tg, Rg, tg, obj.vertices) < bound)
        add_gt_r.append(add(Rg, te, Rg, tg, obj.vertices) < bound)
        dz.append(abs(te[2] - tg[2]) / obj.diameter)
        dxy.append(np.linalg.norm(te[:2] - tg[:2]) / obj.diameter)
    net.train()
    return {"median_rot_deg": float(np.median(rot)), "add_0.1d": float(np.mean(add_ok)), "instances": len(rot),
            "add_0.1d_gt_t": float(np.mean(add_gt_t)), "add_0.1d_gt_R": float(np.mean(add_gt_r)),
            "median_dz_d": float(np.median(dz)), "median_dxy_d": float(np.median(dxy))}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--train-images", type=int, default=6000)
    ap.add_argument("--test-images", type=int, default=150)
    ap.add_argument("--steps", type=int, default=30000)
    ap.add_argument("--crops", type=int, default=3, help="dynamic zoom-in crops per training instance")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--preset", default="cpu-mini", choices=sorted(PRESETS))
    ap.add_argument("--coords", default="crop", choices=("crop", "image"),
                    help="Patch-PnP's 2D input: crop-relative (sogt) or image coordinates (SO-Pose)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch CPU threads")
    ap.add_argument("--keep", type=Path, help="make the scenes here, or reuse those made there before")
    args = ap.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}")
    preset = PRESETS[args.preset]
    out_res, n_regions = preset["in_res"] // 4, preset.get("n_regions", 64)
    sample_cfg = {"in_res": preset["in_res"], "out_res": out_res}
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        where = args.keep or Path(tmp)
        train_root, test_root = where / f"train{args.train_images}", where / f"test{args.test_images}"
        for root, n_images, seed in ((train_root, args.train_images, 1), (test_root, args.test_images, 2)):
            if not (root / "complete").is_file():  # a split made whole before is reused
                shutil.rmtree(root, ignore_errors=True)
                make_split(root, n_images, seed)
                (root / "complete").touch()
        table = ObjectTable.from_models(train_root / "models", n_regions=n_regions)
        models = load_models_dir(train_root / "models").objects
        train = load_all(train_root, table, SampleConfig(**sample_cfg, augment=True), epochs=args.crops)
        test = load_all(test_root, table, SampleConfig(**sample_cfg, augment=False))
        print(f"data: {len(train['R'])} training / {len(test['R'])} held-out instances of objects {OBJECTS}, "
              f"{out_res}x{out_res} maps ({time.perf_counter() - start:.0f} s)")
    net = PatchPnP(3 + 6 + n_regions + 2, out_res)
    opt = ranger(net.parameters(), lr=args.lr)
    points = torch.as_tensor(table.points * 1e-3, dtype=torch.float32)
    gen = torch.Generator().manual_seed(0)
    n = len(train["R"])
    start = time.perf_counter()
    for step in range(1, args.steps + 1):
        pick = torch.randint(n, (args.batch,), generator=gen)
        batch = {k: v[pick] for k, v in train.items()}
        for group in opt.param_groups:
            group["lr"] = args.lr * lr_factor(step, args.steps)
        rot6d, site = net(geometry_inputs(batch, n_regions, args.coords))
        _, _, terms = pose_terms({"rot6d": rot6d, "site": site}, batch, points)
        loss = sum(terms.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % max(1, args.steps // 6) == 0 or step == args.steps:
            held = evaluate(net, test, table, n_regions, models, args.coords)
            print(f"  step {step:5d}: loss {loss.item():.4f}  held-out median rotation {held['median_rot_deg']:6.2f} deg, "
                  f"ADD(-S) 0.1d {100 * held['add_0.1d']:5.1f}% (GT t {100 * held['add_0.1d_gt_t']:5.1f}%, "
                  f"GT R {100 * held['add_0.1d_gt_R']:5.1f}%)  ({time.perf_counter() - start:.0f} s)")
    seen, held = (evaluate(net, data, table, n_regions, models, args.coords) for data in (train, test))
    ok = held["median_rot_deg"] <= 10.0 and held["add_0.1d"] >= 0.5
    print(f"[gate 1] training: median rotation {seen['median_rot_deg']:.2f} deg, ADD(-S) 0.1d {100 * seen['add_0.1d']:.1f}%")
    print(f"[gate 1] held-out: median rotation {held['median_rot_deg']:.2f} deg (chance 132.3), "
          f"ADD(-S) 0.1d {100 * held['add_0.1d']:.1f}% over {held['instances']} instances -> "
          f"{'PASS' if ok else 'FAIL'} (<= 10 deg and >= 50%)")
    print(f"[gate 1] held-out ADD 0.1d with the GT translation {100 * held['add_0.1d_gt_t']:.1f}%, with the GT "
          f"rotation {100 * held['add_0.1d_gt_R']:.1f}%; median |dz| {held['median_dz_d']:.3f} d, "
          f"|dxy| {held['median_dxy_d']:.3f} d (d: the diameter)")
    print(f"  {args.steps} steps of batch {args.batch} in {time.perf_counter() - start:.0f} s of CPU")


if __name__ == "__main__":
    main()
