#!/usr/bin/env bash
# scripts/pipeline.sh on a machine whose commands are time-boxed and from which only one folder
# comes back: the pipeline runs in a process session of its own (it outlives the command that
# started it) and every command waits on it for a while, then packs what is done into BACK.
#
#   BACK=out bash scripts/pipeline_detached.sh start 560   # time the dataset job (its store kept for
#                                                          # the pipeline), start the pipeline, wait
#   BACK=out bash scripts/pipeline_detached.sh wait 560    # a later command: wait again, pack again
#   BACK=out bash scripts/pipeline_detached.sh more        # the pieces of the last pack not yet sent
#   BACK=out RESTORE_DIR=DIR bash scripts/pipeline_detached.sh policies   # a later lease (below)
#   BACK=out bash scripts/pipeline_detached.sh resume 560   # RUN already holds classifiers and tables
#
# Each waits until the pipeline is done or WAIT_S seconds (default 560) have passed, then packs
# RUN without feature tables and resume states into pieces of 15 MiB (run.tgz.part-*; with three
# seeds the run is about 75 MB, most of it the per-target test evaluations) and writes into BACK
# BACK/feat0.tgz (seed 0's test tables, which scripts/ship_assets.sh needs), BACK/bank.tgz (the
# survey-view bank of seed 0's SV classifier, `planning survey-views`, made beside V-QF),
# BACK/logs.tgz, from `start` BACK/dataset.tgz (benchmarks/dataset_job.py's JSON and log), and as
# many pieces as fit in BACK_MB MiB (default 45, under what one call brings back); BACK/pending.txt
# lists the rest, which `more` sends. Unpack with `cat run.tgz.part-* | tar xzf -` where RUN's
# parent is, and `tar xzf` the others.
# The CUDA tests (`pytest -m gpu`) run beside the classifiers unless GPU_TESTS=0. LAST_STAGE=features
# stops after the feature tables and the bank (the policies then run in a later lease).
#
# A lease split in two: `start` with LAST_STAGE=features ends after the classifiers' feature tables;
# their checkpoints (RUN/seedS/classifiers, packed where RUN's parent is into DIR/run.tgz.part-*) are
# carried to a later lease, where `policies` restores them (RESTORE_DIR), renders the store again,
# exports the feature tables and trains the policies in the foreground (one command), then packs
# RUN/seedS/policies, RUN/seedS/features (the tables that `learn compare` reads) and the logs into
# pieces as above (`more` sends the rest), so that the comparisons can run elsewhere.
#
# `resume` starts, detached like `start`, the STAGES (default "policies compare summary") of a RUN
# that already holds the classifiers and their feature tables (carried in from an earlier lease:
# no store is needed), from a copy of the code taken at the start (WORK/code), so that a later
# command that refreshes the working tree does not change the code of a job in flight; then it and
# each `wait` pack as above.
#
# Every setting of scripts/pipeline.sh passes through (its defaults apply). This run, time-boxed for
# a short lease, took 9 min 34 s of one H100 after the dataset job (results/pipeline-h100/):
#   SEEDS="0 1 2" POLICY_MODELS="gmvatr-avg gmvatr" MAX_EPOCHS=8 \
#   TRAIN_ARGS="--encoder-blocks 1,1,1,1 --time-limit 250" VQF_TIME_LIMIT=120 VQF_JOBS=6 \
#   VQF_VARIANTS="double-n3-posterior:--double --n-step 3 --class-probs" \
#   VQF_ARGS="--exploration-steps 400000 --eval-every 100000" BACK=out bash scripts/pipeline_detached.sh start
# Its 8-epoch cap was also the length of the cosine schedule, which annealed the classifiers before
# they learned; a capped run should add --constant-lr to TRAIN_ARGS (and as many epochs as fit, about
# 24 s each with 15 trainings sharing the card).
set -uo pipefail
MODE=${1:?usage: BACK=DIR bash scripts/pipeline_detached.sh start|resume|wait|more|policies [WAIT_S]}
WAIT_S=${2:-560}
BACK=${BACK:?set BACK to the folder that comes back}
export DATA=${DATA:-/tmp/pipeline-store} RUN=${RUN:-/tmp/pipeline-run}
export TARGETS=${TARGETS:-8000} DEVICE=${DEVICE:-cuda} PYTHONUNBUFFERED=1
WORK=${WORK:-$RUN.work}   # the detached job's logs, bank and DONE mark
T0=$(date +%s)
mkdir -p "$BACK"

split_pieces() {  # stdin (a tar.gz of RUN) into WORK/run.tgz.part-* of 15 MiB, all of them pending
  rm -f "$WORK"/run.tgz.part-* "$BACK"/run.tgz.part-*
  split -b 15M - "$WORK/run.tgz.part-"
  ls "$WORK"/run.tgz.part-* > "$WORK/pending.txt"
}

pack() {
  [ -d "$RUN" ] || return 0
  local parent name; parent=$(dirname "$RUN"); name=$(basename "$RUN")
  tar czf - --exclude='*.resume.pt' --exclude='*.npz' -C "$parent" "$name" | split_pieces
  if ls "$RUN"/seed0/features/*.test-features.npz > /dev/null 2>&1; then
    (cd "$parent" && tar czf "$BACK/feat0.tgz" "$name"/seed0/features/*.test-features.npz)
  fi
  (cd "$WORK" && tar czf "$BACK/logs.tgz" ./*.log)
  if [ -f "$WORK/sv.survey-views.npz" ]; then (cd "$WORK" && tar czf "$BACK/bank.tgz" sv.survey-views.npz survey_views.md); fi
  send_pieces
}

send_pieces() {  # copy pending pieces into BACK while BACK stays within BACK_MB MiB
  local budget=$(( ${BACK_MB:-45} * 1024 * 1024 )) used piece size rest=()
  [ -f "$WORK/pending.txt" ] || { echo "nothing pending: run start or wait first" >&2; return 1; }
  used=$(du -sb "$BACK" | cut -f1)
  while read -r piece; do
    size=$(stat -c %s "$piece")
    if [ ${#rest[@]} -eq 0 ] && [ $(( used + size )) -le "$budget" ]; then
      cp "$piece" "$BACK/"; used=$(( used + size ))
    else
      rest+=("$piece")
    fi
  done < "$WORK/pending.txt"
  printf '%s\n' "${rest[@]}" | sed '/^$/d' > "$WORK/pending.txt"
  if [ -s "$WORK/pending.txt" ]; then
    sed 's|.*/||' "$WORK/pending.txt" > "$BACK/pending.txt"
    echo "pieces still to send (\`$0 more\`): $(tr '\n' ' ' < "$BACK/pending.txt")"
  else
    rm -f "$BACK/pending.txt"
  fi
}

bank() {  # the survey-view bank of seed 0's SV classifier, from an assets folder of seed 0's files
  local A=$WORK/assets t
  rm -rf "$A"; PLOTS=0 bash scripts/ship_assets.sh "$RUN/seed0" "$A" > "$WORK/bank-assets.log" 2>&1 \
    || { echo "survey-view bank: assets folder failed (bank-assets.log)" >> "$WORK/times.log"; return 1; }
  t=$(date +%s)
  python -m planning survey-views --assets "$A" --device "$DEVICE" ${BANK_ROWS:+--rows "$BANK_ROWS"} \
    --out "$WORK/sv.survey-views.npz" --report "$WORK/survey_views.md" --no-progress > "$WORK/survey-views.log" 2>&1
  echo "survey-view bank: rc $? in $(( $(date +%s) - t )) s, $(date -u +%T)" >> "$WORK/times.log"
}

work() {  # the detached job
  echo "work: start $(date -u +%T)" > "$WORK/times.log"
  STAGES="dataset" bash scripts/pipeline.sh
  if [ "${GPU_TESTS:-1}" != 0 ]; then
    (bash scripts/gpu_tests.sh > "$WORK/gpu-tests.log" 2>&1; echo "gpu tests: rc $?, $(date -u +%T)" >> "$WORK/times.log") &
  fi
  STAGES="classifiers evaluate features" bash scripts/pipeline.sh
  echo "work: feature tables done $(date -u +%T)" >> "$WORK/times.log"
  [ "${BANK:-1}" = 0 ] || bank &   # BANK=0: no bank here (make it elsewhere, `planning survey-views`)
  # LAST_STAGE=features ends the job here (a lease split in two: the policies go in a later one,
  # which restores this run with RESTORE_DIR and re-exports the feature tables)
  [ "${LAST_STAGE:-summary}" = features ] || STAGES="policies compare summary" bash scripts/pipeline.sh
  wait
  echo "work: done $(date -u +%T)" >> "$WORK/times.log"; touch "$WORK/DONE"
}

pack_policies() {  # the policies, feature tables and logs of RUN, into pieces
  local parent name; parent=$(dirname "$RUN"); name=$(basename "$RUN")
  (cd "$parent" && tar czf - "$name"/seed*/policies "$name"/seed*/features "$name"/*.log "$name"/wall_s.txt \
     "$name"/seed*/*.log) | split_pieces
  send_pieces
}

wait_and_pack() {
  while [ ! -f "$WORK/DONE" ] && [ $(( $(date +%s) - T0 )) -lt "$WAIT_S" ]; do
    sleep 15; tail -n 1 "$RUN/pipeline.log" 2>/dev/null
  done
  cat "$WORK/times.log" 2>/dev/null; pack; ls -l "$BACK"
}

case $MODE in
  start)
    mkdir -p "$WORK"; rm -f "$WORK/DONE"
    # the job's store is the pipeline's (the same arguments) unless DATASET_ARGS asks for another
    keep=(); [ -n "${DATASET_ARGS:-}" ] || keep=(--store "$DATA" --keep)
    python benchmarks/dataset_job.py --targets "$TARGETS" --views 6 --device "$DEVICE" "${keep[@]}" \
      --out-dir "$WORK" > "$WORK/dataset-job.log" 2>&1
    tail -n 3 "$WORK/dataset-job.log"
    (cd "$WORK" && tar czf "$BACK/dataset.tgz" dataset-job.log dataset_*.json)
    setsid nohup bash "$0" work > "$WORK/work.log" 2>&1 < /dev/null &
    wait_and_pack ;;
  resume)
    mkdir -p "$WORK"; rm -f "$WORK/DONE"
    rm -rf "$WORK/code" && mkdir -p "$WORK/code"
    tar cf - --exclude=./.git --exclude=./.gpu --exclude=./runs . | tar xf - -C "$WORK/code"
    (cd "$WORK/code" && setsid nohup bash scripts/pipeline_detached.sh work-resumed > "$WORK/work.log" 2>&1 < /dev/null &)
    wait_and_pack ;;
  work-resumed)
    echo "work: resumed $(date -u +%T), stages ${STAGES:-policies compare summary}" > "$WORK/times.log"
    STAGES=${STAGES:-policies compare summary} bash scripts/pipeline.sh
    echo "work: done, rc $? $(date -u +%T)" >> "$WORK/times.log"; touch "$WORK/DONE" ;;
  wait) wait_and_pack ;;
  more) send_pieces; ls -l "$BACK" ;;
  policies)
    mkdir -p "$WORK"
    : "${RESTORE_DIR:?set RESTORE_DIR to the folder of the earlier lease run.tgz.part-* (classifiers)}"
    STAGES="dataset features policies" bash scripts/pipeline.sh > "$WORK/policies.log" 2>&1
    echo "policies: rc $? after $(( $(date +%s) - T0 )) s"; tail -n 5 "$WORK/policies.log"
    cp "$WORK/policies.log" "$BACK/"; pack_policies; ls -l "$BACK" ;;
  work) work ;;
  *) echo "error: unknown mode $MODE (start, resume, wait, more, policies)" >&2; exit 2 ;;
esac
