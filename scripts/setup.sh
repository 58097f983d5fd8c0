#!/usr/bin/env bash
# Idempotent set-up of the development/CI environment:
#   (a) .venv/ with CPython 3.11, (b) the pinned requirements, (c) ftc_core and ftc_bringup (editable),
#   (d) a colcon build of the ROS 2 packages in ros2_ws/, (e) ftc_core's compiled kernels in the numba cache
#   (compiled while (d) runs).
# Every step is skipped when its inputs have not changed since its last success
# (sha256 stamps under .venv/.ftc_stamps/), so a rerun takes a few seconds.
# Usage: bash scripts/setup.sh        (any cwd; no sudo, no stdin needed)
# Env:   FTC_PYTHON  interpreter used to create the venv (default: python3.11)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
VENV="$ROOT/.venv"
PY="$VENV/bin/python"
STAMPS="$VENV/.ftc_stamps"
WS="$ROOT/ros2_ws"
PACKAGES=(ftc_common ftc_plant_sim ftc_observer ftc_diagnoser ftc_controller ftc_bag ftc_bringup ftc_robot)

export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1

log() { printf '[setup] %s\n' "$*"; }
die() { printf '[setup] ERROR: %s\n' "$*" >&2; exit 1; }
sha_file() { sha256sum "$1" | cut -d' ' -f1; }
stamp_ok() { [[ -f "$STAMPS/$1" && "$(cat "$STAMPS/$1")" == "$2" ]]; }
stamp_set() { mkdir -p "$STAMPS"; printf '%s\n' "$2" >"$STAMPS/$1"; }

# --- (a) virtual environment -------------------------------------------------
venv_ok() {
    [[ -x "$PY" ]] || return 1
    "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null || return 1
    # a venv copied or moved from elsewhere has scripts pointing at the old path
    [[ "$(head -n 1 "$VENV/bin/pip" 2>/dev/null)" == "#!$VENV/bin/python"* ]]
}
if ! venv_ok; then
    base_py="${FTC_PYTHON:-python3.11}"
    command -v "$base_py" >/dev/null || die "$base_py not found (set FTC_PYTHON)"
    [[ -e "$VENV" ]] && log "removing unusable .venv (not python 3.11, or moved)"
    rm -rf "$VENV"
    log "creating .venv with $base_py ($("$base_py" -V 2>&1))"
    "$base_py" -m venv "$VENV"
fi

# --- (b) pinned requirements ---------------------------------------------------
req_sha="$(sha_file "$ROOT/requirements.txt")"
if stamp_ok requirements "$req_sha"; then
    log "requirements: up to date"
else
    log "requirements: installing (pip install -r requirements.txt) ..."
    "$PY" -m pip install -q -r "$ROOT/requirements.txt"
    stamp_set requirements "$req_sha"
    rm -f "$STAMPS/colcon"   # colcon or its python may have changed
fi

# --- (c) ftc_core, editable ----------------------------------------------------
core_sha="$(sha_file "$ROOT/src/ftc_core/pyproject.toml")"
core_found() {   # checked from / so the current directory cannot shadow it
    (cd / && "$PY" -c 'import importlib.util, sys; sys.exit(importlib.util.find_spec("ftc_core") is None)') 2>/dev/null
}
if stamp_ok ftc_core "$core_sha" && core_found; then
    log "ftc_core: up to date (editable)"
else
    log "ftc_core: pip install -e src/ftc_core ..."
    # --no-deps: its dependencies are already pinned by requirements.txt
    "$PY" -m pip install -q --no-deps -e "$ROOT/src/ftc_core"
    core_found || log "warning: ftc_core is still not importable (package has no __init__.py yet?)"
    stamp_set ftc_core "$core_sha"
fi

# ftc_bringup (the graph's start-up: ftc-launch, ftc-replay) also editable in the venv, so that its tools
# run from .venv/bin without the workspace sourced; colcon builds it too, for `ros2 launch`
bringup_sha="$(cat "$ROOT/src/ftc_bringup/setup.py" "$ROOT/src/ftc_bringup/setup.cfg" | sha256sum | cut -d' ' -f1)"
bringup_found() {
    (cd / && "$PY" -c 'import importlib.util, sys; sys.exit(importlib.util.find_spec("ftc_bringup") is None)') 2>/dev/null
}
if stamp_ok ftc_bringup "$bringup_sha" && bringup_found && [[ -x "$VENV/bin/ftc-launch" ]]; then
    log "ftc_bringup: up to date (editable)"
else
    log "ftc_bringup: pip install -e src/ftc_bringup ..."
    "$PY" -m pip install -q --no-deps -e "$ROOT/src/ftc_bringup"
    stamp_set ftc_bringup "$bringup_sha"
fi

# --- (e, started) compiled kernels ------------------------------------------------------
# numba compiles the scheme's kernels on first use (minutes from a clean cache) and caches them by source
# digest; doing it here means the first test, or many nodes starting at once, load them from the cache.
# It needs only ftc_core, so it runs while colcon builds. (One process: two compiling at once could add
# different signatures of a shared kernel to its cache index together, and numba does not lock the index.)
kernels_log="$(mktemp)"
(cd / && exec "$PY" -m ftc_core.scheme.warm_up) >"$kernels_log" 2>&1 &
kernels_pid=$!
stop_kernels() { [[ -z "$kernels_pid" ]] || kill "$kernels_pid" 2>/dev/null; rm -f "$kernels_log"; }
trap stop_kernels EXIT   # a failed set-up (colcon) leaves no compiling process behind

# --- (d) colcon build ------------------------------------------------------------
# Fingerprint: path + content of every file of the packages and config/,
# plus the venv's interpreter (the shebangs of the installed executables point at it).
build_fingerprint() {
    local dirs=() d
    for d in "${PACKAGES[@]/#/src/}" config; do
        [[ -d "$ROOT/$d" ]] && dirs+=("$d")
    done
    {
        (cd "$ROOT" && find "${dirs[@]}" -type f \
            -not -path '*/__pycache__/*' -not -path '*.egg-info/*' -not -name '*.pyc' -print0 \
            | LC_ALL=C sort -z | xargs -0 -r sha256sum)
        echo "python=$PY $("$PY" -V 2>&1)"
    } | sha256sum | cut -d' ' -f1
}
install_complete() {
    local p
    [[ -f "$WS/install/setup.bash" ]] || return 1
    for p in "${PACKAGES[@]}"; do
        [[ -f "$WS/install/$p/share/ament_index/resource_index/packages/$p" ]] || return 1
    done
}
build_sha="$(build_fingerprint)"
if stamp_ok colcon "$build_sha" && install_complete; then
    log "colcon build: up to date"
else
    log "colcon build in ros2_ws ..."
    mkdir -p "$WS/log"
    build_log="$WS/log/setup_colcon_build.log"
    t0=$SECONDS
    # run with the venv's colcon so setup.py and the script shebangs use the venv python;
    # output goes to a log file, only a summary (or the log tail on failure) is printed
    if (cd "$WS" && "$VENV/bin/colcon" build \
            --event-handlers console_direct- console_cohesion- status- terminal_title- desktop_notification- \
            >"$build_log" 2>&1); then
        stamp_set colcon "$build_sha"
        n=0; for p in "$WS"/install/*/share/ament_index; do [[ -d "$p" ]] && n=$((n + 1)); done
        log "colcon build: ok, $n packages in $((SECONDS - t0)) s (log: ${build_log#"$ROOT"/})"
        # "byte-compiling is disabled" is expected when PYTHONDONTWRITEBYTECODE is set
        if grep -i 'warning' "$build_log" | grep -qv 'byte-compiling is disabled'; then
            log "colcon build: the log contains warnings, see ${build_log#"$ROOT"/}"
        fi
    else
        tail -n 40 "$build_log" >&2
        die "colcon build failed (full log: $build_log)"
    fi
fi
# --- (e) compiled kernels: waiting for them -------------------------------------------------
kernels_rc=0; wait "$kernels_pid" || kernels_rc=$?
kernels_pid=""
if [[ $kernels_rc -ne 0 ]]; then
    cat "$kernels_log" >&2
    die "compiling ftc_core's kernels failed (exit $kernels_rc)"
fi
log "$(cat "$kernels_log")"
log "done"
