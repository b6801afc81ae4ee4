#!/usr/bin/env bash
# The main job: the whole stack on the multi-terrain track with the shipped
# policies, driven at 1 m/s along the centre line, recorded to a bag, summarised.
# Everything is local (no robot, no services).
# Usage: launch_scripts/run_demo.sh [SPEED] [--estimator privileged|proprioceptive]
# (--estimator proprioceptive: the specialist chosen blind, from the robot's own state).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
speed=1.0 estimator=privileged
while [ $# -gt 0 ]; do
  case "$1" in
    --estimator) estimator="$2"; shift 2 ;;
    -h|--help) sed -n '2,6p' "$0"; exit 0 ;;
    -*) echo "run_demo.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
    *) speed="$1"; shift ;;
  esac
done
# DDS on this machine only, for the nodes and for the rclpy driver alike, unless the
# caller opted in to the network (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET).
if [ -z "${ROS_AUTOMATIC_DISCOVERY_RANGE:-}" ] && [ -z "${ROS_LOCALHOST_ONLY:-}" ]; then
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
fi
launch_scripts/setup_venv.sh
launch_scripts/setup_viewer.sh
cargo build --release -q -p sim_node -p terrain_estimator -p selector -p controller -p bag_recorder -p loco-eval
mkdir -p runs
bag="runs/demo_$(date +%Y%m%d_%H%M%S)"
LOCO_NO_BUILD=1 launch_scripts/run_stack.sh --record "$bag" --estimator "$estimator" &
stack=$!
trap 'kill -TERM $stack 2>/dev/null || true' EXIT
.venv/bin/python launch_scripts/drive_track.py --speed "$speed" | tee "$bag.summary.json"
kill -TERM "$stack" 2>/dev/null || true
wait "$stack" 2>/dev/null || true
trap - EXIT
.venv/bin/python launch_scripts/bag_summary.py "$bag"
# The paper's track metrics of this run, computed from the bag.
target/release/loco-eval bag "$bag"
# The run as a replay page: open it in any browser, offline.
target/release/loco-eval view "$bag" --out "$bag.html"
