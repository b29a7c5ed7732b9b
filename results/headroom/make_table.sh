#!/usr/bin/env bash
# Regenerates README.md here from the JSON reports beside it (the project installed, the README's
# first command): bash results/headroom/make_table.sh, from the repository root. The
# reports: python -m learn headroom --checkpoint RUN/seedS/classifiers/gmvatr-avg.pt \
#   --features RUN/seedS/features/gmvatr-avg.val-features.npz --json $R/gmvatr-avg.seedS.val.json --device cpu
# with RUN the three-seed run of results/reproduction/ (its classifiers and validation tables).
set -euo pipefail
R=results/headroom
python scripts/headroom_table.py \
 --run "seed 0=$R/gmvatr-avg.seed0.val.json" \
 --run "seed 1=$R/gmvatr-avg.seed1.val.json" \
 --run "seed 2=$R/gmvatr-avg.seed2.val.json" \
 --spread "GMVATR + AVG, seeds 0-2=seed 0|seed 1|seed 2" \
 --title "Which side for the shipped classifiers: GMVATR + AVG of the three training seeds, validation split" \
 --out $R/README.md
