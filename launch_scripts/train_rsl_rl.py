#!/usr/bin/env python3
"""Train a policy with rsl_rl (the PyPI `rsl-rl-lib`, torch on the CPU) on loco_sim's task.

The cross-check of loco-train's PPO (issue 16): the same task (`loco_sim.make_vec`, the Rust
code `loco-train train` steps), the same batch (512 envs x 24 steps), the paper's PPO
settings as loco-train uses them (docs/training.md, "PPO"), and a log with loco-train's
columns, so that `launch_scripts/compare_ppo.py` can put the two learning curves side by side
at equal samples. At the end the policy is exported in the controller's contract (ONNX input
`obs` [N, 509] with the observation normalisation inside, output `actions` [N, 12]) with a
manifest entry, so `loco-eval`, `loco-train play` and the controller node can run it.

Runs in its own venv (torch brings gigabytes of CUDA libraries, kept out of the test venv):

    launch_scripts/setup_rsl_rl.sh                      # .venv-rsl: torch, rsl-rl-lib, the loco_sim wheel
    .venv-rsl/bin/python launch_scripts/train_rsl_rl.py --iterations 300 --out runs/rsl_rl_flat

Writes OUT/train_log.csv (one row per iteration), OUT/model.pt (rsl_rl's checkpoint),
OUT/flat.onnx and OUT/manifest.toml (the shipped library with `flat` replaced by this policy).
"""
import argparse
import csv
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

import loco_sim
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner

ROOT = Path(__file__).resolve().parent.parent
POLICY_DT = 0.02
EPISODE_S = 20.0

# loco-train's PPO (crates/train/src/ppo.rs, `PpoConfig::default`; docs/training.md "PPO"),
# in rsl_rl's names. rsl_rl's own defaults differ only in the entropy coefficient (0.01).
PPO = dict(
    class_name="PPO",
    num_learning_epochs=5,
    num_mini_batches=4,
    clip_param=0.2,
    gamma=0.99,
    lam=0.95,
    value_loss_coef=1.0,
    entropy_coef=0.005,
    learning_rate=1e-3,
    max_grad_norm=1.0,
    use_clipped_value_loss=True,
    schedule="adaptive",
    desired_kl=0.01,
)
HIDDEN = [256, 256, 128]


class LocoRslEnv(VecEnv):
    """loco_sim's vectorised task in rsl_rl's `VecEnv` interface (observation group "policy")."""

    def __init__(self, terrain, num_envs, seed):
        self.env = loco_sim.make_vec(terrain, num_envs=num_envs, seed=seed)
        self.num_envs = num_envs
        self.num_actions = loco_sim.ACTION_DIM
        self.max_episode_length = int(round(EPISODE_S / POLICY_DT))
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.device = "cpu"
        self.cfg = {"terrain": terrain, "num_envs": num_envs, "seed": seed}
        obs, _ = self.env.reset(seed=seed)
        self._obs = obs
        self.stats = IterationStats()
        self.stats.observed(obs)

    def get_observations(self):
        return TensorDict({"policy": torch.from_numpy(self._obs.copy())}, batch_size=[self.num_envs])

    def step(self, actions):
        obs, rewards, terminated, truncated, info = self.env.step(actions.detach().cpu().numpy().astype(np.float32))
        self._obs = obs
        self.stats.observed(obs)
        ended = np.asarray(terminated) | np.asarray(truncated)
        if ended.any():
            self.stats.ended(info["episode"]["r"][ended], info["episode"]["l"][ended], np.asarray(terminated)[ended])
        self.episode_length_buf = torch.where(torch.from_numpy(ended), 0, self.episode_length_buf + 1)
        extras = {"time_outs": torch.from_numpy(np.asarray(truncated))}
        return (
            TensorDict({"policy": torch.from_numpy(obs.copy())}, batch_size=[self.num_envs]),
            torch.from_numpy(np.asarray(rewards, dtype=np.float32)),
            torch.from_numpy(ended),
            extras,
        )


class IterationStats:
    """What loco-train logs per iteration, gathered from the env between two log rows."""

    def __init__(self):
        self.reset()

    def reset(self):
        self.returns, self.lengths, self.falls = [], [], []
        self.error_sums, self.rows = np.zeros(2), 0

    def observed(self, obs):
        self.error_sums += loco_sim.tracking_errors(obs).sum(axis=0)
        self.rows += obs.shape[0]

    def ended(self, returns, lengths, fell):
        self.returns.extend(returns.tolist())
        self.lengths.extend(lengths.tolist())
        self.falls.extend(fell.tolist())


COLUMNS = [
    "iteration", "samples", "wall_s", "samples_per_s", "mean_return", "mean_episode_s",
    "fall_rate", "episodes", "learning_rate", "action_std", "unlocked_cells", "vx_min", "vx_max", "wz_min", "wz_max",
    "vx_error", "wz_error",
]


def train_cfg(steps):
    model = dict(class_name="MLPModel", hidden_dims=HIDDEN, activation="elu", obs_normalization=True)
    actor = dict(model, distribution_cfg=dict(class_name="GaussianDistribution", init_std=1.0, std_type="scalar"))
    return dict(
        num_steps_per_env=steps,
        save_interval=10**9,
        obs_groups={"actor": ["policy"], "critic": ["policy"]},
        algorithm=dict(PPO),
        actor=actor,
        critic=dict(model),
        check_for_nan=True,
    )


def export(runner, env, out, args, iterations, samples, wall_s):
    """The actor (normaliser inside) as OUT/<name>.onnx and a scratch manifest around it."""
    policy = runner.alg.get_policy().as_onnx().to("cpu").eval()
    onnx_path = out / f"{args.name}.onnx"
    dummy = torch.zeros(1, loco_sim.OBS_DIM)
    torch.onnx.export(
        policy, (dummy,), str(onnx_path), input_names=["obs"], output_names=["actions"],
        dynamic_axes={"obs": {0: "batch"}, "actions": {0: "batch"}}, dynamo=False,
    )
    vx_min, vx_max, wz_min, wz_max = env.env.curriculum_bounds()
    # The shipped library with the `args.name` entry replaced: same contract fields (joint order,
    # scale, pose, gains are the robot's), this policy's file, ranges and provenance.
    manifest = (ROOT / "policies" / "manifest.toml").read_text()
    blocks = manifest.split("[[policy]]")
    for k, block in enumerate(blocks):
        if f'\nname = "{args.name}"\n' in block:
            lines = []
            skip = False
            for line in block.splitlines():
                key = line.split("=")[0].strip()
                if skip:
                    skip = not line.strip().endswith("]")
                    continue
                if key in ("vx_range", "wz_range") and line.strip().endswith("["):
                    skip = True
                    continue
                if key in ("file", "training_command", "git_revision", "iterations", "samples", "wall_clock_s"):
                    continue
                lines.append(line)
            revision = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
            lines += [
                f'file = "{onnx_path.name}"',
                f"vx_range = [{vx_min}, {vx_max}]",
                f"wz_range = [{wz_min}, {wz_max}]",
                f'training_command = "{" ".join(["launch_scripts/train_rsl_rl.py"] + sys.argv[1:])}"',
                f'git_revision = "{revision} (rsl-rl-lib)"',
                f"iterations = {iterations}",
                f"samples = {samples}",
                f"wall_clock_s = {wall_s:.1f}",
                "",
            ]
            blocks[k] = "\n".join(lines)
            break
    else:
        raise SystemExit(f"no policy named '{args.name}' in policies/manifest.toml")
    (out / "manifest.toml").write_text("[[policy]]".join(blocks))
    for other in (ROOT / "policies").glob("*.onnx"):
        if other.name != onnx_path.name:
            shutil.copy(other, out / other.name)
    if (ROOT / "policies" / "estimator").is_dir():
        shutil.copytree(ROOT / "policies" / "estimator", out / "estimator", dirs_exist_ok=True)
    return onnx_path


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--terrain", default="flat", help="terrain class of the task (or 'all')")
    p.add_argument("--name", default="flat", help="the manifest policy this one replaces in OUT/manifest.toml")
    p.add_argument("--envs", type=int, default=512)
    p.add_argument("--steps", type=int, default=24, help="steps per env and iteration")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the env steps on all cores)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)

    env = LocoRslEnv(args.terrain, args.envs, args.seed)
    runner = OnPolicyRunner(env, train_cfg(args.steps), log_dir=None, device="cpu")
    log = open(args.out / "train_log.csv", "w", newline="")
    writer = csv.writer(log)
    writer.writerow(COLUMNS)
    clock = {"t": time.time(), "wall": 0.0, "collect": 0.0}
    samples_per_iteration = args.envs * args.steps

    def log_row(runner, it, loss_dict, stats_dict):
        now = time.time()
        dt = now - clock["t"]
        clock["t"] = now
        clock["wall"] += dt
        s = env.stats
        n = max(len(s.returns), 1)
        std = runner.alg.actor.distribution.std_param.detach() if hasattr(runner.alg.actor.distribution, "std_param") else torch.zeros(1)
        vx_min, vx_max, wz_min, wz_max = env.env.curriculum_bounds()
        writer.writerow([
            it + 1, (it + 1) * samples_per_iteration, f"{clock['wall']:.2f}", f"{samples_per_iteration / dt:.1f}",
            f"{sum(s.returns) / n:.4f}", f"{sum(s.lengths) / n * POLICY_DT:.3f}", f"{sum(s.falls) / n:.4f}", len(s.returns),
            f"{runner.alg.learning_rate:.3e}", f"{std.mean().item():.4f}", env.env.unlocked_cells(),
            vx_min, vx_max, wz_min, wz_max, f"{s.error_sums[0] / max(s.rows, 1):.4f}", f"{s.error_sums[1] / max(s.rows, 1):.4f}",
        ])
        log.flush()
        print(
            f"it {it + 1}: ret {sum(s.returns) / n:.2f} len {sum(s.lengths) / n * POLICY_DT:.1f}s fall {sum(s.falls) / n:.2f} "
            f"err vx {s.error_sums[0] / max(s.rows, 1):.2f} | cells {env.env.unlocked_cells()} | lr {runner.alg.learning_rate:.1e} "
            f"| {samples_per_iteration / dt:.0f} samp/s",
            flush=True,
        )
        s.reset()

    runner.iteration_callbacks.append(log_row)
    runner.learn(args.iterations)
    runner.save(str(args.out / "model.pt"))
    onnx_path = export(runner, env, args.out, args, args.iterations, args.iterations * samples_per_iteration, clock["wall"])
    print(f"train_rsl_rl.py: {args.iterations} iterations; {onnx_path} and {args.out / 'manifest.toml'}")


if __name__ == "__main__":
    main()
