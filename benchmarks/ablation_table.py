"""The ablation table of docs/ablation.md, built from one record per finished run.

A run of benchmarks/ablation.sh takes 75–100 minutes of two CPU cores, and a machine here
lasts one sitting, so the nine runs span sittings. Each finished run is therefore recorded in
the repository (docs/ablation/runs/ARM-seedS.json: its scores, median errors, training
settings, commits, wall time, machine, package versions and the digests of the data it was
trained and scored on), and the table is made from those records. Runs of different labels are
never averaged. A render's GT (masks, depth, coordinates, Q, the JSON files) did not change
with the instruction set where measured, but its path-traced RGB does (docs/cluster.md), so a
record keeps a digest of the GT and one of the RGB, and the table refuses records whose GT
digests differ.

Run: python3 benchmarks/ablation_table.py check OUT             (ablation.sh: after the render)
     python3 benchmarks/ablation_table.py commit                 (ablation.sh: at each training sitting)
     python3 benchmarks/ablation_table.py recorded ARM SEED     (exit 0 if that run is recorded)
     python3 benchmarks/ablation_table.py record OUT ARM SEED   (ablation.sh: after each run)
     python3 benchmarks/ablation_table.py code                   (what sogt/ changed between the records' commits)
     python3 benchmarks/ablation_table.py compare ARM ARM        (the gap between two arms on each measure, Welch's t)
     python3 benchmarks/ablation_table.py                        (the table, mean ± sample std)
"""

from __future__ import annotations

import csv
import datetime
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sogt.bop.scenewise import SceneReader  # noqa: E402
from sogt.eval.metrics import rotation_error_deg, translation_error_mm  # noqa: E402
from sogt.eval.results import read_results  # noqa: E402
from sogt.fileio import write_json  # noqa: E402

RECORDS = Path(os.environ.get("ABLATION_RECORDS", ROOT / "docs" / "ablation" / "runs")).resolve()
ARMS = [("full", "SO-Pose (full)"), ("ours_s", "Ours(S): no L_cl"), ("no_q", "single layer (--no-q)")]

COLUMNS = [("ADD(-S)_0.02d", "ADD(-S) 0.02d"), ("ADD(-S)_0.05d", "0.05d"), ("ADD(-S)_0.1d", "0.1d"),
           ("2deg2cm", "2°2cm"), ("AUC_ADD-S", "AUC ADD-S"), ("AUC_ADD(-S)", "AUC ADD(-S)"), ("AR", "AR")]


def record_path(arm: str, seed: int) -> Path:
    return RECORDS / f"{arm}-seed{seed}.json"


def data_digests(data: Path) -> dict[str, str]:
    """sha256 over the files under `data` (relative path and bytes, in sorted order): `sha256`
    over all of them, `gt_sha256` over all but the images in `rgb/` folders, `rgb_sha256` over
    those images."""
    shas = {key: hashlib.sha256() for key in ("sha256", "gt_sha256", "rgb_sha256")}
    for path in sorted(p for p in data.rglob("*") if p.is_file()):
        name = str(path.relative_to(data)).encode() + b"\0"
        part = shas["rgb_sha256" if path.parent.name == "rgb" else "gt_sha256"]
        for sha in (shas["sha256"], part):
            sha.update(name)
        with open(path, "rb") as f:
            while chunk := f.read(1 << 20):
                shas["sha256"].update(chunk)
                part.update(chunk)
    return {key: sha.hexdigest() for key, sha in shas.items()}


def median_errors(run: Path, data: Path) -> tuple[float, float]:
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


def read_log(run: Path) -> list[dict]:
    with open(run / "log.csv", newline="") as f:
        return list(csv.DictReader(f))


def loss_by_fifth(log: list[dict]) -> list[float]:
    """The mean total loss over each fifth of a run's log.csv rows (fewer parts for fewer rows)."""
    losses = [float(row["loss"]) for row in log]
    return [round(float(np.mean(part)), 4) for part in np.array_split(losses, min(5, len(losses)))]


def train_seconds(run: Path, log: list[dict]) -> float | None:
    """The run's training seconds: log.csv's last `seconds` (summed over sittings by the trainer,
    since 2026-12-17), else the sum of ablation.sh's RUN/train_seconds, one line per sitting that
    finished (a sitting killed mid-run is missing there)."""
    if log and log[-1].get("seconds"):
        return float(log[-1]["seconds"])
    wall = run / "train_seconds"
    return sum(float(s) for s in wall.read_text().split()) if wall.exists() else None


# What decides a run's bytes besides sogt's own code: the renderer and denoiser (RGB), the
# physics (the poses), the image and EXR encoders, the trainer's kernels and the arrays' maths.
PACKAGES = ["mitsuba", "drjit", "pyoidn", "pybullet", "imageio", "OpenEXR", "webdataset", "torch", "torchvision",
            "numpy", "scipy", "trimesh"]


def versions() -> dict[str, str]:
    """The installed versions of PACKAGES and of Python."""
    found = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            found[name] = "absent"
    return found


def _git(*args: str) -> str | None:
    """git's output, or None where git fails (a commit missing from a shallow or older clone)."""
    done = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
    return done.stdout.rstrip() if done.returncode == 0 else None


def _commit() -> str:
    """HEAD, with `+changes` when sogt/ or benchmarks/ differ from it."""
    return (_git("rev-parse", "HEAD") or "unknown") + ("+changes" if _git("status", "--porcelain", "--", "sogt", "benchmarks") else "")


def _gpu() -> str:
    import torch  # only here: the other commands need no trainer

    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"


def _cpu() -> str:
    """The CPU's model name and whether it has AVX-512: drjit's LLVM backend compiles a render
    for the CPU's instruction set, which decides the RGB bytes."""
    try:
        info = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    name = next((line.split(":", 1)[1].strip() for line in info if line.startswith("model name")), platform.machine())
    flags = next((line.split(":", 1)[1].split() for line in info if line.startswith("flags")), [])
    simd = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
    return f"{name}, {simd}"


# The full arm's three records (AMD EPYC, 2026-12-16/17) predate the GT digest and carry only
# the digest of every file. Their render's GT is taken to be the one the Xeon's render of the
# same command has: the code that renders did not change between, and on the Xeon the GT did
# not change with the instruction set (tests/jobs/test_render.py). An AVX-512 EPYC's render
# (2026-12-21) has the Xeon's bytes, RGB included, so it does not test this: only `check` on a
# render with this whole digest confirms or refutes it.
GT_OF_WHOLE = {"171aae3084637e3fdcb6cf8b70eb466750425979b6e02d69b142cc5f3ada4991":
               "7eb8e6a2916cac171405be22579e08cb5af5addde4d866912616e177fe7be73b"}


def gt_digest(data: dict) -> str | None:
    """The GT sha256 of a record's `data` entry (or of `data_digests`), None where unknown."""
    return data.get("gt_sha256") or GT_OF_WHOLE.get(data["sha256"])


def check(out: Path) -> dict[str, str]:
    """Digest OUT/data (kept in OUT/data.digests.json) and refuse it, exit 2, when the records
    already made come from a render with other GT; returns the digests."""
    digest_file = out / "data.digests.json"
    if not digest_file.exists():
        write_json(digest_file, data_digests(out / "data"))
    digests = json.loads(digest_file.read_text())
    assumed = GT_OF_WHOLE.get(digests["sha256"])
    if assumed and assumed != digests["gt_sha256"]:
        print(f"ablation: {out / 'data'} is the full arm's render, whose GT was taken to be {assumed[:12]}, "
              f"but its GT digest is {digests['gt_sha256'][:12]}: GT_OF_WHOLE in {Path(__file__).name} is wrong, "
              "and the full arm's records are not comparable with the others", file=sys.stderr)
        raise SystemExit(2)
    if assumed:
        print(f"ablation: confirmed: the full arm's render {digests['sha256'][:12]} has GT {assumed[:12]}", file=sys.stderr)
    theirs = [(r["data"]["sha256"], gt_digest(r["data"])) for r in read_records()]
    others = sorted({gt[:12] if gt else f"unknown, all files {whole[:12]}"
                     for whole, gt in theirs if gt != digests["gt_sha256"]})
    if others:
        print(f"ablation: {out / 'data'} (GT sha256 {digests['gt_sha256'][:12]}) is not the render the records in "
              f"{RECORDS} were made on (GT {', '.join(others)}); "
              "render with the same settings and seed, or start a new table", file=sys.stderr)
        raise SystemExit(2)
    return digests


# Where a run read and wrote, and how often it checkpointed: not its set-up.
RUN_PLACES = ("data", "out", "checkpoint_every")
# What the arms and seeds vary: the rest of the training config must be the same across a table.
VARIED = ("seed", "use_q", "use_cl")


def setup(train: dict) -> dict:
    """A record's training config without what the arms and seeds vary."""
    kept = {k: v for k, v in train.items() if k not in VARIED}
    if isinstance(kept.get("net_config"), dict):
        kept["net_config"] = {k: v for k, v in kept["net_config"].items() if k != "use_q"}
    return kept


def record(out: Path, arm: str, seed: int) -> Path:
    """Write the record of the finished run OUT/ARM/seedSEED; returns its path."""
    run, data = out / arm / f"seed{seed}", out / "data"
    digests = check(out)
    config = json.loads((run / "config.json").read_text())
    scores = json.loads((run / "scores.json").read_text())
    log = read_log(run)
    rotation, translation = median_errors(run, data)
    # ablation.sh notes the commit each training sitting started at
    sittings = run / "commits"
    trained_at = sittings.read_text().split() if sittings.exists() else None
    cpu = _cpu()
    path = record_path(arm, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, {
        "arm": arm, "seed": seed,
        "overall": scores["overall"],
        "median_rotation_deg": rotation, "median_translation_mm": translation,
        "loss_by_fifth": loss_by_fifth(log),
        "train": {k: v for k, v in config.items() if k not in RUN_PLACES},
        "train_seconds": train_seconds(run, log),
        "data": {**digests, "render": json.loads((data / "sogt_render.json").read_text())["n"]},
        "code": _commit(),
        **({"trained_at": trained_at} if trained_at else {}),
        "cpu": cpu,
        "machine": f"{cpu}, {os.cpu_count()} cores, torch threads {os.environ.get('OMP_NUM_THREADS', 'default')}, "
                   f"{_gpu()}",
        "versions": versions(),
        "date": datetime.date.today().isoformat(),
    })
    return path


def read_records() -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(RECORDS.glob("*.json"))]


def measures() -> list[tuple]:
    """(name, value of a record) for each column of the table, recalls in percent."""
    return [(k.replace("_", " ").replace("2deg2cm", "2°2cm"), lambda r, k=k: 100 * r["overall"][k]) for k, _ in COLUMNS] + [
        ("median R err (°)", lambda r: r["median_rotation_deg"]), ("median t err (mm)", lambda r: r["median_translation_mm"])]


def table(records: list[dict]) -> str:
    """The markdown table: one row per arm, the mean ± sample std of its seeds (the value alone
    for one seed)."""
    if not records:
        return f"ablation_table: no records in {RECORDS}"
    gts = {gt_digest(r["data"]) for r in records}
    if len(gts) > 1 or None in gts:
        raise SystemExit("ablation_table: the records come from renders with different or unknown GT; "
                         "they cannot share a table")
    # records before 2026-12-17 kept ten of the config's keys: compare what every record has
    shared = set.intersection(*(set(setup(r["train"])) for r in records))
    setups = {json.dumps({k: v for k, v in setup(r["train"]).items() if k in shared}, sort_keys=True) for r in records}
    if len(setups) > 1:
        raise SystemExit(f"ablation_table: the records come from {len(setups)} training set-ups; they cannot share a table")
    heads = [label for _, label in COLUMNS] + ["median R err (°)", "median t err (mm)"]
    lines = ["| run | seeds | " + " | ".join(heads) + " |", "|---|---|" + "---|" * len(heads)]
    for arm, label in ARMS:
        mine = sorted((r for r in records if r["arm"] == arm), key=lambda r: r["seed"])
        if not mine:
            continue
        rows = np.array([[value(r) for _, value in measures()] for r in mine])
        if len(rows) > 1:  # a spread under 0.05 would print as ± 0.0
            cells = [f"{m:.1f} ± {sd:.1f}" if sd >= 0.05 else f"{m:.2f} ± {sd:.2f}"
                     for m, sd in zip(rows.mean(0), rows.std(0, ddof=1))]
        else:  # no spread from one seed
            cells = [f"{m:.1f}" for m in rows[0]]
        seeds = ",".join(str(r["seed"]) for r in mine)
        lines.append(f"| {label} | {seeds} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\n" + renders(records) + "\n\n" + package_versions(records)


def renders(records: list[dict]) -> str:
    """Which RGB realisation (the digest of every file, and the CPU it was rendered on) each
    run trained and was scored on."""
    by_render: dict[str, list[str]] = {}
    for r in sorted(records, key=lambda r: (r["date"], r["arm"], r["seed"])):
        # records before 2026-12-17 name the CPU only inside `machine`: "<cpu>, <n> cores, ..."
        cpu = r.get("cpu") or r["machine"].split(" cores")[0].rsplit(", ", 1)[0]
        key = f"{r['data']['sha256'][:12]} ({cpu})"
        by_render.setdefault(key, []).append(f"{r['arm']} {r['seed']}")
    return "Renders, by the digest of every file: " + "; ".join(
        f"{key}: {', '.join(runs)}" for key, runs in by_render.items()) + "."


def package_versions(records: list[dict]) -> str:
    """Which package versions each run was made with (records from before 2026-12-17 do not
    say)."""
    by_versions: dict[str, list[str]] = {}
    for r in sorted(records, key=lambda r: (r["date"], r["arm"], r["seed"])):
        found = r.get("versions")
        key = ", ".join(f"{k} {v}" for k, v in found.items()) if found else "not recorded"
        by_versions.setdefault(key, []).append(f"{r['arm']} {r['seed']}")
    return "Package versions: " + "; ".join(f"{key}: {', '.join(runs)}" for key, runs in by_versions.items()) + "."


def compare(records: list[dict], first: str, second: str) -> str:
    """Arm `first` against arm `second` on each measure of the table: both means, their
    difference and the two-sided p of Welch's t-test over the seeds (unequal variances; the
    arms need two seeds each)."""
    from scipy.stats import ttest_ind

    names = dict(ARMS)
    runs = {arm: sorted((r for r in records if r["arm"] == arm), key=lambda r: r["seed"]) for arm in (first, second)}
    for arm, mine in runs.items():
        if arm not in names:
            raise SystemExit(f"ablation_table: unknown arm '{arm}' (the arms: {', '.join(names)})")
        if len(mine) < 2:
            raise SystemExit(f"ablation_table: arm '{arm}' has {len(mine)} recorded seed(s); Welch's t needs 2 or more")
    lines = [f"{names[first]} (seeds {','.join(str(r['seed']) for r in runs[first])}) against "
             f"{names[second]} (seeds {','.join(str(r['seed']) for r in runs[second])})",
             "| measure | " + first + " | " + second + " | difference | Welch's p |", "|---|---|---|---|---|"]
    for label, value in measures():
        a, b = (np.array([value(r) for r in runs[arm]]) for arm in (first, second))
        with warnings.catch_warnings():  # an arm whose seeds agree exactly (0.0 at 0.02d) is not an error
            warnings.simplefilter("ignore", RuntimeWarning)
            p = ttest_ind(a, b, equal_var=False).pvalue
        shown = "n/a (no spread)" if np.isnan(p) else f"{p:.2f}"
        lines.append(f"| {label} | {a.mean():.2f} | {b.mean():.2f} | {a.mean() - b.mean():+.2f} | {shown} |")
    return "\n".join(lines)


def run_commits(r: dict) -> list[str]:
    """The commits a record's run trained at (each sitting's, from 2026-12-17), else the one it
    was recorded at."""
    return r.get("trained_at") or [r["code"]]


def code_changes(records: list[dict]) -> str:
    """What changed under sogt/ between the commits the records' runs trained at, oldest first:
    the records name commits, so whether the training code is the same across a table is read
    here, not assumed."""
    commits = {c.removesuffix("+changes") for r in records for c in run_commits(r)}
    depth = {c: _git("rev-list", "--count", c) for c in commits}
    missing = sorted(c for c in commits if depth[c] is None)
    ordered = sorted((c for c in commits if depth[c] is not None), key=lambda c: int(depth[c]))
    lines = [f"{r['arm']}-seed{r['seed']}: " + ", ".join(c[:12] + "+changes" * c.endswith("+changes") for c in run_commits(r))
             for r in records]
    for old, new in zip(ordered, ordered[1:]):
        changed = _git("diff", "--stat", old, new, "--", "sogt") or " (nothing)"
        lines.append(f"sogt/ from {old[:12]} to {new[:12]}:\n{changed}")
    lines += [f"{c[:12]}: not in this clone (fetch the full history to compare it)" for c in missing]
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    if argv[:1] == ["record"] and len(argv) == 4:
        print(record(Path(argv[1]), argv[2], int(argv[3])))
    elif argv[:1] == ["recorded"] and len(argv) == 3:
        raise SystemExit(0 if record_path(argv[1], int(argv[2])).exists() else 1)
    elif argv[:1] == ["check"] and len(argv) == 2:
        print(json.dumps(check(Path(argv[1]))))
    elif argv == ["commit"]:
        print(_commit())
    elif argv[:1] == ["compare"] and len(argv) == 3:
        print(compare(read_records(), argv[1], argv[2]))
    elif argv == ["code"]:
        print(code_changes(read_records()))
    elif not argv:
        print(table(read_records()))
    else:
        raise SystemExit(__doc__.split("Run: ", 1)[1])


if __name__ == "__main__":
    main(sys.argv[1:])
