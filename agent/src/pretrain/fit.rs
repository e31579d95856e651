//! Ψ on frozen latents: Eq. 5's training loop over recorded episodes.

use candle_core::Tensor;
use rand::Rng;

use super::{tail_mean, DemoEpisode, PretrainError};
use crate::dynamics::{unroll_walk, Dynamics, UnrollStep};
use crate::nn::rng;

/// How Ψ is fitted to recorded episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PsiFit {
    /// Adam steps.
    pub updates: usize,
    /// Transitions per step.
    pub batch: usize,
    /// Steps of the unrolled loss ([`Dynamics::unrolled_loss`]; 1: Eq. 5).
    pub unroll: usize,
    /// Seeds the sampler.
    pub seed: u64,
}

/// Trains Ψ for `fit.updates` Adam steps on Eq. 5 (unrolled over `fit.unroll` steps) over
/// uniformly drawn transitions `(z_t, a_t, newest latent of z_{t+1})` of `episodes`; returns
/// the mean loss of the last 100 steps.
pub fn train_dynamics(
    psi: &mut Dynamics,
    episodes: &[DemoEpisode],
    fit: &PsiFit,
    mut progress: impl FnMut(usize, f32),
) -> Result<Option<f32>, PretrainError> {
    let PsiFit { updates, batch, unroll, seed } = *fit;
    let cfg = psi.config().clone();
    let (s, m, l) = (cfg.state(), cfg.action, cfg.latent);
    let (mut z, mut a, mut target) = (Vec::new(), Vec::new(), Vec::new());
    // The row after each row in its episode, for the unrolled loss.
    let mut next: Vec<Option<u32>> = Vec::new();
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
            next.push((t + 1 < e.actions.len()).then_some(next.len() as u32 + 1));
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
        let later = unrolled(&idx, &next, unroll, &a, &target)?;
        let idx = Tensor::new(idx, &dev)?;
        let (zb, ab, tb) = (z.index_select(&idx, 0)?, a.index_select(&idx, 0)?, target.index_select(&idx, 0)?);
        let loss = psi.update_unrolled(&zb, &ab, &tb, &later)?;
        progress(k, loss);
        losses.push(loss);
    }
    Ok(tail_mean(&losses))
}

/// Steps 1 to `steps − 1` after the rows `idx`: each step's action and target, and a mask that
/// is 0 once the walk has passed its episode's last transition (a masked row repeats its last).
fn unrolled(
    idx: &[u32],
    next: &[Option<u32>],
    steps: usize,
    a: &Tensor,
    target: &Tensor,
) -> candle_core::Result<Vec<UnrollStep>> {
    let starts: Vec<usize> = idx.iter().map(|&i| i as usize).collect();
    let gather = |rows: &[usize]| {
        let at = Tensor::new(rows.iter().map(|&r| r as u32).collect::<Vec<_>>(), a.device())?;
        Ok((a.index_select(&at, 0)?, target.index_select(&at, 0)?))
    };
    unroll_walk(&starts, steps, |r| next[r].map(|n| n as usize), gather, a.device())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rows_after_a_start_stay_in_its_episode() {
        // Two episodes of rows 0-2 and 3-4; actions are the row numbers, targets ten times them.
        let next = [Some(1), Some(2), None, Some(4), None];
        let dev = candle_core::Device::Cpu;
        let a = Tensor::new(&[[0f32], [1.], [2.], [3.], [4.]], &dev).unwrap();
        let target = (&a * 10.0).unwrap();
        let later = unrolled(&[0, 1, 3, 4], &next, 3, &a, &target).unwrap();
        let col = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(later.len(), 2);
        assert_eq!(col(&later[0].a), [1., 2., 4., 4.]);
        assert_eq!(col(&later[0].target), [10., 20., 40., 40.]);
        assert_eq!(col(&later[0].mask), [1., 1., 1., 0.]);
        assert_eq!(col(&later[1].a), [2., 2., 4., 4.]);
        assert_eq!(col(&later[1].mask), [1., 0., 0., 0.]);
    }
}
