//! The training task: N robots on randomised terrain, each with its command,
//! observation history, previous action, episode clock and curriculum bookkeeping.
//! The observation and action code is `loco-policy`'s, the same the controller
//! node runs.
//!
//! Episode: 20 s, ends early on a fall ([`RobotState::fallen`]: base contact, base
//! tilted past 60 deg or below 0.2 m; also a non-finite state). Commands are drawn
//! from the curriculum at reset and every 10 s; the tracking error of a command is
//! measured from 2 s after it was set (the robot needs time to get there) and fed to
//! the curriculum at the next resample or time-out; a fall feeds nothing.
//!
//! With `[task.difficulty]` on, each env also has a terrain difficulty level that
//! sets how hard its next patch is ([`crate::difficulty`]).
//!
//! The error fed to the curriculum is, by default, that of the mean velocity over
//! the window, `|cmd - mean(v)|` ([`CurriculumError::MeanVelocity`]): the base
//! velocity of a walking robot swings by +-0.1-0.2 m/s within every stride, so the
//! mean of the instantaneous |error| ([`CurriculumError::MeanAbsolute`]) mostly
//! measures that swing and held the grid at |vx| <= 0.5 m/s for 70 iterations of
//! the first flat run (docs/training.md).

use std::sync::Arc;

use loco_policy::{ActionMapping, Command, PolicyStep, ProprioFrame, OBS_DIM};
use loco_sim::spec::{NUM_JOINTS, POLICY_DT};
use loco_sim::{Crossings, EnvConfig, Range, RobotModel, RobotState, Scenario, SimResult, TerrainClass, TerrainRanges, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::curriculum::GridCurriculum;
use crate::difficulty::{DifficultyConfig, DifficultyCurriculum, EpisodeOutcome};
use crate::rewards::{RewardInputs, RewardTable};

/// Which tracking error the curriculum thresholds (epsilon) apply to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CurriculumError {
    /// |cmd - mean(v)| over the window.
    #[default]
    MeanVelocity,
    /// mean(|cmd - v|) over the window.
    MeanAbsolute,
}

/// How a command is drawn from the velocity grid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandSampling {
    /// Uniform within the min/max of the unlocked cell centres (the paper's Eq. and
    /// Algorithm 1). Where the unlocked set is not a rectangle, part of the box is still
    /// locked: commands the policy has not earned (issue 13: 28-41% of them).
    #[default]
    BoundingBox,
    /// An unlocked cell uniformly, then uniform within it (+- half a cell): only commands
    /// the curriculum has unlocked.
    UnlockedCells,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskConfig {
    #[serde(default)]
    pub curriculum_error: CurriculumError,
    /// How commands are drawn from the velocity grid ([`CommandSampling`]).
    #[serde(default)]
    pub command_sampling: CommandSampling,
    pub envs: usize,
    /// `None`: the generalist (classes ~ Cat(alpha)); `Some(c)`: a specialist.
    pub terrain: Option<TerrainClass>,
    pub episode_s: f32,
    pub command_resample_s: f32,
    pub curriculum_settle_s: f32,
    pub patch_size: f32,
    /// Added base mass range, kg (randomised per episode).
    pub added_mass: [f32; 2],
    pub rewards: RewardTable,
    pub ranges: TerrainRanges,
    pub env: EnvConfig,
    /// Terrain difficulty curriculum (off by default: every patch at full difficulty).
    #[serde(default)]
    pub difficulty: DifficultyConfig,
    /// Episodes that start on a stripe of another class (off by default).
    #[serde(default)]
    pub crossings: Crossings,
    /// A fine-tune (`init_from`) starts from its base run's velocity grid instead of the
    /// paper's single cell at (0, 0) (off by default; a new run ignores it).
    #[serde(default)]
    pub inherit_velocity_grid: bool,
    /// A share of the commands drawn as the track's (off by default).
    #[serde(default)]
    pub forward_commands: ForwardCommands,
}

/// `[task.forward_commands]`: with probability `share`, a command is drawn as the track
/// protocol drives the robot (forward at a constant speed, small heading corrections:
/// `vx ~ U(vx)`, `wz ~ U(-wz_max, wz_max)`) instead of from the velocity grid. Why: the grid
/// spreads commands over [-2.5, 2.5] x [-3, 3], so forward walking at the track's speeds
/// is a few percent of what a specialist trains on, and the fine-tunes' track figure fell
/// while their training return rose (docs/training.md "Handover episodes"). These commands
/// do not feed the grid (it did not draw them); `share = 0`, the default, draws no random
/// numbers, so runs without it are bit for bit what they were.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForwardCommands {
    pub share: f32,
    pub vx: [f32; 2],
    pub wz_max: f32,
}

impl Default for ForwardCommands {
    fn default() -> Self {
        Self { share: 0.0, vx: [0.3, 2.5], wz_max: 0.5 }
    }
}

impl ForwardCommands {
    /// Errors naming the field at fault.
    pub fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.share) {
            return Err(format!("forward_commands.share must be in [0, 1], got {}", self.share));
        }
        let [lo, hi] = self.vx;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo.abs() <= 5.0 && hi.abs() <= 5.0) {
            return Err(format!("forward_commands.vx must be [min, max] with min <= max within +-5 m/s, got {:?}", self.vx));
        }
        if !(self.wz_max.is_finite() && (0.0..=5.0).contains(&self.wz_max)) {
            return Err(format!("forward_commands.wz_max must be in [0, 5] rad/s, got {}", self.wz_max));
        }
        Ok(())
    }
}

impl TaskConfig {
    pub fn new(envs: usize, terrain: Option<TerrainClass>, rewards: RewardTable) -> Self {
        Self {
            curriculum_error: CurriculumError::default(),
            command_sampling: CommandSampling::default(),
            envs,
            terrain,
            episode_s: 20.0,
            command_resample_s: 10.0,
            curriculum_settle_s: 2.0,
            patch_size: 16.0,
            added_mass: [-5.0, 5.0],
            rewards,
            ranges: TerrainRanges::default(),
            env: EnvConfig::default(),
            difficulty: DifficultyConfig::default(),
            crossings: Crossings::default(),
            inherit_velocity_grid: false,
            forward_commands: ForwardCommands::default(),
        }
    }
    pub fn episode_steps(&self) -> u32 {
        (self.episode_s / POLICY_DT).round() as u32
    }
    fn steps(&self, s: f32) -> u32 {
        (s / POLICY_DT).round() as u32
    }
}

/// Per-env bookkeeping.
#[derive(Clone, Debug, Default)]
struct Slot {
    /// Observation history and previous action (the policy step shared with play,
    /// evaluation and the controller).
    policy_step: PolicyStep,
    command: Command,
    episode_step: u32,
    command_step: u32,
    err_vx: f64,
    err_wz: f64,
    sum_vx: f64,
    sum_wz: f64,
    err_n: u32,
    /// Whether the command came from the velocity grid (and so feeds it back).
    grid_command: bool,
    /// Forward progress signed by the command and the commanded distance (integrals of
    /// sign(cmd vx) vx and |cmd vx| over the episode, m): the difficulty curriculum's input.
    progress: f64,
    commanded: f64,
    episode_return: f64,
    term_sums: Vec<f64>,
}

/// Statistics of the episodes that ended during a step.
#[derive(Clone, Debug, Default)]
pub struct EpisodeEnd {
    pub ret: f64,
    pub length: u32,
    pub fell: bool,
    pub term_sums: Vec<f64>,
}

pub struct StepResult {
    pub rewards: Vec<f32>,
    /// Episode ended (fall or time-out).
    pub dones: Vec<bool>,
    /// Ended by time-out (value bootstrapped by the trainer).
    pub timeouts: Vec<bool>,
    pub ended: Vec<EpisodeEnd>,
    /// The last policy input of each episode that ended, before its env was reset:
    /// (env, [509]) (what a same-step autoreset API hands out as the final observation).
    pub final_obs: Vec<(usize, Vec<f32>)>,
}

pub struct LocomotionTask {
    pub cfg: TaskConfig,
    pub venv: VecEnv,
    pub mapping: ActionMapping,
    pub curriculum: GridCurriculum,
    pub difficulty: DifficultyCurriculum,
    slots: Vec<Slot>,
    rng: ChaCha8Rng,
    seed: u64,
    resets: u64,
}

impl LocomotionTask {
    /// `difficulty_levels`: the levels of a resumed run (ignored where they do not fit
    /// `cfg.difficulty` and the env count).
    pub fn new(
        model: Arc<RobotModel>,
        cfg: TaskConfig,
        curriculum: GridCurriculum,
        difficulty_levels: Option<&[u8]>,
        seed: u64,
    ) -> SimResult<Self> {
        cfg.difficulty.validate().map_err(loco_sim::SimError::TerrainParams)?;
        cfg.crossings.validate()?;
        cfg.forward_commands.validate().map_err(loco_sim::SimError::TerrainParams)?;
        let scenario = Scenario::Randomized {
            ranges: cfg.ranges.clone(),
            class: cfg.terrain,
            patch_size: cfg.patch_size,
            added_mass: Range::new(cfg.added_mass[0], cfg.added_mass[1]),
            crossings: cfg.crossings.clone(),
        };
        let seeds: Vec<u64> = (0..cfg.envs as u64).map(|i| Self::env_seed(seed, i)).collect();
        let mut venv = VecEnv::new(model.clone(), scenario, cfg.env.clone(), &seeds)?;
        let mapping = ActionMapping::for_model(&model);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_7a5c);
        let difficulty = DifficultyCurriculum::restore(cfg.difficulty.clone(), seeds.len(), difficulty_levels, &mut rng);
        if cfg.difficulty.enabled() {
            // The envs were built at full difficulty: rebuild each at its level.
            for i in 0..seeds.len() {
                venv.env_mut(i).difficulty = difficulty.difficulties(i);
            }
            venv.reset_many(&seeds.iter().copied().enumerate().collect::<Vec<_>>())?;
        }
        let episode_steps = cfg.episode_steps();
        let slots = vec![Slot::default(); seeds.len()];
        let mut task = Self { cfg, venv, mapping, curriculum, difficulty, slots, rng, seed, resets: seeds.len() as u64 };
        for i in 0..task.slots.len() {
            task.start_episode(i);
            // Stagger the episode clocks so time-outs do not all land together.
            task.slots[i].episode_step = task.rng.random_range(0..episode_steps);
        }
        Ok(task)
    }

    fn env_seed(seed: u64, k: u64) -> u64 {
        seed.wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(k)
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// The class of env i's current patch.
    pub fn patch_class(&self, i: usize) -> TerrainClass {
        self.venv.env(i).current_params.map_or(TerrainClass::Flat, |p| p.class())
    }

    /// The classes of every env's current patch.
    pub fn patch_classes(&self) -> Vec<TerrainClass> {
        (0..self.len()).map(|i| self.patch_class(i)).collect()
    }

    pub fn command(&self, i: usize) -> Command {
        self.slots[i].command
    }

    fn new_command(&mut self, i: usize) {
        let fc = &self.cfg.forward_commands;
        let mut grid_command = false;
        let (vx, wz) = match self.difficulty.climb_command(i, self.patch_class(i)) {
            // Below the top terrain level: walk at moderate speeds (the terrain is the lesson).
            Some([vx_max, wz_max]) => (self.rng.random_range(-vx_max..=vx_max), self.rng.random_range(-wz_max..=wz_max)),
            None if fc.share > 0.0 && self.rng.random::<f32>() < fc.share => {
                (self.rng.random_range(fc.vx[0]..=fc.vx[1]), self.rng.random_range(-fc.wz_max..=fc.wz_max))
            }
            None => {
                grid_command = true;
                match self.cfg.command_sampling {
                    CommandSampling::BoundingBox => self.curriculum.sample(&mut self.rng),
                    CommandSampling::UnlockedCells => self.curriculum.sample_unlocked(&mut self.rng),
                }
            }
        };
        let s = &mut self.slots[i];
        s.command = Command { vx, wz };
        s.grid_command = grid_command;
        s.command_step = 0;
        s.err_vx = 0.0;
        s.err_wz = 0.0;
        s.sum_vx = 0.0;
        s.sum_wz = 0.0;
        s.err_n = 0;
    }

    /// Fresh bookkeeping for env i after its sim env was reset.
    fn start_episode(&mut self, i: usize) {
        let frame = ProprioFrame::from_state(self.venv.env(i).state());
        let n_terms = self.cfg.rewards.terms.len();
        let s = &mut self.slots[i];
        s.policy_step.reset();
        s.policy_step.observe(&frame);
        s.episode_step = 0;
        s.progress = 0.0;
        s.commanded = 0.0;
        s.episode_return = 0.0;
        s.term_sums = vec![0.0; n_terms];
        self.new_command(i);
    }

    /// Feed the finished command interval of env i to the curriculum.
    fn feed_curriculum(&mut self, i: usize) {
        let s = &self.slots[i];
        if s.grid_command && s.err_n as f32 * POLICY_DT >= 1.0 && self.difficulty.feeds_velocity_grid(i, self.patch_class(i)) {
            let n = s.err_n as f64;
            let e = match self.cfg.curriculum_error {
                CurriculumError::MeanAbsolute => ((s.err_vx / n) as f32, (s.err_wz / n) as f32),
                CurriculumError::MeanVelocity => {
                    ((s.command.vx as f64 - s.sum_vx / n).abs() as f32, (s.command.wz as f64 - s.sum_wz / n).abs() as f32)
                }
            };
            self.curriculum.update((s.command.vx, s.command.wz), e);
        }
    }

    /// Write the [N, PRIVILEGED_DIM] privileged rows (`crate::privileged`), raw.
    pub fn privileged(&self, out: &mut Vec<f32>) {
        use crate::privileged::{privileged_row, PRIVILEGED_DIM};
        out.resize(self.slots.len() * PRIVILEGED_DIM, 0.0);
        out.par_chunks_mut(PRIVILEGED_DIM).enumerate().for_each(|(i, o)| privileged_row(self.venv.env(i), o));
    }

    /// Write the [N, 509] raw policy inputs.
    pub fn observations(&self, out: &mut Vec<f32>) {
        out.resize(self.slots.len() * OBS_DIM, 0.0);
        out.par_chunks_mut(OBS_DIM).zip(&self.slots).for_each(|(o, s)| s.policy_step.write_input(s.command, o));
    }

    /// Apply actions ([N, 12]), step physics, compute rewards, reset finished envs.
    pub fn step(&mut self, actions: &[f32]) -> SimResult<StepResult> {
        self.step_truncating(actions, &[])
    }

    /// [`Self::step`], and the envs flagged in `truncate` (empty: none) that did not fall end
    /// their episode as a time-out (bootstrapped, not a failure) without feeding the
    /// velocity grid, the difficulty levels or the episode statistics (`StepResult::ended`): a handover episode
    /// whose driver never handed over (`crate::handover`), where the learner has nothing to
    /// learn and nothing to be judged on.
    pub fn step_truncating(&mut self, actions: &[f32], truncate: &[bool]) -> SimResult<StepResult> {
        let n = self.slots.len();
        assert!(truncate.is_empty() || truncate.len() == n, "one truncate flag per env");
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(loco_sim::SimError::InvalidAction(format!(
                "the policy produced a non-finite action ({}) for env {}: the network has diverged",
                actions[k],
                k / NUM_JOINTS
            )));
        }
        // Each action becomes its env's targets and its new previous action; the reward
        // still needs the one before it (action rate), kept aside here.
        let mut prev_actions: Vec<[f32; NUM_JOINTS]> = Vec::with_capacity(n);
        let mut targets: Vec<f32> = Vec::with_capacity(actions.len());
        for (s, a) in self.slots.iter_mut().zip(actions.chunks(NUM_JOINTS)) {
            prev_actions.push(*s.policy_step.prev_action());
            targets.extend(s.policy_step.act_unchecked(a.try_into().unwrap(), &self.mapping));
        }
        self.venv.step(&targets)?;
        let episode_steps = self.cfg.episode_steps();
        let settle = self.cfg.steps(self.cfg.curriculum_settle_s);
        let rewards_table = &self.cfg.rewards;
        let states: Vec<&RobotState> = self.venv.states().collect();
        let per_env: Vec<(f32, bool, bool)> = self
            .slots
            .par_iter_mut()
            .zip(states.par_iter())
            .zip(actions.par_chunks(NUM_JOINTS))
            .zip(prev_actions.par_iter())
            .map(|(((s, st), a), prev_action)| {
                let action: [f32; NUM_JOINTS] = a.try_into().unwrap();
                s.episode_step += 1;
                s.command_step += 1;
                let fell = st.fallen() || !st.is_finite();
                let timeout = !fell && s.episode_step >= episode_steps;
                let inputs = RewardInputs { state: st, command: s.command, action: &action, prev_action, terminated: fell };
                let mut terms = vec![0.0; rewards_table.terms.len()];
                let r = rewards_table.eval_terms(&inputs, &mut terms);
                for (acc, t) in s.term_sums.iter_mut().zip(&terms) {
                    *acc += t;
                }
                s.episode_return += r;
                let heading = if s.command.vx > 0.0 {
                    1.0
                } else if s.command.vx < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                s.progress += (heading * st.base_lin_vel[0] * POLICY_DT) as f64;
                s.commanded += (s.command.vx.abs() * POLICY_DT) as f64;
                if s.command_step > settle {
                    s.err_vx += (s.command.vx - st.base_lin_vel[0]).abs() as f64;
                    s.err_wz += (s.command.wz - st.base_ang_vel[2]).abs() as f64;
                    s.sum_vx += st.base_lin_vel[0] as f64;
                    s.sum_wz += st.base_ang_vel[2] as f64;
                    s.err_n += 1;
                }
                if !fell && st.is_finite() {
                    s.policy_step.observe(&ProprioFrame::from_state(st));
                }
                (r as f32, fell, timeout)
            })
            .collect();
        drop(states);
        let resample = self.cfg.steps(self.cfg.command_resample_s);
        let mut result =
            StepResult { rewards: vec![0.0; n], dones: vec![false; n], timeouts: vec![false; n], ended: vec![], final_obs: vec![] };
        let mut to_reset = Vec::new();
        for (i, &(r, fell, timeout)) in per_env.iter().enumerate() {
            result.rewards[i] = r;
            let truncated = !fell && !timeout && truncate.get(i).copied().unwrap_or(false);
            let timeout = timeout || truncated;
            if fell || timeout {
                result.dones[i] = true;
                result.timeouts[i] = timeout;
                if timeout && !truncated {
                    self.feed_curriculum(i);
                }
                let s = &self.slots[i];
                if !truncated {
                    result.ended.push(EpisodeEnd { ret: s.episode_return, length: s.episode_step, fell, term_sums: s.term_sums.clone() });
                }
                result.final_obs.push((i, s.policy_step.input(s.command)));
                let outcome = EpisodeOutcome { fell, progress: s.progress as f32, commanded: s.commanded as f32 };
                if !truncated {
                    self.difficulty.on_episode_end(i, self.patch_class(i), outcome);
                }
                self.venv.env_mut(i).difficulty = self.difficulty.difficulties(i);
                to_reset.push((i, Self::env_seed(self.seed, self.resets)));
                self.resets += 1;
            } else if self.slots[i].command_step >= resample {
                self.feed_curriculum(i);
                self.new_command(i);
            }
        }
        self.venv.reset_many(&to_reset)?;
        for &(i, _) in &to_reset {
            self.start_episode(i);
        }
        Ok(result)
    }
}
