//! The training loop (rsl_rl's OnPolicyRunner): collect `steps_per_env` steps on
//! every env, update PPO, log, checkpoint, repeat.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use loco_policy::OBS_DIM;
use loco_sim::spec::NUM_JOINTS;
use loco_sim::RobotModel;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{Checkpoint, Header};
use crate::curriculum::GridCurriculum;
use crate::distill::{regression_step, Dataset, DistillConfig, Teacher, Teachers};
use crate::handover::{HandoverConfig, Handovers};
use crate::normalizer::Normalizer;
use crate::ppo::{Mirrors, NormalizedMirror, Ppo, PpoConfig, Rollout, UpdateStats};
use crate::privileged::{critic_input_mirror, PRIVILEGED_DIM};
use crate::task::{EpisodeEnd, LocomotionTask, TaskConfig};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainConfig {
    pub name: String,
    pub task: TaskConfig,
    pub ppo: PpoConfig,
    pub steps_per_env: usize,
    pub checkpoint_every: u64,
    pub seed: u64,
    /// How this run was started (recorded in the manifest at export).
    pub command_line: String,
    pub git_revision: String,
    /// The run whose network and normaliser this run started from (`--init-from`);
    /// None for a run from scratch.
    #[serde(default)]
    pub init_from: Option<BaseRun>,
    /// Distillation of teacher policies for the run's first iterations (`[distill]` of a
    /// recipe; `crate::distill`). None: PPO from the first iteration.
    #[serde(default)]
    pub distill: Option<DistillConfig>,
    /// Handover episodes: frozen neighbours walk the crossings' stripes (`[handover]` of a
    /// recipe; `crate::handover`). None: the learner walks them.
    #[serde(default)]
    pub handover: Option<HandoverConfig>,
}

/// Where a fine-tuned run started: recorded so the manifest can count the whole
/// compute that produced a policy, not only the fine-tuning.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BaseRun {
    pub checkpoint: String,
    pub name: String,
    pub iteration: u64,
    pub samples: u64,
    pub wall_clock_s: f64,
}

/// Raw observations kept in the checkpoint for the export equality check.
const OBS_SAMPLE_ROWS: usize = 256;

/// One CSV row per iteration.
#[derive(Clone, Debug, Default, Serialize)]
pub struct IterationLog {
    pub iteration: u64,
    pub samples: u64,
    pub wall_s: f64,
    pub collect_s: f64,
    pub update_s: f64,
    pub samples_per_s: f64,
    pub mean_return: f64,
    pub mean_episode_s: f64,
    pub fall_rate: f64,
    pub episodes: usize,
    pub mean_step_reward: f64,
    pub learning_rate: f64,
    pub lr_min: f64,
    pub lr_max: f64,
    pub kl: f64,
    pub surrogate: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub clip_fraction: f64,
    /// Mirror augmentation's diagnostics ([`crate::ppo::UpdateStats`]; 0 without it).
    pub mirror_kl: f64,
    pub mirror_clip_fraction: f64,
    pub mirror_error: f64,
    pub mirror_loss: f64,
    pub grad_norm: f64,
    pub action_std: f64,
    pub unlocked_cells: usize,
    pub vx_min: f32,
    pub vx_max: f32,
    pub wz_min: f32,
    pub wz_max: f32,
    /// Mean terrain difficulty over the envs and the share at full difficulty (both 1
    /// without the difficulty curriculum).
    pub mean_difficulty: f64,
    pub full_difficulty_share: f64,
    /// Mean `|vx_cmd - vx|` (m/s) and `|wz_cmd - wz|` (rad/s) over the rollout's steps
    /// (`loco_policy::obs::tracking_errors`).
    pub vx_error: f64,
    pub wz_error: f64,
    /// Distillation iterations: the share of envs the teachers drove, the imitation loss
    /// (mean squared action error over the iteration's minibatches) and, on the rollout
    /// before the update, the student's mean squared error against the teachers (0 in PPO
    /// iterations).
    pub teacher_share: f64,
    pub imitation_loss: f64,
    pub student_error: f64,
    /// The student's error by the class of the teacher that labelled the row
    /// ([`TerrainClass::ALL`] order; 0 where no row had that class).
    pub student_error_by_class: [f64; loco_sim::TerrainClass::COUNT],
    /// Handover episodes: the share of the rollout's rows a driver acted on (0 without).
    pub handover_share: f64,
    /// Anchored fine-tunes: the anchor loss before its coefficient (0 without an anchor).
    pub anchor_loss: f64,
    /// Share of the rollout's steps with the base over ground of its patch's own class (not
    /// the flat apron around the patch, nor a crossing stripe): how much of what a
    /// specialist trains on is its terrain.
    pub own_ground_share: f64,
}

pub struct Trainer {
    pub cfg: TrainConfig,
    pub task: LocomotionTask,
    pub ppo: Ppo,
    pub normalizer: Normalizer,
    /// The privileged rows' normaliser (an asymmetric critic only).
    pub privileged_normalizer: Option<Normalizer>,
    pub iteration: u64,
    pub samples: u64,
    pub wall_clock_s: f64,
    rng: ChaCha8Rng,
    rollout: Rollout,
    obs_raw: Vec<f32>,
    obs_sample: Vec<f32>,
    /// Sums of the last rollout's tracking errors (vx, wz) over its rows.
    tracking_error_sums: [f64; 2],
    /// Running means over the last iterations' finished episodes (for logging).
    recent: Vec<EpisodeEnd>,
    pub term_names: Vec<String>,
    /// Mean per-episode sum of each reward term over the last iteration's episodes.
    pub last_terms: Vec<f64>,
    /// The teachers of a distillation run ([`Trainer::load_teachers`]) and its dataset.
    teachers: Option<Teachers>,
    /// The drivers of a handover run ([`Trainer::load_drivers`]).
    handovers: Option<Handovers>,
    /// The frozen policy an anchored fine-tune is pulled towards ([`Trainer::load_anchor`]).
    anchor: Option<Teacher>,
    dataset: Dataset,
    /// The last distillation rollout's student error by class (for the log).
    student_error_by_class: [f64; loco_sim::TerrainClass::COUNT],
    /// Steps of the current rollout with the base over its patch's own class.
    own_ground_steps: usize,
}

impl Trainer {
    pub fn new(model: Arc<RobotModel>, cfg: TrainConfig) -> loco_sim::SimResult<Self> {
        Self::starting_at(model, cfg, None, GridCurriculum::paper())
    }

    /// A new run whose envs start at the given terrain difficulty levels (None, or levels
    /// that do not fit the run: as its difficulty configuration says) and velocity grid.
    fn starting_at(model: Arc<RobotModel>, cfg: TrainConfig, levels: Option<&[u8]>, grid: GridCurriculum) -> loco_sim::SimResult<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let ppo = Ppo::new(cfg.ppo.clone(), actor_dim(&cfg.ppo), critic_dim(&cfg.ppo), NUM_JOINTS, &mut rng);
        let task = LocomotionTask::new(model, cfg.task.clone(), grid, levels, cfg.seed)?;
        let privileged = cfg.ppo.privileged_critic.then(|| Normalizer::new(PRIVILEGED_DIM));
        Ok(Self::assemble(cfg, task, ppo, Normalizer::new(OBS_DIM), privileged, 0, 0, 0.0, vec![], rng))
    }

    /// Continue from a checkpoint: same network, optimiser state, learning rate,
    /// normaliser, curriculum and counters. The envs start fresh episodes (physics
    /// state is not checkpointed); the random streams are re-derived from the seed
    /// and the iteration, so a resumed run is itself reproducible.
    pub fn resume(model: Arc<RobotModel>, ck: Checkpoint) -> loco_sim::SimResult<Self> {
        let h = ck.header;
        let cfg = h.config.clone();
        let seed = cfg.seed ^ h.iteration.wrapping_mul(0x2545_f491_4f6c_dd1d);
        let task = LocomotionTask::new(model, cfg.task.clone(), h.curriculum.clone(), h.difficulty_levels.as_deref(), seed)?;
        let rng = ChaCha8Rng::seed_from_u64(seed);
        Ok(Self::assemble(
            cfg,
            task,
            ck.ppo,
            h.normalizer,
            h.privileged_normalizer,
            h.iteration,
            h.samples,
            h.wall_clock_s,
            ck.obs_sample,
            rng,
        ))
    }

    /// Start a new run (new terrain, fresh curriculum and optimiser moments) from the
    /// network, action noise, normaliser and learning rate of another run. A
    /// specialist fine-tuned from a walking policy learns its terrain in a fraction
    /// of the samples of a run from scratch (docs/training.md).
    pub fn from_base(model: Arc<RobotModel>, mut cfg: TrainConfig, base: &Checkpoint, base_path: &Path) -> Result<Self, String> {
        let b = &base.header;
        cfg.init_from = Some(BaseRun {
            checkpoint: base_path.display().to_string(),
            name: b.config.name.clone(),
            iteration: b.iteration,
            samples: b.samples + b.config.init_from.as_ref().map_or(0, |r| r.samples),
            wall_clock_s: b.wall_clock_s + b.config.init_from.as_ref().map_or(0.0, |r| r.wall_clock_s),
        });
        let levels = b
            .difficulty_levels
            .as_deref()
            .filter(|_| cfg.task.difficulty.inherit_from_base && b.config.task.difficulty.levels == cfg.task.difficulty.levels);
        // The base's velocity grid, where asked: a fine-tune of a policy that already walks
        // the grid otherwise spends hundreds of iterations unlocking it again from (0, 0)
        // (boxes_v5: 300 iterations to 258 cells, its base having 302).
        let grid = if cfg.task.inherit_velocity_grid { b.curriculum.clone() } else { GridCurriculum::paper() };
        let mut t = Self::starting_at(model, cfg, levels, grid).map_err(|e| e.to_string())?;
        let (want, has) = (t.ppo.ac.critic_dim(), base.ppo.ac.critic_dim());
        t.ppo.ac = if t.ppo.ac.actor.dims[1..] != base.ppo.ac.actor.dims[1..] {
            // Another network shape (`[ppo] hidden`, e.g. a larger student to distil into):
            // the fresh networks; the normaliser, learning rate and, where asked, the velocity
            // grid still come from the base.
            t.ppo.ac
        } else if want == has {
            base.ppo.ac.clone()
        } else if want == has + PRIVILEGED_DIM {
            // A base without privileged inputs: its critic, given zero weights on them.
            base.ppo.ac.clone().with_wider_critic(PRIVILEGED_DIM)
        } else {
            // A privileged base fine-tuned without: the base's actor, a fresh critic.
            crate::ppo::ActorCritic { critic: t.ppo.ac.critic.clone(), ..base.ppo.ac.clone() }
        };
        let (want_actor, has_actor) = (actor_dim(&t.cfg.ppo), t.ppo.ac.obs_dim());
        if want_actor == has_actor + PRIVILEGED_DIM {
            // A blind base made a privileged teacher: zero weights on the privileged row, so
            // it starts as the base's policy.
            t.ppo.ac = t.ppo.ac.clone().with_wider_actor(PRIVILEGED_DIM);
        } else if want_actor != has_actor {
            return Err(format!(
                "init_from {}: its actor reads {has_actor} inputs, this run's {want_actor} (a privileged teacher, `[ppo] privileged_actor`, teaches a blind policy by distillation, not by fine-tuning)",
                base_path.display()
            ));
        }
        t.ppo.learning_rate = base.ppo.learning_rate;
        if t.cfg.ppo.fine_tune_std > 0.0 {
            let log_std = t.cfg.ppo.fine_tune_std.ln() as f32;
            t.ppo.ac.log_std.iter_mut().for_each(|l| *l = log_std);
        }
        t.normalizer = b.normalizer.clone();
        if t.privileged_normalizer.is_some() && b.privileged_normalizer.is_some() {
            t.privileged_normalizer = b.privileged_normalizer.clone();
        }
        Ok(t)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        cfg: TrainConfig,
        task: LocomotionTask,
        ppo: Ppo,
        normalizer: Normalizer,
        privileged_normalizer: Option<Normalizer>,
        iteration: u64,
        samples: u64,
        wall_clock_s: f64,
        obs_sample: Vec<f32>,
        rng: ChaCha8Rng,
    ) -> Self {
        let n = task.len();
        Self {
            term_names: cfg.task.rewards.names(),
            last_terms: vec![],
            rollout: Rollout::asymmetric(n, actor_dim(&cfg.ppo), critic_dim(&cfg.ppo), NUM_JOINTS),
            cfg,
            task,
            ppo,
            normalizer,
            privileged_normalizer,
            iteration,
            samples,
            wall_clock_s,
            rng,
            obs_raw: Vec::new(),
            obs_sample,
            tracking_error_sums: [0.0; 2],
            recent: Vec::new(),
            teachers: None,
            handovers: None,
            anchor: None,
            dataset: Dataset::new(0),
            student_error_by_class: Default::default(),
            own_ground_steps: 0,
        }
    }

    /// Load the teachers of a distillation run (`cfg.distill`, while it still distils;
    /// nothing otherwise). Called before the first iteration of a run or a resume: the
    /// dataset starts empty either way (it is not checkpointed, and refills within
    /// `dataset_rollouts` iterations).
    pub fn load_teachers(&mut self) -> Result<(), String> {
        if let Some(d) = self.cfg.distill.as_ref().filter(|_| self.distilling()) {
            d.validate(self.cfg.task.terrain)?;
            if self.cfg.ppo.privileged_actor {
                return Err("[distill] with ppo.privileged_actor: the student of a distillation is the blind policy that ships; drop privileged_actor".into());
            }
            self.teachers = Some(Teachers::load(d)?);
            self.dataset = Dataset::new(d.dataset_rollouts);
        }
        Ok(())
    }

    /// Load the drivers of a handover run (`cfg.handover`; nothing without one), after
    /// checking the config against the run's terrain and crossings.
    pub fn load_drivers(&mut self) -> Result<(), String> {
        if let Some(h) = &self.cfg.handover {
            h.validate(self.cfg.task.terrain, &self.cfg.task.crossings)?;
            self.handovers = Some(Handovers::load(h, self.task.len())?);
        }
        Ok(())
    }

    /// Load the anchor of an anchored fine-tune (`[ppo] anchor_checkpoint`; nothing without).
    pub fn load_anchor(&mut self) -> Result<(), String> {
        self.anchor = match &self.cfg.ppo.anchor_checkpoint {
            Some(path) => Some(Teacher::load_blind(path, "ppo.anchor_checkpoint")?),
            None => None,
        };
        Ok(())
    }

    /// Use this anchor instead of loading the configured one (tests).
    pub fn set_anchor(&mut self, anchor: Teacher) {
        self.anchor = Some(anchor);
    }

    /// Use these drivers instead of loading the configured ones (tests).
    pub fn set_handovers(&mut self, handovers: Handovers) {
        self.handovers = Some(handovers);
    }

    /// Use these teachers instead of loading the configured ones (tests).
    pub fn set_teachers(&mut self, teachers: Teachers) {
        self.teachers = Some(teachers);
        self.dataset = Dataset::new(self.cfg.distill.as_ref().map_or(1, |d| d.dataset_rollouts));
    }

    /// Whether the next iteration distils (else PPO).
    pub fn distilling(&self) -> bool {
        self.cfg.distill.as_ref().is_some_and(|d| self.iteration < d.iterations)
    }

    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            header: Header {
                config: self.cfg.clone(),
                iteration: self.iteration,
                samples: self.samples,
                wall_clock_s: self.wall_clock_s,
                learning_rate: self.ppo.learning_rate,
                curriculum: self.task.curriculum.clone(),
                difficulty_levels: self.task.cfg.difficulty.enabled().then(|| self.task.difficulty.levels.clone()),
                normalizer: self.normalizer.clone(),
                privileged_normalizer: self.privileged_normalizer.clone(),
                actor_dims: vec![],
                critic_dims: vec![],
                adam_steps: [0; 3],
                obs_sample_rows: self.obs_sample.len() / OBS_DIM,
                sections: vec![],
            },
            ppo: self.ppo.clone(),
            obs_sample: self.obs_sample.clone(),
        }
    }

    /// Normalised observations of the current step (updating the normalisers), and for an
    /// asymmetric critic its normalised inputs: each row's observation, then its
    /// privileged row. A privileged teacher's actor reads the critic's input, so for it that
    /// input is the observation and there is no separate critic input.
    fn observe(&mut self, update_normalizer: bool) -> (Vec<f32>, Option<Vec<f32>>) {
        let (obs, critic) = self.observe_blocks(update_normalizer);
        match critic {
            Some(c) if self.cfg.ppo.privileged_actor => (c, None),
            other => (obs, other),
        }
    }

    /// [`Self::observe`]'s two blocks: the normalised policy inputs, and the critic's input
    /// where the critic is asymmetric.
    fn observe_blocks(&mut self, update_normalizer: bool) -> (Vec<f32>, Option<Vec<f32>>) {
        self.task.observations(&mut self.obs_raw);
        let n = self.task.len();
        if update_normalizer {
            self.normalizer.update(&self.obs_raw, n);
        }
        let mut obs = self.obs_raw.clone();
        self.normalizer.apply(&mut obs);
        let critic = self.privileged_normalizer.as_mut().map(|pn| {
            let mut p = Vec::new();
            self.task.privileged(&mut p);
            if update_normalizer {
                pn.update(&p, n);
            }
            pn.apply(&mut p);
            crate::privileged::with_privileged_rows(&obs, &p, n)
        });
        (obs, critic)
    }

    /// Collect one rollout. Returns the wall time spent.
    pub fn collect(&mut self) -> loco_sim::SimResult<f64> {
        let t0 = Instant::now();
        let n = self.task.len();
        self.rollout.clear();
        self.tracking_error_sums = [0.0; 2];
        let std: Vec<f32> = self.ppo.ac.log_std.iter().map(|l| l.exp()).collect();
        for step in 0..self.cfg.steps_per_env {
            let (obs, critic_obs) = self.observe_rollout_step(step);
            let acted = self.ppo.act(&obs, critic_obs.as_deref(), n, &mut self.rng);
            if let Some(anchor) = &self.anchor {
                self.rollout.anchor_mean.extend(anchor.actions(&self.obs_raw, n));
            }
            if let Some(c) = &critic_obs {
                self.rollout.critic_obs.extend_from_slice(c);
            }
            let res = match self.handovers.as_mut() {
                None => self.task.step(&acted.actions)?,
                Some(h) => {
                    // The rollout keeps the learner's sample; the env runs the driver's action
                    // where a driver serves (crate::handover).
                    let classes: Vec<loco_sim::TerrainClass> = (0..n).map(|i| self.task.venv.env(i).class_ahead(h.lookahead_m())).collect();
                    let mut executed = acted.actions.clone();
                    let drive = h.drive(&classes, &self.obs_raw, &mut executed);
                    self.rollout.acted.extend_from_slice(&drive.learner);
                    let res = self.task.step_truncating(&executed, &drive.truncate)?;
                    for (i, done) in res.dones.iter().enumerate() {
                        if *done {
                            h.episode_ended(i);
                        }
                    }
                    res
                }
            };
            // Time-outs are not failures: they bootstrap with the value.
            self.push_rewards(&res, &acted.values);
            self.rollout.obs.extend_from_slice(&obs);
            self.rollout.actions.extend_from_slice(&acted.actions);
            self.rollout.log_prob.extend_from_slice(&acted.log_prob);
            self.rollout.values.extend_from_slice(&acted.values);
            self.rollout.mean.extend_from_slice(&acted.mean);
            for _ in 0..n {
                self.rollout.std.extend_from_slice(&std);
            }
            self.recent.extend(res.ended);
        }
        self.samples += (n * self.cfg.steps_per_env) as u64;
        Ok(t0.elapsed().as_secs_f64())
    }

    /// One distillation rollout (`crate::distill`): the teacher of the class under each base
    /// labels every step; the teacher drives a random share of the envs, the student's mean
    /// action the rest. The rollout keeps what the critic's fit needs (inputs, rewards, dones,
    /// values); the labelled rows go to the dataset. Returns the wall time spent and the
    /// student's mean squared error against the labels.
    fn collect_distillation(&mut self) -> loco_sim::SimResult<(f64, f64, f64)> {
        let t0 = Instant::now();
        let n = self.task.len();
        let d = self.cfg.distill.clone().expect("a distillation iteration has a [distill] config");
        let share = d.teacher_share(self.iteration);
        let teacher_drives: Vec<bool> = (0..n).map(|_| self.rng.random::<f64>() < share).collect();
        self.rollout.clear();
        self.tracking_error_sums = [0.0; 2];
        let (mut rows, mut labels) =
            (Vec::with_capacity(n * self.cfg.steps_per_env * OBS_DIM), Vec::with_capacity(n * self.cfg.steps_per_env * NUM_JOINTS));
        let mut squared_error = 0.0f64;
        let mut by_class = [(0.0f64, 0usize); loco_sim::TerrainClass::COUNT];
        for step in 0..self.cfg.steps_per_env {
            let (obs, critic_obs) = self.observe_rollout_step(step);
            let classes: Vec<loco_sim::TerrainClass> =
                self.task.venv.states().map(|s| d.label_class(s.terrain_class, s.base_pos[0], s.base_pos[1])).collect();
            let teachers = self.teachers.as_ref().expect("Trainer::load_teachers before the first distillation iteration");
            // A privileged teacher labels from the ground around the feet as well.
            let privileged_raw = teachers.any_privileged().then(|| {
                let mut p = Vec::new();
                self.task.privileged(&mut p);
                p
            });
            let label = teachers.actions(&self.obs_raw, privileged_raw.as_deref(), &classes).map_err(loco_sim::SimError::InvalidAction)?;
            let student = self.ppo.act_mean(&obs);
            let values = self.ppo.values(critic_obs.as_deref().unwrap_or(&obs));
            for (i, c) in classes.iter().enumerate() {
                let r = i * NUM_JOINTS..(i + 1) * NUM_JOINTS;
                let e: f64 = student[r.clone()].iter().zip(&label[r]).map(|(a, b)| ((a - b) as f64).powi(2)).sum();
                squared_error += e;
                by_class[c.id() as usize].0 += e;
                by_class[c.id() as usize].1 += NUM_JOINTS;
            }
            let mut actions = student;
            for (i, drives) in teacher_drives.iter().enumerate() {
                if *drives {
                    actions[i * NUM_JOINTS..(i + 1) * NUM_JOINTS].copy_from_slice(&label[i * NUM_JOINTS..(i + 1) * NUM_JOINTS]);
                }
            }
            if let Some(c) = &critic_obs {
                self.rollout.critic_obs.extend_from_slice(c);
            }
            let res = self.task.step(&actions)?;
            self.push_rewards(&res, &values);
            self.rollout.obs.extend_from_slice(&obs);
            self.rollout.values.extend_from_slice(&values);
            rows.extend_from_slice(&self.obs_raw);
            labels.extend_from_slice(&label);
            self.recent.extend(res.ended);
        }
        self.dataset.push(rows, labels);
        self.samples += (n * self.cfg.steps_per_env) as u64;
        let mse = squared_error / (n * self.cfg.steps_per_env * NUM_JOINTS) as f64;
        self.student_error_by_class = by_class.map(|(e, k)| if k > 0 { e / k as f64 } else { 0.0 });
        Ok((t0.elapsed().as_secs_f64(), share, mse))
    }

    /// The distillation update: the actor on minibatches of the dataset (imitation), the
    /// critic on the rollout's GAE returns (PPO's value target, plain squared error). Returns
    /// the mean imitation loss, the mean value loss and the wall time.
    fn update_distillation(&mut self) -> (f64, f64, f64) {
        let t0 = Instant::now();
        let d = self.cfg.distill.clone().expect("a distillation iteration has a [distill] config");
        let lr = d.learning_rate as f32;
        let max_norm = self.cfg.ppo.max_grad_norm;
        let mut imitation = 0.0;
        for _ in 0..d.minibatches {
            let (x, y) = self.dataset.draw(d.minibatch_rows, &self.normalizer, &mut self.rng);
            imitation += regression_step(&mut self.ppo.ac.actor, &mut self.ppo.adam_actor, &x, &y, d.minibatch_rows, lr, max_norm);
        }
        let (obs, critic_obs) = self.observe(false);
        let last_values = self.ppo.values(critic_obs.as_deref().unwrap_or(&obs));
        let ro = &self.rollout;
        let (_, returns) = crate::ppo::compute_gae(
            &ro.rewards,
            &ro.dones,
            &ro.values,
            &last_values,
            ro.envs,
            self.cfg.ppo.gamma as f32,
            self.cfg.ppo.lambda as f32,
        );
        let inputs = ro.critic_inputs();
        let (cd, n) = (self.ppo.ac.critic_dim(), ro.len());
        let mb = n / self.cfg.ppo.minibatches.max(1);
        let mut value = 0.0;
        let mut passes = 0;
        for _ in 0..self.cfg.ppo.epochs {
            let mut perm: Vec<usize> = (0..n).collect();
            for i in (1..n).rev() {
                perm.swap(i, self.rng.random_range(0..=i));
            }
            for chunk in perm.chunks(mb.max(1)).take(self.cfg.ppo.minibatches) {
                let mut x = Vec::with_capacity(chunk.len() * cd);
                let mut y = Vec::with_capacity(chunk.len());
                for &i in chunk {
                    x.extend_from_slice(&inputs[i * cd..(i + 1) * cd]);
                    y.push(returns[i]);
                }
                value += regression_step(&mut self.ppo.ac.critic, &mut self.ppo.adam_critic, &x, &y, chunk.len(), lr, max_norm);
                passes += 1;
            }
        }
        (imitation / d.minibatches as f64, value / passes.max(1) as f64, t0.elapsed().as_secs_f64())
    }

    /// The observations of rollout step `step` ([`Self::observe`], normalisers updated), with
    /// the step's bookkeeping: its tracking errors added to the rollout's sums, and on the
    /// last step the raw rows kept for the export check.
    fn observe_rollout_step(&mut self, step: usize) -> (Vec<f32>, Option<Vec<f32>>) {
        let observed = self.observe(true);
        if step + 1 == self.cfg.steps_per_env {
            let rows = OBS_SAMPLE_ROWS.min(self.task.len());
            self.obs_sample = self.obs_raw[..rows * OBS_DIM].to_vec();
        }
        let patches = self.task.patch_classes();
        self.own_ground_steps += self.task.venv.states().zip(&patches).filter(|(s, c)| s.terrain_class == **c).count();
        for input in self.obs_raw.chunks_exact(OBS_DIM) {
            let [vx, wz] = loco_policy::obs::tracking_errors(input);
            self.tracking_error_sums[0] += vx as f64;
            self.tracking_error_sums[1] += wz as f64;
        }
        observed
    }

    /// The step's rewards (time-outs bootstrapped with the value, as rsl_rl) and dones.
    fn push_rewards(&mut self, res: &crate::task::StepResult, values: &[f32]) {
        let gamma = self.cfg.ppo.gamma as f32;
        for (i, &value) in values.iter().enumerate() {
            let bootstrap = if res.timeouts[i] { gamma * value } else { 0.0 };
            self.rollout.rewards.push(res.rewards[i] + bootstrap);
            self.rollout.dones.push(res.dones[i]);
        }
    }

    /// One PPO update on the collected rollout. Returns stats and wall time.
    pub fn update(&mut self) -> (UpdateStats, f64) {
        let t0 = Instant::now();
        let (obs, critic_obs) = self.observe(false);
        let last_values = self.ppo.values(critic_obs.as_deref().unwrap_or(&obs));
        let (obs_mirror, critic_mirror) = if self.ppo.cfg.mirror_augmentation {
            // The rollout's rows were normalised as the normalisers stood at each step; they
            // move little within one rollout, so today's maps mirror them all.
            let act = loco_policy::symmetry::action_mirror();
            let (offset, divisor) = self.normalizer.affine();
            let om = loco_policy::symmetry::observation_mirror();
            let obs_mirror = NormalizedMirror::new((&om.source, &om.sign), (&act.source, &act.sign), &offset, &divisor);
            let critic_mirror = self.privileged_normalizer.as_ref().map(|pn| {
                let (po, pd) = pn.affine();
                let cm = critic_input_mirror();
                let (offset, divisor) = ([offset.clone(), po].concat(), [divisor.clone(), pd].concat());
                NormalizedMirror::new((&cm.source, &cm.sign), (&act.source, &act.sign), &offset, &divisor)
            });
            if self.cfg.ppo.privileged_actor {
                // The actor's input is the critic's: one mirror for both.
                (critic_mirror, None)
            } else {
                (Some(obs_mirror), critic_mirror)
            }
        } else {
            (None, None)
        };
        let mirrors = obs_mirror.as_ref().map(|obs| Mirrors { obs, critic: critic_mirror.as_ref() });
        let stats = self.ppo.update(&self.rollout, &last_values, mirrors.as_ref(), &mut self.rng);
        (stats, t0.elapsed().as_secs_f64())
    }

    /// One full iteration; returns its log row.
    pub fn iterate(&mut self) -> loco_sim::SimResult<IterationLog> {
        let (collect_s, st, update_s, distilled) = if self.distilling() {
            let (collect_s, share, student_error) = self.collect_distillation()?;
            let (imitation, value, update_s) = self.update_distillation();
            let st = UpdateStats {
                value,
                learning_rate: self.ppo.learning_rate,
                lr_min_seen: self.ppo.learning_rate,
                lr_max_seen: self.ppo.learning_rate,
                mean_std: self.ppo.ac.log_std.iter().map(|l| l.exp() as f64).sum::<f64>() / NUM_JOINTS as f64,
                ..Default::default()
            };
            (collect_s, st, update_s, [share, imitation, student_error])
        } else {
            let collect_s = self.collect()?;
            let (st, update_s) = self.update();
            (collect_s, st, update_s, [0.0; 3])
        };
        self.iteration += 1;
        self.wall_clock_s += collect_s + update_s;
        let eps = std::mem::take(&mut self.recent);
        self.last_terms = term_means(&eps, self.term_names.len());
        let ne = eps.len().max(1) as f64;
        let b = self.task.curriculum.bounds();
        let n = self.rollout.len() as f64;
        Ok(IterationLog {
            iteration: self.iteration,
            samples: self.samples,
            wall_s: self.wall_clock_s,
            collect_s,
            update_s,
            samples_per_s: n / (collect_s + update_s),
            mean_return: eps.iter().map(|e| e.ret).sum::<f64>() / ne,
            mean_episode_s: eps.iter().map(|e| e.length as f64).sum::<f64>() / ne * loco_sim::spec::POLICY_DT as f64,
            fall_rate: eps.iter().filter(|e| e.fell).count() as f64 / ne,
            episodes: eps.len(),
            mean_step_reward: self.rollout.rewards.iter().map(|&r| r as f64).sum::<f64>() / n,
            learning_rate: st.learning_rate,
            lr_min: st.lr_min_seen,
            lr_max: st.lr_max_seen,
            kl: st.kl,
            surrogate: st.surrogate,
            value_loss: st.value,
            entropy: st.entropy,
            clip_fraction: st.clip_fraction,
            mirror_kl: st.mirror_kl,
            mirror_clip_fraction: st.mirror_clip_fraction,
            mirror_error: st.mirror_error,
            mirror_loss: st.mirror_loss,
            grad_norm: st.grad_norm,
            action_std: st.mean_std,
            unlocked_cells: self.task.curriculum.unlocked_count(),
            vx_min: b.vx[0],
            vx_max: b.vx[1],
            wz_min: b.wz[0],
            wz_max: b.wz[1],
            mean_difficulty: self.task.difficulty.mean_difficulty(&self.task.patch_classes()),
            full_difficulty_share: self.task.difficulty.share_at_top(&self.task.patch_classes()),
            vx_error: self.tracking_error_sums[0] / n,
            wz_error: self.tracking_error_sums[1] / n,
            teacher_share: distilled[0],
            imitation_loss: distilled[1],
            student_error: distilled[2],
            student_error_by_class: if distilled[1] > 0.0 { self.student_error_by_class } else { Default::default() },
            handover_share: self.rollout.acted.iter().filter(|a| !**a).count() as f64 / n,
            anchor_loss: st.anchor_loss,
            own_ground_share: std::mem::take(&mut self.own_ground_steps) as f64 / n,
        })
    }
}

/// The actor's input width: the policy inputs, and the privileged row for a privileged
/// teacher.
pub fn actor_dim(ppo: &PpoConfig) -> usize {
    OBS_DIM + if ppo.privileged_actor { PRIVILEGED_DIM } else { 0 }
}

/// The critic's input width: the policy inputs, and the privileged row if it has one.
pub fn critic_dim(ppo: &PpoConfig) -> usize {
    OBS_DIM + if ppo.privileged_critic { PRIVILEGED_DIM } else { 0 }
}

/// Per-term mean episode sums of the finished episodes.
fn term_means(eps: &[EpisodeEnd], n: usize) -> Vec<f64> {
    let mut m = vec![0.0; n];
    for e in eps {
        for (a, b) in m.iter_mut().zip(&e.term_sums) {
            *a += b;
        }
    }
    m.iter_mut().for_each(|v| *v /= eps.len().max(1) as f64);
    m
}

/// The CSV log: `train_log.csv`, one row per iteration, appended on resume.
pub struct CsvLog {
    file: std::fs::File,
}

impl CsvLog {
    pub fn open(path: &Path, term_names: &[String], resume_at: Option<u64>) -> std::io::Result<Self> {
        let header = Self::header(term_names);
        if let Some(iter) = resume_at {
            if path.exists() {
                // Keep rows up to the checkpoint's iteration: rows logged after it
                // (lost work) would otherwise appear twice. A log written by an older
                // build with other columns is rewritten under this header, column by
                // name (columns it lacks stay empty).
                let text = std::fs::read_to_string(path)?;
                let old_names: Vec<&str> = text.lines().next().unwrap_or("").split(',').collect();
                let new_names: Vec<&str> = header.split(',').collect();
                let map: Vec<Option<usize>> = new_names.iter().map(|n| old_names.iter().position(|o| o == n)).collect();
                let mut kept: Vec<String> = vec![header.clone()];
                for line in text.lines().skip(1) {
                    let fields: Vec<&str> = line.split(',').collect();
                    let it: Option<u64> = fields.first().and_then(|v| v.parse().ok());
                    if it.is_some_and(|i| i <= iter) {
                        if old_names == new_names {
                            kept.push(line.to_string());
                        } else {
                            let row: Vec<&str> = map.iter().map(|k| k.and_then(|k| fields.get(k).copied()).unwrap_or("")).collect();
                            kept.push(row.join(","));
                        }
                    }
                }
                std::fs::write(path, kept.join("\n") + "\n")?;
                let file = std::fs::OpenOptions::new().append(true).open(path)?;
                return Ok(Self { file });
            }
        }
        let mut file = std::fs::File::create(path)?;
        writeln!(file, "{header}")?;
        Ok(Self { file })
    }

    fn header(term_names: &[String]) -> String {
        let base = "iteration,samples,wall_s,collect_s,update_s,samples_per_s,mean_return,mean_episode_s,fall_rate,episodes,\
                    mean_step_reward,learning_rate,lr_min,lr_max,kl,surrogate,value_loss,entropy,clip_fraction,grad_norm,\
                    action_std,unlocked_cells,vx_min,vx_max,wz_min,wz_max,mean_difficulty,full_difficulty_share,vx_error,wz_error,\
                    teacher_share,imitation_loss,student_error,student_error_flat,student_error_flat_oil,student_error_waves,\
                    student_error_stepping_stones,student_error_boxes,mirror_kl,mirror_clip_fraction,mirror_error,mirror_loss,handover_share,anchor_loss,own_ground_share";
        let terms: Vec<String> = term_names.iter().map(|t| format!("rew_{t}")).collect();
        format!("{base},{}", terms.join(","))
    }

    pub fn write(&mut self, l: &IterationLog, terms: &[f64]) -> std::io::Result<()> {
        let t: Vec<String> = terms.iter().map(|v| format!("{v:.5}")).collect();
        writeln!(
            self.file,
            "{},{},{:.2},{:.3},{:.3},{:.1},{:.4},{:.3},{:.4},{},{:.5},{:.3e},{:.3e},{:.3e},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{:.4},{},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.3},{:.5},{:.5},{},{:.5},{:.4},{:.4},{:.5},{:.4},{:.5},{:.4},{}",
            l.iteration,
            l.samples,
            l.wall_s,
            l.collect_s,
            l.update_s,
            l.samples_per_s,
            l.mean_return,
            l.mean_episode_s,
            l.fall_rate,
            l.episodes,
            l.mean_step_reward,
            l.learning_rate,
            l.lr_min,
            l.lr_max,
            l.kl,
            l.surrogate,
            l.value_loss,
            l.entropy,
            l.clip_fraction,
            l.grad_norm,
            l.action_std,
            l.unlocked_cells,
            l.vx_min,
            l.vx_max,
            l.wz_min,
            l.wz_max,
            l.mean_difficulty,
            l.full_difficulty_share,
            l.vx_error,
            l.wz_error,
            l.teacher_share,
            l.imitation_loss,
            l.student_error,
            l.student_error_by_class.map(|e| format!("{e:.5}")).join(","),
            l.mirror_kl,
            l.mirror_clip_fraction,
            l.mirror_error,
            l.mirror_loss,
            l.handover_share,
            l.anchor_loss,
            l.own_ground_share,
            t.join(",")
        )?;
        self.file.flush()
    }
}

/// Files a run writes into its output directory.
pub struct RunFiles {
    pub dir: PathBuf,
}

impl RunFiles {
    pub fn checkpoint(&self) -> PathBuf {
        self.dir.join("checkpoint.bin")
    }
    pub fn log(&self) -> PathBuf {
        self.dir.join("train_log.csv")
    }
    pub fn return_plot(&self) -> PathBuf {
        self.dir.join("return.png")
    }
    pub fn curriculum_plot(&self) -> PathBuf {
        self.dir.join("curriculum.png")
    }
}
