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
//! ```
//! Unknown keys, at any depth, are errors naming the key and what is known there.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::ppo::PpoConfig;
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
    /// Reward table: `paper` or `as_written`.
    pub rewards: Option<String>,
    pub checkpoint_every: Option<u64>,
    /// Overrides of [`TaskConfig`] fields.
    #[serde(default)]
    pub task: toml::Table,
    /// Overrides of [`PpoConfig`] fields.
    #[serde(default)]
    pub ppo: toml::Table,
}

impl Recipe {
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("recipe {}: {e}", path.display()))?;
        toml::from_str(&text).map_err(|e| format!("recipe {}: {e}", path.display()))
    }

    /// `task` with the recipe's `[task]` overrides.
    pub fn task_config(&self, task: &TaskConfig) -> Result<TaskConfig, String> {
        overridden(task, &self.task, "task")
    }

    /// `ppo` with the recipe's `[ppo]` overrides.
    pub fn ppo_config(&self, ppo: &PpoConfig) -> Result<PpoConfig, String> {
        overridden(ppo, &self.ppo, "ppo")
    }
}

/// `base` with the values of `over` written into it, key by key (tables recursively).
fn overridden<T: Serialize + for<'de> Deserialize<'de>>(base: &T, over: &toml::Table, at: &str) -> Result<T, String> {
    let mut value = toml::Table::try_from(base).map_err(|e| format!("[{at}]: {e}"))?;
    merge(&mut value, over, at)?;
    value.try_into().map_err(|e: toml::de::Error| format!("[{at}]: {e}"))
}

fn merge(into: &mut toml::Table, over: &toml::Table, at: &str) -> Result<(), String> {
    for (key, v) in over {
        let path = format!("{at}.{key}");
        let Some(slot) = into.get_mut(key) else {
            let known: Vec<&str> = into.keys().map(String::as_str).collect();
            return Err(format!("unknown setting '{path}' (known here: {})", known.join(", ")));
        };
        match (slot, v) {
            (toml::Value::Table(t), toml::Value::Table(o)) => merge(t, o, &path)?,
            (slot, v) => *slot = v.clone(),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rewards::RewardTable;

    fn parse(s: &str) -> Recipe {
        toml::from_str(s).unwrap()
    }

    #[test]
    fn overrides_change_only_what_they_name() {
        let r =
            parse("terrain = 'waves'\n[task]\nepisode_s = 12.5\n[task.ranges.waves_amplitude]\nmax = 0.1\n[ppo]\nentropy_coef = 0.003\n");
        let base = TaskConfig::new(64, None, RewardTable::paper());
        let task = r.task_config(&base).unwrap();
        assert_eq!(task.episode_s, 12.5);
        assert_eq!(task.ranges.waves_amplitude.max, 0.1);
        assert_eq!(task.ranges.waves_amplitude.min, base.ranges.waves_amplitude.min);
        assert_eq!(task.patch_size, base.patch_size);
        let ppo = r.ppo_config(&PpoConfig::default()).unwrap();
        assert_eq!(ppo.entropy_coef, 0.003);
        assert_eq!(PpoConfig { entropy_coef: PpoConfig::default().entropy_coef, ..ppo }, PpoConfig::default());
    }

    #[test]
    fn unknown_and_mistyped_settings_are_errors_naming_them() {
        let base = TaskConfig::new(64, None, RewardTable::paper());
        let e = parse("terrain = 'waves'\n[task]\nepisode_sec = 12.5\n").task_config(&base).unwrap_err();
        assert!(e.contains("task.episode_sec") && e.contains("episode_s"), "{e}");
        let e = parse("terrain = 'waves'\n[task.ranges]\nwaves_amp = 1\n").task_config(&base).unwrap_err();
        assert!(e.contains("task.ranges.waves_amp"), "{e}");
        let e = parse("terrain = 'waves'\n[ppo]\nclip = 'wide'\n").ppo_config(&PpoConfig::default()).unwrap_err();
        assert!(e.contains("ppo"), "{e}");
        let e = toml::from_str::<Recipe>("terrain = 'waves'\nenvz = 3\n").unwrap_err().to_string();
        assert!(e.contains("envz"), "{e}");
    }
}
