#!/usr/bin/env bash
# Create the project's Python venv (.venv) with the wheels the scripts and tests use.
# Idempotent; needs only PyPI. Usage: launch_scripts/setup_venv.sh [extra packages...]
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
if [ ! -x "$root/.venv/bin/python" ]; then
  python3 -m venv "$root/.venv"
fi
"$root/.venv/bin/pip" install -q --disable-pip-version-check "numpy>=2" "mujoco==4.0.1" "onnxruntime==1.32.0" "onnx==1.23.2" "rosbags==0.11.9" "pytest==9.2.0" \
  "maturin==1.9.6" "gymnasium==1.2.2" "ray==2.52.1" \
  "ros-rclpy==9.1.2" ros-geometry-msgs ros-sensor-msgs ros-nav-msgs ros-std-msgs ros-rosgraph-msgs ros-diagnostic-msgs ros-visualization-msgs "ros-rmw-fastrtps-cpp==9.3.3" "$@"
