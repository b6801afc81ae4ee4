#!/usr/bin/env bash
# Soak the realtime stack: launch_scripts/soak.sh MINUTES [--out DIR]
# Runs the whole stack on a flat patch for MINUTES, driven by a changing command pattern,
# and reports RSS and CPU per node over time, deadline misses (targets more than 20 ms after
# their state) and bag completeness (every step recorded): DIR/soak.md, DIR/soak.json
# (default DIR: soak/). Exits 1 when a node died or the bag misses steps.
# DDS stays on this machine (localhost-only discovery) unless ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
[ $# -ge 1 ] || { sed -n '2,7p' "$0"; exit 2; }
[ -x .venv/bin/python ] || launch_scripts/setup_venv.sh
cargo build --release -q -p sim_node -p terrain_estimator -p selector -p controller -p bag_recorder
if [ -z "${ROS_AUTOMATIC_DISCOVERY_RANGE:-}" ] && [ -z "${ROS_LOCALHOST_ONLY:-}" ]; then
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
fi
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
exec .venv/bin/python launch_scripts/soak.py "$@"
