#!/usr/bin/env bash
# Set up (idempotent), then run the test suite from the repository root.
# Usage: bash scripts/test.sh [pytest args...]     e.g. bash scripts/test.sh -k packaging
# The tests run on FTC_TEST_WORKERS pytest-xdist workers (default 2), each taking whole files (module fixtures made
# once); FTC_TEST_WORKERS=0, or -n 0 among the arguments, runs them in this one process.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
bash "$ROOT/scripts/setup.sh"
# shellcheck source=env.sh
source "$ROOT/scripts/env.sh"
# keep DDS traffic on this machine (tests also pick a per-run ROS_DOMAIN_ID)
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"

cd "$ROOT"
rc=0
python -m pytest -q -n "${FTC_TEST_WORKERS:-2}" --dist loadfile tests "$@" || rc=$?
if [[ $rc -eq 5 ]]; then
    echo "[test] FAILED: pytest collected no tests (exit code 5); check the path and -k/-m filters" >&2
fi
exit "$rc"
