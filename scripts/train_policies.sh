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
SEED=${SEED:-0}   # seed of the DQN runs and of the classifiers they use ($RUN/seedSEED)
TIME_LIMIT=${TIME_LIMIT:-}   # seconds: each run stops there and keeps its best policy so far
# POLICY_ARGS: extra train-policy flags, e.g. "--envs 64 --learning-starts 2000" for a short CPU run
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$RUN/pipeline.log"; }
A=$RUN/seed$SEED   # the classifiers and feature tables of that training seed
mkdir -p "$A/policies"
log "V-QF: $STEPS steps each on $DEVICE, on the classifiers of $A"
for model in gmvatr-avg gmvatr; do
  ( t0=$(date +%s%N)
    python -m learn train-policy --classifier "$A/classifiers/$model.pt" \
      --features-train "$A/features/$model.train-features.npz" --features-val "$A/features/$model.val-features.npz" \
      --out "$A/policies/vqf-$model.pt" --steps "$STEPS" --device "$DEVICE" --seed "$SEED" --no-progress ${TIME_LIMIT:+--time-limit "$TIME_LIMIT"} ${POLICY_ARGS:-} \
      > "$A/vqf-$model.train.log" 2>&1
    echo "train-vqf-$model $(( ($(date +%s%N) - t0) / 1000000 )) ms" >> "$RUN/wall_s.txt" ) &
done
wait
for model in gmvatr-avg gmvatr; do
  [ -f "$A/policies/vqf-$model.pt" ] || { log "vqf-$model did not finish"; continue; }
  python -m learn evaluate-policy --policy "$A/policies/vqf-$model.pt" --features "$A/features/$model.test-features.npz" \
    --classifier "$A/classifiers/$model.pt" --baselines --device "$DEVICE" --no-progress \
    --json "$A/vqf-$model.test.json" > "$A/vqf-$model.test.log" 2>&1 &
done
wait
log "policies done"
