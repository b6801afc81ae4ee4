#!/usr/bin/env bash
# Fuzz each target of crates/fuzz for a wall-clock budget (the long offline runs; CI runs
# 300 cases per target from seed 0 inside `cargo test`):
#   launch_scripts/fuzz.sh MINUTES [TARGET ...]    (default: every target)
# Batches of LOCO_FUZZ_CASES (default 2000) cases with fixed seeds 1, 2, 3, ... until the
# target's budget is spent, so a failing batch reproduces with
#   LOCO_FUZZ_SEED=<seed> LOCO_FUZZ_CASES=<cases> cargo test --release -p loco-fuzz --test fuzz -- --exact <target>
# Logs in target/fuzz-runs/<target>.log; one summary line per target on stdout; exit 1 if
# any batch failed (its log has the shrunk input).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
minutes="${1:?usage: launch_scripts/fuzz.sh MINUTES [TARGET ...]}"
shift
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(controller_state_messages every_other_subscribed_type mcap_bags policy_manifests track_toml urdf_text)
cases="${LOCO_FUZZ_CASES:-2000}"
cargo test --release -q -p loco-fuzz --test fuzz --no-run >&2
mkdir -p target/fuzz-runs
status=0
for t in "${targets[@]}"; do
  log="target/fuzz-runs/$t.log"
  : > "$log"
  start=$(date +%s)
  end=$((start + minutes * 60))
  seed=0 batches=0 failed=0
  while [ "$(date +%s)" -lt "$end" ]; do
    seed=$((seed + 1))
    if LOCO_FUZZ_SEED=$seed LOCO_FUZZ_CASES=$cases cargo test --release -q -p loco-fuzz --test fuzz -- --exact "$t" >> "$log" 2>&1; then
      batches=$((batches + 1))
    else
      failed=$((failed + 1))
      echo "FAILED: seed $seed, $cases cases (reproduce: LOCO_FUZZ_SEED=$seed LOCO_FUZZ_CASES=$cases cargo test --release -p loco-fuzz --test fuzz -- --exact $t)" >> "$log"
      status=1
    fi
  done
  echo "$t: $(( $(date +%s) - start )) s, $((batches + failed)) batches of $cases cases (seeds 1-$seed), $((batches * cases)) cases passed, $failed batches failed"
done
exit $status
