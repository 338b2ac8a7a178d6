#!/usr/bin/env bash
# Set up (quietly, reusing everything already done) and run the test suite.
#   bash scripts/test.sh                       # tests/unit + tests/analysis on every core, then tests/ros
#   bash scripts/test.sh tests                 # the whole suite in one pytest run, one test at a time
#   bash scripts/test.sh -x -k recorder        # extra args are passed to pytest
#   bash scripts/test.sh tests/ros -x          # a path given replaces the default 'tests'
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/setup.sh --quiet
export OPENBLAS_NUM_THREADS=1
if [[ $# -eq 0 ]]; then
    # The whole suite in two phases: the tests without ROS processes of their own on every
    # core (pytest-xdist; CPU-bound numpy), then the ROS tests one at a time (their real-time
    # trials measure what the machine grants a run: a second run beside them would take it).
    rc=0
    .venv/bin/python -m pytest tests/unit tests/analysis -q -n auto || rc=$?
    .venv/bin/python -m pytest tests/ros -q || rc=$(( rc ? rc : $? ))
    exit "$rc"
fi
targets=(tests)
for arg in "$@"; do
    if [[ "$arg" != -* && -e "${arg%%::*}" ]]; then targets=(); break; fi
done
exec .venv/bin/python -m pytest "${targets[@]}" -q "$@"
