#!/usr/bin/env bash
# The GPU figures of results/performance/README.md in one call, each step's files in OUT as soon as it ends
# (a machine taken back mid-call still returns what was done):
#
#   bash benchmarks/gpu_suite.sh OUT            # dataset jobs, host staging, throughput, V-QF, GPU tests (~6 min on an H100)
#   bash benchmarks/gpu_suite.sh OUT swath      # and the whole-survey swath benchmark
#   DEVICE=cpu TARGETS=8 THROUGHPUT_VIEWS=12 THROUGHPUT_BATCH=12 VQF_SECONDS=10 bash benchmarks/gpu_suite.sh /tmp/s   # a CPU smoke run
#
# OUT/suite.log says when each step began and ended and its exit status; OUT/<step>.log is the
# step's output. Copy the JSON files into results/performance and run benchmarks/make_results.py.
# On a copied tree without .git, set GIT_COMMIT so that the JSON files name the commit.
set -uo pipefail
OUT=${1:?usage: gpu_suite.sh OUT [swath]}
EXTRA=${2:-}
DEVICE=${DEVICE:-cuda}
TARGETS=${TARGETS:-8000}                 # the dataset jobs' targets (6 views each)
THROUGHPUT_VIEWS=${THROUGHPUT_VIEWS:-12288}
THROUGHPUT_BATCH=${THROUGHPUT_BATCH:-4096}
export TEST_TIMEOUT_S=${TEST_TIMEOUT_S:-240}
GPU_TESTS=${GPU_TESTS:-1}               # 0: leave the CUDA tests out (run them elsewhere)
mkdir -p "$OUT"
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$OUT/suite.log"; }
step() {  # NAME COMMAND...: run it, its output in OUT/NAME.log
  local name=$1; shift
  log "begin $name"
  "$@" > "$OUT/$name.log" 2>&1
  log "end $name: rc $?"
}

log "commit ${GIT_COMMIT:-$(git rev-parse HEAD 2>/dev/null || echo unknown)}"
nvidia-smi -L >> "$OUT/suite.log" 2>&1 || true
# The default preset (physical): heightfield terrain query on CUDA.
step dataset-physical python benchmarks/dataset_job.py --targets "$TARGETS" --views 6 --device "$DEVICE" --out-dir "$OUT"
# The writer's host staging, per target against per run of a shard's targets, the pool busy.
step staging python benchmarks/staging.py --out-dir "$OUT"
step dataset-calibrated python benchmarks/dataset_job.py --targets "$TARGETS" --views 6 --device "$DEVICE" \
  --difficulty calibrated --out-dir "$OUT"
step throughput-physical python benchmarks/throughput.py --device "$DEVICE" --views "$THROUGHPUT_VIEWS" \
  --batch "$THROUGHPUT_BATCH" --sweeps query --difficulty physical --json "$OUT/throughput-physical.json"
# V-QF gradient steps per second: one run alone, six processes sharing the device, and a group of
# nine runs in one process (the pipeline's V-QF stage: one group per variant).
step vqf python benchmarks/vqf_throughput.py --device "$DEVICE" --seconds "${VQF_SECONDS:-40}" --concurrency 1 6 --groups 9 \
  --flags "--double --n-step 3 --class-probs" --out "$OUT"
if [ "$EXTRA" = swath ]; then
  step swath python benchmarks/swath.py --device "$DEVICE" --out "$OUT/swath"
fi
if [ "$GPU_TESTS" != 0 ]; then
  step gpu-tests bash scripts/gpu_tests.sh
  tail -3 "$OUT/gpu-tests.log" | tee -a "$OUT/suite.log"
fi
