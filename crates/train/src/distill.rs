//! Distillation of the terrain specialists into one policy: DAgger (Ross et al., 2011) with
//! the shipped specialists as teachers, as Barkour (Caluwaerts et al., 2023) distils its
//! specialists into one generalist. Not in the paper, which trains its generalist with PPO
//! alone; recipes opt in with a `[distill]` table.
//!
//! Each iteration of a distillation run:
//! 1. collect a rollout where, in every env, the **teacher of the class under the base**
//!    (the privileged z the selector uses) labels every step with its mean action, and
//!    either the teacher (a share [`DistillConfig::teacher_share`] of the envs, falling
//!    from 1 to 0) or the student (the run's own actor, its mean action) drives;
//! 2. add the rollout's (observation, teacher action) rows to a dataset of the newest
//!    [`DistillConfig::dataset_rollouts`] rollouts (DAgger's aggregation, bounded);
//! 3. fit the actor to the teacher actions (mean squared error over the 12 actions, Adam),
//!    and the critic to the rollout's returns (GAE, as PPO's value target), so that a PPO
//!    phase after the distillation starts from a critic that knows the student's values.
//!
//! The student sees only the paper's 509 proprioceptive inputs: it is blind, and learns
//! from the history what each teacher would do. After `iterations` the run goes on as PPO
//! (the run's `iterations` beyond the distillation's), from the distilled actor.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use loco_policy::{command_of, OBS_DIM};
use loco_sim::spec::NUM_JOINTS;
use loco_sim::TerrainClass;
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::checkpoint::Checkpoint;
use crate::nn::{Adam, Mlp};
use crate::normalizer::Normalizer;
use crate::privileged::PRIVILEGED_DIM;

/// `[distill]` of a recipe: the teachers and the schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistillConfig {
    /// The teacher of each terrain class, by class name: a `loco-train` checkpoint
    /// (relative to the repository root), e.g. `waves = "policies/waves/checkpoint.bin"`.
    pub teachers: BTreeMap<String, PathBuf>,
    /// The run's first `iterations` distil; the rest (up to the run's `iterations`) are PPO.
    pub iterations: u64,
    /// Over the first `teacher_iterations`, the share of envs the teacher drives falls
    /// linearly from 1 to 0 (DAgger's beta); from there on the student drives everywhere.
    #[serde(default = "default_teacher_iterations")]
    pub teacher_iterations: u64,
    /// Rollouts kept in the dataset, the newest (12,288 rows, 25 MB of observations, each at
    /// the default batch).
    #[serde(default = "default_dataset_rollouts")]
    pub dataset_rollouts: usize,
    /// Minibatches drawn from the dataset per iteration, each of `minibatch_rows` rows.
    #[serde(default = "default_minibatches")]
    pub minibatches: usize,
    #[serde(default = "default_minibatch_rows")]
    pub minibatch_rows: usize,
    /// Adam's learning rate for the actor's imitation loss and the critic's value loss.
    #[serde(default = "default_learning_rate")]
    pub learning_rate: f64,
    /// The teacher that labels while the base is over the level spawn pad of a waves,
    /// stepping-stones or boxes patch (`loco_sim::Terrain::SPAWN_PAD`; flat ground there
    /// whatever the patch's class). None: the patch's own teacher, which asks the blind
    /// student for five different starts from the same standing observations; their mean
    /// falls (`loco-train play` at 2 m/s, docs/training.md "Distilling the specialists").
    /// Oil pads keep oil's teacher: the pad has the patch's friction.
    #[serde(default)]
    pub spawn_pad_teacher: Option<String>,
    /// `[distill.forward_teacher]`: a teacher for the track's regime of commands (forward
    /// at vx in `vx`, |wz| <= `wz_max`), which labels those rows instead of their class's
    /// teacher. None: every row gets its class's teacher.
    #[serde(default)]
    pub forward_teacher: Option<ForwardTeacher>,
}

/// `[distill.forward_teacher]`: the teacher of the rows whose command is forward walking as
/// the track drives it (the region of `[task.forward_commands]`), whatever the class. Why: a
/// policy that walks the track well and one that turns well are merged into one student, each
/// teaching the commands it is good at (docs/training.md "Two teachers by command"). The
/// region is read from each row's own command (its policy input), so the label is a function
/// of what the student sees.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForwardTeacher {
    /// A `loco-train` checkpoint (relative to the repository root).
    pub checkpoint: PathBuf,
    /// Forward speeds [min, max] in m/s of the region.
    pub vx: [f32; 2],
    /// The largest |yaw rate| in rad/s of the region.
    pub wz_max: f32,
}

impl ForwardTeacher {
    /// Whether a command (vx, wz) lies in the region.
    pub fn covers(&self, vx: f32, wz: f32) -> bool {
        (self.vx[0]..=self.vx[1]).contains(&vx) && wz.abs() <= self.wz_max
    }

    fn validate(&self) -> Result<(), String> {
        let [lo, hi] = self.vx;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(format!("[distill.forward_teacher] vx = {:?}: must be [min, max] with min <= max", self.vx));
        }
        if !(self.wz_max.is_finite() && self.wz_max >= 0.0) {
            return Err(format!("[distill.forward_teacher] wz_max = {}: must be a number >= 0", self.wz_max));
        }
        Ok(())
    }
}

fn default_teacher_iterations() -> u64 {
    20
}
fn default_dataset_rollouts() -> usize {
    8
}
fn default_minibatches() -> usize {
    16
}
fn default_minibatch_rows() -> usize {
    4096
}
fn default_learning_rate() -> f64 {
    5e-4
}

impl DistillConfig {
    /// Errors naming the setting at fault. `terrain` is the run's (None: every class, so
    /// every class needs a teacher).
    pub fn validate(&self, terrain: Option<TerrainClass>) -> Result<(), String> {
        for name in self.teachers.keys() {
            if TerrainClass::from_name(name).is_none() {
                return Err(format!(
                    "[distill.teachers]: unknown terrain class '{name}' (known: flat, flat_oil, waves, stepping_stones, boxes)"
                ));
            }
        }
        let needed: Vec<TerrainClass> = terrain.map_or(TerrainClass::ALL.to_vec(), |c| vec![c]);
        let missing: Vec<&str> = needed.iter().filter(|c| !self.teachers.contains_key(c.name())).map(|c| c.name()).collect();
        if !missing.is_empty() {
            return Err(format!(
                "[distill.teachers]: no teacher for {} (the run trains on {}); name a checkpoint for each",
                missing.join(", "),
                terrain.map_or("every class", |c| c.name())
            ));
        }
        if let Some(p) = &self.spawn_pad_teacher {
            if !self.teachers.contains_key(p) {
                return Err(format!("[distill] spawn_pad_teacher = '{p}': not one of [distill.teachers]"));
            }
        }
        if let Some(f) = &self.forward_teacher {
            f.validate()?;
        }
        if self.iterations == 0 {
            return Err("[distill] iterations = 0: distil for at least one iteration, or drop [distill]".into());
        }
        if self.dataset_rollouts == 0 || self.minibatches == 0 || self.minibatch_rows == 0 {
            return Err("[distill] dataset_rollouts, minibatches and minibatch_rows must be at least 1".into());
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("[distill] learning_rate = {}: must be a positive number", self.learning_rate));
        }
        Ok(())
    }

    /// The class whose teacher labels a robot at base position (x, y) on a patch of `class`
    /// (see [`Self::spawn_pad_teacher`]).
    pub fn label_class(&self, class: TerrainClass, x: f32, y: f32) -> TerrainClass {
        let geometric = matches!(class, TerrainClass::Waves | TerrainClass::SteppingStones | TerrainClass::Boxes);
        match self.spawn_pad_teacher.as_deref().and_then(TerrainClass::from_name) {
            Some(pad) if geometric && loco_sim::Terrain::on_spawn_pad(x, y) => pad,
            _ => class,
        }
    }

    /// The share of envs the teacher drives when `iteration` iterations are done.
    pub fn teacher_share(&self, iteration: u64) -> f64 {
        if self.teacher_iterations == 0 {
            return 0.0;
        }
        (1.0 - iteration as f64 / self.teacher_iterations as f64).clamp(0.0, 1.0)
    }
}

/// One teacher: a specialist's actor and the normaliser it was trained with. A blind
/// policy reads the 509 policy inputs; a privileged teacher (`[ppo] privileged_actor`) reads
/// them and then the privileged row (`crate::privileged`), each block through its own
/// normaliser.
#[derive(Clone, Debug)]
pub struct Teacher {
    pub normalizer: Normalizer,
    /// A privileged teacher's normaliser of the privileged rows; None: a blind policy.
    pub privileged_normalizer: Option<Normalizer>,
    pub actor: Mlp<f32>,
    /// The checkpoint it came from (for messages).
    pub source: String,
}

impl Teacher {
    /// The actor and normaliser of a `loco-train` checkpoint (a path relative to the
    /// repository root, or absolute), checked against the policy contract (509 inputs, or
    /// 509 and the privileged row for a privileged teacher); errors start with `what`, the
    /// setting that named it.
    pub fn load(path: &Path, what: &str) -> Result<Self, String> {
        let full = if path.is_absolute() { path.to_path_buf() } else { loco_sim::repo_root().join(path) };
        let ck = Checkpoint::load(&full).map_err(|e| format!("{what}: {e}"))?;
        let dims = &ck.ppo.ac.actor.dims;
        let privileged = ck.header.config.ppo.privileged_actor;
        let inputs = OBS_DIM + if privileged { PRIVILEGED_DIM } else { 0 };
        if dims.first() != Some(&inputs) || dims.last() != Some(&NUM_JOINTS) {
            return Err(format!(
                "{what}: {} maps {:?} inputs to {:?} actions, the contract is {inputs} -> {NUM_JOINTS}",
                full.display(),
                dims.first(),
                dims.last()
            ));
        }
        let privileged_normalizer = if privileged {
            Some(
                ck.header
                    .privileged_normalizer
                    .ok_or_else(|| format!("{what}: {} is a privileged teacher without the privileged rows' normaliser", full.display()))?,
            )
        } else {
            None
        };
        Ok(Teacher { normalizer: ck.header.normalizer, privileged_normalizer, actor: ck.ppo.ac.actor, source: full.display().to_string() })
    }

    /// [`Self::load`], refusing a privileged teacher: for the policies that stand in for what
    /// runs on the robot (an anchor, a handover driver), which sense no ground.
    pub fn load_blind(path: &Path, what: &str) -> Result<Self, String> {
        let t = Self::load(path, what)?;
        if t.is_privileged() {
            return Err(format!(
                "{what}: {} is a privileged teacher (`[ppo] privileged_actor`: it reads the ground around its feet); name a blind policy here",
                t.source
            ));
        }
        Ok(t)
    }

    /// Whether it reads the privileged row too.
    pub fn is_privileged(&self) -> bool {
        self.privileged_normalizer.is_some()
    }

    /// Mean actions for `n` raw (unnormalised) observation rows of a blind policy.
    pub fn actions(&self, raw: &[f32], n: usize) -> Vec<f32> {
        assert!(!self.is_privileged(), "{}: a privileged teacher needs the privileged rows (Teacher::actions_with)", self.source);
        self.actions_with(raw, None, n)
    }

    /// Mean actions for `n` raw observation rows and, for a privileged teacher, their raw
    /// privileged rows (`privileged`, [n, PRIVILEGED_DIM]; ignored by a blind policy).
    pub fn actions_with(&self, raw: &[f32], privileged: Option<&[f32]>, n: usize) -> Vec<f32> {
        let mut x = raw.to_vec();
        self.normalizer.apply(&mut x);
        let x = match &self.privileged_normalizer {
            None => x,
            Some(pn) => {
                let mut p = privileged.expect("a privileged teacher's actions need the privileged rows").to_vec();
                pn.apply(&mut p);
                crate::privileged::with_privileged_rows(&x, &p, n)
            }
        };
        let width = self.actor.dims[0];
        let a: Vec<f32> = x.par_chunks(128 * width).flat_map_iter(|c| self.actor.predict(c, c.len() / width)).collect();
        debug_assert_eq!(a.len(), n * NUM_JOINTS);
        a
    }

    /// Its mean actions for rows `rows` of the raw observations `raw` (and of the raw
    /// privileged rows, for a privileged teacher), written to the same rows of `out`
    /// ([N, 12]); the other rows are left as they are.
    pub fn act_on_rows(&self, raw: &[f32], privileged: Option<&[f32]>, rows: &[usize], out: &mut [f32]) {
        let mut x = Vec::with_capacity(rows.len() * OBS_DIM);
        for &i in rows {
            x.extend_from_slice(&raw[i * OBS_DIM..(i + 1) * OBS_DIM]);
        }
        let p = privileged.filter(|_| self.is_privileged()).map(|p| {
            let mut v = Vec::with_capacity(rows.len() * PRIVILEGED_DIM);
            for &i in rows {
                v.extend_from_slice(&p[i * PRIVILEGED_DIM..(i + 1) * PRIVILEGED_DIM]);
            }
            v
        });
        let a = self.actions_with(&x, p.as_deref(), rows.len());
        for (k, &i) in rows.iter().enumerate() {
            out[i * NUM_JOINTS..(i + 1) * NUM_JOINTS].copy_from_slice(&a[k * NUM_JOINTS..(k + 1) * NUM_JOINTS]);
        }
    }
}

/// The teachers, by class id, and the optional teacher of the forward commands
/// ([`ForwardTeacher`]), which takes precedence over the class's on the rows it covers.
#[derive(Clone, Debug)]
pub struct Teachers {
    by_class: Vec<Option<Teacher>>,
    forward: Option<(ForwardTeacher, Teacher)>,
}

impl Teachers {
    /// Load every teacher of `cfg` (paths relative to the repository root).
    pub fn load(cfg: &DistillConfig) -> Result<Self, String> {
        let mut t = Self::load_named(&cfg.teachers, "[distill.teachers]")?;
        if let Some(f) = &cfg.forward_teacher {
            t.forward = Some((f.clone(), Teacher::load(&f.checkpoint, "[distill.forward_teacher] checkpoint")?));
        }
        Ok(t)
    }

    /// These teachers with `teacher` labelling the commands of `region` (tests).
    pub fn with_forward_teacher(mut self, region: ForwardTeacher, teacher: Teacher) -> Self {
        self.forward = Some((region, teacher));
        self
    }

    /// Load a policy per class from `loco-train` checkpoints named by class name (paths
    /// relative to the repository root); errors start with `table`, the recipe table that
    /// named them.
    pub fn load_named(checkpoints: &BTreeMap<String, PathBuf>, table: &str) -> Result<Self, String> {
        let mut by_class: Vec<Option<Teacher>> = vec![None; TerrainClass::COUNT];
        for (name, path) in checkpoints {
            let class = TerrainClass::from_name(name).ok_or_else(|| format!("{table}: unknown terrain class '{name}'"))?;
            by_class[class.id() as usize] = Some(Teacher::load(path, &format!("{table} {name}"))?);
        }
        Ok(Self { by_class, forward: None })
    }

    /// The policy of `class`, if one was loaded.
    pub fn get(&self, class: TerrainClass) -> Option<&Teacher> {
        self.by_class[class.id() as usize].as_ref()
    }

    /// Teachers from memory (tests).
    pub fn from_parts(parts: Vec<(TerrainClass, Teacher)>) -> Self {
        let mut by_class: Vec<Option<Teacher>> = vec![None; TerrainClass::COUNT];
        for (c, t) in parts {
            by_class[c.id() as usize] = Some(t);
        }
        Self { by_class, forward: None }
    }

    /// Whether any teacher is privileged (its labels then need the privileged rows).
    pub fn any_privileged(&self) -> bool {
        self.by_class.iter().flatten().chain(self.forward.as_ref().map(|(_, t)| t)).any(Teacher::is_privileged)
    }

    /// Whether raw observation row `i` is the forward teacher's (its command in the region).
    fn is_forward_row(&self, raw: &[f32], i: usize) -> bool {
        let command = command_of(&raw[i * OBS_DIM..(i + 1) * OBS_DIM]);
        self.forward.as_ref().is_some_and(|(region, _)| region.covers(command.vx, command.wz))
    }

    /// Each row's teacher action: the forward teacher's on the rows whose command it covers,
    /// the teacher of `classes[i]` on the other raw rows i (each on raw privileged row i too,
    /// for a privileged teacher). A class without a teacher (a config that skipped
    /// [`DistillConfig::validate`]), or a privileged teacher without the privileged rows, is
    /// an error naming it.
    pub fn actions(&self, raw: &[f32], privileged: Option<&[f32]>, classes: &[TerrainClass]) -> Result<Vec<f32>, String> {
        let n = classes.len();
        assert_eq!(raw.len(), n * OBS_DIM, "one raw observation row per class");
        let mut out = vec![0.0f32; n * NUM_JOINTS];
        let forward: Vec<bool> = (0..n).map(|i| self.is_forward_row(raw, i)).collect();
        if let Some((_, teacher)) = &self.forward {
            let rows: Vec<usize> = (0..n).filter(|&i| forward[i]).collect();
            if !rows.is_empty() {
                if teacher.is_privileged() && privileged.is_none() {
                    return Err(format!("the forward teacher ({}) is privileged and no privileged rows were given", teacher.source));
                }
                teacher.act_on_rows(raw, privileged, &rows, &mut out);
            }
        }
        for class in TerrainClass::ALL {
            let rows: Vec<usize> = (0..n).filter(|&i| classes[i] == class && !forward[i]).collect();
            if rows.is_empty() {
                continue;
            }
            let teacher = self.by_class[class.id() as usize]
                .as_ref()
                .ok_or_else(|| format!("no teacher for class {} (add it to [distill.teachers])", class.name()))?;
            if teacher.is_privileged() && privileged.is_none() {
                return Err(format!(
                    "the teacher of {} ({}) is privileged and no privileged rows were given",
                    class.name(),
                    teacher.source
                ));
            }
            teacher.act_on_rows(raw, privileged, &rows, &mut out);
        }
        Ok(out)
    }
}

/// DAgger's aggregated dataset, bounded to the newest rollouts: raw observations (normalised
/// when drawn, with the student's normaliser as it stands) and the teachers' actions.
#[derive(Clone, Debug, Default)]
pub struct Dataset {
    rollouts: VecDeque<(Vec<f32>, Vec<f32>)>,
    capacity: usize,
}

impl Dataset {
    pub fn new(capacity: usize) -> Self {
        Self { rollouts: VecDeque::new(), capacity }
    }

    pub fn push(&mut self, raw_obs: Vec<f32>, teacher_actions: Vec<f32>) {
        assert_eq!(raw_obs.len() / OBS_DIM, teacher_actions.len() / NUM_JOINTS, "one teacher action per observation row");
        self.rollouts.push_back((raw_obs, teacher_actions));
        while self.rollouts.len() > self.capacity {
            self.rollouts.pop_front();
        }
    }

    pub fn rows(&self) -> usize {
        self.rollouts.iter().map(|(_, a)| a.len() / NUM_JOINTS).sum()
    }

    /// `rows` rows drawn uniformly with replacement: (normalised observations, targets).
    pub fn draw(&self, rows: usize, normalizer: &Normalizer, rng: &mut impl Rng) -> (Vec<f32>, Vec<f32>) {
        let total = self.rows();
        assert!(total > 0, "draw from an empty dataset");
        let (mut obs, mut act) = (Vec::with_capacity(rows * OBS_DIM), Vec::with_capacity(rows * NUM_JOINTS));
        for _ in 0..rows {
            let mut k = rng.random_range(0..total);
            for (o, a) in &self.rollouts {
                let len = a.len() / NUM_JOINTS;
                if k < len {
                    obs.extend_from_slice(&o[k * OBS_DIM..(k + 1) * OBS_DIM]);
                    act.extend_from_slice(&a[k * NUM_JOINTS..(k + 1) * NUM_JOINTS]);
                    break;
                }
                k -= len;
            }
        }
        normalizer.apply(&mut obs);
        (obs, act)
    }
}

/// Mean squared error between an MLP's outputs on `n` rows of `x` and `target`, averaged
/// over rows and outputs, with its gradient w.r.t. the MLP's parameters.
pub fn regression_loss(net: &Mlp<f32>, x: &[f32], target: &[f32], n: usize) -> (f64, Vec<f32>) {
    let (y, cache) = net.forward(x, n);
    assert_eq!(y.len(), target.len(), "one target per output");
    let scale = 2.0 / y.len() as f32;
    let mut loss = 0.0f64;
    let d: Vec<f32> = y
        .iter()
        .zip(target)
        .map(|(&p, &t)| {
            loss += ((p - t) as f64).powi(2);
            scale * (p - t)
        })
        .collect();
    let mut grad = vec![0.0f32; net.params.len()];
    net.backward(&cache, &d, &mut grad);
    (loss / y.len() as f64, grad)
}

/// One clipped Adam step on `net` for the loss of [`regression_loss`]; returns the loss.
pub fn regression_step(net: &mut Mlp<f32>, adam: &mut Adam, x: &[f32], target: &[f32], n: usize, lr: f32, max_grad_norm: f64) -> f64 {
    let (loss, mut grad) = regression_loss(net, x, target, n);
    let norm = grad.iter().map(|g| (*g as f64).powi(2)).sum::<f64>().sqrt();
    if norm > max_grad_norm {
        let s = (max_grad_norm / (norm + 1e-6)) as f32;
        grad.iter_mut().for_each(|g| *g *= s);
    }
    adam.step(&mut net.params, &grad, lr);
    loss
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn config() -> DistillConfig {
        let teachers = TerrainClass::ALL
            .iter()
            .map(|c| (c.name().to_string(), PathBuf::from(format!("policies/{}/checkpoint.bin", c.name()))))
            .collect();
        DistillConfig {
            teachers,
            iterations: 100,
            teacher_iterations: 20,
            dataset_rollouts: 8,
            minibatches: 16,
            minibatch_rows: 4096,
            learning_rate: 5e-4,
            spawn_pad_teacher: None,
            forward_teacher: None,
        }
    }

    #[test]
    fn validation_names_what_is_wrong() {
        let c = config();
        assert!(c.validate(None).is_ok());
        let mut no_waves = c.clone();
        no_waves.teachers.remove("waves");
        let e = no_waves.validate(None).unwrap_err();
        assert!(e.contains("no teacher for waves"), "{e}");
        // A specialist run needs only its own class's teacher.
        assert!(no_waves.validate(Some(TerrainClass::Boxes)).is_ok());
        let mut typo = c.clone();
        typo.teachers.insert("wave".into(), "x".into());
        assert!(typo.validate(None).unwrap_err().contains("unknown terrain class 'wave'"));
        let zero = DistillConfig { iterations: 0, ..c.clone() };
        assert!(zero.validate(None).unwrap_err().contains("iterations = 0"));
        let nan = DistillConfig { learning_rate: f64::NAN, ..c.clone() };
        assert!(nan.validate(None).unwrap_err().contains("learning_rate"));
        let pad = DistillConfig { spawn_pad_teacher: Some("flats".into()), ..c.clone() };
        assert!(pad.validate(None).unwrap_err().contains("spawn_pad_teacher = 'flats'"));
        let region = |vx: [f32; 2], wz_max: f32| DistillConfig {
            forward_teacher: Some(ForwardTeacher { checkpoint: "x".into(), vx, wz_max }),
            ..c.clone()
        };
        assert!(region([0.3, 2.5], 0.5).validate(None).is_ok());
        assert!(region([2.5, 0.3], 0.5).validate(None).unwrap_err().contains("forward_teacher] vx"));
        assert!(region([0.3, 2.5], -0.1).validate(None).unwrap_err().contains("wz_max"));
        assert!(region([0.3, f32::NAN], 0.5).validate(None).unwrap_err().contains("forward_teacher] vx"));
    }

    #[test]
    fn the_spawn_pad_teacher_labels_on_the_pad_of_geometric_classes_only() {
        use TerrainClass::*;
        let c = DistillConfig { spawn_pad_teacher: Some("flat".into()), ..config() };
        for class in [Waves, SteppingStones, Boxes] {
            assert_eq!(c.label_class(class, 0.3, -0.2), Flat, "{class:?} on the pad");
            assert_eq!(c.label_class(class, 0.9, 0.0), class, "{class:?} off the pad (it is 1.6 m long)");
            assert_eq!(c.label_class(class, 0.0, 0.7), class, "{class:?} off the pad (it is 1.2 m wide)");
        }
        assert_eq!(c.label_class(FlatOil, 0.0, 0.0), FlatOil, "an oil pad is oil");
        assert_eq!(config().label_class(Boxes, 0.0, 0.0), Boxes, "without the setting the patch's teacher labels");
    }

    #[test]
    fn teacher_share_falls_from_one_to_zero() {
        let c = config();
        assert_eq!(c.teacher_share(0), 1.0);
        assert!((c.teacher_share(10) - 0.5).abs() < 1e-12);
        assert_eq!(c.teacher_share(20), 0.0);
        assert_eq!(c.teacher_share(50), 0.0);
        assert_eq!(DistillConfig { teacher_iterations: 0, ..c }.teacher_share(0), 0.0);
    }

    fn constant_teacher(value: f32, rng: &mut ChaCha8Rng) -> Teacher {
        let mut m = Mlp::<f32>::new(&[OBS_DIM, 8, NUM_JOINTS], 1.0, rng);
        let w = m.params.len() - NUM_JOINTS;
        m.params[..w].iter_mut().for_each(|p| *p = 0.0);
        m.params[w..].iter_mut().for_each(|p| *p = value);
        Teacher { normalizer: Normalizer::new(OBS_DIM), privileged_normalizer: None, actor: m, source: format!("constant {value}") }
    }

    /// The forward teacher labels exactly the rows whose own command lies in its region
    /// (edges included), on every class; the rest keep their class's teacher.
    #[test]
    fn the_forward_teacher_labels_the_rows_whose_command_it_covers() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let region = ForwardTeacher { checkpoint: "unused".into(), vx: [0.3, 2.5], wz_max: 0.5 };
        let teachers = Teachers::from_parts(vec![
            (TerrainClass::Flat, constant_teacher(1.0, &mut rng)),
            (TerrainClass::Boxes, constant_teacher(-2.0, &mut rng)),
        ])
        .with_forward_teacher(region.clone(), constant_teacher(7.0, &mut rng));
        // (class, vx, wz, whose label)
        let rows = [
            (TerrainClass::Boxes, 1.5, 0.0, 7.0),
            (TerrainClass::Boxes, 1.5, 0.6, -2.0),
            (TerrainClass::Boxes, 1.5, -0.5, 7.0),
            (TerrainClass::Flat, 0.3, 0.2, 7.0),
            (TerrainClass::Flat, 0.2, 0.0, 1.0),
            (TerrainClass::Flat, -1.0, 0.0, 1.0),
            (TerrainClass::Boxes, 2.6, 0.0, -2.0),
            (TerrainClass::Boxes, 2.5, 0.0, 7.0),
        ];
        let mut raw = vec![0.05f32; rows.len() * OBS_DIM];
        for (i, &(_, vx, wz, _)) in rows.iter().enumerate() {
            raw[i * OBS_DIM + loco_policy::obs::COMMAND_OFFSET] = vx;
            raw[i * OBS_DIM + loco_policy::obs::COMMAND_OFFSET + 1] = wz;
        }
        let classes: Vec<TerrainClass> = rows.iter().map(|r| r.0).collect();
        let a = teachers.actions(&raw, None, &classes).unwrap();
        for (i, &(class, vx, wz, want)) in rows.iter().enumerate() {
            assert_eq!(region.covers(vx, wz), want == 7.0, "row {i}");
            assert!(
                a[i * NUM_JOINTS..(i + 1) * NUM_JOINTS].iter().all(|&v| v == want),
                "row {i} ({class:?}, vx {vx}, wz {wz}): {}",
                a[i * NUM_JOINTS]
            );
        }
        // A row the forward teacher covers needs no class teacher.
        let mut only = vec![0.0f32; OBS_DIM];
        only[loco_policy::obs::COMMAND_OFFSET] = 1.0;
        assert_eq!(teachers.actions(&only, None, &[TerrainClass::Waves]).unwrap()[0], 7.0);
        only[loco_policy::obs::COMMAND_OFFSET + 1] = 2.0;
        assert!(teachers.actions(&only, None, &[TerrainClass::Waves]).unwrap_err().contains("no teacher for class waves"));
    }

    /// Each row is labelled by the teacher of its own class: two teachers with constant
    /// outputs (zero weights, distinct biases) and rows of both classes interleaved.
    #[test]
    fn every_row_gets_its_own_class_teacher() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let teachers = Teachers::from_parts(vec![
            (TerrainClass::Flat, constant_teacher(1.0, &mut rng)),
            (TerrainClass::Waves, constant_teacher(-2.0, &mut rng)),
        ]);
        let classes = [TerrainClass::Waves, TerrainClass::Flat, TerrainClass::Waves, TerrainClass::Flat, TerrainClass::Flat];
        let raw: Vec<f32> = (0..classes.len() * OBS_DIM).map(|k| (k % 7) as f32 * 0.1).collect();
        let a = teachers.actions(&raw, None, &classes).unwrap();
        for (i, c) in classes.iter().enumerate() {
            let want = if *c == TerrainClass::Flat { 1.0 } else { -2.0 };
            assert!(a[i * NUM_JOINTS..(i + 1) * NUM_JOINTS].iter().all(|&v| v == want), "row {i}: {:?}", &a[i * NUM_JOINTS..]);
        }
        let e = teachers.actions(&raw[..OBS_DIM], None, &[TerrainClass::Boxes]).unwrap_err();
        assert!(e.contains("no teacher for class boxes"), "{e}");
    }

    /// The dataset keeps the newest rollouts only, and draws rows whose target is the one
    /// pushed with that observation.
    #[test]
    fn dataset_is_bounded_and_keeps_rows_with_their_targets() {
        let mut d = Dataset::new(2);
        let rollout = |tag: f32, rows: usize| {
            let obs: Vec<f32> = (0..rows).flat_map(|r| std::iter::repeat_n(tag + r as f32, OBS_DIM)).collect();
            let act: Vec<f32> = (0..rows).flat_map(|r| std::iter::repeat_n(tag + r as f32, NUM_JOINTS)).collect();
            (obs, act)
        };
        for tag in [100.0, 200.0, 300.0] {
            let (o, a) = rollout(tag, 3);
            d.push(o, a);
        }
        assert_eq!(d.rows(), 6);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        // Scale 1 + NORMALIZER_EPS: a fresh normaliser divides by sqrt(1) + eps.
        let (obs, act) = d.draw(64, &Normalizer::new(OBS_DIM), &mut rng);
        for r in 0..64 {
            let (o, a) = (obs[r * OBS_DIM] * (1.0 + crate::normalizer::NORMALIZER_EPS), act[r * NUM_JOINTS]);
            assert!(o >= 200.0, "row {r} from the dropped rollout: {o}");
            assert!((o - a).abs() < 1e-3, "row {r}: observation {o} with target {a}");
        }
    }

    /// The regression step fits a small net to a linear target: the loss falls by 10x.
    #[test]
    fn regression_steps_fit_a_target() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut net = Mlp::<f32>::new(&[4, 16, 2], 1.0, &mut rng);
        let mut adam = Adam::new(net.params.len());
        let n = 256;
        let x: Vec<f32> = (0..n * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f32> = (0..n).flat_map(|i| [x[i * 4] - 0.5 * x[i * 4 + 1], 0.3 * x[i * 4 + 2] + x[i * 4 + 3]]).collect();
        let first = regression_loss(&net, &x, &y, n).0;
        let mut last = first;
        for _ in 0..400 {
            last = regression_step(&mut net, &mut adam, &x, &y, n, 3e-3, 10.0);
        }
        assert!(last < first / 10.0, "loss {first} -> {last}");
    }
}
