#!/usr/bin/env bash
# The learning claims end to end, on one GPU, for several training seeds:
#   dataset -> every classifier x every seed (early stopped, on the train split's train-fit part)
#   -> test evaluation -> feature tables (train-policy, val, test) -> V-QF variants x every seed
#   (on train-policy, selected on val) -> paired comparisons on test -> the survey tables on every
#   seed's own assets -> RUN/summary.json.
# Every step is one of the project's CLIs; this file only sequences them. Each unit of work is
# skipped when its output exists, and classifier runs continue from their last epoch
# (`learn train --resume`), so the script can be started again after any interruption and
# carries on. Small files are written as it goes: RUN/pipeline.log (stages), RUN/wall_s.txt (wall
# time of each unit), RUN/seedS/... (checkpoints, sidecars, evaluations, comparisons).
#
#   DATA=/tmp/store RUN=runs/issue20 bash scripts/pipeline.sh                  # everything, cuda
#   DATA=/tmp/store RUN=runs/issue20 STAGES="policies compare summary" bash scripts/pipeline.sh
#   DATA=/tmp/s60 RUN=/tmp/r TARGETS=60 DEVICE=cpu SEEDS=0 MAX_EPOCHS=1 GRADIENT_STEPS=200 \
#     VQF_ARGS="--envs 32 --batch-size 64 --learning-starts 256 --eval-every 2048 --exploration-steps 1000" \
#     bash scripts/pipeline.sh                                                  # a smoke run on a CPU
#
# To carry a run to another machine, copy RUN (the feature tables and resume states can be left
# out: the store renders again to the same bytes and the tables are exported again), then run the
# same command there.
set -euo pipefail
DATA=${DATA:?set DATA to the dataset store folder}
RUN=${RUN:?set RUN to the output folder}
TARGETS=${TARGETS:-8000}
DEVICE=${DEVICE:-cuda}
SEEDS=${SEEDS:-0 1 2}
MODELS=${MODELS:-gmvatr-avg gmvatr view-gcn sv imvp}
POLICY_MODELS=${POLICY_MODELS:-gmvatr-avg gmvatr view-gcn}   # classifiers that get their own V-QF
BASELINE_SEEDS=${BASELINE_SEEDS:-$SEEDS}   # the seeds that train the classifiers outside POLICY_MODELS
TEST_FEATURE_MODELS=${TEST_FEATURE_MODELS:-}   # more classifiers whose test table keeps its features (survey rows)
STAGES=${STAGES:-dataset classifiers evaluate features policies compare survey summary}
DATASET_ARGS=${DATASET_ARGS:-}          # extra `sonarsim dataset` flags (default: the default physics)
MAX_EPOCHS=${MAX_EPOCHS:-150}           # upper bound; runs stop on a validation plateau first
PATIENCE=${PATIENCE:-10}                # epochs without a val balanced-accuracy rise > MIN_DELTA
MIN_DELTA=${MIN_DELTA:-0.002}
MIN_EPOCHS=${MIN_EPOCHS:-0}             # no plateau stop before this epoch (small stores start flat)
TRAIN_SPLIT=${TRAIN_SPLIT:-train-fit}   # train-fit (the train split less the policy's holdout) or train
                                        # (scripts/study.sh: the policy has a store of its own)
TRAIN_ARGS=${TRAIN_ARGS:---encoder-blocks 1,1,1,1}   # as the difficulty runs (results/performance)
CLASSIFIER_JOBS=${CLASSIFIER_JOBS:-15}  # trainings at once on the one device
GRADIENT_STEPS=${GRADIENT_STEPS:-100000}
VQF_ARGS=${VQF_ARGS:-}                  # extra train-policy flags for every variant
VQF_TIME_LIMIT=${VQF_TIME_LIMIT:-}      # seconds per V-QF run (keeps the best policy so far)
VQF_JOBS=${VQF_JOBS:-3}                 # V-QF processes at once (one group per variant)
VQF_GROUP=${VQF_GROUP:-1}               # 0: one process per V-QF run instead of one group per variant
# V-QF variants, NAME:flags separated by '|'; select-policy keeps, per classifier and seed, the one
# with the best validation return (the test split plays no part in the choice).
VQF_VARIANTS=${VQF_VARIANTS:-dqn:|double-n3:--double --n-step 3|double-n3-posterior:--double --n-step 3 --class-probs}
VQF_VARIANT_SEEDS=${VQF_VARIANT_SEEDS:-$SEEDS}   # e.g. "0": seeds 1 and 2 train only the variant seed 0 chose
RESAMPLES=${RESAMPLES:-10000}
FEATURE_SPLITS=${FEATURE_SPLITS:-test train-policy val}   # splits the features stage exports (scripts/study.sh
                                         # exports test apart, after its pre-registration check)
SURVEY_SEEDS=${SURVEY_SEEDS:-3}          # survey tables of each training seed: survey seeds x surveys
SURVEYS=${SURVEYS:-100}
SURVEY_ARGS=${SURVEY_ARGS:-}             # extra `planning evaluate` flags (e.g. --target-count on a tiny store)
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}   # many runs share the host's cores
export PYTHONUNBUFFERED=1

mkdir -p "$RUN"
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$RUN/pipeline.log"; }
# timed NAME LOGFILE CMD...: run CMD, its output to LOGFILE, its wall time to wall_s.txt; a
# failure leaves RUN/failed/NAME (the stage reports it) and does not stop the other units.
timed() {
  local name=$1 logfile=$2; shift 2
  local t0; t0=$(date +%s%N)
  if "$@" > "$logfile" 2>&1; then
    echo "$name $(( ($(date +%s%N) - t0) / 1000000 )) ms" >> "$RUN/wall_s.txt"
  else
    mkdir -p "$RUN/failed"; tail -n 3 "$logfile" > "$RUN/failed/$name"
  fi
}
# limited N CMD...: start CMD in the background once fewer than N jobs run.
limited() { local n=$1; shift; while [ "$(jobs -rp | wc -l)" -ge "$n" ]; do wait -n || true; done; "$@" & }
finish_stage() {
  wait
  if [ -d "$RUN/failed" ] && [ -n "$(ls -A "$RUN/failed")" ]; then
    log "stage $1: failed units: $(ls "$RUN/failed" | tr '\n' ' ')(see RUN/failed/ and their logs)"; exit 1
  fi
  log "stage $1 done"
}

rm -rf "$RUN/failed"
for seed in $SEEDS; do mkdir -p "$RUN/seed$seed/classifiers" "$RUN/seed$seed/features" "$RUN/seed$seed/policies"; done
has_stage() { [[ " $STAGES " == *" $1 "* ]]; }
# seed_models SEED: the classifiers of MODELS that SEED trains (POLICY_MODELS always, the others on BASELINE_SEEDS)
seed_models() {
  local model models=""
  for model in $MODELS; do
    [[ " $POLICY_MODELS " == *" $model "* || " $BASELINE_SEEDS " == *" $1 "* ]] && models+="$model "
  done
  echo "$models"
}

if has_stage dataset; then
  log "dataset: $TARGETS targets x 6 views on $DEVICE (finishes a store begun with the same arguments)"
  timed dataset "$RUN/dataset.log" python -m sonarsim dataset --out "$DATA" --targets "$TARGETS" --views 6 --seed 0 \
    --device "$DEVICE" --no-progress $DATASET_ARGS
  finish_stage dataset
fi

if has_stage classifiers; then
  log "classifiers: [$MODELS] x seeds [$SEEDS] on $TRAIN_SPLIT, <= $MAX_EPOCHS epochs, patience $PATIENCE"
  for seed in $SEEDS; do for model in $(seed_models "$seed"); do
    out=$RUN/seed$seed/classifiers/$model.pt
    [ -f "${out%.pt}.json" ] && continue
    limited "$CLASSIFIER_JOBS" timed "train-$model-s$seed" "$RUN/seed$seed/$model.train.log" \
      python -m learn train --model "$model" --data "$DATA" --out "$out" --train-split "$TRAIN_SPLIT" \
        --epochs "$MAX_EPOCHS" --patience "$PATIENCE" --min-delta "$MIN_DELTA" --min-epochs "$MIN_EPOCHS" --resume \
        --device "$DEVICE" --seed "$seed" --no-progress $TRAIN_ARGS
  done; done
  finish_stage classifiers
fi

if has_stage evaluate; then
  log "evaluation of every classifier on the test split"
  for seed in $SEEDS; do
    S=$RUN/seed$seed
    for model in $(seed_models "$seed"); do
      [ -f "$S/$model.test.json" ] || limited 8 timed "eval-$model-s$seed" "$S/$model.test.log" \
        python -m learn evaluate --checkpoint "$S/classifiers/$model.pt" --data "$DATA" --split test \
          --device "$DEVICE" --no-progress --json "$S/$model.test.json"
    done
    if [[ " $(seed_models "$seed") " == *" sv "* ]] && [ ! -f "$S/sv-or.test.json" ]; then
      limited 8 timed "eval-sv-or-s$seed" "$S/sv-or.test.log" python -m learn evaluate \
        --checkpoint "$S/classifiers/sv.pt" --data "$DATA" --split test --fusion or --device "$DEVICE" \
        --no-progress --json "$S/sv-or.test.json"
    fi
  done
  finish_stage evaluate
fi

# export SEED MODEL SPLIT EXTRA: one feature table, written under a temporary name then moved.
export_table() {
  local S=$RUN/seed$1 out=$RUN/seed$1/features/$2.$3-features.npz
  timed "export-$2-$3-s$1" "$S/$2.$3.export.log" bash -c \
    "python -m learn export-features --checkpoint '$S/classifiers/$2.pt' --data '$DATA' --split $3 $4 \
       --device '$DEVICE' --no-progress --out '$out.tmp' && mv '$out.tmp' '$out'"
}
if has_stage features; then
  log "feature tables: test for every classifier; train-policy and val for [$POLICY_MODELS]"
  for seed in $SEEDS; do
    for model in $(seed_models "$seed"); do
      [[ " $FEATURE_SPLITS " == *" test "* ]] || continue
      extra=""; [[ " $POLICY_MODELS ${TEST_FEATURE_MODELS:-} " == *" $model "* ]] || extra="--no-features"
      [ -f "$RUN/seed$seed/features/$model.test-features.npz" ] || limited 8 export_table "$seed" "$model" test "$extra"
    done
    for model in $POLICY_MODELS; do for split in train-policy val; do
      [[ " $FEATURE_SPLITS " == *" $split "* ]] || continue
      [ -f "$RUN/seed$seed/features/$model.$split-features.npz" ] || \
        limited 8 export_table "$seed" "$model" "$split" --no-subset-probs
    done; done
  done
  finish_stage features
fi

# train_group VARIANT SEED:MODEL...: one V-QF group (`learn train-policy` with one classifier, table
# set, --out and --seed per member, trained at once: learn/rl/dqn_group.py) of the variant (NAME:flags)
# for every member whose run has no sidecar and whose seed has no selected policy, in the background.
train_group() {
  local variant=$1; shift
  local name=${variant%%:*} flags=${variant#*:} member seed model S F out tag
  local classifiers=() trains=() vals=() tests=() outs=() seeds=()
  for member in "$@"; do
    seed=${member%%:*}; model=${member#*:}
    S=$RUN/seed$seed; F=$S/features/$model; out=$S/policies/vqf-$model.$name.pt
    [ -f "$S/policies/vqf-$model.json" ] || [ -f "${out%.pt}.json" ] && continue
    classifiers+=("$S/classifiers/$model.pt"); trains+=("$F.train-policy-features.npz"); vals+=("$F.val-features.npz")
    tests+=("$F.test-features.npz"); outs+=("$out"); seeds+=("$seed")
  done
  [ ${#outs[@]} -gt 0 ] || return 0
  tag=$name-s$(printf '%s\n' "${seeds[@]}" | sort -u | paste -sd-)   # e.g. double-n3-s1-2
  local first=0 count=${#outs[@]} i
  [ "$VQF_GROUP" = 1 ] || count=1   # VQF_GROUP=0: one process per run
  while [ "$first" -lt ${#outs[@]} ]; do
    i=$first; [ "$count" = 1 ] && tag=$name-$(basename "${outs[$i]%%.*}")-s${seeds[$i]}
    limited "$VQF_JOBS" timed "vqf-$tag" "$RUN/vqf-$tag.train.log" \
      python -m learn train-policy --classifier "${classifiers[@]:i:count}" --features-train "${trains[@]:i:count}" \
        --features-val "${vals[@]:i:count}" --features-test "${tests[@]:i:count}" --out "${outs[@]:i:count}" \
        --seed "${seeds[@]:i:count}" --gradient-steps "$GRADIENT_STEPS" --device "$DEVICE" --no-progress \
        ${VQF_TIME_LIMIT:+--time-limit "$VQF_TIME_LIMIT"} $flags $VQF_ARGS
    first=$(( first + count ))
  done
}
# select_policies SEED_LIST MODEL [VARIANT ...]: vqf-MODEL.pt of each seed, the best validation return
# among its variants' runs (`learn select-policy`).
select_policies() {
  local seeds=$1 model=$2; shift 2
  local seed variant S candidates
  for seed in $seeds; do
    S=$RUN/seed$seed
    [ -f "$S/policies/vqf-$model.json" ] && continue
    candidates=(); for variant in "$@"; do candidates+=("$S/policies/vqf-$model.${variant%%:*}.pt"); done
    python -m learn select-policy --candidates "${candidates[@]}" --out "$S/policies/vqf-$model.pt" \
      | tee "$S/vqf-$model.select.log"
  done
}
if has_stage policies; then
  IFS='|' read -r -a variants <<< "$VQF_VARIANTS"
  # Seeds of SEEDS that train every variant; each other seed trains, per classifier, only the variant
  # that the first of them selected on its validation split (fewer runs, the choice still on val).
  variant_seeds=""; other_seeds=""
  for seed in $SEEDS; do
    if [[ " $VQF_VARIANT_SEEDS " == *" $seed "* ]]; then variant_seeds+="$seed "; else other_seeds+="$seed "; fi
  done
  variant_seeds=${variant_seeds% }; other_seeds=${other_seeds% }
  [ -n "$variant_seeds" ] || { log "stage policies: VQF_VARIANT_SEEDS [$VQF_VARIANT_SEEDS] holds none of SEEDS [$SEEDS]"; exit 2; }
  log "V-QF: [$POLICY_MODELS] x seeds [$variant_seeds] x ${#variants[@]} variants${other_seeds:+, seeds [$other_seeds] x the variant selected}, $GRADIENT_STEPS gradient steps (or a val plateau), one group per variant"
  members=(); for seed in $variant_seeds; do for model in $POLICY_MODELS; do members+=("$seed:$model"); done; done
  for variant in "${variants[@]}"; do train_group "$variant" "${members[@]}"; done
  finish_stage policies-training
  for model in $POLICY_MODELS; do select_policies "$variant_seeds" "$model" "${variants[@]}"; done
  if [ -n "$other_seeds" ]; then
    first=${variant_seeds%% *}
    declare -A chosen=()
    for model in $POLICY_MODELS; do
      # the selected run's file is vqf-MODEL.NAME.pt: its variant is NAME
      name=$(python -c 'import json, sys; print(json.load(open(sys.argv[1]))["selection"]["selected"].split(".")[-2])' \
        "$RUN/seed$first/policies/vqf-$model.json")
      for variant in "${variants[@]}"; do [ "${variant%%:*}" = "$name" ] && chosen[$model]=$variant; done
      [ -n "${chosen[$model]:-}" ] || { log "stage policies: seed $first selected $name for $model, not in VQF_VARIANTS"; exit 2; }
      log "V-QF $model: seeds [$other_seeds] train $name (selected on seed $first's validation split)"
    done
    for variant in "${variants[@]}"; do
      members=()
      for model in $POLICY_MODELS; do
        [ "${chosen[$model]}" = "$variant" ] || continue
        for seed in $other_seeds; do members+=("$seed:$model"); done
      done
      [ ${#members[@]} -eq 0 ] || train_group "$variant" "${members[@]}"
    done
    finish_stage policies-training-selected
    for model in $POLICY_MODELS; do select_policies "$other_seeds" "$model" "${chosen[$model]}"; done
  fi
  log "stage policies done"
fi

if has_stage compare; then
  log "paired comparisons on the test split (choices on val), $RESAMPLES bootstrap resamples"
  for seed in $SEEDS; do for model in $POLICY_MODELS; do
    S=$RUN/seed$seed; F=$S/features/$model
    no_avg=""; [ "$model" = gmvatr-avg ] && [ -f "$S/features/gmvatr.test-features.npz" ] && \
      no_avg="--no-avg-features-test $S/features/gmvatr.test-features.npz"
    [ -f "$S/paired-$model.json" ] || limited 4 timed "compare-$model-s$seed" "$S/paired-$model.log" \
      python -m learn compare --policy "$S/policies/vqf-$model.pt" --features-val "$F.val-features.npz" \
        --features-test "$F.test-features.npz" --features-fit "$F.train-policy-features.npz" $no_avg \
        --json "$S/paired-$model.json" --resamples "$RESAMPLES" --seed "$seed" --device "$DEVICE"
    # the table of `learn report` (RAND1, RAND2, EXH, oracle beside V-QF)
    [ -f "$S/vqf-$model.test.json" ] || limited 4 timed "evaluate-vqf-$model-s$seed" "$S/vqf-$model.test.log" \
      python -m learn evaluate-policy --policy "$S/policies/vqf-$model.pt" --features "$F.test-features.npz" \
        --baselines --device "$DEVICE" --no-progress --json "$S/vqf-$model.test.json"
  done; done
  finish_stage compare
fi

# The survey Tables I and II on each training seed's own classifiers and policies (its files
# copied into RUN/seedS/assets by scripts/ship_assets.sh, those of every classifier whose test table
# the seed has), replayed test views, every row those files allow (`--methods available`). The
# Single Pass LM row classifies the survey-line crops where the seed has a survey-view bank
# (RUN/seedS/features/sv.survey-views.npz, `planning survey-views`), else the closest OID leg's view.
if has_stage survey; then
  log "survey tables on each seed's own assets ($SURVEY_SEEDS survey seeds x $SURVEYS surveys)"
  for seed in $SEEDS; do
    S=$RUN/seed$seed
    [ -f "$S/survey/evaluation.json" ] && continue
    kinds=""; for model in $MODELS; do [ -f "$S/features/$model.test-features.npz" ] && kinds+="$model "; done
    rm -rf "$S/assets"
    KINDS="$kinds" PLOTS=0 bash scripts/ship_assets.sh "$S" "$S/assets" > "$S/assets.log" 2>&1 \
      || { log "seed $seed: assets failed ($S/assets.log)"; mkdir -p "$RUN/failed"; touch "$RUN/failed/survey-s$seed"; continue; }
    timed "survey-s$seed" "$S/survey.log" python -m planning evaluate --preset paper --seeds "$SURVEY_SEEDS" \
      --surveys "$SURVEYS" --assets "$S/assets" --methods available --out "$S/survey" --no-plots --no-progress $SURVEY_ARGS
  done
  finish_stage survey
fi

if has_stage summary; then
  python -m learn summary --runs "$RUN" --out "$RUN/summary.json" --resamples "$RESAMPLES" | tee -a "$RUN/pipeline.log"
  python -m learn report --run "$RUN" --out "$RUN/report" | tee -a "$RUN/pipeline.log"
  log "stage summary done: $RUN/summary.json (copy it to results/reproduction/summary.json)"
fi
