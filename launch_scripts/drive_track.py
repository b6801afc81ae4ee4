#!/usr/bin/env python3
"""Drive the running stack along the multi-terrain track from rclpy.

Publishes /cmd_vel at 20 Hz: constant vx, and a P controller on heading and
lateral offset (from /odom) that keeps the robot on the track's centre line
(y = 0, heading +x), as in the paper's track evaluation. Stops at the end of the
track, on a fall (tilt over 60 deg), when the robot stops making progress (under
0.5 m in 10 s of sim time: down between boxes, or stuck at an edge), or after --timeout
seconds of sim time, then prints a JSON summary. Whether it fell is the simulator's rule,
which measures the base over the ground: `loco-eval bag` applies it to the recorded run.
With --bag, the summary adds what the recorded bag holds (read with rosbags after the
recorder has finished: pass --bag only from run_demo.sh).
"""
import argparse
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy


def track_end(path: Path) -> float:
    segs = tomllib.loads(path.read_text())["segment"]
    return max(s["end"] for s in segs)


class Driver(Node):
    def __init__(self, speed, end_x, k_heading, k_lateral):
        super().__init__("track_driver")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(Twist, "/cmd_vel", qos)
        self.create_subscription(Odometry, "/odom", self.on_odom, 10)
        self.speed, self.end_x, self.kh, self.kl = speed, end_x, k_heading, k_lateral
        self.odom = None
        self.start = None
        self.samples = []

    def on_odom(self, m):
        self.odom = m
        t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        p = m.pose.pose.position
        if self.start is None:
            self.start = (t, p.x)
        self.samples.append((t, p.x, p.y, p.z, m.twist.twist.linear.x))

    def command(self):
        m = Twist()
        if self.odom is None:
            return m
        q = self.odom.pose.pose.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        y = self.odom.pose.pose.position.y
        m.linear.x = self.speed
        m.angular.z = max(-1.0, min(1.0, -self.kh * yaw - self.kl * y))
        return m


# No progress: under NO_PROGRESS_M along x within the last NO_PROGRESS_S of sim time.
NO_PROGRESS_S = 10.0
NO_PROGRESS_M = 0.5


def tipped(m):
    """The tilt half of the simulator's fall rule (`loco_sim::pose_fallen`: tilt over 60 deg).
    Its other half, the base under 0.2 m over the ground, needs the ground height, which
    this driver does not know: a robot down that way stops making progress instead, and
    `loco-eval bag` scores the fall from the bag."""
    q = m.pose.pose.orientation
    # Body z axis' world z component (cos of tilt).
    return 1 - 2 * (q.x * q.x + q.y * q.y) < 0.5


def no_progress(samples, t):
    """Whether x advanced under NO_PROGRESS_M over the last NO_PROGRESS_S (sim time)."""
    if t - samples[0][0] < NO_PROGRESS_S:
        return False
    back = next(s for s in reversed(samples) if t - s[0] >= NO_PROGRESS_S)
    return samples[-1][1] - back[1] < NO_PROGRESS_M


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--track", default=str(Path(__file__).resolve().parent.parent / "assets/tracks/multi_terrain.toml"))
    ap.add_argument("--timeout", type=float, default=200.0, help="sim seconds")
    ap.add_argument("--wait", type=float, default=30.0, help="wall seconds to wait for /odom")
    ap.add_argument("--wall-timeout", type=float, default=None, help="stop after this many wall seconds")
    ap.add_argument("--k-heading", type=float, default=1.5)
    ap.add_argument("--k-lateral", type=float, default=0.8)
    a = ap.parse_args()
    rclpy.init()
    d = Driver(a.speed, track_end(Path(a.track)), a.k_heading, a.k_lateral)
    t_wall = time.time()
    outcome = "timeout"
    while rclpy.ok():
        rclpy.spin_once(d, timeout_sec=0.05)
        d.pub.publish(d.command())
        if d.odom is None:
            if time.time() - t_wall > a.wait:
                print("drive_track.py: no /odom from the stack", file=sys.stderr)
                sys.exit(1)
            continue
        t = d.samples[-1][0]
        if d.samples[-1][1] >= d.end_x:
            outcome = "finished"
            break
        if tipped(d.odom):
            outcome = "fell"
            break
        if no_progress(d.samples, t):
            outcome = "no_progress"
            break
        if t - d.start[0] > a.timeout:
            break
        if a.wall_timeout is not None and time.time() - t_wall > a.wall_timeout:
            break
    for _ in range(10):
        d.pub.publish(Twist())
        time.sleep(0.02)
    s = d.samples
    dur = s[-1][0] - s[0][0]
    vx = [x[4] for x in s]
    summary = {
        "outcome": outcome,
        "commanded_vx": a.speed,
        "sim_time_s": round(dur, 2),
        "distance_x_m": round(s[-1][1] - s[0][1], 2),
        "mean_vx": round(sum(vx) / len(vx), 3),
        "mean_abs_err_vx": round(sum(abs(a.speed - v) for v in vx) / len(vx), 3),
        "max_abs_y_m": round(max(abs(x[2]) for x in s), 3),
    }
    print(json.dumps(summary))
    d.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
