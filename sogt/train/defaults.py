"""What `sogt train` uses when an option is not given, per preset (no torch here: the CLI's
help reads it)."""

from __future__ import annotations

from dataclasses import dataclass

LOSS_MASKS = ("visible", "full")  # which mask weighs the xyz and region losses
DEFAULT_LOSS_MASK = "full"  # SO-Pose's; level with "visible" on the duck set (docs/training.md)
# How the loss mask loses its silhouette: "image", one pixel of the image before the crop, in
# every sample (SO-Pose's binary_erosion of the full mask); "output", one pixel of the output
# grid in half the samples (sogt's first choice). SO-Pose's, since level or better on the duck
# set (docs/training.md), as is its L1 for the mask term.
EROSIONS = ("image", "output")
DEFAULT_EROSION = "image"
MASK_LOSSES = ("l1", "bce")  # the visible-mask term: SO-Pose's LMO L1 of the raw output, or BCE of logits
DEFAULT_MASK_LOSS = "l1"


@dataclass(frozen=True)
class PresetDefaults:
    """What a preset trains with when --lr, --batch or --augment is not given. lr_long: the lr
    of runs longer than long_run steps (None: lr at any length); augment_full_at: the run
    length (steps) from which the augmentation is at full strength; shorter runs get
    steps / augment_full_at of it (0: full strength at any length); jitter_floor: the least
    strength of DZI's jitter when neither --augment nor --jitter is given; site_out_res_from:
    the run length from which SITE's δz takes SO-Pose's r = out_res / crop (shorter runs, and
    every run at 0, keep site.SITE_RES)."""

    lr: float
    batch: int
    augment_full_at: int = 0
    lr_long: float | None = None
    long_run: int = 0
    jitter_floor: float = 0.0
    site_out_res_from: int = 0

    def site_at_out_res(self, steps: int) -> bool:
        """Whether a run of `steps` steps takes δz at out_res by default."""
        return 0 < self.site_out_res_from <= steps

    def lr_for(self, steps: int) -> float:
        """The default lr of a run of `steps` steps."""
        return self.lr_long if self.lr_long is not None and steps > self.long_run else self.lr


# full: the reference's (ImageNet weights, batch 24, lr 1e-4, GDR-Net's augmentation).
# cpu-mini trains from random weights on a CPU, where short runs are the rule: at 1,500 steps
# on the duck set, full augmentation left a 76° median rotation error, none 14°. Runs longer
# than 1,500 steps take 2e-3: at 5,000 steps on two duck renders it gave 55.3% and 55.1%
# ADD(-S) 0.1d, 3e-3 55.1% and 49.5%, 1e-2 48.0% and 39.5%; gate 3 diverged at 1e-2 past
# about 7,300 steps, where 3e-3 held (docs/training.md).
# Its DZI jitter covers at least `sogt eval`'s box noise (BOX_NOISE 0.1 of DZI's 0.25) at any
# length: a network that never saw an off-centre box misreads a detector's (docs/training.md).
# Its δz at SO-Pose's out_res (24) scales the z target by 64 / 24: at 5,000 steps on the duck set
# that gave 51.5% ADD(-S) 0.1d against 43.4% at 64, while at 1,500 steps it cost 6° of rotation
# and CI's 300-step overfit learnt no rotation with it (docs/training.md).
TRAIN_DEFAULTS = {"full": PresetDefaults(lr=1e-4, batch=24),
                  "cpu-mini": PresetDefaults(lr=1e-2, batch=16, augment_full_at=40000, lr_long=2e-3, long_run=1500,
                                             jitter_floor=0.4, site_out_res_from=5000)}


def augment_strength(preset: str, steps: int) -> float:
    """The default augmentation strength (0..1) of a run of `steps` steps."""
    full_at = TRAIN_DEFAULTS[preset].augment_full_at
    return 1.0 if full_at <= 0 else min(1.0, steps / full_at)


def ramped_strength(strength: float, ramp: int, step: int) -> float:
    """The augmentation strength of an epoch that starts at `step`, under `--augment-ramp
    ramp`: rising linearly from 0 at step 0 to `strength` at step `ramp` (0: `strength`
    from the first step)."""
    return float(strength) if ramp <= 0 else float(strength) * min(1.0, step / ramp)


def jitter_strength(preset: str, steps: int) -> float:
    """The default strength (0..1) of DZI's jitter of a run of `steps` steps."""
    return max(augment_strength(preset, steps), TRAIN_DEFAULTS[preset].jitter_floor)


