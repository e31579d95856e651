//! The latent dynamics Ψ (paper Sec. III-B, Eqs. 3–5).
//!
//! Ψ̄ is an MLP 400-400-latent (ReLU hidden, linear out) reading the state and the action and
//! predicting the newest latent. With a stack of k latents `[z^{t−k+1}, …, z^t]` the state is
//! rotated and the prediction appended (Eq. 4), so Ψ(z, a) is again a state.

pub mod multistep;
pub mod stack;
pub use multistep::{multistep_error, still_error, Trajectory};
pub use stack::{stack_latents, Stack};

use candle_core::{Device, Module, Result, Tensor};

use crate::nn::{rng, safe_norm, Mlp, Params};
use crate::optim::{Adam, AdamConfig};

/// Sizes of Ψ.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DynamicsConfig {
    /// Size of one latent (paper: 20).
    pub latent: usize,
    /// Latents stacked into a state (Baxter 1, cheetah 3).
    pub stack: usize,
    /// Action size.
    pub action: usize,
    /// Hidden layer sizes (paper: 400, 400).
    pub hidden: Vec<usize>,
    /// ε inside the loss's norm.
    pub eps: f64,
    /// Adam learning rate (1e-3; docs/DESIGN.md §8).
    pub lr: f64,
    /// Ψ̄ predicts the change of the newest latent, `Ψ̄(z, a) = z^t + mlp(z, a)`, so an untrained
    /// Ψ predicts "no change" and the network only learns the motion (not in the paper).
    #[serde(default)]
    pub residual: bool,
    /// Project Ψ̄'s prediction onto the unit sphere, where the embedding's latents live.
    #[serde(default)]
    pub sphere: bool,
    /// L2 weight decay of Ψ's Adam (the gradient of `λ/2 ‖θ‖²`).
    #[serde(default)]
    pub weight_decay: f64,
}

impl DynamicsConfig {
    /// Paper sizes for a given latent, stack and action size.
    pub fn paper(latent: usize, stack: usize, action: usize) -> Self {
        Self {
            latent,
            stack,
            action,
            hidden: vec![400, 400],
            eps: 1e-8,
            lr: 1e-3,
            residual: false,
            sphere: false,
            weight_decay: 0.0,
        }
    }

    /// Size of a state: `stack × latent`.
    pub fn state(&self) -> usize {
        self.stack * self.latent
    }
}

/// Ψ: one dynamics network.
pub struct Dynamics {
    params: Params,
    mlp: Mlp,
    cfg: DynamicsConfig,
    opt: Adam,
}

impl Dynamics {
    /// A freshly initialised Ψ (seeded).
    pub fn new(cfg: DynamicsConfig, seed: u64, device: &Device) -> Result<Self> {
        let mut p = Params::new(device);
        let sizes: Vec<usize> =
            [cfg.state() + cfg.action].into_iter().chain(cfg.hidden.iter().copied()).chain([cfg.latent]).collect();
        let mlp = Mlp::new(&mut p, "psi", &sizes, None, &mut rng(seed))?;
        let opt = Adam::new(p.vars(), AdamConfig { weight_decay: cfg.weight_decay, ..AdamConfig::lr(cfg.lr) });
        Ok(Self { params: p, mlp, cfg, opt })
    }

    /// The configuration.
    pub fn config(&self) -> &DynamicsConfig {
        &self.cfg
    }

    /// Ψ's parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Ψ's optimiser (its state goes into training checkpoints).
    pub fn optimiser_mut(&mut self) -> &mut Adam {
        &mut self.opt
    }

    /// Ψ̄'s layers (for the fast planning path and exporting weights).
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// Ψ̄(z, a): the predicted newest latent, `[B, latent]`.
    pub fn predict_latent(&self, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        self.head(z, self.mlp.forward(&Tensor::cat(&[z, a], 1)?)?)
    }

    /// The MLP's output made a latent: plus the newest latent when `residual`, then onto the
    /// sphere when `sphere`.
    fn head(&self, z: &Tensor, out: Tensor) -> Result<Tensor> {
        let cfg = &self.cfg;
        let out = match cfg.residual {
            true => (out + z.narrow(1, cfg.state() - cfg.latent, cfg.latent)?)?,
            false => out,
        };
        match cfg.sphere {
            true => out.broadcast_div(&safe_norm(&out, cfg.eps)?),
            false => Ok(out),
        }
    }

    /// Ψ(z, a): the predicted next state (Eq. 4: drop the oldest latent, append Ψ̄).
    pub fn next_state(&self, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        rotate(z, &self.predict_latent(z, a)?, &self.cfg)
    }

    /// Ψ(z, a) with Ψ's weights held constant (gradients reach z and a only).
    pub fn next_state_frozen(&self, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        rotate(z, &self.head(z, self.mlp.forward_frozen(&Tensor::cat(&[z, a], 1)?)?)?, &self.cfg)
    }

    /// Eq. 5: `‖Ψ̄(z_t, a_t) − E(I_{t+1})‖`, batch mean; `target` is the reached newest latent.
    pub fn loss(&self, z: &Tensor, a: &Tensor, target: &Tensor) -> Result<Tensor> {
        safe_norm(&(self.predict_latent(z, a)? - target)?, self.cfg.eps)?.mean_all()
    }

    /// One Adam step on Eq. 5; returns the loss.
    pub fn update(&mut self, z: &Tensor, a: &Tensor, target: &Tensor) -> Result<f32> {
        let loss = self.loss(z, a, target)?;
        self.opt.backward_step(&loss)?;
        loss.to_scalar()
    }

    /// Eq. 5 unrolled (not in the paper): from `ẑ_0 = z_t`, `ẑ_{j+1} = Ψ(ẑ_j, a_{t+j})`, the
    /// mean of `‖Ψ̄(ẑ_j, a_{t+j}) − E(I_{t+j+1})‖` over the first step and every later step that
    /// lies inside its episode. Gradients flow through the whole unroll, so Ψ learns to keep its
    /// own predictions on track, which is how the planner uses it. With no later step it is
    /// [`Dynamics::loss`].
    pub fn unrolled_loss(&self, z: &Tensor, a: &Tensor, target: &Tensor, later: &[UnrollStep]) -> Result<Tensor> {
        if later.is_empty() {
            return self.loss(z, a, target);
        }
        let eps = self.cfg.eps;
        let first = self.predict_latent(z, a)?;
        let mut sum = safe_norm(&(&first - target)?, eps)?.sum_all()?;
        let mut count = z.dim(0)? as f64;
        let mut state = rotate(z, &first, &self.cfg)?;
        for step in later {
            let pred = self.predict_latent(&state, &step.a)?;
            sum = (sum + (safe_norm(&(&pred - &step.target)?, eps)? * &step.mask)?.sum_all()?)?;
            count += step.mask.sum_all()?.to_scalar::<f32>()? as f64;
            state = rotate(&state, &pred, &self.cfg)?;
        }
        sum / count
    }

    /// One Adam step on [`Dynamics::unrolled_loss`]; returns the loss.
    pub fn update_unrolled(&mut self, z: &Tensor, a: &Tensor, target: &Tensor, later: &[UnrollStep]) -> Result<f32> {
        let loss = self.unrolled_loss(z, a, target, later)?;
        self.opt.backward_step(&loss)?;
        loss.to_scalar()
    }
}

/// Steps 1 to `steps − 1` after the rows `starts`, walking with `next` (the row after a row in
/// its episode, `None` at its end): `gather` makes a step's actions and targets from its rows,
/// and the mask is 0 once a walk has left its episode (a masked row repeats its last). The
/// replay ring and recorded episodes both walk this way.
pub fn unroll_walk(
    starts: &[usize],
    steps: usize,
    next: impl Fn(usize) -> Option<usize>,
    gather: impl Fn(&[usize]) -> Result<(Tensor, Tensor)>,
    device: &Device,
) -> Result<Vec<UnrollStep>> {
    let mut rows = starts.to_vec();
    let mut inside = vec![true; rows.len()];
    let mut out = Vec::with_capacity(steps.saturating_sub(1));
    for _ in 1..steps {
        for (row, live) in rows.iter_mut().zip(inside.iter_mut()) {
            match live.then(|| next(*row)).flatten() {
                Some(n) => *row = n,
                None => *live = false,
            }
        }
        let (a, target) = gather(&rows)?;
        let mask = inside.iter().map(|&l| l as u8 as f32).collect();
        out.push(UnrollStep { a, target, mask: Tensor::from_vec(mask, (rows.len(), 1), device)? });
    }
    Ok(out)
}

/// One step of an unrolled Ψ loss after the first ([`Dynamics::unrolled_loss`]), batched.
#[derive(Debug, Clone)]
pub struct UnrollStep {
    /// The recorded action `a_{t+j}`, `[B, action]`.
    pub a: Tensor,
    /// The newest latent reached, `E(I_{t+j+1})`, `[B, latent]`.
    pub target: Tensor,
    /// 1 where step j lies inside the start's episode, 0 past its end, `[B, 1]`.
    pub mask: Tensor,
}

/// Eq. 4's rotation: `[z^{t−k+1}, …, z^t] ↦ [z^{t−k+2}, …, z^t, new]`.
pub fn rotate(z: &Tensor, newest: &Tensor, cfg: &DynamicsConfig) -> Result<Tensor> {
    match cfg.stack {
        1 => Ok(newest.clone()),
        k => Tensor::cat(&[&z.narrow(1, cfg.latent, (k - 1) * cfg.latent)?, newest], 1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn psi(residual: bool, sphere: bool) -> Dynamics {
        let cfg = DynamicsConfig { hidden: vec![8], residual, sphere, ..DynamicsConfig::paper(3, 2, 1) };
        Dynamics::new(cfg, 4, &Device::Cpu).unwrap()
    }

    #[test]
    fn the_residual_head_adds_the_newest_latent_and_the_sphere_head_normalises() {
        let z = Tensor::new(&[[0.1f32, 0.2, 0.3, 0.0, 0.6, 0.8]], &Device::Cpu).unwrap();
        let a = Tensor::new(&[[0.5f32]], &Device::Cpu).unwrap();
        let plain = psi(false, false);
        let o: Vec<f32> = plain.predict_latent(&z, &a).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let res = psi(true, false);
        let y: Vec<f32> = res.predict_latent(&z, &a).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        // Same seed, same MLP: the residual head is o + z^t (the last latent, [0, 0.6, 0.8]).
        let want = [o[0], o[1] + 0.6, o[2] + 0.8];
        y.iter().zip(want).for_each(|(y, w)| assert!((y - w).abs() < 1e-6, "{y:?} vs {want:?}"));
        let both = psi(true, true);
        let u: Vec<f32> = both.predict_latent(&z, &a).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let n = want.iter().map(|v| (v * v) as f64).sum::<f64>().sqrt();
        u.iter().zip(want).for_each(|(u, w)| assert!((*u as f64 - w as f64 / n).abs() < 1e-6));
        // Eq. 4 still rotates: the next state keeps z^t and appends the prediction.
        let next: Vec<f32> = both.next_state(&z, &a).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(&next[..3], &[0.0, 0.6, 0.8]);
        assert_eq!(&next[3..], &u[..]);
    }
}
