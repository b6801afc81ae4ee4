"""The ANYmal-D training task of loco-train, from Python.

    import loco_sim
    env = loco_sim.make_vec("flat", num_envs=8, seed=3)   # a gymnasium.vector.VectorEnv
    obs, info = env.reset(seed=3)                           # (8, 509) float32
    obs, rew, terminated, truncated, info = env.step(actions)   # actions (8, 12), policy units

It is the task `loco-train train` steps, run by the same Rust code (crates/py over
crates/train): N robots on randomised terrain of one class ("all": the generalist's mix),
the paper's reward table, a fall or the 20 s time-out ends an episode, commands drawn from
the grid velocity curriculum, the 509-value observation (15 frames of 33, the command, the
previous action; raw, the normalisation is the policy's) and 12 actions in policy units
(joint target = default pose + 0.5 * action, clamped to the joint limits). An episode that
ends is reset in the same step (gymnasium's same-step autoreset): the observation returned
is the new episode's first, the last one is in ``info["final_obs"]`` where
``info["_final_obs"]`` is set. The step releases the GIL and runs on all cores.
"""
import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ._native import ACTION_DIM, OBS_DIM, OBS_LAYOUT, TERRAINS, VecTask, tracking_errors

__all__ = ["make_vec", "make", "LocoVecEnv", "LocoEnv", "OBS_DIM", "ACTION_DIM", "OBS_LAYOUT", "TERRAINS", "tracking_errors"]


def _spaces():
    obs = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    act = gym.spaces.Box(-np.inf, np.inf, (ACTION_DIM,), np.float32)
    return obs, act


class LocoVecEnv(VectorEnv):
    """`num_envs` robots of the training task on `terrain` (a class name or "all")."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, terrain, num_envs=1, seed=0, command_sampling="bounding_box"):
        self._task = VecTask(terrain, num_envs, seed, command_sampling)
        self.terrain = terrain
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._seed = seed

    def reset(self, *, seed=None, options=None):
        """Every robot starts over; `seed` (default: the one given at creation) draws the
        terrain, spawns, commands and episode clocks. The velocity curriculum keeps what
        it has unlocked."""
        if seed is not None:
            self._seed = int(seed)
        obs = self._task.reset(self._seed)
        return obs, {"terrain": self._task.terrain_classes(), "command": self._task.commands()}

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float32)
        obs, rew, terminated, truncated, native = self._task.step(actions)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        info = {"command": self._task.commands()}
        mask = np.asarray(native["final_mask"])
        if mask.any():
            # gymnasium's convention for per-env entries: the value and a "_" mask.
            info["final_obs"], info["_final_obs"] = native["final_obs"], mask
            info["episode"] = {"r": native["episode_return"], "l": native["episode_length"], "_r": mask, "_l": mask}
            info["_episode"] = mask
        return obs, rew, terminated, truncated, info

    def commands(self):
        """The velocity command of every robot, (N, 2): vx m/s, wz rad/s."""
        return self._task.commands()

    def terrain_classes(self):
        """The terrain class of every robot's current patch."""
        return self._task.terrain_classes()

    def unlocked_cells(self):
        """Cells of the 25 x 25 velocity grid (0.25 m/s and rad/s apart over [-3, 3]^2) the curriculum has unlocked."""
        return self._task.unlocked_cells()

    def curriculum_bounds(self):
        """The unlocked command box (vx_min, vx_max, wz_min, wz_max): a policy's trained range."""
        return self._task.curriculum_bounds()


class LocoEnv(gym.Env):
    """One robot of the task as a plain `gymnasium.Env` (what `gymnasium.utils.env_checker`
    checks); an ended episode must be reset by the caller, as gymnasium's Env API wants."""

    metadata = {"render_modes": []}

    def __init__(self, terrain, seed=0):
        self._vec = LocoVecEnv(terrain, 1, seed)
        self.observation_space, self.action_space = _spaces()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        obs, info = self._vec.reset(seed=seed)
        return obs[0], {k: v[0] for k, v in info.items()}

    def step(self, action):
        obs, rew, term, trunc, info = self._vec.step(np.asarray(action, dtype=np.float32).reshape(1, ACTION_DIM))
        if "final_obs" in info:
            obs = info["final_obs"]
        return obs[0], float(rew[0]), bool(term[0]), bool(trunc[0]), {}


def make_vec(terrain, num_envs=1, seed=0, command_sampling="bounding_box"):
    """The training task on `terrain` (flat, flat_oil, waves, stepping_stones, boxes, or
    all), `num_envs` robots, as a `gymnasium.vector.VectorEnv`."""
    return LocoVecEnv(terrain, num_envs, seed, command_sampling)


def make(terrain, seed=0):
    """One robot of the task as a `gymnasium.Env`."""
    return LocoEnv(terrain, seed)
