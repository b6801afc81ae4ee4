#!/usr/bin/env bash
# Every test of the project. Dependencies are optimised even in test builds (see
# Cargo.toml), so the physics-heavy tests run at near-release speed.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
cargo test --workspace --all-targets
