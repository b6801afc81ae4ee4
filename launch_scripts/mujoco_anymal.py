#!/usr/bin/env python3
"""The same ANYmal-D URDF, gains and terrain in MuJoCo, for side-by-side checks with
loco-sim (rapier): standing pose, oil friction, contact fidelity, and speed.

  mujoco_anymal.py stand [--friction MU] [--seconds 10]     -> JSON: final joint angles, base z
  mujoco_anymal.py bench --robots 64 --steps 2000 --threads 2 [--pattern stand|trot]
                                                             -> JSON: robot-steps/s (threaded rollout)

Model: assets/anymal_d/anymal_d.urdf compiled by MuJoCo (fixed FOOT links fused), a free
joint on the base, a floor plane, position actuators kp 80 / kv 2 clipped to +-80 Nm,
implicitfast integrator, dt 0.005, elliptic friction cone with impratio 100 (the default
pyramidal cone lets the feet creep outward). Needs the PyPI package `mujoco`.
"""
import argparse
import json
import math
import os
import sys
import time

import mujoco
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
URDF = os.path.join(ROOT, "assets/anymal_d/anymal_d.urdf")
JOINTS = ["LF_HAA", "LF_HFE", "LF_KFE", "RF_HAA", "RF_HFE", "RF_KFE",
          "LH_HAA", "LH_HFE", "LH_KFE", "RH_HAA", "RH_HFE", "RH_KFE"]
DEFAULT = [0.0, 0.4, -0.8, 0.0, 0.4, -0.8, 0.0, -0.4, 0.8, 0.0, -0.4, 0.8]
KP, KD, EFFORT, DT = 80.0, 2.0, 80.0, 0.005


def build_model(friction=1.0, urdf=URDF):
    text = open(urdf).read()
    block = ('<mujoco><compiler discardvisual="true" fusestatic="true" '
             'inertiafromgeom="false" balanceinertia="false"/></mujoco>')
    text = text.replace("<robot name=\"anymal_d_simplified\">", "<robot name=\"anymal_d_simplified\">" + block, 1)
    spec = mujoco.MjSpec.from_string(text)
    spec.option.timestep = DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 100
    base = spec.body("base_link")
    base.add_freejoint()
    for g in spec.geoms:
        g.contype, g.conaffinity = 2, 1
        g.friction = [friction, 0.005, 0.0001]
    floor = spec.worldbody.add_geom()
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [50, 50, 0.1]
    floor.contype, floor.conaffinity = 1, 2
    floor.friction = [friction, 0.005, 0.0001]
    for j in JOINTS:
        a = spec.add_actuator()
        a.name = j
        a.target = j
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.set_to_position(kp=KP, kv=KD)
        a.forcelimited = True
        a.forcerange = [-EFFORT, EFFORT]
    model = spec.compile()
    return model


def initial_qpos(model):
    q = model.qpos0.copy()
    q[0:3] = [0.0, 0.0, 0.60]
    q[3:7] = [1, 0, 0, 0]
    for name, v in zip(JOINTS, DEFAULT):
        q[model.joint(name).qposadr[0]] = v
    return q


def stand(args):
    model = build_model(args.friction)
    data = mujoco.MjData(model)
    data.qpos[:] = initial_qpos(model)
    ctrl = np.array([DEFAULT[JOINTS.index(model.actuator(i).name)] for i in range(model.nu)])
    data.ctrl[:] = ctrl
    for _ in range(int(round(args.seconds / DT))):
        mujoco.mj_step(model, data)
    q = [float(data.qpos[model.joint(n).qposadr[0]]) for n in JOINTS]
    print(json.dumps({"engine": "mujoco", "mujoco_version": mujoco.__version__, "friction": args.friction,
                      "seconds": args.seconds, "base_z": float(data.qpos[2]), "joint_pos": q,
                      "upright": bool(1 - 2 * (data.qpos[4] ** 2 + data.qpos[5] ** 2) > 0.95)}))


def bench(args):
    from mujoco import rollout
    model = build_model(args.friction)
    nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    data = mujoco.MjData(model)
    data.qpos[:] = initial_qpos(model)
    mujoco.mj_forward(model, data)
    state0 = np.empty(nstate)
    mujoco.mj_getState(model, data, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    initial = np.tile(state0, (args.robots, 1))
    order = [JOINTS.index(model.actuator(i).name) for i in range(model.nu)]
    base = np.array([DEFAULT[k] for k in order])
    t = np.arange(args.steps) * DT
    ctrl = np.tile(base, (args.robots, args.steps, 1))
    if args.pattern == "trot":
        # Same pattern as sim-bench: diagonal pairs swing HFE/KFE at 2 Hz.
        phase = np.array([0.0 if JOINTS[k][:2] in ("LF", "RH") else math.pi for k in order])
        hfe = np.array([1.0 if JOINTS[k].endswith("HFE") else 0.0 for k in order])
        kfe = np.array([1.0 if JOINTS[k].endswith("KFE") else 0.0 for k in order])
        sign = np.array([1.0 if JOINTS[k][1] == "F" else -1.0 for k in order])
        s = np.sin(2 * math.pi * 2.0 * t[:, None] + phase[None, :])
        ctrl = ctrl + (0.3 * hfe * s - 0.5 * kfe * sign * np.maximum(s, 0))[None, :, :]
    datas = [mujoco.MjData(model) for _ in range(args.threads)]
    models = [model] * args.robots
    # warm-up (thread pool creation)
    rollout.rollout(models, datas, initial[:, :], ctrl[:, :10, :], nstep=10)
    t0 = time.perf_counter()
    rollout.rollout(models, datas, initial, ctrl, nstep=args.steps)
    el = time.perf_counter() - t0
    rate = args.robots * args.steps / el
    print(json.dumps({"engine": "mujoco", "mujoco_version": mujoco.__version__, "robots": args.robots,
                      "steps": args.steps, "threads": args.threads, "pattern": args.pattern,
                      "robot_steps_per_s": rate, "per_core": rate / args.threads, "wall_s": el,
                      "settings": "implicitfast, elliptic cone, impratio 100, dt 0.005, plane floor"}))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("stand")
    s.add_argument("--friction", type=float, default=1.0)
    s.add_argument("--seconds", type=float, default=10.0)
    b = sub.add_parser("bench")
    b.add_argument("--robots", type=int, default=64)
    b.add_argument("--steps", type=int, default=2000)
    b.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    b.add_argument("--pattern", choices=["stand", "trot"], default="stand")
    b.add_argument("--friction", type=float, default=1.0)
    args = p.parse_args()
    {"stand": stand, "bench": bench}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
