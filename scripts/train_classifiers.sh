#!/usr/bin/env bash
# The classifier half of the full reproduction, as run on one GPU:
#   dataset (8,000 targets x 6 views) -> verify -> every model x every seed (in parallel on one
#   device) -> test evaluation -> per-view feature tables for the policies and the survey evaluation.
# Every step is one of the project's CLIs; this file only sequences them and records wall times.
# Seed S's files go to $RUN/seedS/ laid out as an assets folder (classifiers/, features/, and the
# policies/ of scripts/train_policies.sh), so `--assets $RUN/seed0` works as it is.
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
TIME_LIMIT=${TIME_LIMIT:-}   # seconds: each training run stops after the epoch past it (best epoch kept)
TRAIN_ARGS=${TRAIN_ARGS:-}   # extra `learn train` flags for every run, e.g. "--batch-size 16 --lr 1e-3"
DATASET_ARGS=${DATASET_ARGS:-}   # extra `sonarsim dataset` flags, e.g. the ranges "--size-spread 1.6 --burial 0 0.7"
# Steps to run (1) or skip (0), to split a run over several sessions: DATASET, TRAIN (keeps the
# checkpoints already in $RUN when 0), EVALUATE (test split) and EXPORT (feature tables).
TRAIN=${TRAIN:-1}
EVALUATE=${EVALUATE:-1}
# Many runs share the host's cores: one math thread each keeps them from starving one another
# (15 runs with torch's default threads on 16 cores did not finish one epoch in 7 minutes).
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
mkdir -p "$RUN"
for seed in $SEEDS; do mkdir -p "$RUN/seed$seed/classifiers" "$RUN/seed$seed/features"; done
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$RUN/pipeline.log"; }
timed() { local name=$1; shift; local t0=$(date +%s%N); "$@"; local t1=$(date +%s%N); echo "$name $(( (t1 - t0) / 1000000 )) ms" >> "$RUN/wall_s.txt"; }

if [ "${DATASET:-1}" = 1 ]; then
log "dataset: $TARGETS targets x 6 views on $DEVICE"
timed dataset python -m sonarsim dataset --out "$DATA" --targets "$TARGETS" --views 6 --seed 0 --device "$DEVICE" --no-progress $DATASET_ARGS 2>&1 | tee "$RUN/dataset.log"
du -sb "$DATA" | tee "$RUN/dataset_size.txt"
# verify reads every chunk on the host while the GPU trains: it runs beside the training
( timed verify python -m sonarsim verify "$DATA" --device "$DEVICE" --no-progress > "$RUN/verify.log" 2>&1 ) &
verify_pid=$!
fi

if [ "$TRAIN" = 1 ]; then
log "training: models [$MODELS], seeds [$SEEDS], $EPOCHS epochs, all at once"
pids=()
for model in $MODELS; do
  for seed in $SEEDS; do
    ( timed "train-$model-s$seed" python -m learn train --model "$model" --data "$DATA" --out "$RUN/seed$seed/classifiers/$model.pt" \
        --epochs "$EPOCHS" --device "$DEVICE" --seed "$seed" --no-progress ${TIME_LIMIT:+--time-limit "$TIME_LIMIT"} $TRAIN_ARGS > "$RUN/seed$seed/$model.train.log" 2>&1 ) &
    pids+=($!)
  done
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
[ $status -eq 0 ] || { log "a training run failed"; tail -n 5 "$RUN"/seed*/*.train.log; exit 1; }
fi
if [ -n "${verify_pid:-}" ]; then wait "$verify_pid" || { log "verify found problems"; cat "$RUN/verify.log"; exit 1; }; fi

if [ "$EVALUATE" = 1 ]; then
log "evaluation on the test split"
for seed in $SEEDS; do
  for model in $MODELS; do
    python -m learn evaluate --checkpoint "$RUN/seed$seed/classifiers/$model.pt" --data "$DATA" --split test \
      --device "$DEVICE" --json "$RUN/seed$seed/$model.test.json" > "$RUN/seed$seed/$model.test.log" 2>&1 &
  done
  if [[ " $MODELS " == *" sv "* ]]; then  # the single-view classifier once more, fused by max (SV + OR)
    python -m learn evaluate --checkpoint "$RUN/seed$seed/classifiers/sv.pt" --data "$DATA" --split test --fusion or \
      --device "$DEVICE" --json "$RUN/seed$seed/sv-or.test.json" > "$RUN/seed$seed/sv-or.test.log" 2>&1 &
  fi
done
wait
fi

if [ "${EXPORT:-1}" = 1 ]; then
  first=${SEEDS%% *}
  log "feature tables of seed $first (test: features and subset predictions; train, val: features for the policies)"
  # What the survey evaluation reads (planning.evaluation.assets): GMVATR's with and without AVG keep their
  # encoder features (V-QF's input); the others only their predictions, to keep assets/ small.
  declare -A slim=([view-gcn]="--no-features" [sv]="--no-features --no-subset-probs" [imvp]="--no-features --no-subset-probs")
  for model in $MODELS; do
    python -m learn export-features --checkpoint "$RUN/seed$first/classifiers/$model.pt" --data "$DATA" --split test \
      ${slim[$model]:-} --device "$DEVICE" --out "$RUN/seed$first/features/$model.test-features.npz" > "$RUN/seed$first/$model.test.export.log" 2>&1 &
  done
  for model in ${POLICY_MODELS:-gmvatr-avg gmvatr}; do
    for split in val train; do
      python -m learn export-features --checkpoint "$RUN/seed$first/classifiers/$model.pt" --data "$DATA" --split "$split" \
        --device "$DEVICE" --no-subset-probs --out "$RUN/seed$first/features/$model.$split-features.npz" \
        > "$RUN/seed$first/$model.$split.export.log" 2>&1 &
    done
  done
  wait
fi
log "done"
