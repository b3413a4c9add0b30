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
from ..schema import Finite, Id, Record, Schema, numbers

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
    for n, e in enumerate(estimates, start=2):
        RESULT_ROW.convert({"scene_id": int(e.scene_id), "im_id": int(e.im_id), "obj_id": int(e.obj_id),
                            "score": float(e.score), "R": np.asarray(e.R, float).ravel().tolist(),
                            "t": np.asarray(e.t, float).ravel().tolist(), "time": float(e.time)},
                           f"line {n} of {path} to write")
        R = " ".join(f"{x:.8f}" for x in np.asarray(e.R, float).ravel())
        t = " ".join(f"{x:.6f}" for x in np.asarray(e.t, float).ravel())
        # the score in full (as bop_toolkit writes it): BOP matches estimates in score order
        buf.write(f"{e.scene_id},{e.im_id},{e.obj_id},{float(e.score)!r},{R},{t},{e.time:.6f}\n")
    write_bytes(path, buf.getvalue().encode())


class ResultRow(Record):
    """One line of a BOP results CSV, declared: ids >= 0, every number finite."""

    scene_id: Id
    im_id: Id
    obj_id: Id
    score: Finite
    R: numbers(9)
    t: numbers(3)
    time: Finite = -1.0


RESULT_ROW = Schema("results line", ResultRow)


def _row_values(row: list[str]) -> dict:
    """The fields of a CSV row, converted as bop_toolkit's load_bop_results converts them
    (int, float, whitespace-separated floats), so sogt accepts what the official scorer does."""
    values = {"scene_id": int(row[0]), "im_id": int(row[1]), "obj_id": int(row[2]), "score": float(row[3]),
              "R": [float(x) for x in row[4].split()], "t": [float(x) for x in row[5].split()]}
    if len(row) > len(COLUMNS):
        raise ValueError("more columns than BOP's")
    if len(row) > 6:
        values["time"] = float(row[6])
    return values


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
            values = _row_values(row)
        except (ValueError, IndexError, OverflowError):
            raise SogtError(f"{path}:{n}: malformed results line") from None
        r = RESULT_ROW.convert(values, f"{path}:{n}")
        out.append(Estimate(r.scene_id, r.im_id, r.obj_id, r.score, np.array(r.R).reshape(3, 3), np.array(r.t), r.time))
    return out
