//! The network core: a fixed MLP (Linear + ELU hidden layers, linear output) with a
//! hand-written backward pass, on the `gemm` crate's matrix kernels.
//!
//! Why this and not burn or candle (measured, `shared/notes/ml-training.md`): one PPO
//! update on this workload takes ~2.7 s on 2 cores here against ~5.7 s (burn) and
//! ~10 s (candle), and it compiles in ~36 s instead of 3-5 min. The price is that
//! the backward pass is ours: `tests/gradient_check.rs` pins it (and the whole PPO
//! loss) against finite differences in f64. Everything is generic over [`Real`] so
//! that check runs in double precision while training runs in f32.
//!
//! Layout: weights row-major `[out, in]`, all layers' weights and biases in one flat
//! parameter vector (what the optimiser and the checkpoint see).

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

/// The float types the core runs on (f32 for training, f64 for gradient checks).
pub trait Real:
    Copy
    + Default
    + Debug
    + Send
    + Sync
    + 'static
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
{
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    fn exp(self) -> Self;
    fn ln(self) -> Self;
    fn sqrt(self) -> Self;
    fn zero() -> Self {
        Self::from_f64(0.0)
    }
    fn one() -> Self {
        Self::from_f64(1.0)
    }
    fn max(self, o: Self) -> Self {
        if self >= o {
            self
        } else {
            o
        }
    }
    fn min(self, o: Self) -> Self {
        if self <= o {
            self
        } else {
            o
        }
    }
}

impl Real for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn exp(self) -> Self {
        f32::exp(self)
    }
    fn ln(self) -> Self {
        f32::ln(self)
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
}

impl Real for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn to_f64(self) -> f64 {
        self
    }
    fn exp(self) -> Self {
        f64::exp(self)
    }
    fn ln(self) -> Self {
        f64::ln(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// `dst[m, n] (+)= lhs * rhs`, all row-major unless the strides say otherwise.
/// `lhs` is m x k with (row stride, col stride), `rhs` k x n likewise.
#[allow(clippy::too_many_arguments)]
fn matmul<T: Real>(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [T],
    accumulate: bool,
    lhs: &[T],
    lhs_rs: usize,
    lhs_cs: usize,
    rhs: &[T],
    rhs_rs: usize,
    rhs_cs: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(dst.len() >= m * n);
    assert!(k == 0 || lhs.len() > (m - 1) * lhs_rs + (k - 1) * lhs_cs);
    assert!(k == 0 || rhs.len() > (k - 1) * rhs_rs + (n - 1) * rhs_cs);
    // SAFETY: the asserts above keep every index gemm touches inside the slices;
    // dst does not alias lhs or rhs (distinct borrows).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            T::one(),
            T::one(),
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

fn elu<T: Real>(x: T) -> T {
    if x > T::zero() {
        x
    } else {
        x.exp() - T::one()
    }
}

/// Multi-layer perceptron: `dims = [in, h1, ..., out]`, ELU after every hidden layer.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp<T: Real> {
    pub dims: Vec<usize>,
    pub params: Vec<T>,
}

/// Activations kept by the forward pass for the backward pass.
pub struct MlpCache<T> {
    /// `acts[l]`: input of layer l (acts[0] is the network input), [n, dims[l]].
    acts: Vec<Vec<T>>,
    rows: usize,
}

impl<T: Real> Mlp<T> {
    pub fn num_params(dims: &[usize]) -> usize {
        dims.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Offsets of layer l's weights and bias in `params`.
    fn offsets(&self, l: usize) -> (usize, usize) {
        let w: usize = self.dims[..l + 1].windows(2).map(|w| w[0] * w[1] + w[1]).sum();
        (w, w + self.dims[l] * self.dims[l + 1])
    }

    pub fn layers(&self) -> usize {
        self.dims.len() - 1
    }

    /// Layer l's weights `[out, in]` and bias `[out]`.
    pub fn layer(&self, l: usize) -> (&[T], &[T]) {
        let (w, b) = self.offsets(l);
        let out = self.dims[l + 1];
        (&self.params[w..b], &self.params[b..b + out])
    }

    /// Orthogonal-like init is what rsl_rl uses; scaled uniform (Kaiming-style
    /// fan-in) trains as well for these sizes and is simpler. The last layer is
    /// scaled by `out_gain` (small for the policy mean so early actions stay near
    /// the default pose).
    pub fn new(dims: &[usize], out_gain: f64, rng: &mut impl rand::Rng) -> Self {
        let mut params = Vec::with_capacity(Self::num_params(dims));
        for (l, w) in dims.windows(2).enumerate() {
            let (fan_in, fan_out) = (w[0], w[1]);
            let gain = if l + 2 == dims.len() { out_gain } else { 2f64.sqrt() };
            let bound = gain * (3.0 / fan_in as f64).sqrt();
            for _ in 0..fan_in * fan_out {
                params.push(T::from_f64(rng.random_range(-bound..bound)));
            }
            params.extend(std::iter::repeat_n(T::zero(), fan_out));
        }
        Self { dims: dims.to_vec(), params }
    }

    /// Forward pass on `n` rows of `x` ([n, in]); returns [n, out] and the cache.
    pub fn forward(&self, x: &[T], n: usize) -> (Vec<T>, MlpCache<T>) {
        assert_eq!(x.len(), n * self.dims[0], "input must be [{n}, {}]", self.dims[0]);
        let mut acts = vec![x.to_vec()];
        let last = self.layers() - 1;
        for l in 0..self.layers() {
            let (din, dout) = (self.dims[l], self.dims[l + 1]);
            let (w, b) = self.layer(l);
            let mut z = Vec::with_capacity(n * dout);
            for _ in 0..n {
                z.extend_from_slice(b);
            }
            // z[n, out] += x[n, in] * W^T  (W^T element (i, o) = W[o, i] at o*in + i)
            matmul(n, dout, din, &mut z, true, &acts[l], din, 1, w, 1, din);
            if l < last {
                for v in &mut z {
                    *v = elu(*v);
                }
            }
            acts.push(z);
        }
        let out = acts.pop().unwrap();
        (out, MlpCache { acts, rows: n })
    }

    /// Forward without keeping activations (rollouts, evaluation).
    pub fn predict(&self, x: &[T], n: usize) -> Vec<T> {
        self.forward(x, n).0
    }

    /// Backward pass: gradient of the loss w.r.t. the parameters, given dL/d(output)
    /// ([n, out]). Accumulates into `grad` (same layout as `params`).
    pub fn backward(&self, cache: &MlpCache<T>, grad_out: &[T], grad: &mut [T]) {
        let n = cache.rows;
        assert_eq!(grad.len(), self.params.len());
        let mut dz = grad_out.to_vec();
        for l in (0..self.layers()).rev() {
            let (din, dout) = (self.dims[l], self.dims[l + 1]);
            let (wo, bo) = self.offsets(l);
            let x = &cache.acts[l];
            // dW[out, in] += dZ^T[out, n] * X[n, in]
            matmul(dout, din, n, &mut grad[wo..bo], true, &dz, 1, dout, x, din, 1);
            // db[out] += sum over rows of dZ
            let gb = &mut grad[bo..bo + dout];
            for r in 0..n {
                for (g, &d) in gb.iter_mut().zip(&dz[r * dout..(r + 1) * dout]) {
                    *g += d;
                }
            }
            if l == 0 {
                break;
            }
            // dX[n, in] = dZ[n, out] * W[out, in], then through the ELU of layer l-1:
            // y = elu(z): dy/dz = 1 for z > 0, else y + 1 (y is what the cache holds).
            let w = &self.params[wo..bo];
            let mut dx = vec![T::zero(); n * din];
            matmul(n, din, dout, &mut dx, false, &dz, dout, 1, w, din, 1);
            for (d, &y) in dx.iter_mut().zip(x) {
                if y <= T::zero() {
                    *d = *d * (y + T::one());
                }
            }
            dz = dx;
        }
    }

    pub fn cast<U: Real>(&self) -> Mlp<U> {
        Mlp { dims: self.dims.clone(), params: self.params.iter().map(|v| U::from_f64(v.to_f64())).collect() }
    }
}

/// Adam (Kingma & Ba), the optimiser of rsl_rl's PPO; the learning rate is set from
/// outside each step (KL-adaptive schedule).
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub t: u64,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Adam {
    pub fn new(n: usize) -> Self {
        Self { m: vec![0.0; n], v: vec![0.0; n], t: 0, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }

    /// One step on `params` with gradient `grad` (already clipped), rate `lr`.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32], lr: f32) {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        for i in 0..params.len() {
            let g = grad[i];
            self.m[i] = self.beta1 * self.m[i] + (1.0 - self.beta1) * g;
            self.v[i] = self.beta2 * self.v[i] + (1.0 - self.beta2) * g * g;
            let mh = self.m[i] / bc1;
            let vh = self.v[i] / bc2;
            params[i] -= lr * mh / (vh.sqrt() + self.eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn forward_matches_naive() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let net: Mlp<f64> = Mlp::new(&[3, 4, 2], 1.0, &mut rng);
        let x = [0.5, -1.0, 2.0, -0.3, 0.2, 0.1];
        let y = net.predict(&x, 2);
        for r in 0..2 {
            let (w0, b0) = net.layer(0);
            let h: Vec<f64> = (0..4).map(|o| elu(b0[o] + (0..3).map(|i| w0[o * 3 + i] * x[r * 3 + i]).sum::<f64>())).collect();
            let (w1, b1) = net.layer(1);
            for o in 0..2 {
                let expect = b1[o] + (0..4).map(|i| w1[o * 4 + i] * h[i]).sum::<f64>();
                assert!((y[r * 2 + o] - expect).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn adam_moves_against_gradient() {
        let mut p = vec![1.0f32, -1.0];
        let mut a = Adam::new(2);
        a.step(&mut p, &[1.0, -1.0], 0.1);
        assert!((p[0] - 0.9).abs() < 1e-5 && (p[1] + 0.9).abs() < 1e-5);
    }
}
