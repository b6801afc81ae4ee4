"""Soak the realtime stack: run it for MINUTES on a flat patch, driven by a changing
command pattern, and report what a long run does to it (launch_scripts/soak.sh runs this).

- RSS and CPU of every node, sampled every 5 s (from /proc): a leak shows as a slope.
- Deadline misses: steps whose /joint_targets reached the recorder more than 20 ms (one
  policy period) after that step's /joint_states did.
- Bag completeness: every step between the first and the last recorded /joint_states.
- Falls (the robot reset with /sim/reset when it happens; counted).

Writes OUT/soak.json and OUT/soak.md; exit 1 when a node died or the bag has gaps.
"""
import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

ROOT = Path(__file__).resolve().parents[1]
NODES = ["sim_node", "terrain_estimator", "selector", "controller", "bag_recorder"]
PERIOD_S = 0.02
TICK = os.sysconf("SC_CLK_TCK")


def pids():
    """PID of each running node binary of this checkout."""
    out = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            exe = os.readlink(p / "exe")
        except OSError:
            continue
        name = Path(exe.removesuffix(" (deleted)")).name  # a rebuilt binary still runs
        if name in NODES and str(ROOT) in exe:
            out[name] = int(p.name)
    return out


def sample(pid):
    """(RSS MiB, CPU seconds) of a process."""
    status = Path(f"/proc/{pid}/status").read_text()
    rss_kb = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:"))
    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return rss_kb / 1024.0, (int(stat[11]) + int(stat[12])) / TICK


def command(t):
    """The drive pattern: circles of changing speed and direction that stay on the patch."""
    phase = int(t // 20) % 4
    vx = [0.5, 0.8, 0.3, 0.6][phase]
    wz = [0.4, -0.5, 0.3, -0.3][phase]
    return vx, wz


def analyse_bag(bag):
    from rosbags.highlevel import AnyReader
    states, targets = {}, {}
    with AnyReader([Path(bag)]) as r:
        cons = [c for c in r.connections if c.topic in ("/joint_states", "/joint_targets")]
        for con, t, raw in r.messages(connections=cons):
            m = r.deserialize(raw, con.msgtype)
            if con.topic == "/joint_states":
                step = round((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9) / PERIOD_S)
                states.setdefault(step, t)
            else:
                targets.setdefault(m.step, t)
    if not states:
        return {"steps": 0}
    first, last = min(states), max(states)
    expected = last - first + 1
    late = [s for s in states if s in targets and (targets[s] - states[s]) > PERIOD_S * 1e9]
    answered = [s for s in states if s in targets]
    lat = sorted((targets[s] - states[s]) / 1e6 for s in answered)
    pct = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] if lat else None
    return {
        "steps": len(states), "expected_steps": expected, "missing_steps": expected - len(states),
        "answered": len(answered), "deadline_misses": len(late), "miss_share": len(late) / max(1, len(answered)),
        "state_to_targets_ms_p50": pct(0.5), "state_to_targets_ms_p99": pct(0.99), "state_to_targets_ms_max": lat[-1] if lat else None,
    }


def stop_stack(stack):
    """SIGINT to the launcher's process group (every node), SIGKILL after 30 s."""
    if stack.poll() is None:
        os.killpg(stack.pid, signal.SIGINT)
    try:
        stack.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(stack.pid, signal.SIGKILL)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("minutes", type=float)
    ap.add_argument("--out", type=Path, default=ROOT / "soak")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    bag = a.out / "bag"
    if bag.exists():
        raise SystemExit(f"{bag} exists: pick another --out (a bag is never overwritten)")
    log = open(a.out / "stack.log", "w")
    launch = lambda: subprocess.Popen([str(ROOT / "launch_scripts/run_stack.sh"), "--terrain", "flat", "--record", str(bag)],
                                      stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True,
                                      env={**os.environ, "LOCO_NO_BUILD": "1"})
    stack = launch()
    rclpy.init()
    node = Node("soak_driver")
    pub = node.create_publisher(Twist, "/cmd_vel", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    reset = node.create_publisher(String, "/sim/reset", 10)
    last = {"odom": None}
    node.create_subscription(Odometry, "/odom", lambda m: last.__setitem__("odom", m), 10)
    t0 = time.time()
    # The stack's first /odom normally comes in about a second. Twice in CI (2026-12-21,
    # 2026-12-23) none came for 121 s: this participant (Fast DDS) never discovered the
    # simulator's (RustDDS) (docs/ros.md, "Discovery stalls"). A stack without /odom after
    # 60 s is stopped and started once more, its stalled bag kept aside as bag_stalled_start
    # and the restart counted in soak.json; a second one without /odom after 120 s stops
    # the soak, saying what was seen.
    restarts = []
    while last["odom"] is None:
        rclpy.spin_once(node, timeout_sec=0.1)
        waited = time.time() - t0
        if (waited > 60 and not restarts) or waited > 120 or stack.poll() is not None:
            seen = sorted(n for n, _ in node.get_topic_names_and_types())
            exited = stack.poll() is not None
            state = f"exited {stack.returncode}" if exited else "running (stopped now)"
            # Which of the simulator's writers this participant matched, and which nodes it
            # saw at all: participant discovery (SPDP) missing leaves every count at 0 and
            # sim_node unseen; endpoint discovery (SEDP) missing leaves sim_node seen.
            publishers = {t: node.count_publishers(t) for t in ("/odom", "/clock", "/imu", "/joint_states", "/tf", "/robot_description")}
            nodes = sorted(node.get_node_names())
            stop_stack(stack)
            what = (f"no /odom after {waited:.0f} s; stack {state}; publishers seen {publishers}; nodes seen {nodes}; "
                    f"topics seen {seen}")
            if exited or restarts:
                raise SystemExit(f"the stack did not come up (see stack.log): {what}; restarts {restarts}")
            print(f"soak: the stack did not come up ({what}): starting it once more", file=sys.stderr, flush=True)
            log.write(f"[soak] {what}: stopped, starting the stack once more\n")
            log.flush()
            restarts.append(what)
            if bag.exists():
                bag.rename(a.out / "bag_stalled_start")
            stack, t0 = launch(), time.time()
    series, falls, died = [], 0, []
    start, next_sample, fallen_since = time.time(), 0.0, None
    prev_cpu = {}
    while (t := time.time() - start) < a.minutes * 60:
        vx, wz = command(t)
        msg = Twist()
        msg.linear.x, msg.angular.z = vx, wz
        pub.publish(msg)
        rclpy.spin_once(node, timeout_sec=0.05)
        o = last["odom"].pose.pose
        up = 1 - 2 * (o.orientation.x ** 2 + o.orientation.y ** 2) > 0.5 and o.position.z > 0.2
        if not up and fallen_since is None:
            fallen_since, falls = t, falls + 1
        if fallen_since is not None and t - fallen_since > 2.0:
            reset.publish(String(data=str(falls)))
            fallen_since = None
        if t >= next_sample:
            row = {"t": round(t, 1)}
            for name, pid in pids().items():
                try:
                    rss, cpu = sample(pid)
                except (OSError, StopIteration):
                    continue
                pc = prev_cpu.get(name)
                row[name] = {"rss_mib": round(rss, 1), "cpu_pct": None if pc is None else round(100 * (cpu - pc[1]) / (t - pc[0]), 1)}
                prev_cpu[name] = (t, cpu)
            missing = [n for n in NODES if n not in row]
            if missing and t > 10:
                died.append((round(t, 1), missing))
            series.append(row)
            next_sample += 5.0
    node.destroy_node()
    rclpy.shutdown()
    stop_stack(stack)
    bag_stats = analyse_bag(bag)
    per_node = {}
    for n in NODES:
        rows = [r[n] for r in series if n in r]
        if not rows:
            continue
        rss = [r["rss_mib"] for r in rows]
        cpu = [r["cpu_pct"] for r in rows if r["cpu_pct"] is not None]
        # Growth over the run: mean of the last fifth against the first fifth after warm-up.
        k = max(1, len(rss) // 5)
        per_node[n] = {"rss_first_mib": rss[0], "rss_last_mib": rss[-1], "rss_max_mib": max(rss),
                       "rss_growth_mib": round(sum(rss[-k:]) / k - sum(rss[1:k + 1]) / k, 1) if len(rss) > 2 else 0.0,
                       "cpu_mean_pct": round(sum(cpu) / len(cpu), 1) if cpu else None}
    report = {"minutes": a.minutes, "falls": falls, "nodes_died": died, "discovery_restarts": restarts, "nodes": per_node, "bag": bag_stats, "samples": series}
    (a.out / "soak.json").write_text(json.dumps(report, indent=1))
    md = [f"# Soak: {a.minutes:g} min, realtime stack on flat, command pattern of circles", "",
          "| node | RSS first / last / max (MiB) | RSS growth (MiB) | CPU mean (%) |", "|---|---|---|---|"]
    for n, s in per_node.items():
        md.append(f"| {n} | {s['rss_first_mib']} / {s['rss_last_mib']} / {s['rss_max_mib']} | {s['rss_growth_mib']} | {s['cpu_mean_pct']} |")
    b = bag_stats
    md += ["", f"- steps recorded {b.get('steps')} of {b.get('expected_steps')} (missing {b.get('missing_steps')})",
           f"- deadline misses (targets > 20 ms after the state, at the recorder): {b.get('deadline_misses')} of {b.get('answered')} "
           f"({100 * b.get('miss_share', 0):.3f}%); state -> targets p50 {b.get('state_to_targets_ms_p50')} ms, p99 {b.get('state_to_targets_ms_p99')} ms",
           f"- falls (reset after 2 s): {falls}; nodes died: {died or 'none'}",
           f"- stack restarts for a discovery stall at start: {len(restarts)}"]
    (a.out / "soak.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    ok = not died and b.get("missing_steps", 1) == 0 and b.get("steps", 0) > 0
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()
