"""Fixtures for the rclpy harness: start the stack's nodes as subprocesses, wait
for discovery (never a fixed sleep), collect their logs.

Run through tests/ros/run.sh, which puts the whole session in a loopback-only
network namespace with its own ROS_DOMAIN_ID (DESIGN.md, "Tests that speak DDS").
"""
import os
import subprocess
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / "target" / "release"
MANIFEST = Path(os.environ.get("LOCO_TEST_MANIFEST", ROOT / "policies" / "manifest.toml"))


def wait_until(pred, timeout, what, node=None, period=0.02):
    """Poll `pred` (spinning `node`) until true; fail with `what` after `timeout` s."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if node is not None:
            rclpy.spin_once(node, timeout_sec=period)
        else:
            time.sleep(period)
        v = pred()
        if v:
            return v
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Stack:
    """The nodes of one test, with their logs under tmp_path."""

    def __init__(self, tmp_path: Path):
        self.tmp = tmp_path
        self.procs = {}

    def start(self, name, *args, key=None):
        """Start node binary `name`; `key` names the process and its log (default: `name`),
        so one binary can run twice (two namespaced stacks)."""
        key = key or name
        log = open(self.tmp / f"{key}.log", "w")
        self.procs[key] = (subprocess.Popen([str(BIN / name), *map(str, args)], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT), log)
        return self

    def full(self, mode="realtime", record=None, sim_args=(), ctl_args=(), est_args=()):
        if record:
            self.start("bag_recorder", "--out", record)
        self.start("controller", "--manifest", MANIFEST, *ctl_args)
        self.start("selector", "--manifest", MANIFEST)
        self.start("terrain_estimator", "--manifest", MANIFEST, *est_args)
        self.start("sim_node", "--mode", mode, *sim_args)
        return self

    def log(self, name):
        return (self.tmp / f"{name}.log").read_text()

    def alive(self, name):
        return self.procs[name][0].poll() is None

    def stop(self, name, sig="INT"):
        p, log = self.procs.pop(name)
        if p.poll() is None:
            p.send_signal(2 if sig == "INT" else 15)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        log.close()

    def kill(self, name):
        """SIGKILL: the node gets no chance to clean up (a crash, the OOM killer)."""
        p, log = self.procs.pop(name)
        p.kill()
        p.wait()
        log.close()

    def stop_all(self):
        # The recorder last, so the bag holds everything the others said.
        for name in [n for n in self.procs if n != "bag_recorder"] + [n for n in self.procs if n == "bag_recorder"]:
            self.stop(name)


@pytest.fixture
def stack(tmp_path):
    s = Stack(tmp_path)
    yield s
    s.stop_all()


@pytest.fixture(scope="session")
def ros():
    rclpy.init()
    yield
    rclpy.shutdown()


@pytest.fixture
def node(ros):
    n = Node(f"harness_{os.getpid()}_{time.time_ns() % 100000}")
    yield n
    n.destroy_node()
