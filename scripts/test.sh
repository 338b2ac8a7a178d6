#!/usr/bin/env bash
# Set up (quietly, reusing everything already done) and run the test suite.
#   bash scripts/test.sh                       # OPENBLAS_NUM_THREADS=1 pytest tests -q
#   bash scripts/test.sh -x -k recorder        # extra args are passed to pytest
#   bash scripts/test.sh tests/ros -x          # a path given replaces the default 'tests'
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/setup.sh --quiet
export OPENBLAS_NUM_THREADS=1
targets=(tests)
for arg in "$@"; do
    if [[ "$arg" != -* && -e "${arg%%::*}" ]]; then targets=(); break; fi
done
exec .venv/bin/python -m pytest "${targets[@]}" -q "$@"
