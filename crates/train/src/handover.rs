//! Handover episodes (`[handover]` of a recipe): in a specialist's crossing episodes
//! (`[task.crossings]`, an episode that starts on a stripe of another class), the stripe is
//! walked by that class's own policy, a frozen *driver*, and the specialist in training
//! takes over when the selector would hand over to it: once the class under the base (or a
//! look-ahead point, `lookahead_m`) has been the specialist's for the selector's dwell
//! ([`loco_policy::selector::DEFAULT_DWELL_S`]).
//!
//! Why: on the track a specialist takes over from its neighbour, in the state that
//! neighbour's gait leaves it in (feet placed as the waves policy places them, its last
//! actions in the history). Plain crossings have the specialist walk the stripe itself, so
//! it learns to leave the stripe its own way and never meets the neighbour's. The
//! symmetric lineage's library fails at the handover from the waves to the box grid (98 of
//! its 181 failures within 0.5 m of that boundary, docs/training.md).
//!
//! The rows a driver acted on are not the learner's actions: they keep the learner's own
//! sampled action and log-probability (so the update's ratio and KL statistics stay what
//! they are) and are flagged in [`crate::ppo::Rollout::acted`], which gives them no
//! advantage, so the policy gradient never learns from the driver's choices. The critic
//! fits their returns like any row: what follows them is the learner's.

use std::collections::BTreeMap;
use std::path::PathBuf;

use loco_sim::spec::POLICY_DT;
use loco_sim::TerrainClass;
use serde::{Deserialize, Serialize};

use crate::distill::Teachers;

/// `[handover]` of a recipe.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandoverConfig {
    /// The policy that walks a stripe of each class, by class name: a `loco-train`
    /// checkpoint (relative to the repository root), the one the selector would run there.
    /// A stripe of a class without a driver is walked by the learner (a plain crossing).
    pub drivers: BTreeMap<String, PathBuf>,
    /// A driver that has walked for this long without a break ends the episode as a
    /// time-out (s): the command held the robot on the stripe (a turn in place, a walk
    /// along it), the learner never takes over, and the rows would be physics spent on
    /// nothing it learns from.
    #[serde(default = "default_max_drive_s")]
    pub max_drive_s: f64,
    /// The selector's rule the handover follows: the class this far ahead of the base along
    /// its heading, m (`loco-eval track --lookahead`; 0, the default: under the base, the
    /// paper's rule). A policy trained for one rule is evaluated with it.
    #[serde(default)]
    pub lookahead_m: f32,
    /// An episode a driver started ends as a time-out once the learner has walked this long
    /// after taking over (s; None, the default: it runs its full length). The handover is
    /// what these episodes are for: a 20 s episode holds one, so ending them early puts
    /// several times as many into the same samples.
    #[serde(default)]
    pub learner_s: Option<f64>,
}

fn default_max_drive_s() -> f64 {
    4.0
}

impl HandoverConfig {
    /// Errors naming what is wrong: handovers need a specialist run (one class) whose
    /// crossings can draw a stripe of some driver's class, and no driver for the run's own.
    pub fn validate(&self, terrain: Option<TerrainClass>, crossings: &loco_sim::Crossings) -> Result<(), String> {
        let own =
            terrain.ok_or("[handover] needs a specialist run (terrain = one class): a generalist has no neighbour to take over from")?;
        if crossings.share <= 0.0 {
            return Err("[handover] needs crossing episodes: set [task.crossings] share > 0 (stripes of the drivers' classes)".into());
        }
        for name in self.drivers.keys() {
            let class = TerrainClass::from_name(name).ok_or_else(|| {
                format!("[handover.drivers]: unknown terrain class '{name}' (known: flat, flat_oil, waves, stepping_stones, boxes)")
            })?;
            if class == own {
                return Err(format!("[handover.drivers]: '{name}' is the run's own class; the run's policy walks its own ground"));
            }
            if crossings.from[class.id() as usize] <= 0.0 {
                return Err(format!("[handover.drivers]: '{name}' never drives: [task.crossings] from gives its stripes weight 0"));
            }
        }
        if self.drivers.is_empty() {
            return Err("[handover.drivers]: name at least one driver (class = checkpoint)".into());
        }
        if !(self.lookahead_m.is_finite() && self.lookahead_m.abs() <= 2.0) {
            return Err(format!("[handover] lookahead_m must be within [-2, 2] m, got {}", self.lookahead_m));
        }
        if let Some(l) = self.learner_s.filter(|l| !(l.is_finite() && *l > 0.0)) {
            return Err(format!("[handover] learner_s must be a duration > 0 s, got {l}"));
        }
        if !(self.max_drive_s.is_finite() && self.max_drive_s > 0.0) {
            return Err(format!("[handover] max_drive_s must be a duration > 0 s, got {}", self.max_drive_s));
        }
        Ok(())
    }
}

/// One env's selection, as `loco_policy::Selector` makes it from the class under the base:
/// the first class of an episode at once, a new one after it held for the dwell.
#[derive(Clone, Copy, Debug, Default)]
struct EnvSelection {
    active: Option<TerrainClass>,
    /// A class other than the active one and the consecutive steps it has been reported.
    candidate: Option<(TerrainClass, u32)>,
}

impl EnvSelection {
    fn update(&mut self, class: TerrainClass, dwell_steps: u32) -> TerrainClass {
        match self.active {
            None => self.active = Some(class),
            Some(a) if a == class => self.candidate = None,
            Some(_) => {
                let held = match self.candidate {
                    Some((c, k)) if c == class => k + 1,
                    _ => 1,
                };
                // The selector switches once `t - since >= dwell`: `since` is the first of the
                // `held` steps, so `held - 1` steps of dwell.
                if held > dwell_steps {
                    self.active = Some(class);
                    self.candidate = None;
                } else {
                    self.candidate = Some((class, held));
                }
            }
        }
        self.active.expect("set above")
    }
}

/// The drivers and every env's selection.
pub struct Handovers {
    drivers: Teachers,
    dwell_steps: u32,
    max_drive_steps: u32,
    lookahead_m: f32,
    envs: Vec<EnvSelection>,
    /// Per env, the steps its driver has acted without a break.
    driven: Vec<u32>,
    /// [`HandoverConfig::learner_s`] in steps.
    learner_steps: Option<u32>,
    /// Per env, the steps the learner has acted since it took over from a driver in this
    /// episode (None: no driver has acted in it yet).
    since_handover: Vec<Option<u32>>,
}

/// Who acted in each env this step, and which episodes to end ([`Handovers::drive`]).
pub struct Drive {
    /// Whether the learner's action stands (false: a driver's replaced it).
    pub learner: Vec<bool>,
    /// Envs to end as a time-out: a driver has acted for `max_drive_s` without a break, or
    /// the learner has walked `learner_s` since it took over.
    pub truncate: Vec<bool>,
}

impl Handovers {
    /// Durations are rounded to whole policy steps. The selection follows the class under
    /// the base ([`Self::with_lookahead`] for another rule).
    pub fn new(drivers: Teachers, envs: usize, dwell_s: f64, max_drive_s: f64) -> Self {
        let steps = |s: f64| (s / POLICY_DT as f64).round() as u32;
        Self {
            drivers,
            dwell_steps: steps(dwell_s),
            max_drive_steps: steps(max_drive_s).max(1),
            lookahead_m: 0.0,
            envs: vec![EnvSelection::default(); envs],
            driven: vec![0; envs],
            learner_steps: None,
            since_handover: vec![None; envs],
        }
    }

    /// Load the drivers of `cfg`.
    pub fn load(cfg: &HandoverConfig, envs: usize) -> Result<Self, String> {
        let drivers = Teachers::load_named(&cfg.drivers, "[handover.drivers]")?;
        if drivers.any_privileged() {
            return Err("[handover.drivers]: a driver stands in for a blind specialist of the track; a privileged teacher (`[ppo] privileged_actor`) cannot be one".into());
        }
        Ok(Self::new(drivers, envs, loco_policy::selector::DEFAULT_DWELL_S, cfg.max_drive_s)
            .with_lookahead(cfg.lookahead_m)
            .with_learner_s(cfg.learner_s))
    }

    /// End a driver's episode `learner_s` after the learner took over (None: never).
    pub fn with_learner_s(self, learner_s: Option<f64>) -> Self {
        Self { learner_steps: learner_s.map(|s| ((s / POLICY_DT as f64).round() as u32).max(1)), ..self }
    }

    /// Select by the class `lookahead_m` ahead of the base along its heading.
    pub fn with_lookahead(self, lookahead_m: f32) -> Self {
        Self { lookahead_m, ..self }
    }

    /// Where the class that selects is read: this far ahead of the base, m.
    pub fn lookahead_m(&self) -> f32 {
        self.lookahead_m
    }

    /// One step: `classes[i]` is env i's class by the selector's rule (under the base, or
    /// [`Self::lookahead_m`] ahead). Overwrites the actions of the envs a driver serves this
    /// step with the driver's mean action on `raw_obs` (the raw observation rows); says who
    /// acted and which episodes to end.
    pub fn drive(&mut self, classes: &[TerrainClass], raw_obs: &[f32], actions: &mut [f32]) -> Drive {
        assert_eq!(classes.len(), self.envs.len(), "one class per env");
        let selected: Vec<TerrainClass> = self.envs.iter_mut().zip(classes).map(|(e, &c)| e.update(c, self.dwell_steps)).collect();
        let mut learner = vec![true; classes.len()];
        for class in TerrainClass::ALL {
            let Some(driver) = self.drivers.get(class) else { continue };
            let rows: Vec<usize> = (0..selected.len()).filter(|&i| selected[i] == class).collect();
            if rows.is_empty() {
                continue;
            }
            driver.act_on_rows(raw_obs, None, &rows, actions);
            for &i in &rows {
                learner[i] = false;
            }
        }
        for ((d, since), &l) in self.driven.iter_mut().zip(self.since_handover.iter_mut()).zip(&learner) {
            *d = if l { 0 } else { *d + 1 };
            // Counting from the first learner step after a driver's.
            *since = match (*since, l) {
                (_, false) => Some(0),
                (Some(k), true) => Some(k + 1),
                (None, true) => None,
            };
        }
        let done_after = |since: &Option<u32>| matches!((since, self.learner_steps), (Some(k), Some(n)) if *k >= n);
        let truncate =
            self.driven.iter().zip(&self.since_handover).map(|(&d, since)| d >= self.max_drive_steps || done_after(since)).collect();
        Drive { learner, truncate }
    }

    /// Env `i`'s episode ended: its next episode selects afresh.
    pub fn episode_ended(&mut self, i: usize) {
        self.envs[i] = EnvSelection::default();
        self.driven[i] = 0;
        self.since_handover[i] = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loco_policy::OBS_DIM;
    use loco_sim::spec::NUM_JOINTS;
    use loco_sim::TerrainClass::{Boxes, Waves};

    #[test]
    fn an_env_switches_as_the_selector_does() {
        // The selector's own trace at 50 Hz with its dwell: the first class at once, a new
        // one once reported for dwell_s (here 3 steps: since = the first, t - since >= 0.06).
        let manifest = loco_policy::Manifest::load(&loco_sim::repo_root().join("policies/manifest.toml")).expect("shipped manifest");
        let dwell_s = 3.0 * POLICY_DT as f64;
        let manifest_name = |c: TerrainClass| manifest.specialist_for(c).unwrap().name.clone();
        // Handover episodes switch between specialists: the selection without its table.
        let mut selector = loco_policy::selector::Selector::new(manifest.specialists_only(), dwell_s).unwrap();
        let mut env = EnvSelection::default();
        let trace = [Waves, Waves, Boxes, Boxes, Waves, Boxes, Boxes, Boxes, Boxes, Boxes, Waves, Boxes];
        for (k, &c) in trace.iter().enumerate() {
            selector.update(c, k as f64 * POLICY_DT as f64);
            let want = selector.current().unwrap().policy_name.clone();
            assert_eq!(manifest_name(env.update(c, 3)), want, "step {k} ({c:?})");
        }
    }

    #[test]
    fn a_driven_episode_ends_learner_s_after_the_handover_and_a_plain_one_never() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let actor = crate::nn::Mlp::<f32>::new(&[OBS_DIM, 4, NUM_JOINTS], 1.0, &mut rng);
        let driver = crate::distill::Teacher {
            normalizer: crate::normalizer::Normalizer::new(OBS_DIM),
            privileged_normalizer: None,
            actor,
            source: "w".into(),
        };
        let drivers = Teachers::from_parts(vec![(Waves, driver)]);
        // Dwell 0 (a new class selects at once), learner_s 2 steps, no drive cap to speak of.
        let mut h = Handovers::new(drivers, 2, 0.0, 100.0).with_learner_s(Some(2.0 * POLICY_DT as f64));
        let obs = vec![0.0f32; 2 * OBS_DIM];
        let mut actions = vec![0.0f32; 2 * NUM_JOINTS];
        // Env 0 starts on the stripe and walks onto boxes at step 2; env 1 is on boxes throughout.
        let trace = [(Waves, false), (Waves, false), (Boxes, false), (Boxes, true), (Boxes, false)];
        for (k, &(c0, want_truncate)) in trace.iter().enumerate() {
            let d = h.drive(&[c0, Boxes], &obs, &mut actions);
            assert_eq!(d.learner, [c0 == Boxes, true], "step {k}");
            assert_eq!(d.truncate, [want_truncate, false], "step {k}");
            if d.truncate[0] {
                h.episode_ended(0);
            }
        }
    }

    #[test]
    fn validation_names_what_is_wrong() {
        let cfg = HandoverConfig {
            drivers: BTreeMap::from([("waves".to_string(), "w.bin".into())]),
            max_drive_s: 4.0,
            lookahead_m: 0.0,
            learner_s: None,
        };
        let crossings = loco_sim::Crossings { share: 0.5, ..Default::default() };
        assert!(cfg.validate(Some(Boxes), &crossings).is_ok());
        assert!(cfg.validate(None, &crossings).unwrap_err().contains("specialist run"));
        assert!(cfg.validate(Some(Boxes), &loco_sim::Crossings::default()).unwrap_err().contains("share > 0"));
        assert!(cfg.validate(Some(Waves), &crossings).unwrap_err().contains("own class"));
        let no_waves = loco_sim::Crossings { from: [1.0, 1.0, 0.0, 0.0, 0.0], ..crossings.clone() };
        assert!(cfg.validate(Some(Boxes), &no_waves).unwrap_err().contains("never drives"));
        let typo = HandoverConfig { drivers: BTreeMap::from([("wave".to_string(), "w.bin".into())]), ..cfg.clone() };
        assert!(typo.validate(Some(Boxes), &crossings).unwrap_err().contains("unknown terrain class 'wave'"));
        let forever = HandoverConfig { max_drive_s: f64::INFINITY, ..cfg };
        assert!(forever.clone().validate(Some(Boxes), &crossings).unwrap_err().contains("max_drive_s"));
        let far = HandoverConfig { lookahead_m: 5.0, max_drive_s: 4.0, ..forever };
        assert!(far.clone().validate(Some(Boxes), &crossings).unwrap_err().contains("lookahead_m"));
        let never = HandoverConfig { lookahead_m: 0.0, learner_s: Some(0.0), ..far };
        assert!(never.validate(Some(Boxes), &crossings).unwrap_err().contains("learner_s"));
    }
}
