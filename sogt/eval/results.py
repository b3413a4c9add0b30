"""BOP results CSV: `scene_id,im_id,obj_id,score,R,t,time`, R row-wise (9 values, spaces),
t in mm (3 values), time in seconds (-1 when unknown)."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SogtError
from ..fileio import read_text, write_bytes

COLUMNS = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass
class Estimate:
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


def write_results(path: str | Path, estimates: list[Estimate]) -> None:
    """Write a BOP results CSV atomically."""
    buf = io.StringIO()
    buf.write(",".join(COLUMNS) + "\n")
    for e in estimates:
        R = " ".join(f"{x:.8f}" for x in np.asarray(e.R, float).ravel())
        t = " ".join(f"{x:.6f}" for x in np.asarray(e.t, float).ravel())
        buf.write(f"{e.scene_id},{e.im_id},{e.obj_id},{e.score:.6f},{R},{t},{e.time:.6f}\n")
    write_bytes(path, buf.getvalue().encode())


def read_results(path: str | Path) -> list[Estimate]:
    """Read a BOP results CSV; a malformed line raises SogtError naming it."""
    path = Path(path)
    text = read_text(path, "results file")
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise SogtError(f"{path} is not a CSV file ({exc})") from None
    if not rows or [c.strip() for c in rows[0]] != COLUMNS:
        raise SogtError(f"{path} is not a BOP results CSV (header must be {','.join(COLUMNS)})")
    out = []
    for n, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            R = np.array(row[4].split(), float).reshape(3, 3)
            t = np.array(row[5].split(), float).reshape(3)
            e = Estimate(int(row[0]), int(row[1]), int(row[2]), float(row[3]), R, t,
                         float(row[6]) if len(row) > 6 else -1.0)
        except (ValueError, IndexError):
            raise SogtError(f"{path}:{n}: malformed results line") from None
        if not (np.isfinite(R).all() and np.isfinite(t).all() and np.isfinite(e.score) and np.isfinite(e.time)):
            raise SogtError(f"{path}:{n}: R, t, score and time must be finite numbers")
        if min(e.scene_id, e.im_id, e.obj_id) < 0:
            raise SogtError(f"{path}:{n}: scene_id, im_id and obj_id must be >= 0")
        out.append(e)
    return out
