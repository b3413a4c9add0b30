"""`sogt train`: the training loop (Ranger, flat-then-cosine lr, AMP on a GPU, checkpoints,
resume, CSV log of every loss term, DDP under torchrun)."""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import math
import os
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np
import torch

from .. import locks
from ..bop import paths
from ..bop.scenewise import existing_dataset, list_scene_dirs, scene_dirs, split_dir
from ..errors import SogtError, SogtWarning, check_at_least
from ..fileio import atomic_path, ensure_writable_dir, keep_copy, write_bytes, write_json
from ..progress import progress
from ..schema import Count, Id, OpenRecord, Schema
from .augment import augment_batch
from .dataset import ObjectTable, SceneDataset, ShardDataset
from .divergence import DivergenceGuard
from .events import EVENTS_PREFIX, EventLog
from .model import PRESETS, NetConfig, SOPoseNet
from .objective import LossWeights, crop_coords, total_loss
from .ranger import ranger
from .defaults import (DEFAULT_EROSION, DEFAULT_LOSS_MASK, DEFAULT_MASK_LOSS, EROSIONS, LOSS_MASKS, MASK_LOSSES,
                       TRAIN_DEFAULTS, augment_strength, jitter_strength, ramped_strength)
from .sample import SampleConfig
from .stop import LoaderWorkers, stop_requests

COSINE_FROM = 0.72  # SO-Pose/GDR-Net: flat lr, then cosine annealing over the last 28%
CLIP_GRAD = 10.0  # SO-Pose's global gradient-norm clip (its float32 path)
WARMUP, WARMUP_FACTOR = 1000, 0.001  # GDR-Net's linear warm-up: 1,000 iterations from 0.1% of the lr
CHECKPOINT, PREVIOUS = "last.pt", "previous.pt"  # PREVIOUS: the checkpoint CHECKPOINT replaced
CONFIG, LOG = "config.json", "log.csv"
# The choices a resumed run keeps from its checkpoint, whatever the call says (`sogt train`
# has no option for the first two; the ramp is a schedule of the whole run), and a run from
# before one existed goes on with what it trained with then (the value here).
RUN_CHOICES = {"erosion": "output", "mask_loss": "bce", "augment_ramp": 0}
BEST = "best.pt"  # with --val-scenes: the checkpoint of the best held-out score so far
RUN_FILES = (CHECKPOINT, PREVIOUS, BEST, CONFIG, LOG)  # all a run folder holds
BEST_KEY = "ADD(-S)_0.1d"  # what --val-scenes ranks checkpoints by; ties: the lower median rotation error


def better(scores: dict, best: dict | None) -> bool:
    """Whether held-out `scores` beat the best so far (BEST_KEY, then median_re_deg)."""
    if best is None:
        return True
    return (scores[BEST_KEY], -scores["median_re_deg"]) > (best[BEST_KEY], -best["median_re_deg"])
RUN_LOCK = ".sogt-train.lock"  # held by the process that writes the run folder


@dataclass
class TrainConfig:
    data: str
    out: str
    objects: list[int] | None = None
    split: str = paths.DEFAULT_SPLIT
    scenes: list[int] | None = None
    val_scenes: list[int] | None = None  # held out: scored at each checkpoint, never trained on
    layout: str = paths.LAYOUT_SOGT
    preset: str = "full"
    batch: int | None = None  # None: the preset's (TRAIN_DEFAULTS)
    lr: float | None = None
    steps: int = 10000
    workers: int = 2
    seed: int = 0
    use_q: bool = True
    use_cl: bool = True
    augment: float | None = None  # strength 0..1 (False: 0, True: 1); None: augment_strength
    jitter: float | None = None  # DZI's jitter strength 0..1; None: --augment's if given, else jitter_strength
    loss_mask: str = DEFAULT_LOSS_MASK  # the mask the xyz and region losses weigh (LOSS_MASKS)
    pm_norm_by_extent: bool = LossWeights.pm_norm_by_extent
    backbone_weights: str | None = None
    clip_grad: float = CLIP_GRAD
    checkpoint_every: int = 500
    device: str | None = None
    amp: bool | None = None  # float16 autocast and loss scaling; None: on a GPU only
    net: dict = field(default_factory=dict)
    erosion: str = DEFAULT_EROSION  # how the loss mask loses its silhouette (EROSIONS)
    mask_loss: str = DEFAULT_MASK_LOSS  # the visible-mask term (MASK_LOSSES)
    # Steps over which the augmentation's strength rises from 0 to `augment`, set at the start
    # of each epoch (ramped_strength); DZI's jitter is not ramped. 0: full strength from step 0.
    augment_ramp: int = 0

    def __post_init__(self):
        defaults = TRAIN_DEFAULTS.get(self.preset)
        if defaults is not None:
            self.batch = defaults.batch if self.batch is None else self.batch
            self.lr = defaults.lr_for(self.steps) if self.lr is None else self.lr
            if self.jitter is None:
                self.jitter = jitter_strength(self.preset, self.steps) if self.augment is None else float(self.augment)
            self.augment = augment_strength(self.preset, self.steps) if self.augment is None else float(self.augment)

    def check(self) -> None:
        """Refuse settings no run can use, before anything is written."""
        if self.preset not in TRAIN_DEFAULTS:
            raise SogtError(f"unknown preset '{self.preset}' (choose from {', '.join(TRAIN_DEFAULTS)})")
        for name, value, choices in (("--loss-mask", self.loss_mask, LOSS_MASKS), ("erosion", self.erosion, EROSIONS),
                                     ("mask_loss", self.mask_loss, MASK_LOSSES)):
            if value not in choices:
                raise SogtError(f"{name} must be one of {', '.join(choices)}, not {value!r}")
        for name, strength in (("--augment", self.augment), ("--jitter", self.jitter)):
            if strength is not None and not 0.0 <= strength <= 1.0:
                raise SogtError(f"{name} must be a strength from 0 to 1, not {strength}")
        check_at_least(batch=(self.batch, 1), steps=(self.steps, 1), workers=(self.workers, 0),
                       checkpoint_every=(self.checkpoint_every, 1), seed=(self.seed, 0),
                       augment_ramp=(self.augment_ramp, 0))
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise SogtError(f"--lr must be a positive number, not {self.lr}")
        if not (math.isfinite(self.clip_grad) and self.clip_grad >= 0):
            raise SogtError(f"--clip-grad must be a number >= 0 (0: no clip), not {self.clip_grad}")


def sample_config(cfg: TrainConfig, net_cfg: NetConfig) -> SampleConfig:
    """How a run's samples are made: the network's resolutions and the run's augmentation."""
    return SampleConfig(in_res=net_cfg.in_res, out_res=net_cfg.out_res, augment=cfg.augment, jitter=cfg.jitter,
                        loss_mask=cfg.loss_mask, erosion=cfg.erosion)


def loss_weights(cfg: TrainConfig) -> LossWeights:
    """The objective a run trains with."""
    return LossWeights(use_q=cfg.use_q, use_cl=cfg.use_cl, pm_norm_by_extent=cfg.pm_norm_by_extent,
                       mask_loss=cfg.mask_loss)


def warmup_steps(total: int) -> int:
    """GDR-Net's 1,000 warm-up iterations, or a tenth of a shorter run."""
    return min(WARMUP, total // 10)


def lr_factor(step: int, total: int) -> float:
    """A linear warm-up from WARMUP_FACTOR over warmup_steps(total), 1 until COSINE_FROM of
    training, then a cosine down to 0."""
    warm = warmup_steps(total)
    if step < warm:
        return WARMUP_FACTOR + (1.0 - WARMUP_FACTOR) * step / warm
    p = step / max(total, 1)
    if p < COSINE_FROM:
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * (p - COSINE_FROM) / (1.0 - COSINE_FROM)))


class EpochSampler(torch.utils.data.Sampler):
    """A permutation per epoch from (seed, epoch), this rank's share of it, from `start`:
    resuming mid-epoch and changing the worker count never change which samples come next."""

    def __init__(self, n: int, seed: int, rank: int = 0, world: int = 1):
        self.n, self.seed, self.rank, self.world = n, seed, rank, world
        self.epoch, self.start = 0, 0

    def set(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = epoch, start

    def indices(self) -> list[int]:
        perm = np.random.default_rng([self.seed, self.epoch]).permutation(self.n)
        return perm[self.rank::self.world].tolist()

    def __iter__(self):
        return iter(self.indices()[self.start:])

    def __len__(self) -> int:
        return max(len(self.indices()) - self.start, 0)


def collate(samples: list[dict]) -> dict:
    """Stack sample dicts into a batch dict of tensors."""
    return {k: torch.as_tensor(np.stack([s[k] for s in samples])) for k in samples[0]}


def _as_is(item):
    return item


SHUFFLE_BATCHES = 4  # the shuffle buffer holds this many batches of instances


class ShuffleBuffer:
    """Per-image sample lists -> lists of `batch` samples, mixed through a buffer of
    buffer_batches batches so that a batch holds instances of many images; at the end of the
    stream the rest is dealt out in a random order (a last partial batch is dropped).
    Deterministic for a given input order and rng. `state()` is what a checkpoint keeps (the
    samples waiting in the buffer and the rng), so that a resumed run deals the same batches
    as one that was never stopped."""

    def __init__(self, batch: int, rng: np.random.Generator, buffer_batches: int = SHUFFLE_BATCHES,
                 pool: list | None = None, draining: bool = False):
        self.batch, self.rng, self.size = batch, rng, batch * buffer_batches
        self.pool, self.draining = list(pool or []), draining

    def _full(self):
        while len(self.pool) >= self.size:
            pick = set(self.rng.choice(len(self.pool), self.batch, replace=False).tolist())
            out = [self.pool[i] for i in sorted(pick)]
            self.pool = [p for i, p in enumerate(self.pool) if i not in pick]
            yield out

    def batches(self, image_samples):
        yield from self._full()  # a restored buffer may hold a batch before the next image
        for samples in image_samples:
            self.pool.extend(samples)
            yield from self._full()
        if not self.draining:
            self.pool = [self.pool[i] for i in self.rng.permutation(len(self.pool))]
            self.draining = True
        while len(self.pool) >= self.batch:
            out, self.pool = self.pool[:self.batch], self.pool[self.batch:]
            yield out
        self.pool, self.draining = [], False

    def state(self) -> dict:
        """Plain data and tensors (torch.load with weights_only reads it back)."""
        return {"rng": self.rng.bit_generator.state, "draining": self.draining,
                "pool": [{k: torch.as_tensor(np.asarray(v)) for k, v in s.items()} for s in self.pool]}

    @classmethod
    def from_state(cls, batch: int, state: dict, buffer_batches: int = SHUFFLE_BATCHES) -> "ShuffleBuffer":
        rng = np.random.default_rng()
        rng.bit_generator.state = state["rng"]
        pool = [{k: v.cpu().numpy() for k, v in s.items()} for s in state["pool"]]
        return cls(batch, rng, buffer_batches, pool, bool(state["draining"]))


def image_stream(loader, counter: list):
    """Yield the loader's items, counting them in counter[0] (images consumed, for resume)."""
    for item in loader:
        counter[0] += 1
        yield item


def to_device(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def net_config(cfg: TrainConfig, n_objects: int) -> NetConfig:
    if cfg.preset not in PRESETS:
        raise SogtError(f"unknown preset '{cfg.preset}' (choose from {', '.join(PRESETS)})")
    net = NetConfig(n_objects=n_objects, use_q=cfg.use_q, **{**PRESETS[cfg.preset], **cfg.net})
    if "site_res" not in cfg.net and TRAIN_DEFAULTS[cfg.preset].site_at_out_res(cfg.steps):
        net = replace(net, site_res=net.out_res)
    return net


def _distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment, initialising the group."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend)
    return torch.distributed.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0"))


def _device(cfg: TrainConfig, local_rank: int) -> torch.device:
    try:
        device = torch.device(cfg.device) if cfg.device else (
            torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu"))
    except RuntimeError:
        raise SogtError(f"--device {cfg.device}: not a device torch knows (cpu, cuda, cuda:1, ...)") from None
    if device.type == "cuda":
        found = torch.cuda.device_count()
        if (device.index or 0) >= found:
            raise SogtError(f"--device {device}: this machine has {found or 'no'} CUDA GPU{'' if found == 1 else 's'}"
                            f"{f' (cuda:0 to cuda:{found - 1})' if found > 1 else ''}")
        # NCCL and the caching allocator use the current device, not the tensors' one.
        torch.cuda.set_device(device)
    return device


def shard_paths(data: Path) -> list[str] | None:
    """The webdataset shards `data` names (a .tar, or a folder of shard-*.tar), else None."""
    if data.is_file() and data.suffix == paths.SHARD_SUFFIX:
        return [str(data)]
    if data.is_dir() and not (data / paths.MODELS).is_dir():
        shards = sorted(str(p) for p in data.glob(paths.SHARD_GLOB))
        return shards or None
    return None


def make_dataset(cfg: TrainConfig, sample_cfg: SampleConfig, n_regions: int):
    """(ObjectTable, dataset) for --data: scene-wise folders, or shards beside ../models."""
    data = existing_dataset(cfg.data)
    shards = shard_paths(data)
    if not shards:
        split_dir(data, cfg.split)  # the dataset and its split, before its models
    models_dir = (data.parent if data.is_file() or shards else data) / paths.MODELS
    table = ObjectTable.from_models(models_dir, cfg.objects, n_regions=n_regions)
    if shards:
        if cfg.val_scenes:
            raise SogtError("--val-scenes needs a scene-wise dataset (shards hold no scene to hold out)")
        return table, ShardDataset(shards, table, sample_cfg, seed=cfg.seed)
    return table, SceneDataset(data, cfg.split, table, sample_cfg, cfg.layout, seed=cfg.seed,
                               scenes=training_scenes(cfg))


def training_scenes(cfg: TrainConfig) -> list[int] | None:
    """The scene ids to train on: --scenes (default all) without the held-out --val-scenes."""
    if not cfg.val_scenes:
        return cfg.scenes
    split_path = split_dir(cfg.data, cfg.split)
    scene_dirs(split_path, cfg.val_scenes, "--val-scenes")  # each held-out scene is there
    found = [int(p.name) for p in list_scene_dirs(split_path)]
    shared = sorted(set(cfg.val_scenes) & set(cfg.scenes or ()))
    if shared:
        raise SogtError(f"--scenes and --val-scenes share scene {shared[0]}: a held-out scene is not trained on")
    kept = [s for s in (cfg.scenes or found) if s not in cfg.val_scenes]
    if not kept:
        raise SogtError("--val-scenes holds out every scene: nothing is left to train on")
    return kept


def save_checkpoint(path: Path, **state) -> None:
    """Write `path` atomically; the checkpoint it replaces stays beside it as PREVIOUS."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)
        if path.exists():
            try:
                keep_copy(path, path.with_name(PREVIOUS))
            except SogtError as exc:  # the new checkpoint matters more than the old one
                warnings.warn(f"{exc}; {PREVIOUS} is left as it was", SogtWarning, stacklevel=2)


def checkpoint_step(path: Path) -> int | None:
    """The step of the checkpoint at `path`, or None if there is none readable."""
    try:
        return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["step"])
    except Exception:
        return None


def set_lr(opt, sched, lr: float, total: int) -> None:
    """Point a restored optimiser and schedule at `lr` over `total` steps, from the step
    reached: a resumed run follows the --lr and --steps of the current call."""
    sched.base_lrs = [lr] * len(opt.param_groups)
    for group in opt.param_groups:
        group["initial_lr"] = lr
        group["lr"] = lr * lr_factor(sched.last_epoch, total)


def roll_back(out: Path, window_start: int, last: int | None) -> str:
    """After an alarm whose window of losses began at step `window_start` (that loss came
    from the weights after `window_start` steps), make CHECKPOINT weights from before it if
    PREVIOUS holds such; last: CHECKPOINT's step (None: none yet). Returns what the run folder
    now holds, for the error."""
    if last is None:
        return "no checkpoint was written before it"
    if last < window_start:
        return f"{CHECKPOINT} is from step {last}, before it"
    previous = checkpoint_step(out / PREVIOUS)  # read, not remembered: the file is what counts
    if previous is not None and previous < window_start:
        os.replace(out / PREVIOUS, out / CHECKPOINT)
        return f"{CHECKPOINT} is now step {previous}'s checkpoint, from before it"
    return f"no checkpoint kept is from before step {window_start}; start a new --out"


LATE_TERMS = ("q1", "q_def", "cl2d", "cl3d")  # loss terms that a run's first logged row may lack


def log_columns(log_path: Path, row: dict) -> list[str]:
    """log.csv's columns: an existing log's header (a resumed run appends under it, dropping
    what it lacks), else row's, with the terms that join later and grad_norm last."""
    if log_path.is_file() and log_path.stat().st_size > 0:
        with open(log_path, newline="") as f:
            return next(csv.reader(f))
    names = [k for k in row if k != "grad_norm"]
    return names + [k for k in LATE_TERMS if k not in row] + ["grad_norm"]


def trim_log(log_path: Path, step: int) -> None:
    """Drop log.csv's rows past `step`, the checkpoint a resumed run restarts from, so that the
    steps it logged after that checkpoint and before it was stopped are not logged twice."""
    if not log_path.is_file():
        return
    with open(log_path, newline="") as f:
        rows = list(csv.reader(f))
    kept = rows[:1] + [r for r in rows[1:] if r and int(r[0]) <= step]
    if len(kept) < len(rows):
        text = io.StringIO(newline="")
        csv.writer(text, lineterminator="\r\n").writerows(kept)
        write_bytes(log_path, text.getvalue().encode())


def train(cfg: TrainConfig, resume: bool = False, show_progress: bool = True, log_every: int = 10,
          held_out=None) -> dict:
    """Train; returns {"steps", "resumed_at" (the step a resumed run went on from, else None),
    "seconds" (this run's), "last": {term: value}, "checkpoint", "best",
    "stopped"}: the name of the signal (SIGINT, SIGTERM) that stopped the run at "steps" with a
    checkpoint there, else None (`stop`; one process only). A run
    folder that holds a checkpoint is continued only with resume=True, and by one process at a
    time. held_out: a function (net, obj_ids) -> overall scores of the cfg.val_scenes
    (`eval.predict.held_out_scores`), called at each checkpoint; best.pt keeps the best."""
    out = Path(cfg.out)
    fresh = not out.exists()
    try:
        with contextlib.ExitStack() as held:  # the run folder's lock, taken once the folder exists
            return _train(cfg, resume, show_progress, log_every, held, held_out)
    except BaseException:
        # A run that fails before its first checkpoint (bad data met in the first batches)
        # leaves nothing: not a folder that looks like a run.
        if fresh and out.is_dir() and not (out / CHECKPOINT).exists():
            shutil.rmtree(out, ignore_errors=True)
        raise


def _train(cfg: TrainConfig, resume: bool, show_progress: bool, log_every: int, held: contextlib.ExitStack,
           held_out=None) -> dict:
    cfg.check()
    rank, world, local_rank = _distributed()
    device = _device(cfg, local_rank)
    out = Path(cfg.out)
    ckpt_path = out / CHECKPOINT
    if ckpt_path.exists() and not resume:
        raise SogtError(f"{out} already holds a run; pass --resume to continue it or choose a new --out")
    state = read_checkpoint(ckpt_path, device) if ckpt_path.exists() else None
    if state is not None:
        cfg = replace(cfg, **{name: state["config"].get(name, before) for name, before in RUN_CHOICES.items()})
        cfg.check()
    torch.manual_seed(cfg.seed)
    proto = net_config(cfg, 1)
    sample_cfg = sample_config(cfg, proto)
    # The data and the weights are checked before the run folder is made.
    table, dataset = make_dataset(cfg, sample_cfg, proto.n_regions)
    net = SOPoseNet(net_config(cfg, len(table.obj_ids)), cfg.backbone_weights).to(device)
    # The checkpoints' plain fields as read_checkpoint will check them, before the first step.
    CHECKPOINT_HEAD.convert({"step": 0, "epoch": 0, "in_epoch": 0, "config": asdict(cfg),
                             "net_config": asdict(net.cfg), "obj_ids": table.obj_ids}, f"the checkpoints of {out}")
    saved_net = state["net_config"] if state is not None else None
    if saved_net is not None and saved_net != net.cfg and replace(
            saved_net, dense_head=net.cfg.dense_head, site_res=net.cfg.site_res) == net.cfg:
        # A resumed run keeps the network it was trained with: sigmoid heads from before linear
        # ones became the presets' default, and its δz res, which a new --steps could change.
        net = SOPoseNet(saved_net).to(device)
    if state is None and out.is_dir():  # a dataset, or another tool's folder, is not a run folder
        others = sorted(p.name for p in out.iterdir() if not p.name.startswith((".", EVENTS_PREFIX))
                        and p.name not in RUN_FILES)
        if others:
            raise SogtError(f"{out} is not empty ({', '.join(others[:3])}{', ...' if len(others) > 3 else ''}) and "
                            f"holds no sogt run: train into a new or empty --out")
    if rank == 0:
        ensure_writable_dir(out)
        held.enter_context(locks.hold(out / RUN_LOCK, f"another `sogt train` (pid {{pid}}) is running in {out}; "
                                                      f"wait for it to end, or stop it"))
    opt = ranger(net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt.inner, lambda s: lr_factor(s, cfg.steps))
    weights = loss_weights(cfg)
    points = torch.as_tensor(table.points * 1e-3, dtype=torch.float32, device=device)
    amp = device.type == "cuda" if cfg.amp is None else cfg.amp
    scaler = torch.amp.GradScaler(device.type, enabled=amp)

    step, epoch, start_in_epoch, shuffled, epoch_start = 0, 0, 0, None, 0
    if state is not None:
        if state["config"].get("preset") != cfg.preset or state["config"].get("use_q") != cfg.use_q:
            raise SogtError(f"{ckpt_path} was trained with another preset or --no-q; use a new --out")
        try:
            net.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            sched.load_state_dict(state["scheduler"])
            if state.get("scaler"):  # empty when saved without AMP; absent before 2026-12-16
                scaler.load_state_dict(state["scaler"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise SogtError(f"{ckpt_path} does not fit this run (other objects or settings?): "
                            f"{str(exc).splitlines()[0][:160]}") from None
        step, epoch, start_in_epoch = state["step"], state["epoch"], state["in_epoch"]
        # Absent before 2026-12-24, in runs without a ramp, where it decides nothing.
        epoch_start = step if state.get("epoch_start") is None else int(state["epoch_start"])
        # Rank 0's buffer (the one saved; checkpoints before 2026-12-16 lack it); the other
        # ranks start theirs afresh at the same position.
        shuffled = state.get("shuffle") if rank == 0 else None
        set_lr(opt, sched, cfg.lr, cfg.steps)
    guard = DivergenceGuard.from_state(state["guard"]) if state is not None and "guard" in state else DivergenceGuard()
    saved_step = state["step"] if state else None
    best = state.get("best") if state else None  # {"step", BEST_KEY, "median_re_deg"} of the best held-out score
    # Training seconds summed over the sittings up to the checkpoint resumed from (the work a
    # stopped sitting did after its last checkpoint is redone, and counted once).
    seconds_before = float(state.get("seconds", 0.0)) if state else 0.0  # absent before 2026-12-17
    ddp = net
    if world > 1:
        ddp = torch.nn.parallel.DistributedDataParallel(net, device_ids=[local_rank] if device.type == "cuda" else None)

    if rank == 0:
        write_json(out / CONFIG, {**asdict(cfg), "net_config": asdict(net.cfg), "obj_ids": table.obj_ids})
    log_path = out / LOG
    if rank == 0 and state is not None:
        trim_log(log_path, step)
    log_file = open(log_path, "a", newline="") if rank == 0 else None
    events = EventLog(out, step + 1 if state is not None else None) if rank == 0 else None
    writer = None
    bar = progress(cfg.steps, "train", show_progress and rank == 0, unit="step", initial=step)
    t0, step0, last, stopped = time.perf_counter(), step, {}, None

    def checkpoint() -> None:
        save_checkpoint(ckpt_path, model=net.state_dict(), optimizer=opt.state_dict(),
                        scheduler=sched.state_dict(), scaler=scaler.state_dict(), shuffle=buffer.state(),
                        guard=guard.state(), seconds=seconds_before + time.perf_counter() - t0,
                        step=step, epoch=epoch, in_epoch=consumed[0], epoch_start=epoch_start,
                        config=asdict(cfg), net_config=asdict(net.cfg), obj_ids=table.obj_ids,
                        best=best)

    # Under DDP every rank would have to stop at the same step: torchrun's own handling stays.
    stop = held.enter_context(stop_requests(world == 1))
    workers = LoaderWorkers()
    try:
        while step < cfg.steps and stopped is None:
            if start_in_epoch == 0:
                epoch_start = step
            dataset.cfg = replace(sample_cfg, augment=ramped_strength(cfg.augment, cfg.augment_ramp, epoch_start))
            dataset.set_epoch(epoch)
            consumed = [start_in_epoch]
            # A loader is made anew each epoch, so its workers get this epoch's dataset.cfg.
            if isinstance(dataset, SceneDataset):
                sampler = EpochSampler(len(dataset), cfg.seed, rank, world)
                sampler.set(epoch, start_in_epoch)
                loader = torch.utils.data.DataLoader(dataset, batch_size=None, sampler=sampler,
                                                     num_workers=cfg.workers, collate_fn=_as_is,
                                                     worker_init_fn=workers.init_worker)
            else:  # shards stream in a fixed order for a given world size and worker count
                loader = itertools.islice(torch.utils.data.DataLoader(dataset, batch_size=None, num_workers=cfg.workers,
                                                                      collate_fn=_as_is, worker_init_fn=workers.init_worker),
                                          start_in_epoch, None)
            if shuffled is not None:  # resuming: the buffer as the checkpoint left it
                buffer, shuffled = ShuffleBuffer.from_state(cfg.batch, shuffled), None
            else:
                buffer = ShuffleBuffer(cfg.batch, np.random.default_rng([cfg.seed, epoch, start_in_epoch, rank]))
            steps_before = step
            for samples in buffer.batches(image_stream(loader, consumed)):
                batch = collate(samples)
                batch = to_device(batch, device)
                if cfg.augment:  # what the workers drew, applied on the device
                    batch = augment_batch(batch)
                with torch.autocast(device.type, dtype=torch.float16, enabled=amp):
                    outputs = ddp(batch["rgb"], batch["obj_index"], crop_coords(batch))
                outputs = {k: v.float() for k, v in outputs.items()}
                loss, terms = total_loss(outputs, batch, points, weights, step / cfg.steps, net.cfg.site_res)
                watched = loss.detach().clone()
                if world > 1:  # every rank sees the same value, so all stop together
                    torch.distributed.all_reduce(watched)
                    watched /= world
                if not torch.isfinite(watched):
                    raise SogtError(f"the loss became {watched.item()} at step {step + 1}; lower --lr")
                opt.zero_grad()
                scaler.scale(loss).backward()
                scaler.unscale_(opt)  # the clip sees true gradients under AMP too
                grad_norm = torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.clip_grad or math.inf)
                scaler.step(opt)
                scaler.update()
                sched.step()
                step += 1
                last = {"loss": watched.item(), **terms}  # under DDP: the mean over the ranks
                ratio = guard.update(last["loss"])
                if ratio is not None:
                    kept = roll_back(out, step - guard.window, saved_step) if rank == 0 else "rank 0 keeps the checkpoints"
                    raise SogtError(f"the loss ran away at step {step}: its median over the last {guard.window} "
                                    f"steps is {guard.median():.3g}, {ratio:.1f}x its lowest ({guard.lowest:.3g}); "
                                    f"{kept}; lower --lr and --resume")
                if log_file is not None and (step % log_every == 0 or step == cfg.steps):
                    row = {"step": step, "epoch": epoch, "lr": sched.get_last_lr()[0], "augment": dataset.cfg.augment,
                           "seconds": round(seconds_before + time.perf_counter() - t0, 2), **last,
                           "grad_norm": float(grad_norm)}
                    if writer is None:
                        writer = csv.DictWriter(log_file, fieldnames=log_columns(log_path, row),
                                                extrasaction="ignore", restval="")
                        if log_path.stat().st_size == 0:
                            writer.writeheader()
                    writer.writerow(row)
                    log_file.flush()
                    events.add(row)
                bar.update(1)
                bar.set_postfix(loss=f"{last['loss']:.3f}", samples_s=f"{(step - step0) * cfg.batch / (time.perf_counter() - t0):.1f}", refresh=False)
                if rank == 0 and (step % cfg.checkpoint_every == 0 or step == cfg.steps):
                    try:
                        scores = held_out(net, table.obj_ids) if held_out is not None else None
                    except BaseException:  # the steps since the last checkpoint are not lost with it
                        checkpoint()
                        raise
                    improved = scores is not None and better(scores, best)
                    if scores is not None:
                        events.add({"step": step, **{f"val_{k}": v for k, v in scores.items()}})
                        bar.set_postfix(loss=f"{last['loss']:.3f}", val_add=f"{100 * scores[BEST_KEY]:.1f}%",
                                        val_rot=f"{scores['median_re_deg']:.1f}°", refresh=False)
                    if improved:
                        best = {"step": step, BEST_KEY: scores[BEST_KEY], "median_re_deg": scores["median_re_deg"]}
                    checkpoint()
                    if improved:
                        keep_copy(ckpt_path, out / BEST)
                    saved_step = step
                if step >= cfg.steps:
                    break
                if stop.signal is not None:  # one process only (stop_requests above)
                    if saved_step != step:
                        checkpoint()
                        saved_step = step
                    stopped = stop.signal.name
                    break
            if stopped is not None:
                break
            if step == steps_before and step < cfg.steps and start_in_epoch == 0:
                raise SogtError(f"an epoch of {cfg.data} gave no batch of {cfg.batch} instances; lower --batch")
            epoch, start_in_epoch = epoch + 1, 0
    finally:
        workers.release()
        bar.close()
        if log_file is not None:
            log_file.close()
        if events is not None:
            events.close()
    return {"steps": step, "resumed_at": step0 if state is not None else None, "seconds": time.perf_counter() - t0,
            "last": last, "checkpoint": str(ckpt_path),
            "best": best, "stopped": stopped}


TENSOR_KEYS = ("model", "optimizer", "scheduler")  # beside CheckpointHead's plain fields


class CheckpointHead(OpenRecord):
    """The plain part of a checkpoint (beside its tensors), as `train` writes it."""

    step: Count
    epoch: Count
    in_epoch: Count
    config: dict[str, Any]
    net_config: NetConfig
    obj_ids: Annotated[list[Id], msgspec.Meta(min_length=1)]
    epoch_start: Count | None = None  # the step at which the epoch began (absent before 2026-12-24)


CHECKPOINT_HEAD = Schema("checkpoint", CheckpointHead)


def read_checkpoint(path: str | Path, device="cpu") -> dict:
    """A `sogt train` checkpoint, loaded with torch's weights_only unpickler (tensors and
    plain containers only: a crafted file cannot run code); SogtError if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise SogtError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise SogtError(f"cannot read checkpoint {path} (only tensors and plain data are loaded): {first}") from None
    if not isinstance(state, dict) or any(k not in state for k in TENSOR_KEYS):
        raise SogtError(f"{path} is not a `sogt train` checkpoint")
    head = CHECKPOINT_HEAD.convert({k: state[k] for k in CheckpointHead.__struct_fields__ if k in state}, str(path))
    return {**state, "net_config": head.net_config, "obj_ids": head.obj_ids}


def load_network(checkpoint: str | Path, device="cpu") -> tuple[SOPoseNet, dict]:
    """The network of a checkpoint, in eval mode, and the checkpoint's dict."""
    state = read_checkpoint(checkpoint, device)
    try:
        net = SOPoseNet(state["net_config"])
        net.load_state_dict(state["model"])
    except (TypeError, RuntimeError, KeyError) as exc:
        raise SogtError(f"{checkpoint} does not fit this network: {str(exc).splitlines()[0][:160]}") from None
    return net.eval().to(device), state

