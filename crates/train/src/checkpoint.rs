//! Checkpoints: everything needed to resume training exactly where it stopped
//! (network, Adam moments, adaptive learning rate, observation normaliser,
//! curriculum grid, iteration and sample counters, configuration) and to export
//! (a batch of recorded raw observations for the export equality check).
//!
//! File layout: `LOCOCKPT` magic, format version (u32 LE), JSON header length
//! (u64 LE), the JSON header, then the f32 LE sections the header lists, in order.
//! Written to a temporary file and renamed, so a kill never leaves half a file.

use std::io::{Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::curriculum::GridCurriculum;
use crate::nn::{Adam, Mlp};
use crate::normalizer::Normalizer;
use crate::ppo::{ActorCritic, Ppo};
use crate::trainer::TrainConfig;

const MAGIC: &[u8; 8] = b"LOCOCKPT";
const FORMAT: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint {path}: {msg}")]
    Invalid { path: String, msg: String },
    #[error("checkpoint {path}: {source}")]
    Io { path: String, source: std::io::Error },
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Header {
    pub config: TrainConfig,
    pub iteration: u64,
    pub samples: u64,
    pub wall_clock_s: f64,
    pub learning_rate: f64,
    pub curriculum: GridCurriculum,
    /// Terrain difficulty level of every env (runs with the difficulty curriculum).
    #[serde(default)]
    pub difficulty_levels: Option<Vec<u8>>,
    pub normalizer: Normalizer,
    /// The privileged rows' normaliser of an asymmetric critic (`[ppo] privileged_critic`).
    #[serde(default)]
    pub privileged_normalizer: Option<Normalizer>,
    pub actor_dims: Vec<usize>,
    pub critic_dims: Vec<usize>,
    pub adam_steps: [u64; 3],
    pub obs_sample_rows: usize,
    /// (name, length) of each f32 section after the header.
    pub sections: Vec<(String, usize)>,
}

#[derive(Clone, Debug)]
pub struct Checkpoint {
    pub header: Header,
    pub ppo: Ppo,
    /// Raw (unnormalised) policy inputs recorded in the last rollout, [rows, 509].
    pub obs_sample: Vec<f32>,
}

impl Checkpoint {
    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        let io = |source| CheckpointError::Io { path: path.display().to_string(), source };
        let p = &self.ppo;
        let sections: Vec<(&str, &[f32])> = vec![
            ("actor", &p.ac.actor.params),
            ("critic", &p.ac.critic.params),
            ("log_std", &p.ac.log_std),
            ("adam_actor_m", &p.adam_actor.m),
            ("adam_actor_v", &p.adam_actor.v),
            ("adam_critic_m", &p.adam_critic.m),
            ("adam_critic_v", &p.adam_critic.v),
            ("adam_log_std_m", &p.adam_log_std.m),
            ("adam_log_std_v", &p.adam_log_std.v),
            ("obs_sample", &self.obs_sample),
        ];
        let mut header = self.header.clone();
        header.sections = sections.iter().map(|(n, s)| (n.to_string(), s.len())).collect();
        header.adam_steps = [p.adam_actor.t, p.adam_critic.t, p.adam_log_std.t];
        header.learning_rate = p.learning_rate;
        header.actor_dims = p.ac.actor.dims.clone();
        header.critic_dims = p.ac.critic.dims.clone();
        let json = serde_json::to_vec(&header).expect("header serialises");
        let tmp = path.with_extension("tmp");
        let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(io)?);
        f.write_all(MAGIC).map_err(io)?;
        f.write_all(&FORMAT.to_le_bytes()).map_err(io)?;
        f.write_all(&(json.len() as u64).to_le_bytes()).map_err(io)?;
        f.write_all(&json).map_err(io)?;
        for (_, s) in &sections {
            for v in s.iter() {
                f.write_all(&v.to_le_bytes()).map_err(io)?;
            }
        }
        f.into_inner().map_err(|e| io(e.into_error()))?.sync_all().map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    pub fn load(path: &Path) -> Result<Self, CheckpointError> {
        let bad = |msg: String| CheckpointError::Invalid { path: path.display().to_string(), msg };
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|source| CheckpointError::Io { path: path.display().to_string(), source })?;
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(bad("not a loco-train checkpoint (bad magic)".into()));
        }
        if bytes.len() < 20 {
            return Err(bad(format!("truncated: {} bytes, shorter than the file header", bytes.len())));
        }
        let format = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
        if format != FORMAT {
            return Err(bad(format!("format version {format}, this build reads {FORMAT}")));
        }
        let hlen = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
        let body = bytes.get(20..20usize.saturating_add(hlen)).ok_or_else(|| bad("truncated header".into()))?;
        let mut header: Header = serde_json::from_slice(body).map_err(|e| bad(format!("corrupt header: {e}")))?;
        header.config.ppo = header.config.ppo.clone().canonical();
        let mut off = 20 + hlen;
        let expected: usize = header.sections.iter().map(|(_, n)| n * 4).sum();
        if bytes.len() - off != expected {
            return Err(bad(format!(
                "truncated or padded: {} data bytes after the header, the header lists {expected}",
                bytes.len() - off
            )));
        }
        let mut take = |name: &str, len: usize| -> Result<Vec<f32>, CheckpointError> {
            let l = header.sections.iter().find(|(n, _)| n == name).ok_or_else(|| bad(format!("missing section {name}")))?.1;
            if len != usize::MAX && l != len {
                return Err(bad(format!("section {name} has {l} values, expected {len}")));
            }
            let v = bytes[off..off + l * 4].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
            off += l * 4;
            Ok(v)
        };
        let na = Mlp::<f32>::num_params(&header.actor_dims);
        let nc = Mlp::<f32>::num_params(&header.critic_dims);
        let act_dim = *header.actor_dims.last().ok_or_else(|| bad("empty actor dims".into()))?;
        let actor = take("actor", na)?;
        let critic = take("critic", nc)?;
        let log_std = take("log_std", act_dim)?;
        let mut adams = Vec::new();
        for (k, len) in [na, na, nc, nc, act_dim, act_dim].into_iter().enumerate() {
            let name = ["adam_actor_m", "adam_actor_v", "adam_critic_m", "adam_critic_v", "adam_log_std_m", "adam_log_std_v"][k];
            adams.push(take(name, len)?);
        }
        let obs_sample = take("obs_sample", usize::MAX)?;
        let privileged = header.config.ppo.privileged_critic;
        let want = crate::trainer::critic_dim(&header.config.ppo);
        if header.critic_dims.first() != Some(&want) || privileged != header.privileged_normalizer.is_some() {
            return Err(bad(format!(
                "the critic has {:?} inputs and {} privileged normaliser, where `privileged_critic = {privileged}` needs {want} and {}",
                header.critic_dims.first(),
                if header.privileged_normalizer.is_some() { "a" } else { "no" },
                if privileged { "one" } else { "none" }
            )));
        }
        let want_actor = crate::trainer::actor_dim(&header.config.ppo);
        if header.actor_dims.first() != Some(&want_actor) {
            return Err(bad(format!(
                "the actor has {:?} inputs, where `privileged_actor = {}` needs {want_actor}",
                header.actor_dims.first(),
                header.config.ppo.privileged_actor
            )));
        }
        if let Some(i) = actor.iter().chain(&critic).chain(&log_std).position(|v| !v.is_finite()) {
            return Err(bad(format!("network parameter {i} is not finite")));
        }
        let mk = |m: Vec<f32>, v: Vec<f32>, t: u64| Adam { m, v, t, ..Adam::new(0) };
        let mut it = adams.into_iter();
        let mut next = || it.next().unwrap();
        let ppo = Ppo {
            cfg: header.config.ppo.clone(),
            ac: ActorCritic {
                actor: Mlp { dims: header.actor_dims.clone(), params: actor },
                critic: Mlp { dims: header.critic_dims.clone(), params: critic },
                log_std,
            },
            adam_actor: mk(next(), next(), header.adam_steps[0]),
            adam_critic: mk(next(), next(), header.adam_steps[1]),
            adam_log_std: mk(next(), next(), header.adam_steps[2]),
            learning_rate: header.learning_rate,
        };
        Ok(Self { header, ppo, obs_sample })
    }
}

/// Weight averaging (a "model soup", stochastic weight averaging's offline form): the
/// networks of several checkpoints of one lineage averaged parameter by parameter, in the
/// input space of the last one. Each network sees its inputs through its own normaliser,
/// so before averaging every first layer is rewritten, exactly, for the last checkpoint's
/// normaliser: `W (x - m_i) / s_i + b = W' (x - m) / s + b'` with `W' = W diag(s / s_i)`
/// and `b' = b + W (m - m_i) / s_i`. Everything else (counters, curriculum, optimiser
/// moments, configuration) is the last checkpoint's: the average is a policy to export
/// and judge, and a run resumed from it goes on from the last checkpoint's state.
pub fn average(checkpoints: &[Checkpoint]) -> Result<Checkpoint, String> {
    let last = checkpoints.last().ok_or("averaging needs at least one checkpoint")?;
    let h = &last.header;
    for (i, c) in checkpoints.iter().enumerate() {
        if c.header.actor_dims != h.actor_dims || c.header.critic_dims != h.critic_dims {
            return Err(format!(
                "checkpoint {} has networks {:?} / {:?}, the last one {:?} / {:?}: only networks of one shape average",
                i + 1,
                c.header.actor_dims,
                c.header.critic_dims,
                h.actor_dims,
                h.critic_dims
            ));
        }
        if c.header.privileged_normalizer.is_some() != h.privileged_normalizer.is_some() {
            return Err(format!("checkpoint {} and the last one differ in having a privileged critic", i + 1));
        }
        if c.header.config.ppo.privileged_actor != h.config.ppo.privileged_actor {
            return Err(format!("checkpoint {} and the last one differ in having a privileged actor", i + 1));
        }
    }
    // (normaliser, first input) of each normalised block of an input row.
    let blocks = |c: &Checkpoint| -> Vec<(Normalizer, usize)> {
        let mut b = vec![(c.header.normalizer.clone(), 0)];
        if let Some(p) = &c.header.privileged_normalizer {
            b.push((p.clone(), c.header.normalizer.dim()));
        }
        b
    };
    let target = blocks(last);
    let n = checkpoints.len() as f32;
    let mut avg = Checkpoint { header: h.clone(), ppo: last.ppo.clone(), obs_sample: last.obs_sample.clone() };
    avg.ppo.ac.actor.params.iter_mut().for_each(|v| *v = 0.0);
    avg.ppo.ac.critic.params.iter_mut().for_each(|v| *v = 0.0);
    avg.ppo.ac.log_std.iter_mut().for_each(|v| *v = 0.0);
    for c in checkpoints {
        let from = blocks(c);
        // A privileged teacher's actor reads both blocks, a blind one the first.
        let actor_blocks = if c.header.config.ppo.privileged_actor { from.len() } else { 1 };
        let actor = rebase_first_layer(&c.ppo.ac.actor, &from[..actor_blocks], &target[..actor_blocks]);
        let critic = rebase_first_layer(&c.ppo.ac.critic, &from, &target);
        for (a, v) in avg.ppo.ac.actor.params.iter_mut().zip(&actor.params) {
            *a += v / n;
        }
        for (a, v) in avg.ppo.ac.critic.params.iter_mut().zip(&critic.params) {
            *a += v / n;
        }
        for (a, v) in avg.ppo.ac.log_std.iter_mut().zip(&c.ppo.ac.log_std) {
            *a += v / n;
        }
    }
    Ok(avg)
}

/// The network `net` that reads its input normalised block by block by `from` ((normaliser,
/// first input) per block), rewritten to read it normalised by `to` and compute the same
/// function of the raw input: `W' = W diag(s / s_i)`, `b' = b + W (m - m_i) / s_i`.
pub fn rebase_first_layer(net: &Mlp<f32>, from: &[(Normalizer, usize)], to: &[(Normalizer, usize)]) -> Mlp<f32> {
    let mut net = Mlp { dims: net.dims.clone(), params: net.params.clone() };
    let (inputs, out) = (net.dims[0], net.dims[1]);
    let (mut scale, mut shift) = (vec![1.0f32; inputs], vec![0.0f32; inputs]);
    for ((n_i, start), (n, _)) in from.iter().zip(to) {
        let ((m_i, s_i), (m, s)) = (n_i.affine(), n.affine());
        for j in 0..n.dim().min(inputs.saturating_sub(*start)) {
            scale[start + j] = s[j] / s_i[j];
            shift[start + j] = (m[j] - m_i[j]) / s_i[j];
        }
    }
    let (w, b) = net.params.split_at_mut(out * inputs);
    for o in 0..out {
        let row = &mut w[o * inputs..(o + 1) * inputs];
        b[o] += row.iter().zip(&shift).map(|(w, d)| w * d).sum::<f32>();
        for (w, k) in row.iter_mut().zip(&scale) {
            *w *= k;
        }
    }
    net
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn a_rebased_network_computes_the_same_function_of_the_raw_input() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let net = Mlp::<f32>::new(&[6, 8, 2], 1.0, &mut rng);
        let stats = |rng: &mut rand::rngs::StdRng, dim: usize| {
            let mut n = Normalizer::new(dim);
            let rows: Vec<f32> = (0..dim * 50).map(|i| rng.random_range(-2.0..2.0) * (1 + i % dim) as f32 + i as f32 % 3.0).collect();
            n.update(&rows, 50);
            n
        };
        // Two blocks (an actor's inputs and a privileged critic's extra ones), each with
        // other statistics before and after.
        let from = [(stats(&mut rng, 4), 0), (stats(&mut rng, 2), 4)];
        let to = [(stats(&mut rng, 4), 0), (stats(&mut rng, 2), 4)];
        let re = rebase_first_layer(&net, &from, &to);
        let normalised = |x: &[f32], blocks: &[(Normalizer, usize)]| {
            let mut v = x.to_vec();
            for (n, start) in blocks {
                n.apply(&mut v[*start..start + n.dim()]);
            }
            v
        };
        for _ in 0..20 {
            let x: Vec<f32> = (0..6).map(|_| rng.random_range(-5.0..5.0)).collect();
            let (a, b) = (net.predict(&normalised(&x, &from), 1), re.predict(&normalised(&x, &to), 1));
            for (a, b) in a.iter().zip(&b) {
                assert!((a - b).abs() < 1e-4 * (1.0 + a.abs()), "{a} vs {b}");
            }
        }
    }
}
