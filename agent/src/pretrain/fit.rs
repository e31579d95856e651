//! Ψ on frozen latents: Eq. 5's training loop over recorded episodes, and the multi-step
//! latent error that tells whether Ψ beats predicting "no change".

use candle_core::Tensor;
use rand::Rng;

use super::{tail_mean, DemoEpisode, PretrainError, Trajectory, PREDICT_CHUNK};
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

/// ‖x − y‖ of the last `l` entries of each.
fn newest_distance(x: &[f32], y: &[f32], l: usize) -> f64 {
    x[x.len() - l..].iter().zip(&y[y.len() - l..]).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>().sqrt()
}

/// Ψ's multi-step latent error: from every start t of every episode (states `[T+1]`, actions
/// `[T]`, normalised), unroll Ψ with the recorded actions and report, per k = 1..`k`, the mean
/// ‖ẑ_{t+k} − z_{t+k}‖ of the newest latent over all starts with t + k ≤ T. The vector stops
/// early where no episode is long enough.
pub fn multistep_error(psi: &Dynamics, episodes: &[Trajectory<'_>], k: usize) -> candle_core::Result<Vec<f64>> {
    let cfg = psi.config();
    let (s, m, l) = (cfg.state(), cfg.action, cfg.latent);
    for (states, actions) in episodes {
        if states.len() != actions.len() + 1 {
            candle_core::bail!(
                "an episode of {} actions needs {} states, has {}",
                actions.len(),
                actions.len() + 1,
                states.len()
            );
        }
        if states.iter().any(|z| z.len() != s) || actions.iter().any(|a| a.len() != m) {
            candle_core::bail!("Ψ reads states of {s} and actions of {m}; the episodes hold others");
        }
    }
    let dev = psi.params().device().clone();
    // (episode, start) and the predicted state ẑ_{t+j} of each start, unrolled in lockstep.
    let mut starts: Vec<(usize, usize)> =
        episodes.iter().enumerate().flat_map(|(e, (_, a))| (0..a.len()).map(move |t| (e, t))).collect();
    let mut current: Vec<f32> = starts.iter().flat_map(|&(e, t)| episodes[e].0[t].iter().copied()).collect();
    let mut out = Vec::with_capacity(k);
    for j in 1..=k {
        let keep: Vec<bool> = starts.iter().map(|&(e, t)| t + j <= episodes[e].1.len()).collect();
        current =
            current.chunks_exact(s).zip(&keep).filter(|(_, &kept)| kept).flat_map(|(z, _)| z.iter().copied()).collect();
        starts = starts.into_iter().zip(&keep).filter(|(_, &kept)| kept).map(|(x, _)| x).collect();
        if starts.is_empty() {
            break;
        }
        let mut next = Vec::with_capacity(current.len());
        for (rows, zs) in starts.chunks(PREDICT_CHUNK).zip(current.chunks(PREDICT_CHUNK * s)) {
            let a: Vec<f32> = rows.iter().flat_map(|&(e, t)| episodes[e].1[t + j - 1].iter().copied()).collect();
            let z = Tensor::from_slice(zs, (rows.len(), s), &dev)?;
            let a = Tensor::from_vec(a, (rows.len(), m), &dev)?;
            next.extend(psi.next_state_frozen(&z, &a)?.flatten_all()?.to_vec1::<f32>()?);
        }
        current = next;
        let total: f64 = starts
            .iter()
            .zip(current.chunks_exact(s))
            .map(|(&(e, t), z)| newest_distance(z, &episodes[e].0[t + j], l))
            .sum();
        out.push(total / starts.len() as f64);
    }
    Ok(out)
}

/// The error of predicting "no change" (ẑ_{t+k} = z_t), measured as [`multistep_error`] is:
/// the baseline a useful Ψ beats. `latent` is the size of one latent.
pub fn still_error(episodes: &[Trajectory<'_>], latent: usize, k: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(k);
    for j in 1..=k {
        let (mut total, mut n) = (0.0, 0usize);
        for (states, _) in episodes {
            for t in 0..states.len().saturating_sub(j) {
                total += newest_distance(&states[t], &states[t + j], latent);
                n += 1;
            }
        }
        if n == 0 {
            break;
        }
        out.push(total / n as f64);
    }
    out
}
