#!/usr/bin/env bash
# Run a command inside a loopback-only network namespace with its own ROS_DOMAIN_ID and
# localhost-only discovery (DESIGN.md, "Tests that speak DDS"): no DDS traffic leaves the
# machine, and runs side by side do not hear each other. Needs root (ip netns).
#   launch_scripts/in_netns.sh COMMAND [ARGS...]
set -euo pipefail
ns="loco_test_$$"
ip netns add "$ns"
trap 'ip netns del "$ns" 2>/dev/null || true' EXIT
ip netns exec "$ns" ip link set lo up
domain=$(( ($$ % 200) + 20 ))
ip netns exec "$ns" env ROS_DOMAIN_ID="$domain" RMW_IMPLEMENTATION=rmw_fastrtps_cpp ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST "$@"
