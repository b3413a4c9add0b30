"""Print the ablation table (docs/ablation.md) from the runs of benchmarks/ablation.sh: for each
arm, the mean ± sample standard deviation over its seeds.

Besides the issue's recalls it prints the AUCs and the median rotation and translation
errors, which still order the runs when a short CPU training leaves the recalls at 0.

Run: python3 benchmarks/ablation_table.py OUT_DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sogt.bop.scenewise import SceneReader  # noqa: E402
from sogt.eval.metrics import rotation_error_deg, translation_error_mm  # noqa: E402
from sogt.eval.results import read_results  # noqa: E402

RUNS = [("full", "SO-Pose (full)"), ("ours_s", "Ours(S): no L_cl"), ("no_q", "single layer (--no-q)")]


def median_errors(run: Path, data: Path):
    """Median rotation (deg) and translation (mm) errors, estimates matched by (scene, im, obj)
    to the GT instance nearest in translation."""
    re, te = [], []
    scenes: dict = {}
    for e in read_results(run / "results_train_pbr.csv"):
        if e.scene_id not in scenes:
            scenes[e.scene_id] = SceneReader(data / "train_pbr" / f"{e.scene_id:06d}")
        gts = [i for i in scenes[e.scene_id].frame(e.im_id).instances if i.obj_id == e.obj_id]
        g = min(gts, key=lambda i: translation_error_mm(e.t, i.t))
        re.append(rotation_error_deg(e.R, g.R))
        te.append(translation_error_mm(e.t, g.t))
    return float(np.median(re)), float(np.median(te))


COLUMNS = [("ADD(-S)_0.02d", "ADD(-S) 0.02d"), ("ADD(-S)_0.05d", "0.05d"), ("ADD(-S)_0.1d", "0.1d"),
           ("2deg2cm", "2°2cm"), ("AUC_ADD-S", "AUC ADD-S"), ("AUC_ADD(-S)", "AUC ADD(-S)"), ("AR", "AR")]


def arm_rows(arm: Path, data: Path) -> list[list[float]]:
    """One row per finished seed run in arm/seed*/: the COLUMNS in percent, then the median
    rotation (deg) and translation (mm) errors."""
    rows = []
    for run in sorted(arm.glob("seed*")):
        if (run / "scores.json").exists():
            s = json.loads((run / "scores.json").read_text())["overall"]
            rows.append([100 * s[key] for key, _ in COLUMNS] + list(median_errors(run, data)))
    return rows


def main():
    out = Path(sys.argv[1])
    heads = [label for _, label in COLUMNS] + ["median R err (°)", "median t err (mm)"]
    print("| run | seeds | " + " | ".join(heads) + " |")
    print("|---|---|" + "---|" * len(heads))
    for name, label in RUNS:
        rows = np.array(arm_rows(out / name, out / "data"))
        if not len(rows):
            continue
        cells = [f"{m:.1f} ± {sd:.1f}" for m, sd in zip(rows.mean(0), rows.std(0, ddof=1) if len(rows) > 1
                                                          else np.zeros(rows.shape[1]))]
        print(f"| {label} | {len(rows)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
