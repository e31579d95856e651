//! Ψ on frozen latents: Eq. 5's training loop over recorded episodes.

use candle_core::Tensor;
use rand::Rng;

use super::{tail_mean, DemoEpisode, PretrainError};
use crate::dynamics::Dynamics;
use crate::nn::rng;

/// Trains Ψ for `updates` Adam steps on Eq. 5 over uniformly drawn transitions
/// `(z_t, a_t, newest latent of z_{t+1})` of `episodes`; returns the mean loss of the last 100
/// steps.
pub fn train_dynamics(
    psi: &mut Dynamics,
    episodes: &[DemoEpisode],
    updates: usize,
    batch: usize,
    seed: u64,
    mut progress: impl FnMut(usize, f32),
) -> Result<Option<f32>, PretrainError> {
    let cfg = psi.config().clone();
    let (s, m, l) = (cfg.state(), cfg.action, cfg.latent);
    let (mut z, mut a, mut target) = (Vec::new(), Vec::new(), Vec::new());
    for e in episodes {
        for (t, action) in e.actions.iter().enumerate() {
            if e.states[t].len() != s || action.len() != m {
                return Err(PretrainError::Config(format!(
                    "Ψ reads states of {s} and actions of {m}, the demonstrations have {} and {}",
                    e.states[t].len(),
                    action.len()
                )));
            }
            z.extend_from_slice(&e.states[t]);
            a.extend_from_slice(action);
            target.extend_from_slice(&e.states[t + 1][s - l..]);
        }
    }
    let n = a.len() / m.max(1);
    if n == 0 {
        if updates == 0 {
            return Ok(None);
        }
        return Err(PretrainError::Config("the demonstrations hold no transition to train Ψ on".into()));
    }
    if batch == 0 {
        return Err(PretrainError::Config("the Ψ batch must hold at least one transition".into()));
    }
    let dev = psi.params().device().clone();
    let (z, a, target) = (
        Tensor::from_vec(z, (n, s), &dev)?,
        Tensor::from_vec(a, (n, m), &dev)?,
        Tensor::from_vec(target, (n, l), &dev)?,
    );
    let mut r = rng(seed);
    let mut losses = Vec::with_capacity(updates);
    for k in 0..updates {
        let idx: Vec<u32> = (0..batch).map(|_| r.random_range(0..n as u32)).collect();
        let idx = Tensor::new(idx, &dev)?;
        let loss = psi.update(&z.index_select(&idx, 0)?, &a.index_select(&idx, 0)?, &target.index_select(&idx, 0)?)?;
        progress(k, loss);
        losses.push(loss);
    }
    Ok(tail_mean(&losses))
}
