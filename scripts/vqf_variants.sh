#!/usr/bin/env bash
# V-QF variants after the registered study (issue: "if V-QF does not read the per-target structure,
# try what would"), measured without reading the test split again:
#
#   registered   the study's V-QF (--double --n-step 3 --class-probs, 64 hidden, 120 s cap)
#   longer       the same, twice the time (does the registered cap hold it back?)
#   wide         256 hidden units (a larger network)
#   aspect       an aspect estimate as input (--aspect-input: the target's orientation in the
#                first contact's frame, read from the views' features; learn/rl/vqf.py)
#   wide-aspect  both
#
# Each variant trains three seeds (one group, learn/rl/dqn_group.py) on the study's resting-arm policy
# store (50,000 targets after the classifiers' 8,000, seed 0) through the shipped classifier
# (assets/classifiers/gmvatr-avg.pt, the study's resting seed 0), chooses its checkpoint on the
# classifiers' val split as the study does, and is compared (`learn compare`, choices on val) on a
# held-out store that no model or choice has seen: 4,000 new targets of dataset seed 1 (all splits).
# The variants are exploratory: the registered result stays results/reproduction/summary.json.
#
#   bash scripts/vqf_variants.sh OUT                 # one GPU, about 7 min
#   BUDGET=tiny DEVICE=cpu bash scripts/vqf_variants.sh /tmp/v   # every step at smoke size
#   ONLY="registered aspect" bash scripts/vqf_variants.sh OUT       # some of the variants
#
# Resumable: each step leaves its files (written under temporary names, then moved) and a rerun skips
# them. OUT/vqf_variants.json is the summary (scripts/vqf_variants_summary.py); copy it to
# results/diagnostic/vqf_variants.json.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}" OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} PYTHONUNBUFFERED=1
OUT=${1:?usage: bash scripts/vqf_variants.sh OUT}
BUDGET=${BUDGET:-full}
DEVICE=${DEVICE:-cuda}
CLASSIFIER=${CLASSIFIER:-}   # default: the shipped one (full), one trained here for an epoch (tiny)
SEEDS="0 1 2"
REGISTERED="--double --n-step 3 --class-probs"
case "$BUDGET" in
  full)
    TARGETS=8000 POLICY_TARGETS=50000 HELDOUT_TARGETS=4000 GRADIENT_STEPS=40000 TIME_LIMIT=120
    DATASET_ARGS="--difficulty physical"
    VQF_ARGS="--envs 1024 --updates-per-iteration 32 --exploration-steps 240000 --plateau-patience 0" ;;
  tiny)
    TARGETS=30 POLICY_TARGETS=24 HELDOUT_TARGETS=12 GRADIENT_STEPS=200 TIME_LIMIT=120
    DATASET_ARGS="--difficulty physical"
    VQF_ARGS="--envs 32 --batch-size 64 --learning-starts 256 --eval-every 2048 --exploration-steps 1000" ;;
  *) echo "error: BUDGET must be full or tiny (got '$BUDGET')" >&2; exit 2 ;;
esac
# NAME|time limit [s]|flags beyond the registered ones
VARIANTS=(
  "registered|$TIME_LIMIT|"
  "longer|$(( 2 * TIME_LIMIT ))|"
  "wide|$(( 2 * TIME_LIMIT ))|--hidden 256"
  "aspect|$(( 2 * TIME_LIMIT ))|--aspect-input"
  "wide-aspect|$(( 2 * TIME_LIMIT ))|--hidden 256 --aspect-input"
)
if [ -n "${ONLY:-}" ]; then
  kept=(); for variant in "${VARIANTS[@]}"; do [[ " $ONLY " == *" ${variant%%|*} "* ]] && kept+=("$variant"); done
  [ ${#kept[@]} -gt 0 ] || { echo "error: ONLY names none of the variants (registered longer wide aspect wide-aspect)" >&2; exit 2; }
  VARIANTS=("${kept[@]}")
fi
mkdir -p "$OUT"
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$OUT/variants.log"; }
# moved OUT_FILE COMMAND...: run COMMAND (its last argument OUT_FILE.tmp) unless OUT_FILE exists, then move it
moved() { local out=$1; shift; [ -f "$out" ] && return 0; "$@" "$out.tmp.npz" && mv "$out.tmp.npz" "$out"; }

log "variants: budget $BUDGET, device $DEVICE, commit ${GIT_COMMIT:-$(git rev-parse --short HEAD 2>/dev/null || echo unknown)}"
# The classifiers' store (its val split chooses checkpoints and baselines) and the held-out store.
python -m sonarsim dataset --out "$OUT/store" --targets "$TARGETS" --views 6 --seed 0 --device "$DEVICE" --no-progress \
  $DATASET_ARGS > "$OUT/store.log" 2>&1
python -m sonarsim dataset --out "$OUT/heldout" --targets "$HELDOUT_TARGETS" --views 6 --seed 1 --device "$DEVICE" \
  --no-progress $DATASET_ARGS > "$OUT/heldout.log" 2>&1
log "stores done"
if [ -z "$CLASSIFIER" ] && [ "$BUDGET" = tiny ]; then
  # policy-features needs a classifier of this store's config: one epoch of GMVATR + AVG
  CLASSIFIER=$OUT/seed0/classifiers/gmvatr-avg.pt
  [ -f "${CLASSIFIER%.pt}.json" ] || python -m learn train-group --models gmvatr-avg --seeds 0 --data "$OUT/store" \
    --out-dir "$OUT" --train-split train --epochs 1 --device "$DEVICE" --no-progress --encoder-blocks 1,1,1,1 \
    --input-transform db --no-test-eval > "$OUT/classifier.log" 2>&1
fi
CLASSIFIER=${CLASSIFIER:-assets/classifiers/gmvatr-avg.pt}
[ -f "$CLASSIFIER" ] || { echo "error: classifier $CLASSIFIER not found (set CLASSIFIER)" >&2; exit 2; }
moved "$OUT/val-features.npz" python -m learn export-features --checkpoint "$CLASSIFIER" --data "$OUT/store" --split val \
  --no-subset-probs --device "$DEVICE" --no-progress --out
moved "$OUT/heldout-features.npz" python -m learn export-features --checkpoint "$CLASSIFIER" --data "$OUT/heldout" --split all \
  --no-subset-probs --device "$DEVICE" --no-progress --out
moved "$OUT/train-policy-features.npz" python -m learn policy-features --checkpoint "$CLASSIFIER" --data "$OUT/store" \
  --targets "$POLICY_TARGETS" --seed-offset "$TARGETS" --work "$OUT/policy-store.parts" --device "$DEVICE" --no-progress --out
log "feature tables done (classifier $CLASSIFIER)"

# Every variant's group at once (they share the device as the study's arms do).
pids=()
for variant in "${VARIANTS[@]}"; do
  IFS='|' read -r name limit flags <<< "$variant"
  mkdir -p "$OUT/$name"
  outs=(); for seed in $SEEDS; do outs+=("$OUT/$name/seed$seed/vqf.pt"); done
  [ -f "$OUT/$name/seed2/vqf.json" ] && continue
  python -m learn train-policy --classifier "$CLASSIFIER" "$CLASSIFIER" "$CLASSIFIER" \
    --features-train "$OUT/train-policy-features.npz" "$OUT/train-policy-features.npz" "$OUT/train-policy-features.npz" \
    --features-val "$OUT/val-features.npz" "$OUT/val-features.npz" "$OUT/val-features.npz" \
    --out "${outs[@]}" --seed $SEEDS --gradient-steps "$GRADIENT_STEPS" --time-limit "$limit" --device "$DEVICE" \
    --no-progress $REGISTERED $flags $VQF_ARGS > "$OUT/$name/train.log" 2>&1 &
  pids+=($!)
done
status=0; for pid in "${pids[@]}"; do wait "$pid" || status=1; done
[ $status = 0 ] || { log "error: a variant's training failed (OUT/<variant>/train.log)"; exit 1; }
log "training done"

# Every comparison at once (15 small processes; the device and 16 cores hold them).
pids=()
for variant in "${VARIANTS[@]}"; do
  IFS='|' read -r name limit flags <<< "$variant"
  for seed in $SEEDS; do
    json=$OUT/$name/seed$seed/paired.json
    [ -f "$json" ] && continue
    python -m learn compare --policy "$OUT/$name/seed$seed/vqf.pt" --features-val "$OUT/val-features.npz" \
      --features-test "$OUT/heldout-features.npz" --features-fit "$OUT/train-policy-features.npz" \
      --json "$json" --resamples 2000 --seed "$seed" --device "$DEVICE" > "$OUT/$name/seed$seed/compare.log" 2>&1 &
    pids+=($!)
  done
done
status=0; for pid in "${pids[@]}"; do wait "$pid" || status=1; done
[ $status = 0 ] || { log "error: a comparison failed (OUT/<variant>/seedS/compare.log)"; exit 1; }
log "comparisons done"
names=(); for variant in "${VARIANTS[@]}"; do names+=("${variant%%|*}"); done
python scripts/vqf_variants_summary.py --runs "$OUT" --variants "${names[@]}" --out "$OUT/vqf_variants.json" | tee -a "$OUT/variants.log"
