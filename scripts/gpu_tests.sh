#!/usr/bin/env bash
# Every test's CUDA parametrization (the `device` fixture marks them gpu), cut off after
# TEST_TIMEOUT_S seconds (default 240); its exit status is pytest's, or 124 at the cut-off.
#
#   bash scripts/gpu_tests.sh
exec timeout "${TEST_TIMEOUT_S:-240}" python -m pytest -q -m gpu -p no:cacheprovider --continue-on-collection-errors -rfE tests "$@"
