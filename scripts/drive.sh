#!/usr/bin/env bash
# The main job, from a fresh machine: set up, then drive the lesson's reference scenario through
# the node graph (each node its own process), keeping metrics, trajectory and logs in
# runs/reference/.  Extra arguments go to acc-run (e.g. --in-process, --scenario FILE).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
if [ -e runs/reference ]; then  # keep the previous run; a recording is never overwritten
  previous="runs/reference-$(date -r runs/reference +%Y%m%d-%H%M%S)"
  mv runs/reference "$previous"
  echo "drive.sh: the previous run is now $previous"
fi
exec .venv/bin/acc-run --scenario reference --out runs/reference "$@"
