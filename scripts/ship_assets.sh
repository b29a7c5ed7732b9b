#!/usr/bin/env bash
# Copy one training seed's files from a run folder into assets/ (what a fresh clone's survey
# evaluation reads), then print the folder's size against the 15 MB budget.
#
#   bash scripts/ship_assets.sh runs/full/seed0
#   bash scripts/ship_assets.sh runs/full/seed0 /tmp/assets        # another folder
#   KINDS="gmvatr-avg gmvatr view-gcn" bash scripts/ship_assets.sh RUN/seed1 /tmp/a1   # some classifiers only
set -euo pipefail
SRC=${1:?usage: bash scripts/ship_assets.sh RUN/seedS [DEST]}
DEST=${2:-$(cd "$(dirname "$0")/.." && pwd)/assets}
KINDS=${KINDS:-gmvatr-avg gmvatr view-gcn sv imvp}   # the shipped assets/ hold all five
for kind in $KINDS; do
  for f in "$SRC/classifiers/$kind".{pt,json,train-log.csv} "$SRC/features/$kind.test-features.npz"; do
    [ -f "$f" ] || { echo "error: missing $f" >&2; exit 2; }
  done
done
[ "$(cd "$SRC" && pwd -P)" != "$(mkdir -p "$DEST" && cd "$DEST" && pwd -P)" ] || { echo "error: $SRC is the destination" >&2; exit 2; }
# The run's files replace the folder's: none of another run's (a policy of a classifier not shipped now) stays
rm -rf "$DEST/classifiers" "$DEST/features" "$DEST/policies"
mkdir -p "$DEST/classifiers" "$DEST/features" "$DEST/policies"
for kind in $KINDS; do
  cp "$SRC/classifiers/$kind".{pt,json,train-log.csv} "$DEST/classifiers/"
  cp "$SRC/features/$kind.test-features.npz" "$DEST/features/"
done
# V-QF of GMVATR + AVG and of GMVATR (the survey tables' rows), and View-GCN's own V-QF
# (`planning evaluate --view-gcn-policy own-vqf`, the paper's View-GCN with a policy of its own)
for kind in gmvatr-avg gmvatr view-gcn; do
  [[ " $KINDS " == *" $kind "* ]] || continue
  for f in "$SRC/policies/vqf-$kind".{pt,json,train-log.csv}; do
    if [ -f "$f" ]; then cp "$f" "$DEST/policies/"; else echo "warning: missing $f" >&2; fi
  done
done
# The SV classifier's survey-view bank (`planning survey-views`), where the run has one
if [ -f "$SRC/features/sv.survey-views.npz" ]; then cp "$SRC/features/sv.survey-views.npz" "$DEST/features/"; fi
# The feature tables' members LZMA-compressed (the same arrays, a smaller repository), less what no
# survey row reads (the per-view features of a classifier whose rows read only its probabilities and
# that has no V-QF here: planning.evaluation.assets.unread_table_arrays); no training curves are
# shipped: `python -m learn replot assets/*/*.train-log.csv` draws them from the logs.
python -c 'import sys; from pathlib import Path; from planning.evaluation.assets import compact_npz, unread_table_arrays
for p in map(Path, sys.argv[1:]):
    kind = p.name.split(".")[0]
    compact_npz(p, drop=unread_table_arrays(kind, has_policy=(p.parent.parent / "policies" / f"vqf-{kind}.pt").is_file()))' \
  "$DEST"/features/*.test-features.npz
# The SHA-256 of every file (sidecars included): planning refuses a file edited after this.
python -c 'import sys; from planning.evaluation.assets import write_manifest; write_manifest(sys.argv[1])' "$DEST"
bytes=$(du -sb "$DEST" | cut -f1)
echo "assets/: $(( bytes / 1024 )) KiB of the 15 MiB budget"
[ "$bytes" -lt $(( 15 * 1024 * 1024 )) ] || { echo "error: assets/ is over its budget" >&2; exit 1; }
