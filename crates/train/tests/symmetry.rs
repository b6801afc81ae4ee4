//! Mirror augmentation (`[ppo] mirror_augmentation`): the mirror applied to normalised
//! observations equals normalising the mirrored raw observation, and an update with it
//! trains on both images, each against its own probability under the rollout's policy.
use loco_policy::symmetry::{action_mirror, observation_mirror};
use loco_policy::OBS_DIM;
use loco_train::normalizer::Normalizer;
use loco_train::ppo::{ppo_loss, Batch, Mirrors, NormalizedMirror, Ppo, PpoConfig, Rollout};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn raw_rows(rows: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    // Deliberately asymmetric statistics: offsets and spreads differ between a value and its mirror.
    (0..rows * OBS_DIM).map(|k| (k % OBS_DIM) as f32 * 0.01 + rng.random_range(-1.0..1.0) * (1.0 + (k % 7) as f32)).collect()
}

fn mirror_of(n: &Normalizer) -> NormalizedMirror {
    let (offset, divisor) = n.affine();
    let (o, a) = (observation_mirror(), action_mirror());
    NormalizedMirror::new((&o.source, &o.sign), (&a.source, &a.sign), &offset, &divisor)
}

#[test]
fn mirroring_normalised_rows_equals_normalising_mirrored_rows() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let x = raw_rows(64, &mut rng);
    let mut n = Normalizer::new(OBS_DIM);
    n.update(&x, 64);
    let m = mirror_of(&n);
    let mirror = observation_mirror();
    for r in 0..4 {
        let row = &x[r * OBS_DIM..(r + 1) * OBS_DIM];
        let mut z = row.to_vec();
        n.apply(&mut z);
        let mut got = vec![];
        m.extend_obs(&z, &mut got);
        let mut want = mirror.applied(row);
        n.apply(&mut want);
        for k in 0..OBS_DIM {
            assert!((got[k] - want[k]).abs() < 1e-4, "row {r} value {k}: {} vs {}", got[k], want[k]);
        }
    }
    let a: Vec<f32> = (0..12).map(|j| j as f32).collect();
    let mut got = vec![];
    m.extend_action(&a, &mut got);
    assert_eq!(got, action_mirror().applied(&a));
}

fn rollout(ppo: &Ppo, rng: &mut ChaCha8Rng) -> Rollout {
    let (envs, steps) = (16, 8);
    let mut ro = Rollout::new(envs, OBS_DIM, 12);
    for _ in 0..steps {
        let obs: Vec<f32> = (0..envs * OBS_DIM).map(|_| rng.random_range(-1.0..1.0)).collect();
        let acted = ppo.act(&obs, None, envs, rng);
        ro.obs.extend_from_slice(&obs);
        ro.actions.extend_from_slice(&acted.actions);
        ro.log_prob.extend_from_slice(&acted.log_prob);
        ro.values.extend_from_slice(&acted.values);
        ro.mean.extend_from_slice(&acted.mean);
        for _ in 0..envs {
            ro.std.extend(ppo.ac.log_std.iter().map(|l| l.exp()));
        }
        ro.rewards.extend((0..envs).map(|_| rng.random_range(-1.0..1.0f32)));
        ro.dones.extend((0..envs).map(|_| false));
    }
    ro
}

#[test]
fn an_update_with_mirror_augmentation_trains_on_both_images() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let cfg = PpoConfig { hidden: vec![32, 32], epochs: 1, minibatches: 1, desired_kl: 0.0, ..PpoConfig::default() };
    let ppo0 = Ppo::new(cfg.clone(), OBS_DIM, OBS_DIM, 12, &mut rng);
    let ro = rollout(&ppo0, &mut rng);
    let last = vec![0.0; ro.envs];
    let m = mirror_of(&Normalizer::new(OBS_DIM));
    let mirrors = Mirrors { obs: &m, critic: None };
    let run = |mirror_augmentation: bool, mirror: Option<&Mirrors>, epochs: usize| {
        let mut p = ppo0.clone();
        p.cfg.mirror_augmentation = mirror_augmentation;
        p.cfg.epochs = epochs;
        let stats = p.update(&ro, &last, mirror, &mut ChaCha8Rng::seed_from_u64(9));
        (p, stats)
    };
    let (plain, s_plain) = run(false, None, 1);
    let (ignored, _) = run(false, Some(&mirrors), 1);
    let (mirrored, s_mirrored) = run(true, Some(&mirrors), 1);
    // Off unless the config asks for it, even when a mirror is given.
    assert_eq!(plain.ac.actor.params, ignored.ac.actor.params);
    // On: a different step, from a batch twice as large.
    assert_ne!(plain.ac.actor.params, mirrored.ac.actor.params);
    // One minibatch, measured before its step: KL exactly 0 on the mirror images too, whose
    // old distribution is the rollout policy's at the mirrored observation.
    assert_eq!((s_plain.kl, s_mirrored.kl), (0.0, 0.0));
    // And their ratio starts at 1: a clip fraction of 0 before any step.
    assert_eq!(s_mirrored.clip_fraction, 0.0);
    // Asymmetry of the critic on the rollout, |V(M o) - V(o)|^2: trained on both images
    // it learns the same value for a state and its mirror; trained on one it need not.
    // (The actor's counterpart is bounded by the clipped ratio, so the critic shows it.)
    let asym = |p: &Ppo| {
        let (z, rows) = (&ro.obs[..], ro.len());
        let mut zm = vec![];
        for r in 0..rows {
            m.extend_obs(&z[r * OBS_DIM..(r + 1) * OBS_DIM], &mut zm);
        }
        p.values(z).iter().zip(p.values(&zm)).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>() / rows as f64
    };
    let (long_plain, _) = run(false, None, 200);
    let (long_mirrored, _) = run(true, Some(&mirrors), 200);
    let (a0, ap, am) = (asym(&ppo0), asym(&long_plain), asym(&long_mirrored));
    eprintln!("critic asymmetry: initial {a0:.4}, plain {ap:.4}, mirrored {am:.4}");
    assert!(am < 0.7 * ap, "critic asymmetry: initial {a0}, plain {ap}, mirrored {am}");
}

/// The update reports how far the actor is from symmetric (`mirror_error`, in action
/// standard deviations) and the mirrored rows' KL and clip fraction apart from the
/// rollout's; the mirror loss (`mirror_loss_coef`) descends to a symmetric actor.
#[test]
fn the_mirror_diagnostics_and_the_mirror_loss() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let cfg = PpoConfig { hidden: vec![32, 32], mirror_augmentation: true, ..PpoConfig::default() };
    let mut ppo0 = Ppo::new(cfg, OBS_DIM, OBS_DIM, 12, &mut rng);
    // Further from symmetric than a fresh actor (whose last layer is scaled to ~0).
    for p in ppo0.ac.actor.params.iter_mut() {
        *p *= 2.0;
    }
    let ro = rollout(&ppo0, &mut rng);
    let last = vec![0.0; ro.envs];
    let m = mirror_of(&Normalizer::new(OBS_DIM));
    let mirrors = Mirrors { obs: &m, critic: None };
    let first = ppo0.clone().update(&ro, &last, Some(&mirrors), &mut rng);
    assert!(first.mirror_error > 0.01 && first.mirror_loss == 0.0, "{first:?}");
    assert!(first.mirror_kl > 0.0 && first.mirror_kl != first.kl, "{first:?}");
    // Without mirror augmentation there is nothing to report.
    let mut p = ppo0.clone();
    p.cfg.mirror_augmentation = false;
    let s = p.update(&ro, &last, Some(&mirrors), &mut rng);
    assert_eq!((s.mirror_error, s.mirror_kl, s.mirror_clip_fraction, s.mirror_loss), (0.0, 0.0, 0.0, 0.0));

    // The mirror loss alone (advantages 0, so the surrogate pulls nowhere), plain gradient
    // descent on the actor: the actor's mean at M o meets the mirror of its mean at o.
    let n = ro.len();
    let mut obs = ro.obs.clone();
    for r in 0..n {
        m.extend_obs(&ro.obs[r * OBS_DIM..(r + 1) * OBS_DIM], &mut obs);
    }
    let actions = [ro.actions.clone(), ro.actions.clone()].concat();
    let (lp, zeros) = ([ro.log_prob.clone(), ro.log_prob.clone()].concat(), vec![0.0f32; 2 * n]);
    let (mean, std) = ([ro.mean.clone(), ro.mean.clone()].concat(), [ro.std.clone(), ro.std.clone()].concat());
    let cfg = PpoConfig { mirror_augmentation: true, mirror_loss_coef: 1.0, ..ppo0.cfg.clone() };
    let mut ac = ppo0.ac.clone();
    let mut losses = vec![];
    for _ in 0..300 {
        let batch = Batch {
            obs: &obs,
            critic_obs: &obs,
            actions: &actions,
            old_log_prob: &lp,
            old_values: &zeros,
            advantages: &zeros,
            returns: &zeros,
            old_mean: &mean,
            old_std: &std,
            n: 2 * n,
            rollout_rows: n,
            action_mirror: Some(m.action_mirror()),
            anchor_mean: None,
        };
        let (stats, grads) = ppo_loss(&ac, &batch, &cfg);
        losses.push(stats.mirror_loss);
        for (p, g) in ac.actor.params.iter_mut().zip(&grads.actor) {
            *p -= 0.05 * g;
        }
    }
    assert!(losses[299] < 0.1 * losses[0], "mirror loss {} -> {}", losses[0], losses[299]);
}

/// A mirror loss without the augmentation it is taken on is a configuration error.
#[test]
fn a_mirror_loss_needs_the_augmentation() {
    let e = PpoConfig { mirror_loss_coef: 0.1, ..PpoConfig::default() }.validate().unwrap_err();
    assert!(e.contains("mirror_augmentation"), "{e}");
    let e = PpoConfig { mirror_augmentation: true, mirror_loss_coef: f64::NAN, ..PpoConfig::default() }.validate().unwrap_err();
    assert!(e.contains("mirror_loss_coef"), "{e}");
    PpoConfig { mirror_augmentation: true, mirror_loss_coef: 0.1, ..PpoConfig::default() }.validate().unwrap();
}
