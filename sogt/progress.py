"""Progress bars for long jobs: images/s and ETA on stderr."""

from __future__ import annotations

import sys

from tqdm import tqdm


def progress(total: int, desc: str, enabled: bool = True, unit: str = "img"):
    """A tqdm bar counting `unit`s, showing rate and ETA; silent when not enabled."""
    return tqdm(
        total=total, desc=desc, unit=unit, disable=not enabled, file=sys.stderr,
        dynamic_ncols=True, smoothing=0.1,
    )
