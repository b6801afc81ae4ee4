#!/usr/bin/env bash
# Build the `loco_sim` Python package (crates/py: PyO3 + maturin, one abi3 wheel for
# CPython >= 3.9) and install it into the project's venv (.venv, made by setup_venv.sh if
# missing). Afterwards:
#   .venv/bin/python -c "import loco_sim; env = loco_sim.make_vec('flat', num_envs=8, seed=3)"
# The wheel is left in target/wheels/ for other environments (pip install it there).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
launch_scripts/setup_venv.sh >/dev/null
.venv/bin/maturin build --release -q -m crates/py/Cargo.toml -o target/wheels
wheel=$(ls -t target/wheels/loco_sim-*.whl | head -1)
.venv/bin/pip install -q --disable-pip-version-check --force-reinstall --no-deps "$wheel"
echo "build_py.sh: installed $(basename "$wheel") into .venv"
