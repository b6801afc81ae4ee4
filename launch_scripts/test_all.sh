#!/usr/bin/env bash
# Every test of the project:
#   1. the Python venv (.venv: onnxruntime, rclpy + Fast DDS, rosbags, pytest),
#   2. the Rust tests (cargo test; dependencies optimised even in test builds),
#   3. the rclpy harness (tests/ros) against the release binaries, inside a
#      loopback-only network namespace with its own ROS_DOMAIN_ID.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
launch_scripts/setup_venv.sh
cargo test --workspace --all-targets
cargo build --release -p sim_node -p terrain_estimator -p selector -p controller -p bag_recorder -p loco-ros -p loco-train -p loco-eval
tests/ros/run.sh
