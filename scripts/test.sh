#!/usr/bin/env bash
# Set up (quietly, reusing everything already done) and run the test suite.
#   bash scripts/test.sh                       # tests/unit + tests/analysis on every core, then tests/ros
#   bash scripts/test.sh tests                 # the whole suite in one pytest run, one test at a time
#   bash scripts/test.sh -x -k recorder        # extra args are passed to pytest
#   bash scripts/test.sh tests/ros -x          # a path given replaces the default 'tests'
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# What the tests need beyond the main job, from Debian, on a fresh machine (CI's; root there):
# chromium for the report's browser test (tests/analysis/test_report_animation.py, driven by
# Playwright without its own browser download) and npm for Foxglove's ws-protocol client
# (setup.sh's npm ci, tests/ros/test_foxglove_view.py), a C compiler and iproute2 for the
# network between the multi-host test's hosts (tests/ros/netlab.py). Left alone when there.
need=()
command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || need+=(chromium)
command -v npm >/dev/null 2>&1 || need+=(nodejs npm)
command -v cc >/dev/null 2>&1 || need+=(gcc libc6-dev)
command -v ip >/dev/null 2>&1 || need+=(iproute2)
if (( ${#need[@]} )); then
    if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null 2>&1; then
        echo "[test] installing ${need[*]} from Debian (apt-get) for the browser, Foxglove and multi-host tests"
        apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
    else
        echo "[test] warning: ${need[*]} missing (apt-get install ${need[*]}): the browser, Foxglove or multi-host tests will fail or skip"
    fi
fi
bash scripts/setup.sh --quiet
export OPENBLAS_NUM_THREADS=1
if [[ $# -eq 0 ]]; then
    # The whole suite in three phases: the tests without ROS processes of their own on every
    # core (pytest-xdist; CPU-bound numpy); the ROS tests whose timing does not matter
    # (lockstep runs, refusals, faults) two at a time, a module per worker (their module
    # fixtures); then the ones marked serial (real time, load on purpose, fixed network
    # namespaces) one at a time: they measure what the machine grants a run, and a second
    # run beside them would take it.
    rc=0
    .venv/bin/python -m pytest tests/unit tests/analysis -q -n auto || rc=$?
    .venv/bin/python -m pytest tests/ros -q -m "not serial" -n 2 --dist loadfile || rc=$(( rc ? rc : $? ))
    .venv/bin/python -m pytest tests/ros -q -m serial || rc=$(( rc ? rc : $? ))
    exit "$rc"
fi
targets=(tests)
for arg in "$@"; do
    if [[ "$arg" != -* && -e "${arg%%::*}" ]]; then targets=(); break; fi
done
exec .venv/bin/python -m pytest "${targets[@]}" -q "$@"
