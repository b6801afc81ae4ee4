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
    /// ELU in place (`x` for x > 0, `exp(x) - 1` otherwise). The default is exact;
    /// f32 overrides it with a vectorised kernel ([`elu_f32_in_place`]).
    fn elu_in_place(v: &mut [Self]) {
        for x in v {
            *x = elu(*x);
        }
    }
    /// Back through ELU given its outputs `y`: `d *= 1` where y > 0, else `y + 1`
    /// (the derivative `exp(z)` written with the output). Branch-free, so it vectorises.
    fn elu_grad_in_place(d: &mut [Self], y: &[Self]) {
        for (d, &y) in d.iter_mut().zip(y) {
            *d = if y > Self::zero() { *d } else { *d * (y + Self::one()) };
        }
    }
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
    fn elu_in_place(v: &mut [Self]) {
        elu_f32_in_place(v)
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

/// ELU over f32 slices without a call per element. libm's `expf` is a scalar call
/// with a branch on the sign; on the PPO update's activations (3,072 x 256 per layer)
/// it was 8% of an iteration, and the branchy backward loop another 7%
/// (`perf`, `loco-train bench`, 2026-12-16). This kernel is straight-line code the
/// compiler vectorises: an AVX-512 or AVX2 build is picked at run time, SSE2 otherwise.
/// Every build computes the same operations in the same order (no FMA contraction in Rust),
/// so results do not depend on the machine.
pub fn elu_f32_in_place(v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F (checked just above).
        unsafe { elu_f32_avx512(v) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { elu_f32_avx2(v) };
        return;
    }
    elu_f32_kernel(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn elu_f32_avx512(v: &mut [f32]) {
    elu_f32_kernel(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn elu_f32_avx2(v: &mut [f32]) {
    elu_f32_kernel(v)
}

#[inline(always)]
fn elu_f32_kernel(v: &mut [f32]) {
    for x in v {
        let e = exp_nonpositive_f32(*x);
        // `x <= 0` false for NaN: a NaN passes through unchanged, as with libm.
        *x = if *x <= 0.0 { e - 1.0 } else { *x };
    }
}

/// `exp(min(x, 0))` to ~1 ulp in straight-line f32 arithmetic (Cephes' `expf`:
/// Cody-Waite reduction by ln 2, degree-6 polynomial, the power of two built in the
/// exponent bits). Below -87 the result is 2^-126-ish, and ELU's `exp - 1` is -1 to
/// f32 precision anyway.
#[inline(always)]
fn exp_nonpositive_f32(x: f32) -> f32 {
    // Adding 1.5 * 2^23 rounds to an integer that lands in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 0.0);
    let t = x * std::f32::consts::LOG2_E + ROUND;
    let n = t - ROUND;
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1) * r + 0.5;
    let poly = p * r * r + r + 1.0;
    // 2^n: n + 127 in the exponent field (n >= -126 for x >= -87).
    let scale = f32::from_bits(t.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(127) << 23);
    poly * scale
}

/// Multi-layer perceptron: `dims = [in, h1, ..., out]`, ELU after every hidden layer.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp<T: Real> {
    pub dims: Vec<usize>,
    pub params: Vec<T>,
}

/// Activations kept by the forward pass for the backward pass. The network input is
/// borrowed, not copied (a minibatch's observations are 6 MB).
pub struct MlpCache<'x, T> {
    input: &'x [T],
    /// `hidden[l]`: output of hidden layer l (the input of layer l + 1), [n, dims[l + 1]].
    hidden: Vec<Vec<T>>,
    rows: usize,
}

impl<T> MlpCache<'_, T> {
    /// The input of layer l, [n, dims[l]].
    fn layer_input(&self, l: usize) -> &[T] {
        if l == 0 {
            self.input
        } else {
            &self.hidden[l - 1]
        }
    }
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

    /// torch.nn.Linear's default initialisation, which rsl_rl's networks start from:
    /// weights and biases uniform in +-1/sqrt(fan_in) (Kaiming-uniform with a = sqrt(5)),
    /// the last layer too. For the PPO cross-check (`PpoConfig::init`).
    pub fn torch_default(dims: &[usize], rng: &mut impl rand::Rng) -> Self {
        let mut params = Vec::with_capacity(Self::num_params(dims));
        for w in dims.windows(2) {
            let (fan_in, fan_out) = (w[0], w[1]);
            let bound = 1.0 / (fan_in as f64).sqrt();
            for _ in 0..(fan_in + 1) * fan_out {
                params.push(T::from_f64(rng.random_range(-bound..bound)));
            }
        }
        Self { dims: dims.to_vec(), params }
    }

    /// Forward pass on `n` rows of `x` ([n, in]); returns [n, out] and the cache.
    pub fn forward<'x>(&self, x: &'x [T], n: usize) -> (Vec<T>, MlpCache<'x, T>) {
        assert_eq!(x.len(), n * self.dims[0], "input must be [{n}, {}]", self.dims[0]);
        let mut hidden: Vec<Vec<T>> = Vec::with_capacity(self.layers());
        let last = self.layers() - 1;
        for l in 0..self.layers() {
            let (din, dout) = (self.dims[l], self.dims[l + 1]);
            let (w, b) = self.layer(l);
            let mut z = Vec::with_capacity(n * dout);
            for _ in 0..n {
                z.extend_from_slice(b);
            }
            let input = hidden.last().map_or(x, |h| h.as_slice());
            // z[n, out] += x[n, in] * W^T  (W^T element (i, o) = W[o, i] at o*in + i)
            matmul(n, dout, din, &mut z, true, input, din, 1, w, 1, din);
            if l < last {
                T::elu_in_place(&mut z);
            }
            hidden.push(z);
        }
        let out = hidden.pop().unwrap();
        (out, MlpCache { input: x, hidden, rows: n })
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
            let x = cache.layer_input(l);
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
            T::elu_grad_in_place(&mut dx, x);
            dz = dx;
        }
    }

    pub fn cast<U: Real>(&self) -> Mlp<U> {
        Mlp { dims: self.dims.clone(), params: self.params.iter().map(|v| U::from_f64(v.to_f64())).collect() }
    }

    /// The same network on `extra` more inputs after its present ones, with zero weights on
    /// them: its outputs do not change until training moves those weights.
    pub fn with_more_inputs(&self, extra: usize) -> Self {
        let (din, dout) = (self.dims[0], self.dims[1]);
        let mut params = Vec::with_capacity(self.params.len() + extra * dout);
        for o in 0..dout {
            params.extend_from_slice(&self.params[o * din..(o + 1) * din]);
            params.extend(std::iter::repeat_n(T::zero(), extra));
        }
        params.extend_from_slice(&self.params[din * dout..]);
        let mut dims = self.dims.clone();
        dims[0] = din + extra;
        Mlp { dims, params }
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
    fn torch_default_init_fills_weights_and_biases_within_one_over_root_fan_in() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let dims = [509, 256, 128, 12];
        let net: Mlp<f64> = Mlp::torch_default(&dims, &mut rng);
        assert_eq!(net.params.len(), Mlp::<f64>::num_params(&dims));
        for (l, w) in dims.windows(2).enumerate() {
            let bound = 1.0 / (w[0] as f64).sqrt();
            let (weights, biases) = net.layer(l);
            for v in weights.iter().chain(biases) {
                assert!(v.abs() <= bound, "layer {l}: {v} outside +-{bound}");
            }
            // Uniform on [-b, b]: the largest |value| of thousands is close to b, the
            // biases are drawn too (not zero as `Mlp::new` leaves them).
            let max = weights.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(max > 0.95 * bound, "layer {l}: max {max} against {bound}");
            assert!(biases.iter().any(|b| *b != 0.0));
        }
    }

    #[test]
    fn vectorised_elu_matches_libm() {
        // Every 1/64 from -100 to 10, plus the edges, against libm's `exp(x) - 1`:
        // equal for x > 0, within 2 f32 epsilons (absolute: the outputs lie in [-1, 0])
        // otherwise, which is the cancellation error of `exp - 1` itself.
        let mut xs: Vec<f32> = (-6400..=640).map(|i| i as f32 / 64.0).collect();
        xs.extend([-0.0, 1e-30, -1e-30, -87.5, -1e6, f32::MIN, f32::MAX, f32::NEG_INFINITY]);
        let mut got = xs.clone();
        elu_f32_in_place(&mut got);
        let mut portable = xs.clone();
        elu_f32_kernel(&mut portable);
        assert_eq!(got, portable, "the run-time-picked and the portable builds must agree bit for bit");
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            let mut avx2 = xs.clone();
            // SAFETY: the CPU has AVX2 (checked just above).
            unsafe { elu_f32_avx2(&mut avx2) };
            assert_eq!(avx2, portable, "the AVX2 and the portable builds must agree bit for bit");
        }
        for (&x, &y) in xs.iter().zip(&got) {
            let libm = elu(x);
            assert!((y - libm).abs() <= 2.0 * f32::EPSILON, "elu({x}) = {y}, libm {libm}");
        }
        let mut nan = [f32::NAN];
        elu_f32_in_place(&mut nan);
        assert!(nan[0].is_nan());
    }

    #[test]
    fn adam_moves_against_gradient() {
        let mut p = vec![1.0f32, -1.0];
        let mut a = Adam::new(2);
        a.step(&mut p, &[1.0, -1.0], 0.1);
        assert!((p[0] - 0.9).abs() < 1e-5 && (p[1] + 0.9).abs() < 1e-5);
    }
}
