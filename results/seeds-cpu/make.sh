#!/usr/bin/env bash
# Training-seed spread at CPU scale: GMVATR + AVG trained with seeds 1 and 2 exactly as seed 0 was
# (results/headroom-cpu, "physical, 40 epochs in full"), each scored on the held-out seed-1 store.
# About 45 min a seed on 2 CPU cores; resumes where it stopped. From the repository root:
#   STORES=/tmp/cpustores bash results/seeds-cpu/make.sh
#   STORES: physical-8000 (seed 0, the classifier's store) and physical-seed1 (seed 1, held out)
set -euo pipefail
STORES=${STORES:-/tmp/cpustores}
WORK=${WORK:-/tmp/seedscpu}
HERE=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$WORK"
for seed in ${SEEDS:-1 2}; do
  ckpt=$WORK/physical-e40-s$seed.gmvatr-avg.pt
  [ -f "${ckpt%.pt}.json" ] || python -m learn train --model gmvatr-avg --data "$STORES/physical-8000" --out "$ckpt" \
    --epochs 40 --device cpu --seed "$seed" --no-progress --encoder-blocks 1,1,1,1 --resume
  [ -f "$WORK/s$seed.seed1-all.headroom.json" ] || python -m learn headroom --data "$STORES/physical-seed1" \
    --checkpoint "$ckpt" --split all --json "$WORK/s$seed.seed1-all.headroom.json" --device cpu --no-progress
  cp "${ckpt%.pt}.json" "$HERE/physical-e40-s$seed.gmvatr-avg.json"
  cp "${ckpt%.pt}.train-log.csv" "$HERE/physical-e40-s$seed.gmvatr-avg.train-log.csv"
  cp "$WORK/s$seed.seed1-all.headroom.json" "$HERE/physical-e40-s$seed.seed1-all.headroom.json"
done

# The table: each seed's row, then mean +- SD over the three (seed 0's report is results/headroom-cpu's).
R0=results/headroom-cpu/physical-e40full.seed1-all.headroom.json
python scripts/headroom_table.py --run "seed 0=$R0" \
  --run "seed 1=$HERE/physical-e40-s1.seed1-all.headroom.json" --run "seed 2=$HERE/physical-e40-s2.seed1-all.headroom.json" \
  --spread "GMVATR + AVG, physical, 40 epochs=seed 0|seed 1|seed 2" \
  --title "Training seeds at CPU scale: GMVATR + AVG (physical, 40 epochs) with seeds 0, 1, 2, scored on the held-out store" \
  --out "$HERE/README.md"
