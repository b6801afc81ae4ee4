#!/usr/bin/env bash
# Start the whole stack on the multi-terrain track:
#   sim_node, terrain_estimator, selector, controller (+ bag_recorder with --record).
# Usage: launch_scripts/run_stack.sh [--lockstep] [--record DIR] [--policy NAME]
#                                    [--manifest FILE] [--track FILE] [--terrain CLASS]
#                                    [--seed N] [--wait-for-command] [--params YAML]
#                                    [--respawn [MAX]] [--estimator privileged|proprioceptive]
#                                    [--rt-core K]
# Realtime by default. Every log line is prefixed with its node's name. Ctrl-C or
# SIGTERM stops every node: SIGINT, then SIGTERM after 3 s, then SIGKILL after 2 s more
# (a hung node never hangs the launcher); the bag recorder is stopped last, after the
# publishers, so the tail of a run is recorded. If one node dies the others are stopped,
# unless --respawn: then a dead node is restarted (at most MAX times each, default 5).
# --estimator proprioceptive: the terrain estimator runs the manifest's blind estimator on
# the robot's state instead of forwarding the simulator's class (docs/estimation.md).
# --rt-core K: the controller alone on core K at SCHED_FIFO priority 50 with its memory
# locked (its cpu_affinity / thread_priority / lock_memory parameters), every other node on
# the other cores (docs/ros.md "Real-time"); FIFO and mlockall need root or CAP_SYS_NICE /
# CAP_IPC_LOCK, otherwise the controller says so and runs without them.
# Honours ROS_DOMAIN_ID. DDS stays on this machine unless you opt in to the network:
# ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST here (where neither it nor
# ROS_LOCALHOST_ONLY is set); ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET reaches other machines.
# Builds the nodes first unless LOCO_NO_BUILD=1.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

mode=realtime record="" policy="" manifest="policies/manifest.toml" track="" terrain="" seed="" wait_cmd=""
params="launch_scripts/params/stack.yaml" respawn=0 estimator="" rt_core=""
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
    --estimator) estimator="$2"; shift ;;
    --rt-core) rt_core="$2"; shift ;;
    --respawn)
      respawn=5
      if [[ "${2:-}" =~ ^[0-9]+$ ]]; then respawn="$2"; shift; fi ;;
    -h|--help) sed -n '2,23p' "$0"; exit 0 ;;
    *) echo "run_stack.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done

# --rt-core: the controller's core and the others' (from this process's affinity mask).
pin_others=()
if [ -n "$rt_core" ]; then
  allowed=()
  for part in $(taskset -pc $$ | sed 's/.*: //' | tr ',' ' '); do
    if [[ "$part" == *-* ]]; then allowed+=($(seq "${part%-*}" "${part#*-}")); else allowed+=("$part"); fi
  done
  others=()
  found=""
  for c in "${allowed[@]}"; do if [ "$c" = "$rt_core" ]; then found=1; else others+=("$c"); fi; done
  [ -n "$found" ] || { echo "run_stack.sh: --rt-core $rt_core is not a core this process may use (${allowed[*]})" >&2; exit 2; }
  [ ${#others[@]} -gt 0 ] || { echo "run_stack.sh: --rt-core needs two cores at least (one for the controller)" >&2; exit 2; }
  pin_others=(taskset -c "$(IFS=,; echo "${others[*]}")")
fi

if [ -z "${LOCO_NO_BUILD:-}" ]; then
  launch_scripts/setup_venv.sh >/dev/null
  cargo build --release -q -p sim_node -p terrain_estimator -p selector -p controller -p bag_recorder
fi
bin="$root/target/release"
export LOCO_LOG_PREFIXED=1
if [ -z "${ROS_AUTOMATIC_DISCOVERY_RANGE:-}" ] && [ -z "${ROS_LOCALHOST_ONLY:-}" ]; then
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
fi

pids=()
names=()
declare -A cmd restarts
launch() { # index: (re)start node i from its recorded command
  local i="$1" name="${names[$1]}"
  # exec: the pid is the node itself (signals reach it, not a subshell around it).
  eval "exec ${cmd[$name]}" > >(sed -u "s/^/$(printf '%-17s' "$name")| /") 2>&1 &
  pids[$i]=$!
}
start() { # name, command...
  local name="$1"; shift
  cmd[$name]=$(printf '%q ' "$@")
  restarts[$name]=0
  names+=("$name")
  launch $((${#names[@]} - 1))
}
alive_any() { for p; do kill -0 "$p" 2>/dev/null && return 0; done; return 1; }
stop_group() { # pids: SIGINT, SIGTERM after 3 s, SIGKILL after 2 s more
  [ $# -gt 0 ] || return 0
  kill -INT "$@" 2>/dev/null || true
  for _ in $(seq 30); do alive_any "$@" || return 0; sleep 0.1; done
  kill -TERM "$@" 2>/dev/null || true
  for _ in $(seq 20); do alive_any "$@" || return 0; sleep 0.1; done
  for p; do
    if kill -0 "$p" 2>/dev/null; then
      for i in "${!pids[@]}"; do [ "${pids[$i]}" = "$p" ] && echo "run_stack.sh: ${names[$i]} did not stop; killing it" >&2; done
      kill -KILL "$p" 2>/dev/null || true
    fi
  done
}
stop_all() {
  trap - INT TERM
  local publishers=() recorder=()
  for i in "${!pids[@]}"; do
    if [ "${names[$i]}" = bag_recorder ]; then recorder+=("${pids[$i]}"); else publishers+=("${pids[$i]}"); fi
  done
  stop_group "${publishers[@]}"
  stop_group "${recorder[@]}"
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
[ -n "$rt_core" ] && ctl_args+=(--ros-args -p "cpu_affinity:=[$rt_core]" -p thread_priority:=50 -p lock_memory:=true)

[ -n "$record" ] && start bag_recorder "${pin_others[@]}" "$bin/bag_recorder" --params "$params" --out "$record"
start controller "$bin/controller" "${ctl_args[@]}"
start selector "${pin_others[@]}" "$bin/selector" --params "$params" --manifest "$manifest"
est_args=(--params "$params" --manifest "$manifest")
[ -n "$estimator" ] && est_args+=(--mode "$estimator")
start terrain_estimator "${pin_others[@]}" "$bin/terrain_estimator" "${est_args[@]}"
start sim_node "${pin_others[@]}" "$bin/sim_node" "${sim_args[@]}"
echo "run_stack.sh: ${#pids[@]} nodes up (mode $mode, ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}, discovery ${ROS_AUTOMATIC_DISCOVERY_RANGE:-ROS_LOCALHOST_ONLY=${ROS_LOCALHOST_ONLY}}); drive it with /cmd_vel, Ctrl-C to stop"

# One node exiting stops the stack, unless --respawn restarts it.
while true; do
  set +e
  wait -n "${pids[@]}"
  rc=$?
  set -e
  stop=0
  for i in "${!pids[@]}"; do
    kill -0 "${pids[$i]}" 2>/dev/null && continue
    name="${names[$i]}"
    if [ "$respawn" -gt 0 ] && [ "${restarts[$name]}" -lt "$respawn" ]; then
      restarts[$name]=$((restarts[$name] + 1))
      echo "run_stack.sh: $name exited (status $rc); respawning it ($((restarts[$name])) of $respawn)" >&2
      launch "$i"
    else
      [ "$respawn" -gt 0 ] && echo "run_stack.sh: $name exited (status $rc) and was respawned $respawn times already" >&2
      echo "run_stack.sh: $name exited (status $rc); stopping the stack" >&2
      stop=1
    fi
  done
  [ "$stop" = 1 ] && break
done
stop_all
exit "$rc"
