#!/usr/bin/env bash
# The PPO cross-check (issue 16): loco-train and rsl_rl (PyPI rsl-rl-lib, torch on the CPU)
# train a flat policy from scratch on the same task (loco_sim is the Rust task loco-train
# steps), the same batch (512 envs x 24 steps) and the same PPO settings, side by side, one
# core each; then the learning curves at equal samples, both policies exported in the
# controller's contract into scratch libraries (OUT/<run>/library, the shipped library with
# `flat` replaced) and walked with `loco-train play` at 1 m/s.
#
#   launch_scripts/ppo_crosscheck.sh [--iterations N] [--seed S] [--out DIR]
#
# Defaults: 300 iterations (3.7 M samples each; 65 min on a 2-core AVX2 machine), seed 0, OUT=runs/ppo_crosscheck.
# Writes OUT/curves.png, OUT/table.md (compare_ppo.py), OUT/play_<run>.jsonl; the runs in
# OUT/loco_train and OUT/rsl_rl. Needs .venv-rsl (launch_scripts/setup_rsl_rl.sh, run here).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

iterations=300
seed=0
out=runs/ppo_crosscheck
while [ $# -gt 0 ]; do
  case "$1" in
    --iterations) iterations="$2"; shift 2 ;;
    --seed) seed="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    *) echo "unknown option '$1' (use --iterations N, --seed S, --out DIR)" >&2; exit 2 ;;
  esac
done
[[ "$iterations" =~ ^[1-9][0-9]*$ ]] || { echo "--iterations must be a positive integer, got '$iterations'" >&2; exit 2; }
[[ "$seed" =~ ^[0-9]+$ ]] || { echo "--seed must be a non-negative integer, got '$seed'" >&2; exit 2; }

launch_scripts/setup_rsl_rl.sh
cargo build --release -q -p loco-train
[ -f .venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1.32.0 ] || launch_scripts/setup_venv.sh >/dev/null
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$root/.venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1.32.0}"
mkdir -p "$out"
if [ -e "$out/loco_train/checkpoint.bin" ] || [ -e "$out/rsl_rl/train_log.csv" ]; then
  echo "$out already holds a cross-check run; remove it or pass another --out" >&2
  exit 2
fi

# One core each: loco-train's rollout and update on one thread; rsl_rl's torch on one
# intra-op thread (its env steps with rayon on whatever the other process leaves).
target/release/loco-train train --terrain flat --envs 512 --steps 24 --iterations "$iterations" \
  --seed "$seed" --out "$out/loco_train" --threads 1 --no-progress > "$out/loco_train.out" 2>&1 &
loco_pid=$!
.venv-rsl/bin/python launch_scripts/train_rsl_rl.py --terrain flat --envs 512 --steps 24 \
  --iterations "$iterations" --seed "$seed" --threads 1 --out "$out/rsl_rl" > "$out/rsl_rl.out" 2>&1 &
rsl_pid=$!
trap 'kill $loco_pid $rsl_pid 2>/dev/null || true' INT TERM
status=0
wait $loco_pid || { echo "loco-train failed: see $out/loco_train.out" >&2; status=1; }
wait $rsl_pid || { echo "train_rsl_rl.py failed: see $out/rsl_rl.out" >&2; status=1; }
[ $status -eq 0 ] || exit $status

# loco-train's policy into a scratch library beside rsl_rl's (train_rsl_rl.py wrote
# $out/rsl_rl/manifest.toml itself).
lib="$out/loco_train/library"
mkdir -p "$lib"
cp policies/manifest.toml policies/*.onnx "$lib/"
[ -d policies/estimator ] && cp -r policies/estimator "$lib/"
target/release/loco-train export --checkpoint "$out/loco_train/checkpoint.bin" --name flat --policies "$lib"

.venv-rsl/bin/python launch_scripts/compare_ppo.py --out "$out" \
  "loco-train=$out/loco_train/train_log.csv" "rsl_rl=$out/rsl_rl/train_log.csv" | tee "$out/table.md"

# One play each: on flat ground with one robot the seed changes nothing (the same run).
for run in loco_train rsl_rl; do
  onnx="$out/$run/flat.onnx"
  [ "$run" = loco_train ] && onnx="$lib/flat.onnx"
  for vx in 0.5 1.0; do
    target/release/loco-train play --policy "$onnx" --terrain flat --vx "$vx" --seconds 15 --json
  done > "$out/play_$run.jsonl"
  echo "$run: loco-train play at 0.5 and 1 m/s -> $out/play_$run.jsonl"
done
