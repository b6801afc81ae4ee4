#!/usr/bin/env bash
# Create the project's Python venv (.venv) with the wheels the scripts and tests use.
# Idempotent; needs only PyPI. Usage: launch_scripts/setup_venv.sh [extra packages...]
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
if [ ! -x "$root/.venv/bin/python" ]; then
  python3 -m venv "$root/.venv"
fi
"$root/.venv/bin/pip" install -q --disable-pip-version-check "numpy>=2" "mujoco==4.0.1" "onnxruntime==1.32.0" "onnx" "$@"
