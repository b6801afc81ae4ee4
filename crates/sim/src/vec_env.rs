//! N independent robots, each in its own rapier world, stepped in parallel on all cores.
//!
//! Separate worlds were measured faster than one shared world with N tiles (notes;
//! docs/benchmarks.md), and keep every env deterministic on its own: env i with seed s
//! evolves exactly as a single [`SimEnv`] with seed s, whatever the thread count.

use std::sync::Arc;

use rayon::prelude::*;

use crate::env::{EnvConfig, RobotState, Scenario, SimEnv};
use crate::error::{SimError, SimResult};
use crate::spec::NUM_JOINTS;
use crate::urdf_model::RobotModel;

pub struct VecEnv {
    envs: Vec<SimEnv>,
}

impl VecEnv {
    /// Env i starts with seed `seeds[i]`.
    pub fn new(model: Arc<RobotModel>, scenario: Scenario, config: EnvConfig, seeds: &[u64]) -> SimResult<Self> {
        let envs =
            seeds.par_iter().map(|&s| SimEnv::new(model.clone(), scenario.clone(), config.clone(), s)).collect::<SimResult<Vec<_>>>()?;
        Ok(Self { envs })
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }
    pub fn env(&self, i: usize) -> &SimEnv {
        &self.envs[i]
    }
    pub fn env_mut(&mut self, i: usize) -> &mut SimEnv {
        &mut self.envs[i]
    }
    pub fn states(&self) -> impl Iterator<Item = &RobotState> {
        self.envs.iter().map(|e| e.state())
    }

    /// Step every env; `targets` holds NUM_JOINTS values per env, env-major.
    /// All targets are validated before any env moves.
    pub fn step(&mut self, targets: &[f32]) -> SimResult<()> {
        if targets.len() != self.envs.len() * NUM_JOINTS {
            return Err(SimError::InvalidAction(format!(
                "expected {} x {NUM_JOINTS} = {} targets, got {}",
                self.envs.len(),
                self.envs.len() * NUM_JOINTS,
                targets.len()
            )));
        }
        for (i, (e, t)) in self.envs.iter().zip(targets.chunks(NUM_JOINTS)).enumerate() {
            e.validate_targets(t).map_err(|err| SimError::InvalidAction(format!("env {i}: {err}")))?;
        }
        self.envs.par_iter_mut().zip(targets.par_chunks(NUM_JOINTS)).try_for_each(|(e, t)| e.step(t).map(|_| ()))
    }

    /// Reset env `index` with `seed`.
    pub fn reset(&mut self, index: usize, seed: u64) -> SimResult<&RobotState> {
        let count = self.envs.len();
        self.envs.get_mut(index).ok_or(SimError::EnvIndex { index, count })?.reset(seed)
    }

    /// Reset several envs in parallel: (index, seed) pairs.
    pub fn reset_many(&mut self, which: &[(usize, u64)]) -> SimResult<()> {
        let count = self.envs.len();
        for &(index, _) in which {
            if index >= count {
                return Err(SimError::EnvIndex { index, count });
            }
        }
        let mut seeds = vec![None; count];
        for &(i, s) in which {
            seeds[i] = Some(s);
        }
        self.envs.par_iter_mut().zip(seeds.par_iter()).try_for_each(|(e, s)| match s {
            Some(s) => e.reset(*s).map(|_| ()),
            None => Ok(()),
        })
    }
}
