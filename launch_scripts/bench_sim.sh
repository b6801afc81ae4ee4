#!/usr/bin/env bash
# rapier (loco-sim) vs MuJoCo on the same URDF, gains and machine, both engines on all
# cores, 64 robots each. Prints one JSON line per measurement and ends with
#   ratio=<rapier/mujoco robot-steps/s>   (flat ground, friction 1.0, trot pattern)
# Usage: launch_scripts/bench_sim.sh [--robots N] [--seconds S]
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
robots=64; seconds=10
while [ $# -gt 0 ]; do
  case "$1" in
    --robots) robots="$2"; shift 2;;
    --seconds) seconds="$2"; shift 2;;
    *) echo "usage: $0 [--robots N] [--seconds S]" >&2; exit 2;;
  esac
done
threads="$(nproc)"
steps=$(python3 -c "print(int(round($seconds / 0.005)))")
cargo build --release -q -p loco-sim --bin sim-bench --manifest-path "$root/Cargo.toml"
"$root/launch_scripts/setup_venv.sh"
bench="$root/target/release/sim-bench"
py="$root/.venv/bin/python"
rate() { python3 -c "import json,sys; print(json.loads(sys.stdin.read())['robot_steps_per_s'])"; }
declare -A mj
for pattern in stand trot; do
  out=$("$py" "$root/launch_scripts/mujoco_anymal.py" bench --robots "$robots" --steps "$steps" --threads "$threads" --pattern "$pattern")
  echo "$out"; mj[$pattern]=$(echo "$out" | rate)
done
for terrain in flat flat_oil waves stepping_stones boxes; do
  for pattern in stand trot; do
    extra=""; [ "$terrain" = flat ] && extra="--friction 1.0"
    out=$("$bench" --robots "$robots" --seconds "$seconds" --threads "$threads" --terrain "$terrain" --pattern "$pattern" $extra)
    echo "$out"
    r=$(echo "$out" | rate)
    python3 -c "print('ratio_${terrain}_${pattern}=%.3f' % ($r / ${mj[$pattern]}))"
    [ "$terrain" = flat ] && [ "$pattern" = trot ] && headline=$(python3 -c "print('%.3f' % ($r / ${mj[$pattern]}))")
  done
done
echo "# MuJoCo runs on a flat plane for every row (its script has no terrain generator); the per-class"
echo "# ratios therefore show what each terrain costs rapier relative to MuJoCo's flat-ground speed."
echo "ratio=$headline"
