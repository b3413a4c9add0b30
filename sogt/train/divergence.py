"""A guard against a run whose loss has run away while staying finite.

Gate 3's run at lr 1e-2 diverged at step ~7,300 of 20,000: the total loss went from ~4 to
30-300 and never came back, and nothing stopped it. The guard compares the median loss of the
last `window` steps with the lowest such median seen so far. In gate 3's healthy runs (6,000 to
11,000 steps, L_cl joining at 20%) that ratio stayed below 1.35; the divergence passed 3 within
60 steps of its onset. A median ignores single-batch spikes.
"""

from __future__ import annotations

import math
from collections import deque

WINDOW = 100  # steps
FACTOR = 3.0


class DivergenceGuard:
    """Feed it every step's loss; `update` returns the ratio (median of the last `window`
    losses / lowest earlier such median) once it exceeds `factor`, else None. `state()` is
    plain data for a checkpoint, so a resumed run keeps its reference level."""

    def __init__(self, window: int = WINDOW, factor: float = FACTOR,
                 recent: list[float] | None = None, lowest: float = math.inf):
        self.window, self.factor = window, factor
        self.recent = deque(recent or [], maxlen=window)
        self.lowest = lowest

    def update(self, loss: float) -> float | None:
        self.recent.append(loss)
        if len(self.recent) < self.window:
            return None
        median = self.median()
        if median > self.factor * self.lowest and self.lowest > 0:
            return median / self.lowest
        self.lowest = min(self.lowest, median)
        return None

    def median(self) -> float:
        """The median of the recent losses."""
        ordered = sorted(self.recent)
        return 0.5 * (ordered[(len(ordered) - 1) // 2] + ordered[len(ordered) // 2])

    def state(self) -> dict:
        return {"window": self.window, "factor": self.factor, "recent": list(self.recent), "lowest": self.lowest}

    @classmethod
    def from_state(cls, state: dict) -> "DivergenceGuard":
        return cls(int(state["window"]), float(state["factor"]), [float(x) for x in state["recent"]],
                   float(state["lowest"]))
