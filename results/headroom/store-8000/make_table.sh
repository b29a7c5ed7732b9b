#!/usr/bin/env bash
# Regenerates README.md here from the JSON reports beside it, with the project installed (the
# README's first command): bash results/headroom/store-8000/make_table.sh, from the repository root.
# The reports come from `bash scripts/physics_pipeline.sh OUT` on one GPU (each report's provenance
# says when, on which device and commit); the CPU-scale run beside it is read from the repository's
# history (results/headroom-cpu/ at commit 09f5cb4).
set -euo pipefail
R=results/headroom/store-8000
C=$(mktemp -d); trap 'rm -rf "$C"' EXIT
for f in physical-e40full.headroom.json physical.stats.json; do git show "09f5cb4:results/headroom-cpu/$f" > "$C/$f"; done
python scripts/headroom_table.py \
 --run "physical, 8,000 x 6, GPU, 39 of 40 epochs=$R/headroom.json" \
 --run "physical, 2,000 x 6, CPU, 40 epochs=$C/physical-e40full.headroom.json" \
 --stats "physical, 8,000 x 6 (3,000 targets sampled)=$R/stats.json" --stats "physical, 2,000 x 6=$C/physical.stats.json" \
 --title "Which side on the physical model at full scale: 8,000 x 6 store, GMVATR + AVG trained on one H200" --out $R/README.md
