#!/usr/bin/env bash
# The policy half of the full reproduction: V-QF for GMVATR+AVG and for GMVATR (no AVG), trained
# in parallel on the feature tables that scripts/train_classifiers.sh exported, then evaluated
# on the test split beside RAND1, RAND2, EXH and the exact oracle.
#
#   RUN=runs/full DEVICE=cuda STEPS=3500000 bash scripts/train_policies.sh
set -euo pipefail
RUN=${RUN:?set RUN to the folder of scripts/train_classifiers.sh}
DEVICE=${DEVICE:-cuda}
STEPS=${STEPS:-3500000}
SEED=${SEED:-0}
LIMIT_S=${LIMIT_S:-0}   # > 0: stop a training run after this many seconds (it then writes nothing)
# POLICY_ARGS: extra train-policy flags, e.g. "--envs 64 --learning-starts 2000" for a short CPU run
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$RUN/pipeline.log"; }
guard() { if [ "$LIMIT_S" -gt 0 ]; then timeout "$LIMIT_S" "$@"; else "$@"; fi; }
log "V-QF: $STEPS steps each on $DEVICE"
for model in gmvatr-avg gmvatr; do
  ( t0=$(date +%s%N)
    guard python -m learn train-policy --classifier "$RUN/$model-s0.pt" \
      --features-train "$RUN/$model.train-features.npz" --features-val "$RUN/$model.val-features.npz" \
      --out "$RUN/vqf-$model.pt" --steps "$STEPS" --device "$DEVICE" --seed "$SEED" --no-progress ${POLICY_ARGS:-} \
      > "$RUN/vqf-$model.train.log" 2>&1
    echo "train-vqf-$model $(( ($(date +%s%N) - t0) / 1000000 )) ms" >> "$RUN/wall_s.txt" ) &
done
wait
for model in gmvatr-avg gmvatr; do
  [ -f "$RUN/vqf-$model.pt" ] || { log "vqf-$model did not finish"; continue; }
  python -m learn evaluate-policy --policy "$RUN/vqf-$model.pt" --features "$RUN/$model.test-features.npz" \
    --classifier "$RUN/$model-s0.pt" --baselines --device "$DEVICE" --no-progress --json "$RUN/vqf-$model.test.json" \
    > "$RUN/vqf-$model.test.log" 2>&1 &
done
wait
log "policies done"
