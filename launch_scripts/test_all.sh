#!/usr/bin/env bash
# Every test of the project. Installs what the tests need first: the Python venv
# (.venv) with the onnxruntime wheel whose libonnxruntime.so the ONNX tests load.
# Dependencies are optimised even in test builds (see Cargo.toml), so the
# physics-heavy tests run at near-release speed.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
launch_scripts/setup_venv.sh
cargo test --workspace --all-targets
