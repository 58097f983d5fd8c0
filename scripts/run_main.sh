#!/usr/bin/env bash
# The main job: set up (idempotent), then run the paper's scenario (practical preset, fault at 20 s,
# 40 s) through the node graph in lockstep, its four nodes composed in one process that hands messages
# over in the process (--processes one; `--processes separate` gives each node its own), recorded to
# MCAP, plus a second run without FTC for the comparison figures. Each call makes a new runs/<stamp>/ with the bags, the parameter
# files, the node logs, summary.json and the figures (PNG).
#   bash scripts/run_main.sh [extra ftc-launch options, e.g. --mode realtime]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
bash "$ROOT/scripts/setup.sh"
# shellcheck source=env.sh
source "$ROOT/scripts/env.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
cd "$ROOT"
out="runs/$(date +%Y%m%d-%H%M%S)"
ftc-design --params config/practical.yaml
exec ftc-launch --params config/practical.yaml --compare-no-ftc --processes one --out "$out" "$@"
