//! Adam and the soft target update as single in-place passes over each parameter.
//!
//! candle's own AdamW runs about a dozen tensor ops per parameter per step, each allocating a
//! new tensor; for these networks (≈ 0.5 M parameters per DDPG iteration) that dominated the
//! update time. Here each parameter is updated by one fused loop through candle's in-place op
//! interface, with the moments kept as plain vectors. The arithmetic is PyTorch's Adam (with
//! bias correction, ε outside the square root).

use std::cell::RefCell;
use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp2, Layout, Result, Tensor, Var};

/// Adam's hyperparameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay β1.
    pub beta1: f64,
    /// Second-moment decay β2.
    pub beta2: f64,
    /// ε added to the root of the second moment.
    pub eps: f64,
    /// L2 penalty λ: `λ·p` is added to every gradient before the moments (PyTorch's Adam
    /// `weight_decay`, the gradient of `λ/2 ‖p‖²`).
    pub weight_decay: f64,
}

impl AdamConfig {
    /// PyTorch's defaults with a learning rate.
    pub fn lr(lr: f64) -> Self {
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

struct Moments {
    m: Vec<f32>,
    v: Vec<f32>,
}

/// Adam over a fixed set of parameters.
pub struct Adam {
    cfg: AdamConfig,
    vars: Vec<(Var, Moments)>,
    t: i32,
}

impl Adam {
    /// An optimiser for `vars`, moments at zero.
    pub fn new(vars: Vec<Var>, cfg: AdamConfig) -> Self {
        let vars = vars
            .into_iter()
            .map(|v| {
                let n = v.elem_count();
                (v, Moments { m: vec![0.0; n], v: vec![0.0; n] })
            })
            .collect();
        Self { cfg, vars, t: 0 }
    }

    /// Steps taken.
    pub fn steps(&self) -> i32 {
        self.t
    }

    /// The moments and the step count as named tensors (`{prefix}{i}.m`, `{prefix}{i}.v`,
    /// `{prefix}t`), so a resumed run continues with the same effective step sizes.
    pub fn export(&self, prefix: &str) -> Result<HashMap<String, Tensor>> {
        let dev = candle_core::Device::Cpu;
        let mut out = HashMap::new();
        for (i, (_, mo)) in self.vars.iter().enumerate() {
            out.insert(format!("{prefix}{i}.m"), Tensor::from_slice(&mo.m, mo.m.len(), &dev)?);
            out.insert(format!("{prefix}{i}.v"), Tensor::from_slice(&mo.v, mo.v.len(), &dev)?);
        }
        out.insert(format!("{prefix}t"), Tensor::new(&[self.t as f32], &dev)?);
        Ok(out)
    }

    /// Restores an [`Adam::export`]; every tensor must be there with the size of its parameter.
    pub fn import(&mut self, tensors: &HashMap<String, Tensor>, prefix: &str) -> Result<()> {
        let get = |name: String, n: usize| -> Result<Vec<f32>> {
            let t =
                tensors.get(&name).ok_or_else(|| candle_core::Error::Msg(format!("optimiser state {name} missing")))?;
            let v = t.flatten_all()?.to_vec1::<f32>()?;
            if v.len() != n {
                candle_core::bail!("optimiser state {name} has {} values, its parameter {n}", v.len());
            }
            Ok(v)
        };
        let mut moments = Vec::with_capacity(self.vars.len());
        for (i, (var, _)) in self.vars.iter().enumerate() {
            let n = var.elem_count();
            moments.push(Moments { m: get(format!("{prefix}{i}.m"), n)?, v: get(format!("{prefix}{i}.v"), n)? });
        }
        let t = get(format!("{prefix}t"), 1)?[0] as i32;
        for ((_, mo), new) in self.vars.iter_mut().zip(moments) {
            *mo = new;
        }
        self.t = t;
        Ok(())
    }

    /// One step from the gradients in `grads` (parameters without a gradient stay put).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let c = self.cfg;
        let lr_t = c.lr * (1.0 - c.beta2.powi(self.t)).sqrt() / (1.0 - c.beta1.powi(self.t));
        let eps_t = c.eps * (1.0 - c.beta2.powi(self.t)).sqrt();
        for (var, moments) in &mut self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                let g = g.contiguous()?;
                let op = AdamStep {
                    moments: RefCell::new(moments),
                    b1: c.beta1 as f32,
                    b2: c.beta2 as f32,
                    lr_t: lr_t as f32,
                    eps_t: eps_t as f32,
                    wd: c.weight_decay as f32,
                };
                var.as_tensor().inplace_op2(&g, &op)?;
            }
        }
        Ok(())
    }

    /// Backpropagates `loss` and steps.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }
}

/// `p ← p − lr_t m / (√v + ε_t)` with the moments updated first; `lr_t` and `ε_t` fold in the
/// bias corrections (PyTorch's formulation, rearranged so the loop does no divisions by powers).
struct AdamStep<'a> {
    moments: RefCell<&'a mut Moments>,
    b1: f32,
    b2: f32,
    lr_t: f32,
    eps_t: f32,
    wd: f32,
}

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => candle_core::bail!("{what}: expected a contiguous f32 tensor"),
    }
}

impl InplaceOp2 for AdamStep<'_> {
    fn name(&self) -> &'static str {
        "adam-step"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let g = contiguous(s2, l2, "gradient")?;
        let (CpuStorage::F32(p), Some((a, b))) = (s1, l1.contiguous_offsets()) else {
            candle_core::bail!("parameter: expected a contiguous f32 tensor")
        };
        let mut mo = self.moments.borrow_mut();
        let Moments { m, v } = &mut **mo;
        let (b1, b2, lr, eps, wd) = (self.b1, self.b2, self.lr_t, self.eps_t, self.wd);
        for (((p, &g), m), v) in p[a..b].iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g = g + wd * *p;
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= lr * *m / (v.sqrt() + eps);
        }
        Ok(())
    }
}

/// `target ← τ·online + (1 − τ)·target` in one pass.
pub struct SoftUpdate {
    /// τ.
    pub tau: f32,
}

impl InplaceOp2 for SoftUpdate {
    fn name(&self) -> &'static str {
        "soft-update"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let src = contiguous(s2, l2, "online parameter")?;
        let (CpuStorage::F32(t), Some((a, b))) = (s1, l1.contiguous_offsets()) else {
            candle_core::bail!("target parameter: expected a contiguous f32 tensor")
        };
        let tau = self.tau;
        for (t, &s) in t[a..b].iter_mut().zip(src) {
            *t = tau * s + (1.0 - tau) * *t;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three steps on `loss = 0.1 Σ p` from p = (1, −2), lr 0.1, against PyTorch's Adam written
    /// out in numpy (float64):
    ///
    /// ```text
    /// for t in 1..=3: g = 0.1 + wd*p; m = b1*m + (1-b1)*g; v = b2*v + (1-b2)*g*g
    ///                 p -= lr * (m/(1-b1**t)) / (sqrt(v/(1-b2**t)) + eps)
    /// ```
    fn three_steps(weight_decay: f64) -> Vec<f32> {
        let p = Var::from_slice(&[1.0f32, -2.0], 2, &candle_core::Device::Cpu).unwrap();
        let mut opt = Adam::new(vec![p.clone()], AdamConfig { weight_decay, ..AdamConfig::lr(0.1) });
        for _ in 0..3 {
            opt.backward_step(&(p.as_tensor().sum_all().unwrap() * 0.1).unwrap()).unwrap();
        }
        p.as_tensor().to_vec1::<f32>().unwrap()
    }

    #[test]
    fn adam_matches_pytorch_with_and_without_weight_decay() {
        let close = |got: Vec<f32>, want: [f64; 2]| {
            for (g, w) in got.iter().zip(want) {
                assert!((*g as f64 - w).abs() < 1e-5, "got {got:?}, want {want:?}");
                // f32 arithmetic
            }
        };
        close(three_steps(0.0), [0.7000000299999978, -2.2999999700000022]);
        // The decay outweighs the loss's pull on the second coordinate and turns it round.
        close(three_steps(1.0), [0.70138244621909, -1.700664949214516]);
    }
}
