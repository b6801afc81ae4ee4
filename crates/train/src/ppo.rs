//! PPO as rsl_rl does it (and as the paper's Table sets it): act, store the step,
//! compute GAE returns, update with clipped surrogate + clipped value loss + entropy,
//! KL-adaptive learning rate, global gradient-norm clipping.
//!
//! Read top to bottom: [`PpoConfig`] (the Table), [`ActorCritic`] (the two MLPs and
//! the learned log-std), [`Rollout`] (storage + [`compute_gae`]), [`ppo_loss`] (loss
//! and its gradient, checked by finite differences in the tests), [`Ppo::update`].

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::nn::{Adam, Mlp, Real};

/// PPO hyperparameters (defaults: the paper's Table; rsl_rl's for the rest).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoConfig {
    pub clip: f64,
    pub learning_rate: f64,
    pub gamma: f64,
    pub lambda: f64,
    pub desired_kl: f64,
    pub entropy_coef: f64,
    pub value_coef: f64,
    pub max_grad_norm: f64,
    pub epochs: usize,
    pub minibatches: usize,
    pub hidden: Vec<usize>,
    pub init_std: f64,
    /// rsl_rl bounds for the adaptive learning rate.
    pub lr_min: f64,
    pub lr_max: f64,
    /// Left-right symmetry augmentation (rsl_rl's symmetry module, data augmentation):
    /// every minibatch also trains on its mirror image, the mirrored observations with
    /// the mirrored actions, with the same advantages and returns
    /// (`loco_policy::symmetry`). Not in the paper; doubles the update's work.
    #[serde(default)]
    pub mirror_augmentation: bool,
    /// Dual-clip PPO (Ye et al., 2020): for a negative advantage the loss of a sample is
    /// capped at `dual_clip * |A|`, so a ratio far above 1 cannot blow the gradient up
    /// (0: off, plain PPO). On-policy rows never get there; mirrored rows can (their action
    /// was not drawn from the policy): stepping_stones_v4 diverged without it.
    #[serde(default)]
    pub dual_clip: f64,
    /// Asymmetric actor-critic: the critic also sees the privileged row of every env
    /// (`crate::privileged`: ground friction, class, heights around the feet, contacts;
    /// normalised by its own running statistics). The actor, the only part exported, keeps
    /// the paper's 509 inputs. Not in the paper.
    #[serde(default)]
    pub privileged_critic: bool,
    /// A privileged *teacher*: the actor too sees the privileged row (the critic's input,
    /// 509 + [`crate::privileged::PRIVILEGED_DIM`] values; needs `privileged_critic`). Such
    /// a policy reads the ground around its feet, which no robot of this stack senses, so it
    /// is never exported: it teaches a blind student by distillation (`[distill] teachers`,
    /// Lee et al. 2020's teacher-student training on ANYmal). A fine-tune of a blind policy
    /// starts with zero weights on the new inputs, i.e. as that policy.
    #[serde(default)]
    pub privileged_actor: bool,
    /// How a fresh network's weights are drawn (a fine-tune loads its base's instead).
    #[serde(default)]
    pub init: WeightInit,
    /// A fine-tune (`init_from`) starts its action noise at this standard deviation instead
    /// of its base's (0: the base's). A distilled student never acted with noise: PPO from
    /// it at the PPO generalist's std 0.44 lost 4.5 points on the track.
    #[serde(default)]
    pub fine_tune_std: f64,
    /// Which rows' KL drives the adaptive learning rate when the batch carries mirrored
    /// rows. rsl_rl's symmetry module takes it over the rollout's own rows only; until
    /// 2026-12-18 this PPO took it over the mirrored rows too, whose KL is several times
    /// larger (the mirrored states are the policy's least familiar ones), which pinned
    /// the rate at `lr_min` for whole runs. A checkpoint written before the field existed
    /// reads as `rollout_and_mirrored`, what it was trained with.
    #[serde(default = "KlRows::before_the_field")]
    pub kl_rows: KlRows,
    /// rsl_rl's mirror loss (its symmetry module's `use_mirror_loss`): with mirror
    /// augmentation, `mirror_loss_coef * mean((mu(M o) - M mu(o))^2)` over the mirrored
    /// rows (raw action units) is added to the loss, so the actor becomes symmetric (0: off). A policy trained without the augmentation is far from it (the
    /// shipped boxes specialist: 61 action standard deviations, `mirror_error` in the log),
    /// so its mirrored rows are states it never meets and PPO clips most of them.
    #[serde(default)]
    pub mirror_loss_coef: f64,
    /// A fine-tune's anchor: a frozen policy (a `loco-train` checkpoint, relative to the
    /// repository root; usually the run's base) whose mean action the actor is pulled
    /// towards, `anchor_coef * mean((mu(o) - mu_anchor(o))^2)` over the rollout's rows (raw
    /// action units), so the fine-tune learns its ground without drifting from the gait
    /// its neighbours on the track hand over to and take over from (docs/training.md,
    /// "Anchored fine-tunes"). None: no anchor.
    #[serde(default)]
    pub anchor_checkpoint: Option<std::path::PathBuf>,
    /// The anchor's weight (0 without `anchor_checkpoint`).
    #[serde(default)]
    pub anchor_coef: f64,
}

impl PpoConfig {
    /// The same settings written one way: `kl_rows` only matters with mirror augmentation
    /// (without mirrored rows both rules are one), and is then `rollout`. A checkpoint of a
    /// run without the augmentation from before the field existed thus equals its recipe.
    pub fn canonical(mut self) -> Self {
        if !self.mirror_augmentation {
            self.kl_rows = KlRows::Rollout;
        }
        self
    }

    /// Settings that cannot train: named, with what to change.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.mirror_loss_coef.is_finite() && self.mirror_loss_coef >= 0.0) {
            return Err(format!("ppo.mirror_loss_coef must be a finite number >= 0, got {}", self.mirror_loss_coef));
        }
        if self.mirror_loss_coef > 0.0 && !self.mirror_augmentation {
            return Err("ppo.mirror_loss_coef needs ppo.mirror_augmentation = true (the loss is taken on the mirrored rows)".into());
        }
        if !(self.anchor_coef.is_finite() && self.anchor_coef >= 0.0) {
            return Err(format!("ppo.anchor_coef must be a finite number >= 0, got {}", self.anchor_coef));
        }
        match (&self.anchor_checkpoint, self.anchor_coef > 0.0) {
            (Some(path), false) => {
                return Err(format!("ppo.anchor_checkpoint ({}) needs ppo.anchor_coef > 0 (the anchor's weight)", path.display()))
            }
            (None, true) => return Err("ppo.anchor_coef needs ppo.anchor_checkpoint (the policy to anchor to)".into()),
            _ => {}
        }
        if self.privileged_actor && !self.privileged_critic {
            return Err("ppo.privileged_actor needs ppo.privileged_critic = true (the actor reads the critic's input: the policy inputs, then the privileged row)".into());
        }
        Ok(())
    }
}

/// The rows whose KL(old || new) the adaptive learning rate follows ([`PpoConfig::kl_rows`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KlRows {
    /// The minibatch's rows drawn from the rollout (rsl_rl).
    #[default]
    Rollout,
    /// Every row, mirrored ones included (this PPO until 2026-12-18).
    RolloutAndMirrored,
}

impl KlRows {
    fn before_the_field() -> Self {
        KlRows::RolloutAndMirrored
    }
}

/// The initial weights of a fresh actor-critic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightInit {
    /// Kaiming-uniform with gain sqrt(2) for the ELU layers, zero biases, the actor's last
    /// layer scaled by 0.01 (the first actions stay near the default pose): `Mlp::new`.
    #[default]
    Scaled,
    /// torch.nn.Linear's default, as rsl_rl starts (`Mlp::torch_default`); the cross-check
    /// against rsl_rl measured what the difference does (docs/training.md).
    TorchDefault,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            clip: 0.2,
            learning_rate: 1e-3,
            gamma: 0.99,
            lambda: 0.95,
            desired_kl: 0.01,
            entropy_coef: 0.005,
            value_coef: 1.0,
            max_grad_norm: 1.0,
            epochs: 5,
            minibatches: 4,
            hidden: vec![256, 256, 128],
            init_std: 1.0,
            lr_min: 1e-5,
            lr_max: 1e-2,
            mirror_augmentation: false,
            dual_clip: 0.0,
            privileged_critic: false,
            privileged_actor: false,
            init: WeightInit::Scaled,
            fine_tune_std: 0.0,
            kl_rows: KlRows::Rollout,
            mirror_loss_coef: 0.0,
            anchor_checkpoint: None,
            anchor_coef: 0.0,
        }
    }
}

/// Actor (Gaussian mean), critic (value) and the state-independent log std.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorCritic<T: Real> {
    pub actor: Mlp<T>,
    pub critic: Mlp<T>,
    pub log_std: Vec<T>,
}

impl<T: Real> ActorCritic<T> {
    /// Actor and critic on the same `obs_dim` inputs.
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], init_std: f64, rng: &mut impl Rng) -> Self {
        Self::asymmetric(obs_dim, obs_dim, act_dim, hidden, init_std, rng)
    }
    /// The critic on `critic_dim` inputs (the actor's `obs_dim`, then privileged ones).
    pub fn asymmetric(obs_dim: usize, critic_dim: usize, act_dim: usize, hidden: &[usize], init_std: f64, rng: &mut impl Rng) -> Self {
        let dims = |input: usize, out: usize| [&[input][..], hidden, &[out]].concat();
        Self {
            actor: Mlp::new(&dims(obs_dim, act_dim), 0.01, rng),
            critic: Mlp::new(&dims(critic_dim, 1), 1.0, rng),
            log_std: vec![T::from_f64(init_std.ln()); act_dim],
        }
    }
    pub fn obs_dim(&self) -> usize {
        self.actor.dims[0]
    }
    pub fn critic_dim(&self) -> usize {
        self.critic.dims[0]
    }
    /// The critic given `extra` more inputs after its present ones, with zero weights on
    /// them: it computes the same values until training moves those weights (a base run's
    /// critic carried into an asymmetric one).
    pub fn with_wider_critic(mut self, extra: usize) -> Self {
        self.critic = self.critic.with_more_inputs(extra);
        self
    }
    /// The actor given `extra` more inputs after its present ones, with zero weights on
    /// them: the same actions until training moves those weights (a blind policy carried
    /// into a privileged teacher, [`PpoConfig::privileged_actor`]).
    pub fn with_wider_actor(mut self, extra: usize) -> Self {
        self.actor = self.actor.with_more_inputs(extra);
        self
    }
    pub fn act_dim(&self) -> usize {
        self.log_std.len()
    }
    pub fn num_params(&self) -> usize {
        self.actor.params.len() + self.critic.params.len() + self.log_std.len()
    }
    pub fn cast<U: Real>(&self) -> ActorCritic<U> {
        ActorCritic {
            actor: self.actor.cast(),
            critic: self.critic.cast(),
            log_std: self.log_std.iter().map(|v| U::from_f64(v.to_f64())).collect(),
        }
    }
}

/// Gradient of the loss, laid out like [`ActorCritic`].
#[derive(Clone, Debug)]
pub struct Grads<T> {
    pub actor: Vec<T>,
    pub critic: Vec<T>,
    pub log_std: Vec<T>,
}

impl<T: Real> Grads<T> {
    pub fn norm(&self) -> f64 {
        self.actor.iter().chain(&self.critic).chain(&self.log_std).map(|g| g.to_f64() * g.to_f64()).sum::<f64>().sqrt()
    }
    fn scale(&mut self, s: T) {
        for g in self.actor.iter_mut().chain(self.critic.iter_mut()).chain(self.log_std.iter_mut()) {
            *g = *g * s;
        }
    }
}

/// One minibatch as the loss sees it (row-major, `n` rows).
pub struct Batch<'a, T> {
    pub obs: &'a [T],
    /// The critic's inputs: `obs` itself, or `obs` then the privileged row.
    pub critic_obs: &'a [T],
    pub actions: &'a [T],
    pub old_log_prob: &'a [T],
    pub old_values: &'a [T],
    pub advantages: &'a [T],
    pub returns: &'a [T],
    pub old_mean: &'a [T],
    pub old_std: &'a [T],
    pub n: usize,
    /// The first `rollout_rows` rows come from the rollout, the rest are their mirror
    /// images (`n` without mirror augmentation). The statistics are kept per part.
    pub rollout_rows: usize,
    /// The action mirror (source joint, sign) for the mirror loss
    /// ([`PpoConfig::mirror_loss_coef`]); mirrored row `rollout_rows + r` is the image of row `r`.
    pub action_mirror: Option<(&'a [usize], &'a [f32])>,
    /// The anchor policy's mean action on each of the first `rollout_rows` rows
    /// ([`PpoConfig::anchor_coef`]); None: no anchor term.
    pub anchor_mean: Option<&'a [T]>,
}

#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct LossStats {
    pub total: f64,
    pub surrogate: f64,
    pub value: f64,
    pub entropy: f64,
    /// Mean KL(old || new) over the rollout's rows, over the mirrored rows, and over all.
    pub kl: f64,
    pub mirror_kl: f64,
    pub kl_all: f64,
    /// Share of rows whose gradient the clip (or the dual clip) stopped: of the rollout's
    /// rows, of the mirrored ones.
    pub clip_fraction: f64,
    pub mirror_clip_fraction: f64,
    /// The mirror loss before its coefficient (0 when off).
    pub mirror_loss: f64,
    /// The anchor loss before its coefficient (0 when off).
    pub anchor_loss: f64,
}

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// Gaussian log-density of `a` under N(mu, exp(ls)^2), summed over the action dims.
pub fn log_prob<T: Real>(a: &[T], mu: &[T], log_std: &[T]) -> T {
    let mut s = T::zero();
    for j in 0..a.len() {
        let z = (a[j] - mu[j]) / log_std[j].exp();
        s += T::from_f64(-0.5) * z * z - log_std[j] - T::from_f64(HALF_LN_2PI);
    }
    s
}

/// The PPO loss (rsl_rl's form) and its exact gradient.
///
/// `L = mean(max(-A r, -A clip(r, 1-e, 1+e))) + c_v mean(max((V-R)^2, (Vc-R)^2))
///      - c_e mean(entropy)`, with `r = exp(logp - logp_old)` and
/// `Vc = V_old + clip(V - V_old, -e, e)`.
pub fn ppo_loss<T: Real>(ac: &ActorCritic<T>, b: &Batch<T>, cfg: &PpoConfig) -> (LossStats, Grads<T>) {
    let (n, na) = (b.n, ac.act_dim());
    let inv_n = T::from_f64(1.0 / n as f64);
    let clip = T::from_f64(cfg.clip);
    let (actor_part, critic_part) = rayon::join(
        || {
            let (mu, cache) = ac.actor.forward(b.obs, n);
            let std: Vec<T> = ac.log_std.iter().map(|l| l.exp()).collect();
            let mut d_mu = vec![T::zero(); n * na];
            let mut d_ls = vec![T::zero(); na];
            // `kl` sums every row in order (the legacy rule's figure, bit for bit); the
            // rollout's rows are summed apart as well.
            let (mut surr, mut kl, mut clipped) = (0.0, 0.0, 0usize);
            let (mut kl_rollout, mut clipped_rollout) = (0.0, 0usize);
            for i in 0..n {
                if i == b.rollout_rows {
                    (kl_rollout, clipped_rollout) = (kl, clipped);
                }
                let (a, m) = (&b.actions[i * na..(i + 1) * na], &mu[i * na..(i + 1) * na]);
                let lp = log_prob(a, m, &ac.log_std);
                // The log-ratio is bounded so that exp cannot overflow to inf (and inf * 0 to NaN).
                let ratio = (lp - b.old_log_prob[i]).min(T::from_f64(40.0)).exp();
                let adv = b.advantages[i];
                let unclipped = -adv * ratio;
                let clipped_r = ratio.max(T::one() - clip).min(T::one() + clip);
                let clipped_v = -adv * clipped_r;
                let dual_cap = cfg.dual_clip > 0.0 && adv < T::zero() && unclipped.max(clipped_v) > -adv * T::from_f64(cfg.dual_clip);
                // Gradient flows only through the branch the max picks (ties: unclipped).
                let d_lp = if dual_cap {
                    surr += (-adv * T::from_f64(cfg.dual_clip)).to_f64();
                    clipped += 1;
                    T::zero()
                } else if unclipped >= clipped_v {
                    surr += unclipped.to_f64();
                    // A vanishing ratio (an action the policy has all but ruled out) would
                    // send subnormal floats through the backward pass, which x86 computes
                    // ~100x slower; its gradient is nil either way.
                    if ratio < T::from_f64(1e-20) {
                        T::zero()
                    } else {
                        -adv * ratio * inv_n
                    }
                } else {
                    surr += clipped_v.to_f64();
                    clipped += 1;
                    T::zero()
                };
                for j in 0..na {
                    let s2 = std[j] * std[j];
                    let diff = a[j] - m[j];
                    // d logp / d mu = (a - mu) / s^2; d logp / d log s = (a - mu)^2 / s^2 - 1
                    d_mu[i * na + j] = d_lp * diff / s2;
                    d_ls[j] += d_lp * (diff * diff / s2 - T::one());
                    let (mo, so) = (b.old_mean[i * na + j].to_f64(), b.old_std[i * na + j].to_f64());
                    let (mn, sn) = (m[j].to_f64(), std[j].to_f64());
                    kl += (sn / so).ln() + (so * so + (mo - mn).powi(2)) / (2.0 * sn * sn) - 0.5;
                }
            }
            if b.rollout_rows >= n {
                (kl_rollout, clipped_rollout) = (kl, clipped);
            }
            // The mirror loss: mean squared difference, over rows and joints, between each
            // mirrored row's mean and the mirror of its source row's mean. Its gradient
            // flows into both (rsl_rl holds the source's fixed; the full gradient pulls the
            // two towards each other and is checked by finite differences).
            let mut mirror_loss = 0.0;
            if let (Some((src, sign)), true) = (b.action_mirror, cfg.mirror_loss_coef > 0.0 && n > b.rollout_rows) {
                let rows = n - b.rollout_rows;
                let g = T::from_f64(2.0 * cfg.mirror_loss_coef / (rows * na) as f64);
                for r in 0..rows {
                    let i = b.rollout_rows + r;
                    for j in 0..na {
                        let s = T::from_f64(sign[j] as f64);
                        let diff = mu[i * na + j] - s * mu[r * na + src[j]];
                        mirror_loss += diff.to_f64() * diff.to_f64();
                        d_mu[i * na + j] += g * diff;
                        d_mu[r * na + src[j]] += -(g * s * diff);
                    }
                }
                mirror_loss /= (rows * na) as f64;
            }
            // The anchor loss: mean squared difference, over the rollout's rows and joints,
            // between the actor's mean and the frozen anchor's (no gradient into the anchor).
            let mut anchor_loss = 0.0;
            if let (Some(anchor), true) = (b.anchor_mean, cfg.anchor_coef > 0.0) {
                let rows = b.rollout_rows.min(n);
                assert_eq!(anchor.len(), rows * na, "one anchor mean per rollout row and joint");
                let g = T::from_f64(2.0 * cfg.anchor_coef / (rows * na) as f64);
                for (k, target) in anchor.iter().enumerate() {
                    let diff = mu[k] - *target;
                    anchor_loss += diff.to_f64() * diff.to_f64();
                    d_mu[k] += g * diff;
                }
                anchor_loss /= (rows * na) as f64;
            }
            // Entropy of a diagonal Gaussian: sum_j (log s_j + 0.5 ln(2 pi e)); its
            // gradient w.r.t. each log s_j is 1.
            let entropy: f64 = ac.log_std.iter().map(|l| l.to_f64() + HALF_LN_2PI + 0.5).sum();
            for g in &mut d_ls {
                *g += T::from_f64(-cfg.entropy_coef);
            }
            let mut g_actor = vec![T::zero(); ac.actor.params.len()];
            ac.actor.backward(&cache, &d_mu, &mut g_actor);
            let (nr, nm) = (b.rollout_rows.min(n), n - b.rollout_rows.min(n));
            let per = |x: f64, rows: usize| if rows == 0 { 0.0 } else { x / rows as f64 };
            let kls = [per(kl_rollout, nr), per(kl - kl_rollout, nm), kl / n as f64];
            let clips = [per(clipped_rollout as f64, nr), per((clipped - clipped_rollout) as f64, nm)];
            (surr / n as f64, kls, clips, [mirror_loss, anchor_loss], entropy, g_actor, d_ls)
        },
        || {
            let (v, cache) = ac.critic.forward(b.critic_obs, n);
            let mut d_v = vec![T::zero(); n];
            let mut vloss = 0.0;
            let cv = T::from_f64(cfg.value_coef);
            for i in 0..n {
                let (vi, vo, ret) = (v[i], b.old_values[i], b.returns[i]);
                let delta = vi - vo;
                let inside = delta > -clip && delta < clip;
                let vc = vo + delta.max(-clip).min(clip);
                let (l1, l2) = ((vi - ret) * (vi - ret), (vc - ret) * (vc - ret));
                let two = T::from_f64(2.0);
                d_v[i] = if l1 >= l2 {
                    vloss += l1.to_f64();
                    two * (vi - ret) * cv * inv_n
                } else {
                    vloss += l2.to_f64();
                    if inside {
                        two * (vc - ret) * cv * inv_n
                    } else {
                        T::zero()
                    }
                };
            }
            let mut g_critic = vec![T::zero(); ac.critic.params.len()];
            ac.critic.backward(&cache, &d_v, &mut g_critic);
            (vloss / n as f64, g_critic)
        },
    );
    let (surrogate, [kl, mirror_kl, kl_all], [clip_fraction, mirror_clip_fraction], [mirror_loss, anchor_loss], entropy, g_actor, g_ls) =
        actor_part;
    let (value, g_critic) = critic_part;
    let total = surrogate + cfg.value_coef * value - cfg.entropy_coef * entropy
        + cfg.mirror_loss_coef * mirror_loss
        + cfg.anchor_coef * anchor_loss;
    let stats = LossStats {
        total,
        surrogate,
        value,
        entropy,
        kl,
        mirror_kl,
        kl_all,
        clip_fraction,
        mirror_clip_fraction,
        mirror_loss,
        anchor_loss,
    };
    (stats, Grads { actor: g_actor, critic: g_critic, log_std: g_ls })
}

/// Generalised advantage estimation over a [steps, envs] rollout (rsl_rl's
/// `compute_returns`): `delta = r + gamma V' (1 - done) - V`,
/// `A = delta + gamma lambda (1 - done) A'`, `R = A + V`.
pub fn compute_gae(
    rewards: &[f32],
    dones: &[bool],
    values: &[f32],
    last_values: &[f32],
    envs: usize,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let steps = rewards.len() / envs;
    let mut adv = vec![0.0; rewards.len()];
    let mut ret = vec![0.0; rewards.len()];
    for (e, &last_value) in last_values.iter().enumerate().take(envs) {
        let mut next_adv = 0.0;
        let mut next_value = last_value;
        for t in (0..steps).rev() {
            let i = t * envs + e;
            let not_done = if dones[i] { 0.0 } else { 1.0 };
            let delta = rewards[i] + gamma * next_value * not_done - values[i];
            next_adv = delta + gamma * lambda * not_done * next_adv;
            adv[i] = next_adv;
            ret[i] = next_adv + values[i];
            next_value = values[i];
        }
    }
    (adv, ret)
}

/// Rollout storage for one iteration: [steps, envs], env-minor.
#[derive(Default)]
pub struct Rollout {
    pub envs: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub obs: Vec<f32>,
    /// The critic's inputs per row, [rows, critic_dim], for an asymmetric critic (empty:
    /// the critic sees `obs`).
    pub critic_obs: Vec<f32>,
    pub critic_dim: usize,
    pub actions: Vec<f32>,
    pub log_prob: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub dones: Vec<bool>,
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    /// Per row, whether the action the env executed was this policy's sample (`actions`);
    /// false where another policy drove (a handover episode's driver, `crate::handover`).
    /// Those rows get no advantage: the update learns nothing from another policy's
    /// choices. Empty: every row is the policy's.
    pub acted: Vec<bool>,
    /// Per row, the anchor policy's mean action ([`PpoConfig::anchor_checkpoint`]), laid out
    /// like `mean`. Empty: no anchor.
    pub anchor_mean: Vec<f32>,
}

impl Rollout {
    pub fn new(envs: usize, obs_dim: usize, act_dim: usize) -> Self {
        Self { envs, obs_dim, act_dim, critic_dim: obs_dim, ..Default::default() }
    }
    /// Storage for an asymmetric critic on `critic_dim` inputs.
    pub fn asymmetric(envs: usize, obs_dim: usize, critic_dim: usize, act_dim: usize) -> Self {
        Self { envs, obs_dim, act_dim, critic_dim, ..Default::default() }
    }
    /// The critic's inputs of every row.
    pub fn critic_inputs(&self) -> &[f32] {
        if self.critic_obs.is_empty() {
            &self.obs
        } else {
            &self.critic_obs
        }
    }
    pub fn clear(&mut self) {
        self.obs.clear();
        self.critic_obs.clear();
        self.actions.clear();
        self.log_prob.clear();
        self.values.clear();
        self.rewards.clear();
        self.dones.clear();
        self.mean.clear();
        self.std.clear();
        self.acted.clear();
        self.anchor_mean.clear();
    }
    pub fn len(&self) -> usize {
        self.values.len()
    }
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
}

/// Batch-normalise the advantages over the rows the policy acted on (`acted`; empty: all)
/// and give the other rows none, so they add nothing to the policy gradient.
pub fn normalize_advantages(adv: &mut [f32], acted: &[bool]) {
    assert!(acted.is_empty() || acted.len() == adv.len(), "one acted flag per row");
    let own = |i: usize| acted.is_empty() || acted[i];
    let rows: Vec<f64> = (0..adv.len()).filter(|&i| own(i)).map(|i| adv[i] as f64).collect();
    let n = rows.len() as f64;
    let mean = rows.iter().sum::<f64>() / n.max(1.0);
    let std = (rows.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    for (i, a) in adv.iter_mut().enumerate() {
        *a = if own(i) { ((*a as f64 - mean) / (std + 1e-8)) as f32 } else { 0.0 };
    }
}

/// What one `act` call returns for a batch of envs.
pub struct Acted {
    pub actions: Vec<f32>,
    pub mean: Vec<f32>,
    pub values: Vec<f32>,
    pub log_prob: Vec<f32>,
}

/// The left-right mirror in the space the networks see (normalised observations
/// `z = (x - offset) / divisor`, raw actions): for a signed permutation `x'_k = s_k x_p(k)`,
/// `z'_k = (s_k (divisor_p z_p + offset_p) - offset_k) / divisor_k`, exact for any
/// normaliser state. Rebuilt from the normaliser before every update.
#[derive(Clone, Debug)]
pub struct NormalizedMirror {
    obs_source: Vec<usize>,
    obs_scale: Vec<f32>,
    obs_shift: Vec<f32>,
    act_source: Vec<usize>,
    act_sign: Vec<f32>,
}

impl NormalizedMirror {
    /// `obs`/`act`: (source index, sign) of every mirrored value; `offset`/`divisor`: the
    /// normaliser's affine map.
    pub fn new(obs: (&[usize], &[f32]), act: (&[usize], &[f32]), offset: &[f32], divisor: &[f32]) -> Self {
        let (src, sign) = obs;
        assert!(src.len() == offset.len() && src.len() == divisor.len() && sign.len() == src.len());
        let obs_scale = (0..src.len()).map(|k| sign[k] * divisor[src[k]] / divisor[k]).collect();
        let obs_shift = (0..src.len()).map(|k| (sign[k] * offset[src[k]] - offset[k]) / divisor[k]).collect();
        Self { obs_source: src.to_vec(), obs_scale, obs_shift, act_source: act.0.to_vec(), act_sign: act.1.to_vec() }
    }
    /// Append the mirror of one normalised observation row.
    pub fn extend_obs(&self, z: &[f32], out: &mut Vec<f32>) {
        out.extend((0..self.obs_source.len()).map(|k| self.obs_scale[k] * z[self.obs_source[k]] + self.obs_shift[k]));
    }
    /// The action mirror as (source joint, sign) of every mirrored action.
    pub fn action_mirror(&self) -> (&[usize], &[f32]) {
        (&self.act_source, &self.act_sign)
    }
    /// Append the mirror of one action row.
    pub fn extend_action(&self, a: &[f32], out: &mut Vec<f32>) {
        out.extend((0..self.act_source.len()).map(|k| self.act_sign[k] * a[self.act_source[k]]));
    }
}

/// The mirrors an update needs: of the policy inputs, and of the critic's when it has
/// privileged ones (None: the critic sees the policy inputs).
pub struct Mirrors<'a> {
    pub obs: &'a NormalizedMirror,
    pub critic: Option<&'a NormalizedMirror>,
}

/// [`Ppo::mirror_rollout`]: the mirrored rows, laid out like [`Rollout`].
struct MirroredRollout {
    obs: Vec<f32>,
    /// Empty when the critic sees `obs`.
    critic_obs: Vec<f32>,
    actions: Vec<f32>,
    mean: Vec<f32>,
    values: Vec<f32>,
    log_prob: Vec<f32>,
    /// [`UpdateStats::mirror_error`].
    asymmetry: f64,
}

/// Rows per parallel forward chunk during rollouts.
const ACT_CHUNK: usize = 128;

/// PPO state: the network, its optimiser and the adaptive learning rate.
#[derive(Clone, Debug)]
pub struct Ppo {
    pub cfg: PpoConfig,
    pub ac: ActorCritic<f32>,
    pub adam_actor: Adam,
    pub adam_critic: Adam,
    pub adam_log_std: Adam,
    pub learning_rate: f64,
}

#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct UpdateStats {
    pub surrogate: f64,
    pub value: f64,
    pub entropy: f64,
    pub kl: f64,
    pub clip_fraction: f64,
    /// With mirror augmentation: the mirrored rows' KL and clip fraction, and how far
    /// the policy is from symmetric at the update's start: the RMS over rows and joints of
    /// `(mu(M o) - M mu(o)) / std`, in action standard deviations (0 without).
    pub mirror_kl: f64,
    pub mirror_clip_fraction: f64,
    pub mirror_error: f64,
    pub mirror_loss: f64,
    /// The anchor loss before its coefficient, a minibatch mean (0 without an anchor).
    pub anchor_loss: f64,
    pub grad_norm: f64,
    /// Learning rate after the update (KL-adapted per minibatch).
    pub learning_rate: f64,
    pub lr_min_seen: f64,
    pub lr_max_seen: f64,
    pub mean_std: f64,
}

impl Ppo {
    /// A fresh actor-critic; the critic on `critic_dim` inputs (= `obs_dim` unless it
    /// has privileged ones).
    pub fn new(cfg: PpoConfig, obs_dim: usize, critic_dim: usize, act_dim: usize, rng: &mut impl Rng) -> Self {
        let mut ac = ActorCritic::asymmetric(obs_dim, critic_dim, act_dim, &cfg.hidden, cfg.init_std, rng);
        if cfg.init == WeightInit::TorchDefault {
            ac.actor = Mlp::torch_default(&ac.actor.dims, rng);
            ac.critic = Mlp::torch_default(&ac.critic.dims, rng);
        }
        Self {
            adam_actor: Adam::new(ac.actor.params.len()),
            adam_critic: Adam::new(ac.critic.params.len()),
            adam_log_std: Adam::new(ac.log_std.len()),
            learning_rate: cfg.learning_rate,
            cfg,
            ac,
        }
    }

    /// Sample actions for `n` normalised observations; also the values (of
    /// `critic_obs`, the critic's inputs, when they are not the observations), means and
    /// log-probs the update needs. Rows are split across cores.
    pub fn act(&self, obs: &[f32], critic_obs: Option<&[f32]>, n: usize, rng: &mut impl Rng) -> Acted {
        let na = self.ac.act_dim();
        let mean = self.act_mean(obs);
        let values = self.values(critic_obs.unwrap_or(obs));
        debug_assert_eq!((mean.len(), values.len()), (n * na, n));
        let std: Vec<f32> = self.ac.log_std.iter().map(|l| l.exp()).collect();
        let mut actions = mean.clone();
        for (i, a) in actions.iter_mut().enumerate() {
            let z: f32 = StandardNormal.sample(rng);
            *a += std[i % na] * z;
        }
        let log_prob = (0..n).map(|i| log_prob(&actions[i * na..(i + 1) * na], &mean[i * na..(i + 1) * na], &self.ac.log_std)).collect();
        Acted { actions, mean, values, log_prob }
    }

    /// Deterministic actions (the policy mean), as exported.
    pub fn act_mean(&self, obs: &[f32]) -> Vec<f32> {
        let od = self.ac.obs_dim();
        obs.par_chunks(ACT_CHUNK * od).flat_map_iter(|x| self.ac.actor.predict(x, x.len() / od)).collect()
    }

    /// Values of rows of the critic's inputs.
    pub fn values(&self, critic_obs: &[f32]) -> Vec<f32> {
        let cd = self.ac.critic_dim();
        critic_obs.par_chunks(ACT_CHUNK * cd).flat_map_iter(|x| self.ac.critic.predict(x, x.len() / cd)).collect()
    }

    /// The mirror image of every rollout row and what the rollout's policy (the current
    /// one: called before the update's first step) makes of it. The mirrored robot taking
    /// the mirrored action is as good as the original under a symmetric task, so it shares
    /// the original's advantage and return; its ratio is taken against its own old
    /// probability pi_old(M a | M o) (rsl_rl reuses pi_old(a | o), which equals it only for
    /// a policy that is already symmetric: fine-tuned from an asymmetric one, most mirrored
    /// rows would start far outside the clip range and teach nothing).
    fn mirror_rollout(&self, ro: &Rollout, m: &Mirrors) -> MirroredRollout {
        let (od, na, n) = (ro.obs_dim, ro.act_dim, ro.len());
        let (mut obs, mut actions) = (Vec::with_capacity(ro.obs.len()), Vec::with_capacity(ro.actions.len()));
        for i in 0..n {
            m.obs.extend_obs(&ro.obs[i * od..(i + 1) * od], &mut obs);
            m.obs.extend_action(&ro.actions[i * na..(i + 1) * na], &mut actions);
        }
        let mut critic_obs = Vec::new();
        if let (Some(mc), false) = (m.critic, ro.critic_obs.is_empty()) {
            let cd = ro.critic_dim;
            critic_obs.reserve(ro.critic_obs.len());
            for i in 0..n {
                mc.extend_obs(&ro.critic_obs[i * cd..(i + 1) * cd], &mut critic_obs);
            }
        }
        let mean = self.act_mean(&obs);
        let values = self.values(if critic_obs.is_empty() { &obs } else { &critic_obs });
        let log_prob = (0..n).map(|i| log_prob(&actions[i * na..(i + 1) * na], &mean[i * na..(i + 1) * na], &self.ac.log_std)).collect();
        let mut mirrored_mean = Vec::with_capacity(na);
        let mut sq = 0.0;
        for i in 0..n {
            mirrored_mean.clear();
            m.obs.extend_action(&ro.mean[i * na..(i + 1) * na], &mut mirrored_mean);
            for j in 0..na {
                sq += ((mean[i * na + j] - mirrored_mean[j]) as f64 / self.ac.log_std[j].exp() as f64).powi(2);
            }
        }
        let asymmetry = (sq / (n * na).max(1) as f64).sqrt();
        MirroredRollout { obs, critic_obs, actions, mean, values, log_prob, asymmetry }
    }

    /// The update: GAE, batch-normalised advantages, `epochs` x `minibatches`
    /// passes in random order, KL-adaptive rate per minibatch (rsl_rl's rule:
    /// KL > 2 target -> lr / 1.5, KL < target / 2 -> lr * 1.5, within bounds),
    /// global gradient-norm clipping, Adam. With `mirror` (and `cfg.mirror_augmentation`)
    /// every minibatch is followed by its mirror image in the same gradient step.
    pub fn update(&mut self, ro: &Rollout, last_values: &[f32], mirror: Option<&Mirrors>, rng: &mut impl Rng) -> UpdateStats {
        let (od, na, n) = (ro.obs_dim, ro.act_dim, ro.len());
        let (asymmetric, cd) = (!ro.critic_obs.is_empty(), ro.critic_dim);
        assert!(!asymmetric || mirror.is_none_or(|m| m.critic.is_some()), "an asymmetric critic's rows need the critic's mirror");
        let (mut adv, returns) =
            compute_gae(&ro.rewards, &ro.dones, &ro.values, last_values, ro.envs, self.cfg.gamma as f32, self.cfg.lambda as f32);
        normalize_advantages(&mut adv, &ro.acted);
        let mirrored = mirror.filter(|_| self.cfg.mirror_augmentation).map(|m| self.mirror_rollout(ro, m));
        let mb = n / self.cfg.minibatches;
        let mut stats = UpdateStats { lr_min_seen: self.learning_rate, lr_max_seen: self.learning_rate, ..Default::default() };
        let mut passes = 0.0;
        // Gather buffers reused across minibatches.
        let (mut g_obs, mut g_act, mut g_lp, mut g_val, mut g_adv, mut g_ret, mut g_mu, mut g_std) =
            (vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
        let mut g_cobs: Vec<f32> = vec![];
        let mut g_anchor: Vec<f32> = vec![];
        let anchored = self.cfg.anchor_coef > 0.0;
        assert!(!anchored || ro.anchor_mean.len() == n * na, "an anchored update needs the anchor's mean on every rollout row");
        for _ in 0..self.cfg.epochs {
            let mut perm: Vec<usize> = (0..n).collect();
            for i in (1..n).rev() {
                perm.swap(i, rng.random_range(0..=i));
            }
            for chunk in perm.chunks(mb).take(self.cfg.minibatches) {
                g_obs.clear();
                g_cobs.clear();
                g_act.clear();
                g_lp.clear();
                g_val.clear();
                g_adv.clear();
                g_ret.clear();
                g_mu.clear();
                g_std.clear();
                g_anchor.clear();
                for &i in chunk {
                    if anchored {
                        g_anchor.extend_from_slice(&ro.anchor_mean[i * na..(i + 1) * na]);
                    }
                    g_obs.extend_from_slice(&ro.obs[i * od..(i + 1) * od]);
                    if asymmetric {
                        g_cobs.extend_from_slice(&ro.critic_obs[i * cd..(i + 1) * cd]);
                    }
                    g_act.extend_from_slice(&ro.actions[i * na..(i + 1) * na]);
                    g_mu.extend_from_slice(&ro.mean[i * na..(i + 1) * na]);
                    g_std.extend_from_slice(&ro.std[i * na..(i + 1) * na]);
                    g_lp.push(ro.log_prob[i]);
                    g_val.push(ro.values[i]);
                    g_adv.push(adv[i]);
                    g_ret.push(returns[i]);
                }
                if let Some(mi) = &mirrored {
                    for &i in chunk {
                        g_obs.extend_from_slice(&mi.obs[i * od..(i + 1) * od]);
                        if asymmetric {
                            g_cobs.extend_from_slice(&mi.critic_obs[i * cd..(i + 1) * cd]);
                        }
                        g_act.extend_from_slice(&mi.actions[i * na..(i + 1) * na]);
                        g_mu.extend_from_slice(&mi.mean[i * na..(i + 1) * na]);
                        g_std.extend_from_slice(&ro.std[i * na..(i + 1) * na]);
                        g_lp.push(mi.log_prob[i]);
                        g_val.push(mi.values[i]);
                        g_adv.push(adv[i]);
                        g_ret.push(returns[i]);
                    }
                }
                let batch = Batch {
                    obs: &g_obs,
                    critic_obs: if asymmetric { &g_cobs } else { &g_obs },
                    actions: &g_act,
                    old_log_prob: &g_lp,
                    old_values: &g_val,
                    advantages: &g_adv,
                    returns: &g_ret,
                    old_mean: &g_mu,
                    old_std: &g_std,
                    n: g_lp.len(),
                    rollout_rows: chunk.len(),
                    action_mirror: mirror.map(|m| m.obs.action_mirror()),
                    anchor_mean: anchored.then_some(&g_anchor[..]),
                };
                let (ls, mut grads) = ppo_loss(&self.ac, &batch, &self.cfg);
                // KL-adaptive learning rate, before the step (as rsl_rl).
                let kl = match self.cfg.kl_rows {
                    KlRows::Rollout => ls.kl,
                    KlRows::RolloutAndMirrored => ls.kl_all,
                };
                if self.cfg.desired_kl > 0.0 {
                    if kl > 2.0 * self.cfg.desired_kl {
                        self.learning_rate = (self.learning_rate / 1.5).max(self.cfg.lr_min);
                    } else if kl < self.cfg.desired_kl / 2.0 && kl > 0.0 {
                        self.learning_rate = (self.learning_rate * 1.5).min(self.cfg.lr_max);
                    }
                }
                stats.lr_min_seen = stats.lr_min_seen.min(self.learning_rate);
                stats.lr_max_seen = stats.lr_max_seen.max(self.learning_rate);
                let norm = grads.norm();
                if norm > self.cfg.max_grad_norm {
                    grads.scale((self.cfg.max_grad_norm / (norm + 1e-6)) as f32);
                }
                let lr = self.learning_rate as f32;
                self.adam_actor.step(&mut self.ac.actor.params, &grads.actor, lr);
                self.adam_critic.step(&mut self.ac.critic.params, &grads.critic, lr);
                self.adam_log_std.step(&mut self.ac.log_std, &grads.log_std, lr);
                stats.surrogate += ls.surrogate;
                stats.value += ls.value;
                stats.entropy += ls.entropy;
                stats.kl += ls.kl;
                stats.clip_fraction += ls.clip_fraction;
                stats.mirror_kl += ls.mirror_kl;
                stats.mirror_clip_fraction += ls.mirror_clip_fraction;
                stats.mirror_loss += ls.mirror_loss;
                stats.anchor_loss += ls.anchor_loss;
                stats.grad_norm += norm;
                passes += 1.0;
            }
        }
        for v in [
            &mut stats.surrogate,
            &mut stats.value,
            &mut stats.entropy,
            &mut stats.kl,
            &mut stats.clip_fraction,
            &mut stats.mirror_kl,
            &mut stats.mirror_clip_fraction,
            &mut stats.mirror_loss,
            &mut stats.anchor_loss,
            &mut stats.grad_norm,
        ] {
            *v /= passes;
        }
        stats.mirror_error = mirrored.as_ref().map_or(0.0, |m| m.asymmetry);
        stats.learning_rate = self.learning_rate;
        stats.mean_std = self.ac.log_std.iter().map(|l| (l.exp()) as f64).sum::<f64>() / na as f64;
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advantages_normalise_over_the_policys_own_rows_only() {
        let raw = [1.0f32, -2.0, 3.0, 10.0, 0.5];
        let mut all = raw;
        normalize_advantages(&mut all, &[]);
        let mean = all.iter().sum::<f32>() / 5.0;
        assert!(mean.abs() < 1e-6, "empty mask: every row, mean 0 ({all:?})");
        let mut masked = raw;
        normalize_advantages(&mut masked, &[true, true, true, false, true]);
        assert_eq!(masked[3], 0.0, "a row another policy drove gets no advantage");
        let mut own = [1.0f32, -2.0, 3.0, 0.5];
        normalize_advantages(&mut own, &[]);
        assert_eq!([masked[0], masked[1], masked[2], masked[4]], own, "the rest as if the driven row were not there");
    }

    #[test]
    fn gae_on_a_known_sequence() {
        // One env, 3 steps, done at t=1: the episode boundary cuts the recursion.
        let (g, l) = (0.9f32, 0.5f32);
        let rewards = [1.0, 2.0, 3.0];
        let values = [0.5, 1.0, 1.5];
        let dones = [false, true, false];
        let (adv, ret) = compute_gae(&rewards, &dones, &values, &[2.0], 1, g, l);
        let d2 = 3.0 + g * 2.0 - 1.5;
        let d1 = 2.0 - 1.0;
        let d0 = 1.0 + g * 1.0 - 0.5;
        let a2 = d2;
        let a1 = d1;
        let a0 = d0 + g * l * a1;
        for (x, y) in adv.iter().zip([a0, a1, a2]) {
            assert!((x - y).abs() < 1e-6, "{adv:?}");
        }
        assert!((ret[0] - (a0 + 0.5)).abs() < 1e-6);
    }
}
