"""The `sogt` command line: a thin shell over sogt's library functions."""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from pathlib import Path

import click

from . import __version__
from .bop import paths
from .errors import SogtError, SogtWarning
from .interrupts import hold_back_while_importing
from .scene.recipe import CROP_REGIONS, DENOISE_QUALITIES
from .train.defaults import DEFAULT_LOSS_MASK, LOSS_MASKS, TRAIN_DEFAULTS

SPLIT_HELP = f"{', '.join(paths.SPLITS[:-1])} or {paths.SPLITS[-1]}."  # BOP's split folders
FORMAT_HELP = ("BOP scene-wise folders (bop), or those and the webdataset shards made from them in the "
               "dataset's wds/ (wds, or its other name both: the shards are built from the folders, which stay).")


def _ids(text: str | None, option: str = "--objects") -> list[int] | None:
    if not text:
        return None
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise SogtError(f"{option} takes comma-separated integer ids, got '{text}'") from None


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="sogt")
def cli():
    """sogt: exact SO-Pose ground truth (P, Q, masks, depth) for BOP datasets."""


@cli.command()
@click.option("--bop-root", type=click.Path(file_okay=False), default=None,
              help="Folder holding BOP datasets (default: $SOGT_BOP_ROOT).")
def info(bop_root):
    """Print the Mitsuba variant, versions and the object sets found."""
    from .jobs.info import info_lines

    for line in info_lines(bop_root):
        click.echo(line)


@cli.command()
@click.argument("dataset_dir", type=click.Path())
@click.option("--split", default=paths.DEFAULT_SPLIT, show_default=True, help=SPLIT_HELP)
@click.option("--objects", default=None, help="Comma-separated obj_ids (default: all).")
@click.option("--layout", type=click.Choice(paths.LAYOUTS), default=paths.LAYOUT_SOGT, show_default=True,
              help="sogt: one EXR per instance; sopose: SO-Pose/GDR-Net pickles; both.")
@click.option("--format", "fmt", type=click.Choice(paths.OUTPUT_FORMATS), default=paths.FORMAT_BOP, show_default=True,
              help=FORMAT_HELP)
@click.option("--workers", type=int, default=1, show_default=True, help="Local worker processes.")
@click.option("--resume", is_flag=True, help="Skip images whose targets all exist.")
@click.option("--models", "models_dir", type=click.Path(), default=None,
              help="BOP models folder (default: DATASET_DIR/models).")
@click.option("--scale", type=float, default=1.0, show_default=True,
              help="Multiply mesh positions by this (1000 for meshes in metres).")
@click.option("--dtype", type=click.Choice(["float32", "float16"]), default="float32", show_default=True,
              help="Float type of P/Q in the sogt EXRs.")
@click.option("--variant", default=None, help="Force a Mitsuba variant (llvm_ad_rgb, cuda_ad_rgb, scalar_rgb).")
@click.option("--max-images", type=int, default=None, help="Stop after this many images.")
@click.option("--silhouette-every", type=click.IntRange(min=0), default=10, show_default=True,
              help="Check the cast silhouettes against the dataset's masks on every N-th image "
                   "of a scene (1: all, 0: never).")
def targets(dataset_dir, split, objects, layout, fmt, workers, resume, models_dir, scale, dtype, variant, max_images,
            silhouette_every):
    """Write exact P0 and SO-Pose Q0 targets for a BOP scene-wise dataset."""
    from .jobs.pool import targets_pool

    # The workers start booting first; the job's modules load meanwhile.
    with targets_pool(workers, variant) if workers > 1 else contextlib.nullcontext() as pool:
        from .jobs.targets import UNREADABLE, file_errors, run_targets

        report = run_targets(dataset_dir, split, workers, pool=pool, obj_ids=_ids(objects), layout=layout, resume=resume,
                             models_dir=models_dir, scale=scale, variant=variant, dtype=dtype, max_images=max_images,
                             silhouette_every=silhouette_every, fmt=fmt)
    click.echo(f"{report.images} images ({report.skipped} already done), {report.instances} instances, "
               f"{report.steady_images_per_s:.1f} images/s ({report.seconds:.1f} s in all); "
               f"visibility from {report.visibility}")
    wds = Path(dataset_dir) / paths.WDS_DIR
    if report.shards_written:
        click.echo(f"wrote {report.shards_written} shard{'s' if report.shards_written > 1 else ''} in {wds}")
    elif report.shards_removed and not report.shard_errors:
        click.echo(f"warning: removed the shards of {report.shards_removed} scenes in {wds}, which these targets "
                   f"made stale; `sogt targets --format {paths.FORMAT_WDS} --resume` writes them again", err=True)
    for problem in report.shard_errors[:5]:
        click.echo(f"error: {problem}", err=True)
    if len(report.shard_errors) > 5:
        click.echo(f"error: ... and {len(report.shard_errors) - 5} more shards not written", err=True)
    if report.low_iou:
        click.echo(f"warning: {len(report.low_iou)} instances whose cast silhouette disagrees with the "
                   f"dataset's mask (IoU < 0.9): wrong poses, models or units? See targets_report.json", err=True)
    unreadable = file_errors(report.errors)
    if unreadable:
        first = next(e for e in unreadable if "another mask" not in e["problem"])["problem"][len(UNREADABLE):]
        images = len({(e["scene_id"], e["im_id"]) for e in unreadable})
        click.echo(f"error: {len(unreadable)} instances of {images} images got no target because a mask of their "
                   f"image cannot be read (first: {first}); restore it, then run again with --resume", err=True)
    contradicted = [e for e in report.errors if e not in unreadable]
    if contradicted:
        e = contradicted[0]
        click.echo(f"error: {len(contradicted)} instances got no target because their pose contradicts the "
                   f"dataset's mask_visib (first: scene {e['scene_id']} image {e['im_id']} gt {e['gt_id']}: "
                   f"{e['problem']}); see targets_report.json", err=True)
    if report.errors or report.shard_errors:
        sys.exit(1)


@cli.command()
@click.argument("dataset_dir", type=click.Path())
@click.option("--split", default=paths.DEFAULT_SPLIT, show_default=True, help=SPLIT_HELP)
@click.option("--models", "models_dir", type=click.Path(), default=None,
              help="BOP models folder (default: DATASET_DIR/models).")
@click.option("--scale", type=float, default=1.0, show_default=True,
              help="Multiply mesh positions by this (1000 for meshes in metres).")
@click.option("--max-images", type=int, default=None, help="Check only the first N images.")
@click.option("--iou-min", type=float, default=0.9, show_default=True,
              help="Least IoU between a mask and the silhouette cast from its pose.")
@click.option("--variant", default=None, help="Force a Mitsuba variant (llvm_ad_rgb, cuda_ad_rgb, scalar_rgb).")
def check(dataset_dir, split, models_dir, scale, max_images, iou_min, variant):
    """Validate a BOP split: fields, masks against poses, gt_info and targets. Exits 1 on failure."""
    from .jobs.check import run_check

    report = run_check(dataset_dir, split, models_dir, scale, max_images, iou_min, variant=variant)
    click.echo(report.summary())
    if not report.ok:
        sys.exit(1)


@cli.command()
@click.option("--objects", default="demo", show_default=True,
              help="demo (embedded), lm, lmo, ycbv (need --bop-root) or a BOP models folder.")
@click.option("--n", "n", type=int, default=25, show_default=True, help="Number of images.")
@click.option("--out", type=click.Path(), required=True, help="Output dataset folder.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of every draw: the same seed gives the same bytes.")
@click.option("--recipe", default="bop", show_default=True, help="A preset in scenes/ (bop, lm_upright) or a .toml file.")
@click.option("--spp", type=int, default=None, help="Samples per pixel everywhere (default: the recipe's).")
@click.option("--crop-spp", type=int, default=None,
              help="At least this many samples per pixel in --crop-region (default: the recipe's).")
@click.option("--format", "fmt", type=click.Choice(paths.OUTPUT_FORMATS), default=paths.FORMAT_BOP, show_default=True,
              help=FORMAT_HELP)
@click.option("--layout", type=click.Choice(paths.LAYOUTS), default=paths.LAYOUT_SOGT, show_default=True,
              help="Layout of the P/Q targets, as in `sogt targets`.")
@click.option("--workers", type=int, default=1, show_default=True, help="Local worker processes.")
@click.option("--shard", default=None, help="k/N: render the scene folders f with f % N == k (this machine is k of N).")
@click.option("--resume", is_flag=True, help="Continue an interrupted run in the same --out.")
@click.option("--bop-root", default=None, help="Folder of BOP datasets for the presets (default: $SOGT_BOP_ROOT).")
@click.option("--obj-ids", default=None, help="Comma-separated obj_ids of the set to use (default: all).")
@click.option("--scale", type=float, default=1.0, show_default=True, help="Mesh scale (1000 for metres).")
@click.option("--variant", default=None, help="Force a Mitsuba variant (llvm_ad_rgb, cuda_ad_rgb; the path tracer refuses scalar_rgb).")
@click.option("--image-format", type=click.Choice(paths.RGB_FORMATS), default="jpg", show_default=True,
              help="Format of the colour images.")
@click.option("--images-per-scene", type=int, default=1000, show_default=True,
              help="Images per scene folder, rounded down to whole physics drops of the recipe's "
                   "[cameras] per_scene views (25 in the shipped recipes); at least one drop.")
@click.option("--split", default=paths.DEFAULT_SPLIT, show_default=True, help="Name of the split folder in --out.")
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local processes (--workers), or Ray tasks on a cluster (pip install 'sogt[ray]').")
@click.option("--address", default=None, help="Ray cluster address (default: start a local Ray instance).")
@click.option("--distractor-gt", is_flag=True,
              help="Give the distractors GT too (they are then listed in models/ with obj_id 100000 + index).")
@click.option("--denoise/--no-denoise", default=None,
              help="Open Image Denoise on the colour, as Blender does (default: the recipe's).")
@click.option("--denoise-quality", type=click.Choice(DENOISE_QUALITIES), default=None,
              help="Open Image Denoise's quality mode (default: the recipe's).")
@click.option("--guide-spp", type=int, default=None,
              help="Samples per pixel of the denoiser's albedo and normal guides, from a first-hit pass of "
                   "their own (0: from the colour's samples; default: the recipe's).")
@click.option("--crop-region", type=click.Choice(CROP_REGIONS), default=None,
              help="Where --crop-spp goes: the objects' DZI training crops, or the visible objects and a few "
                   "pixels around them (default: the recipe's).")
@click.option("--textures", default=None, metavar="DIR",
              help="Room materials: a cc_textures/ambientCG folder (*_Color, *_Roughness, *_NormalGL, ...) "
                   "or a folder of images (default: the recipe's, procedural).")
def render(objects, n, out, seed, recipe, spp, crop_spp, fmt, layout, workers, shard, resume, bop_root, obj_ids, scale,
           variant, image_format, images_per_scene, split, executor, address, distractor_gt, denoise, denoise_quality,
           guide_spp, crop_region, textures):
    """Render physically-based BOP training images with exact GT (masks, depth, P, Q)."""
    from .jobs.plan import parse_shard
    from .jobs.render import run_render

    report = run_render(out, workers=workers, resume=resume, executor=executor, address=address, objects=objects,
                        n=n, seed=seed, recipe=recipe, spp=spp, fmt=fmt, layout=layout, shard=parse_shard(shard),
                        bop_root=bop_root, obj_ids=_ids(obj_ids, "--obj-ids"), scale=scale, variant=variant,
                        rgb_format=image_format, split=split, images_per_scene=images_per_scene,
                        distractor_gt=distractor_gt, denoise=denoise, textures=textures,
                        recipe_overrides={key: value for key, value in (("render.crop_spp", crop_spp),
                                                                        ("render.denoise_quality", denoise_quality),
                                                                        ("render.guide_spp", guide_spp),
                                                                        ("render.crop_region", crop_region))
                                          if value is not None})
    if report.images == 0 and report.skipped_drops:
        k, n_shards = parse_shard(shard)
        which = f"shard {k}/{n_shards} of the render" if n_shards > 1 else "the render"
        click.echo(f"{which} in {out} is complete ({report.skipped_drops} drops): nothing left to do")
        return
    stages = ", ".join(f"{k} {v / max(report.images, 1):.2f}" for k, v in report.stage_seconds.items())
    click.echo(f"{report.images} images ({report.skipped_drops} drops already done), "
               f"{report.images_per_s:.2f} images/s; seconds per image: {stages}")


@cli.command()
@click.argument("dataset_dir", type=click.Path())
@click.option("--split", default=paths.DEFAULT_SPLIT, show_default=True, help=SPLIT_HELP)
@click.option("--n", "n", type=int, default=4, show_default=True, help="How many images.")
@click.option("--out", type=click.Path(), default=None, help="Folder of the PNGs (default: DATASET_DIR/sheets).")
@click.option("--models", "models_dir", type=click.Path(), default=None,
              help="BOP models folder (default: DATASET_DIR/models).")
def show(dataset_dir, split, n, out, models_dir):
    """Write PNG contact sheets: RGB, masks, cuboids, depth, P and Q as colour maps."""
    from .jobs.show import run_show

    for path in run_show(dataset_dir, split, n, out, models_dir):
        click.echo(str(path))


def _scene_ids(text: str | None, option: str = "--scenes") -> list[int] | None:
    """'0-3,7' -> [0, 1, 2, 3, 7]; scene ids are BOP's six digits (0 to MAX_SCENE_ID)."""
    from .bop.paths import MAX_SCENE_ID

    if not text:
        return None
    out = set()
    try:
        for part in text.replace(" ", "").split(","):
            lo, dash, hi = part.partition("-")
            lo, hi = int(lo), int(hi) if dash else int(lo)
            if not 0 <= lo <= hi <= MAX_SCENE_ID:
                raise ValueError
            out.update(range(lo, hi + 1))
    except ValueError:
        raise SogtError(f"{option} takes scene ids (0 to {MAX_SCENE_ID}) and ascending ranges like 0-3,7, "
                        f"got '{text}'") from None
    return sorted(out)


def _torch_or_exit():
    import importlib.util

    if importlib.util.find_spec("torch") is None:
        raise SogtError("the trainer needs torch: pip install 'sogt[train]'")


def _per_preset(field: str) -> str:
    """A train option's default for each preset, for its help."""
    def shown(d):
        if field == "lr" and d.lr_long is not None:
            return f"{d.lr:g}, {d.lr_long:g} beyond {d.long_run:,} steps"
        if field != "augment_full_at":
            return f"{getattr(d, field):g}"
        return "1" if d.augment_full_at <= 0 else f"steps/{d.augment_full_at:,}, at most 1"
    return "; ".join(f"{name}: {shown(d)}" for name, d in TRAIN_DEFAULTS.items())


def _jitter_default() -> str:
    floors = [f"at least {d.jitter_floor:g} for {name}" for name, d in TRAIN_DEFAULTS.items() if d.jitter_floor > 0]
    return "the augmentation strength" + (f" (without --augment, {', '.join(floors)})" if floors else "")


@cli.command()
@click.option("--data", "data", type=click.Path(), required=True,
              help="A BOP dataset folder (scene-wise, with models/ and targets) or a folder of shard-*.tar.")
@click.option("--out", type=click.Path(), required=True, help="Run folder: checkpoints, log.csv, config.json.")
@click.option("--objects", default=None, help="Comma-separated obj_ids (default: all of models/).")
@click.option("--split", default=paths.DEFAULT_SPLIT, show_default=True, help=SPLIT_HELP)
@click.option("--scenes", default=None, help="Scene ids to train on, e.g. 0-3,7 (default: all).")
@click.option("--val-scenes", default=None,
              help="Scene ids held out: never trained on, scored at each checkpoint (ADD(-S), median errors; "
                   "in TensorBoard under val/), the best kept as best.pt.")
@click.option("--layout", type=click.Choice(paths.TRAIN_LAYOUTS), default=paths.LAYOUT_SOGT, show_default=True,
              help="Where the P/Q targets are: sogt EXRs or SO-Pose pickles.")
@click.option("--preset", type=click.Choice(["full", "cpu-mini"]), default="full", show_default=True,
              help="full: ResNet-34 at 256x256; cpu-mini: ResNet-18 at 96x96 for CPU runs.")
@click.option("--batch", type=int, default=None, help=f"Instances per optimiser step [default: {_per_preset('batch')}].")
@click.option("--lr", type=float, default=None, help="Learning rate (flat, then cosine from 72% of the steps); "
              f"--resume follows the new --lr and --steps from the step reached [default: {_per_preset('lr')}].")
@click.option("--augment", type=float, default=None, help="Augmentation strength from 0 (none) to 1 (GDR-Net's DZI jitter, "
              f"backgrounds, colour, inversion, dropout) [default: {_per_preset('augment_full_at')}].")
@click.option("--augment-ramp", type=int, default=0, show_default=True, metavar="STEPS",
              help="Raise the augmentation strength from 0 to the run's (--augment or the preset's) over the "
              "first STEPS steps, epoch by epoch; DZI's jitter keeps its own. 0: the run's strength from the first "
              "step. A resumed run keeps its own ramp.")
@click.option("--jitter", type=float, default=None, help="Strength of DZI's box jitter alone, from 0 (centred crops) to 1 "
              f"(GDR-Net's 25% shift and scale) [default: {_jitter_default()}].")
@click.option("--loss-mask", type=click.Choice(LOSS_MASKS), default=DEFAULT_LOSS_MASK, show_default=True,
              help="The mask the xyz and region losses weigh: full (SO-Pose's, also behind occluders) or visible.")
@click.option("--steps", type=int, default=10000, show_default=True,
              help="Optimiser steps in all (cpu-mini runs of "
                   f"{TRAIN_DEFAULTS['cpu-mini'].site_out_res_from:,} or more take SO-Pose's δz at out_res).")
@click.option("--workers", type=int, default=2, show_default=True, help="DataLoader worker processes.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the weights, the order and the augmentation.")
@click.option("--no-q", "no_q", is_flag=True, help="No self-occlusion layer: the single-layer GDR-Net-style baseline.")
@click.option("--no-cl", "no_cl", is_flag=True, help="No cross-layer consistency losses (Ours(S) in Table 1).")
@click.option("--backbone-weights", type=click.Path(exists=True, dir_okay=False), default=None,
              help="A local torchvision ResNet state_dict (nothing is downloaded).")
@click.option("--clip-grad", type=float, default=10.0, show_default=True,
              help="Clip the gradients' global L2 norm to this, as SO-Pose does (0: no clip).")
@click.option("--checkpoint-every", type=int, default=500, show_default=True, help="Steps between checkpoints (last.pt; the one before stays as previous.pt).")
@click.option("--device", default=None, help="cpu, cuda, cuda:1 (default: a GPU when present).")
@click.option("--amp/--no-amp", default=None, help="float16 autocast with loss scaling (default: on a GPU, not on a CPU, "
              "where float16 is an order of magnitude slower).")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last checkpoint. Ctrl-C or SIGTERM "
              "stops a run at the end of its step, with a checkpoint there. A run whose loss "
              "runs away (its 100-step median 3x its lowest) stops, and keeps a checkpoint from before.")
def train(data, out, objects, split, scenes, val_scenes, layout, preset, batch, lr, augment, augment_ramp, jitter, loss_mask,
          steps, workers, seed, no_q, no_cl, backbone_weights, clip_grad, checkpoint_every, device, amp, resume):
    """Train SO-Pose on sogt renders or BOP data with sogt targets (DDP under torchrun)."""
    from .bop.scenewise import existing_dataset

    existing_dataset(data)  # at once, before torch loads
    _torch_or_exit()
    from .train.loop import TrainConfig, train as run_train

    cfg = TrainConfig(data=data, out=out, objects=_ids(objects), split=split, scenes=_scene_ids(scenes),
                      val_scenes=_scene_ids(val_scenes, "--val-scenes"), layout=layout, preset=preset, batch=batch,
                      lr=lr, augment=augment, augment_ramp=augment_ramp, jitter=jitter, loss_mask=loss_mask, steps=steps,
                      workers=workers, seed=seed,
                      use_q=not no_q, use_cl=not no_cl, backbone_weights=backbone_weights, clip_grad=clip_grad,
                      checkpoint_every=checkpoint_every, device=device, amp=amp)
    held_out = None
    if cfg.val_scenes:
        from .eval.predict import held_out_scores

        held_out = held_out_scores(data, split, cfg.val_scenes, seed)
    report = run_train(cfg, resume=resume, held_out=held_out)
    if report["stopped"]:
        import signal

        click.echo(f"stopped by {report['stopped']} at step {report['steps']} of {cfg.steps}; {report['checkpoint']} "
                   f"holds it: add --resume to go on", err=True)
        sys.exit(128 + signal.Signals[report["stopped"]].value)
    done = (f"{report['steps']} steps" if report["resumed_at"] is None else
            f"steps {report['resumed_at']} to {report['steps']} ({report['steps'] - report['resumed_at']} in this run)")
    click.echo(f"{done} in {report['seconds']:.1f} s; last loss {report['last'].get('loss', float('nan')):.4f}; "
               f"checkpoint {report['checkpoint']}")
    if report["best"]:
        b = report["best"]
        click.echo(f"best held-out ADD(-S) 0.1d {100 * b['ADD(-S)_0.1d']:.1f}% (median rotation error "
                   f"{b['median_re_deg']:.1f}°) at step {b['step']}: {Path(out) / 'best.pt'}")


@cli.command(name="eval")
@click.option("--data", "data", type=click.Path(), required=True, help="A BOP dataset folder with GT.")
@click.option("--split", default="test", show_default=True, help="The split whose GT scores the estimates.")
@click.option("--checkpoint", type=click.Path(), default=None, help="A `sogt train` checkpoint to run.")
@click.option("--detections", type=click.Path(), default=None,
              help="BOP detections JSON (default: GT visible boxes with 10% noise).")
@click.option("--results", type=click.Path(), default=None, help="Score this BOP results CSV instead.")
@click.option("--csv", "csv_out", type=click.Path(), default=None,
              help="Where --checkpoint writes its BOP CSV (default: beside the checkpoint).")
@click.option("--objects", default=None, help="Comma-separated obj_ids to score (default: all).")
@click.option("--scenes", default=None, help="Scene ids to evaluate, e.g. 5 or 4-5 (default: all).")
@click.option("--out", type=click.Path(), default=None, help="Write the scores as JSON here.")
@click.option("--no-vsd", is_flag=True, help="Skip VSD (it renders depth for every estimate).")
@click.option("--pixel-centres", type=click.Choice(["bop", "opencv"]), default="bop", show_default=True,
              help="Where VSD's depth renders sample pixel (u, v): at (u+0.5, v+0.5), as bop_toolkit's "
                   "renderer does (the published scores), or at (u, v), OpenCV's convention.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the GT-box noise.")
def evaluate(data, split, checkpoint, detections, results, csv_out, objects, scenes, out, no_vsd, pixel_centres,
             seed):
    """Estimate poses with a checkpoint (BOP CSV), or score a BOP CSV: ADD(-S), n°n cm, AUC, AR."""

    from .eval.results import read_results, write_results
    from .eval.score import format_table, json_scores, score_results
    from .fileio import ensure_writable_dir, write_json

    if (checkpoint is None) == (results is None):
        raise SogtError("give exactly one of --checkpoint and --results")
    for target in (out, csv_out):  # refuse an unwritable output before the long part
        if target:
            ensure_writable_dir(Path(target).parent)
            if Path(target).is_dir():
                raise SogtError(f"{target} is a folder; name a file")
    if checkpoint is not None:
        _torch_or_exit()
        from .eval.predict import BOX_NOISE, predict

        estimates = predict(checkpoint, data, split, detections, seed, scenes=_scene_ids(scenes))
        csv_out = csv_out or str(Path(checkpoint).with_name(f"results_{split}.csv"))
        write_results(csv_out, estimates)
        boxes = f"the boxes of {detections}" if detections else (
            f"the GT visible boxes with {BOX_NOISE:.0%} noise (seed {seed}; --detections for a detector's)")
        click.echo(f"wrote {len(estimates)} estimates to {csv_out}, one per box, from {boxes}; the table scores "
                   f"those of the instances BOP scores (n)")
    else:
        estimates = read_results(results)
    scores = score_results(estimates, data, split, obj_ids=_ids(objects), use_vsd=not no_vsd, scenes=_scene_ids(scenes),
                           pixel_centres=pixel_centres)
    click.echo(format_table(scores))
    if out:
        write_json(out, json_scores(scores))


def one_line(exc: BaseException) -> str:
    """An exception's message on one line. One raised in a DataLoader worker comes back wrapped
    with the worker's traceback, whose last line is the original message; any other newline
    (a path may hold one) is shown as \\n, so that nothing of the message is lost."""
    text = str(exc).strip()
    if "Traceback (most recent call last)" in text:
        text = text.splitlines()[-1].split("Error: ", 1)[-1]
    if isinstance(exc, OSError) and exc.filename is not None:
        text = f"{exc.filename}: {exc.strerror or text}"
    return (text or type(exc).__name__).replace("\r", "\\r").replace("\n", "\\n")


def _internal_error(exc: BaseException) -> int:
    """Log a bug's traceback to a file, say where in one line; exit code INTERNAL_ERROR."""
    import tempfile
    import traceback

    text = "".join(traceback.format_exception(exc))
    if os.environ.get("SOGT_DEBUG") == "1":
        click.echo(text, err=True, nl=False)
    try:
        fd, log = tempfile.mkstemp(prefix="sogt-internal-error-", suffix=".log")
        with os.fdopen(fd, "w") as f:
            f.write(f"sogt {__version__}, {' '.join(sys.argv)}\n{text}")
    except OSError:
        log = "nowhere: no temporary folder is writable"
    click.echo(f"internal error: {type(exc).__name__}: {one_line(exc)[:300]} (traceback in {log}; "
               f"SOGT_DEBUG=1 shows it here)", err=True)
    return INTERNAL_ERROR


def _show_warning(message, category, filename, lineno, file=None, line=None):
    if issubclass(category, SogtWarning):
        click.echo(f"warning: {message}", err=True)
    else:
        _default_show_warning(message, category, filename, lineno, file, line)


_default_show_warning = warnings.showwarning


# Exit codes: 0 done, 1 done but the data failed a check (targets, check), 2 bad input or
# usage, INTERNAL_ERROR a bug in sogt, 130 interrupted.
INTERNAL_ERROR = 3


def main(argv=None):
    """Entry point, and the one error boundary: a user's mistake (SogtError, or an OSError or
    ValueError that reading their input raised) prints one line and exits 2; anything else is
    a bug, logged with its traceback, and exits INTERNAL_ERROR. Warnings print one line."""
    warnings.showwarning = _show_warning
    hold_back_while_importing("trimesh")  # so that a Ctrl-C during its import is not swallowed
    try:
        cli.main(args=argv, prog_name="sogt", standalone_mode=False)
    except (SogtError, OSError, ValueError) as exc:
        click.echo(f"error: {one_line(exc)}", err=True)
        sys.exit(2)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        # One line too for click's own usage errors (an unknown option, a bad choice).
        ctx = getattr(exc, "ctx", None)
        hint = f"; see '{ctx.command_path} --help'" if isinstance(exc, click.UsageError) and ctx else ""
        click.echo(f"error: {one_line(exc.format_message()).rstrip('.')}{hint}", err=True)
        sys.exit(2)
    except (click.exceptions.Abort, KeyboardInterrupt):
        click.echo("aborted", err=True)
        sys.exit(130)
    except Exception as exc:  # noqa: BLE001 (the boundary)
        sys.exit(_internal_error(exc))
    sys.exit(0)


if __name__ == "__main__":
    main()
