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
# each (default N = number of cores), each for at most M minutes in this invocation
# (default 60). --runs trains only the named runs, in the order given (default: the
# whole library in priority order). Invocations side by side train different runs (each run holds the lock
# policies/training/<name>/.lock while it trains). Export a finished run with
#   target/release/loco-train export --checkpoint policies/training/<name>/checkpoint.bin
#
# Priority: the classes whose ground the terrain-truth fix changed (2026-12-16: stone
# pits, box voids and wave troughs were filled at -1 cm, waves spawned the feet inside
# the heightfield) come first; flat and flat_oil were trained on ground that did not change.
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

library="waves stepping_stones boxes generalist"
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
target_iterations() { # the recipe's iteration target
  sed -n 's/^iterations *= *\([0-9]*\).*/\1/p' "$1/train.toml"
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

pids=()
for name in "${pending[@]:0:$parallel}"; do
  dir="policies/training/$name"
  if [ -f "$dir/checkpoint.bin" ]; then
    resume=(--resume)
    echo "$name: resuming at iteration $(last_iteration "$dir") of $(target_iterations "$dir")" >&2
  else
    resume=()
    echo "$name: starting as $dir/train.toml says" >&2
  fi
  flock -n "$dir/.lock" target/release/loco-train train --config "$dir/train.toml" --out "$dir" --minutes "$minutes" \
    --threads 1 --no-progress "${resume[@]}" >> "$dir/train.out" 2>&1 &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do
  wait "$pid" || status=$?
done
exit $status
