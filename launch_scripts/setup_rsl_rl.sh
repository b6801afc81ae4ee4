#!/usr/bin/env bash
# The rsl_rl cross-check's own venv (.venv-rsl): torch (CPU use; PyPI's wheel brings its
# CUDA libraries, ~5 GB, which is why this is not the test venv), rsl-rl-lib, onnx, matplotlib
# and the loco_sim wheel built by launch_scripts/build_py.sh. Idempotent; needs only PyPI.
#   launch_scripts/setup_rsl_rl.sh && .venv-rsl/bin/python launch_scripts/train_rsl_rl.py --out runs/rsl_rl_flat
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv-rsl"
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --disable-pip-version-check "torch==2.15.0" "rsl-rl-lib==6.1.0" "tensordict==0.15.7" \
  "onnx==1.23.2" "onnxscript==0.7.2" "gymnasium==1.2.2" "numpy>=2" "matplotlib==3.10.8"
"$root/launch_scripts/build_py.sh" >/dev/null
wheel=$(ls -t "$root"/target/wheels/loco_sim-*.whl | head -1)
"$venv/bin/pip" install -q --disable-pip-version-check --force-reinstall --no-deps "$wheel"
echo "setup_rsl_rl.sh: $venv ready ($(basename "$wheel"))"
