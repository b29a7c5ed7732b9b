#!/usr/bin/env bash
# Regenerates README.md here from the JSON reports beside it, with the project installed (the
# README's first command): bash results/headroom-cpu/make_table.sh, from the repository root.
set -euo pipefail
R=results/headroom-cpu
python scripts/headroom_table.py \
 --run "easy, 30 epochs=$R/easy-e30.headroom.json" \
 --run "physical, 30 epochs=$R/physical-e30.headroom.json" \
 --run "physical, 40-epoch schedule cut at 28=$R/physical-e40.headroom.json" \
 --run "physical, 40 epochs in full=$R/physical-e40full.headroom.json" \
 --run "physical, authors' poses, 40 epochs=$R/authors-e40.headroom.json" \
 --run "easy, 30 epochs, held-out store (seed 1)=$R/easy-e30.seed1-all.headroom.json" \
 --run "physical, 40 epochs in full, held-out store (seed 1)=$R/physical-e40full.seed1-all.headroom.json" \
 --run "physical, 40 epochs, class-balanced loss, held-out store (seed 1)=$R/physical-e40bal.seed1-all.headroom.json" \
 --run "physical, authors' poses, 40 epochs, held-out store (seed 1)=$R/authors-e40.seed1-all.headroom.json" \
 --stats easy=$R/easy.stats.json --stats physical=$R/physical.stats.json --stats "physical, authors' poses=$R/authors.stats.json" \
 --title "Which side at CPU scale: 2,000-target stores, GMVATR + AVG trained on 2 CPU cores" --out $R/README.md
