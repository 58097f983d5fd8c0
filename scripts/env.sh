# Source me (bash), from any directory:   source scripts/env.sh
# Activates .venv, sources the colcon workspace ros2_ws/install/setup.bash and
# defaults RMW_IMPLEMENTATION to Fast DDS (the only RMW in the PyPI wheels).
# Safe in callers running with `set -euo pipefail`: their options are restored.
# Run scripts/setup.sh first.

_ftc_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
# the caller's shell options, to restore afterwards (errexit separately: a command
# substitution does not inherit it, so `set +o` there always reports it off)
_ftc_opts="$(set +o)"
case $- in *e*) _ftc_opts="$_ftc_opts
set -e" ;; esac
set +eu +o pipefail     # venv/colcon scripts use unset variables and failing tests

if [ ! -f "$_ftc_root/.venv/bin/activate" ] || [ ! -f "$_ftc_root/ros2_ws/install/setup.bash" ]; then
    echo "[env] $_ftc_root is not set up: run scripts/setup.sh first" >&2
    eval "$_ftc_opts"; unset _ftc_root _ftc_opts
    return 1 2>/dev/null || exit 1
fi

. "$_ftc_root/.venv/bin/activate"
. "$_ftc_root/ros2_ws/install/setup.bash"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"

eval "$_ftc_opts"
unset _ftc_root _ftc_opts
