"""Faults an operator meets: a node dies (SIGKILL) mid-walk, a node restarts, a node
goes silent. The robot must be kept safe and the stack must pick up again."""
import json
import os
import subprocess
import time

import pytest
import rclpy
from geometry_msgs.msg import Twist

from conftest import BIN, MANIFEST, SPECIALISTS, wait_until
from test_stack import OdomWatch, cmd_pub, drive, read_bag, spin_for


def not_fallen(odom):
    """The simulator's fall rule (`loco_sim::pose_fallen`): tilt under 60 deg, base over 0.2 m."""
    q = odom.last.pose.pose.orientation
    return 1 - 2 * (q.x * q.x + q.y * q.y) > 0.5 and odom.last.pose.pose.position.z > 0.2


def walk(node, pub, odom, seconds, vx=0.8):
    drive(node, pub, vx, seconds)
    assert odom.upright(), "the robot fell while walking"


def test_a_killed_controller_leaves_the_robot_crouched_and_up_and_a_restarted_one_walks_again(stack, node):
    stack.full()
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    walk(node, pub, odom, 3.0)
    assert abs(odom.last.twist.twist.linear.x) > 0.3, "walking before the kill"
    stack.kill("controller")
    t_kill = time.time()
    # The simulator's targets watchdog (0.1 s) puts the robot in its safe crouch.
    wait_until(lambda: "safe crouch" in stack.log("sim_node"), 0.5, "the simulator to take the safe crouch within 0.5 s",
               node, period=0.01)
    hold_s = time.time() - t_kill
    # Commands keep coming (nobody to obey them): the robot crouches and stays up (the
    # simulator's fall rule: tilt under 60 deg, base over 0.2 m; the crouch sags to ~0.25 m).
    t_end = time.time() + 3.0
    while time.time() < t_end:
        drive(node, pub, 0.8, 0.1)
        assert not_fallen(odom), f"the robot fell after its controller died (base at {odom.last.pose.pose.position.z:.2f} m)"
    assert abs(odom.last.twist.twist.linear.x) < 0.2, f"still moving at {odom.last.twist.twist.linear.x:.2f} m/s"
    # A new controller: walking again within 1 s of robot time once it can act, that is once
    # the simulator takes its targets and it has the command (its first /cmd_vel is logged).
    # Robot time (the /odom stamps), not wall time: on two loaded cores (CI) the simulator
    # may run under real time and discovery of the new participant takes what it takes;
    # neither is the controller's resume time.
    receiving = stack.log("sim_node").count("receiving /joint_targets")
    stack.start("controller", "--manifest", MANIFEST, key="controller_restarted")
    m = Twist()
    m.linear.x = 0.8
    wait_until(lambda: (stack.log("sim_node").count("receiving /joint_targets") > receiving
                        and "first /cmd_vel" in stack.log("controller_restarted")) or pub.publish(m), 30,
               "the restarted controller's first targets and its first /cmd_vel", node)
    def stamp():
        return odom.last.header.stamp.sec + 1e-9 * odom.last.header.stamp.nanosec

    t_ready = stamp()
    wait_until(lambda: abs(odom.last.twist.twist.linear.x) > 0.3 or stamp() - t_ready > 1.0 or pub.publish(m), 30,
               "walking or 1 s of robot time after the restarted controller could act", node)
    resume_s = stamp() - t_ready
    assert abs(odom.last.twist.twist.linear.x) > 0.3, \
        f"not walking 1 s (robot time) after the restarted controller could act: {odom.last.twist.twist.linear.x:.2f} m/s"
    walk(node, pub, odom, 2.0)
    print(f"safe crouch {hold_s:.2f} s after the kill; walking {resume_s:.2f} s (robot time) after the new controller could act")


def test_a_restarted_simulator_is_followed_by_the_controller(stack, node):
    stack.full()
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    walk(node, pub, odom, 2.0)
    stack.kill("sim_node")
    spin_for(node, 0.5)
    odom.last = None
    stack.start("sim_node", key="sim_node_restarted")
    wait_until(lambda: odom.last is not None, 30, "/odom from the restarted simulator", node)
    x0 = odom.x()
    walk(node, pub, odom, 3.0)
    assert odom.x() - x0 > 1.0, f"the controller did not drive the restarted simulator: {odom.x() - x0:.2f} m in 3 s"
    assert "went back from step" in stack.log("controller"), "the controller noticed the restart and reset its policy memory"


def test_a_silent_estimator_hands_control_to_the_generalist_until_it_returns(stack, node, tmp_path):
    bag = tmp_path / "silent"
    # Every class its specialist: under the shipped [selection] the generalist walks flat
    # already, and the handover would not show.
    stack.full(record=bag, sel_args=SPECIALISTS)
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    wait_until(lambda: "terrain flat -> policy flat" in stack.log("selector"), 30, "the flat specialist on the track's first segment", node)
    walk(node, pub, odom, 1.0)
    stack.kill("terrain_estimator")
    wait_until(lambda: "no /terrain/estimate for" in stack.log("selector"), 5, "the selector to notice the silent estimator", node)
    wait_until(lambda: "switching to policy 'generalist'" in stack.log("controller"), 5, "the controller on the generalist", node)
    walk(node, pub, odom, 2.0)
    stack.start("terrain_estimator", key="terrain_estimator_restarted")
    wait_until(lambda: stack.log("selector").count("terrain flat -> policy flat") >= 2, 30, "the specialist again", node)
    walk(node, pub, odom, 1.0)
    stack.stop("sim_node")
    spin_for(node, 1.0)
    stack.stop_all()
    sel = [(m.policy_name, m.terrain, m.fallback) for m in read_bag(bag, ["/selector/active_policy"])["/selector/active_policy"]]
    assert ("generalist", "unknown", True) in sel, sorted(set(sel))
    assert sel[-1] == ("flat", "flat", False), sel[-3:]


def test_a_recorder_killed_mid_split_leaves_a_bag_loco_eval_scores(stack, node, tmp_path):
    bag = tmp_path / "killed_walk"
    stack.full(record=bag)
    odom = OdomWatch(node)
    pub = cmd_pub(node)
    wait_until(lambda: odom.last is not None, 30, "/odom", node)
    walk(node, pub, odom, 5.0)
    stack.kill("bag_recorder")
    odom_rosbags = len(read_bag(bag, ["/odom"])["/odom"])
    assert odom_rosbags >= 100, odom_rosbags
    r = subprocess.run([str(BIN / "loco-eval"), "bag", str(bag), "--json"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    v = json.loads(r.stdout)
    # Everything rosbags reads (the finished splits), and the cut split up to the cut.
    assert v["messages"] > 0 and v["steps"] > 0, v
    if v["truncated_file"]:
        assert "ends early" in r.stderr, r.stderr


def test_a_node_the_harness_never_discovers_is_restarted_once_then_named(stack, node):
    """The harness's guard against the rare Fast DDS <-> RustDDS discovery stall
    (`Stack.await_discovered`, docs/ros.md "Discovery stalls"): a node this participant
    cannot discover (here: one on another ROS_DOMAIN_ID, so it never can) is restarted once,
    logged in its log, and then fails the test by name; a discovered one is left alone."""
    other = str((int(os.environ.get("ROS_DOMAIN_ID", "0")) + 1) % 233)
    stack.start("selector", "--manifest", MANIFEST)
    stack.start("sim_node", env={"ROS_DOMAIN_ID": other})
    with pytest.raises(AssertionError) as e:
        stack.await_discovered(restart_after_s=3.0, timeout_s=8.0)
    assert "nodes ['sim_node'] not discovered" in str(e.value) and "restarted: ['sim_node']" in str(e.value), e.value
    assert stack.discovery_restarts == ["sim_node"]
    assert "sim_node not discovered by rclpy in 3 s: restarted" in stack.log("sim_node")
    assert "selector" in node.get_node_names() and stack.alive("selector") and stack.alive("sim_node")
