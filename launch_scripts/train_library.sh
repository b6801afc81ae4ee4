#!/usr/bin/env bash
# Train the policy library on the true terrain, in priority order, resumable at any
# moment: compute accumulates across many invocations (sessions).
#
#   launch_scripts/train_library.sh [--minutes M] [--parallel N] [--runs "NAME ..."]
#
# Each run lives in policies/training/<name>/: its recipe train.toml (every setting that
# differs from the defaults), checkpoint.bin, train_log.csv, plots, train.out; commit
# them between sessions. A run with a checkpoint resumes it exactly (network, optimiser,
# normaliser, curriculum, counters: `loco-train train --resume`); a new one starts as its
# recipe says. Runs that reached their recipe's iteration target are skipped; the next
# ones in the priority list below start. N runs go side by side, one core
# each (default N = number of cores), for at most M minutes in all (default 60); when one
# reaches its target, the next pending run starts on its core. --runs trains only the named runs, in the order given (default: the
# whole library in priority order). Invocations side by side train different runs (each run holds the lock
# policies/training/<name>/.lock while it trains). Export a finished run with
#   target/release/loco-train export --checkpoint policies/training/<name>/checkpoint.bin
#
# Since 2026-12-24 (fourth session) first: the two-teacher boxes distillations (boxes_two_teachers*; boxes_two_teachers_fine ships as the library v11 boxes policy) and the turning teacher they read, boxes_sym_yaw_at_150 (docs/training.md "Two teachers by command"). Before them, from 2026-12-24 (third session): boxes_sym_yaw_spread_from_shipped (at its target, not shipped), the yaw-weighted boxes
# fine-tune with every command spread over the grid (docs/training.md). Before it, from 2026-12-24: the sweep runs of the library v10 (mirror-augmented specialists from
# the generalist, and boxes fine-tunes from the shipped boxes policy; docs/training.md).
# Before that, from 2026-12-23: the running-pace boxes teacher and its students (library v8.3), and
# the generalist distilled with the privileged boxes teacher (generalist_sym_distill_priv).
# Priority since 2026-12-18: the symmetric lineage (flat_sym and the specialists fine-tuned
# from it with mirror augmentation, docs/training.md "From a symmetric start"), then the rest.
# Earlier priority: the classes whose ground the terrain-truth fix changed (2026-12-16: stone
# pits, box voids and wave troughs were filled at -1 cm, waves spawned the feet inside
# the heightfield) come first; flat and flat_oil were trained on ground that did not change.
# flat_oil is retrained because the physics moved to explicit Coriolis terms (2026-12-16,
# docs/sim.md "Solver settings"), under which the shipped one slides more; flat v2 tracks
# the same under both.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

minutes=60
parallel=$(nproc)
while [ $# -gt 0 ]; do
  case "$1" in
    --minutes) minutes="$2"; shift 2 ;;
    --parallel) parallel="$2"; shift 2 ;;
    --runs) runs="$2"; shift 2 ;;
    *) echo "unknown option '$1' (use --minutes M, --parallel N, --runs \"NAME ...\")" >&2; exit 2 ;;
  esac
done

library="boxes_two_teachers_fine boxes_two_teachers_fine_fast boxes_two_teachers boxes_two_teachers_from_yaw boxes_sym_yaw_at_150 boxes_sym_yaw_spread_from_shipped boxes_sym_yaw_from_shipped boxes_sym_yaw_run_from_shipped flat_oil_from_generalist_sym stepping_stones_from_generalist_sym boxes_sym_from_shipped waves_from_generalist_sym flat_oil_from_generalist boxes_from_generalist_ppo stepping_stones_from_generalist boxes_student_from_generalist2 boxes_student_from_generalist generalist_sym_distill_priv3 boxes_teacher_run2 boxes_student_teacher_run2 generalist_sym_distill_priv2 boxes_student_run boxes_teacher_run boxes_student_teacher_run generalist_sym_distill_priv boxes_walk_big_batch boxes_teacher boxes_student boxes_teacher_free boxes_student_free generalist_sym_ppo_anchor boxes_sym_anchor_grid_walk2 generalist_sym_distill_v2_more generalist_sym_distill_v3 boxes_sym_anchor_grid_run boxes_sym_anchor_grid_walk boxes_sym_anchor_grid_walk_s2 generalist_sym_distill_v2 boxes_sym_anchor_grid_s2 flat_sym boxes_sym waves_sym flat_oil_sym boxes_sym_high boxes_sym_high_nomirror waves_sym_high generalist_sym_distill stepping_stones_sym_grid boxes_sym_v2 boxes_sym_cross boxes_sym_handover boxes_sym_handover_nm waves_sym_cross_boxes waves_sym_cross_boxes_s2 waves_sym_cross_boxes_share05 flat_sym_cross_stones boxes_sym_anchor boxes_sym_anchor5 boxes_sym_cross_s2 boxes_sym_anchor_grid boxes_sym_fwd boxes_sym_handover_short flat_oil_sym_handover flat_oil_sym_nm stepping_stones_sym generalist_distill boxes_v7 boxes_v6 waves_v5 boxes_v5 waves_v4 generalist_v3 generalist_v4 boxes_v3 waves_v3 flat_oil_v3 flat_v3 boxes_yaw_mirror boxes_yaw_cells boxes_v4 waves stepping_stones stepping_stones_v5 boxes generalist flat_oil"
if [ -n "${runs:-}" ]; then
  for name in $runs; do
    [ -f "policies/training/$name/train.toml" ] || { echo "--runs: no run '$name' (no policies/training/$name/train.toml; runs: $library)" >&2; exit 2; }
  done
  library="$runs"
fi

cargo build --release -p loco-train >&2

last_iteration() { # the last logged iteration of a run (0 if none)
  local log="$1/train_log.csv"
  [ -f "$log" ] && tail -n +2 "$log" | tail -1 | cut -d, -f1 | grep -E '^[0-9]+$' || echo 0
}
target_iterations() { # the recipe's iteration target (top level: before its first [table])
  sed -n '/^\[/q; s/^iterations *= *\([0-9]*\).*/\1/p' "$1/train.toml"
}

pending=()
for name in $library; do
  dir="policies/training/$name"
  [ -f "$dir/train.toml" ] || { echo "$dir/train.toml is missing: every run needs its recipe" >&2; exit 2; }
  done_its=$(last_iteration "$dir")
  target=$(target_iterations "$dir")
  if [ -f "$dir/checkpoint.bin" ] && [ "$done_its" -ge "$target" ]; then
    echo "$name: done ($done_its of $target iterations)" >&2
    continue
  fi
  # A run another invocation is training holds its lock: leave it to that one.
  if ! flock -n "$dir/.lock" true; then
    echo "$name: being trained by another invocation (lock $dir/.lock)" >&2
    continue
  fi
  pending+=("$name")
done

if [ ${#pending[@]} -eq 0 ]; then
  echo "every run of the library reached its target; export them with loco-train export" >&2
  exit 0
fi

# N slots: when a run reaches its target (or fails), the next pending run takes its
# core for what is left of the M minutes, so the cores stay busy to the end.
deadline=$(( $(date +%s) + minutes * 60 ))
start_run() {
  local name="$1" dir="policies/training/$1" left resume=()
  left=$(( (deadline - $(date +%s)) / 60 ))
  if [ "$left" -lt 2 ]; then
    echo "$name: not started (less than 2 of the $minutes minutes left)" >&2
    return 1
  fi
  if [ -f "$dir/checkpoint.bin" ]; then
    resume=(--resume)
    echo "$name: resuming at iteration $(last_iteration "$dir") of $(target_iterations "$dir") for up to $left minutes" >&2
  else
    echo "$name: starting as $dir/train.toml says, for up to $left minutes" >&2
  fi
  flock -n "$dir/.lock" target/release/loco-train train --config "$dir/train.toml" --out "$dir" --minutes "$left" \
    --threads 1 --no-progress "${resume[@]}" >> "$dir/train.out" 2>&1 &
}
status=0
running=0
next=0
while [ "$next" -lt ${#pending[@]} ] && [ "$running" -lt "$parallel" ]; do
  start_run "${pending[$next]}" && running=$((running + 1))
  next=$((next + 1))
done
while [ "$running" -gt 0 ]; do
  wait -n || status=$?
  running=$((running - 1))
  while [ "$next" -lt ${#pending[@]} ] && [ "$running" -lt "$parallel" ]; do
    start_run "${pending[$next]}" && running=$((running + 1))
    next=$((next + 1))
  done
done
exit $status
