//! Finite-difference check of the whole PPO loss (surrogate + value + entropy) with
//! respect to every parameter group: actor MLP, critic MLP, log std. Run in f64 on
//! a small network, with samples on both sides of the ratio clip and of the value
//! clip, so every branch of the hand-written backward pass is exercised.

use loco_train::ppo::{log_prob, ppo_loss, ActorCritic, Batch, PpoConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Data {
    obs: Vec<f64>,
    /// The critic's inputs: `obs`, or `obs` then extra (privileged) columns.
    critic_obs: Vec<f64>,
    actions: Vec<f64>,
    old_lp: Vec<f64>,
    old_v: Vec<f64>,
    adv: Vec<f64>,
    ret: Vec<f64>,
    old_mu: Vec<f64>,
    old_std: Vec<f64>,
    /// An anchor policy's means on the rollout rows (`[ppo] anchor_coef`).
    anchor_mu: Vec<f64>,
    n: usize,
}

fn data(ac: &ActorCritic<f64>, n: usize, rng: &mut ChaCha8Rng) -> Data {
    let (od, na) = (ac.obs_dim(), ac.act_dim());
    let obs: Vec<f64> = (0..n * od).map(|_| rng.random_range(-2.0..2.0)).collect();
    let extra = ac.critic_dim() - od;
    let mut critic_obs = Vec::with_capacity(n * ac.critic_dim());
    for i in 0..n {
        critic_obs.extend_from_slice(&obs[i * od..(i + 1) * od]);
        critic_obs.extend((0..extra).map(|_| rng.random_range(-2.0..2.0)));
    }
    let mu = ac.actor.predict(&obs, n);
    let v = ac.critic.predict(&critic_obs, n);
    let std: Vec<f64> = ac.log_std.iter().map(|l| l.exp()).collect();
    let actions: Vec<f64> = (0..n * na).map(|i| mu[i] + std[i % na] * rng.random_range(-1.5..1.5)).collect();
    // Old log-probs shifted per sample so ratios land inside and outside [0.8, 1.2].
    let old_lp: Vec<f64> = (0..n)
        .map(|i| log_prob(&actions[i * na..(i + 1) * na], &mu[i * na..(i + 1) * na], &ac.log_std) + rng.random_range(-0.6..0.6))
        .collect();
    // Old values shifted so that value clipping is active for some samples.
    let old_v: Vec<f64> = v.iter().map(|x| x + rng.random_range(-0.5..0.5)).collect();
    let adv: Vec<f64> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
    let ret: Vec<f64> = v.iter().map(|x| x + rng.random_range(-1.0..1.0)).collect();
    let old_mu = mu.iter().map(|m| m + rng.random_range(-0.1..0.1)).collect();
    let old_std = (0..n * na).map(|i| std[i % na] * 1.1).collect();
    let anchor_mu = mu.iter().map(|m| m + rng.random_range(-0.5..0.5)).collect();
    Data { obs, critic_obs, actions, old_lp, old_v, adv, ret, old_mu, old_std, anchor_mu, n }
}

fn loss(ac: &ActorCritic<f64>, d: &Data, cfg: &PpoConfig) -> f64 {
    ppo_loss(ac, &batch(d, cfg), cfg).0.total
}

/// With `cfg.mirror_loss_coef`, the batch's second half stands for the mirror images of its
/// first (any rows do for the derivative) under a 3-joint signed permutation.
const ACTION_MIRROR: ([usize; 3], [f32; 3]) = ([1, 0, 2], [1.0, 1.0, -1.0]);

fn batch<'a>(d: &'a Data, cfg: &PpoConfig) -> Batch<'a, f64> {
    let mirrored = cfg.mirror_loss_coef > 0.0;
    let rollout_rows = if mirrored { d.n / 2 } else { d.n };
    let na = d.anchor_mu.len() / d.n;
    Batch {
        obs: &d.obs,
        critic_obs: &d.critic_obs,
        actions: &d.actions,
        old_log_prob: &d.old_lp,
        old_values: &d.old_v,
        advantages: &d.adv,
        returns: &d.ret,
        old_mean: &d.old_mu,
        old_std: &d.old_std,
        n: d.n,
        rollout_rows,
        action_mirror: mirrored.then_some((&ACTION_MIRROR.0[..], &ACTION_MIRROR.1[..])),
        anchor_mean: (cfg.anchor_coef > 0.0).then_some(&d.anchor_mu[..rollout_rows * na]),
    }
}

#[test]
fn ppo_loss_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let cfg = PpoConfig::default();
    let ac: ActorCritic<f64> = ActorCritic::new(6, 3, &[8, 7, 5], 0.8, &mut rng);
    finite_difference_check(ac, &cfg, &mut rng);
}

/// The critic on the actor's 6 inputs and 4 privileged ones (`[ppo] privileged_critic`):
/// each network differentiates through its own inputs.
#[test]
fn an_asymmetric_critics_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let cfg = PpoConfig::default();
    let ac: ActorCritic<f64> = ActorCritic::asymmetric(6, 10, 3, &[8, 7, 5], 0.8, &mut rng);
    finite_difference_check(ac, &cfg, &mut rng);
}

/// The mirror loss (`[ppo] mirror_loss_coef`) adds its exact gradient; the statistics are
/// split between the rollout's rows and the mirrored ones.
#[test]
fn the_mirror_loss_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let cfg = PpoConfig { mirror_augmentation: true, mirror_loss_coef: 0.7, ..PpoConfig::default() };
    let ac: ActorCritic<f64> = ActorCritic::new(6, 3, &[8, 7, 5], 0.8, &mut rng);
    let d = data(&ac, 40, &mut rng);
    let (with, _) = ppo_loss(&ac, &batch(&d, &cfg), &cfg);
    let (without, _) = ppo_loss(&ac, &batch(&d, &PpoConfig::default()), &PpoConfig::default());
    assert!(with.mirror_loss > 0.0 && without.mirror_loss == 0.0);
    assert!(
        (with.total - with.surrogate - with.value * cfg.value_coef + cfg.entropy_coef * with.entropy - 0.7 * with.mirror_loss).abs() < 1e-9
    );
    // Over all rows the KL is the two halves' mean; unmirrored, `kl` is over all rows.
    assert!((with.kl_all - (with.kl + with.mirror_kl) / 2.0).abs() < 1e-9, "{with:?}");
    assert!((without.kl - without.kl_all).abs() < 1e-12 && without.mirror_kl == 0.0);
    finite_difference_check(ac, &cfg, &mut rng);
}

/// The anchor loss (`[ppo] anchor_coef`) adds its exact gradient, on the rollout's rows
/// only when the batch also carries mirrored ones; it is nil at the anchor itself.
#[test]
fn the_anchor_loss_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let anchored = |coef: f64, mirror: bool| PpoConfig {
        anchor_checkpoint: Some("anchor.bin".into()),
        anchor_coef: coef,
        mirror_augmentation: mirror,
        mirror_loss_coef: if mirror { 0.3 } else { 0.0 },
        ..PpoConfig::default()
    };
    let ac: ActorCritic<f64> = ActorCritic::new(6, 3, &[8, 7, 5], 0.8, &mut rng);
    let mut d = data(&ac, 40, &mut rng);
    let cfg = anchored(0.9, false);
    let (with, _) = ppo_loss(&ac, &batch(&d, &cfg), &cfg);
    let (without, _) = ppo_loss(&ac, &batch(&d, &PpoConfig::default()), &PpoConfig::default());
    assert!(with.anchor_loss > 0.0 && without.anchor_loss == 0.0);
    assert!((with.total - without.total - 0.9 * with.anchor_loss).abs() < 1e-9, "{with:?} {without:?}");
    let at_anchor = ac.actor.predict(&d.obs, d.n);
    d.anchor_mu = at_anchor;
    assert!(ppo_loss(&ac, &batch(&d, &cfg), &cfg).0.anchor_loss < 1e-20);
    finite_difference_check(ac.clone(), &cfg, &mut rng);
    finite_difference_check(ac, &anchored(0.9, true), &mut rng);
}

/// An anchor needs its weight and a weight its anchor.
#[test]
fn an_anchor_without_its_weight_or_a_weight_without_its_anchor_is_refused() {
    let e = PpoConfig { anchor_coef: 0.5, ..PpoConfig::default() }.validate().unwrap_err();
    assert!(e.contains("anchor_checkpoint"), "{e}");
    let e = PpoConfig { anchor_checkpoint: Some("a.bin".into()), ..PpoConfig::default() }.validate().unwrap_err();
    assert!(e.contains("anchor_coef"), "{e}");
    let e =
        PpoConfig { anchor_checkpoint: Some("a.bin".into()), anchor_coef: f64::INFINITY, ..PpoConfig::default() }.validate().unwrap_err();
    assert!(e.contains("anchor_coef"), "{e}");
    PpoConfig { anchor_checkpoint: Some("a.bin".into()), anchor_coef: 0.5, ..PpoConfig::default() }.validate().unwrap();
}

/// A critic widened with zero weights on new inputs computes the values it did.
#[test]
fn a_widened_critic_keeps_its_values() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let ac: ActorCritic<f64> = ActorCritic::new(6, 3, &[8, 7], 0.8, &mut rng);
    let wide = ac.clone().with_wider_critic(4);
    assert_eq!((wide.critic_dim(), wide.actor.params.len()), (10, ac.actor.params.len()));
    let d = data(&wide, 20, &mut rng);
    assert_eq!(ac.critic.predict(&d.obs, 20), wide.critic.predict(&d.critic_obs, 20));
}

fn finite_difference_check(mut ac: ActorCritic<f64>, cfg: &PpoConfig, rng: &mut ChaCha8Rng) {
    let cfg = cfg.clone();
    // Larger output gain than training's init so the actor gradient is not tiny.
    for p in ac.actor.params.iter_mut() {
        *p *= 3.0;
    }
    let d = data(&ac, 40, rng);
    let (stats, g) = ppo_loss(&ac, &batch(&d, &cfg), &cfg);
    assert!(stats.clip_fraction > 0.05 && stats.clip_fraction < 0.95, "clip fraction {}: both branches needed", stats.clip_fraction);

    let h = 1e-6;
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    let mut check = |name: &str, analytic: f64, numeric: f64| {
        let err = (analytic - numeric).abs() / (analytic.abs() + numeric.abs()).max(1e-6);
        assert!(err < 1e-4, "{name}: analytic {analytic:e} vs finite difference {numeric:e} (rel err {err:e})");
        worst = worst.max(err);
        checked += 1;
    };
    for k in 0..ac.actor.params.len() {
        let mut p = ac.clone();
        p.actor.params[k] += h;
        let up = loss(&p, &d, &cfg);
        p.actor.params[k] -= 2.0 * h;
        let down = loss(&p, &d, &cfg);
        check(&format!("actor[{k}]"), g.actor[k], (up - down) / (2.0 * h));
    }
    for k in 0..ac.critic.params.len() {
        let mut p = ac.clone();
        p.critic.params[k] += h;
        let up = loss(&p, &d, &cfg);
        p.critic.params[k] -= 2.0 * h;
        let down = loss(&p, &d, &cfg);
        check(&format!("critic[{k}]"), g.critic[k], (up - down) / (2.0 * h));
    }
    for k in 0..ac.log_std.len() {
        let mut p = ac.clone();
        p.log_std[k] += h;
        let up = loss(&p, &d, &cfg);
        p.log_std[k] -= 2.0 * h;
        let down = loss(&p, &d, &cfg);
        check(&format!("log_std[{k}]"), g.log_std[k], (up - down) / (2.0 * h));
    }
    assert_eq!(checked, ac.num_params());
    eprintln!("checked {checked} parameters, worst relative error {worst:e}");
}

#[test]
fn f32_gradient_agrees_with_f64() {
    // The training core runs in f32: its gradient equals the f64 one to float precision.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let cfg = PpoConfig::default();
    let ac64: ActorCritic<f64> = ActorCritic::new(6, 3, &[8, 8], 0.8, &mut rng);
    let d = data(&ac64, 32, &mut rng);
    let g64 = ppo_loss(&ac64, &batch(&d, &PpoConfig::default()), &cfg).1;
    let ac32: ActorCritic<f32> = ac64.cast();
    let c = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let (obs, act, lp, ov, adv, ret, om, os) =
        (c(&d.obs), c(&d.actions), c(&d.old_lp), c(&d.old_v), c(&d.adv), c(&d.ret), c(&d.old_mu), c(&d.old_std));
    let b32 = Batch {
        obs: &obs,
        critic_obs: &obs,
        actions: &act,
        old_log_prob: &lp,
        old_values: &ov,
        advantages: &adv,
        returns: &ret,
        old_mean: &om,
        old_std: &os,
        n: d.n,
        rollout_rows: d.n,
        action_mirror: None,
        anchor_mean: None,
    };
    let g32 = ppo_loss(&ac32, &b32, &cfg).1;
    let scale = g64.norm();
    let diff: f64 = g64
        .actor
        .iter()
        .zip(&g32.actor)
        .chain(g64.critic.iter().zip(&g32.critic))
        .map(|(a, b)| (a - *b as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(diff / scale < 1e-4, "f32 gradient off by {}", diff / scale);
}

#[test]
fn dual_clip_caps_a_negative_advantage_with_a_huge_ratio() {
    // One sample whose action the old policy all but ruled out (old log-prob 30 below the
    // current one: ratio e^30) and whose advantage is negative: plain PPO's loss and actor
    // gradient grow with the ratio; dual-clip caps the loss at 3 |A| and drops its gradient.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let ac: ActorCritic<f64> = ActorCritic::new(6, 3, &[8, 7, 5], 0.8, &mut rng);
    let mut d = data(&ac, 1, &mut rng);
    let mu = ac.actor.predict(&d.obs, 1);
    d.old_lp[0] = log_prob(&d.actions, &mu, &ac.log_std) - 30.0;
    d.adv[0] = -1.0;
    let plain = ppo_loss(&ac, &batch(&d, &PpoConfig::default()), &PpoConfig::default());
    let dual = ppo_loss(&ac, &batch(&d, &PpoConfig::default()), &PpoConfig { dual_clip: 3.0, ..PpoConfig::default() });
    assert!(plain.0.surrogate > 1e12, "{}", plain.0.surrogate);
    assert!(plain.1.actor.iter().map(|g| g.abs()).sum::<f64>() > 1e6);
    assert!((dual.0.surrogate - 3.0).abs() < 1e-12, "{}", dual.0.surrogate);
    assert!(dual.1.actor.iter().all(|&g| g == 0.0), "no actor gradient from the capped sample");
    // Positive advantages are untouched (the ordinary clip already bounds them).
    d.adv[0] = 1.0;
    let (p, q) = (
        ppo_loss(&ac, &batch(&d, &PpoConfig::default()), &PpoConfig::default()),
        ppo_loss(&ac, &batch(&d, &PpoConfig::default()), &PpoConfig { dual_clip: 3.0, ..PpoConfig::default() }),
    );
    assert_eq!(p.0.surrogate, q.0.surrogate);
}
