#!/usr/bin/env bash
# Regenerates README.md here from the JSON reports beside it, with the project installed (the
# README's first command): bash results/physics-gpu/make_table.sh, from the repository root.
# The reports come from `bash scripts/physics_pipeline.sh OUT` on one GPU (pipeline.log says when,
# on which device and commit); the CPU-scale run beside it is results/headroom-cpu.
set -euo pipefail
R=results/physics-gpu
C=results/headroom-cpu
python scripts/headroom_table.py \
 --run "physical, 8,000 x 6, GPU, 39 of 40 epochs=$R/headroom.json" \
 --run "physical, 2,000 x 6, CPU, 40 epochs=$C/physical-e40full.headroom.json" \
 --stats "physical, 8,000 x 6 (3,000 targets sampled)=$R/stats.json" --stats "physical, 2,000 x 6=$C/physical.stats.json" \
 --title "Which side on the physical model at full scale: 8,000 x 6 store, GMVATR + AVG trained on one H200" --out $R/README.md
