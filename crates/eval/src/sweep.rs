//! The paper's first evaluation: a dense sweep of velocity commands on one terrain.
//!
//! vx, wz in [-5, 5] on a 41 x 41 grid; per command 5 trials of 900 policy steps
//! (18 s), the first 50 discarded as warm-up; the tracking error of a trial is the
//! mean |command - measured| (base-frame vx, yaw rate) over the remaining steps, a
//! fall counting full command error for every step after it (as on the track).
//!
//! The policy gets the command the deployed controller would give it: clamped to
//! the range it was trained on (the manifest's vx_range / wz_range). The error is
//! measured against the command as asked. Commands beyond the range therefore
//! share the policy input of their clamped command, and the simulator is
//! deterministic, so each distinct clamped command is simulated once per trial
//! and scored against every command that maps to it: exactly the numbers the full
//! grid gives, for 529 rollouts per trial instead of 1681 with the flat policy.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use loco_policy::{ActionMapping, Command, OnnxPolicy, PolicyEntry, PolicyStep, ProprioFrame, OBS_DIM};
use loco_sim::spec::{NUM_JOINTS, POLICY_DT};
use loco_sim::{EnvConfig, RobotModel, Scenario, SimEnv, Terrain, TerrainClass, TerrainParams};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Side of the square patch a trial walks on, m. The patch is centred on the path
/// the command would trace (`path_center`), so 60 m holds 18 s at 2.75 m/s.
pub const PATCH_SIZE_M: f32 = 60.0;
/// Thresholds of the paper's sweep table.
pub const DELTAS: [f64; 2] = [0.25, 0.50];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepConfig {
    pub terrain: TerrainClass,
    /// Grid points per axis (paper: 41).
    pub grid_n: usize,
    /// The grid spans [-limit, limit] on both axes (paper: 5).
    pub limit: f64,
    pub trials: usize,
    pub steps: usize,
    pub warmup: usize,
    pub seed: u64,
}

impl SweepConfig {
    /// The paper's protocol.
    pub fn paper(terrain: TerrainClass, seed: u64) -> Self {
        Self { terrain, grid_n: 41, limit: 5.0, trials: 5, steps: 900, warmup: 50, seed }
    }
    /// A 5 x 5 grid, one trial of 150 steps (tests, CI).
    pub fn quick(terrain: TerrainClass, seed: u64) -> Self {
        Self { terrain, grid_n: 5, limit: 5.0, trials: 1, steps: 150, warmup: 50, seed }
    }
    pub fn grid(&self) -> Vec<f64> {
        grid_values(self.grid_n, self.limit)
    }
}

/// `n` evenly spaced values over [-limit, limit] (n = 41, limit 5: steps of 0.25).
pub fn grid_values(n: usize, limit: f64) -> Vec<f64> {
    if n < 2 {
        return vec![0.0; n];
    }
    (0..n).map(|i| -limit + 2.0 * limit * i as f64 / (n - 1) as f64).collect()
}

/// The distinct policy inputs a grid needs: `pairs[i]` is a clamped command and
/// `of_command[c]` the pair that command `c` (row-major over (vx, wz)) maps to.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub commands: Vec<(f64, f64)>,
    pub pairs: Vec<(f32, f32)>,
    pub of_command: Vec<usize>,
}

pub fn plan(grid: &[f64], clamp: impl Fn(f32, f32) -> (f32, f32)) -> Plan {
    let mut commands = Vec::with_capacity(grid.len() * grid.len());
    let mut pairs: Vec<(f32, f32)> = Vec::new();
    let mut of_command = Vec::with_capacity(grid.len() * grid.len());
    for &vx in grid {
        for &wz in grid {
            commands.push((vx, wz));
            let p = clamp(vx as f32, wz as f32);
            let i = match pairs.iter().position(|q| q.0.to_bits() == p.0.to_bits() && q.1.to_bits() == p.1.to_bits()) {
                Some(i) => i,
                None => {
                    pairs.push(p);
                    pairs.len() - 1
                }
            };
            of_command.push(i);
        }
    }
    Plan { commands, pairs, of_command }
}

/// What one trial measured: base-frame vx and yaw rate after each policy step, up
/// to the fall (`fell_at` = the step index at which the fall was seen).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rollout {
    pub vx: Vec<f32>,
    pub wz: Vec<f32>,
    pub fell_at: Option<usize>,
}

/// Tracking errors of one trial against a command.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrialError {
    /// Mean per-step |command - measured| (the primary measure).
    pub lin: f64,
    pub ang: f64,
    /// |command - mean measured velocity|: the error the training curriculum
    /// thresholds (it ignores the within-stride swing of the base velocity).
    pub lin_of_mean: f64,
    pub ang_of_mean: f64,
}

/// Errors of one trial against command `(vx, wz)` over steps `warmup..steps`.
/// Steps not walked (after a fall) count as zero velocity: the full command |vx|,
/// |wz| per step.
pub fn trial_errors(r: &Rollout, cmd: (f64, f64), warmup: usize, steps: usize) -> TrialError {
    let n = steps.saturating_sub(warmup).max(1) as f64;
    let (mut el, mut ea, mut mv, mut mw) = (0.0, 0.0, 0.0, 0.0);
    for k in warmup..steps {
        let (v, w) = match (r.vx.get(k), r.wz.get(k)) {
            (Some(&v), Some(&w)) if r.fell_at.is_none_or(|f| k < f) => (v as f64, w as f64),
            _ => (0.0, 0.0),
        };
        el += (cmd.0 - v).abs();
        ea += (cmd.1 - w).abs();
        mv += v;
        mw += w;
    }
    TrialError { lin: el / n, ang: ea / n, lin_of_mean: (cmd.0 - mv / n).abs(), ang_of_mean: (cmd.1 - mw / n).abs() }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandResult {
    /// Position in the grid (row-major over (vx, wz)): merged shards restore this order.
    pub index: usize,
    pub vx: f64,
    pub wz: f64,
    /// The command the policy was given (clamped to its range).
    pub vx_given: f32,
    pub wz_given: f32,
    /// Mean over trials of the per-step errors.
    pub err_lin: f64,
    pub err_ang: f64,
    /// Mean over trials of the error of the mean velocity.
    pub err_lin_of_mean: f64,
    pub err_ang_of_mean: f64,
    pub falls: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Share {
    pub delta: f64,
    /// (tracked_lin + tracked_ang) / 2: the paper's Table.
    pub tracked: f64,
    pub tracked_lin: f64,
    pub tracked_ang: f64,
    /// The same (lin + ang) / 2 share with the error of the mean velocity.
    pub tracked_of_mean: f64,
}

/// The shares over one part of the command grid (commands with vx, wz inside `vx`, `wz`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegionShares {
    /// "full grid", "curriculum space" or "trained range".
    pub region: String,
    pub vx: [f64; 2],
    pub wz: [f64; 2],
    /// Commands of the grid inside the region.
    pub commands: usize,
    pub shares: Vec<Share>,
}

/// The command regions a sweep is scored over: the whole grid (the paper's table), the
/// training curriculum's space ([-3, 3]^2, the paper's Algorithm 1 grid: no policy saw
/// a command outside it) and the policy's own trained range (its manifest entry).
pub fn score_regions(entry: &PolicyEntry, cfg: &SweepConfig) -> Vec<(String, [f64; 2], [f64; 2])> {
    let g = cfg.limit;
    let c = loco_train::curriculum::GridCurriculum::paper().limit as f64;
    let (vr, wr) = (entry.vx_range, entry.wz_range);
    vec![
        ("full grid".into(), [-g, g], [-g, g]),
        ("curriculum space".into(), [-c, c], [-c, c]),
        ("trained range".into(), [vr[0] as f64, vr[1] as f64], [wr[0] as f64, wr[1] as f64]),
    ]
}

/// Shares within each region of [`score_regions`].
pub fn region_shares(commands: &[CommandResult], regions: &[(String, [f64; 2], [f64; 2])]) -> Vec<RegionShares> {
    regions
        .iter()
        .map(|(name, vx, wz)| {
            // A hair of tolerance: grid points sit exactly on the region edges.
            let inside = |c: &&CommandResult| c.vx >= vx[0] - 1e-9 && c.vx <= vx[1] + 1e-9 && c.wz >= wz[0] - 1e-9 && c.wz <= wz[1] + 1e-9;
            let sub: Vec<CommandResult> = commands.iter().filter(inside).cloned().collect();
            RegionShares { region: name.clone(), vx: *vx, wz: *wz, commands: sub.len(), shares: shares(&sub) }
        })
        .collect()
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepResult {
    pub policy: String,
    pub config: SweepConfig,
    /// The part of the grid this result covers (None: all of it).
    #[serde(default)]
    pub shard: Option<Shard>,
    pub commands: Vec<CommandResult>,
    /// Over the whole grid (the paper's table).
    pub shares: Vec<Share>,
    /// Over the full grid, the curriculum space and the trained range.
    pub regions: Vec<RegionShares>,
    /// Rollouts simulated (distinct clamped commands x trials).
    pub rollouts: usize,
    /// Rollouts that ended in a fall.
    pub fell_rollouts: usize,
    pub policy_steps: u64,
    pub fall_rate: f64,
    pub wall_s: f64,
}

/// Pairs (distinct clamped commands) per block. A block is the unit of work of a sweep:
/// its envs (pairs x trials) always run together, with one batched inference per step,
/// on one thread, in one shard. So a result does not depend on the thread count or the
/// sharding, and shards merge into the single run bit for bit ([`merge`]).
pub const BLOCK_PAIRS: usize = 8;

/// Shard `index` of `count` (`--shard K/N`): the blocks `b` with `b % count == index`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// "K/N" with 0 <= K < N.
    pub fn parse(s: &str) -> Result<Self, String> {
        let bad = || format!("--shard '{s}': expected K/N with 0 <= K < N (e.g. 0/4 .. 3/4)");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (k.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }
    pub fn owns_block(&self, block: usize) -> bool {
        block % self.count == self.index
    }
    /// The merge's check: the given shard indices are each of `0..count` exactly once.
    pub fn check_complete(mut indices: Vec<usize>, count: usize) -> Result<(), String> {
        indices.sort();
        if indices != (0..count).collect::<Vec<_>>() {
            return Err(format!("shards {indices:?} of {count}: each of 0..{count} exactly once"));
        }
        Ok(())
    }
}

/// Combine the shards of one sweep into the result of the single run (equal to it but for
/// `wall_s`, the shards' sum). Every shard must be there once, all of the same policy and
/// configuration.
pub fn merge(mut parts: Vec<SweepResult>) -> Result<SweepResult, String> {
    let first = parts.first().ok_or("no shards to merge")?.clone();
    let count = first.shard.ok_or(format!("{} on {}: not a shard (run with --shard K/N)", first.policy, first.config.terrain))?.count;
    for p in &parts {
        if p.policy != first.policy || p.config != first.config {
            return Err(format!(
                "shards of different sweeps: {} on {} (seed {}) and {} on {} (seed {})",
                first.policy, first.config.terrain, first.config.seed, p.policy, p.config.terrain, p.config.seed
            ));
        }
        if p.shard.map(|s| s.count) != Some(count) {
            return Err(format!("shards of different counts: {:?} and {count}", p.shard.map(|s| s.count)));
        }
    }
    Shard::check_complete(parts.iter().map(|p| p.shard.unwrap().index).collect(), count)?;
    let regions: Vec<(String, [f64; 2], [f64; 2])> = first.regions.iter().map(|r| (r.region.clone(), r.vx, r.wz)).collect();
    let mut commands: Vec<CommandResult> = parts.iter_mut().flat_map(|p| std::mem::take(&mut p.commands)).collect();
    commands.sort_by_key(|c| c.index);
    let (rollouts, fell) = (parts.iter().map(|p| p.rollouts).sum::<usize>(), parts.iter().map(|p| p.fell_rollouts).sum::<usize>());
    Ok(SweepResult {
        policy: first.policy.clone(),
        config: first.config.clone(),
        shard: None,
        shares: shares(&commands),
        regions: region_shares(&commands, &regions),
        commands,
        rollouts,
        fell_rollouts: fell,
        policy_steps: parts.iter().map(|p| p.policy_steps).sum(),
        fall_rate: fell as f64 / rollouts.max(1) as f64,
        wall_s: parts.iter().map(|p| p.wall_s).sum(),
    })
}

/// Score every command of the plan from the rollouts (`rollouts[pair][trial]`); with
/// `owned`, only the commands whose pair it holds (a shard's).
pub fn score(plan: &Plan, rollouts: &[Vec<Rollout>], warmup: usize, steps: usize) -> Vec<CommandResult> {
    score_owned(plan, rollouts, warmup, steps, &|_| true)
}

fn score_owned(plan: &Plan, rollouts: &[Vec<Rollout>], warmup: usize, steps: usize, owned: &dyn Fn(usize) -> bool) -> Vec<CommandResult> {
    plan.commands
        .iter()
        .zip(&plan.of_command)
        .enumerate()
        .filter(|(_, (_, &pi))| owned(pi))
        .map(|(index, (&cmd, &pi))| {
            let trials = &rollouts[pi];
            let errs: Vec<TrialError> = trials.iter().map(|r| trial_errors(r, cmd, warmup, steps)).collect();
            let n = errs.len().max(1) as f64;
            let mean = |f: fn(&TrialError) -> f64| errs.iter().map(f).sum::<f64>() / n;
            CommandResult {
                index,
                vx: cmd.0,
                wz: cmd.1,
                vx_given: plan.pairs[pi].0,
                wz_given: plan.pairs[pi].1,
                err_lin: mean(|e| e.lin),
                err_ang: mean(|e| e.ang),
                err_lin_of_mean: mean(|e| e.lin_of_mean),
                err_ang_of_mean: mean(|e| e.ang_of_mean),
                falls: trials.iter().filter(|r| r.fell_at.is_some()).count(),
            }
        })
        .collect()
}

pub fn shares(commands: &[CommandResult]) -> Vec<Share> {
    let errs: Vec<(f64, f64)> = commands.iter().map(|c| (c.err_lin, c.err_ang)).collect();
    let of_mean: Vec<(f64, f64)> = commands.iter().map(|c| (c.err_lin_of_mean, c.err_ang_of_mean)).collect();
    let n = commands.len().max(1) as f64;
    DELTAS
        .iter()
        .map(|&delta| Share {
            delta,
            tracked: crate::metrics::share_tracked(&errs, delta),
            tracked_lin: commands.iter().filter(|c| c.err_lin < delta).count() as f64 / n,
            tracked_ang: commands.iter().filter(|c| c.err_ang < delta).count() as f64 / n,
            tracked_of_mean: crate::metrics::share_tracked(&of_mean, delta),
        })
        .collect()
}

/// Bounding-box centre of the path an ideal unicycle traces at `(vx, wz)` for `t` s
/// from the origin heading +x: where to centre the patch.
pub fn path_center(vx: f32, wz: f32, t: f32) -> [f32; 2] {
    let (mut x0, mut x1, mut y0, mut y1) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
    let (mut x, mut y, mut yaw) = (0.0f32, 0.0f32, 0.0f32);
    let n = 400;
    let dt = t / n as f32;
    for _ in 0..n {
        x += vx * yaw.cos() * dt;
        y += vx * yaw.sin() * dt;
        yaw += wz * dt;
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    [0.5 * (x0 + x1), 0.5 * (y0 + y1)]
}

fn trial_seed(seed: u64, pair: usize, trial: usize) -> u64 {
    seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ ((pair as u64) << 20) ^ trial as u64
}

/// The grid of `cfg` with the policy's clamp: what `run_sweep` simulates.
pub fn plan_for(entry: &PolicyEntry, cfg: &SweepConfig) -> Plan {
    plan(&cfg.grid(), |vx, wz| entry.clamp_command(vx, wz))
}

/// Run the sweep of one policy on one terrain (nominal parameters), on all cores.
/// `plan` is `plan_for(entry, cfg)` (the caller sizes its progress bar from it);
/// `progress(n)` is called with the number of policy steps just simulated.
pub fn run_sweep(
    model: Arc<RobotModel>,
    entry: &PolicyEntry,
    policy_file: &std::path::Path,
    cfg: &SweepConfig,
    plan: &Plan,
    shard: Option<Shard>,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<SweepResult, String> {
    let t0 = std::time::Instant::now();
    let params = TerrainParams::nominal(cfg.terrain);
    // Blocks of BLOCK_PAIRS pairs x all their trials, stepped together with one batched
    // inference per step; many blocks per thread keep both cores busy to the end.
    let owned = |pair: usize| shard.is_none_or(|s| s.owns_block(pair / BLOCK_PAIRS));
    let blocks: Vec<Vec<(usize, usize)>> = (0..plan.pairs.len())
        .collect::<Vec<_>>()
        .chunks(BLOCK_PAIRS)
        .enumerate()
        .filter(|(b, _)| shard.is_none_or(|s| s.owns_block(*b)))
        .map(|(_, pairs)| pairs.iter().flat_map(|&p| (0..cfg.trials).map(move |k| (p, k))).collect())
        .collect();
    let jobs: usize = blocks.iter().map(Vec::len).sum();
    let steps_done = AtomicU64::new(0);
    let results: Vec<Vec<((usize, usize), Rollout)>> = blocks
        .par_iter()
        .map(|batch| {
            let out = run_batch(&model, policy_file, &params, plan, batch, cfg, &|n| {
                steps_done.fetch_add(n, Ordering::Relaxed);
                progress(n)
            })?;
            Ok(batch.iter().copied().zip(out).collect())
        })
        .collect::<Result<_, String>>()?;
    let mut rollouts: Vec<Vec<Rollout>> = vec![vec![Rollout::default(); cfg.trials]; plan.pairs.len()];
    let mut fell = 0;
    for ((p, k), r) in results.into_iter().flatten() {
        fell += r.fell_at.is_some() as usize;
        rollouts[p][k] = r;
    }
    let commands = score_owned(plan, &rollouts, cfg.warmup, cfg.steps, &owned);
    Ok(SweepResult {
        policy: entry.name.clone(),
        config: cfg.clone(),
        shard,
        shares: shares(&commands),
        regions: region_shares(&commands, &score_regions(entry, cfg)),
        commands,
        rollouts: jobs,
        fell_rollouts: fell,
        policy_steps: steps_done.load(Ordering::Relaxed),
        fall_rate: fell as f64 / jobs.max(1) as f64,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

fn run_batch(
    model: &Arc<RobotModel>,
    policy_file: &std::path::Path,
    params: &TerrainParams,
    plan: &Plan,
    batch: &[(usize, usize)],
    cfg: &SweepConfig,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<Rollout>, String> {
    let mut policy = OnnxPolicy::load(policy_file, 1).map_err(|e| e.to_string())?;
    let mapping = ActionMapping::for_model(model);
    let horizon = cfg.steps as f32 * POLICY_DT;
    let mut envs = Vec::with_capacity(batch.len());
    for &(p, k) in batch {
        let (vx, wz) = plan.pairs[p];
        let seed = trial_seed(cfg.seed, p, k);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = path_center(vx, wz, horizon);
        let lim = 0.5 * PATCH_SIZE_M - 1.0;
        let center = [c[0].clamp(-lim, lim), c[1].clamp(-lim, lim)];
        let terrain = Terrain::patch_around(params, PATCH_SIZE_M, center, &mut rng).map_err(|e| e.to_string())?;
        let scenario = Scenario::Fixed { terrain: Arc::new(terrain), spawn: [0.0, 0.0, 0.0] };
        envs.push(SimEnv::new(model.clone(), scenario, EnvConfig::default(), seed).map_err(|e| e.to_string())?);
    }
    let mut policy_steps: Vec<PolicyStep> = envs.iter().map(|e| PolicyStep::new(&ProprioFrame::from_state(e.state()))).collect();
    let mut out: Vec<Rollout> = (0..envs.len()).map(|_| Rollout::default()).collect();
    let mut obs = Vec::with_capacity(envs.len() * OBS_DIM);
    for step in 0..cfg.steps {
        let alive: Vec<usize> = (0..envs.len()).filter(|&i| out[i].fell_at.is_none()).collect();
        if alive.is_empty() {
            break;
        }
        obs.clear();
        obs.resize(alive.len() * OBS_DIM, 0.0);
        for (row, &i) in alive.iter().enumerate() {
            let (vx, wz) = plan.pairs[batch[i].0];
            policy_steps[i].write_input(Command { vx, wz }, &mut obs[row * OBS_DIM..(row + 1) * OBS_DIM]);
        }
        let actions = policy.run(&obs).map_err(|e| e.to_string())?;
        for (row, &i) in alive.iter().enumerate() {
            let a = &actions[row * NUM_JOINTS..(row + 1) * NUM_JOINTS];
            let targets = policy_steps[i].act(a, &mapping).map_err(|e| e.to_string())?;
            let s = envs[i].step(&targets).map_err(|e| e.to_string())?;
            policy_steps[i].observe(&ProprioFrame::from_state(s));
            out[i].vx.push(s.base_lin_vel[0]);
            out[i].wz.push(s.base_ang_vel[2]);
            if s.pose_fallen() || !s.is_finite() {
                out[i].fell_at = Some(step);
            }
        }
        progress(alive.len() as u64);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_grid_is_41_values_in_steps_of_a_quarter() {
        let g = grid_values(41, 5.0);
        assert_eq!(g.len(), 41);
        assert_eq!((g[0], g[20], g[40]), (-5.0, 0.0, 5.0));
        assert!(g.windows(2).all(|w| (w[1] - w[0] - 0.25).abs() < 1e-12));
    }

    #[test]
    fn plan_simulates_each_clamped_command_once() {
        let g = grid_values(41, 5.0);
        // The shipped flat policy's range.
        let p = plan(&g, |vx, wz| (vx.clamp(-2.75, 2.75), wz.clamp(-3.0, 2.5)));
        assert_eq!(p.commands.len(), 1681);
        assert_eq!(p.pairs.len(), 23 * 23);
        for (c, &i) in p.commands.iter().zip(&p.of_command) {
            assert_eq!(p.pairs[i], ((c.0 as f32).clamp(-2.75, 2.75), (c.1 as f32).clamp(-3.0, 2.5)));
        }
        // No clamp: every command is its own rollout.
        assert_eq!(plan(&g, |a, b| (a, b)).pairs.len(), 1681);
    }

    #[test]
    fn warmup_is_discarded_and_a_fall_counts_full_command_error() {
        // 10 steps, warm-up 2: steps 2..10 count. Perfect tracking at (1, 0.5).
        let r = Rollout { vx: vec![0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0], wz: vec![0.5; 10], fell_at: None };
        assert_eq!(trial_errors(&r, (1.0, 0.5), 2, 10), TrialError::default());
        // Scored against a command of 2 the policy was clamped from: error 1 everywhere.
        let e = trial_errors(&r, (2.0, 0.5), 2, 10);
        assert_eq!((e.lin, e.ang, e.lin_of_mean), (1.0, 0.0, 1.0));
        // A fall seen at step 6 of a run tracking perfectly: steps 6..10 (4 of 8)
        // count |cmd|: lin (0*4 + 1*4)/8, ang (0*4 + 0.5*4)/8; the mean velocity
        // is half the command.
        let f = Rollout { vx: r.vx[..7].to_vec(), wz: r.wz[..7].to_vec(), fell_at: Some(6) };
        let e = trial_errors(&f, (1.0, 0.5), 2, 10);
        assert!((e.lin - 0.5).abs() < 1e-12 && (e.ang - 0.25).abs() < 1e-12, "{e:?}");
        assert!((e.lin_of_mean - 0.5).abs() < 1e-12 && (e.ang_of_mean - 0.25).abs() < 1e-12, "{e:?}");
        // A velocity swinging +-0.2 around the command: per-step error 0.2, error of the mean 0.
        let swing = Rollout { vx: (0..10).map(|k| if k % 2 == 0 { 1.2 } else { 0.8 }).collect(), wz: vec![0.0; 10], fell_at: None };
        let e = trial_errors(&swing, (1.0, 0.0), 2, 10);
        assert!((e.lin - 0.2).abs() < 1e-6 && e.lin_of_mean < 1e-6, "{e:?}");
    }

    #[test]
    fn scores_average_trials_and_count_thresholds() {
        let g = vec![0.0, 1.0];
        let p = plan(&g, |a, b| (a.min(0.5), b));
        assert_eq!(p.pairs.len(), 4);
        // Every rollout walks exactly its clamped command for 4 steps.
        let rollouts: Vec<Vec<Rollout>> =
            p.pairs.iter().map(|&(vx, wz)| vec![Rollout { vx: vec![vx; 4], wz: vec![wz; 4], fell_at: None }; 2]).collect();
        let c = score(&p, &rollouts, 0, 4);
        // Commands (0,0),(0,1) tracked exactly; (1,0),(1,1) clamped to 0.5: err_lin 0.5.
        assert_eq!(c.iter().map(|c| c.err_lin).collect::<Vec<_>>(), vec![0.0, 0.0, 0.5, 0.5]);
        assert!(c.iter().all(|c| c.err_ang == 0.0 && c.falls == 0));
        let s = shares(&c);
        // Linear: 2 of 4 under 0.25 and under 0.5 (0.5 is not < 0.5); angular: all.
        assert_eq!((s[0].tracked_lin, s[0].tracked_ang, s[1].tracked_lin), (0.5, 1.0, 0.5));
        assert_eq!((s[0].tracked, s[1].tracked), (0.75, 0.75));
    }

    #[test]
    fn shards_parse_and_split_the_blocks() {
        let s = Shard::parse("1/3").unwrap();
        assert_eq!((s.index, s.count), (1, 3));
        assert!(s.owns_block(1) && s.owns_block(4) && !s.owns_block(0));
        for bad in ["3/3", "0/0", "a/2", "1", "-1/2", ""] {
            assert!(Shard::parse(bad).unwrap_err().contains("expected K/N"), "{bad}");
        }
    }

    #[test]
    fn patch_follows_the_path() {
        let c = path_center(2.0, 0.0, 18.0);
        assert!((c[0] - 18.0).abs() < 0.1 && c[1].abs() < 1e-6);
        let c = path_center(-2.0, 0.0, 18.0);
        assert!((c[0] + 18.0).abs() < 0.1);
        // A full circle of radius 1 (vx 1, wz 1 for 2 pi s): centred at (0, 1).
        let c = path_center(1.0, 1.0, std::f32::consts::TAU);
        assert!(c[0].abs() < 0.05 && (c[1] - 1.0).abs() < 0.05, "{c:?}");
    }
}
