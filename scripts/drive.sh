#!/usr/bin/env bash
# The main job, from a fresh machine: set up, then drive the lesson's reference scenario through
# the node graph (each node its own process), keeping metrics, trajectory and logs in
# runs/reference/.  Extra arguments go to acc-run (e.g. --in-process, --scenario FILE).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
exec .venv/bin/acc-run --scenario reference --out runs/reference "$@"
