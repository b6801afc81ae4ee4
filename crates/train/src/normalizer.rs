//! Empirical observation normalisation (rsl_rl's `EmpiricalNormalization`):
//! running mean and variance over every observation seen in training,
//! `x_n = (x - mean) / (std + eps)`. Frozen at export and baked into the ONNX graph.

use serde::{Deserialize, Serialize};

pub const NORMALIZER_EPS: f32 = 1e-2;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
}

impl Normalizer {
    pub fn new(dim: usize) -> Self {
        Self { mean: vec![0.0; dim], var: vec![1.0; dim], count: 0.0 }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Merge a batch of `rows` observations (Chan et al.'s parallel update).
    pub fn update(&mut self, x: &[f32], rows: usize) {
        let d = self.dim();
        let n = rows as f64;
        if rows == 0 {
            return;
        }
        let mut bm = vec![0.0f64; d];
        for r in 0..rows {
            for (m, &v) in bm.iter_mut().zip(&x[r * d..(r + 1) * d]) {
                *m += v as f64;
            }
        }
        bm.iter_mut().for_each(|m| *m /= n);
        let mut bv = vec![0.0f64; d];
        for r in 0..rows {
            for ((s, &v), &m) in bv.iter_mut().zip(&x[r * d..(r + 1) * d]).zip(&bm) {
                *s += (v as f64 - m).powi(2);
            }
        }
        bv.iter_mut().for_each(|s| *s /= n);
        let total = self.count + n;
        for i in 0..d {
            let delta = bm[i] - self.mean[i];
            let m2 = self.var[i] * self.count + bv[i] * n + delta * delta * self.count * n / total;
            self.mean[i] += delta * n / total;
            self.var[i] = m2 / total;
        }
        self.count = total;
    }

    /// Per-dimension (offset, divisor) as applied: x_n = (x - offset) / divisor.
    pub fn affine(&self) -> (Vec<f32>, Vec<f32>) {
        (self.mean.iter().map(|&m| m as f32).collect(), self.var.iter().map(|&v| v.sqrt() as f32 + NORMALIZER_EPS).collect())
    }

    pub fn apply(&self, x: &mut [f32]) {
        let (m, s) = self.affine();
        let d = self.dim();
        for row in x.chunks_mut(d) {
            for i in 0..d {
                row[i] = (row[i] - m[i]) / s[i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_update_equals_moments_of_all_data() {
        let data: Vec<f32> = (0..40).map(|i| ((i * 7919) % 23) as f32 * 0.5 - 3.0).collect(); // 20 rows x 2
        let mut n = Normalizer::new(2);
        n.update(&data[..14], 7);
        n.update(&data[14..], 13);
        for c in 0..2 {
            let col: Vec<f64> = data.iter().skip(c).step_by(2).map(|&v| v as f64).collect();
            let m = col.iter().sum::<f64>() / 20.0;
            let v = col.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 20.0;
            assert!((n.mean[c] - m).abs() < 1e-9 && (n.var[c] - v).abs() < 1e-9);
        }
    }
}
