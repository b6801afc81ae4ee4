//! Training recipes: `policies/<name>/train.toml` holds every setting of a run that
//! differs from the defaults (Isaac Lab style: a variant states only what it changes),
//! so that `loco-train train --config policies/<name>/train.toml` reproduces the run.
//!
//! ```toml
//! terrain = "waves"                          # a class, or "all" for the generalist
//! init_from = "policies/flat/checkpoint.bin" # fine-tune (relative to the repo root)
//! iterations = 1500
//! [task]                                     # TaskConfig fields that differ
//! episode_s = 20.0
//! [task.ranges.waves_amplitude]
//! max = 0.12
//! [ppo]                                      # PpoConfig fields that differ
//! entropy_coef = 0.003
//! [reward_terms.track_ang_vel_z]             # a row of the reward table: weight, parameters
//! weight = 1.0
//! [[phase]]                                  # settings of the iterations before 2125 only
//! until_iteration = 2125
//! [phase.task.env.solver]
//! implicit_coriolis = true
//! [distill]                                  # DAgger from teachers first (crate::distill)
//! iterations = 300
//! teachers = { waves = "policies/waves/checkpoint.bin" }
//! [handover]                                 # neighbours walk the crossings' stripes (crate::handover)
//! drivers = { waves = "policies/waves/checkpoint.bin" }
//! ```
//! Unknown keys, at any depth, are errors naming the key and what is known there.
//!
//! A `[[phase]]` records a change of settings in the middle of a run (the physics default
//! changed under a run in progress): its overrides apply, on top of `[task]` and `[ppo]`,
//! to the iterations before `until_iteration`. At that iteration the trainer goes on with
//! the new settings exactly as a resume from a checkpoint taken there would, so the recipe
//! still reproduces the run.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::ppo::PpoConfig;
use crate::rewards::RewardTable;
use crate::task::TaskConfig;

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// Run name (default: the terrain, or `generalist` for all).
    pub name: Option<String>,
    /// Terrain class or `all`.
    pub terrain: String,
    /// Checkpoint to fine-tune from, relative to the repository root.
    pub init_from: Option<PathBuf>,
    pub envs: Option<usize>,
    pub steps: Option<usize>,
    pub iterations: Option<u64>,
    pub seed: Option<u64>,
    /// Reward table: `paper`, `as_written` or `paper_foot_clearance` (`RewardTable::by_name`).
    pub rewards: Option<String>,
    pub checkpoint_every: Option<u64>,
    /// Overrides of [`TaskConfig`] fields.
    #[serde(default)]
    pub task: toml::Table,
    /// Overrides of [`PpoConfig`] fields.
    #[serde(default)]
    pub ppo: toml::Table,
    /// `[reward_terms.<name>]`: rows of the reward table changed, by term name: its `weight`
    /// and its function's parameters (`sigma2`, ...). The row keeps its name and function.
    #[serde(default)]
    pub reward_terms: toml::Table,
    /// `[[phase]]`: overrides for the iterations before a given one.
    #[serde(default)]
    pub phase: Vec<Phase>,
    /// `[distill]`: distil teacher policies for the run's first iterations
    /// ([`crate::distill::DistillConfig`]).
    pub distill: Option<crate::distill::DistillConfig>,
    /// `[handover]`: frozen neighbours walk the crossings' stripes
    /// ([`crate::handover::HandoverConfig`]).
    pub handover: Option<crate::handover::HandoverConfig>,
}

/// Settings that held for the first iterations of a run only.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    /// The overrides apply while fewer than this many iterations are done.
    pub until_iteration: u64,
    #[serde(default)]
    pub task: toml::Table,
    #[serde(default)]
    pub ppo: toml::Table,
}

impl Recipe {
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("recipe {}: {e}", path.display()))?;
        toml::from_str(&text).map_err(|e| format!("recipe {}: {e}", path.display()))
    }

    /// The reward table `base` with the recipe's `[reward_terms]` rows changed. A term the
    /// table does not have, a setting its row does not have, or a change of its function is
    /// an error naming it.
    pub fn reward_table(&self, base: RewardTable) -> Result<RewardTable, String> {
        let mut table = base;
        let names = table.names();
        for (name, over) in &self.reward_terms {
            let at = format!("reward_terms.{name}");
            let over = over.as_table().ok_or(format!("[{at}] must be a table of the row's settings (weight = ..., sigma2 = ...)"))?;
            if let Some(key) = ["name", "fn"].into_iter().find(|k| over.contains_key(*k)) {
                return Err(format!(
                    "[{at}] cannot change the row's '{key}': a row keeps its function; another function is another table (RewardTable::by_name)"
                ));
            }
            let Some(row) = table.terms.iter_mut().find(|t| t.name == *name) else {
                return Err(format!("[{at}]: the reward table has no term '{name}' (terms: {})", names.join(", ")));
            };
            *row = overridden(&*row, over, &at)?;
        }
        Ok(table)
    }

    /// `task` with the recipe's `[task]` overrides and those of every phase that holds
    /// when `iteration` iterations are done (the settings the next iteration runs with).
    pub fn task_config_at(&self, task: &TaskConfig, iteration: u64) -> Result<TaskConfig, String> {
        self.config_at(task, iteration, "task", &self.task, |p| &p.task)
    }

    /// `ppo` with the recipe's `[ppo]` overrides and those of the phases holding at
    /// `iteration` (see [`Self::task_config_at`]).
    pub fn ppo_config_at(&self, ppo: &PpoConfig, iteration: u64) -> Result<PpoConfig, String> {
        self.config_at(ppo, iteration, "ppo", &self.ppo, |p| &p.ppo).map(PpoConfig::canonical)
    }

    fn config_at<T: Serialize + for<'de> Deserialize<'de>>(
        &self,
        base: &T,
        iteration: u64,
        table: &str,
        own: &toml::Table,
        of_phase: impl Fn(&Phase) -> &toml::Table,
    ) -> Result<T, String> {
        let mut config = overridden(base, own, table)?;
        for (k, p) in self.phase.iter().enumerate() {
            if iteration < p.until_iteration {
                config = overridden(&config, of_phase(p), &format!("phase[{k}].{table}"))?;
            }
        }
        Ok(config)
    }

    /// Whether a phase ends when `iteration` iterations are done.
    pub fn phase_ends_at(&self, iteration: u64) -> bool {
        self.phase.iter().any(|p| p.until_iteration == iteration)
    }
}

/// The training ranges ([`loco_sim::TerrainRanges::default`]) with the overrides of a TOML
/// file whose keys are the ranges' fields, as a recipe's `[task.ranges]` names them:
/// `[box_max_height]` / `min = 0.06` / `max = 0.16` (`loco-train estimator --ranges FILE`).
pub fn ranges_from_file(path: &Path) -> Result<loco_sim::TerrainRanges, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("ranges {}: {e}", path.display()))?;
    let over: toml::Table = toml::from_str(&text).map_err(|e| format!("ranges {}: {e}", path.display()))?;
    overridden(&loco_sim::TerrainRanges::default(), &over, "ranges").map_err(|e| format!("{}: {e}", path.display()))
}

/// `base` with the values of `over` written into it, key by key (tables recursively).
/// A setting that is `None` in `base` has no TOML value to overwrite, so the key set comes
/// from its JSON form too (where it is `null`): optional settings can be given, unknown
/// ones are still refused.
fn overridden<T: Serialize + for<'de> Deserialize<'de>>(base: &T, over: &toml::Table, at: &str) -> Result<T, String> {
    let mut value = toml::Table::try_from(base).map_err(|e| format!("[{at}]: {e}"))?;
    let keys = serde_json::to_value(base).unwrap_or(serde_json::Value::Null);
    merge(&mut value, over, &keys, at)?;
    value.try_into().map_err(|e: toml::de::Error| format!("[{at}]: {e}"))
}

fn merge(into: &mut toml::Table, over: &toml::Table, keys: &serde_json::Value, at: &str) -> Result<(), String> {
    for (key, v) in over {
        let path = format!("{at}.{key}");
        let optional = keys.get(key).is_some_and(serde_json::Value::is_null);
        if !into.contains_key(key) && optional {
            into.insert(key.clone(), v.clone());
            continue;
        }
        let Some(slot) = into.get_mut(key) else {
            let mut known: Vec<&str> = into.keys().map(String::as_str).collect();
            if let Some(all) = keys.as_object() {
                known.extend(all.iter().filter(|(_, v)| v.is_null()).map(|(k, _)| k.as_str()));
                known.sort();
            }
            return Err(format!("unknown setting '{path}' (known here: {})", known.join(", ")));
        };
        match (slot, v) {
            (toml::Value::Table(t), toml::Value::Table(o)) => merge(t, o, keys.get(key).unwrap_or(&serde_json::Value::Null), &path)?,
            (slot, v) => *slot = v.clone(),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rewards::RewardFn;

    fn parse(s: &str) -> Recipe {
        toml::from_str(s).unwrap()
    }

    #[test]
    fn a_ranges_file_overrides_only_what_it_names_and_refuses_unknown_keys() {
        let dir = std::env::temp_dir().join(format!("loco_ranges_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("ranges.toml");
        std::fs::write(&file, "[box_max_height]\nmin = 0.06\nmax = 0.16\n").unwrap();
        let r = ranges_from_file(&file).unwrap();
        let base = loco_sim::TerrainRanges::default();
        assert_eq!((r.box_max_height.min, r.box_max_height.max), (0.06, 0.16));
        assert_eq!(loco_sim::TerrainRanges { box_max_height: base.box_max_height, ..r }, base);
        std::fs::write(&file, "[box_height]\nmin = 0.06\n").unwrap();
        let e = ranges_from_file(&file).unwrap_err();
        assert!(e.contains("ranges.box_height") && e.contains("box_max_height"), "{e}");
    }

    #[test]
    fn overrides_change_only_what_they_name() {
        let r =
            parse("terrain = 'waves'\n[task]\nepisode_s = 12.5\n[task.ranges.waves_amplitude]\nmax = 0.1\n[ppo]\nentropy_coef = 0.003\n");
        let base = TaskConfig::new(64, None, RewardTable::paper());
        let task = r.task_config_at(&base, 0).unwrap();
        assert_eq!(task.episode_s, 12.5);
        assert_eq!(task.ranges.waves_amplitude.max, 0.1);
        assert_eq!(task.ranges.waves_amplitude.min, base.ranges.waves_amplitude.min);
        assert_eq!(task.patch_size, base.patch_size);
        let ppo = r.ppo_config_at(&PpoConfig::default(), 0).unwrap();
        assert_eq!(ppo.entropy_coef, 0.003);
        assert_eq!(PpoConfig { entropy_coef: PpoConfig::default().entropy_coef, ..ppo }, PpoConfig::default());
    }

    /// A setting that defaults to none (`[ppo] anchor_checkpoint`) can be given; a misspelt
    /// one is still refused, and the error lists the optional ones too.
    #[test]
    fn optional_settings_can_be_given_and_misspelt_ones_are_refused() {
        let r = parse("terrain = 'boxes'\n[ppo]\nanchor_checkpoint = 'a/checkpoint.bin'\nanchor_coef = 0.5\n");
        let ppo = r.ppo_config_at(&PpoConfig::default(), 0).unwrap();
        assert_eq!(ppo.anchor_checkpoint.as_deref(), Some(Path::new("a/checkpoint.bin")));
        assert_eq!(ppo.anchor_coef, 0.5);
        let e = parse("terrain = 'boxes'\n[ppo]\nanchor_checkpont = 'a.bin'\n").ppo_config_at(&PpoConfig::default(), 0).unwrap_err();
        assert!(e.contains("ppo.anchor_checkpont") && e.contains("anchor_checkpoint"), "{e}");
    }

    #[test]
    fn unknown_and_mistyped_settings_are_errors_naming_them() {
        let base = TaskConfig::new(64, None, RewardTable::paper());
        let e = parse("terrain = 'waves'\n[task]\nepisode_sec = 12.5\n").task_config_at(&base, 0).unwrap_err();
        assert!(e.contains("task.episode_sec") && e.contains("episode_s"), "{e}");
        let e = parse("terrain = 'waves'\n[task.ranges]\nwaves_amp = 1\n").task_config_at(&base, 0).unwrap_err();
        assert!(e.contains("task.ranges.waves_amp"), "{e}");
        let e = parse("terrain = 'waves'\n[ppo]\nclip = 'wide'\n").ppo_config_at(&PpoConfig::default(), 0).unwrap_err();
        assert!(e.contains("ppo"), "{e}");
        let e = toml::from_str::<Recipe>("terrain = 'waves'\nenvz = 3\n").unwrap_err().to_string();
        assert!(e.contains("envz"), "{e}");
    }

    #[test]
    fn reward_terms_change_only_the_rows_they_name_and_refuse_unknown_ones() {
        let r = parse("terrain = 'flat_oil'\n[reward_terms.track_ang_vel_z]\nweight = 1.0\nsigma2 = 0.5\n");
        let table = r.reward_table(RewardTable::paper()).unwrap();
        let yaw = table.terms.iter().find(|t| t.name == "track_ang_vel_z").unwrap();
        assert_eq!((yaw.weight, &yaw.func), (1.0, &RewardFn::TrackAngVelZ { sigma2: 0.5 }));
        let others = |t: &RewardTable| t.terms.iter().filter(|t| t.name != "track_ang_vel_z").cloned().collect::<Vec<_>>();
        assert_eq!(others(&table), others(&RewardTable::paper()));
        assert_eq!(parse("terrain = 'flat'\n").reward_table(RewardTable::paper()).unwrap(), RewardTable::paper());
        let e = parse("terrain = 'flat'\n[reward_terms.track_yaw]\nweight = 1.0\n").reward_table(RewardTable::paper()).unwrap_err();
        assert!(e.contains("track_yaw") && e.contains("track_ang_vel_z"), "{e}");
        let e = parse("terrain = 'flat'\n[reward_terms.track_ang_vel_z]\nsigma = 1.0\n").reward_table(RewardTable::paper()).unwrap_err();
        assert!(e.contains("reward_terms.track_ang_vel_z.sigma") && e.contains("sigma2"), "{e}");
        let e = parse("terrain = 'flat'\n[reward_terms.torques]\nfn = 'joint_acc'\n").reward_table(RewardTable::paper()).unwrap_err();
        assert!(e.contains("'fn'"), "{e}");
        let e = parse("terrain = 'flat'\n[reward_terms]\ntorques = 2.0\n").reward_table(RewardTable::paper()).unwrap_err();
        assert!(e.contains("reward_terms.torques"), "{e}");
    }

    #[test]
    fn a_phase_holds_before_its_iteration_only() {
        let r = parse(
            "terrain = 'flat'\n[task]\nepisode_s = 12.5\n[[phase]]\nuntil_iteration = 10\n[phase.task.env.solver]\nimplicit_coriolis = true\n[phase.ppo]\nentropy_coef = 0.01\n",
        );
        let base = TaskConfig::new(64, None, RewardTable::paper());
        for (it, implicit, entropy) in [
            (0, true, 0.01),
            (9, true, 0.01),
            (10, false, PpoConfig::default().entropy_coef),
            (11, false, PpoConfig::default().entropy_coef),
        ] {
            let task = r.task_config_at(&base, it).unwrap();
            assert_eq!(task.env.solver.implicit_coriolis, implicit, "iteration {it}");
            assert_eq!(task.episode_s, 12.5, "the recipe's own overrides hold throughout");
            assert_eq!(r.ppo_config_at(&PpoConfig::default(), it).unwrap().entropy_coef, entropy);
        }
        assert!(r.phase_ends_at(10) && !r.phase_ends_at(9));
        let e = parse("terrain = 'flat'\n[[phase]]\nuntil_iteration = 3\n[phase.task]\nepisode_sec = 1\n")
            .task_config_at(&base, 0)
            .unwrap_err();
        assert!(e.contains("phase[0].task.episode_sec"), "{e}");
        let e = toml::from_str::<Recipe>("terrain = 'flat'\n[[phase]]\nuntil = 3\n").unwrap_err().to_string();
        assert!(e.contains("until"), "{e}");
    }
}
