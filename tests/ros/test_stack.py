"""The ROS 2 graph from a user's side: real rclpy (Fast DDS) against our nodes."""
import collections
import csv
import json
import math
import os
import subprocess
import time
from pathlib import Path

import pytest
import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from std_msgs.msg import String
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState

from conftest import BIN, MANIFEST, ROOT, SPECIALISTS, selected_policy, wait_until

EXPECTED_TOPICS = {
    "/cmd_vel": "geometry_msgs/msg/Twist",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/imu": "sensor_msgs/msg/Imu",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/robot_description": "std_msgs/msg/String",
    "/terrain/markers": "visualization_msgs/msg/MarkerArray",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/terrain/ground_truth": "locomotion_msgs/msg/TerrainEstimate",
    "/terrain/estimate": "locomotion_msgs/msg/TerrainEstimate",
    "/selector/active_policy": "locomotion_msgs/msg/PolicySelection",
    "/joint_targets": "locomotion_msgs/msg/JointTargets",
}


class OdomWatch:
    def __init__(self, node):
        self.last = None
        node.create_subscription(Odometry, "/odom", self.cb, 10)

    def cb(self, m):
        self.last = m

    def x(self):
        return self.last.pose.pose.position.x

    def upright(self):
        q = self.last.pose.pose.orientation
        return 1 - 2 * (q.x * q.x + q.y * q.y) > 0.7 and self.last.pose.pose.position.z > 0.3


def drive(node, pub, vx, seconds, wz=0.0):
    m = Twist()
    m.linear.x, m.angular.z = float(vx), float(wz)
    t0 = time.time()
    while time.time() - t0 < seconds:
        pub.publish(m)
        rclpy.spin_once(node, timeout_sec=0.05)


def spin_for(node, seconds):
    t0 = time.time()
    while time.time() - t0 < seconds:
        rclpy.spin_once(node, timeout_sec=0.05)


def cmd_pub(node, reliable=True):
    q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)
    pub = node.create_publisher(Twist, "/cmd_vel", q)
    wait_until(lambda: pub.get_subscription_count() > 0, 30, "the controller to subscribe /cmd_vel", node)
    return pub


def read_bag(path, topics):
    out = {t: [] for t in topics}
    with AnyReader([Path(path)]) as r:
        cons = [c for c in r.connections if c.topic in topics]
        for con, _, raw in r.messages(connections=cons):
            out[con.topic].append(r.deserialize(raw, con.msgtype))
    return out


def test_every_design_topic_exists_with_its_type(stack, node):
    stack.full()

    def all_there():
        types = dict(node.get_topic_names_and_types())
        names = node.get_node_names()
        return all(types.get(t) == [ty] for t, ty in EXPECTED_TOPICS.items()) and all(
            n in names for n in ["sim_node", "terrain_estimator", "selector", "controller"])

    try:
        wait_until(all_there, 30, "every topic of DESIGN.md", node)
    finally:
        types = dict(node.get_topic_names_and_types())
    for t, ty in EXPECTED_TOPICS.items():
        assert types.get(t) == [ty], f"{t}: {types.get(t)}"
    names = node.get_node_names()
    for n in ["sim_node", "terrain_estimator", "selector", "controller"]:
        assert n in names, names


@pytest.mark.parametrize("reliable", [True, False], ids=["reliable", "best_effort"])
def test_cmd_vel_moves_the_robot_and_the_watchdog_stops_it(stack, node, reliable):
    stack.full()
    odom = OdomWatch(node)
    pub = cmd_pub(node, reliable)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    x0 = odom.x()
    drive(node, pub, 0.8, 4.0)
    assert odom.upright(), "the robot fell"
    assert odom.x() - x0 > 1.0, f"moved only {odom.x() - x0:.2f} m in 4 s at 0.8 m/s"
    # Stop publishing: the watchdog zeroes the command after 0.5 s.
    spin_for(node, 3.0)
    assert "no /cmd_vel for 0.5 s: zero command" in stack.log("controller")
    assert abs(odom.last.twist.twist.linear.x) < 0.3, odom.last.twist.twist.linear.x
    assert odom.upright()


def test_sim_reset_restarts_the_episode_in_the_simulator_and_the_controller(stack, node):
    stack.full()
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    x0 = odom.x()
    drive(node, pub, 0.8, 3.0)
    assert odom.x() - x0 > 0.8, "the robot must have walked away from the spawn before the reset"
    # Let the watchdog zero the command first, so the robot stands after the reset.
    wait_until(lambda: "no /cmd_vel for 0.5 s: zero command" in stack.log("controller"), 10, "the watchdog", node)
    reset = node.create_publisher(String, "/sim/reset", 10)
    wait_until(lambda: reset.get_subscription_count() >= 2, 30, "sim_node and the controller on /sim/reset", node)
    reset.publish(String(data="3"))
    wait_until(lambda: "reset at step" in stack.log("sim_node"), 10, "the simulator's reset line", node)
    wait_until(lambda: "/sim/reset ('3'): observation history and previous action reset" in stack.log("controller"), 10,
               "the controller's reset line", node)
    wait_until(lambda: abs(odom.x() - x0) < 0.3, 5, f"the robot back at the spawn x {x0:.2f} after the reset", node)
    drive(node, pub, 0.8, 2.0)
    assert odom.upright() and odom.x() - x0 > 0.4, "it walks again after the reset"


def test_nan_and_huge_commands_are_refused(stack, node):
    stack.full()
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    drive(node, pub, float("nan"), 1.0)
    drive(node, pub, 1e6, 1.0, wz=-1e9)
    drive(node, pub, float("inf"), 0.5)
    log = stack.log("controller")
    assert "refused /cmd_vel with non-finite values" in log, log
    assert "refused /cmd_vel (vx 1000000" in log, log
    # Nothing moved the robot, nothing crashed.
    assert abs(odom.last.twist.twist.linear.x) < 0.3 and odom.upright()
    assert all(stack.alive(n) for n in ["controller", "sim_node"])
    # A command beyond the trained range is clamped, not refused.
    drive(node, pub, 5.0, 0.5)
    assert "clamped to policy" in stack.log("controller")


def test_wrong_length_messages_are_rejected_without_a_crash(stack, node):
    stack.full()
    odom = OdomWatch(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    js_pub = node.create_publisher(JointState, "/joint_states", 10)
    wait_until(lambda: js_pub.get_subscription_count() > 0, 30, "controller on /joint_states", node)
    bad = JointState()
    bad.name = [f"j{i}" for i in range(11)]
    bad.position = [0.0] * 11
    bad.velocity = [0.0] * 11
    # The controller takes sensor data best effort (SensorDataQoS): samples sent before
    # its side of the match completes are not resent, so publish at a rate, as a driver does.
    t0 = time.time()
    while "rejected /joint_states" not in stack.log("controller") and time.time() - t0 < 10:
        js_pub.publish(bad)
        spin_for(node, 0.05)
    assert "rejected /joint_states" in stack.log("controller"), "the controller's rejection line"
    # JointTargets with 11 positions, published like `ros2 topic pub` would.
    r = subprocess.run(
        [str(BIN / "loco_pub"), "/joint_targets", "JointTargets", json.dumps({"position": [0.0] * 11, "step": 1}), "--count", "3"],
        capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    wait_until(lambda: "rejected /joint_targets" in stack.log("sim_node"), 10, "the simulator's rejection line")
    assert "11 positions, expected 12" in stack.log("sim_node")
    spin_for(node, 1.0)
    assert all(stack.alive(n) for n in ["controller", "sim_node"])
    assert odom.upright()


def drive_along_centre_line(node, x_goal, vx=1.0, wall_limit_s=120, stack=None):
    """Drive at `vx` until the base passes `x_goal`, staying on the centre line of the 4 m
    track (P control on heading and y), as drive_track.py does; fails on a fall. With
    `stack`, a stack that never publishes /odom fails with its nodes' logs."""
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    try:
        # Discovery of a new subscription can take long on 2 loaded cores (CI): 60 s.
        wait_until(lambda: odom.last is not None, 60, "/odom", node)
    except AssertionError as e:
        if stack is None:
            raise
        logs = {n: stack.log(n)[-1500:] for n in ("sim_node", "controller") if (stack.tmp / f"{n}.log").exists()}
        alive = {n: stack.alive(n) for n in stack.procs}
        # What this participant discovered: sim_node unseen is participant discovery
        # failing, sim_node seen without its writers is endpoint discovery failing.
        pubs = {t: node.count_publishers(t) for t in ("/odom", "/clock", "/imu", "/joint_states", "/tf")}
        raise AssertionError(f"{e}; nodes alive {alive}; nodes seen {sorted(node.get_node_names())}; "
                             f"publishers seen {pubs}; logs {logs}") from None
    t0 = time.time()
    m = Twist()
    m.linear.x = vx
    while odom.x() < x_goal:
        q = odom.last.pose.pose.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        m.angular.z = max(-1.0, min(1.0, -1.5 * yaw - 0.8 * odom.last.pose.pose.position.y))
        pub.publish(m)
        rclpy.spin_once(node, timeout_sec=0.02)
        assert time.time() - t0 < wall_limit_s, f"did not reach x = {x_goal} m (at {odom.x():.2f})"
        assert odom.upright(), "the robot fell"


def test_crossing_a_segment_changes_estimate_and_selection_in_the_bag(stack, node, tmp_path):
    bag = tmp_path / "cross"
    stack.full(mode="lockstep", record=bag)
    wait_until(lambda: (bag / "metadata.yaml").exists(), 30, "the recorder to start")
    # The first boundary (flat -> waves) is at x = 5 m; the robot starts at 0.5 m.
    drive_along_centre_line(node, 6.5, stack=stack)
    # Stop the sim first and give the recorder a moment to drain what it queued.
    stack.stop("sim_node")
    spin_for(node, 1.0)
    stack.stop_all()
    msgs = read_bag(bag, ["/terrain/estimate", "/selector/active_policy"])
    terrains = [m.terrain for m in msgs["/terrain/estimate"]]
    assert terrains[0] == "flat" and "waves" in terrains, sorted(set(terrains))
    assert all(m.source == "privileged" for m in msgs["/terrain/estimate"])
    sel = [(m.terrain, m.policy_name, m.fallback) for m in msgs["/selector/active_policy"]]
    assert sel[0][0] == "flat" and any(s[0] == "waves" for s in sel), sel
    # Each class ran the policy the manifest's [selection] names for it (else its
    # specialist), chosen, not fallen back to.
    assert all((p, fb) == (selected_policy(t), False) for t, p, fb in sel), sel


def test_blind_estimation_across_a_boundary_changes_estimate_and_selection(stack, node, tmp_path):
    """`terrain_estimator` in mode proprioceptive: estimates from the robot's own state
    (a probability per class, nothing privileged read). The estimate changes across the
    flat -> waves boundary (x = 5 m) as the ground does, and the selector follows: waves are
    read and selected in the waves; the flat start reads far less as waves and more as flat,
    and is selected as waves far less. Each selection must run the policy the shipped
    `[selection]` names for its class (the generalist on flat, the boxes policy on the waves,
    as a choice, not a fallback); the specialists' switching is tested by
    `test_a_silent_estimator_hands_control_to_the_generalist_until_it_returns` and the replay
    page's policy bands. Until the robot walks the class is "unknown": standing says nothing
    about the ground, and nothing is selected on it. The episode starts with its command
    (`--wait-for-command`, as the track evaluation starts): otherwise the lockstep
    simulation stands for as long as discovery of this test's publisher takes (0.5-11 s of
    sim time measured), and every shipped policy steps and turns in place under a zero
    command (the generalist 0.9 rad in 10 s), so the first meters would be a hard turn back
    to the centre line, read as oil or stones."""
    bag = tmp_path / "blind"
    stack.full(mode="lockstep", record=bag, ctl_args=("--wait-for-command",), est_args=("--mode", "proprioceptive"))
    wait_until(lambda: (bag / "metadata.yaml").exists(), 30, "the recorder to start")
    drive_along_centre_line(node, 9.0, stack=stack)
    stack.stop("sim_node")
    spin_for(node, 1.0)
    stack.stop_all()
    assert "mode proprioceptive" in stack.log("terrain_estimator")
    msgs = read_bag(bag, ["/terrain/estimate", "/selector/active_policy", "/odom"])
    est = msgs["/terrain/estimate"]
    assert len(est) > 100 and all(m.source == "proprioceptive" for m in est)
    assert all(len(m.probabilities) == 5 and abs(sum(m.probabilities) - 1) < 1e-3 for m in est)
    assert (est[0].terrain, est[0].class_id, est[0].confidence) == ("unknown", 255, 0.0), est[0]
    stamp = lambda m: (m.header.stamp.sec, m.header.stamp.nanosec)
    # Where the robot was at each estimate (the simulator's /odom of the same stamp), and
    # what was selected then (the newest selection at or before it).
    x_at = {stamp(o): o.pose.pose.position.x for o in msgs["/odom"]}
    selections = sorted(((stamp(m), m.terrain) for m in msgs["/selector/active_policy"]), key=lambda s: s[0])
    selected = lambda m: next((c for t, c in reversed(selections) if t <= stamp(m)), None)
    on = lambda lo, hi: [m for m in est if m.terrain != "unknown" and lo <= x_at.get(stamp(m), -1) < hi]
    first_walking = next(m for m in est if m.terrain != "unknown")
    flat, waves = on(1.0, 4.8), on(6.0, 9.0)
    assert len(flat) > 50 and len(waves) > 50, (len(flat), len(waves))
    class_id = {m.terrain: m.class_id for m in est if m.terrain != "unknown"}
    assert {"flat", "waves"} <= set(class_id), sorted(class_id)
    mean_p = lambda ms, c: sum(m.probabilities[class_id[c]] for m in ms) / len(ms)
    selected_as = lambda ms, c: sum(selected(m) == c for m in ms) / len(ms)
    read = lambda ms: [(m.terrain, selected(m)) for m in ms]
    if os.environ.get("LOCO_TEST_DUMP"):  # the figures the thresholds below were set from
        with open(os.environ["LOCO_TEST_DUMP"], "a") as f:
            f.write(json.dumps({"p_waves": [mean_p(flat, "waves"), mean_p(waves, "waves")],
                                "p_flat": [mean_p(flat, "flat"), mean_p(waves, "flat")],
                                "selected_waves": [selected_as(flat, "waves"), selected_as(waves, "waves")],
                                "p_boxes": [mean_p(flat, "boxes"), mean_p(waves, "boxes")] if "boxes" in class_id else None,
                                "selected": [collections.Counter(selected(m) for m in ms) for ms in (flat, waves)]},
                               default=float) + "\n")
    # Measured over 28 runs with the library v9 (2026-12-24, `LOCO_TEST_DUMP`): mean
    # probability of waves 0.97-1.00 in the waves, 0.04-0.43 on the flat start; of flat
    # 0.44-0.95 on the flat start, 0.00 in the waves; waves selected over 88-100% of the waves
    # stretch and 0-18% of the flat start. Flat is not always the most read class of the flat
    # start (a margin of 0.01 over waves in the worst run): under the generalist its gait
    # there reads partly as the 5 cm waves (docs/estimation.md, "The generalist's gait on
    # flat"), so the test compares the two stretches rather than asking for a majority.
    # With the library v11 (2026-12-24, 21 runs: 20 with `LOCO_TEST_DUMP` and one CI run) the
    # waves read 0.82-1.00 (20 runs with v10's boxes policy in the same library: 0.94-1.00).
    # The library v12 runs the boxes policy on the waves (its [selection]), with an estimator
    # retrained on it, and the selector's filter decides between policies (`filter_by: policy`).
    # Over 12 runs (`LOCO_TEST_DUMP`): waves 0.94-0.99 in the waves, selected over 96-100% of
    # them; on the flat start waves 0.01-0.52 and selected over at most 30% (where the filter
    # takes the waves' policy for a moment, the boxes policy walks the flat and its gait there
    # reads as waves), flat 0.35-0.98 there and 0.00 in the waves. With `filter_by: class`
    # (20 runs) the waves read 0.57-0.78 in 3 runs, where the boxes policy's gait reads partly
    # as boxes and the generalist walks most of the stretch "uncertain" (docs/estimation.md,
    # "The library v12"). The bounds below hold with margins of 0.05 or more in all 32.
    # With the estimator that reads the joint torques too (shipped 2026-12-24, sixth session;
    # 12 runs, `filter_by: policy`): waves 0.73-1.00 in the waves, selected (with "uncertain")
    # over all of them; on the flat start waves 0.02-0.14, never selected, flat 0.55-0.97.
    # With the estimator of the separable ranges (shipped 2026-12-24, seventh session; 12 runs):
    # waves 0.71-1.00 in the waves, selected (with "uncertain") over all of them; on the flat
    # start waves 0.02-0.29, selected over at most 12% of it, flat 0.59-0.98.
    assert mean_p(waves, "waves") > 0.5, read(waves)
    assert mean_p(flat, "waves") < mean_p(waves, "waves") - 0.25, read(flat)
    assert mean_p(flat, "flat") > mean_p(waves, "flat") + 0.2, read(flat)
    assert selected_as(waves, "waves") + selected_as(waves, "uncertain") > 0.9, read(waves)
    assert selected_as(flat, "waves") < 0.45 and selected_as(flat, "waves") < selected_as(waves, "waves") - 0.05, (read(flat), read(waves))
    # Each class ran what the manifest's [selection] names for it (else its specialist), as
    # a choice; while the estimate is unsure (under the selector's min_confidence) the
    # generalist serves, flagged as a fallback.
    for m in msgs["/selector/active_policy"]:
        if m.terrain == "uncertain":
            assert (m.policy_name, m.fallback) == ("generalist", True), m
        else:
            assert (m.policy_name, m.fallback) == (selected_policy(m.terrain), False), m
    # Nothing was selected on an "unknown" estimate: the first selection follows the first
    # estimate made walking.
    assert stamp(msgs["/selector/active_policy"][0]) >= stamp(first_walking), (msgs["/selector/active_policy"][0], first_walking)


def test_bag_metrics_agree_with_the_in_process_replay(stack, node, tmp_path):
    """One lockstep episode through the whole graph (selector included), driven like
    the track evaluation; `loco-eval bag --replay` scores the bag and replays the
    same episode in-process (the bag's per-step policy and command): every metric
    agrees within 1%."""
    bag = tmp_path / "episode"
    stack.full(mode="lockstep", record=bag, ctl_args=("--wait-for-command",))
    wait_until(lambda: (bag / "metadata.yaml").exists(), 30, "the recorder to start")
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    m = Twist()
    m.linear.x = 1.0
    t0 = time.time()
    # Past the first oil patch (x 12-14 m), or until the robot falls.
    while odom.x() < 16.0 and odom.upright() and time.time() - t0 < 120:
        q = odom.last.pose.pose.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        m.angular.z = max(-1.0, min(1.0, -1.5 * yaw - 0.8 * odom.last.pose.pose.position.y))
        pub.publish(m)
        rclpy.spin_once(node, timeout_sec=0.02)
    stack.stop("sim_node")
    spin_for(node, 1.0)
    stack.stop_all()
    out = subprocess.run(
        [str(BIN / "loco-eval"), "bag", str(bag), "--replay", "--manifest", str(MANIFEST), "--json"],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    print("bag vs in-process:", json.dumps(r))
    assert r["steps"] > 300, r
    bagm, live = r["metrics"], r["in_process"]
    assert bagm["success"] == live["success"]
    assert (bagm["fail_distance_m"] is None) == (live["fail_distance_m"] is None)
    for k in ("tracking_error", "distance_m", "fail_distance_m"):
        if bagm[k] is not None:
            assert abs(bagm[k] - live[k]) <= 0.01 * max(abs(live[k]), 1e-3), (k, bagm, live)
    assert r["max_rel_diff"] <= 0.01, r


def lockstep_run(stack_factory, node, tmp, name, steps, sim_args=()):
    bag = tmp / name
    stack = stack_factory
    stack.start("bag_recorder", "--out", bag, "--topics", "/joint_states")
    wait_until(lambda: (bag / "metadata.yaml").exists(), 30, "the recorder")
    stack.start("controller", "--manifest", MANIFEST, "--policy", "flat", "--wait-for-command")
    stack.start("sim_node", "--mode", "lockstep", *sim_args).await_discovered()
    seen = {"n": 0}
    node.create_subscription(JointState, "/joint_states", lambda m: seen.__setitem__("n", seen["n"] + 1), 10)
    pub = cmd_pub(node)
    m = Twist()
    m.linear.x = 1.0
    t0 = time.time()
    while seen["n"] < steps + 20:
        pub.publish(m)
        rclpy.spin_once(node, timeout_sec=0.01)
        assert time.time() - t0 < 120, "lockstep run too slow"
    stack.stop("sim_node")
    stack.stop("controller")
    spin_for(node, 0.3)
    stack.stop("bag_recorder")
    js = read_bag(bag, ["/joint_states"])["/joint_states"]
    by_step = {}
    for j in js:
        k = round((j.header.stamp.sec + j.header.stamp.nanosec * 1e-9) / 0.02)
        by_step.setdefault(k, list(j.position))
    return by_step


def test_two_lockstep_runs_give_identical_joint_states(tmp_path, node):
    from conftest import Stack
    a = lockstep_run(Stack(tmp_path, node), node, tmp_path, "run_a", 250)
    b = lockstep_run(Stack(tmp_path, node), node, tmp_path, "run_b", 250)
    steps = sorted(set(a) & set(b))
    assert len(steps) >= 250, len(steps)
    diff = [k for k in steps if a[k] != b[k]]
    assert not diff, f"first differing step {diff[0]}"


def test_lockstep_parity_with_in_process_play(tmp_path, node):
    """Same policy, same command, same ground: ROS graph in lockstep vs
    `loco-train play` in-process, joint trajectories within 1e-4 rad over 10 s."""
    from conftest import Stack
    steps = 500
    ros = lockstep_run(Stack(tmp_path, node), node, tmp_path, "parity", steps, sim_args=("--terrain", "flat", "--seed", "0"))
    traj = tmp_path / "play.csv"
    policy = MANIFEST.parent / "flat.onnx"
    r = subprocess.run([str(BIN / "loco-train"), "play", "--policy", str(policy), "--terrain", "flat", "--vx", "1.0",
                        "--wz", "0.0", "--seconds", str(steps * 0.02), "--seed", "0", "--json", "--trajectory", str(traj)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    play = {int(row["step"]): [float(v) for k, v in row.items() if k != "step"] for row in csv.DictReader(open(traj))}
    worst = 0.0
    for k in range(steps + 1):
        assert k in ros, f"ROS run lacks step {k}"
        worst = max(worst, max(abs(a - b) for a, b in zip(ros[k], play[k])))
    print(f"parity: worst joint difference over {steps} steps = {worst:.3e} rad")
    assert worst <= 1e-4, worst


def test_a_killed_recorder_leaves_a_readable_bag(stack, node, tmp_path):
    bag = tmp_path / "killed"
    stack.full(record=bag)
    odom = OdomWatch(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    # Let at least two splits finish (2 s each), then SIGKILL the recorder.
    wait_until(lambda: len(list(bag.glob("*.mcap"))) >= 3, 30, "three bag splits")
    stack.procs["bag_recorder"][0].kill()
    stack.procs["bag_recorder"][0].wait()
    msgs = read_bag(bag, ["/joint_states", "/terrain/estimate"])
    assert len(msgs["/joint_states"]) >= 100, len(msgs["/joint_states"])
    assert msgs["/terrain/estimate"][0].terrain == "flat"


def test_nodes_take_the_shared_parameter_file(stack, node):
    params = ROOT / "launch_scripts" / "params" / "stack.yaml"
    stack.start("sim_node", "--params", params, "--terrain", "waves")
    stack.start("controller", "--params", params, "--manifest", MANIFEST)
    wait_until(lambda: "40 m patch of waves" in stack.log("sim_node"), 30, "sim_node to start from the file")
    wait_until(lambda: "policies:" in stack.log("controller"), 30, "controller to start from the file")
    bad = stack.tmp / "bad.yaml"
    bad.write_text("sim_node:\n  ros__parameters:\n    mdoe: lockstep\n")
    r = subprocess.run([str(BIN / "sim_node"), "--params", str(bad)], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "mdoe" in r.stderr, r.stderr


def test_bad_values_are_refused_by_name_before_anything_is_written(tmp_path):
    """A zero split period split every loop and a negative one panicked; `--rate 0` panicked
    in loco_pub. Both are refused with the setting's name, and no bag directory is made; so is
    a look-ahead of the sim node's ground truth outside [0, 5] m."""
    params = tmp_path / "split.yaml"
    for value in ("0.0", "-1.0", ".nan"):
        params.write_text(f"bag_recorder:\n  ros__parameters:\n    split_period_s: {value}\n")
        out = tmp_path / f"bag_{value.strip('.-')}"
        r = subprocess.run([str(BIN / "bag_recorder"), "--params", str(params), "--out", str(out)],
                           capture_output=True, text=True, timeout=30)
        assert r.returncode != 0 and "split_period_s" in r.stderr, (value, r.stderr)
        assert not out.exists(), f"split_period_s {value}: {out} was created"
    for value in (".nan", "-1.0", "9.0"):
        params.write_text(f"sim_node:\n  ros__parameters:\n    ground_truth_lookahead_m: {value}\n")
        r = subprocess.run([str(BIN / "sim_node"), "--params", str(params)], capture_output=True, text=True, timeout=30)
        assert r.returncode != 0 and "ground_truth_lookahead_m" in r.stderr, (value, r.stderr)
    for rate in ("0", "-5", "nan"):
        r = subprocess.run([str(BIN / "loco_pub"), "/cmd_vel", "Twist", "{}", f"--rate={rate}"],
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and "--rate" in r.stderr and "panicked" not in r.stderr, (rate, r.stderr)
    # Blind estimation: a library without an [estimator] stops the estimator node at start,
    # saying how to train one; a hysteresis or minimum confidence outside [0, 1) stops the selector.
    text = Path(MANIFEST).read_text()
    assert "\n[estimator]" in text, "the shipped library has an estimator"
    bare = tmp_path / "no_estimator"
    bare.mkdir()
    (bare / "manifest.toml").write_text(text.split("\n[estimator]")[0] + "\n")
    r = subprocess.run([str(BIN / "terrain_estimator"), "--mode", "proprioceptive", "--manifest", str(bare / "manifest.toml")],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "loco-train estimator --install" in r.stderr, r.stderr
    r = subprocess.run([str(BIN / "terrain_estimator"), "--mode", "psychic"], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "unknown mode 'psychic'" in r.stderr, r.stderr
    for bad in ("hysteresis: 1.5", "min_confidence: -0.5", "selection: paper", "filter_by: terrain"):
        params.write_text(f"selector:\n  ros__parameters:\n    {bad}\n")
        r = subprocess.run([str(BIN / "selector"), "--params", str(params), "--manifest", str(MANIFEST)],
                           capture_output=True, text=True, timeout=30)
        assert r.returncode != 0 and bad.split(":")[0] in r.stderr, (bad, r.stderr)
    # A [selection] line that names no listed policy stops the selector, naming it.
    assert "\n[selection]\n" in text, "the shipped library has a selection table"
    wrong = tmp_path / "wrong_selection"
    wrong.mkdir()
    head, policies = text.split("\n[[policy]]", 1)
    head = "\n".join(l for l in head.split("\n") if not l.startswith("stepping_stones ="))
    head = head.replace("\n[selection]\n", '\n[selection]\nstepping_stones = "stones_v0"\n', 1)
    (wrong / "manifest.toml").write_text(head + "\n[[policy]]" + policies)
    r = subprocess.run([str(BIN / "selector"), "--manifest", str(wrong / "manifest.toml")], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "[selection] stepping_stones = 'stones_v0': not a listed policy" in r.stderr, r.stderr
    existing = tmp_path / "existing_bag"
    existing.mkdir()
    (existing / "keep.txt").write_text("data")
    r = subprocess.run([str(BIN / "bag_recorder"), "--out", str(existing)], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "never overwritten" in r.stderr, r.stderr
    assert [p.name for p in existing.iterdir()] == ["keep.txt"] and (existing / "keep.txt").read_text() == "data"


def test_ros_args_namespace_remap_and_parameter_override(stack, node):
    """Standard --ros-args: a namespaced simulator and controller (two robots could share
    the domain), a remapped /cmd_vel, and a -p override of a parameter."""
    ns = ("--ros-args", "-r", "__ns:=/robot1")
    stack.start("sim_node", *ns, "-p", "terrain:=waves")
    stack.start("controller", "--manifest", MANIFEST, "--policy", "flat", *ns, "-r", "cmd_vel:=/teleop/cmd_vel")

    def there():
        types = dict(node.get_topic_names_and_types())
        return (types.get("/robot1/joint_states") == ["sensor_msgs/msg/JointState"]
                and types.get("/robot1/joint_targets") == ["locomotion_msgs/msg/JointTargets"]
                and "/teleop/cmd_vel" in types and "/clock" in types)

    # (/clock stays global.)
    wait_until(there, 30, "/robot1/joint_states, /robot1/joint_targets, /teleop/cmd_vel and /clock", node)
    # (ros2-client's endpoints carry no node name for rclpy, so the nodes are checked apart.)
    wait_until(lambda: {("controller", "/robot1"), ("sim_node", "/robot1")} <= set(node.get_node_names_and_namespaces()), 30,
               "controller and sim_node in /robot1", node)
    wait_until(lambda: "40 m patch of waves" in stack.log("sim_node"), 30, "the -p terrain:=waves override")
    r = subprocess.run([str(BIN / "sim_node"), "--ros-args", "--enclave", "/x"], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "'--enclave' is not supported" in r.stderr, r.stderr
    r = subprocess.run([str(BIN / "sim_node"), "--ros-args", "-p", "mdoe:=lockstep"], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "mdoe" in r.stderr, r.stderr


def test_run_stack_respawns_a_dead_node_and_never_hangs_on_a_stuck_one(tmp_path, node):
    import os
    import signal
    out = tmp_path / "run_stack.log"
    env = dict(os.environ, LOCO_NO_BUILD="1")
    with open(out, "w") as log:
        p = subprocess.Popen([str(ROOT / "launch_scripts" / "run_stack.sh"), "--respawn", "2", "--terrain", "flat"],
                             stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env, start_new_session=True)
    text = lambda: out.read_text()
    loads = lambda: sum(1 for line in text().splitlines() if line.startswith("controller") and "| policies:" in line)
    pid_of = lambda name: int(subprocess.run(["pgrep", "-n", "-f", f"target/release/{name} "], capture_output=True,
                                             text=True).stdout.split()[0])
    try:
        odom = OdomWatch(node)
        wait_until(lambda: odom.last is not None and loads() == 1, 60, "the stack up", node)
        os.kill(pid_of("controller"), signal.SIGKILL)
        wait_until(lambda: "controller exited" in text() and "respawning it (1 of 2)" in text(), 15, "the respawn line", node)
        wait_until(lambda: loads() == 2, 30, "the respawned controller to load its policies", node)
        assert p.poll() is None, "the stack stays up"
        # A node that cannot handle signals (stopped) is killed, the launcher does not hang.
        selector = pid_of("selector")
        os.kill(selector, signal.SIGSTOP)
        t0 = time.time()
        p.send_signal(signal.SIGINT)
        p.wait(timeout=20)
        assert time.time() - t0 < 12, f"stopping took {time.time() - t0:.1f} s"
        assert "selector did not stop; killing it" in text(), text()[-2000:]
        left = subprocess.run(["pgrep", "-f", "target/release/(sim_node|controller|selector|terrain_estimator) "],
                              capture_output=True, text=True).stdout.split()
        assert not left, f"nodes left running: {left}"
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)


def test_node_logs_reach_rosout_with_their_severity(stack, node):
    from rcl_interfaces.msg import Log
    got = []
    # Transient local, as the nodes' /rosout writers are (ros2-client: depth 1): a line
    # logged before this subscription matched its writer still comes (the newest one).
    q = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(Log, "/rosout", got.append, q)
    stack.full()
    wait_until(lambda: any(m.name == "controller" and "policies:" in m.msg for m in got), 30, "the controller's start line on /rosout", node)
    pub = cmd_pub(node)
    # Keep sending until the refusal shows: the test's side sees the controller's
    # subscription before the controller's side has matched this publisher (on 2 loaded
    # cores, seconds later), and what was sent before that match is never delivered.
    bad = Twist()
    bad.linear.x = float("nan")
    refused = lambda: any(m.name == "controller" and "refused /cmd_vel" in m.msg and m.level == Log.WARN for m in got)
    wait_until(lambda: pub.publish(bad) or refused(), 30, "the refusal on /rosout as a warning", node, period=0.05)
    start = next(m for m in got if m.name == "controller" and "policies:" in m.msg)
    assert start.level == Log.INFO, start.level
    wait_until(lambda: {m.name for m in got} >= {"controller", "sim_node", "selector"}, 30, "a line of every node", node)


def test_a_best_effort_sensor_driver_is_answered(stack, node):
    """A driver publishing /joint_states, /imu and /odom best effort (SensorDataQoS, what
    hardware drivers do) matches the controller's subscriptions and gets answers."""
    from sensor_msgs.msg import Imu
    stack.start("controller", "--manifest", MANIFEST, "--policy", "flat")
    q = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pubs = {"js": node.create_publisher(JointState, "/joint_states", q), "imu": node.create_publisher(Imu, "/imu", q),
            "odom": node.create_publisher(Odometry, "/odom", q)}
    wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30, "the controller to match best effort", node)
    names = ["LF_HAA", "LF_HFE", "LF_KFE", "RF_HAA", "RF_HFE", "RF_KFE", "LH_HAA", "LH_HFE", "LH_KFE", "RH_HAA", "RH_HFE", "RH_KFE"]
    pose = [0.0, 0.4, -0.8, 0.0, 0.4, -0.8, 0.0, -0.4, 0.8, 0.0, -0.4, 0.8]
    for k in range(1, 200):
        sec, ns = divmod(k * 20_000_000, 1_000_000_000)
        js, imu, od = JointState(), Imu(), Odometry()
        for m in (js, imu, od):
            m.header.stamp.sec, m.header.stamp.nanosec = sec, ns
        js.name, js.position, js.velocity = names, pose, [0.0] * 12
        imu.orientation.w = 1.0
        pubs["js"].publish(js)
        pubs["imu"].publish(imu)
        pubs["odom"].publish(od)
        spin_for(node, 0.02)
    wait_until(lambda: "stats:" in stack.log("controller"), 10, "the controller answering the driver's steps", node)
    line = next(l for l in stack.log("controller").splitlines() if "stats:" in l)
    assert int(line.split("stats:")[1].split()[0]) > 20, line


def test_two_stacks_share_a_domain_under_namespaces_and_are_driven_separately(stack, node):
    """Two simulators and controllers in /robot1 and /robot2 on one domain: driving
    /robot1/cmd_vel moves robot 1 only."""
    for ns in ("robot1", "robot2"):
        stack.start("sim_node", "--terrain", "flat", "--ros-args", "-r", f"__ns:=/{ns}", key=f"sim_{ns}")
        stack.start("controller", "--manifest", MANIFEST, "--policy", "flat", "--ros-args", "-r", f"__ns:=/{ns}", key=f"controller_{ns}")
    last = {}
    for ns in ("robot1", "robot2"):
        node.create_subscription(Odometry, f"/{ns}/odom", lambda m, ns=ns: last.__setitem__(ns, m), 10)
    wait_until(lambda: len(last) == 2, 30, "/robot1/odom and /robot2/odom", node)
    x0 = {ns: m.pose.pose.position.x for ns, m in last.items()}
    q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Twist, "/robot1/cmd_vel", q)
    wait_until(lambda: pub.get_subscription_count() > 0, 30, "robot 1's controller on /robot1/cmd_vel", node)
    drive(node, pub, 0.8, 3.0)
    moved = {ns: last[ns].pose.pose.position.x - x0[ns] for ns in last}
    assert moved["robot1"] > 0.5, moved
    assert abs(moved["robot2"]) < 0.2, f"robot 2 must stand: {moved}"


def test_every_node_reports_its_health_on_diagnostics(stack, node, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    bag = tmp_path / "diag"
    # The controller pinned to one core (its real-time parameter; needs no privilege).
    core = max(os.sched_getaffinity(0))
    stack.full(record=bag, ctl_args=("--ros-args", "-p", f"cpu_affinity:=[{core}]"))
    latest = {}

    def cb(msg):
        for s in msg.status:
            level = s.level if isinstance(s.level, int) else s.level[0]  # `byte` arrives as bytes
            latest[s.name] = (level, s.message, {kv.key: kv.value for kv in s.values})

    node.create_subscription(DiagnosticArray, "/diagnostics", cb, 50)
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    drive(node, pub, 0.6, 2.5)
    expected = {
        "/sim_node": ["mode", "step", "steps_per_s", "real_time_factor", "targets", "rejected_targets"],
        "/controller": ["policy", "cmd_vel", "command_vx", "steps_per_s", "hold_pose_steps", "latency_p99_us", "realtime"],
        "/selector": ["policy", "terrain", "switches", "estimate_age_s"],
        "/terrain_estimator": ["mode", "estimates_per_s", "class"],
        "/bag_recorder": ["messages", "messages_per_s", "finished_splits"],
    }
    wait_until(lambda: all(n in latest for n in expected), 10, f"a status from every node (have {sorted(latest)})", node)
    for name, keys in expected.items():
        level, message, values = latest[name]
        assert level == 0, (name, level, message)  # DiagnosticStatus.OK
        for k in keys:
            assert k in values, (name, k, values)
    assert latest["/controller"][2]["cmd_vel"] == "live" and latest["/controller"][2]["policy"] == selected_policy("flat"), latest["/controller"]
    assert float(latest["/sim_node"][2]["steps_per_s"]) > 40, latest["/sim_node"]
    assert latest["/sim_node"][2]["targets"] == "controller"
    assert f"pinned to cores [{core}]" in latest["/controller"][2]["realtime"], latest["/controller"]
    assert os.sched_getaffinity(stack.procs["controller"][0].pid) == {core}
    # A silent estimator turns the selector's status to WARN.
    stack.kill("terrain_estimator")
    wait_until(lambda: latest["/selector"][0] == 1 or drive(node, pub, 0.6, 0.1), 5, "the selector's WARN", node)
    assert "default policy" in latest["/selector"][1], latest["/selector"]
    stack.stop("sim_node")
    spin_for(node, 1.0)
    stack.stop_all()
    statuses = read_bag(bag, ["/diagnostics"])["/diagnostics"]
    # Every node's status but the recorder's own (a DDS participant does not hear itself).
    assert {s.name for m in statuses for s in m.status} >= set(expected) - {"/bag_recorder"}, "/diagnostics is in the bag"
