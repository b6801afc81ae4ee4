#!/usr/bin/env bash
# Run the rclpy harness inside a loopback-only network namespace with its own
# ROS_DOMAIN_ID (launch_scripts/in_netns.sh), so no discovery traffic leaves the machine
# (DESIGN.md). Every participant (Fast DDS in rclpy, RustDDS in the nodes) is localhost-only,
# as the launchers run by default: the harness checks that mode interoperates.
# Needs root (ip netns), the venv (launch_scripts/setup_venv.sh) and the release
# binaries (cargo build --release). Extra arguments go to pytest.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
exec launch_scripts/in_netns.sh "$root/.venv/bin/python" -m pytest -q tests/ros "$@"
