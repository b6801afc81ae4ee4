#!/usr/bin/env bash
# The main job until the ROS graph exists: build loco-sim and drop ANYmal-D on the
# 65 m multi-terrain track, hold the standing pose for 10 s, print a state report.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cargo build --release -q -p loco-sim --manifest-path "$root/Cargo.toml"
exec "$root/target/release/sim-demo" "$@"
