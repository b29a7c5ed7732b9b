#!/usr/bin/env bash
# V-QF on the physical preset at CPU scale, with no leakage: each policy trains on a store its
# classifier never saw. One unit per training seed S (GMVATR + AVG trained with seed S, V-QF and its
# comparisons seeded S); about 55 min a seed on 2 CPU cores (its three V-QF variants at once), and a
# seed whose files exist is skipped, so an interrupted run resumes. From the repository root:
#   STORES=/tmp/cpustores bash results/policy-cpu/make.sh
#   STORES: physical-8000 (seed 0, the classifiers' store) and physical-seed1 (seed 1, held out)
#   CHECKPOINT0: seed 0's GMVATR + AVG, 40 epochs on physical-8000 (results/headroom-cpu/physical-e40full.*)
#   SEED_CHECKPOINTS: the folder of seeds 1 and 2's (results/seeds-cpu/make.sh's WORK)
set -euo pipefail
STORES=${STORES:-/tmp/cpustores}
CHECKPOINT0=${CHECKPOINT0:-/tmp/full40/physical-e40.gmvatr-avg.pt}
SEED_CHECKPOINTS=${SEED_CHECKPOINTS:-/tmp/seedscpu}
WORK=${WORK:-/tmp/vqfcpu}
HERE=$(cd "$(dirname "$0")" && pwd)

for seed in ${SEEDS:-0 1 2}; do
  checkpoint=$SEED_CHECKPOINTS/physical-e40-s$seed.gmvatr-avg.pt
  [ "$seed" = 0 ] && checkpoint=$CHECKPOINT0
  W=$WORK/s$seed; R=$WORK/run/seed$seed; K=$HERE/seed$seed
  mkdir -p "$W" "$R/policies" "$K"
  if [ -f "$K/paired-gmvatr-avg.json" ]; then echo "seed $seed: done, kept"; else
  echo "seed $seed: $checkpoint"

  # Feature tables of the held-out store: its train split trains the policy, val chooses, test is read once.
  for split in train val test; do
    extra=--no-subset-probs; [ "$split" = test ] && extra=""
    [ -f "$W/$split.npz" ] || python -m learn export-features --checkpoint "$checkpoint" --data "$STORES/physical-seed1" \
      --split "$split" $extra --no-progress --out "$W/$split.npz"
  done

  # The pipeline's three variants (scripts/pipeline.sh VQF_VARIANTS), 1e5 gradient steps or a val plateau.
  variants=("dqn:" "double-n3:--double --n-step 3" "double-n3-posterior:--double --n-step 3 --class-probs")
  for v in "${variants[@]}"; do
    name=${v%%:*}; flags=${v#*:}
    [ -f "$W/vqf.$name.json" ] || OMP_NUM_THREADS=1 python -m learn train-policy --classifier "$checkpoint" \
      --features-train "$W/train.npz" --features-val "$W/val.npz" --features-test "$W/test.npz" \
      --out "$W/vqf.$name.pt" --gradient-steps 100000 --time-limit 3000 --seed "$seed" --no-progress $flags \
      > "$W/vqf.$name.log" 2>&1 &
  done
  wait
  python -m learn select-policy --candidates "$W"/vqf.{dqn,double-n3,double-n3-posterior}.pt --out "$W/vqf-gmvatr-avg.pt"
  python -m learn compare --policy "$W/vqf-gmvatr-avg.pt" --features-val "$W/val.npz" --features-test "$W/test.npz" \
    --features-fit "$W/train.npz" --json "$W/paired.json" --resamples 10000 --seed "$seed"
  python -m learn evaluate --checkpoint "$checkpoint" --data "$STORES/physical-seed1" --split test --no-progress \
    --json "$W/gmvatr-avg.test.json"

  # The small files kept here, one folder a seed; paired-gmvatr-avg.json last, as the mark of a finished seed.
  cp "$W/vqf-gmvatr-avg.json" "$K/"
  # The classifier's test evaluation without its per-episode predictions (2.7 MB; they stay in WORK).
  python -c "import json, sys; from sonarsim.atomic import atomic_write_json; d = json.load(open(sys.argv[1])); \
d.pop('predictions'); atomic_write_json(sys.argv[2], d)" "$W/gmvatr-avg.test.json" "$K/gmvatr-avg.test.json"
  for name in dqn double-n3 double-n3-posterior; do
    cp "$W/vqf.$name.json" "$W/vqf.$name.train-log.csv" "$K/"
  done
  selected=$(python -c "import json, sys; print(json.load(open(sys.argv[1]))['selection']['selected'])" "$W/vqf-gmvatr-avg.json")
  cp "$W/${selected%.pt}.train-curve.png" "$K/"
  # The policy's leakage check (learn.rl.leakage), as the V-QF sidecar records it.
  python -c "import json, sys; from sonarsim.atomic import atomic_write_json; \
atomic_write_json(sys.argv[2], json.load(open(sys.argv[1]))['leakage'])" "$W/vqf-gmvatr-avg.json" "$K/leakage.json"
  cp "$W/paired.json" "$K/paired-gmvatr-avg.json"
  fi

  # The layout learn summary reads (scripts/pipeline.sh's RUN/seedS/), from the kept files.
  ln -sf "$K/paired-gmvatr-avg.json" "$R/paired-gmvatr-avg.json"
  ln -sf "$K/gmvatr-avg.test.json" "$R/gmvatr-avg.test.json"
  ln -sf "$K/vqf-gmvatr-avg.json" "$R/policies/vqf-gmvatr-avg.json"
done
python -m learn summary --runs "$WORK/run" --out "$HERE/summary.json" --resamples 10000
