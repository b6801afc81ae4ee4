"""The training task from Python (`loco_sim`, crates/py): the gymnasium API, seeds, and
the same numbers as the Rust task, step for step. No torch, no DDS."""
import json
import subprocess
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import loco_sim

ROOT = Path(__file__).resolve().parents[2]
LOCO_TRAIN = ROOT / "target" / "release" / "loco-train"


def random_actions(rng, n):
    return rng.normal(0.0, 0.5, (n, loco_sim.ACTION_DIM)).astype(np.float32)


def test_make_vec_is_a_gymnasium_vector_env_with_the_contract_shapes():
    env = loco_sim.make_vec("flat", num_envs=8, seed=3)
    assert isinstance(env, gym.vector.VectorEnv) and env.num_envs == 8
    assert env.single_observation_space.shape == (509,) and env.single_action_space.shape == (12,)
    assert env.observation_space.shape == (8, 509) and env.action_space.shape == (8, 12)
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, info = env.reset(seed=3)
    assert obs.shape == (8, 509) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info["terrain"] == ["flat"] * 8 and info["command"].shape == (8, 2)
    obs, rew, term, trunc, info = env.step(random_actions(np.random.default_rng(0), 8))
    assert obs.shape == (8, 509) and rew.shape == (8,) and rew.dtype == np.float32
    assert term.dtype == bool and trunc.dtype == bool and term.shape == trunc.shape == (8,)
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    assert obs.base is not None, "the observations are a view on the buffer Rust filled, not a copy"


def test_the_single_robot_env_passes_gymnasiums_checker():
    check_env(loco_sim.make("waves", seed=1), skip_render_check=True)


def test_same_seed_same_trajectory_and_another_seed_another():
    def run(seed, steps=40):
        env = loco_sim.make_vec("boxes", num_envs=4, seed=seed)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(7)
        out = [obs]
        for _ in range(steps):
            obs, rew, term, trunc, _ = env.step(random_actions(rng, 4))
            out += [obs, rew, term, trunc]
        return out
    a, b, c = run(11), run(11), run(12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])
    # reset(seed) starts the same env over exactly.
    env = loco_sim.make_vec("boxes", num_envs=4, seed=11)
    first, _ = env.reset(seed=11)
    env.step(random_actions(np.random.default_rng(0), 4))
    again, _ = env.reset(seed=11)
    assert np.array_equal(first, again)


def test_every_step_equals_the_rust_task(tmp_path):
    """`loco-train trace` steps LocomotionTask itself; the Python env, given the same
    actions, must return the same observations, rewards and terminations, bit for bit."""
    out = tmp_path / "trace.json"
    subprocess.run([str(LOCO_TRAIN), "trace", "--terrain", "stepping_stones", "--envs", "3", "--seed", "5", "--steps", "120",
                    "--out", str(out)], check=True, timeout=300)
    trace = json.loads(out.read_text())
    env = loco_sim.make_vec("stepping_stones", num_envs=3, seed=5)
    obs, _ = env.reset(seed=5)
    assert np.array_equal(obs, np.asarray(trace["steps"][0]["obs"], np.float32).reshape(3, 509))
    ended = 0
    for k, s in enumerate(trace["steps"][1:]):
        actions = np.asarray(s["actions"], np.float32).reshape(3, 12)
        obs, rew, term, trunc, info = env.step(actions)
        dones, timeouts = np.asarray(s["dones"]), np.asarray(s["timeouts"])
        assert np.array_equal(obs, np.asarray(s["obs"], np.float32).reshape(3, 509)), f"step {k}: observations"
        assert np.array_equal(rew, np.asarray(s["rewards"], np.float32)), f"step {k}: rewards"
        assert np.array_equal(term, dones & ~timeouts) and np.array_equal(trunc, timeouts), f"step {k}"
        if dones.any():
            ended += 1
            assert np.array_equal(info["_final_obs"], dones) and info["final_obs"].shape == (3, 509)
    assert ended > 0, "120 steps of wild actions on stones end some episode (a fall)"


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown terrain 'lava'"):
        loco_sim.make_vec("lava", num_envs=2)
    with pytest.raises(ValueError, match="num_envs must be"):
        loco_sim.make_vec("flat", num_envs=0)
    env = loco_sim.make_vec("flat", num_envs=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 12\)"):
        env.step(np.zeros((2, 11), np.float32))
    bad = np.zeros((2, 12), np.float32)
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite action"):
        env.step(bad)
    obs, *_ = env.step(np.zeros((2, 12), np.float32))
    assert np.isfinite(obs).all(), "a refused step changes nothing"


def test_tracking_errors_and_curriculum_bounds_read_the_task():
    # The tracking error of loco-train's log (`vx_error`, `wz_error`) from Python: the command
    # against the newest frame's base velocities (frame 15 of 33 values: vx at 27, wz at 32).
    env = loco_sim.make_vec("flat", num_envs=3, seed=4)
    obs, _ = env.reset(seed=4)
    for _ in range(5):
        obs, *_ = env.step(np.zeros((3, 12), np.float32))
    newest, command = 14 * 33, 15 * 33
    expected = np.abs(np.stack([obs[:, command] - obs[:, newest + 27], obs[:, command + 1] - obs[:, newest + 32]], axis=1))
    np.testing.assert_allclose(loco_sim.tracking_errors(obs), expected, rtol=0, atol=1e-6)
    assert np.allclose(obs[:, command:command + 2], env.commands()), "the command sits where the layout says"
    with pytest.raises(ValueError, match=r"obs must have shape \(N, 509\)"):
        loco_sim.tracking_errors(np.zeros((2, 508), np.float32))
    # A fresh curriculum has only the (0, 0) cell: the trained range is the point (0, 0).
    assert env.unlocked_cells() == 1 and env.curriculum_bounds() == (0.0, 0.0, 0.0, 0.0)


def test_the_step_releases_the_gil():
    """A Python thread keeps running while the robots step (it could not if the step held
    the GIL)."""
    env = loco_sim.make_vec("flat", num_envs=256, seed=0)
    env.reset(seed=0)
    ticks, stop = [], threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.0005)

    t = threading.Thread(target=tick)
    t.start()
    inside = 0
    try:
        for _ in range(5):
            t0 = time.perf_counter()
            env.step(np.zeros((256, 12), np.float32))
            t1 = time.perf_counter()
            inside += sum(1 for x in list(ticks) if t0 + 0.002 < x < t1 - 0.002)
    finally:
        stop.set()
        t.join()
    assert inside > 0, "no tick of the other thread fell inside a step"
