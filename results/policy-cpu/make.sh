#!/usr/bin/env bash
# V-QF on the physical preset at CPU scale, with no leakage: the policy trains on a store its
# classifier never saw. Regenerates this folder's JSON files (about 55 min on 2 CPU cores, the
# three V-QF variants at once). Needs the two stores and the checkpoint of results/headroom-cpu:
#   STORES=/tmp/cpustores: physical-8000 (seed 0, the classifier's) and physical-seed1 (seed 1, held out)
#   CHECKPOINT: GMVATR + AVG trained 40 epochs on physical-8000 (results/headroom-cpu/physical-e40full.*)
set -euo pipefail
STORES=${STORES:-/tmp/cpustores}
CHECKPOINT=${CHECKPOINT:-/tmp/full40/physical-e40.gmvatr-avg.pt}
WORK=${WORK:-/tmp/vqfcpu}
HERE=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$WORK/run/seed0/policies"

# Feature tables of the held-out store: its train split trains the policy, val chooses, test is read once.
for split in train val test; do
  extra=--no-subset-probs; [ "$split" = test ] && extra=""
  [ -f "$WORK/$split.npz" ] || python -m learn export-features --checkpoint "$CHECKPOINT" --data "$STORES/physical-seed1" \
    --split "$split" $extra --no-progress --out "$WORK/$split.npz"
done

# The pipeline's three variants (scripts/pipeline.sh VQF_VARIANTS), 1e5 gradient steps or a val plateau.
variants=("dqn:" "double-n3:--double --n-step 3" "double-n3-posterior:--double --n-step 3 --class-probs")
for v in "${variants[@]}"; do
  name=${v%%:*}; flags=${v#*:}
  [ -f "$WORK/vqf.$name.json" ] || OMP_NUM_THREADS=1 python -m learn train-policy --classifier "$CHECKPOINT" \
    --features-train "$WORK/train.npz" --features-val "$WORK/val.npz" --features-test "$WORK/test.npz" \
    --out "$WORK/vqf.$name.pt" --gradient-steps 100000 --time-limit 3000 --seed 0 --no-progress $flags \
    > "$WORK/vqf.$name.log" 2>&1 &
done
wait
python -m learn select-policy --candidates "$WORK"/vqf.{dqn,double-n3,double-n3-posterior}.pt --out "$WORK/vqf-gmvatr-avg.pt"
python -m learn compare --policy "$WORK/vqf-gmvatr-avg.pt" --features-val "$WORK/val.npz" --features-test "$WORK/test.npz" \
  --features-fit "$WORK/train.npz" --json "$WORK/paired.json" --resamples 10000 --seed 0
python -m learn evaluate --checkpoint "$CHECKPOINT" --data "$STORES/physical-seed1" --split test --no-progress \
  --json "$WORK/gmvatr-avg.test.json"

# The layout learn summary reads (scripts/pipeline.sh's RUN/seedS/), then the small files kept here.
ln -sf "$WORK/paired.json" "$WORK/run/seed0/paired-gmvatr-avg.json"
ln -sf "$WORK/gmvatr-avg.test.json" "$WORK/run/seed0/gmvatr-avg.test.json"
ln -sf "$WORK/vqf-gmvatr-avg.json" "$WORK/run/seed0/policies/vqf-gmvatr-avg.json"
python -m learn summary --runs "$WORK/run" --out "$HERE/summary.json" --resamples 10000
cp "$WORK/paired.json" "$HERE/paired-gmvatr-avg.json"
cp "$WORK/vqf-gmvatr-avg.json" "$WORK/vqf.double-n3-posterior.train-curve.png" "$HERE/"
for name in dqn double-n3 double-n3-posterior; do cp "$WORK/vqf.$name.json" "$WORK/vqf.$name.train-log.csv" "$HERE/"; done

# The policy's leakage check (learn.leakage), as the V-QF sidecar records it.
python -c "import json, sys; from sonarsim.atomic import atomic_write_json; \
atomic_write_json(sys.argv[2], json.load(open(sys.argv[1]))['leakage'])" "$WORK/vqf-gmvatr-avg.json" "$HERE/leakage.json"
