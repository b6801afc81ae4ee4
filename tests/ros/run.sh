#!/usr/bin/env bash
# Run the rclpy harness inside a loopback-only network namespace with its own
# ROS_DOMAIN_ID, so no discovery traffic leaves the machine (DESIGN.md).
# Needs root (ip netns), the venv (launch_scripts/setup_venv.sh) and the release
# binaries (cargo build --release). Extra arguments go to pytest.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
ns="loco_test_$$"
ip netns add "$ns"
trap 'ip netns del "$ns" 2>/dev/null || true' EXIT
ip netns exec "$ns" ip link set lo up
domain=$(( ($$ % 200) + 20 ))
# And every participant (Fast DDS in rclpy, RustDDS in the nodes) localhost-only, as the
# launchers run by default: the harness checks that mode interoperates.
ip netns exec "$ns" env ROS_DOMAIN_ID="$domain" RMW_IMPLEMENTATION=rmw_fastrtps_cpp ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
  "$root/.venv/bin/python" -m pytest -q tests/ros "$@"
