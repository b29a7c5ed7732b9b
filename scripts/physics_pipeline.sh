#!/usr/bin/env bash
# The physical model on one GPU, in one command: store, classifier, headroom, store statistics, throughput.
#
#   bash scripts/physics_pipeline.sh OUT            # full: 8,000 x 6 store, GMVATR + AVG to a plateau (~7 min on an H100)
#   bash scripts/physics_pipeline.sh OUT sweep      # candidates on 2,000-target stores (~6 min on an H100)
#   DEVICE=cpu TARGETS=30 SWEEP_TARGETS=30 THROUGHPUT_VIEWS=12 THROUGHPUT_BATCH=12 EPOCHS=1 TIME_LIMIT=10 bash scripts/physics_pipeline.sh /tmp/p   # CPU smoke run
#
# Small result files land in OUT as each step ends (pipeline.log, throughput-*.json, stats.json,
# headroom.json, the checkpoint's sidecar, training logs); stores go under $STORE_ROOT (large, not in OUT).
# Model decisions use the validation split only. Every step is one of the project's CLIs.
set -euo pipefail
OUT=${1:?usage: physics_pipeline.sh OUT [full|sweep]}
MODE=${2:-full}
DEVICE=${DEVICE:-cuda}
STORE_ROOT=${STORE_ROOT:-/tmp/physics-stores}
TIME_LIMIT=${TIME_LIMIT:-180}      # seconds of training per classifier (the best val epoch is kept)
EPOCHS=${EPOCHS:-40}
TARGETS=${TARGETS:-8000}
SWEEP_TARGETS=${SWEEP_TARGETS:-2000}
THROUGHPUT_VIEWS=${THROUGHPUT_VIEWS:-12288}
THROUGHPUT_BATCH=${THROUGHPUT_BATCH:-4096}
TRAIN_ARGS=${TRAIN_ARGS:---encoder-blocks 1,1,1,1}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
mkdir -p "$OUT" "$STORE_ROOT"
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$OUT/pipeline.log"; }
log "mode $MODE, device $DEVICE, commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"

store() {  # NAME TARGETS FLAGS...: render a store (resumable) and log its summary
  local name=$1 targets=$2; shift 2
  python -m sonarsim dataset --out "$STORE_ROOT/$name" --targets "$targets" --views 6 --seed 0 --device "$DEVICE" \
    --no-progress "$@" 2>&1 | tee "$OUT/$name.dataset.log"
}
train() {  # NAME: GMVATR + AVG on the store NAME, best validation epoch kept
  python -m learn train --model gmvatr-avg --data "$STORE_ROOT/$1" --out "$STORE_ROOT/$1.gmvatr-avg.pt" --epochs "$EPOCHS" \
    --time-limit "$TIME_LIMIT" --device "$DEVICE" --seed 0 --no-progress $TRAIN_ARGS > "$OUT/$1.train.log" 2>&1
  cp "$STORE_ROOT/$1.gmvatr-avg.json" "$OUT/$1.gmvatr-avg.json"
  cp "$STORE_ROOT/$1.gmvatr-avg.train-log.csv" "$OUT/" 2>/dev/null || true
}
headroom() {  # NAME JSON
  python -m learn headroom --data "$STORE_ROOT/$1" --checkpoint "$STORE_ROOT/$1.gmvatr-avg.pt" --split val \
    --json "$2" --device "$DEVICE" --no-progress 2>&1 | tee "$OUT/$1.headroom.log"
}
stats() {  # NAME JSON [MAX_TARGETS]
  python benchmarks/physics_stats.py --data "$STORE_ROOT/$1" --json "$2" ${3:+--max-targets "$3"} > "$OUT/$1.stats.log" 2>&1
}

if [ "$MODE" = full ]; then
  log "throughput at 16 rays per pixel: physical preset, then the legacy (easy) baseline on the same card"
  python benchmarks/throughput.py --device "${DEVICE%%:*}" --views "$THROUGHPUT_VIEWS" --batch "$THROUGHPUT_BATCH" --sweeps --difficulty physical \
    --json "$OUT/throughput-physical.json" 2>&1 | tail -n 2 | tee -a "$OUT/pipeline.log"
  python benchmarks/throughput.py --device "${DEVICE%%:*}" --views "$THROUGHPUT_VIEWS" --batch "$THROUGHPUT_BATCH" --sweeps --difficulty easy \
    --json "$OUT/throughput-easy.json" 2>&1 | tail -n 2 | tee -a "$OUT/pipeline.log"
  log "store: $TARGETS x 6, --difficulty physical"
  store physical-8000 "$TARGETS" --difficulty physical
  log "training GMVATR + AVG (time limit ${TIME_LIMIT} s); verify and store statistics beside it"
  ( python -m sonarsim verify "$STORE_ROOT/physical-8000" --device "$DEVICE" --no-progress > "$OUT/verify.log" 2>&1 || true ) &
  ( stats physical-8000 "$OUT/stats.json" 3000 ) &
  train physical-8000
  log "headroom on the validation split"
  headroom physical-8000 "$OUT/headroom.json"
  wait
  tail -n 3 "$OUT/verify.log" | tee -a "$OUT/pipeline.log"
  tail -n 2 "$OUT/physical-8000.stats.log" | tee -a "$OUT/pipeline.log"
elif [ "$MODE" = sweep ]; then
  # name: flags of `python -m sonarsim dataset` (all on the physical preset)
  declare -A CANDIDATES=(
    [physical]="--difficulty physical"
    [authors-poses]="--difficulty physical --pose-model authors"
    [wider]="--difficulty physical --size-spread 1.4 --burial 0 0.45"
  )
  for name in "${!CANDIDATES[@]}"; do
    log "store $name-2000 ($SWEEP_TARGETS targets): ${CANDIDATES[$name]}"
    store "$name-2000" "$SWEEP_TARGETS" ${CANDIDATES[$name]} > /dev/null
  done
  log "training every candidate at once (time limit ${TIME_LIMIT} s each)"
  pids=()
  for name in "${!CANDIDATES[@]}"; do ( train "$name-2000" ) & pids+=($!); done
  for name in "${!CANDIDATES[@]}"; do ( stats "$name-2000" "$OUT/$name.stats.json" 1000 ) & done
  for pid in "${pids[@]}"; do wait "$pid"; done
  wait
  for name in "${!CANDIDATES[@]}"; do
    log "headroom of $name"
    headroom "$name-2000" "$OUT/$name.headroom.json" > /dev/null
    tail -n 3 "$OUT/$name-2000.headroom.log" | tee -a "$OUT/pipeline.log"
    tail -n 2 "$OUT/$name-2000.stats.log" | tee -a "$OUT/pipeline.log"
  done
else
  echo "error: mode must be full or sweep (got $MODE)" >&2
  exit 2
fi
log "done"
