//! The trained PINKP network (`PINKP` in python/pinkp/nets/pinkp.py) evaluated for one window at
//! a time, for the run-time loop.
//!
//! Why not torch: at batch 1 the network is a chain of matrix-vector products over 3.5 M
//! float32 weights; torch eager spends a large part of each step in per-module dispatch and
//! still streams the weights like this code does. Here the weights are packed once, input-major
//! (`W[j, :]` contiguous), so that `y = b + Σ_j x_j W[j, :]` reads every weight exactly once in
//! memory order, with the accumulator in L1; the kernel is compiled for AVX-512 and AVX2 and
//! picked at run time (plain SIMD-friendly loops otherwise). Results equal torch's float32
//! forward pass up to summation order (about 1e-6 relative; the tests compare).
//!
//! The step streams every weight from memory (3.5 M of them for the default network, more than
//! the L2 cache), so with float32 weights its time is about their size over the memory
//! bandwidth; narrower weights read fewer bytes, and their kernels add four weight rows per
//! pass over the accumulator so that its loads and stores do not become the bound instead.
//! [`Precision::F16`] stores them as IEEE half floats (converted to float32 in registers,
//! `vcvtph2ps`; accumulation stays float32), which halves the bytes per step at the price of a
//! relative weight rounding of 2^-11; [`Precision::I8`] stores them as bytes, `W[j, o] ≈
//! q[j, o] · scale[o]` with one symmetric scale per output (its largest |weight| over 127),
//! summed unscaled and scaled once per output (a quarter of float32's bytes, a rounding of up
//! to half a step of 1/127 of the output's largest weight). The effect of either on the
//! outputs is measured and reported (`pinkp.runtime.network`).
//!
//! The graph is the one of `PINKP.forward`: standard scores of the four inputs (acc, ori and,
//! with the buffer, s and ṡ; time flattened) clipped to `±clip`, one dense + ELU block each,
//! concatenated, the two-layer trunk, the upper- and lower-body blocks with their linear heads,
//! scattered into `(K, 2, n)`; with the motion gate (a linear head on the trunk, one sigmoid
//! per joint) each joint's `out_s` is scaled by its gate; `s = origin + out_s · s_std`
//! (origin the last buffered state, or the training mean without the buffer or when the
//! network is not `residual`) and
//! `ṡ = ṡ_mean + out_ṡ · ṡ_std`. On the way it counts the standard scores beyond `ood_k`
//! (`PINKP.ood_score`).

use crate::error::{KinError, Result};

/// How the weights are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    F32,
    F16,
    I8,
}

/// Weights `inputs x outputs`: row `j` holds the weights of input `j` (torch's `weight.T`).
#[derive(Debug, Clone)]
enum Weights {
    F32(Vec<f32>),
    F16(Vec<half::f16>),
    /// Quantised weights and one scale per output.
    I8(Vec<i8>, Vec<f32>),
}

/// A dense layer `y = b + Wx` (optionally followed by ELU), weights input-major.
#[derive(Debug, Clone)]
pub struct Dense {
    inputs: usize,
    outputs: usize,
    weight: Weights,
    bias: Vec<f32>,
    elu: bool,
}

impl Dense {
    /// From torch's layout: `weight` is `outputs x inputs` row-major (`nn.Linear.weight`).
    pub fn from_torch(
        name: &str,
        weight: &[f32],
        bias: &[f32],
        inputs: usize,
        elu: bool,
        precision: Precision,
    ) -> Result<Dense> {
        let outputs = bias.len();
        if weight.len() != inputs * outputs || outputs == 0 {
            return Err(KinError::InvalidValue {
                name: "network",
                at: name.to_string(),
                reason: format!(
                    "weight has {} numbers, expected {outputs} x {inputs}",
                    weight.len()
                ),
            });
        }
        let mut packed = vec![0.0; weight.len()];
        for o in 0..outputs {
            for j in 0..inputs {
                packed[j * outputs + o] = weight[o * inputs + j];
            }
        }
        let weight = match precision {
            Precision::F32 => Weights::F32(packed),
            Precision::F16 => {
                Weights::F16(packed.iter().map(|&w| half::f16::from_f32(w)).collect())
            }
            Precision::I8 => {
                let mut scale = vec![0.0f32; outputs];
                for row in packed.chunks_exact(outputs) {
                    for (s, &w) in scale.iter_mut().zip(row) {
                        *s = s.max(w.abs() / 127.0);
                    }
                }
                let q = packed
                    .chunks_exact(outputs)
                    .flat_map(|row| row.iter().zip(&scale))
                    .map(|(&w, &s)| if s > 0.0 { (w / s).round() as i8 } else { 0 })
                    .collect();
                Weights::I8(q, scale)
            }
        };
        Ok(Dense {
            inputs,
            outputs,
            weight,
            bias: bias.to_vec(),
            elu,
        })
    }

    pub fn inputs(&self) -> usize {
        self.inputs
    }

    pub fn outputs(&self) -> usize {
        self.outputs
    }

    fn apply(&self, x: &[f32], y: &mut [f32]) {
        match &self.weight {
            Weights::F32(w) => {
                y.copy_from_slice(&self.bias);
                accumulate(w, x, y)
            }
            Weights::F16(w) => {
                y.copy_from_slice(&self.bias);
                accumulate_narrow(w, x, y)
            }
            Weights::I8(q, scale) => {
                y.fill(0.0);
                accumulate_narrow(q, x, y);
                for ((v, &s), &b) in y.iter_mut().zip(scale).zip(&self.bias) {
                    *v = b + s * *v;
                }
            }
        }
        if self.elu {
            for v in y.iter_mut() {
                if *v <= 0.0 {
                    *v = v.exp_m1();
                }
            }
        }
    }
}

/// `y += Σ_j x_j W[j, :]`, with the widest SIMD the CPU has.
fn accumulate(weight: &[f32], x: &[f32], y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports the feature the function is compiled for.
            return unsafe { accumulate_avx512(weight, x, y) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: as above.
            return unsafe { accumulate_avx2(weight, x, y) };
        }
    }
    accumulate_portable(weight, x, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn accumulate_avx512(weight: &[f32], x: &[f32], y: &mut [f32]) {
    accumulate_portable(weight, x, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn accumulate_avx2(weight: &[f32], x: &[f32], y: &mut [f32]) {
    accumulate_portable(weight, x, y)
}

/// Four input rows per pass over `y`, so the accumulator is loaded and stored a quarter as
/// often as the weights stream by; inlined into the feature-specific copies above, where the
/// compiler vectorises it at their width.
#[inline(always)]
fn accumulate_portable(weight: &[f32], x: &[f32], y: &mut [f32]) {
    let m = y.len();
    let mut rows = weight.chunks_exact(4 * m).zip(x.chunks_exact(4));
    for (w, x4) in &mut rows {
        let (w0, rest) = w.split_at(m);
        let (w1, rest) = rest.split_at(m);
        let (w2, w3) = rest.split_at(m);
        for o in 0..m {
            y[o] += x4[0] * w0[o] + x4[1] * w1[o] + x4[2] * w2[o] + x4[3] * w3[o];
        }
    }
    let done = 4 * (x.len() / 4);
    for (j, &xj) in x.iter().enumerate().skip(done) {
        let w = &weight[j * m..(j + 1) * m];
        for o in 0..m {
            y[o] += xj * w[o];
        }
    }
}

/// Weights narrower than float32, converted in registers: 16 (AVX-512) or 8 (AVX2 + F16C)
/// consecutive weights from a pointer as float32 lanes.
trait Narrow: Copy + Into<f32> {
    /// # Safety
    /// 16 weights from `p` are readable and the CPU has AVX-512F.
    #[cfg(target_arch = "x86_64")]
    unsafe fn load16(p: *const Self) -> std::arch::x86_64::__m512;
    /// # Safety
    /// 8 weights from `p` are readable and the CPU has AVX2 and F16C.
    #[cfg(target_arch = "x86_64")]
    unsafe fn load8(p: *const Self) -> std::arch::x86_64::__m256;
}

impl Narrow for half::f16 {
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn load16(p: *const Self) -> std::arch::x86_64::__m512 {
        use std::arch::x86_64::*;
        // SAFETY: the caller's contract.
        unsafe { _mm512_cvtph_ps(_mm256_loadu_si256(p.cast())) }
    }
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn load8(p: *const Self) -> std::arch::x86_64::__m256 {
        use std::arch::x86_64::*;
        // SAFETY: the caller's contract.
        unsafe { _mm256_cvtph_ps(_mm_loadu_si128(p.cast())) }
    }
}

impl Narrow for i8 {
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn load16(p: *const Self) -> std::arch::x86_64::__m512 {
        use std::arch::x86_64::*;
        // SAFETY: the caller's contract.
        unsafe { _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(_mm_loadu_si128(p.cast()))) }
    }
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn load8(p: *const Self) -> std::arch::x86_64::__m256 {
        use std::arch::x86_64::*;
        // SAFETY: the caller's contract.
        unsafe { _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(_mm_loadl_epi64(p.cast()))) }
    }
}

/// `y += Σ_j x_j W[j, :]` for narrow weights (half floats, or bytes whose scales the caller
/// applies), with the widest conversion the CPU has, else plain loops.
fn accumulate_narrow<T: Narrow>(weight: &[T], x: &[f32], y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports the feature the function is compiled for.
            return unsafe { accumulate_narrow_avx512(weight, x, y) };
        }
        if has_narrow_avx2() {
            // SAFETY: as above.
            return unsafe { accumulate_narrow_avx2(weight, x, y) };
        }
    }
    accumulate_narrow_portable(weight, x, y)
}

/// Whether the CPU has what [`accumulate_narrow_avx2`] is compiled for.
#[cfg(target_arch = "x86_64")]
fn has_narrow_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
        && std::arch::is_x86_feature_detected!("f16c")
}

fn accumulate_narrow_portable<T: Narrow>(weight: &[T], x: &[f32], y: &mut [f32]) {
    let m = y.len();
    for (j, &xj) in x.iter().enumerate() {
        for (yo, &w) in y.iter_mut().zip(&weight[j * m..(j + 1) * m]) {
            *yo += xj * w.into();
        }
    }
}

/// Generates a kernel of [`accumulate_narrow`] for one SIMD width: four rows of `W` per load
/// and store of `y` (one accumulator pass per row would load and store `y` once per weight
/// row: that, not the weights' memory traffic, bounds the narrow weight types), the rows past
/// the last multiple of four one by one, the outputs past the last multiple of the width as
/// scalars.
macro_rules! narrow_kernel {
    ($name:ident, $features:literal, $lanes:literal, $load:ident, $set1:ident, $loadu:ident,
     $storeu:ident, $fmadd:ident) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        unsafe fn $name<T: Narrow>(weight: &[T], x: &[f32], y: &mut [f32]) {
            use std::arch::x86_64::*;
            let m = y.len();
            let lanes = m - m % $lanes;
            let blocked = 4 * (x.len() / 4);
            for j in (0..blocked).step_by(4) {
                let r: [&[T]; 4] = std::array::from_fn(|k| &weight[(j + k) * m..(j + k + 1) * m]);
                let c = [
                    $set1(x[j]),
                    $set1(x[j + 1]),
                    $set1(x[j + 2]),
                    $set1(x[j + 3]),
                ];
                for o in (0..lanes).step_by($lanes) {
                    // SAFETY: o + lanes <= m: that many weights of each row and floats of `y`
                    // exist, and the CPU has the features.
                    unsafe {
                        let mut acc = $loadu(y.as_ptr().add(o));
                        for k in 0..4 {
                            acc = $fmadd(T::$load(r[k].as_ptr().add(o)), c[k], acc);
                        }
                        $storeu(y.as_mut_ptr().add(o), acc);
                    }
                }
                for o in lanes..m {
                    y[o] += (0..4).map(|k| x[j + k] * r[k][o].into()).sum::<f32>();
                }
            }
            for (j, &xj) in x.iter().enumerate().skip(blocked) {
                let row = &weight[j * m..(j + 1) * m];
                let c = $set1(xj);
                for o in (0..lanes).step_by($lanes) {
                    // SAFETY: as above.
                    unsafe {
                        let acc = $loadu(y.as_ptr().add(o));
                        $storeu(
                            y.as_mut_ptr().add(o),
                            $fmadd(T::$load(row.as_ptr().add(o)), c, acc),
                        );
                    }
                }
                for o in lanes..m {
                    y[o] += xj * row[o].into();
                }
            }
        }
    };
}

narrow_kernel!(
    accumulate_narrow_avx512,
    "avx512f",
    16,
    load16,
    _mm512_set1_ps,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_fmadd_ps
);
narrow_kernel!(
    accumulate_narrow_avx2,
    "avx2,fma,f16c",
    8,
    load8,
    _mm256_set1_ps,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_fmadd_ps
);

/// Mean and standard deviation of one input, per feature of one time step.
#[derive(Debug, Clone)]
pub struct Standardize {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// One body part's block, head and the joints (indices into the predicted set) it predicts.
#[derive(Debug, Clone)]
pub struct Part {
    pub block: Dense,
    pub head: Dense,
    pub joints: Vec<usize>,
}

/// The network's shape and weights (see the module documentation).
#[derive(Debug, Clone)]
pub struct Network {
    pub window: usize,
    pub imus: usize,
    pub joints: usize,
    pub horizon: usize,
    pub use_buffer: bool,
    /// With the buffer: `s` is an offset from the last buffered state (else from the mean).
    pub residual: bool,
    pub clip: f32,
    /// A standard score beyond this is out of distribution (counted by [`Network::forward`]).
    pub ood_k: f32,
    /// acc, ori, s, ṡ.
    pub standardize: [Standardize; 4],
    /// acc, ori and, with the buffer, s and ṡ.
    pub inputs: Vec<Dense>,
    pub trunk: Vec<Dense>,
    pub parts: Vec<Part>,
    /// The per-joint motion gate's head (trunk -> n, before its sigmoid), if the network has one.
    pub gate: Option<Dense>,
}

/// Per-evaluation buffers, allocated once per stream.
#[derive(Debug, Clone)]
pub struct Workspace {
    scores: Vec<f32>,
    features: Vec<f32>,
    hidden: [Vec<f32>; 2],
    part: Vec<f32>,
    head: Vec<f32>,
    gate: Vec<f32>,
}

fn shape_error(at: &str, reason: String) -> KinError {
    KinError::InvalidValue {
        name: "network",
        at: at.to_string(),
        reason,
    }
}

impl Network {
    /// Checks that the layers chain (each layer's inputs are what feeds it) and that the
    /// heads and statistics fit the joints, horizon, IMUs and window.
    pub fn validate(&self) -> Result<()> {
        let n = self.joints;
        let (m, i) = (self.window, self.imus);
        let widths = [m * i * 3, m * i * 9, (m - 1) * n, (m - 1) * n];
        let stats = [i * 3, i * 9, n, n];
        if m < 2 || self.horizon == 0 || n == 0 {
            return Err(shape_error(
                "shape",
                "need window >= 2, horizon and joints >= 1".into(),
            ));
        }
        for (k, s) in self.standardize.iter().enumerate() {
            if s.mean.len() != stats[k] || s.std.len() != stats[k] {
                return Err(shape_error(
                    "statistics",
                    format!("input {k} needs {}", stats[k]),
                ));
            }
            if s.std.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(shape_error(
                    "statistics",
                    "std must be finite and > 0".into(),
                ));
            }
        }
        let count = if self.use_buffer { 4 } else { 2 };
        if self.inputs.len() != count {
            return Err(shape_error("inputs", format!("need {count} input layers")));
        }
        for (k, layer) in self.inputs.iter().enumerate() {
            if layer.inputs != widths[k] {
                return Err(shape_error(
                    "inputs",
                    format!("layer {k} must read {}", widths[k]),
                ));
            }
        }
        let mut width: usize = self.inputs.iter().map(|l| l.outputs).sum();
        for layer in &self.trunk {
            if layer.inputs != width {
                return Err(shape_error("trunk", format!("a layer must read {width}")));
            }
            width = layer.outputs;
        }
        let mut covered = vec![false; n];
        for part in &self.parts {
            if part.block.inputs != width || part.head.inputs != part.block.outputs {
                return Err(shape_error(
                    "parts",
                    "a block or head does not chain".into(),
                ));
            }
            if part.head.outputs != self.horizon * 2 * part.joints.len() {
                return Err(shape_error(
                    "parts",
                    "a head must give K x 2 x its joints".into(),
                ));
            }
            for &j in &part.joints {
                if j >= n || covered[j] {
                    return Err(shape_error(
                        "parts",
                        format!("joint {j} is out of range or twice"),
                    ));
                }
                covered[j] = true;
            }
        }
        if covered.contains(&false) {
            return Err(shape_error("parts", "every joint needs a part".into()));
        }
        if let Some(gate) = &self.gate {
            if gate.inputs != width || gate.outputs != n {
                return Err(shape_error(
                    "gate",
                    format!("the gate must map {width} to {n}"),
                ));
            }
        }
        Ok(())
    }

    pub fn workspace(&self) -> Workspace {
        let scores = self.inputs.iter().map(|l| l.inputs).max().unwrap_or(0);
        let features: usize = self.inputs.iter().map(|l| l.outputs).sum();
        let widest = self
            .trunk
            .iter()
            .map(|l| l.outputs)
            .fold(features, usize::max);
        let part = self
            .parts
            .iter()
            .map(|p| p.block.outputs)
            .max()
            .unwrap_or(0);
        let head = self.parts.iter().map(|p| p.head.outputs).max().unwrap_or(0);
        Workspace {
            scores: vec![0.0; scores],
            features: vec![0.0; features],
            hidden: [vec![0.0; widest], vec![0.0; widest]],
            part: vec![0.0; part],
            head: vec![0.0; head],
            gate: vec![1.0; self.joints],
        }
    }

    /// [`Network::forward`] after checking the window's sizes and values (acc, ori, s and ṡ
    /// buffers, flat) and the outputs' sizes.
    pub fn predict(
        &self,
        ws: &mut Workspace,
        window: [&[f64]; 4],
        s: &mut [f64],
        sdot: &mut [f64],
    ) -> Result<f32> {
        let (m, i, n) = (self.window, self.imus, self.joints);
        let names = ["acc", "ori", "s_buffer", "sdot_buffer"];
        let sizes = [m * i * 3, m * i * 9, (m - 1) * n, (m - 1) * n];
        for ((name, size), values) in names.into_iter().zip(sizes).zip(window) {
            if values.len() != size {
                return Err(KinError::Shape {
                    name,
                    expected: size,
                    got: values.len(),
                    detail: "one window".into(),
                });
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(KinError::NonFinite { name, state: 0 });
            }
        }
        for (name, values) in [("s", &*s), ("sdot", &*sdot)] {
            if values.len() != self.horizon * n {
                return Err(KinError::Shape {
                    name,
                    expected: self.horizon * n,
                    got: values.len(),
                    detail: "horizon x n".into(),
                });
            }
        }
        let [acc, ori, s_buffer, sdot_buffer] = window;
        Ok(self.forward(ws, acc, ori, s_buffer, sdot_buffer, s, sdot))
    }

    /// The K-step prediction of one window: `acc` M x I x 3, `ori` M x I x 9, `s_buffer` and
    /// `sdot_buffer` (M-1) x n (float64, as the stream stores them); `s`, `sdot` K x n.
    /// Returns the fraction of the inputs' standard scores beyond `ood_k`.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        ws: &mut Workspace,
        acc: &[f64],
        ori: &[f64],
        s_buffer: &[f64],
        sdot_buffer: &[f64],
        s: &mut [f64],
        sdot: &mut [f64],
    ) -> f32 {
        let inputs: [&[f64]; 4] = [acc, ori, s_buffer, sdot_buffer];
        let (mut offset, mut beyond, mut features) = (0, 0usize, 0usize);
        for (k, layer) in self.inputs.iter().enumerate() {
            let stats = &self.standardize[k];
            let width = stats.mean.len();
            let x = &mut ws.scores[..layer.inputs];
            for (t, (z, &v)) in x.iter_mut().zip(inputs[k]).enumerate() {
                let f = t % width;
                let score = (v as f32 - stats.mean[f]) / stats.std[f];
                beyond += usize::from(score.abs() > self.ood_k);
                *z = score.clamp(-self.clip, self.clip);
            }
            features += layer.inputs;
            layer.apply(x, &mut ws.features[offset..offset + layer.outputs]);
            offset += layer.outputs;
        }
        let [a, b] = &mut ws.hidden;
        let (mut x, mut y): (&mut Vec<f32>, &mut Vec<f32>) = (a, b);
        let mut width = offset;
        x[..width].copy_from_slice(&ws.features[..width]);
        for layer in &self.trunk {
            layer.apply(&x[..width], &mut y[..layer.outputs]);
            width = layer.outputs;
            std::mem::swap(&mut x, &mut y);
        }
        if let Some(gate) = &self.gate {
            gate.apply(&x[..width], &mut ws.gate);
            for g in ws.gate.iter_mut() {
                *g = 1.0 / (1.0 + (-*g).exp());
            }
        }
        let n = self.joints;
        let s_std = &self.standardize[2].std;
        let (sdot_mean, sdot_std) = (&self.standardize[3].mean, &self.standardize[3].std);
        for part in &self.parts {
            let hidden = &mut ws.part[..part.block.outputs];
            part.block.apply(&x[..width], hidden);
            let out = &mut ws.head[..part.head.outputs];
            part.head.apply(hidden, out);
            let count = part.joints.len();
            for k in 0..self.horizon {
                for (c, &j) in part.joints.iter().enumerate() {
                    let origin = if self.use_buffer && self.residual {
                        s_buffer[s_buffer.len() - n + j]
                    } else {
                        f64::from(self.standardize[2].mean[j])
                    };
                    let row = 2 * count * k;
                    s[k * n + j] = origin + f64::from(out[row + c] * ws.gate[j] * s_std[j]);
                    sdot[k * n + j] = f64::from(sdot_mean[j] + out[row + count + c] * sdot_std[j]);
                }
            }
        }
        beyond as f32 / features as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type Kernel<T> = unsafe fn(&[T], &[f32], &mut [f32]);

    /// Every SIMD kernel the CPU runs gives the plain loop's sums (up to summation order), on
    /// sizes that leave remainders of rows and lanes.
    fn kernels_agree<T: Narrow>(weights: Vec<T>, x: &[f32], m: usize) {
        let mut reference = vec![0.5; m];
        accumulate_narrow_portable(&weights, x, &mut reference);
        #[cfg(target_arch = "x86_64")]
        {
            let mut kernels: Vec<Kernel<T>> = Vec::new();
            if std::arch::is_x86_feature_detected!("avx512f") {
                kernels.push(accumulate_narrow_avx512::<T>);
            }
            if has_narrow_avx2() {
                kernels.push(accumulate_narrow_avx2::<T>);
            }
            for kernel in kernels {
                let mut y = vec![0.5; m];
                // SAFETY: the CPU has the kernel's features (checked above).
                unsafe { kernel(&weights, x, &mut y) };
                for (a, b) in y.iter().zip(&reference) {
                    assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn narrow_kernels_match_the_plain_loop() {
        let (inputs, m) = (11, 37);
        let x: Vec<f32> = (0..inputs).map(|j| (j as f32 * 0.7).sin()).collect();
        let w: Vec<f32> = (0..inputs * m).map(|k| (k as f32 * 0.37).cos()).collect();
        kernels_agree(w.iter().map(|&v| half::f16::from_f32(v)).collect(), &x, m);
        kernels_agree(
            w.iter().map(|&v| (v * 127.0).round() as i8).collect(),
            &x,
            m,
        );
    }
}
