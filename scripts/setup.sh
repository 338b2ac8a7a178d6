#!/usr/bin/env bash
# Idempotent set-up of the redlink development environment.
#
#   bash scripts/setup.sh [-q|--quiet]
#
# Needs only python3.11 (+ cmake >= 3.21 and a C/C++ compiler for msgs/, present on the
# project's machines) and the package index. No environment variable is required.
# Steps, each skipped when already done:
#   1. .venv (python3.11 -m venv), pip upgraded only when too old for editable installs
#   2. pip install -e '.[ros,test,build]'    (stamp: pyproject.toml + top-level packages)
#   3. build + install every interface package in msgs/ into the venv prefix with cmake
#      (stamp: hash of msgs/<pkg>/; rebuilt only when msgs/ changed or it is not importable)
#   4. ament index markers + `ros2 run redlink <exe>` wrappers (redlink_nodes.ament_index)
#   5. tests/js: Foxglove's WebSocket client for the view's test (npm ci, when npm is there)
# A second run reuses everything and takes a few seconds.
set -euo pipefail

QUIET=0
for arg in "$@"; do
    case "$arg" in
        -q|--quiet) QUIET=1 ;;
        -h|--help) sed -n '2,15p' "$0"; exit 0 ;;
        *) echo "setup.sh: unknown argument '$arg' (use -q/--quiet)" >&2; exit 2 ;;
    esac
done

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
PY="$VENV/bin/python"
STAMPS="$VENV/.redlink-setup"
LOGDIR="$STAMPS/logs"
T0=$SECONDS

say() { [[ $QUIET == 1 ]] || echo "[setup] $*"; }
die() { echo "[setup] ERROR: $*" >&2; exit 1; }
# run_logged LOG CMD...: run quietly into LOG; on failure show its tail and stop.
run_logged() {
    local log="$1"; shift
    if ! "$@" >"$log" 2>&1; then
        echo "[setup] ERROR: '$*' failed; last lines of $log:" >&2
        tail -n 40 "$log" >&2
        exit 1
    fi
}
hash_of() { sha256sum | cut -c1-64; }

# A ROS environment sourced by the caller must not leak into the build.
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE PYTHONHOME || true

# ---------------------------------------------------------------- 1. virtualenv
BASE_PY="${REDLINK_PYTHON:-python3.11}"
if [[ -x "$PY" ]] && ! "$PY" -c 'import sys' >/dev/null 2>&1; then
    say "existing .venv is broken (its interpreter does not start): recreating"
    "$BASE_PY" -m venv --clear "$VENV" || die "cannot recreate $VENV with $BASE_PY"
fi
if [[ ! -x "$PY" ]]; then
    command -v "$BASE_PY" >/dev/null 2>&1 || die "$BASE_PY not found (need CPython 3.11)"
    say "creating .venv with $("$BASE_PY" -c 'import sys; print(sys.executable, sys.version.split()[0])')"
    "$BASE_PY" -m venv "$VENV"
fi
"$PY" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null \
    || die ".venv is not CPython 3.11 (the ROS Jazzy wheels are cp311): remove .venv and re-run"
mkdir -p "$STAMPS" "$LOGDIR"

if ! "$PY" -c 'import sys, pip; sys.exit(0 if tuple(map(int, pip.__version__.split(".")[:2])) >= (23, 1) else 1)' 2>/dev/null; then
    say "upgrading pip"
    run_logged "$LOGDIR/pip-upgrade.log" "$PY" -m pip install --upgrade 'pip>=23.1'
fi

# ---------------------------------------------------------------- 2. pip install -e
# Re-install when pyproject.toml or the set of top-level packages changed, or when a
# key module is missing (e.g. someone removed it by hand).
PIP_HASH="$( { cat pyproject.toml; ls -d ros_pkgs/*/ sim_node/*/ 2>/dev/null; "$PY" -VV; } | hash_of)"
PIP_STAMP="$STAMPS/pip.stamp"
pip_ok() {
    [[ -f "$PIP_STAMP" && "$(cat "$PIP_STAMP")" == "$PIP_HASH" ]] || return 1
    "$PY" - <<'EOF' >/dev/null 2>&1
import importlib.util, sys
mods = ["redlink", "redlink_nodes", "rclpy", "sensor_msgs", "rosbags", "mcap", "mcap_ros2",
        "pytest", "rosidl_generator_py", "catkin_pkg", "ament_package"]
sys.exit(0 if all(importlib.util.find_spec(m) for m in mods) else 1)
EOF
}
if pip_ok; then
    say "python packages: up to date"
else
    say "pip install -e '.[ros,test,build]' (log: ${LOGDIR#$ROOT/}/pip-install.log)"
    rm -f "$PIP_STAMP"
    run_logged "$LOGDIR/pip-install.log" "$PY" -m pip install --disable-pip-version-check \
        -e '.[ros,test,build]'
    echo "$PIP_HASH" >"$PIP_STAMP"
fi

# ---------------------------------------------------------------- 3. msgs/
cmake_ok() {  # cmake_ok EXE: EXE exists and is >= 3.21
    command -v "$1" >/dev/null 2>&1 || return 1
    local ver
    ver="$("$1" --version 2>/dev/null | head -n1 | awk '{print $3}')"
    [[ -n "$ver" ]] && [[ "$(printf '%s\n' 3.21 "$ver" | sort -V | head -n1)" == 3.21 ]]
}
find_cmake() {
    if cmake_ok cmake; then CMAKE=cmake; return; fi
    if cmake_ok "$VENV/bin/cmake"; then CMAKE="$VENV/bin/cmake"; return; fi
    say "cmake >= 3.21 not found: installing the cmake wheel into .venv"
    run_logged "$LOGDIR/pip-cmake.log" "$PY" -m pip install --disable-pip-version-check 'cmake>=3.21'
    CMAKE="$VENV/bin/cmake"
}

CMAKE=""
for pkgdir in msgs/*/; do
    pkgdir="${pkgdir%/}"
    [[ -f "$pkgdir/package.xml" && -f "$pkgdir/CMakeLists.txt" ]] || continue
    pkg="$(basename "$pkgdir")"
    MSG_HASH="$( { (cd "$pkgdir" && find . -type f ! -name '*~' ! -name '*.swp' -print0 \
                    | LC_ALL=C sort -z | xargs -0 sha256sum); "$PY" -VV; } | hash_of)"
    MSG_STAMP="$STAMPS/msgs-$pkg.stamp"
    if [[ -f "$MSG_STAMP" && "$(cat "$MSG_STAMP")" == "$MSG_HASH" \
          && -d "$VENV/share/$pkg" ]] \
        && "$PY" -c "import importlib.util, sys; sys.exit(0 if importlib.util.find_spec('$pkg') else 1)" 2>/dev/null; then
        say "$pkg: up to date"
        continue
    fi
    [[ -n "$CMAKE" ]] || find_cmake
    command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 \
        || die "no C++ compiler found: building $pkg needs one (Debian: apt-get install build-essential)"
    say "$pkg: building with $CMAKE into .venv (log: ${LOGDIR#$ROOT/}/build-$pkg.log)"
    rm -f "$MSG_STAMP"
    BUILD="$ROOT/build/$pkg"
    rm -rf "$BUILD"   # clean build: no stale generated files, no cache from another venv path
    LOG="$LOGDIR/build-$pkg.log"
    : >"$LOG"
    export AMENT_PREFIX_PATH="$VENV" VIRTUAL_ENV="$VENV" PATH="$VENV/bin:$PATH"
    run_logged "$LOG.configure" "$CMAKE" -S "$pkgdir" -B "$BUILD" \
        -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
        -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release
    run_logged "$LOG.build" "$CMAKE" --build "$BUILD" -j "$(nproc 2>/dev/null || echo 2)"
    run_logged "$LOG.install" "$CMAKE" --install "$BUILD"
    cat "$LOG.configure" "$LOG.build" "$LOG.install" >"$LOG" && rm -f "$LOG".*
    "$PY" -c "import $pkg" 2>/dev/null || die "$pkg built but does not import in $PY"
    echo "$MSG_HASH" >"$MSG_STAMP"
done

# ---------------------------------------------------------------- 4. ament index
if [[ $QUIET == 1 ]]; then
    "$PY" -m redlink_nodes.ament_index --quiet
else
    echo "[setup] $("$PY" -m redlink_nodes.ament_index)"
fi

# ---------------------------------------------------------------- 5. the Foxglove test client
# tests/ros/test_foxglove_view.py drives `redlink view` with Foxglove's own WebSocket client
# (@foxglove/ws-protocol, npm), pinned by tests/js/package-lock.json; `npm ci` installs exactly
# that (the test's fixture does the same when this step was skipped). Needs Node.js >= 18 + npm.
JS_LOCK="tests/js/package-lock.json"
JS_STAMP="tests/js/node_modules/.redlink-lock"
if [[ -f "$JS_LOCK" ]]; then
    if [[ -f "$JS_STAMP" ]] && cmp -s "$JS_LOCK" "$JS_STAMP"; then
        say "tests/js (Foxglove client): up to date"
    elif command -v npm >/dev/null 2>&1; then
        say "tests/js: npm ci (Foxglove's ws-protocol client; log: ${LOGDIR#$ROOT/}/npm-ci.log)"
        run_logged "$LOGDIR/npm-ci.log" npm ci --prefix tests/js --no-audit --no-fund
        cp "$JS_LOCK" "$JS_STAMP"
    else
        say "warning: npm not found: tests/ros/test_foxglove_view.py needs Node.js and npm (Debian: apt-get install nodejs npm)"
    fi
fi

# ---------------------------------------------------------------- 6. numba kernels
# The compiled dynamics backend and the resolvers' kernels (serial chain, small-chain
# simplex) cache their machine code beside their source; compiling them
# here once (~3 s, then ~0.3 s to load) keeps the nodes of the first run, which would all
# compile at the same time, from paying it at start-up.
if ! "$PY" -c "import sys; from redlink.dynamics.compiled import compiled_available; from redlink.redundancy import warm_up; sys.exit(0 if compiled_available() and warm_up() else 1)"; then
    say "warning: numba kernels did not compile; the dynamics fall back to the other backends"
fi

say "done in $((SECONDS - T0)) s  (python: .venv/bin/python)"
