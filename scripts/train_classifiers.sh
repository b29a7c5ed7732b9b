#!/usr/bin/env bash
# The classifier half of the full reproduction, as run on one GPU:
#   dataset (8,000 targets x 6 views) -> verify -> every model x every seed (in parallel on one
#   device) -> test evaluation -> per-view feature tables for the policies and the survey evaluation.
# Every step is one of the project's CLIs; this file only sequences them and records wall times.
#
#   DATA=/tmp/sonar8000 RUN=runs/full DEVICE=cuda EPOCHS=20 SEEDS="0 1 2" bash scripts/train_classifiers.sh
#   DATA=/tmp/sonar60 RUN=/tmp/run TARGETS=60 DEVICE=cpu EPOCHS=1 SEEDS=0 MODELS="gmvatr-avg sv" bash scripts/train_classifiers.sh
set -euo pipefail
DATA=${DATA:?set DATA to the dataset store folder}
RUN=${RUN:?set RUN to the output folder}
TARGETS=${TARGETS:-8000}
DEVICE=${DEVICE:-cuda}
EPOCHS=${EPOCHS:-20}
SEEDS=${SEEDS:-0 1 2}
MODELS=${MODELS:-gmvatr-avg gmvatr view-gcn sv imvp}
mkdir -p "$RUN"
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$RUN/pipeline.log"; }
timed() { local name=$1; shift; local t0=$(date +%s%N); "$@"; local t1=$(date +%s%N); echo "$name $(( (t1 - t0) / 1000000 )) ms" >> "$RUN/wall_s.txt"; }

if [ "${DATASET:-1}" = 1 ]; then
log "dataset: $TARGETS targets x 6 views on $DEVICE"
timed dataset python -m sonarsim dataset --out "$DATA" --targets "$TARGETS" --views 6 --seed 0 --device "$DEVICE" --no-progress 2>&1 | tee "$RUN/dataset.log"
timed verify python -m sonarsim verify "$DATA" --device "$DEVICE" --no-progress 2>&1 | tee "$RUN/verify.log"
du -sb "$DATA" | tee "$RUN/dataset_size.txt"
fi

log "training: models [$MODELS], seeds [$SEEDS], $EPOCHS epochs, all at once"
pids=()
for model in $MODELS; do
  for seed in $SEEDS; do
    ( timed "train-$model-s$seed" python -m learn train --model "$model" --data "$DATA" --out "$RUN/$model-s$seed.pt" \
        --epochs "$EPOCHS" --device "$DEVICE" --seed "$seed" --no-progress > "$RUN/$model-s$seed.train.log" 2>&1 ) &
    pids+=($!)
  done
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
[ $status -eq 0 ] || { log "a training run failed"; tail -n 5 "$RUN"/*.train.log; exit 1; }

log "evaluation on the test split"
for model in $MODELS; do
  for seed in $SEEDS; do
    python -m learn evaluate --checkpoint "$RUN/$model-s$seed.pt" --data "$DATA" --split test --device "$DEVICE" \
      --json "$RUN/$model-s$seed.test.json" > "$RUN/$model-s$seed.test.log" 2>&1 &
  done
done
wait

if [ "${EXPORT:-1}" = 1 ]; then
  first=${SEEDS%% *}
  log "feature tables of seed $first (test: features and subset predictions; train, val: features for the policies)"
  for model in $MODELS; do
    python -m learn export-features --checkpoint "$RUN/$model-s$first.pt" --data "$DATA" --split test --device "$DEVICE" \
      --out "$RUN/$model.test-features.npz" > "$RUN/$model.test.export.log" 2>&1 &
  done
  for model in ${POLICY_MODELS:-gmvatr-avg gmvatr}; do
    for split in val train; do
      python -m learn export-features --checkpoint "$RUN/$model-s$first.pt" --data "$DATA" --split "$split" --device "$DEVICE" \
        --no-subset-probs --out "$RUN/$model.$split-features.npz" > "$RUN/$model.$split.export.log" 2>&1 &
    done
  done
  wait
fi
log "done"
