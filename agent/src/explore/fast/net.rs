//! The fast path's networks: dense layers in the layouts their passes read, and ReLU MLPs with a
//! tape of pre-activations for the reverse pass.

use std::ops::Range;

use candle_core::{Result, Storage, Tensor};
use candle_nn::Linear;
use pulp::Simd;

use super::kernels::*;
use crate::nn::Mlp;

/// Calls `f` with the f32 values of a contiguous CPU tensor, read in place.
pub(super) fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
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
pub(super) enum Layout {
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
pub(super) const BLOCK: usize = 32;

/// One fully connected layer `y = W x + b`.
#[derive(Default)]
pub(super) struct Dense<T> {
    pub(super) inputs: usize,
    pub(super) outputs: usize,
    pub(super) layout: Layout,
    pub(super) w: Vec<T>,
    pub(super) bias: Vec<T>,
}

impl<T: Real> Dense<T> {
    /// Overwrites this layer with a candle layer (`weight` `[out, in]`, `bias` `[out]`) stored
    /// in `layout`, reusing the buffers.
    pub(super) fn load(&mut self, layer: &Linear, layout: Layout) -> Result<()> {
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
    pub(super) fn fold_input(&mut self, mean: &[f32], std: &[f32]) {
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
    pub(super) fn row(&self, k: usize) -> &[T] {
        let n = match self.layout {
            Layout::InputMajor => self.outputs,
            Layout::OutputMajor => self.inputs,
        };
        &self.w[k * n..(k + 1) * n]
    }

    /// Forward over a batch of rows: `y_r = W x̃_r + b`, x̃ the layer's view of its input
    /// ([`activation`]).
    #[inline(always)]
    pub(super) fn forward<S: Simd>(&self, simd: S, x: &[T], relu_in: bool, y: &mut [T], scratch: &mut Scratch<T>) {
        match self.layout {
            Layout::InputMajor => self.forward_by_inputs(x, relu_in, y, &mut scratch.active),
            Layout::OutputMajor => self.forward_by_outputs(simd, x, relu_in, y, &mut scratch.row),
        }
    }

    /// Reverse over a batch of rows: `∂f/∂x_r = Wᵀ ∂f/∂y_r`, zero where the input passes no
    /// gradient ([`passes`]); behind a ReLU that is the gradient with respect to the previous
    /// layer's pre-activation.
    #[inline(always)]
    pub(super) fn backward<S: Simd>(
        &self,
        simd: S,
        x: &[T],
        relu_in: bool,
        g_y: &[T],
        g_x: &mut [T],
        scratch: &mut Scratch<T>,
    ) {
        match self.layout {
            Layout::InputMajor => self.backward_by_inputs(simd, x, relu_in, g_y, g_x, &mut scratch.active),
            Layout::OutputMajor => self.backward_by_outputs(x, relu_in, g_y, g_x),
        }
    }

    /// `y_r = b + Σ_i x̃_{r,i} Wᵀ_i` over the nonzero x̃ only, a [`BLOCK`] of outputs at a time.
    #[inline(always)]
    pub(super) fn forward_by_inputs(&self, x: &[T], relu_in: bool, y: &mut [T], active: &mut [usize]) {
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
    pub(super) fn backward_by_inputs<S: Simd>(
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
    pub(super) fn forward_by_outputs<S: Simd>(&self, simd: S, x: &[T], relu_in: bool, y: &mut [T], x_act: &mut [T]) {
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
    pub(super) fn backward_by_outputs(&self, x: &[T], relu_in: bool, g_y: &[T], g_x: &mut [T]) {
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

/// A ReLU MLP with a linear last layer, as [`Mlp`], with its hidden pre-activations
/// layer-normalised when the MLP's are.
#[derive(Default)]
pub(super) struct Net<T> {
    pub(super) layers: Vec<Dense<T>>,
    pub(super) layer_norm: bool,
}

/// One network's buffers for a batch of rows: the inputs, every layer's pre-activation (the
/// last one is the output; a normalised layer keeps its normalised values, and
/// `1 / sqrt(var + ε)` per row in `inv_std`), the objective's gradients with respect to each,
/// and scratch.
#[derive(Default)]
pub(super) struct Tape<T> {
    pub(super) input: Vec<T>,
    pub(super) pre: Vec<Vec<T>>,
    pub(super) inv_std: Vec<Vec<T>>,
    pub(super) g_input: Vec<T>,
    pub(super) g_pre: Vec<Vec<T>>,
    pub(super) scratch: Scratch<T>,
}

/// One row's scratch for a layer: its activated input, the indices of its active inputs.
#[derive(Default)]
pub(super) struct Scratch<T> {
    pub(super) row: Vec<T>,
    pub(super) active: Vec<usize>,
}

impl<T: Real> Net<T> {
    /// Overwrites this network with a candle MLP's values, reusing the buffers: hidden layers
    /// input-major, the last layer output-major.
    pub(super) fn load(&mut self, mlp: &Mlp) -> Result<()> {
        let n = mlp.layers().len();
        if n == 0 {
            candle_core::bail!("the fast planner needs networks with at least one layer");
        }
        self.layers.resize_with(n, Dense::default);
        self.layer_norm = mlp.layer_norm();
        for (l, (dense, layer)) in self.layers.iter_mut().zip(mlp.layers()).enumerate() {
            dense.load(layer, if l + 1 == n { Layout::OutputMajor } else { Layout::InputMajor })?;
        }
        Ok(())
    }

    pub(super) fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    pub(super) fn outputs(&self) -> usize {
        self.layers[self.layers.len() - 1].outputs
    }

    /// Sizes `tape` for `capacity` rows, reusing its buffers.
    pub(super) fn fit(&self, tape: &mut Tape<T>, capacity: usize) {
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
        tape.inv_std.resize_with(self.layers.len(), Vec::new);
        for s in &mut tape.inv_std {
            s.resize(capacity, T::ZERO);
        }
    }

    fn normalised(&self, l: usize) -> bool {
        self.layer_norm && l + 1 < self.layers.len()
    }

    /// The forward pass of rows `r` (inputs in `tape.input`); outputs in the last `tape.pre`.
    #[inline(always)]
    pub(super) fn forward<S: Simd>(&self, simd: S, tape: &mut Tape<T>, r: &Range<usize>) {
        for (l, layer) in self.layers.iter().enumerate() {
            let (before, here) = tape.pre.split_at_mut(l);
            let (x, relu_in) = match before.last() {
                None => (rows(&tape.input, layer.inputs, r), false),
                Some(prev) => (rows(prev, layer.inputs, r), true),
            };
            layer.forward(simd, x, relu_in, rows_mut(&mut here[0], layer.outputs, r), &mut tape.scratch);
            if self.normalised(l) {
                let h = rows_mut(&mut here[0], layer.outputs, r);
                for (h_r, s) in h.chunks_exact_mut(layer.outputs).zip(&mut tape.inv_std[l][r.clone()]) {
                    *s = normalise(h_r);
                }
            }
        }
    }

    /// The reverse pass of rows `r`: from `∂f/∂output` in the last `tape.g_pre` to `∂f/∂input`
    /// in `tape.g_input`, reading the pre-activations the forward pass kept.
    #[inline(always)]
    pub(super) fn backward<S: Simd>(&self, simd: S, tape: &mut Tape<T>, r: &Range<usize>) {
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let (g_before, g_here) = tape.g_pre.split_at_mut(l);
            if self.normalised(l) {
                let (y, g) = (rows(&tape.pre[l], layer.outputs, r), rows_mut(&mut g_here[0], layer.outputs, r));
                let rows = y.chunks_exact(layer.outputs).zip(g.chunks_exact_mut(layer.outputs));
                for ((y_r, g_r), &s) in rows.zip(&tape.inv_std[l][r.clone()]) {
                    normalise_backward(y_r, g_r, s);
                }
            }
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
    pub(super) fn output<'t>(&self, tape: &'t Tape<T>, j: usize) -> &'t [T] {
        let n = self.outputs();
        &tape.pre[self.layers.len() - 1][j * n..(j + 1) * n]
    }

    /// `∂f/∂output` of row `j`, to be filled before [`Net::backward`].
    #[inline(always)]
    pub(super) fn g_output<'t>(&self, tape: &'t mut Tape<T>, j: usize) -> &'t mut [T] {
        let n = self.outputs();
        &mut tape.g_pre[self.layers.len() - 1][j * n..(j + 1) * n]
    }
}

/// Layer normalisation of one row in place, as [`crate::nn::layer_norm`]: returns
/// `1 / sqrt(var + ε)`.
fn normalise<T: Real>(h: &mut [T]) -> T {
    let inv_n = T::from_f64(1.0 / h.len() as f64);
    let mean = h.iter().fold(T::ZERO, |a, &v| a + v) * inv_n;
    let var = h.iter().fold(T::ZERO, |a, &v| a + (v - mean) * (v - mean)) * inv_n;
    let inv_std = T::from_f64(1.0 / (var.to_f64() + crate::nn::LAYER_NORM_EPS).sqrt());
    for v in h.iter_mut() {
        *v = (*v - mean) * inv_std;
    }
    inv_std
}

/// ∂f/∂h from ∂f/∂y in place, for y = LN(h): `s (g − mean(g) − y mean(g y))`, s = 1 / sqrt(var + ε).
fn normalise_backward<T: Real>(y: &[T], g: &mut [T], inv_std: T) {
    let inv_n = T::from_f64(1.0 / y.len() as f64);
    let mean_g = g.iter().fold(T::ZERO, |a, &v| a + v) * inv_n;
    let mean_gy = g.iter().zip(y).fold(T::ZERO, |a, (&g, &y)| a + g * y) * inv_n;
    for (g, &y) in g.iter_mut().zip(y) {
        *g = inv_std * (*g - mean_g - y * mean_gy);
    }
}
