#!/usr/bin/env bash
# rapier (loco-sim) vs MuJoCo on the same URDF, gains and machine, both engines on all
# cores, 64 robots each. Prints one JSON line per measurement and ends with
#   ratio=<rapier/mujoco robot-steps/s>   (flat ground, friction 1.0, trot pattern)
# Every pair (MuJoCo, rapier) is measured in R alternating rounds and the best of each
# engine is kept, because this VM's throughput drifts by 10-30% over minutes: the headline,
# and since 2026-12-24 each per-class row too (before, one run each, and a drift between the
# two engines' runs moved a row by as much).
# Usage: launch_scripts/bench_sim.sh [--robots N] [--seconds S] [--rounds R]
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
robots=64; seconds=10; rounds=3
while [ $# -gt 0 ]; do
  case "$1" in
    --robots) robots="$2"; shift 2;;
    --seconds) seconds="$2"; shift 2;;
    --rounds) rounds="$2"; shift 2;;
    *) echo "usage: $0 [--robots N] [--seconds S] [--rounds R]" >&2; exit 2;;
  esac
done
threads="$(nproc)"
steps=$(python3 -c "print(int(round($seconds / 0.005)))")
cargo build --release -q -p loco-sim --bin sim-bench --manifest-path "$root/Cargo.toml"
"$root/launch_scripts/setup_venv.sh"
bench="$root/target/release/sim-bench"
py="$root/.venv/bin/python"
rate() { python3 -c "import json,sys; print(json.loads(sys.stdin.read())['robot_steps_per_s'])"; }
max() { python3 -c "print(max($1, $2))"; }
declare -A rp
for terrain in flat flat_oil waves stepping_stones boxes; do
  for pattern in stand trot; do
    extra=""; [ "$terrain" = flat ] && extra="--friction 1.0"
    best_mj=0; best_rp=0
    for round in $(seq "$rounds"); do
      mj_out=$("$py" "$root/launch_scripts/mujoco_anymal.py" bench --robots "$robots" --steps "$steps" --threads "$threads" --pattern "$pattern")
      out=$("$bench" --robots "$robots" --seconds "$seconds" --threads "$threads" --terrain "$terrain" --pattern "$pattern" $extra)
      echo "$mj_out"; echo "$out"
      best_mj=$(max "$best_mj" "$(echo "$mj_out" | rate)"); best_rp=$(max "$best_rp" "$(echo "$out" | rate)")
    done
    rp[${terrain}_${pattern}]=$best_rp
    python3 -c "print('ratio_${terrain}_${pattern}=%.3f' % ($best_rp / $best_mj))"
  done
done
# The same scene in both engines for the one class MuJoCo's script can build: oil (friction
# 0.35, the class's nominal), where the standing pose splays onto the shanks in both.
# (MuJoCo's best of R runs against rapier's best of the oil row above.)
for pattern in stand trot; do
  best_mj=0
  for round in $(seq "$rounds"); do
    out=$("$py" "$root/launch_scripts/mujoco_anymal.py" bench --robots "$robots" --steps "$steps" --threads "$threads" --pattern "$pattern" --friction 0.35)
    echo "$out"; best_mj=$(max "$best_mj" "$(echo "$out" | rate)")
  done
  python3 -c "print('ratio_flat_oil_${pattern}_same_scene=%.3f' % (${rp[flat_oil_${pattern}]} / $best_mj))"
done
# Headline: flat ground, friction 1.0, trot, alternating rounds.
best_mj=0; best_rp=0
for round in $(seq "$rounds"); do
  mj_out=$("$py" "$root/launch_scripts/mujoco_anymal.py" bench --robots "$robots" --steps "$steps" --threads "$threads" --pattern trot)
  rp_out=$("$bench" --robots "$robots" --seconds "$seconds" --threads "$threads" --terrain flat --pattern trot --friction 1.0)
  mj_r=$(echo "$mj_out" | rate); rp_r=$(echo "$rp_out" | rate)
  echo "# headline round $round: mujoco $mj_r, rapier $rp_r robot-steps/s"
  best_mj=$(max "$best_mj" "$mj_r"); best_rp=$(max "$best_rp" "$rp_r")
done
echo "# headline (best of $rounds rounds): mujoco $best_mj, rapier $best_rp robot-steps/s"
echo "# MuJoCo runs on a flat plane for every row (its script has no terrain generator); the per-class"
echo "# ratios therefore show what each terrain costs rapier relative to MuJoCo's flat-ground speed."
python3 -c "print('ratio=%.3f' % ($best_rp / $best_mj))"
