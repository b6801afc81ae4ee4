#!/usr/bin/env bash
# Every test of the project:
#   1. the Python venv (.venv: onnxruntime, rclpy + Fast DDS, rosbags, pytest),
#   2. formatting and lints (cargo fmt --check with .rustfmt.toml, clippy -D warnings), the Rust tests
#      (cargo test; dependencies optimised even in test builds), the vendored rapier's check (published crate + patches/ == the tree) and its
#      own multibody and joint tests on the patched source,
#   3. the Python env (`loco_sim`, crates/py: the wheel built and installed, tests/py),
#      and the rclpy harness (tests/ros) against the release binaries, inside a
#      loopback-only network namespace with its own ROS_DOMAIN_ID,
#   4. the replay viewer's browser test (headless Chromium, in tests/ros/test_visualization.py;
#      launch_scripts/setup_viewer.sh installs three.js, playwright-core, Chromium and ffmpeg),
#   5. a one-minute soak of the realtime stack (launch_scripts/soak.sh), in such a namespace too.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
launch_scripts/setup_venv.sh
launch_scripts/setup_viewer.sh --browser
cargo fmt --all --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace --all-targets
crates/vendor/rapier3d/check_patches.sh
# The vendored crate is not a workspace member: its tests build on their own, with its
# published Cargo.lock, into a target directory of their own, at opt-level 1 (quick to
# build, and fast enough for its physics tests).
rapier_tests=(--manifest-path crates/vendor/rapier3d/Cargo.toml --target-dir target/vendor-rapier3d --locked)
CARGO_PROFILE_DEV_OPT_LEVEL=1 cargo test "${rapier_tests[@]}" --lib -- dynamics::joint
CARGO_PROFILE_DEV_OPT_LEVEL=1 cargo test "${rapier_tests[@]}" --test 'multibody_*' --test 'joint_*' \
  --test issue_499_angular_limits --test issue_746_prismatic_axis_frames --test issue_952_simd_joint_offset_com \
  --test issue_954_multibody_parallel_contact --test issue_968_multibody_weld_settle --test loop_closure_com_repro
cargo build --release -p sim_node -p terrain_estimator -p selector -p controller -p bag_recorder -p loco-ros -p loco-train -p loco-eval
# The Python env (crates/py): the wheel built and installed, its tests (no torch, no DDS),
# and the report on a local Ray cluster: in a loopback-only network namespace too.
launch_scripts/build_py.sh
launch_scripts/in_netns.sh "$root/.venv/bin/python" -m pytest -q tests/py
tests/ros/run.sh
# One minute of the soak (launch_scripts/soak.sh): no node dies, no step is missing from the bag.
rm -rf target/soak-ci
launch_scripts/in_netns.sh launch_scripts/soak.sh 1 --out target/soak-ci
