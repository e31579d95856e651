//! The fast planning path: the objectives of [`super::objective`] (Eqs. 11–12) with a
//! hand-written forward pass and a hand-written reverse pass, batch 1, on the CPU.
//!
//! candle stays the training path and the reference ([`Problem`]). Planning evaluates the same
//! small MLPs hundreds of times per step, where candle's per-op overhead and its weight
//! gradients (planning needs none) dominate. A [`FastProblem`] copies the weights of π, the
//! critic, r̂ and Ψ into plain row-major buffers once per planning call (the weights change
//! between episodes; [`FastProblem::load`] refreshes them in place) and then evaluates the
//! objective and its gradient with respect to the decision actions without allocating.
//!
//! - Every layer is `y = W x + b`, ReLU between layers, linear last layer (as [`Mlp`]). Hidden
//!   layers store W transposed (input-major: row `i` holds the weights leaving input `i`), so
//!   the forward pass reads only the rows of inputs the ReLU left nonzero, and the reverse pass
//!   forms only the input gradients the ReLU lets through, one contiguous dot product each
//!   (roughly half the rows either way). The last layer (few outputs) keeps candle's
//!   output-major layout: one dot product per output forward, one row update per output back.
//! - The forward pass keeps every layer's pre-activations (the tape); the reverse pass reads the
//!   ReLU masks from them (`x ≥ 0` passes gradient, as candle's ReLU). No weight gradients.
//! - The critic and r̂ terms of all time steps are independent once the states are unrolled, so
//!   each network runs once on a batch of rows; only Ψ is sequential.
//! - With a V critic `Q(z_j, a_j) := V(Ψ(z_j, a_j)) = V(z_{j+1})`: the unrolled state is reused
//!   rather than evaluating Ψ twice (the reference does; it is the same function).
//!
//! Vectorisation: the row updates `y += v·w` are plain slice loops the compiler vectorises,
//! with the partial sums of one block of outputs held in registers. The dot products use
//! [`pulp`]'s safe SIMD vectors: LLVM does not reassociate a float sum, and its vectorisation of
//! hand-split partial sums proved unreliable (two lanes wide, or shuffles across rows). One
//! [`pulp::Arch::dispatch`] per call compiles the whole pass for the CPU at hand (AVX2 + FMA
//! where present, portable code elsewhere), with no `unsafe` here and no `-C target-cpu`.
//!
//! The core is generic over [`Real`]: `f32` for planning, `f64` for finite-difference checks.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Mul, Range};

use candle_core::{Result, Storage, Tensor};
use candle_nn::Linear;
use pulp::{Arch, Simd, WithSimd};

mod head;

use super::objective::{Objective, Problem};
use crate::ddpg::CriticKind;
use crate::nn::Mlp;

mod sealed {
    use pulp::Simd;

    /// The explicit-SIMD kernels behind [`super::Real`] (not nameable outside this module).
    pub trait Kernels: Sized {
        /// `⟨a, b⟩` for slices of equal length.
        fn dot<S: Simd>(simd: S, a: &[Self], b: &[Self]) -> Self;
        /// `⟨w_k, x⟩` for four rows `w_k` as long as `x`, reading `x` once.
        fn dot4<S: Simd>(simd: S, w: [&[Self]; 4], x: &[Self]) -> [Self; 4];
    }

    /// The kernels for one scalar type, written once for f32 and f64.
    macro_rules! kernels {
        ($t:ty, $as_simd:ident, $splat:ident, $fma:ident, $add:ident, $reduce:ident) => {
            impl Kernels for $t {
                /// Four independent vector accumulators (to hide the FMA latency), then the
                /// vector remainder, a horizontal sum and the scalar tail.
                #[inline(always)]
                fn dot<S: Simd>(simd: S, a: &[$t], b: &[$t]) -> $t {
                    let ((a, a_tail), (b, b_tail)) = (S::$as_simd(a), S::$as_simd(b));
                    let ((a4, a_rest), (b4, b_rest)) = (pulp::as_arrays::<4, _>(a), pulp::as_arrays::<4, _>(b));
                    let mut acc = [simd.$splat(0.0); 4];
                    for (x, y) in a4.iter().zip(b4) {
                        for ((s, &x), &y) in acc.iter_mut().zip(x).zip(y) {
                            *s = simd.$fma(x, y, *s);
                        }
                    }
                    for (&x, &y) in a_rest.iter().zip(b_rest) {
                        acc[0] = simd.$fma(x, y, acc[0]);
                    }
                    let sum = simd.$add(simd.$add(acc[0], acc[1]), simd.$add(acc[2], acc[3]));
                    a_tail.iter().zip(b_tail).fold(simd.$reduce(sum), |s, (&x, &y)| s + x * y)
                }

                /// Two accumulators per row: eight independent FMA chains, and each vector of
                /// `x` loaded once for the four rows.
                #[inline(always)]
                fn dot4<S: Simd>(simd: S, w: [&[$t]; 4], x: &[$t]) -> [$t; 4] {
                    let (xv, x_tail) = S::$as_simd(x);
                    let (x2, x_rest) = pulp::as_arrays::<2, _>(xv);
                    let w2 = w.map(|w| pulp::as_arrays::<2, _>(S::$as_simd(w).0));
                    let mut acc = [[simd.$splat(0.0); 2]; 4];
                    let rows = w2[0].0.iter().zip(w2[1].0).zip(w2[2].0).zip(w2[3].0);
                    for (xs, (((w0, w1), w2), w3)) in x2.iter().zip(rows) {
                        for (acc, w) in acc.iter_mut().zip([w0, w1, w2, w3]) {
                            acc[0] = simd.$fma(w[0], xs[0], acc[0]);
                            acc[1] = simd.$fma(w[1], xs[1], acc[1]);
                        }
                    }
                    let mut out = [0.0; 4];
                    for (k, (out, acc)) in out.iter_mut().zip(&mut acc).enumerate() {
                        if let (Some(&x), Some(&w)) = (x_rest.first(), w2[k].1.first()) {
                            acc[0] = simd.$fma(w, x, acc[0]);
                        }
                        let w_tail = &w[k][w[k].len() - x_tail.len()..];
                        let sum = simd.$reduce(simd.$add(acc[0], acc[1]));
                        *out = x_tail.iter().zip(w_tail).fold(sum, |s, (&x, &w)| s + x * w);
                    }
                    out
                }
            }
        };
    }

    kernels!(f32, as_simd_f32s, splat_f32s, mul_add_e_f32s, add_f32s, reduce_sum_f32s);
    kernels!(f64, as_simd_f64s, splat_f64s, mul_add_e_f64s, add_f64s, reduce_sum_f64s);
}

/// The scalar the fast path computes in: `f32` (planning) or `f64` (finite-difference checks).
pub trait Real:
    sealed::Kernels
    + Copy
    + Default
    + Debug
    + PartialOrd
    + Add<Output = Self>
    + Mul<Output = Self>
    + AddAssign
    + Send
    + Sync
    + 'static
{
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// Converts a weight.
    fn from_f32(v: f32) -> Self;
    /// Converts an objective weight `w_j`.
    fn from_f64(v: f64) -> Self;
    /// Widens for the objective's value.
    fn to_f64(self) -> f64;
    /// The hyperbolic tangent (the actor's squashing).
    fn tanh(self) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f32::tanh(self)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v as f64
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
}

// ---------------------------------------------------------------------------------------------
// Helpers. Everything a pass calls is `#[inline(always)]`: it is then compiled inside the
// pass's SIMD dispatch, with the CPU's vector instructions.

/// `y += a x`, elementwise (vectorised by the compiler).
#[inline(always)]
fn axpy<T: Real>(y: &mut [T], a: T, x: &[T]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// A layer's input as the layer sees it: after the previous layer's ReLU (`relu_in`) or raw.
#[inline(always)]
fn activation<T: Real>(v: T, relu_in: bool) -> T {
    if relu_in && v <= T::ZERO {
        T::ZERO
    } else {
        v
    }
}

/// Whether gradient flows back into an input: always into a raw input; behind a ReLU where
/// `x ≥ 0` (candle's convention at 0).
#[inline(always)]
fn passes<T: Real>(v: T, relu_in: bool) -> bool {
    !relu_in || v >= T::ZERO
}

/// Lists the indices `i` with `keep(x_i)` at the front of `active` (at least as long as `x`)
/// without a branch per element, which a ReLU pattern would mispredict; returns how many.
#[inline(always)]
fn select<T: Copy>(x: &[T], keep: impl Fn(T) -> bool, active: &mut [usize]) -> usize {
    let mut n = 0;
    for (i, &v) in x.iter().enumerate() {
        active[n] = i;
        n += keep(v) as usize;
    }
    n
}

/// Rows `r` of a buffer holding `width` values per row.
#[inline(always)]
fn rows<'a, T>(buf: &'a [T], width: usize, r: &Range<usize>) -> &'a [T] {
    &buf[r.start * width..r.end * width]
}

/// Rows `r` of a buffer holding `width` values per row, mutably.
#[inline(always)]
fn rows_mut<'a, T>(buf: &'a mut [T], width: usize, r: &Range<usize>) -> &'a mut [T] {
    &mut buf[r.start * width..r.end * width]
}

/// Calls `f` with the f32 values of a contiguous CPU tensor, read in place.
fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else {
        candle_core::bail!("the fast planner reads CPU tensors only");
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("the fast planner reads contiguous tensors only");
    };
    Ok(f(&cpu.as_slice::<f32>()?[start..end]))
}

// ---------------------------------------------------------------------------------------------
// Layers and networks.

/// How a layer stores W `[outputs, inputs]`, by the passes it serves.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
enum Layout {
    /// Hidden layers (wide outputs): `w[i·outputs + o] = W[o, i]`, row `i` the weights leaving
    /// input `i`. Forward adds one row per nonzero input; reverse takes one dot product per
    /// input that passes gradient.
    #[default]
    InputMajor,
    /// The last layer (a few outputs: Ψ̄'s latent, π's action, a value): candle's own
    /// `w[o·inputs + i] = W[o, i]`. Forward takes one dot product per output; reverse adds one
    /// row per output.
    OutputMajor,
}

/// Output columns whose partial sums [`Dense::forward_by_inputs`] keeps in registers while it
/// runs over the active inputs: 32 f32 are four AVX registers.
const BLOCK: usize = 32;

/// One fully connected layer `y = W x + b`.
#[derive(Default)]
struct Dense<T> {
    inputs: usize,
    outputs: usize,
    layout: Layout,
    w: Vec<T>,
    bias: Vec<T>,
}

impl<T: Real> Dense<T> {
    /// Overwrites this layer with a candle layer (`weight` `[out, in]`, `bias` `[out]`) stored
    /// in `layout`, reusing the buffers.
    fn load(&mut self, layer: &Linear, layout: Layout) -> Result<()> {
        let (outputs, inputs) = layer.weight().dims2()?;
        (self.inputs, self.outputs, self.layout) = (inputs, outputs, layout);
        self.w.clear();
        self.w.reserve_exact(inputs * outputs);
        with_values(layer.weight(), |w| match layout {
            // Column by column of W: the strided reads touch `outputs` cache lines, which stay
            // in L1 for the next columns; the writes are sequential.
            Layout::InputMajor => {
                for i in 0..inputs {
                    self.w.extend(w[i..].iter().step_by(inputs).map(|&v| T::from_f32(v)));
                }
            }
            Layout::OutputMajor => self.w.extend(w.iter().map(|&v| T::from_f32(v))),
        })?;
        self.bias.clear();
        match layer.bias() {
            Some(b) => with_values(b, |b| self.bias.extend(b.iter().map(|&v| T::from_f32(v))))?,
            None => self.bias.resize(outputs, T::ZERO),
        }
        Ok(())
    }

    /// Folds a standardisation of the first `mean.len()` inputs, x ↦ (x − μ) / σ, into the
    /// weights and bias, so the layer reads raw inputs.
    fn fold_input(&mut self, mean: &[f32], std: &[f32]) {
        for (i, (&mu, &sd)) in mean.iter().zip(std).enumerate() {
            for o in 0..self.outputs {
                let k = match self.layout {
                    Layout::InputMajor => i * self.outputs + o,
                    Layout::OutputMajor => o * self.inputs + i,
                };
                self.w[k] = self.w[k] * T::from_f64(1.0 / sd as f64);
                self.bias[o] += self.w[k] * T::from_f32(-mu);
            }
        }
    }

    /// Row `k` of the stored weights: input `k`'s or output `k`'s, by the layout.
    #[inline(always)]
    fn row(&self, k: usize) -> &[T] {
        let n = match self.layout {
            Layout::InputMajor => self.outputs,
            Layout::OutputMajor => self.inputs,
        };
        &self.w[k * n..(k + 1) * n]
    }

    /// Forward over a batch of rows: `y_r = W x̃_r + b`, x̃ the layer's view of its input
    /// ([`activation`]).
    #[inline(always)]
    fn forward<S: Simd>(&self, simd: S, x: &[T], relu_in: bool, y: &mut [T], scratch: &mut Scratch<T>) {
        match self.layout {
            Layout::InputMajor => self.forward_by_inputs(x, relu_in, y, &mut scratch.active),
            Layout::OutputMajor => self.forward_by_outputs(simd, x, relu_in, y, &mut scratch.row),
        }
    }

    /// Reverse over a batch of rows: `∂f/∂x_r = Wᵀ ∂f/∂y_r`, zero where the input passes no
    /// gradient ([`passes`]); behind a ReLU that is the gradient with respect to the previous
    /// layer's pre-activation.
    #[inline(always)]
    fn backward<S: Simd>(&self, simd: S, x: &[T], relu_in: bool, g_y: &[T], g_x: &mut [T], scratch: &mut Scratch<T>) {
        match self.layout {
            Layout::InputMajor => self.backward_by_inputs(simd, x, relu_in, g_y, g_x, &mut scratch.active),
            Layout::OutputMajor => self.backward_by_outputs(x, relu_in, g_y, g_x),
        }
    }

    /// `y_r = b + Σ_i x̃_{r,i} Wᵀ_i` over the nonzero x̃ only, a [`BLOCK`] of outputs at a time.
    #[inline(always)]
    fn forward_by_inputs(&self, x: &[T], relu_in: bool, y: &mut [T], active: &mut [usize]) {
        let full = self.outputs / BLOCK * BLOCK;
        for (x_r, y_r) in x.chunks_exact(self.inputs).zip(y.chunks_exact_mut(self.outputs)) {
            let n = select(x_r, |v| activation(v, relu_in) != T::ZERO, active);
            let active = &active[..n];
            for (start, y_b) in (0..full).step_by(BLOCK).zip(y_r.chunks_exact_mut(BLOCK)) {
                let mut acc: [T; BLOCK] = self.bias[start..start + BLOCK].try_into().expect("one block");
                for &i in active {
                    let w: &[T; BLOCK] = self.row(i)[start..start + BLOCK].try_into().expect("one block");
                    let v = x_r[i];
                    for (s, &w) in acc.iter_mut().zip(w) {
                        *s += v * w;
                    }
                }
                y_b.copy_from_slice(&acc);
            }
            y_r[full..].copy_from_slice(&self.bias[full..]);
            for &i in active {
                axpy(&mut y_r[full..], x_r[i], &self.row(i)[full..]);
            }
        }
    }

    /// `∂f/∂x_{r,i} = ⟨Wᵀ_i, ∂f/∂y_r⟩` for the inputs that pass gradient, four at a time; else 0.
    #[inline(always)]
    fn backward_by_inputs<S: Simd>(
        &self,
        simd: S,
        x: &[T],
        relu_in: bool,
        g_y: &[T],
        g_x: &mut [T],
        active: &mut [usize],
    ) {
        let rows = x.chunks_exact(self.inputs).zip(g_y.chunks_exact(self.outputs));
        for ((x_r, g_y_r), g_x_r) in rows.zip(g_x.chunks_exact_mut(self.inputs)) {
            g_x_r.fill(T::ZERO);
            let n = select(x_r, |v| passes(v, relu_in), active);
            let mut quads = active[..n].chunks_exact(4);
            for q in &mut quads {
                let dots = T::dot4(simd, [self.row(q[0]), self.row(q[1]), self.row(q[2]), self.row(q[3])], g_y_r);
                for (&i, d) in q.iter().zip(dots) {
                    g_x_r[i] = d;
                }
            }
            for &i in quads.remainder() {
                g_x_r[i] = T::dot(simd, self.row(i), g_y_r);
            }
        }
    }

    /// `y_{r,o} = b_o + ⟨W_o, x̃_r⟩`; `x_act` holds one row of x̃.
    #[inline(always)]
    fn forward_by_outputs<S: Simd>(&self, simd: S, x: &[T], relu_in: bool, y: &mut [T], x_act: &mut [T]) {
        let x_act = &mut x_act[..self.inputs];
        for (x_r, y_r) in x.chunks_exact(self.inputs).zip(y.chunks_exact_mut(self.outputs)) {
            for (a, &v) in x_act.iter_mut().zip(x_r) {
                *a = activation(v, relu_in);
            }
            for (o, (y, &b)) in y_r.iter_mut().zip(&self.bias).enumerate() {
                *y = b + T::dot(simd, self.row(o), x_act);
            }
        }
    }

    /// `∂f/∂x_r = Σ_o ∂f/∂y_{r,o} W_o`, then zero where the input passes no gradient.
    #[inline(always)]
    fn backward_by_outputs(&self, x: &[T], relu_in: bool, g_y: &[T], g_x: &mut [T]) {
        let rows = x.chunks_exact(self.inputs).zip(g_y.chunks_exact(self.outputs));
        for ((x_r, g_y_r), g_x_r) in rows.zip(g_x.chunks_exact_mut(self.inputs)) {
            g_x_r.fill(T::ZERO);
            for (o, &g) in g_y_r.iter().enumerate() {
                axpy(g_x_r, g, self.row(o));
            }
            for (g, &v) in g_x_r.iter_mut().zip(x_r) {
                if !passes(v, relu_in) {
                    *g = T::ZERO;
                }
            }
        }
    }
}

/// A ReLU MLP with a linear last layer, as [`Mlp`].
#[derive(Default)]
struct Net<T> {
    layers: Vec<Dense<T>>,
}

/// One network's buffers for a batch of rows: the inputs, every layer's pre-activation (the
/// last one is the output), the objective's gradients with respect to each, and scratch.
#[derive(Default)]
struct Tape<T> {
    input: Vec<T>,
    pre: Vec<Vec<T>>,
    g_input: Vec<T>,
    g_pre: Vec<Vec<T>>,
    scratch: Scratch<T>,
}

/// One row's scratch for a layer: its activated input, the indices of its active inputs.
#[derive(Default)]
struct Scratch<T> {
    row: Vec<T>,
    active: Vec<usize>,
}

impl<T: Real> Net<T> {
    /// Overwrites this network with a candle MLP's values, reusing the buffers: hidden layers
    /// input-major, the last layer output-major.
    fn load(&mut self, mlp: &Mlp) -> Result<()> {
        let n = mlp.layers().len();
        if n == 0 {
            candle_core::bail!("the fast planner needs networks with at least one layer");
        }
        self.layers.resize_with(n, Dense::default);
        for (l, (dense, layer)) in self.layers.iter_mut().zip(mlp.layers()).enumerate() {
            dense.load(layer, if l + 1 == n { Layout::OutputMajor } else { Layout::InputMajor })?;
        }
        Ok(())
    }

    fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    fn outputs(&self) -> usize {
        self.layers[self.layers.len() - 1].outputs
    }

    /// Sizes `tape` for `capacity` rows, reusing its buffers.
    fn fit(&self, tape: &mut Tape<T>, capacity: usize) {
        tape.input.resize(capacity * self.inputs(), T::ZERO);
        tape.g_input.resize(capacity * self.inputs(), T::ZERO);
        let widest = self.layers.iter().map(|l| l.inputs).max().unwrap_or(0);
        tape.scratch.row.resize(widest, T::ZERO);
        tape.scratch.active.resize(widest, 0);
        for buffers in [&mut tape.pre, &mut tape.g_pre] {
            buffers.resize_with(self.layers.len(), Vec::new);
            for (b, layer) in buffers.iter_mut().zip(&self.layers) {
                b.resize(capacity * layer.outputs, T::ZERO);
            }
        }
    }

    /// The forward pass of rows `r` (inputs in `tape.input`); outputs in the last `tape.pre`.
    #[inline(always)]
    fn forward<S: Simd>(&self, simd: S, tape: &mut Tape<T>, r: &Range<usize>) {
        for (l, layer) in self.layers.iter().enumerate() {
            let (before, here) = tape.pre.split_at_mut(l);
            let (x, relu_in) = match before.last() {
                None => (rows(&tape.input, layer.inputs, r), false),
                Some(prev) => (rows(prev, layer.inputs, r), true),
            };
            layer.forward(simd, x, relu_in, rows_mut(&mut here[0], layer.outputs, r), &mut tape.scratch);
        }
    }

    /// The reverse pass of rows `r`: from `∂f/∂output` in the last `tape.g_pre` to `∂f/∂input`
    /// in `tape.g_input`, reading the pre-activations the forward pass kept.
    #[inline(always)]
    fn backward<S: Simd>(&self, simd: S, tape: &mut Tape<T>, r: &Range<usize>) {
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let (g_before, g_here) = tape.g_pre.split_at_mut(l);
            let g_y = rows(&g_here[0], layer.outputs, r);
            let (x, relu_in, g_x) = match l {
                0 => (&tape.input, false, &mut tape.g_input),
                _ => (&tape.pre[l - 1], true, &mut g_before[l - 1]),
            };
            let (x, g_x) = (rows(x, layer.inputs, r), rows_mut(g_x, layer.inputs, r));
            layer.backward(simd, x, relu_in, g_y, g_x, &mut tape.scratch);
        }
    }

    /// The output of row `j`.
    #[inline(always)]
    fn output<'t>(&self, tape: &'t Tape<T>, j: usize) -> &'t [T] {
        let n = self.outputs();
        &tape.pre[self.layers.len() - 1][j * n..(j + 1) * n]
    }

    /// `∂f/∂output` of row `j`, to be filled before [`Net::backward`].
    #[inline(always)]
    fn g_output<'t>(&self, tape: &'t mut Tape<T>, j: usize) -> &'t mut [T] {
        let n = self.outputs();
        &mut tape.g_pre[self.layers.len() - 1][j * n..(j + 1) * n]
    }
}

// ---------------------------------------------------------------------------------------------
// The planning problem.

/// One term of the objective scored by the critic or r̂: its time step `j` and weight.
#[derive(Debug, Clone, Copy)]
struct Term<T> {
    j: usize,
    weight: T,
}

/// A [`Problem`] compiled for fast evaluation: the same objective and the same numbers (within
/// f32 rounding), no allocation per evaluation. Build one per planning call with
/// [`FastProblem::new`], or refresh one with [`FastProblem::load`], which reuses every buffer
/// while the sizes stay the same.
pub struct FastProblem<T: Real = f32> {
    arch: Arch,
    critic_kind: CriticKind,
    horizon: usize,
    action: usize,
    state: usize,
    latent: usize,
    actor: Net<T>,
    critic: Net<T>,
    /// Loaded for f_r+Q only.
    reward: Net<T>,
    psi: Net<T>,
    /// Ψ̄'s residual and sphere projection.
    head: head::Head<T>,
    /// Ψ steps unrolled: H, or H + 1 with a V critic (`Q(z_H, a_H) = V(Ψ(z_H, a_H))`).
    steps: usize,
    critic_terms: Vec<Term<T>>,
    reward_terms: Vec<Term<T>>,
    actor_tape: Tape<T>,
    psi_tape: Tape<T>,
    critic_tape: Tape<T>,
    reward_tape: Tape<T>,
    /// `z_0 … z_steps`, one state per row.
    states: Vec<T>,
    /// `∂f/∂z_j`, one row per state.
    g_states: Vec<T>,
}

impl<T: Real> FastProblem<T> {
    /// Copies the networks and the objective of `problem` (CPU tensors only).
    pub fn new(problem: &Problem) -> Result<Self> {
        let mut fast = Self {
            arch: Arch::new(),
            critic_kind: CriticKind::Q,
            horizon: 0,
            action: 0,
            state: 0,
            latent: 0,
            actor: Net::default(),
            critic: Net::default(),
            reward: Net::default(),
            psi: Net::default(),
            head: head::Head::default(),
            steps: 0,
            critic_terms: Vec::new(),
            reward_terms: Vec::new(),
            actor_tape: Tape::default(),
            psi_tape: Tape::default(),
            critic_tape: Tape::default(),
            reward_tape: Tape::default(),
            states: Vec::new(),
            g_states: Vec::new(),
        };
        fast.load(problem)?;
        Ok(fast)
    }

    /// Replaces the networks and the objective with those of `problem` (new weights after
    /// training, or another horizon or objective); allocates only where a buffer must grow.
    pub fn load(&mut self, problem: &Problem) -> Result<()> {
        let ddpg = problem.ddpg;
        let cfg = problem.psi.config();
        (self.horizon, self.action, self.state, self.latent) =
            (problem.horizon(), problem.action_dim(), cfg.state(), cfg.latent);
        self.critic_kind = ddpg.config().critic;
        self.actor.load(ddpg.actor.mlp())?;
        self.critic.load(ddpg.critic.mlp())?;
        let stats = ddpg.state_stats()?;
        if let Some((mean, std)) = &stats {
            self.actor.layers[0].fold_input(mean, std);
            self.critic.layers[0].fold_input(mean, std);
        }
        self.psi.load(problem.psi.mlp())?;
        let (s, m) = (self.state, self.action);
        let critic_in = if self.critic_kind == CriticKind::Q { s + m } else { s };
        let sizes = [
            (self.psi.inputs(), s + m, "Ψ's input"),
            (self.psi.outputs(), self.latent, "Ψ's output"),
            (self.actor.inputs(), s, "π's input"),
            (self.actor.outputs(), m, "π's output"),
            (self.critic.inputs(), critic_in, "the critic's input"),
            (self.critic.outputs(), 1, "the critic's output"),
        ];
        if let Some((got, want, what)) = sizes.into_iter().find(|(got, want, _)| got != want) {
            candle_core::bail!("{what} has {got} values, the problem needs {want}");
        }

        // Which network scores which time step (Eqs. 11–12).
        let h = self.horizon;
        let w = |j: usize| T::from_f64(problem.weights[j]);
        self.critic_terms.clear();
        self.reward_terms.clear();
        match problem.objective {
            // f_Q, Eq. 11: Σ_{j=0..H} w_j Q(z_j, a_j).
            Objective::Q => self.critic_terms.extend((0..=h).map(|j| Term { j, weight: w(j) })),
            // f_r+Q, Eq. 12: Σ_{j=1..H−1} w_j r̂(z_j) + w_H Q(z_H, a_H).
            Objective::Rq => {
                self.reward_terms.extend((1..h).map(|j| Term { j, weight: w(j) }));
                self.critic_terms.push(Term { j: h, weight: w(h) });
                self.reward.load(ddpg.reward.mlp())?;
                if let Some((mean, std)) = &stats {
                    self.reward.layers[0].fold_input(mean, std);
                }
                if (self.reward.inputs(), self.reward.outputs()) != (s, 1) {
                    candle_core::bail!("r̂ must map a state to one value");
                }
                self.reward.fit(&mut self.reward_tape, self.reward_terms.len());
            }
            // final-Q: Q(z_H, a_H).
            Objective::Final => self.critic_terms.push(Term { j: h, weight: T::ONE }),
        }
        self.steps = match self.critic_kind {
            CriticKind::Q => h,
            CriticKind::V => h + 1,
        };
        self.actor.fit(&mut self.actor_tape, 1);
        self.psi.fit(&mut self.psi_tape, self.steps.max(1));
        self.head.load(cfg, self.steps.max(1));
        self.critic.fit(&mut self.critic_tape, self.critic_terms.len());
        self.states.resize((self.steps + 1) * s, T::ZERO);
        self.g_states.resize((self.steps + 1) * s, T::ZERO);
        Ok(())
    }

    /// The horizon H.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The action size m.
    pub fn action_dim(&self) -> usize {
        self.action
    }

    /// The state size (stack × latent).
    pub fn state_dim(&self) -> usize {
        self.state
    }

    /// The number of decision variables, `(H + 1) × m`.
    pub fn plan_len(&self) -> usize {
        (self.horizon + 1) * self.action
    }

    /// Algorithm 1's initial plan, as [`Problem::initial_plan`]: `a_0 = π(z_0)`, then
    /// `z_k = Ψ(z_{k−1}, a_{k−1})`, `a_k = π(z_k)`; `(H+1) × m` values, row by row.
    ///
    /// # Panics
    /// If `z0` is not one state.
    pub fn initial_plan(&mut self, z0: &[T]) -> Vec<T> {
        let mut plan = vec![T::ZERO; self.plan_len()];
        self.initial_plan_into(z0, &mut plan);
        plan
    }

    /// [`FastProblem::initial_plan`] into a caller's buffer of [`FastProblem::plan_len`] values.
    ///
    /// # Panics
    /// If `z0` is not one state or `plan` has the wrong length.
    pub fn initial_plan_into(&mut self, z0: &[T], plan: &mut [T]) {
        self.check(z0, plan);
        self.arch.dispatch(InitialPlan { problem: self, z0, plan });
    }

    /// The objective at `plan` (`(H+1) × m` normalised actions, row by row) from state `z0`.
    ///
    /// # Panics
    /// If `z0` is not one state or `plan` has the wrong length.
    pub fn value_of(&mut self, z0: &[T], plan: &[T]) -> f64 {
        self.check(z0, plan);
        self.arch.dispatch(Evaluate { problem: self, z0, plan, grad: None })
    }

    /// The objective at `plan` and, in `grad_out` ([`FastProblem::plan_len`] values), its
    /// gradient with respect to every decision action; as [`Problem::value_and_grad`].
    ///
    /// # Panics
    /// If `z0` is not one state, or `plan` or `grad_out` has the wrong length.
    pub fn value_and_grad(&mut self, z0: &[T], plan: &[T], grad_out: &mut [T]) -> f64 {
        self.check(z0, plan);
        assert_eq!(grad_out.len(), self.plan_len(), "the gradient holds one value per decision variable");
        self.arch.dispatch(Evaluate { problem: self, z0, plan, grad: Some(grad_out) })
    }

    fn check(&self, z0: &[T], plan: &[T]) {
        assert_eq!(z0.len(), self.state, "z0 is one state");
        assert_eq!(plan.len(), self.plan_len(), "a plan holds (H + 1) × m actions");
    }

    /// `z_{j+1} = Ψ(z_j, a_j)` (Eq. 4) into `states`, keeping Ψ's tape in row `j`.
    #[inline(always)]
    fn psi_step<S: Simd>(&mut self, simd: S, j: usize, plan: &[T]) {
        let (s, m) = (self.state, self.action);
        let input = &mut self.psi_tape.input[j * (s + m)..(j + 1) * (s + m)];
        input[..s].copy_from_slice(&self.states[j * s..(j + 1) * s]);
        input[s..].copy_from_slice(&plan[j * m..(j + 1) * m]);
        self.psi.forward(simd, &mut self.psi_tape, &(j..j + 1));
        let newest = self.head.forward(j, &self.states[j * s..(j + 1) * s], self.psi.output(&self.psi_tape, j));
        let (done, next) = self.states.split_at_mut((j + 1) * s);
        crate::dynamics::stack::rotate_into(&done[j * s..], newest, &mut next[..s]);
    }

    /// Algorithm 1's initialisation: `a_k = tanh(π(z_k))`, `z_{k+1} = Ψ(z_k, a_k)`.
    #[inline(always)]
    fn fill_initial_plan<S: Simd>(&mut self, simd: S, z0: &[T], plan: &mut [T]) {
        let (s, m) = (self.state, self.action);
        self.states[..s].copy_from_slice(z0);
        for k in 0..=self.horizon {
            self.actor_tape.input.copy_from_slice(&self.states[k * s..(k + 1) * s]);
            self.actor.forward(simd, &mut self.actor_tape, &(0..1));
            for (a, &u) in plan[k * m..(k + 1) * m].iter_mut().zip(self.actor.output(&self.actor_tape, 0)) {
                *a = u.tanh();
            }
            if k < self.horizon {
                self.psi_step(simd, k, plan);
            }
        }
    }

    /// The forward pass: unroll Ψ, then score every term, one batch per network.
    #[inline(always)]
    fn forward<S: Simd>(&mut self, simd: S, z0: &[T], plan: &[T]) -> f64 {
        let (s, m) = (self.state, self.action);
        self.states[..s].copy_from_slice(z0);
        for j in 0..self.steps {
            self.psi_step(simd, j, plan);
        }
        // Critic rows: Q(z_j, a_j) reads [z_j, a_j]; a V critic reads z_{j+1} = Ψ(z_j, a_j).
        let width = self.critic.inputs();
        for (t, row) in self.critic_terms.iter().zip(self.critic_tape.input.chunks_exact_mut(width)) {
            match self.critic_kind {
                CriticKind::Q => {
                    row[..s].copy_from_slice(&self.states[t.j * s..(t.j + 1) * s]);
                    row[s..].copy_from_slice(&plan[t.j * m..(t.j + 1) * m]);
                }
                CriticKind::V => row.copy_from_slice(&self.states[(t.j + 1) * s..(t.j + 2) * s]),
            }
        }
        self.critic.forward(simd, &mut self.critic_tape, &(0..self.critic_terms.len()));
        // r̂ rows (f_r+Q): r̂(z_j).
        if !self.reward_terms.is_empty() {
            for (t, row) in self.reward_terms.iter().zip(self.reward_tape.input.chunks_exact_mut(s)) {
                row.copy_from_slice(&self.states[t.j * s..(t.j + 1) * s]);
            }
            self.reward.forward(simd, &mut self.reward_tape, &(0..self.reward_terms.len()));
        }
        // Eqs. 11–12: the weighted sum of the terms.
        let critic = self.critic_terms.iter().enumerate().map(|(k, t)| (t, self.critic.output(&self.critic_tape, k)));
        let reward = self.reward_terms.iter().enumerate().map(|(k, t)| (t, self.reward.output(&self.reward_tape, k)));
        critic.chain(reward).map(|(t, out)| (t.weight * out[0]).to_f64()).sum()
    }

    /// The reverse pass after [`FastProblem::forward`]: each term's gradient flows into the
    /// state and action it read, then back through the unrolled Ψ, last step first.
    #[inline(always)]
    fn backward<S: Simd>(&mut self, simd: S, grad: &mut [T]) {
        let (s, m, latent) = (self.state, self.action, self.latent);
        grad.fill(T::ZERO);
        self.g_states.fill(T::ZERO);
        // Critic terms: ∂f/∂Q_j = w_j, into z_j and a_j (Q critic) or z_{j+1} (V critic).
        for (k, t) in self.critic_terms.iter().enumerate() {
            self.critic.g_output(&mut self.critic_tape, k)[0] = t.weight;
        }
        self.critic.backward(simd, &mut self.critic_tape, &(0..self.critic_terms.len()));
        let width = self.critic.inputs();
        for (t, g) in self.critic_terms.iter().zip(self.critic_tape.g_input.chunks_exact(width)) {
            match self.critic_kind {
                CriticKind::Q => {
                    axpy(&mut self.g_states[t.j * s..(t.j + 1) * s], T::ONE, &g[..s]);
                    axpy(&mut grad[t.j * m..(t.j + 1) * m], T::ONE, &g[s..]);
                }
                CriticKind::V => axpy(&mut self.g_states[(t.j + 1) * s..(t.j + 2) * s], T::ONE, g),
            }
        }
        // r̂ terms: ∂f/∂r̂_j = w_j, into z_j.
        if !self.reward_terms.is_empty() {
            for (k, t) in self.reward_terms.iter().enumerate() {
                self.reward.g_output(&mut self.reward_tape, k)[0] = t.weight;
            }
            self.reward.backward(simd, &mut self.reward_tape, &(0..self.reward_terms.len()));
            for (t, g) in self.reward_terms.iter().zip(self.reward_tape.g_input.chunks_exact(s)) {
                axpy(&mut self.g_states[t.j * s..(t.j + 1) * s], T::ONE, g);
            }
        }
        // Through Ψ, last step first: z_{j+1} = [z_j[latent..], Ψ̄(z_j, a_j)] (Eq. 4).
        for j in (0..self.steps).rev() {
            let (g_done, g_later) = self.g_states.split_at_mut((j + 1) * s);
            let (g_z, g_next) = (&mut g_done[j * s..], &g_later[..s]);
            // The latents the rotation keeps pass straight back; the newest came from Ψ̄.
            axpy(&mut g_z[latent..], T::ONE, &g_next[..s - latent]);
            self.head.backward(
                j,
                &g_next[s - latent..],
                self.psi.g_output(&mut self.psi_tape, j),
                &mut g_z[s - latent..],
            );
            self.psi.backward(simd, &mut self.psi_tape, &(j..j + 1));
            let g_in = &self.psi_tape.g_input[j * (s + m)..(j + 1) * (s + m)];
            axpy(g_z, T::ONE, &g_in[..s]);
            axpy(&mut grad[j * m..(j + 1) * m], T::ONE, &g_in[s..]);
        }
    }
}

/// One evaluation (the value, and the gradient when asked), run inside [`Arch::dispatch`] so
/// that it is compiled for the CPU's SIMD.
struct Evaluate<'p, 'a, T: Real> {
    problem: &'p mut FastProblem<T>,
    z0: &'a [T],
    plan: &'a [T],
    grad: Option<&'a mut [T]>,
}

impl<T: Real> WithSimd for Evaluate<'_, '_, T> {
    type Output = f64;

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> f64 {
        let value = self.problem.forward(simd, self.z0, self.plan);
        if let Some(grad) = self.grad {
            self.problem.backward(simd, grad);
        }
        value
    }
}

/// Algorithm 1's initial plan, run inside [`Arch::dispatch`].
struct InitialPlan<'p, 'a, T: Real> {
    problem: &'p mut FastProblem<T>,
    z0: &'a [T],
    plan: &'a mut [T],
}

impl<T: Real> WithSimd for InitialPlan<'_, '_, T> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        self.problem.fill_initial_plan(simd, self.z0, self.plan);
    }
}
