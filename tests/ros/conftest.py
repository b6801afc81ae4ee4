"""Fixtures for the rclpy harness: start the stack's nodes as subprocesses, wait
for discovery (never a fixed sleep), collect their logs.

Run through tests/ros/run.sh, which puts the whole session in a loopback-only
network namespace with its own ROS_DOMAIN_ID (DESIGN.md, "Tests that speak DDS").
"""
import os
import tomllib
import subprocess
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / "target" / "release"
MANIFEST = Path(os.environ.get("LOCO_TEST_MANIFEST", ROOT / "policies" / "manifest.toml"))
# The selector with every class its specialist, the manifest's [selection] table ignored:
# for the tests of switching itself, since the shipped table runs the generalist on both
# sides of the track's first boundary (flat -> waves at x = 5 m).
SPECIALISTS = ("--ros-args", "-p", "selection:=specialists")


def selected_policy(terrain):
    """The policy the selector runs on class `terrain` with the manifest's selection: its
    `[selection]` line, else the class's specialist (`loco_policy::Manifest::policy_for`)."""
    manifest = tomllib.loads(MANIFEST.read_text())
    specialist = {p["terrain"]: p["name"] for p in manifest["policy"]}
    return manifest.get("selection", {}).get(terrain, specialist.get(terrain))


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

    def __init__(self, tmp_path: Path, node=None):
        self.tmp = tmp_path
        self.node = node
        self.procs = {}
        self.commands = {}
        self.discovery_restarts = []

    def start(self, name, *args, key=None, log_mode="w", env=None):
        """Start node binary `name`; `key` names the process and its log (default: `name`),
        so one binary can run twice (two namespaced stacks); `env`: variables to set."""
        key = key or name
        log = open(self.tmp / f"{key}.log", log_mode)
        self.commands[key] = (name, args, env)
        full_env = {**os.environ, **(env or {})}
        self.procs[key] = (subprocess.Popen([str(BIN / name), *map(str, args)], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=full_env), log)
        return self

    def full(self, mode="realtime", record=None, sim_args=(), ctl_args=(), est_args=(), sel_args=()):
        if record:
            self.start("bag_recorder", "--out", record)
        self.start("controller", "--manifest", MANIFEST, *ctl_args)
        self.start("selector", "--manifest", MANIFEST, *sel_args)
        self.start("terrain_estimator", "--manifest", MANIFEST, *est_args)
        self.start("sim_node", "--mode", mode, *sim_args)
        return self.await_discovered()

    def await_discovered(self, keys=None, restart_after_s=20.0, timeout_s=60.0):
        """Wait until this test's rclpy participant has discovered every node in `keys`
        (default: all running, un-namespaced). A node still unseen after `restart_after_s` is
        restarted once: in about 1 of 40 stack starts (CI, 2026-12-21 and 2026-12-23; here
        1 of 40 on 2026-12-23) Fast DDS never discovers one or two of the RustDDS
        participants of a stack, none of their writers, for as long as anyone waited (60 and
        121 s) while it sees the others (docs/ros.md, "Discovery stalls"); a new participant
        of that node is discovered at once. The restart is logged in the node's log and
        counted in `discovery_restarts`; a node still unseen at `timeout_s` fails the test
        with what was seen."""
        if self.node is None:
            return self
        # The recorder is left out: restarting it would cut its bag, and what it records
        # does not go through this participant. A node that has exited is not waited for
        # (the tests of refusals at start read its log).
        keys = [k for k in (keys or list(self.procs)) if self.commands[k][0] == k and k != "bag_recorder"]
        missing = lambda: [k for k in keys if k in self.procs and self.alive(k) and k not in self.node.get_node_names()]
        t0, restarted = time.time(), False
        while missing():
            rclpy.spin_once(self.node, timeout_sec=0.05)
            waited = time.time() - t0
            if not restarted and waited > restart_after_s and missing():
                for k in missing():
                    name, args, env = self.commands[k]
                    self.stop(k, sig="TERM")
                    with open(self.tmp / f"{k}.log", "a") as log:
                        log.write(f"[harness] {k} not discovered by rclpy in {waited:.0f} s: restarted\n")
                    self.start(name, *args, key=k, log_mode="a", env=env)
                    self.discovery_restarts.append(k)
                restarted = True
            if waited > timeout_s:
                raise AssertionError(f"nodes {missing()} not discovered in {timeout_s:.0f} s (restarted: {self.discovery_restarts}); "
                                     f"nodes seen {sorted(self.node.get_node_names())}")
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
def stack(tmp_path, node):
    s = Stack(tmp_path, node)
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
