//! The terrain difficulty curriculum: a level per env that decides how hard the next
//! patch of its class is (legged_gym's terrain curriculum, per class parameters
//! instead of a terrain grid). Not in the paper, whose only curriculum is the velocity
//! grid; it is off unless a recipe turns it on (`[task.difficulty] levels = N`).
//!
//! Why: on the true stepping stones (0.4-0.7 m stones, 5-20 cm gaps over a 0.5 m pit)
//! a policy fine-tuned from flat fell in 64-87% of its episodes for 12 M samples and
//! the velocity grid never left |vx| <= 0.75 m/s (docs/training.md): almost every
//! sample was a fall within the first metres, which teaches little. Starting on
//! narrow gaps and widening them as the robot copes gives it episodes it can learn from.
//!
//! Each env keeps a level per terrain class (a generalist's env meets them all); flat, with
//! nothing to scale, is always at the top.
//!
//! Level `l` of `L` is difficulty `(l + 1) / L` ([`TerrainRanges::sample_params_at`]:
//! gaps, wave amplitude, box height scale with it; level `L - 1` is the full range).
//! Envs start at a level uniform in `[0, start_levels)`. At the end of an episode:
//! - a fall moves the env down a level;
//! - a time-out whose forward progress reached `promote_progress` of the commanded
//!   distance (or any time-out, where under 1 m was commanded) moves it up (it stays
//!   at the top level once there);
//! - a time-out that got less far moves it down (legged_gym's rule: it stood still).
//!
//! Only envs at the top level feed the velocity grid (`grid_at_top_level`): the grid
//! measures what the policy tracks on its terrain, not on an easier one. The envs below
//! it walk moderate commands (`climb_command`, uniform in [-1, 1] m/s x [-1, 1] rad/s):
//! the terrain is their lesson, and standing still would promote them without it.
//!
//! [`TerrainRanges::sample_params_at`]: loco_sim::TerrainRanges::sample_params_at

use loco_sim::TerrainClass;
use rand::Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DifficultyConfig {
    /// Number of levels; 0 turns the curriculum off (every patch at full difficulty).
    pub levels: u32,
    /// New envs start at a level uniform in [0, start_levels).
    pub start_levels: u32,
    /// Share of the commanded distance (the integral of |cmd vx|) that a time-out must
    /// have walked forward to move up.
    pub promote_progress: f32,
    /// Feed the velocity grid only from envs at the top level (full difficulty). Without
    /// it the grid unlocked speeds on easy patches, the falls at those speeds pulled the
    /// levels down, and the terrain never got hard (docs/training.md, stepping_stones v3).
    #[serde(default = "grid_at_top_level_default")]
    pub grid_at_top_level: bool,
    /// With `grid_at_top_level`, envs below the top level walk commands uniform in
    /// [-vx, vx] x [-wz, wz] (m/s, rad/s) instead of the grid's: standing still on the
    /// level spawn pad would climb the levels without ever touching the terrain.
    #[serde(default = "climb_command_default")]
    pub climb_command: [f32; 2],
    /// A run fine-tuned from another (`init_from`) starts every env at the base run's
    /// levels (where the base has them, for the same env count and number of levels)
    /// instead of at [0, start_levels): a fine-tune of a run already at full difficulty
    /// would otherwise spend its first millions of samples climbing back (generalist_v3
    /// was at a mean difficulty of 0.59 after 600 iterations, its base at 0.92).
    #[serde(default)]
    pub inherit_from_base: bool,
}

fn climb_command_default() -> [f32; 2] {
    [1.0, 1.0]
}

fn grid_at_top_level_default() -> bool {
    true
}

impl Default for DifficultyConfig {
    fn default() -> Self {
        Self {
            levels: 0,
            start_levels: 3,
            promote_progress: 0.5,
            grid_at_top_level: true,
            climb_command: climb_command_default(),
            inherit_from_base: false,
        }
    }
}

impl DifficultyConfig {
    pub fn enabled(&self) -> bool {
        self.levels > 0
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.levels > 255 {
            return Err(format!("task.difficulty.levels must be at most 255, got {}", self.levels));
        }
        if self.enabled() && !(1..=self.levels).contains(&self.start_levels) {
            return Err(format!("task.difficulty.start_levels must be in [1, levels = {}], got {}", self.levels, self.start_levels));
        }
        if !self.climb_command.iter().all(|v| v.is_finite() && (0.0..=3.0).contains(v)) {
            return Err(format!("task.difficulty.climb_command must be [vx, wz] in [0, 3], got {:?}", self.climb_command));
        }
        if !(self.promote_progress.is_finite() && (0.0..=1.5).contains(&self.promote_progress)) {
            return Err(format!("task.difficulty.promote_progress must be in [0, 1.5], got {}", self.promote_progress));
        }
        Ok(())
    }
}

/// How an episode ended, as the difficulty curriculum judges it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeOutcome {
    pub fell: bool,
    /// Forward progress along the heading, signed by the command: the integral of
    /// `sign(cmd vx) * vx`, m.
    pub progress: f32,
    /// The commanded distance: the integral of `|cmd vx|`, m.
    pub commanded: f32,
}

/// The levels of all envs, one per env and terrain class (legged_gym keeps a level per
/// env in its terrain type's column; a generalist's env meets every class, and a fall on
/// stones says nothing about how hard its next waves may be). Classes with nothing to
/// scale (flat) stay at the top level.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DifficultyCurriculum {
    pub cfg: DifficultyConfig,
    /// `levels[env * TerrainClass::COUNT + class id]`; empty when off.
    pub levels: Vec<u8>,
}

const CLASSES: usize = TerrainClass::COUNT;

impl DifficultyCurriculum {
    pub fn new(cfg: DifficultyConfig, envs: usize, rng: &mut impl Rng) -> Self {
        let mut c = Self { levels: vec![], cfg };
        if c.cfg.enabled() {
            for _ in 0..envs {
                for class in TerrainClass::ALL {
                    let l = if class.scales_with_difficulty() { rng.random_range(0..c.cfg.start_levels) } else { c.cfg.levels - 1 };
                    c.levels.push(l as u8);
                }
            }
        }
        c
    }

    /// `levels` from a checkpoint where they fit this configuration and env count (one per
    /// env and class; or one per env, as runs saved them before levels were per class:
    /// every class of the env takes it); fresh levels otherwise.
    pub fn restore(cfg: DifficultyConfig, envs: usize, saved: Option<&[u8]>, rng: &mut impl Rng) -> Self {
        let fits = |l: &[u8]| l.iter().all(|&v| (v as u32) < cfg.levels);
        match saved {
            Some(l) if cfg.enabled() && l.len() == envs * CLASSES && fits(l) => Self { cfg, levels: l.to_vec() },
            Some(l) if cfg.enabled() && l.len() == envs && fits(l) => {
                let top = (cfg.levels - 1) as u8;
                let levels = l.iter().flat_map(|&v| TerrainClass::ALL.map(|c| if c.scales_with_difficulty() { v } else { top })).collect();
                Self { cfg, levels }
            }
            _ => Self::new(cfg, envs, rng),
        }
    }

    /// The level of env i on a class (None when off).
    pub fn level(&self, i: usize, class: TerrainClass) -> Option<u8> {
        self.levels.get(i * CLASSES + class.id() as usize).copied()
    }

    /// The terrain difficulty in [0, 1] of env i's next patch of a class.
    pub fn difficulty(&self, i: usize, class: TerrainClass) -> f32 {
        match self.level(i, class) {
            Some(l) => (l as f32 + 1.0) / self.cfg.levels as f32,
            None => 1.0,
        }
    }

    /// Env i's difficulty for every class (indexed by class id), what its sim env draws
    /// its next patch at ([`loco_sim::SimEnv::difficulty`]).
    pub fn difficulties(&self, i: usize) -> [f32; CLASSES] {
        TerrainClass::ALL.map(|c| self.difficulty(i, c))
    }

    /// Move env i's level on the class it just walked by how its episode ended.
    pub fn on_episode_end(&mut self, i: usize, class: TerrainClass, outcome: EpisodeOutcome) {
        if !class.scales_with_difficulty() {
            return;
        }
        let top = self.cfg.levels.saturating_sub(1) as u8;
        let cfg = &self.cfg;
        let Some(level) = self.levels.get_mut(i * CLASSES + class.id() as usize) else { return };
        // Under 1 m commanded (standing, turning on the spot) surviving is the task.
        let far_enough = outcome.commanded < 1.0 || outcome.progress >= cfg.promote_progress * outcome.commanded;
        *level = if outcome.fell || !far_enough { level.saturating_sub(1) } else { (*level + 1).min(top) };
    }

    /// Whether env i's tracking on a class may feed the velocity grid: always without the
    /// curriculum; with it, at the top level only (unless `grid_at_top_level` is off).
    pub fn feeds_velocity_grid(&self, i: usize, class: TerrainClass) -> bool {
        match self.level(i, class) {
            Some(l) if self.cfg.grid_at_top_level => l as u32 + 1 == self.cfg.levels,
            _ => true,
        }
    }

    /// The command range of env i on a class if it walks a climbing command (below the
    /// top level, with `grid_at_top_level`); None: it follows the velocity grid.
    pub fn climb_command(&self, i: usize, class: TerrainClass) -> Option<[f32; 2]> {
        (!self.feeds_velocity_grid(i, class)).then_some(self.cfg.climb_command)
    }

    /// Mean difficulty of the envs' current patches (`classes[i]`: env i's; 1 when off).
    pub fn mean_difficulty(&self, classes: &[TerrainClass]) -> f64 {
        if self.levels.is_empty() || classes.is_empty() {
            return 1.0;
        }
        classes.iter().enumerate().map(|(i, &c)| self.difficulty(i, c) as f64).sum::<f64>() / classes.len() as f64
    }

    /// Share of the envs' current patches at the top level, full difficulty (1 when off).
    pub fn share_at_top(&self, classes: &[TerrainClass]) -> f64 {
        if self.levels.is_empty() || classes.is_empty() {
            return 1.0;
        }
        let top = (self.cfg.levels - 1) as u8;
        classes.iter().enumerate().filter(|&(i, &c)| self.level(i, c) == Some(top)).count() as f64 / classes.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn on(levels: u32, start: u32) -> DifficultyConfig {
        DifficultyConfig { levels, start_levels: start, ..Default::default() }
    }
    const WALKED: EpisodeOutcome = EpisodeOutcome { fell: false, progress: 12.0, commanded: 20.0 };
    const STOOD: EpisodeOutcome = EpisodeOutcome { fell: false, progress: 2.0, commanded: 20.0 };
    const FELL: EpisodeOutcome = EpisodeOutcome { fell: true, progress: 5.0, commanded: 5.0 };
    const S: TerrainClass = TerrainClass::SteppingStones;

    #[test]
    fn off_means_full_difficulty_for_every_env() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut c = DifficultyCurriculum::new(DifficultyConfig::default(), 8, &mut rng);
        c.on_episode_end(3, S, FELL);
        assert!((0..8).all(|i| c.difficulty(i, S) == 1.0));
        assert_eq!((c.mean_difficulty(&[S; 8]), c.share_at_top(&[S; 8])), (1.0, 1.0));
        assert!(c.feeds_velocity_grid(3, S));
    }

    #[test]
    fn envs_start_low_climb_on_success_and_drop_on_falls_or_standing_still() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut c = DifficultyCurriculum::new(on(10, 3), 200, &mut rng);
        let stones: Vec<u8> = (0..200).map(|i| c.level(i, S).unwrap()).collect();
        assert!(stones.iter().all(|&l| l < 3) && stones.contains(&0) && stones.contains(&2));
        let at = |c: &DifficultyCurriculum| c.level(0, S).unwrap();
        c.levels[S.id() as usize] = 0;
        assert_eq!(c.difficulty(0, S), 0.1);
        for _ in 0..20 {
            c.on_episode_end(0, S, WALKED);
        }
        assert_eq!((at(&c), c.difficulty(0, S)), (9, 1.0), "stays at the top, full difficulty");
        assert!(
            c.feeds_velocity_grid(0, S) && (c.level(1, S) == Some(9) || !c.feeds_velocity_grid(1, S)),
            "only the top level feeds the grid"
        );
        c.cfg.grid_at_top_level = false;
        assert!(c.feeds_velocity_grid(1, S));
        c.cfg.grid_at_top_level = true;
        c.on_episode_end(0, S, FELL);
        assert_eq!(at(&c), 8);
        c.on_episode_end(0, S, STOOD);
        assert_eq!(at(&c), 7);
        for _ in 0..20 {
            c.on_episode_end(0, S, FELL);
        }
        assert_eq!(at(&c), 0, "never below the first level");
        // Standing or turning on the spot (under 1 m commanded) without a fall is a success.
        c.on_episode_end(0, S, EpisodeOutcome { fell: false, progress: -0.1, commanded: 0.6 });
        assert_eq!(at(&c), 1);
        c.on_episode_end(0, S, EpisodeOutcome { fell: false, progress: 0.4, commanded: 1.2 });
        assert_eq!(at(&c), 0, "0.4 of 1.2 m is short of half");
    }

    #[test]
    fn each_class_has_its_own_level_and_flat_is_always_at_the_top() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut c = DifficultyCurriculum::new(on(10, 1), 2, &mut rng);
        assert_eq!((c.level(0, S), c.level(0, TerrainClass::Waves), c.level(0, TerrainClass::Flat)), (Some(0), Some(0), Some(9)));
        assert!(c.feeds_velocity_grid(0, TerrainClass::Flat) && c.climb_command(0, TerrainClass::Flat).is_none());
        assert!(!c.feeds_velocity_grid(0, S) && c.climb_command(0, S).is_some());
        c.on_episode_end(0, S, WALKED);
        c.on_episode_end(0, TerrainClass::Flat, FELL);
        assert_eq!((c.level(0, S), c.level(0, TerrainClass::Waves), c.level(0, TerrainClass::Flat)), (Some(1), Some(0), Some(9)));
        assert_eq!(c.level(1, S), Some(0), "other envs do not move");
        assert_eq!(c.difficulties(0), [1.0, 0.1, 0.1, 0.2, 0.1]);
        assert!((c.mean_difficulty(&[S, TerrainClass::Flat]) - 0.6).abs() < 1e-6, "env 0 on stones (0.2), env 1 on flat (1.0)");
        assert_eq!(c.share_at_top(&[S, TerrainClass::Flat]), 0.5);
    }

    #[test]
    fn restore_keeps_saved_levels_only_where_they_fit() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let saved: Vec<u8> = (0..16 * CLASSES).map(|k| (k % 7) as u8).collect();
        assert_eq!(DifficultyCurriculum::restore(on(10, 3), 16, Some(&saved), &mut rng).levels, saved);
        // One level per env (checkpoints from before per-class levels): every class takes it.
        let old = DifficultyCurriculum::restore(on(10, 3), 16, Some(&[4u8; 16]), &mut rng);
        assert!((0..16).all(|i| old.level(i, S) == Some(4) && old.level(i, TerrainClass::Boxes) == Some(4)));
        assert!((0..16).all(|i| old.level(i, TerrainClass::Flat) == Some(9)));
        let fresh = DifficultyCurriculum::restore(on(10, 3), 32, Some(&[4u8; 16]), &mut rng);
        assert!((0..32).all(|i| fresh.level(i, S).unwrap() < 3), "another env count starts afresh");
        let fresh = DifficultyCurriculum::restore(on(4, 3), 16, Some(&[4u8; 16]), &mut rng);
        assert!((0..16).all(|i| fresh.level(i, S).unwrap() < 3), "levels past the configured count start afresh");
    }

    #[test]
    fn bad_settings_are_named() {
        assert!(on(300, 3).validate().unwrap_err().contains("levels"));
        assert!(on(10, 0).validate().unwrap_err().contains("start_levels"));
        assert!(on(10, 11).validate().unwrap_err().contains("start_levels"));
        let e = DifficultyConfig { promote_progress: f32::NAN, ..on(10, 3) }.validate().unwrap_err();
        assert!(e.contains("promote_progress"), "{e}");
        on(10, 3).validate().unwrap();
        DifficultyConfig::default().validate().unwrap();
    }
}
