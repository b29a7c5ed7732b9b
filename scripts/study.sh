#!/usr/bin/env bash
# The whole study as one resumable command on one GPU (docs/reproduction.md):
#   preregister -> store -> classifiers -> diagnostic -> policy-features -> vqf -> evaluation ->
#   compare -> summary -> tables
# for two arms, resting poses (the default arm) and the authors' poses, each with its own
# classifier store and policy store. Every step is one of the project's CLIs; scripts/pipeline.sh
# runs the stages it has (its skip rules), this file sequences them per arm.
#
#   BUDGET=full bash scripts/study.sh runs/study        # one GPU, about 30 min (settings below)
#   BUDGET=tiny DEVICE=cpu bash scripts/study.sh /tmp/s  # every stage at smoke size on a CPU
#   CLASSIFIER_ARGS="--batch-size 256 --lr 6e-4" PREREGISTRATION=/tmp/p/prereg.json \
#     STAGES="preregister store classifiers" bash scripts/study.sh /tmp/p  # a trial of other classifier
#                                                  # flags (val only; its own registration file)
#
# Each stage writes its results under OUT as it ends and leaves OUT/.done/STAGE; a rerun skips the
# stages done (rerun = resume; pipeline.sh and the CLIs resume inside a stage). OUT/pipeline_<gpu>.json
# holds wall_s, stage_s (one entry per stage), device_name, commit and the provenance record, updated
# after every stage. The pre-registration (PREREGISTRATION, default results/preregistration.json
# for BUDGET=full, OUT/preregistration.json for tiny) is written from OUT/settings.json when it
# is missing (STAGES=preregister writes it alone, to be committed before the GPU run); the stages
# that read the test split (vqf: the leakage gap; evaluation; compare) refuse to run when the
# run's settings differ from it.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
OUT=${1:?usage: BUDGET=full|tiny bash scripts/study.sh OUT}
BUDGET=${BUDGET:-full}
DEVICE=${DEVICE:-cuda}
ARMS=${ARMS:-resting authors}           # the first is the default arm (summary's top-level keys)
STAGES=${STAGES:-preregister store classifiers diagnostic policy-features vqf evaluation compare summary tables}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} PYTHONUNBUFFERED=1

# Settings; what each stage takes on one GPU is in docs/reproduction.md (the budget table). The arms
# run side by side in every stage that trains or renders (classifiers, policy store, V-QF), and
# every training is capped by a time limit that keeps its best model so far.
case "$BUDGET" in
  full)
    TARGETS=8000 POLICY_TARGETS=50000 SEEDS="0 1 2" BASELINE_SEEDS="0"
    RESTING_MODELS="gmvatr-avg gmvatr view-gcn sv imvp" AUTHORS_MODELS="gmvatr-avg"
    POLICY_MODELS="gmvatr-avg"
    RESTING_VARIANTS="double-n3-posterior:--double --n-step 3 --class-probs"
    AUTHORS_VARIANTS="double-n3-posterior:--double --n-step 3 --class-probs"
    DATASET_ARGS="--difficulty physical"
    MAX_EPOCHS=80 PATIENCE=8 MIN_DELTA=0.002 MIN_EPOCHS=5 CLASSIFIER_TIME_LIMIT=1020
    # channels-last: in NCHW, cuDNN's half-precision batch norm took 59% of a step's device time, 0.9 ms
    # forward and 1.8 ms backward on each 44 MB activation of the 16-channel 60 x 60 layers
    # (docs/reproduction.md, registration 7)
    TRAIN_ARGS="--encoder-blocks 1,1,1,1 --input-transform db --channels-last${CLASSIFIER_ARGS:+ $CLASSIFIER_ARGS}"
    GRADIENT_STEPS=40000 VQF_TIME_LIMIT=120
    VQF_ARGS="--envs 1024 --updates-per-iteration 32 --exploration-steps 240000 --plateau-patience 0"
    DIAG_DRAWS=4 DIAG_VIEW_COUNT=1.27 DIAG_MAX_TARGETS=0 RESAMPLES=10000 SURVEY_SEEDS=1 SURVEYS=100 SURVEY_ARGS=""
    PREREGISTRATION=${PREREGISTRATION:-results/preregistration.json} ;;
  tiny)
    TARGETS=30 POLICY_TARGETS=24 SEEDS="${TINY_SEEDS:-0}" BASELINE_SEEDS="0"
    RESTING_MODELS="gmvatr-avg gmvatr" AUTHORS_MODELS="gmvatr-avg"
    POLICY_MODELS="gmvatr-avg"
    RESTING_VARIANTS="dqn:" AUTHORS_VARIANTS="dqn:"
    DATASET_ARGS="--difficulty physical --rays-per-bin 1 --along-track-rays 1"
    MAX_EPOCHS=1 PATIENCE=10 MIN_DELTA=0.002 MIN_EPOCHS=0 CLASSIFIER_TIME_LIMIT=300
    TRAIN_ARGS="--encoder-blocks 1,1,1,1 --input-transform db${CLASSIFIER_ARGS:+ $CLASSIFIER_ARGS}"
    GRADIENT_STEPS=200 VQF_TIME_LIMIT=300
    VQF_ARGS="--envs 32 --batch-size 64 --learning-starts 256 --eval-every 2048 --exploration-steps 1000"
    DIAG_DRAWS=2 DIAG_VIEW_COUNT=1.27 DIAG_MAX_TARGETS=3 RESAMPLES=200 SURVEY_SEEDS=1 SURVEYS=2
    SURVEY_ARGS="--target-count 4"   # the tiny test split holds 6 targets
    PREREGISTRATION=${PREREGISTRATION:-$OUT/preregistration.json} ;;
  *) echo "error: BUDGET must be full or tiny (got '$BUDGET')" >&2; exit 2 ;;
esac
arm_models() { [ "$1" = authors ] && echo "$AUTHORS_MODELS" || echo "$RESTING_MODELS"; }
# model_seeds MODEL: the training seeds of a classifier (SEEDS for the policy's, BASELINE_SEEDS for the others)
model_seeds() { [[ " $POLICY_MODELS " == *" $1 "* ]] && echo "$SEEDS" || echo "$BASELINE_SEEDS"; }
arm_variants() { [ "$1" = authors ] && echo "$AUTHORS_VARIANTS" || echo "$RESTING_VARIANTS"; }
arm_dataset_args() { [ "$1" = authors ] && echo "$DATASET_ARGS --pose-model authors" || echo "$DATASET_ARGS"; }

mkdir -p "$OUT/.done"
exec 9> "$OUT/.lock"
flock -n 9 || { echo "error: another study.sh is running on $OUT (wait for it, or end it first)" >&2; exit 2; }
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$OUT/study.log"; }
has_stage() { [[ " $STAGES " == *" $1 "* ]]; }
# each_arm FUNC: FUNC ARM for every arm at once; fails when any arm fails.
each_arm() {
  local arm pids=() status=0
  for arm in $ARMS; do "$1" "$arm" & pids+=($!); done
  for pid in "${pids[@]}"; do wait "$pid" || status=1; done
  return $status
}

# The settings of every stage, as JSON (what the pre-registration fixes).
python - "$OUT/settings.json" <<EOF
import json, sys
from sonarsim.core.atomic import atomic_write_json
arm = lambda models, variants, extra: {
    "store": {"targets": $TARGETS, "views": 6, "seed": 0, "dataset_args": extra},
    "classifiers": {"models": models.split(), "seeds": "$SEEDS".split(), "baseline_seeds": "$BASELINE_SEEDS".split(),
                    "baselines": "the models outside the policy's train on baseline_seeds only",
                    "schedule": "cosine; after epoch 2 its epoch budget becomes the epochs run plus what the rest of time_limit_s holds at epoch 2's rate",
                    "train_split": "train",
                    "max_epochs": $MAX_EPOCHS, "patience_epochs": $PATIENCE, "min_delta": $MIN_DELTA,
                    "min_epochs": $MIN_EPOCHS, "time_limit_s": $CLASSIFIER_TIME_LIMIT, "train_args": "$TRAIN_ARGS",
                    "model_selection": "val balanced accuracy (early stopping)"},
    "policy_store": {"targets": $POLICY_TARGETS, "first_target": $TARGETS, "seed": 0,
                     "what": "target indices after the classifiers' store's, same seed and config"},
    "vqf": {"models": "$POLICY_MODELS".split(), "seeds": "$SEEDS".split(), "variants": variants.split("|"),
            "gradient_steps": $GRADIENT_STEPS, "time_limit_s": $VQF_TIME_LIMIT, "extra_args": "$VQF_ARGS",
            "selection": "best val mean return among the variants (learn select-policy)"},
}
settings = {
    "budget": "$BUDGET", "device": "$DEVICE", "arms": "$ARMS".split(), "default_arm": "$ARMS".split()[0],
    "arm": {"resting": arm("$RESTING_MODELS", "$RESTING_VARIANTS", "$DATASET_ARGS"),
            "authors": arm("$AUTHORS_MODELS", "$AUTHORS_VARIANTS", "$DATASET_ARGS --pose-model authors")},
    "diagnostic": {"arm": "$ARMS".split()[0], "model": "gmvatr-avg", "seed": 0, "split": "val", "draws": $DIAG_DRAWS,
                   "view_count": $DIAG_VIEW_COUNT, "max_targets": $DIAG_MAX_TARGETS or None},
    "evaluation": {"split": "test", "views": [1, 2, 3, 4, 5, 6],
                   "comparisons": "V-QF against RAND1, RAND2 masked and unmasked at V-QF's view count, EXH, "
                                  "the confidence stop with the best fixed offset (chosen on val), oracle",
                   "stopping": "V-QF's STOP action; baselines' thresholds and orders chosen on val",
                   "bootstrap_resamples": $RESAMPLES, "bootstrap": "paired, percentile, over targets, pooled over seeds"},
    "tables": {"preset": "paper", "survey_seeds": $SURVEY_SEEDS, "surveys": $SURVEYS, "methods": "available",
               "extra_args": "$SURVEY_ARGS",
               "arm": "$ARMS".split()[0]},
}
atomic_write_json(sys.argv[1], settings)
EOF
GPU=$(python -c 'import re, torch; print(re.sub(r"[^a-z0-9]+", "", torch.cuda.get_device_name(0).lower().replace("nvidia", "").split()[0]) if torch.cuda.is_available() and "'"$DEVICE"'" != "cpu" else "cpu")')
RECORD=$OUT/pipeline_$GPU.json
record() { python scripts/study_record.py --record "$RECORD" --stage "$1" --seconds "$2" --device "$DEVICE"; }
require_preregistration() {
  python -m learn preregister --settings "$OUT/settings.json" --out "$PREREGISTRATION" --check | tee -a "$OUT/study.log"
}
# stage NAME: run stage_NAME unless done; its seconds into RECORD, OUT/.done/NAME last.
stage() {
  local name=$1 t0
  has_stage "$name" || return 0
  if [ -f "$OUT/.done/$name" ]; then log "stage $name: done before, skipped"; return 0; fi
  log "stage $name"
  t0=$(date +%s%N)
  "stage_${name//-/_}"
  record "$name" "$(( ($(date +%s%N) - t0) / 1000000 ))e-3"
  touch "$OUT/.done/$name"
  log "stage $name done"
}
# pipe ARM STAGES [VAR=VALUE ...]: scripts/pipeline.sh's stages on the arm's folder with its settings.
pipe() {
  local arm=$1 stages=$2; shift 2
  env RUN="$OUT/$arm" DATA="$OUT/$arm/store" TARGETS="$TARGETS" DEVICE="$DEVICE" SEEDS="$SEEDS" BASELINE_SEEDS="$BASELINE_SEEDS" \
    MODELS="$(arm_models "$arm")" POLICY_MODELS="$POLICY_MODELS" TEST_FEATURE_MODELS="$(arm_models "$arm")" \
    DATASET_ARGS="$(arm_dataset_args "$arm")" \
    MAX_EPOCHS="$MAX_EPOCHS" PATIENCE="$PATIENCE" MIN_DELTA="$MIN_DELTA" MIN_EPOCHS="$MIN_EPOCHS" \
    TRAIN_ARGS="$TRAIN_ARGS --no-test-eval --time-limit $CLASSIFIER_TIME_LIMIT" GRADIENT_STEPS="$GRADIENT_STEPS" \
    VQF_ARGS="$VQF_ARGS" VQF_TIME_LIMIT="$VQF_TIME_LIMIT" VQF_VARIANTS="$(arm_variants "$arm")" \
    RESAMPLES="$RESAMPLES" SURVEY_SEEDS="$SURVEY_SEEDS" SURVEYS="$SURVEYS" SURVEY_ARGS="$SURVEY_ARGS" STAGES="$stages" "$@" \
    bash scripts/pipeline.sh
}

stage_preregister() {
  if [ -f "$PREREGISTRATION" ]; then require_preregistration
  else python -m learn preregister --settings "$OUT/settings.json" --out "$PREREGISTRATION" | tee -a "$OUT/study.log"; fi
}
stage_store() { for arm in $ARMS; do pipe "$arm" dataset; done; }
# The classifiers of one arm: one `learn train-group` process per (model, seed), all side by side, so
# that every run gets an even share of the device (a group's runs take their steps in turn, so a
# run in a group of three would get a third of the epochs of a run alone within the same time
# limit) where train-group exists, else pipeline.sh's per-process `learn train` loop (same outputs:
# seedS/classifiers/MODEL.pt and its sidecar).
train_classifiers() {
  local arm=$1 model seed pids=() status=0
  if python -m learn train-group --help > /dev/null 2>&1; then
    for model in $(arm_models "$arm"); do for seed in $(model_seeds "$model"); do
      python -m learn train-group --models "$model" --seeds "$seed" --data "$OUT/$arm/store" \
        --out-dir "$OUT/$arm" --train-split train --epochs "$MAX_EPOCHS" --patience "$PATIENCE" --min-delta "$MIN_DELTA" \
        --min-epochs "$MIN_EPOCHS" --resume --device "$DEVICE" --no-progress $TRAIN_ARGS --no-test-eval \
        --time-limit "$CLASSIFIER_TIME_LIMIT" > "$OUT/$arm/train-group-$model-s$seed.log" 2>&1 & pids+=($!)
    done; done
    for pid in "${pids[@]}"; do wait "$pid" || status=1; done
    return $status
  else
    pipe "$arm" classifiers TRAIN_SPLIT=train
  fi
}
stage_classifiers() { each_arm train_classifiers; }
stage_diagnostic() {
  local arm=${ARMS%% *} limit=()
  [ "$DIAG_MAX_TARGETS" = 0 ] || limit=(--max-targets "$DIAG_MAX_TARGETS")
  python -m learn diagnose --checkpoint "$OUT/$arm/seed0/classifiers/gmvatr-avg.pt" --data "$OUT/$arm/store" \
    --split val --draws "$DIAG_DRAWS" --view-count "$DIAG_VIEW_COUNT" --resamples "$(( RESAMPLES < 2000 ? RESAMPLES : 2000 ))" \
    "${limit[@]}" \
    --device "$DEVICE" --no-progress --out "$OUT/diagnostic.json" > "$OUT/diagnostic.log" 2>&1
}
# One render of each arm's policy store, encoded by every (policy model, seed) classifier; the
# tables land where pipeline.sh's features stage looks for train-policy tables (it then skips them).
policy_features() {
  local arm=$1 seed model checkpoints=() outs=()
  for seed in $SEEDS; do for model in $POLICY_MODELS; do
    checkpoints+=("$OUT/$arm/seed$seed/classifiers/$model.pt")
    outs+=("$OUT/$arm/seed$seed/features/$model.train-policy-features.npz")
  done; done
  python -m learn policy-features --checkpoint "${checkpoints[@]}" --data "$OUT/$arm/store" --targets "$POLICY_TARGETS" \
    --seed-offset "$TARGETS" --out "${outs[@]}" --work "$OUT/$arm/policy-store.parts" --device "$DEVICE" --no-progress \
    > "$OUT/$arm/policy-features.log" 2>&1
  pipe "$arm" features FEATURE_SPLITS="train-policy val"
}
stage_policy_features() { each_arm policy_features; }
# V-QF reads the test tables for its leakage record (policy_train_vs_test_gap) only: after the check.
vqf() { pipe "$1" features FEATURE_SPLITS=test && pipe "$1" policies VQF_VARIANT_SEEDS="$SEEDS"; }
stage_vqf() { require_preregistration; each_arm vqf; }
evaluation() { pipe "$1" evaluate; }
stage_evaluation() { require_preregistration; each_arm evaluation; }
compare() { pipe "$1" compare; }
stage_compare() { require_preregistration; each_arm compare; }
stage_summary() {
  local arm arms=()
  for arm in $ARMS; do arms+=(--arm "$arm=$OUT/$arm"); done
  python -m learn summary --runs "$OUT/${ARMS%% *}" "${arms[@]}" --out "$OUT/summary.json" --resamples "$RESAMPLES" \
    | tee -a "$OUT/study.log"
}
# Tables I and II on each training seed's own assets of the default arm (pipeline.sh's survey stage).
stage_tables() { pipe "${ARMS%% *}" survey; }

log "study: budget $BUDGET, device $DEVICE, arms [$ARMS], stages [$STAGES], commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
for name in $STAGES; do stage "$name"; done
log "study done: $OUT/summary.json, $RECORD (copy summary.json to results/summary.json)"
