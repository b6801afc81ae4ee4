"""What RViz2 and Foxglove need, checked from rclpy and in the bag: REP 105 frames, a
complete frame tree, latched description / static frames / terrain markers, sim-time
stamps, visuals in the URDF."""
import time
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from conftest import ROOT, SPECIALISTS, wait_until
from test_stack import drive_along_centre_line, read_bag, spin_for

LATCHED = {
    "/robot_description": "std_msgs/msg/String",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/terrain/markers": "visualization_msgs/msg/MarkerArray",
}
TRACK = tomllib.loads((ROOT / "assets/tracks/multi_terrain.toml").read_text())


def latched_qos():
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_a_late_viewer_gets_the_robot_the_frames_and_the_ground(stack, node, tmp_path):
    bag = tmp_path / "view"
    stack.full(record=bag)
    wait_until(lambda: all(dict(node.get_topic_names_and_types()).get(t) == [ty] for t, ty in LATCHED.items()),
               30, "the latched topics", node)
    # Durability as a viewer needs it: a late subscriber still gets the one message.
    for topic in LATCHED:
        infos = node.get_publishers_info_by_topic(topic)
        assert infos, topic
        for i in infos:
            assert i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL, (topic, i.qos_profile)
            assert i.qos_profile.reliability == ReliabilityPolicy.RELIABLE, (topic, i.qos_profile)
    time.sleep(1.0)  # join late, as RViz opened after the simulator does
    got = {}
    node.create_subscription(MarkerArray, "/terrain/markers", lambda m: got.setdefault("markers", m), latched_qos())
    node.create_subscription(String, "/robot_description", lambda m: got.setdefault("urdf", m), latched_qos())
    wait_until(lambda: len(got) == 2, 30, "the latched markers and description", node)

    # The ground: every class of the track, cubes for stones and boxes inside their
    # segments, triangles for waves, in odom, and the stone tops at 0 +- their noise.
    markers = got["markers"].markers
    assert all(m.header.frame_id == "odom" and m.action == Marker.ADD for m in markers)
    by_ns = {}
    for m in markers:
        by_ns.setdefault(m.ns, []).append(m)
    classes = {s["terrain"]["class"] for s in TRACK["segment"]}
    assert classes <= set(by_ns), (classes, sorted(by_ns))
    assert len({m.id for m in markers}) == len(markers), "marker ids are unique"
    for m in by_ns["waves"]:
        assert m.type == Marker.TRIANGLE_LIST and len(m.points) > 0 and len(m.points) % 3 == 0
    colours = {ns: (ms[0].color.r, ms[0].color.g, ms[0].color.b) for ns, ms in by_ns.items() if "/" not in ns}
    assert len(set(colours.values())) == len(colours), f"one colour per class: {colours}"
    for cls in ["stepping_stones", "boxes"]:
        spans = [(s["start"], s["end"], s["terrain"]) for s in TRACK["segment"] if s["terrain"]["class"] == cls]
        for m in by_ns[cls]:
            assert m.type == Marker.CUBE
            x, top = m.pose.position.x, m.pose.position.z + 0.5 * m.scale.z
            seg = [t for a, b, t in spans if a <= x <= b]
            assert seg, f"{cls} cube at x = {x:.2f} outside its segments {[(a, b) for a, b, _ in spans]}"
            bound = seg[0].get("height_noise", 0.5 * seg[0].get("max_height", 0.0)) + 1e-3
            assert abs(top) <= bound, f"{cls} top {top:.3f} at x = {x:.2f}, bound {bound}"
    n_stones = len(by_ns["stepping_stones"])
    assert n_stones > 50, n_stones

    # The robot: every collider has a visual of the same shape; the root link is base_link.
    urdf = ET.fromstring(got["urdf"].data)
    links = [l.get("name") for l in urdf.findall("link")]
    children = {j.find("child").get("link") for j in urdf.findall("joint")}
    assert [l for l in links if l not in children] == ["base_link"]
    for link in urdf.findall("link"):
        geo = lambda e: [(g.tag, sorted(g.attrib.items())) for g in e.find("geometry")]
        assert [geo(c) for c in link.findall("collision")] == [geo(v) for v in link.findall("visual")], link.get("name")

    spin_for(node, 4.5)  # a few splits of the recorder (2 s)
    stack.stop("sim_node")
    spin_for(node, 1.0)
    stack.stop_all()

    # The frame tree in the bag: every URDF link reaches odom; the feet (fixed joints)
    # only on /tf_static; stamps on the /clock time base (sim time, not wall time).
    msgs = read_bag(bag, ["/tf", "/tf_static", "/clock", "/robot_description", "/terrain/markers"])
    parent = {}
    for msg in msgs["/tf"]:
        for t in msg.transforms:
            parent[t.child_frame_id] = t.header.frame_id
    static = {t.child_frame_id: t.header.frame_id for msg in msgs["/tf_static"] for t in msg.transforms}
    assert static and all(c.endswith("_FOOT") for c in static), static
    assert not set(static) & set(parent), "a frame on both /tf and /tf_static"
    parent.update(static)
    assert parent["base_link"] == "odom"
    for l in links:
        f, hops = l, 0
        while f != "odom":
            assert f in parent, f"{l}: no transform to {f}'s parent (tree {parent})"
            f, hops = parent[f], hops + 1
            assert hops < 10
    clock = [c.clock.sec + 1e-9 * c.clock.nanosec for c in msgs["/clock"]]
    stamps = [t.header.stamp.sec + 1e-9 * t.header.stamp.nanosec for msg in msgs["/tf"] for t in msg.transforms]
    assert clock and stamps and max(stamps) <= max(clock) + 1e-6 and min(stamps) >= 0, (min(stamps), max(stamps), max(clock))
    # Each split opens with the latched messages (rosbag2 --repeat-latched).
    splits = len(list(Path(bag).glob("*.mcap")))
    assert splits >= 2
    for t in LATCHED:
        assert len(msgs[t]) >= splits, f"{t}: {len(msgs[t])} messages in {splits} splits"


def test_the_replay_page_shows_the_run_in_a_real_browser(stack, node, tmp_path):
    """`loco-eval view` on a recorded run, opened from file:// in headless Chromium: no
    console errors, a canvas that is not blank, the robot's pixels move from start to end,
    and the timeline's policy bands are the policy switches in the bag."""
    import json
    import shutil
    import subprocess
    import pytest
    chromium = shutil.which("chromium")
    if chromium is None or not (ROOT / "viewer/node_modules/playwright-core").exists():
        pytest.skip("Chromium or viewer/node_modules is not installed (launch_scripts/setup_viewer.sh installs them; needs root for apt)")
    bag = tmp_path / "replay"
    # Every class its specialist, so that a band changes at the flat -> waves boundary.
    stack.full(mode="lockstep", record=bag, sel_args=SPECIALISTS)
    wait_until(lambda: (bag / "metadata.yaml").exists(), 30, "the recorder to start")
    drive_along_centre_line(node, 6.5, stack=stack)  # across flat -> waves at x = 5 m
    stack.stop("sim_node")
    spin_for(node, 1.0)
    stack.stop_all()
    page = tmp_path / "replay.html"
    out = subprocess.run([str(ROOT / "target/release/loco-eval"), "view", str(bag), "--out", str(page), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["warnings"] == [], summary["warnings"]
    assert summary["ground_boxes"] > 100 and summary["ground_meshes"] >= 1, summary
    seen = subprocess.run(["node", str(ROOT / "viewer/check_view.mjs"), str(page), str(tmp_path)],
                          capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert seen.returncode == 0, seen.stderr
    v = json.loads(seen.stdout)
    assert v["console_errors"] == [], v["console_errors"]
    assert v["distinct_colours"] > 20, f"a blank canvas: {v['distinct_colours']} colours"
    assert v["red_pixels_start"] > 50 and v["red_pixels_end"] > 50, v
    (x0, y0), (x1, y1) = v["red_centroid_start"], v["red_centroid_end"]
    assert x1 - x0 > 100, f"the robot's pixels moved from {x0:.0f} to {x1:.0f} px (it walked ~6 m to the right)"
    # The bands are the policy that ran, step by step, as /joint_targets recorded it.
    steps = read_bag(bag, ["/joint_targets"])["/joint_targets"]
    def runs(names):  # the sequence of policies, hold-pose steps left out
        out = []
        for n in names:
            if n and (not out or out[-1] != n):
                out.append(n)
        return out
    ran = runs(m.policy_name for m in sorted(steps, key=lambda m: m.step))
    drawn = runs(b["policy"] for b in v["bands"])
    assert drawn == ran and ran[-2:] == ["flat", "waves"], (drawn, ran)
    for b in v["bands"]:
        if b["width_px"] >= 3:
            assert b["drawn"] == b["expected"], b
