#!/usr/bin/env python3
"""Yaw response of policies: the turn rate they walk at per commanded (vx, wz).

    launch_scripts/yaw_response.py POLICY.onnx[:TERRAIN] [...] [--vx 1.0,2.0]
                                   [--wz=-1,0,1] [--seeds 0,1] [--seconds 8]

For every policy, speed and commanded yaw rate, runs `loco-train play` (in-process,
deterministic actions, warm-up excluded) on the policy's terrain (default flat) for each
seed, and prints a Markdown table of the mean measured yaw rate, with two summaries per
speed:
- bias: the yaw rate at wz = 0 (a symmetric policy on symmetric ground has none);
- gain: (wz(+1) - wz(-1)) / 2, the yaw authority (1 is perfect tracking).
A policy whose bias exceeds its gain cannot be held on a line by the track's heading
controller (|wz| <= 1 rad/s): docs/training.md, "Yaw at speed". A fall is marked 'F'.
Needs target/release/loco-train (cargo build --release -p loco-train) and
ORT_DYLIB_PATH (docs/ros.md). Only the standard library.
"""
import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PLAY = ROOT / "target" / "release" / "loco-train"


def floats(text):
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        sys.exit(f"yaw_response: '{text}' is not a comma-separated list of numbers")


def play(policy, terrain, vx, wz, seed, seconds):
    cmd = [str(PLAY), "play", "--policy", policy, "--terrain", terrain, f"--vx={vx}", f"--wz={wz}",
           "--seconds", str(seconds), "--seed", str(seed), "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"yaw_response: {' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()[-400:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="POLICY.onnx or POLICY.onnx:TERRAIN")
    ap.add_argument("--vx", default="1.0,2.0")
    ap.add_argument("--wz", default="-1,0,1")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--seconds", type=float, default=8.0)
    a = ap.parse_args()
    if not PLAY.is_file():
        sys.exit(f"yaw_response: no {PLAY}; build it with `cargo build --release -p loco-train`")
    if "ORT_DYLIB_PATH" not in os.environ:
        sys.exit("yaw_response: set ORT_DYLIB_PATH to onnxruntime's libonnxruntime.so (docs/ros.md)")
    speeds, yaws, seeds = floats(a.vx), floats(a.wz), [int(s) for s in floats(a.seeds)]
    have_gain = -1.0 in yaws and 1.0 in yaws
    head = "| policy | terrain | vx | " + " | ".join(f"wz {w:+g}" for w in yaws) + " | bias | gain |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for spec in a.policies:
        policy, _, terrain = spec.partition(":")
        terrain = terrain or "flat"
        name = Path(policy).stem
        for vx in speeds:
            means, cells = {}, []
            for wz in yaws:
                runs = [play(policy, terrain, vx, wz, s, a.seconds) for s in seeds]
                means[wz] = sum(r["mean_wz"] for r in runs) / len(runs)
                falls = sum(1 for r in runs if r["fell"])
                cells.append(f"{means[wz]:+.2f}" + (f" ({falls}F)" if falls else ""))
            bias = f"{means[0.0]:+.2f}" if 0.0 in means else "-"
            gain = f"{(means[1.0] - means[-1.0]) / 2:.2f}" if have_gain else "-"
            print(f"| {name} | {terrain} | {vx:g} | " + " | ".join(cells) + f" | {bias} | {gain} |", flush=True)


if __name__ == "__main__":
    main()
