#!/usr/bin/env bash
# Start the whole stack on the multi-terrain track:
#   sim_node, terrain_estimator, selector, controller (+ bag_recorder with --record).
# Usage: launch_scripts/run_stack.sh [--lockstep] [--record DIR] [--policy NAME]
#                                    [--manifest FILE] [--track FILE] [--terrain CLASS]
#                                    [--seed N] [--wait-for-command] [--params YAML]
# Realtime by default. Every log line is prefixed with its node's name. Ctrl-C or
# SIGTERM stops every node; if one node dies, the others are stopped too.
# Honours ROS_DOMAIN_ID. Builds the nodes first unless LOCO_NO_BUILD=1.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

mode=realtime record="" policy="" manifest="policies/manifest.toml" track="" terrain="" seed="" wait_cmd=""
params="launch_scripts/params/stack.yaml"
while [ $# -gt 0 ]; do
  case "$1" in
    --lockstep) mode=lockstep ;;
    --realtime) mode=realtime ;;
    --record) record="$2"; shift ;;
    --policy) policy="$2"; shift ;;
    --manifest) manifest="$2"; shift ;;
    --track) track="$2"; shift ;;
    --terrain) terrain="$2"; shift ;;
    --seed) seed="$2"; shift ;;
    --wait-for-command) wait_cmd=1 ;;
    --params) params="$2"; shift ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "run_stack.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done

if [ -z "${LOCO_NO_BUILD:-}" ]; then
  launch_scripts/setup_venv.sh >/dev/null
  cargo build --release -q -p sim_node -p terrain_estimator -p selector -p controller -p bag_recorder
fi
bin="$root/target/release"
export LOCO_LOG_PREFIXED=1

pids=()
names=()
start() { # name, command...
  local name="$1"; shift
  "$@" > >(sed -u "s/^/$(printf '%-17s' "$name")| /") 2>&1 &
  pids+=($!)
  names+=("$name")
}
stop_all() {
  trap - INT TERM
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  sleep 0.5
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap 'echo "run_stack.sh: stopping"; stop_all; exit 0' INT TERM

sim_args=(--params "$params" --mode "$mode")
[ -n "$track" ] && sim_args+=(--track "$track")
[ -n "$terrain" ] && sim_args+=(--terrain "$terrain")
[ -n "$seed" ] && sim_args+=(--seed "$seed")
ctl_args=(--params "$params" --manifest "$manifest")
[ -n "$policy" ] && ctl_args+=(--policy "$policy")
[ -n "$wait_cmd" ] && ctl_args+=(--wait-for-command)

[ -n "$record" ] && start bag_recorder "$bin/bag_recorder" --params "$params" --out "$record"
start controller "$bin/controller" "${ctl_args[@]}"
start selector "$bin/selector" --params "$params" --manifest "$manifest"
start terrain_estimator "$bin/terrain_estimator" --params "$params"
start sim_node "$bin/sim_node" "${sim_args[@]}"
echo "run_stack.sh: ${#pids[@]} nodes up (mode $mode, ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}); drive it with /cmd_vel, Ctrl-C to stop"

# One node exiting stops the stack.
set +e
wait -n "${pids[@]}"
rc=$?
set -e
for i in "${!pids[@]}"; do
  if ! kill -0 "${pids[$i]}" 2>/dev/null; then echo "run_stack.sh: ${names[$i]} exited (status $rc); stopping the stack" >&2; fi
done
stop_all
exit "$rc"
