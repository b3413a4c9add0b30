#!/usr/bin/env bash
# docs/ablation.md: SO-Pose's Table-1 arms on gate 3's set-up (docs/training.md): full SO-Pose,
# Ours(S) (no L_cl) and the single-layer --no-q baseline, each with SEEDS, trained on renders of
# the duck (demo object 1) and scored by `sogt eval` on the held-out last scene folder.
# Run: benchmarks/ablation.sh OUT_DIR
#   environment: IMAGES (3000), PER_SCENE (100), STEPS (11000), SEEDS ("0 1 2"), THREADS (torch threads, 2),
#   ABLATION_RECORDS (docs/ablation/runs; point a trial at another folder)
# Each finished run is recorded in docs/ablation/runs/ (benchmarks/ablation_table.py record) and
# skipped from then on, in any sitting, so the 9 runs (75–100 minutes each on two CPU cores, scoring included)
# can span sittings and machines; a stopped run resumes from its checkpoint. The render is
# digested first and refused if the records were made on one with other GT (its RGB noise
# differs between CPU instruction sets, docs/cluster.md). Commit the records.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?usage: benchmarks/ablation.sh OUT_DIR}
IMAGES=${IMAGES:-3000}; STEPS=${STEPS:-11000}; SEEDS=${SEEDS:-"0 1 2"}
export OMP_NUM_THREADS=${THREADS:-2}
PER_SCENE=${PER_SCENE:-100}
D=$OUT/data
if [ ! -f "$OUT/rendered" ]; then
  resume=(); [ -d "$D" ] && resume=(--resume)
  rm -f "$OUT/data.digests.json"  # the digests of an earlier render
  python3 cli.py render --obj-ids 1 --n "$IMAGES" --spp 1 --crop-spp 0 --no-denoise --images-per-scene $PER_SCENE --workers 2 --seed 0 \
    --out "$D" "${resume[@]}"
  touch "$OUT/rendered"
fi
python3 benchmarks/ablation_table.py check "$OUT" >/dev/null
LAST=$(( 10#$(ls "$D/train_pbr" | sort | tail -n 1) ))  # the held-out scene folder
for cfg in "full:" "ours_s:--no-cl" "no_q:--no-q"; do
  arm=${cfg%%:*}; flags=${cfg#*:}
  for seed in $SEEDS; do
    run=$OUT/$arm/seed$seed
    python3 benchmarks/ablation_table.py recorded "$arm" "$seed" && continue
    if [ ! -f "$run/scores.json" ]; then
      resume=(); [ -f "$run/last.pt" ] && resume=(--resume)
      start=$(date +%s)
      mkdir -p "$run"
      python3 benchmarks/ablation_table.py commit >> "$run/commits"  # one line per sitting
      python3 cli.py train --data "$D" --scenes "0-$((LAST - 1))" --out "$run" --preset cpu-mini --steps "$STEPS" \
        --lr 3e-3 --batch 16 --workers 1 --seed "$seed" --checkpoint-every 500 $flags "${resume[@]}"
      echo $(( $(date +%s) - start )) >> "$run/train_seconds"  # one line per sitting; log.csv's seconds, when there, is read first
      python3 cli.py eval --checkpoint "$run/last.pt" --data "$D" --split train_pbr --scenes "$LAST" \
        --out "$run/scores.tmp.json"
      mv "$run/scores.tmp.json" "$run/scores.json"
    fi
    python3 benchmarks/ablation_table.py record "$OUT" "$arm" "$seed"
  done
done
python3 benchmarks/ablation_table.py
