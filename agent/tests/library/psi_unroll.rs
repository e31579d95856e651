//! Ψ's unrolled loss (`--psi-unroll`, docs/LEARNER.md): its value recomputed in f64 from Ψ's
//! own weights, chained through Eq. 4's rotation and masked past an episode's end; its
//! gradient against central differences of that f64 reference; and one step being Eq. 5.

use crate::common::*;
use agent::dynamics::{Dynamics, DynamicsConfig, UnrollStep};
use candle_core::Tensor;

/// Ψ̄ 3 → 3 hidden → 1 on a stack of two 1-D latents and a 1-D action, filled by `fill`.
fn small_psi() -> Dynamics {
    let cfg = DynamicsConfig { hidden: vec![3], ..DynamicsConfig::paper(1, 2, 1) };
    let psi = Dynamics::new(cfg, 0, &CPU).unwrap();
    fill(psi.params(), 0.7, 0.05);
    psi
}

fn weights(psi: &Dynamics) -> Vec<Vec<f64>> {
    ["psi.0.weight", "psi.0.bias", "psi.1.weight", "psi.1.bias"]
        .iter()
        .map(|n| psi.params().get(n).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap())
        .map(|v| v.into_iter().map(f64::from).collect())
        .collect()
}

/// Ψ̄(z, a) = w₁ · relu(W₀ [z; a] + b₀) + b₁ for one row.
fn psi_bar(w: &[Vec<f64>], x: [f64; 3]) -> f64 {
    let hidden: Vec<f64> =
        (0..3).map(|o| (w[1][o] + (0..3).map(|i| w[0][o * 3 + i] * x[i]).sum::<f64>()).max(0.0)).collect();
    w[3][0] + (0..3).map(|o| w[2][o] * hidden[o]).sum::<f64>()
}

/// Rows: start state (2 latents), the actions of steps 0-2, the targets of steps 0-2, the
/// masks of steps 1-2 (row 1's episode ends after its first step).
const Z: [[f64; 2]; 2] = [[0.2, -0.4], [0.9, 0.3]];
const A: [[f64; 3]; 2] = [[0.5, -1.0, 0.25], [-0.3, 0.8, 0.1]];
const T: [[f64; 3]; 2] = [[0.1, 0.6, -0.2], [0.4, -0.5, 0.7]];
const MASK: [[f64; 2]; 2] = [[1.0, 1.0], [0.0, 0.0]];

/// The unrolled loss in f64: ẑ_{j+1} = [ẑ_j's newest, Ψ̄(ẑ_j, a_j)], mean of the unmasked
/// `sqrt(d² + ε)` over rows and steps.
fn reference(w: &[Vec<f64>]) -> f64 {
    let (mut sum, mut count) = (0.0, 0.0);
    for row in 0..2 {
        let mut z = Z[row];
        for j in 0..3 {
            let m = if j == 0 { 1.0 } else { MASK[row][j - 1] };
            let pred = psi_bar(w, [z[0], z[1], A[row][j]]);
            sum += m * ((pred - T[row][j]).powi(2) + 1e-8).sqrt();
            count += m;
            z = [z[1], pred];
        }
    }
    sum / count
}

fn col(v: [f64; 2]) -> Tensor {
    Tensor::from_vec(v.iter().map(|&x| x as f32).collect(), (2, 1), &CPU).unwrap()
}

fn inputs() -> (Tensor, Tensor, Tensor, Vec<UnrollStep>) {
    let z = Tensor::from_vec(Z.concat().iter().map(|&x| x as f32).collect(), (2, 2), &CPU).unwrap();
    let later = (1..3)
        .map(|j| UnrollStep {
            a: col([A[0][j], A[1][j]]),
            target: col([T[0][j], T[1][j]]),
            mask: col([MASK[0][j - 1], MASK[1][j - 1]]),
        })
        .collect();
    (z, col([A[0][0], A[1][0]]), col([T[0][0], T[1][0]]), later)
}

#[test]
fn the_unrolled_loss_chains_psi_through_its_own_predictions_and_masks_past_the_end() {
    let psi = small_psi();
    let (z, a, t, later) = inputs();
    let got = psi.unrolled_loss(&z, &a, &t, &later).unwrap().to_scalar::<f32>().unwrap() as f64;
    close(got, reference(&weights(&psi)), 1e-5);
    // Four unmasked terms: row 0's three steps and row 1's first. Unmasking row 1 changes it.
    let mut open = later.clone();
    open.iter_mut().for_each(|s| s.mask = col([1.0, 1.0]));
    let all = psi.unrolled_loss(&z, &a, &t, &open).unwrap().to_scalar::<f32>().unwrap() as f64;
    assert!((all - got).abs() > 1e-3, "{all} vs {got}");
    // With no later step it is Eq. 5.
    let one = psi.unrolled_loss(&z, &a, &t, &[]).unwrap().to_scalar::<f32>().unwrap();
    assert_eq!(one, psi.loss(&z, &a, &t).unwrap().to_scalar::<f32>().unwrap());
}

/// The gradient reaches Ψ's weights through every step of the chain: each weight's gradient
/// against central differences of the f64 reference.
#[test]
fn the_unrolled_loss_gradient_matches_central_differences() {
    let psi = small_psi();
    let (z, a, t, later) = inputs();
    let grads = psi.unrolled_loss(&z, &a, &t, &later).unwrap().backward().unwrap();
    let w = weights(&psi);
    let names = ["psi.0.weight", "psi.0.bias", "psi.1.weight", "psi.1.bias"];
    for (k, name) in names.iter().enumerate() {
        let var = psi.params().get(name).unwrap();
        let g: Vec<f32> = grads.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        for i in 0..w[k].len() {
            let h = 1e-6;
            let (mut up, mut down) = (w.clone(), w.clone());
            up[k][i] += h;
            down[k][i] -= h;
            let fd = (reference(&up) - reference(&down)) / (2.0 * h);
            close(g[i] as f64, fd, 1e-3);
        }
    }
}
