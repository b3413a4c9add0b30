"""TensorBoard event files beside log.csv: the rows log.csv gets, for `tensorboard --logdir RUN`
(what GDR-Net's and GDRNPP's users open). Written by torch's SummaryWriter."""

from __future__ import annotations

import math
import numbers
import warnings
from pathlib import Path

from ..errors import SogtWarning

EVENTS_PREFIX = "events.out.tfevents."  # TensorBoard's file names
# log.csv columns that are not scalars over the steps.
NOT_SCALARS = ("step", "epoch", "seconds")
OPTIM_SCALARS = ("lr", "grad_norm", "augment")  # log.csv columns that are not loss terms


class EventLog:
    """The run's TensorBoard events. purge_step: the first step a resumed run will log (its
    checkpoint's + 1); TensorBoard then drops what an earlier run logged from there on, as
    trim_log does for log.csv. Without the tensorboard package, one warning and no events."""

    def __init__(self, out: Path, purge_step: int | None = None):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            warnings.warn("no TensorBoard events in the run folder: pip install tensorboard (in 'sogt[train]')",
                          SogtWarning, stacklevel=2)
            self.writer = None
            return
        self.writer = SummaryWriter(log_dir=str(out), purge_step=purge_step)

    @staticmethod
    def tag(name: str) -> str:
        """loss/TERM for the loss and its terms, optim/lr, optim/grad_norm and optim/augment
        (the epoch's augmentation strength), val/KEY for the held-out scores (row keys val_KEY)."""
        if name.startswith("val_"):
            return f"val/{name[4:]}"
        return f"optim/{name}" if name in OPTIM_SCALARS else f"loss/{name}"

    def add(self, row: dict) -> None:
        """One log.csv row: every number in it but NOT_SCALARS, at row["step"]."""
        if self.writer is None:
            return
        for name, value in row.items():
            if name not in NOT_SCALARS and isinstance(value, numbers.Real) and math.isfinite(value):
                self.writer.add_scalar(self.tag(name), float(value), row["step"])
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
