//! Ψ's multi-step latent error (the CSV's `psi_error`, `agent pretrain`'s report and `agent
//! diagnose`'s): how far Ψ unrolled with the recorded actions lands from the recorded latents,
//! beside the error of predicting "no change", the baseline a useful Ψ beats.

use candle_core::Tensor;

use super::Dynamics;

/// Rows per Ψ call: bounds the memory of one batch of unrolled starts.
const PREDICT_CHUNK: usize = 4096;

/// An episode's T + 1 states and T normalised actions, as [`multistep_error`] reads them (from
/// demonstrations or from the trainer's own episodes).
pub type Trajectory<'a> = (&'a [Vec<f32>], &'a [Vec<f32>]);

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
