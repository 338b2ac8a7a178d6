#!/usr/bin/env bash
# Set everything up (idempotent) and run the main job: the default scenario through the
# whole multi-process ROS 2 stack, recording a bag under bags/. Prints a summary and the
# bag's path. Extra arguments go to `redlink run` (e.g. a scenario name, --single-process).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/setup.sh
exec .venv/bin/redlink run "$@"
