#!/usr/bin/env bash
# Every job of docs/performance.md's table on one GPU (all but the whole study), each job's JSON in
# OUT as soon as it ends, named <job>_<gpu>.json (throughput_h100.json, dataset_h100.json,
# swath_h100.json, live_h100.json). Safe to rerun: a job whose JSON is in OUT is skipped. Each
# job runs under its own timeout; the whole suite takes a few minutes on an H100.
#
#   bash benchmarks/gpu_suite.sh OUT
#   DEVICE=cpu TARGETS=8 THROUGHPUT_VIEWS=12 THROUGHPUT_BATCH=12 bash benchmarks/gpu_suite.sh /tmp/s   # a CPU smoke run
#
# Needs warp, zarr and torch beside the project (trimesh no longer: the targets' unit meshes ship
# with sonarsim, sonarsim/world/target_templates.npz), pyproj for the swath
# (its georeferenced output) and gymnasium for the live job (`import learn` registers its
# environment); a job whose module is missing fails alone, in its log. OUT/suite.log says
# when each job began and ended and its exit status; OUT/<job>.log is its output. Copy the JSON
# files into results/performance and run benchmarks/make_results.py and benchmarks/performance_plot.py.
# On a copied tree without .git, set GIT_COMMIT so that the JSON files name the commit.
set -uo pipefail
OUT=${1:?usage: gpu_suite.sh OUT}
DEVICE=${DEVICE:-cuda}
TARGETS=${TARGETS:-8000}                 # the dataset job's targets (6 views each)
THROUGHPUT_VIEWS=${THROUGHPUT_VIEWS:-12288}
THROUGHPUT_BATCH=${THROUGHPUT_BATCH:-4096}
DATASET_BATCH=${DATASET_BATCH:-}         # targets per launch of the dataset job (empty: the job's default)
SWATH_ARGS=${SWATH_ARGS:-$([ "$DEVICE" = cpu ] && echo --segment-only)}  # the CPU renders a 100 m segment only
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"  # this tree's packages, installed or not
mkdir -p "$OUT"
log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$OUT/suite.log"; }

# The device's short name (h100, h200, ...; cpu), as the benchmarks name their files.
GPU=$(python - "$DEVICE" <<'EOF'
import logging, sys
import warp as wp
wp.config.log_level = logging.WARNING
from sonarsim.core.provenance import device_short_name
device = "cuda:0" if sys.argv[1] == "cuda" else "cpu"
print(device_short_name(device, wp.get_device(device).name if device != "cpu" else "cpu"))
EOF
) || { log "error: cannot name the device (is Warp installed, is there a GPU?)"; exit 2; }

job() {  # NAME TIMEOUT_S RESULT COMMAND...: run unless RESULT exists; output in OUT/NAME.log
  local name=$1 limit=$2 result=$3; shift 3
  if [ -s "$result" ]; then
    log "skip $name: $result is there"
    return
  fi
  log "begin $name"
  timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
  log "end $name: rc $?"
}

log "commit ${GIT_COMMIT:-$(git rev-parse HEAD 2>/dev/null || echo unknown)}, device $GPU"
command -v nvidia-smi > /dev/null && nvidia-smi -L >> "$OUT/suite.log" 2>&1

# Render end to end and render only, the issue's headline settings, with the copy bandwidth and the
# terrain query's bare rate (the ceilings).
job throughput 180 "$OUT/throughput_$GPU.json" python benchmarks/throughput.py --device "$DEVICE" \
  --views "$THROUGHPUT_VIEWS" --batch "$THROUGHPUT_BATCH" --difficulty physical --sweeps --json "$OUT/throughput_$GPU.json"

# The default store (8,000 targets x 6 views), then verify; writes OUT/dataset_<gpu>.json.
job dataset 240 "$OUT/dataset_$GPU.json" python benchmarks/dataset_job.py --targets "$TARGETS" --views 6 \
  --device "$DEVICE" --out-dir "$OUT" ${DATASET_BATCH:+--batch "$DATASET_BATCH"}
# The same job at the benchmark's launch size (THROUGHPUT_BATCH views a launch): what the job's
# smaller default launch costs its renderer (OUT/launch-size/dataset_<gpu>.json).
job dataset-launch-size 240 "$OUT/launch-size/dataset_$GPU.json" python benchmarks/dataset_job.py --targets "$TARGETS" \
  --views 6 --device "$DEVICE" --out-dir "$OUT/launch-size" --batch $(( THROUGHPUT_BATCH / 6 ))

# The paper's whole lawnmower survey (writes swath_gpu.json: copied to swath_<gpu>.json).
SWATH_KIND=$([ "$DEVICE" = cpu ] && echo cpu || echo gpu)
job swath 150 "$OUT/swath_$GPU.json" bash -c \
  "python benchmarks/swath.py --device $DEVICE --out $OUT/swath $SWATH_ARGS && cp $OUT/swath/swath_$SWATH_KIND.json $OUT/swath_$GPU.json"

# The live closed loop (benchmarks/live.py, where it exists).
if [ -f benchmarks/live.py ]; then
  job live 400 "$OUT/live_$GPU.json" python benchmarks/live.py --device "$DEVICE" --out "$OUT"
else
  log "skip live: benchmarks/live.py does not exist"
fi
log "done"
