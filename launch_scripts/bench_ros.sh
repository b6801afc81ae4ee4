#!/usr/bin/env bash
# ROS graph benchmarks, inside a loopback-only network namespace (needs root):
#  - lockstep: real-time factor and controller latency/inference (20 s of driving),
#  - realtime: message rates achieved per topic (10 s recorded to a bag).
# On a 40 m flat patch (no falls to cut a run short).
# Usage: launch_scripts/bench_ros.sh [--rt-core K] [MANIFEST]   (default policies/manifest.toml)
# --rt-core K: the controller alone on core K at FIFO priority (run_stack.sh --rt-core).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
manifest=policies/manifest.toml
rt=""
while [ $# -gt 0 ]; do
  case "$1" in
    --rt-core) rt="--rt-core $2"; shift 2 ;;
    -*) echo "bench_ros.sh: unknown option $1 (use --rt-core K, then the manifest)" >&2; exit 2 ;;
    *) manifest="$1"; shift ;;
  esac
done
cargo build --release -q -p sim_node -p terrain_estimator -p selector -p controller -p bag_recorder
ns="loco_bench_$$"
ip netns add "$ns"
trap 'ip netns del "$ns" 2>/dev/null || true' EXIT
ip netns exec "$ns" ip link set lo up
out="$(mktemp -d)"
ip netns exec "$ns" env ROS_DOMAIN_ID=$(( ($$ % 200) + 20 )) bash -c "
  set -e
  for mode in lockstep realtime; do
    rec=''
    [ \$mode = realtime ] && rec=\"--record $out/bag\"
    LOCO_NO_BUILD=1 launch_scripts/run_stack.sh --\$mode --terrain flat --manifest $manifest $rt \$rec > $out/\$mode.log 2>&1 &
    pid=\$!
    # Lockstep: 0.3 m/s for 90 s of sim time (27 m: the 40 m patch and its apron end at
    # 30 m; at 1 m/s the robot walked off the world in 2-3 s of wall time, before the
    # nodes' first 2 s stats window). Realtime: 10 s at 1 m/s.
    if [ \$mode = lockstep ]; then speed=0.3; sim_s=90; secs=20; else speed=1.0; sim_s=1000; secs=10; fi
    timeout \$((secs + 60)) .venv/bin/python launch_scripts/drive_track.py --speed \$speed --timeout \$sim_s --wall-timeout \$secs > $out/\$mode.json || true
    kill -TERM \$pid; wait \$pid || true
  done
"
echo "== lockstep =="
grep -h "stats:" "$out/lockstep.log" | tail -4 || echo "(no stats line: the lockstep run ended within its first 2 s; see $out/lockstep.log)"
echo "== realtime =="
grep -h "stats:" "$out/realtime.log" | tail -2
.venv/bin/python - "$out/bag" <<'PY'
import sys
from collections import Counter
from pathlib import Path
from rosbags.highlevel import AnyReader
c, t = Counter(), {}
with AnyReader([Path(sys.argv[1])]) as r:
    for con, ts, _ in r.messages():
        c[con.topic] += 1
        lo, hi = t.get(con.topic, (ts, ts))
        t[con.topic] = (min(lo, ts), max(hi, ts))
for k in sorted(c):
    lo, hi = t[k]
    rate = (c[k] - 1) / ((hi - lo) * 1e-9) if hi > lo else 0.0
    print(f"rate {k}: {rate:.1f} Hz ({c[k]} messages)")
PY
echo "logs: $out"
