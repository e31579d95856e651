//! The embedding's layers "convolution + activation" and "transposed convolution + activation",
//! each one candle op with a hand-written backward pass, in the batch-second layout
//! `[C, N, H, W]`, so that a whole batch is one matrix product and no layer needs a transpose.
//!
//! Why not candle's `Conv2d`/`ConvTranspose2d`: on the CPU its transposed convolution (the
//! decoder, and the backward pass of every convolution) is a direct loop, and composing a layer
//! from candle's small ops makes its backward pass allocate, zero and add a gradient for every
//! op. Here a convolution is `W · im2col(x)` and a transposed convolution `col2im(Wᵀ · x)`,
//! `im2col` and `col2im` being each other's adjoint; the backward pass is three matrix products
//! and one of the two. The functions are PyTorch's `conv2d`/`conv_transpose2d` with the same
//! weight layouts (tested against candle's own ops), so saved embeddings stay valid.
//!
//! Every product runs on one thread and every sum in a fixed order, so results are bit-identical
//! whatever the thread count.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Storage, Tensor};

pub use super::im2col::Geometry;
use super::im2col::{col2im, im2col, matmul, matmul_into, matmul_long, Mat, Scratch};

/// The activation fused after a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    /// max(x, 0).
    Relu,
    /// 1 / (1 + e^−x).
    Sigmoid,
}

impl Act {
    /// Adds each channel's bias to its part of `y` (`[C, …]`, channel first), then activates.
    fn apply_with_bias(self, y: &mut [f32], bias: &[f32]) {
        for (part, b) in y.chunks_exact_mut(y.len() / bias.len()).zip(bias) {
            part.iter_mut().for_each(|v| *v += b);
        }
        self.apply(y);
    }

    fn apply(self, y: &mut [f32]) {
        match self {
            Act::Relu => y.iter_mut().for_each(|v| *v = v.max(0.0)),
            Act::Sigmoid => y.iter_mut().for_each(|v| *v = 1.0 / (1.0 + (-*v).exp())),
        }
    }

    /// The gradient before the activation, from its output `y` and the gradient after it.
    fn back(self, y: &[f32], g: &[f32]) -> Scratch {
        let mut out = Scratch::new(y.len());
        let it = out.iter_mut().zip(y.iter().zip(g));
        match self {
            Act::Relu => it.for_each(|(o, (&y, &g))| *o = if y > 0.0 { g } else { 0.0 }),
            Act::Sigmoid => it.for_each(|(o, (&y, &g))| *o = g * y * (1.0 - y)),
        }
        out
    }
}

/// Per-channel sums of `[C, rest]`.
fn channel_sums(g: &[f32], c: usize) -> Vec<f32> {
    g.chunks_exact(g.len() / c).map(|r| r.iter().sum()).collect()
}

fn cpu_f32<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else { candle_core::bail!("{what}: only f32 tensors") };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{what}: the input must be contiguous"),
    }
}

/// Runs `f` on a tensor's data (made contiguous first).
fn with_data<T>(t: &Tensor, f: impl FnOnce(&[f32]) -> T) -> Result<T> {
    let t = t.contiguous()?;
    let (s, l) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*s else { candle_core::bail!("the embedding's layers run on the CPU") };
    Ok(f(cpu_f32(cpu, l, "embedding layer")?))
}

fn tensor(v: Vec<f32>, shape: &[usize], like: &Tensor) -> Result<Tensor> {
    Tensor::from_vec(v, shape, like.device())
}

/// `act(conv2d(x, W) + b)` on `x: [C, N, H, W]`, `W: [Co, C, k, k]`, `b: [Co]`.
struct ConvAct {
    g: Geometry,
    act: Act,
    /// The forward pass's im2col of x, kept for the backward pass (which needs it for ∂W).
    cols: std::sync::Mutex<Option<Scratch>>,
}

impl CustomOp3 for ConvAct {
    fn name(&self) -> &'static str {
        "conv2d-act"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (c, n, h, w) = lx.shape().dims4()?;
        let (co, ci, k, _) = lw.shape().dims4()?;
        if ci != c || k != self.g.k {
            candle_core::bail!("conv2d: a [{co}, {ci}, {k}, {k}] kernel on {c} channels");
        }
        let (x, wt, b) = (cpu_f32(sx, lx, "conv2d")?, cpu_f32(sw, lw, "conv2d")?, cpu_f32(sb, lb, "conv2d")?);
        let (ho, wo) = (self.g.out(h), self.g.out(w));
        let cols = im2col(self.g, x, [c, n, h, w]);
        let kk = c * k * k;
        let mut y = matmul(Mat::new(wt, co, kk), Mat::new(&cols, kk, n * ho * wo));
        self.act.apply_with_bias(&mut y, b);
        *self.cols.lock().expect("not poisoned") = Some(cols);
        Ok((CpuStorage::F32(y), Shape::from((co, n, ho, wo))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        y: &Tensor,
        gy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (c, n, h, wd) = x.dims4()?;
        let (co, _, k, _) = w.dims4()?;
        let (kk, m) = (c * k * k, n * self.g.out(h) * self.g.out(wd));
        let gpre = with_data(y, |y| with_data(gy, |g| self.act.back(y, g)))??;
        let cols = match self.cols.lock().expect("not poisoned").take() {
            Some(cols) => cols,
            None => with_data(x, |x| im2col(self.g, x, [c, n, h, wd]))?,
        };
        let gw = matmul_long(Mat::new(&gpre, co, m), Mat::new(&cols, kk, m).t());
        let gb = channel_sums(&gpre, co);
        // The image itself needs no gradient: skip the largest product of the first layer.
        let gx = if x.track_op() {
            let gcols = with_data(w, |w| matmul(Mat::new(w, co, kk).t(), Mat::new(&gpre, co, m)))?;
            Some(tensor(col2im(self.g, &gcols, [c, n, h, wd]), &[c, n, h, wd], x)?)
        } else {
            None
        };
        Ok((gx, Some(tensor(gw, w.dims(), w)?), Some(tensor(gb, &[co], w)?)))
    }
}

/// `act(conv_transpose2d(x, W) + b)` on `x: [Ci, N, H, W]`, `W: [Ci, Co, k, k]`, `b: [Co]`, into
/// `out` pixels.
struct DeconvAct {
    g: Geometry,
    act: Act,
    out: [usize; 2],
}

impl CustomOp3 for DeconvAct {
    fn name(&self) -> &'static str {
        "conv-transpose2d-act"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (ci, n, h, w) = lx.shape().dims4()?;
        let (wci, co, k, _) = lw.shape().dims4()?;
        let [oh, ow] = self.out;
        if wci != ci || k != self.g.k || self.g.out(oh) != h || self.g.out(ow) != w {
            candle_core::bail!("conv_transpose2d: a [{wci}, {co}, {k}, {k}] kernel from {ci}×{h}×{w} to {oh}×{ow}");
        }
        let (x, wt, b) = (cpu_f32(sx, lx, "deconv")?, cpu_f32(sw, lw, "deconv")?, cpu_f32(sb, lb, "deconv")?);
        let ckk = co * k * k;
        let mut cols = Scratch::new(ckk * n * h * w);
        matmul_into(&mut cols, Mat::new(wt, ci, ckk).t(), Mat::new(x, ci, n * h * w));
        let mut y = col2im(self.g, &cols, [co, n, oh, ow]);
        self.act.apply_with_bias(&mut y, b);
        Ok((CpuStorage::F32(y), Shape::from((co, n, oh, ow))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        y: &Tensor,
        gy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (ci, n, h, wd) = x.dims4()?;
        let (_, co, k, _) = w.dims4()?;
        let (ckk, m) = (co * k * k, n * h * wd);
        let [oh, ow] = self.out;
        let gpre = with_data(y, |y| with_data(gy, |g| self.act.back(y, g)))??;
        let gb = channel_sums(&gpre, co);
        let gcols = im2col(self.g, &gpre, [co, n, oh, ow]);
        let gw = with_data(x, |x| matmul_long(Mat::new(x, ci, m), Mat::new(&gcols, ckk, m).t()))?;
        let gx = if x.track_op() {
            let v = with_data(w, |w| matmul(Mat::new(w, ci, ckk), Mat::new(&gcols, ckk, m)))?;
            Some(tensor(v, &[ci, n, h, wd], x)?)
        } else {
            None
        };
        Ok((gx, Some(tensor(gw, w.dims(), w)?), Some(tensor(gb, &[co], w)?)))
    }
}

/// `act(conv2d(x, weight) + bias)` of `x: [C, N, H, W]` (batch second), `weight: [Co, C, k, k]`,
/// `bias: [Co]` → `[Co, N, Ho, Wo]`: PyTorch's `conv2d`, then the activation.
pub fn conv2d(x: &Tensor, weight: &Tensor, bias: &Tensor, g: Geometry, act: Act) -> Result<Tensor> {
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, ConvAct { g, act, cols: Default::default() })
}

/// `act(conv_transpose2d(x, weight) + bias)` of `x: [Ci, N, H, W]` (batch second), `weight:
/// [Ci, Co, k, k]` (PyTorch's layout), `bias: [Co]` → `[Co, N, out[0], out[1]]`. The output size
/// is given because several convolve back to `H × W`; PyTorch's output padding picks one.
pub fn conv_transpose2d(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    g: Geometry,
    act: Act,
    out: [usize; 2],
) -> Result<Tensor> {
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, DeconvAct { g, act, out })
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor, Var};

    use super::*;

    /// The reference: candle's own convolutions (batch first), then the activation.
    fn reference(x: &Tensor, w: &Tensor, b: &Tensor, act: Act, deconv: Option<usize>) -> Tensor {
        let xb = x.permute((1, 0, 2, 3)).unwrap();
        let y = match deconv {
            None => xb.conv2d(w, 1, 2, 1, 1).unwrap(),
            Some(out_pad) => xb.conv_transpose2d(w, 1, out_pad, 2, 1).unwrap(),
        };
        let y = y.broadcast_add(&b.reshape((1, b.dim(0).unwrap(), 1, 1)).unwrap()).unwrap();
        let y = match act {
            Act::Relu => y.relu().unwrap(),
            Act::Sigmoid => candle_nn::ops::sigmoid(&y).unwrap(),
        };
        y.permute((1, 0, 2, 3)).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar().unwrap()
    }

    /// Values and gradients (of Σ y·r, r random) of both implementations agree.
    fn check(x_shape: [usize; 4], w_shape: [usize; 4], co: usize, act: Act, deconv: Option<usize>) {
        let dev = Device::Cpu;
        let x = Var::randn(0f32, 1.0, &x_shape, &dev).unwrap();
        let w = Var::randn(0f32, 0.5, &w_shape, &dev).unwrap();
        let b = Var::randn(0f32, 0.5, co, &dev).unwrap();
        let g = GEOMETRY;
        let ours = match deconv {
            None => conv2d(&x, &w, &b, g, act).unwrap(),
            Some(out_pad) => {
                let out = [2 * x_shape[2] - 1 + out_pad, 2 * x_shape[3] - 1 + out_pad];
                conv_transpose2d(&x, &w, &b, g, act, out).unwrap()
            }
        };
        let theirs = reference(&x, &w, &b, act, deconv);
        assert_eq!(ours.dims(), theirs.dims());
        assert!(max_diff(&ours, &theirs) < 1e-5, "values differ by {}", max_diff(&ours, &theirs));
        let r = Tensor::randn(0f32, 1.0, ours.dims(), &dev).unwrap();
        let go = (&ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let gt = (&theirs * &r).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in [("x", &x), ("w", &w), ("b", &b)] {
            let (a, b) = (go.get(v.as_tensor()).unwrap(), gt.get(v.as_tensor()).unwrap());
            let scale = b.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
            assert!(max_diff(a, b) < 1e-4 * scale.max(1.0), "∂{name} differs by {}", max_diff(a, b));
        }
    }

    const GEOMETRY: Geometry = Geometry { k: 3, stride: 2, pad: 1 };

    #[test]
    fn the_convolution_and_its_gradients_match_candles_conv2d() {
        check([3, 2, 8, 6], [4, 3, 3, 3], 4, Act::Relu, None);
        check([2, 3, 7, 9], [5, 2, 3, 3], 5, Act::Sigmoid, None); // odd sides: a partial last tap
    }

    #[test]
    fn the_transposed_convolution_and_its_gradients_match_candles() {
        check([4, 2, 4, 3], [4, 3, 3, 3], 3, Act::Sigmoid, Some(1));
        check([3, 2, 5, 4], [3, 2, 3, 3], 2, Act::Relu, Some(0));
    }
}
