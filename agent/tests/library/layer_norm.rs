//! The critics' layer normalisation (`critic_layer_norm`, docs/LEARNER.md): the normalisation by
//! hand, the critic's value recomputed in f64 from its weights, and the gradient through the
//! normalisation against central differences.

use crate::common::*;
use agent::ddpg::{CriticKind, Ddpg, DdpgConfig};
use agent::nn::{layer_norm, LAYER_NORM_EPS};
use candle_core::Tensor;

/// Row [1, 2, 3, 4]: mean 2.5, biased variance (2.25 + 0.25 + 0.25 + 2.25) / 4 = 1.25. Row
/// [0, 0, 0, 1]: mean 0.25, variance (3 · 0.0625 + 0.5625) / 4 = 0.1875.
#[test]
fn layer_norm_centres_and_scales_each_row_by_hand() {
    let x = Tensor::from_vec(vec![1f32, 2., 3., 4., 0., 0., 0., 1.], (2, 4), &CPU).unwrap();
    let got = layer_norm(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let (s0, s1) = ((1.25 + LAYER_NORM_EPS).sqrt(), (0.1875 + LAYER_NORM_EPS).sqrt());
    let want = [-1.5 / s0, -0.5 / s0, 0.5 / s0, 1.5 / s0, -0.25 / s1, -0.25 / s1, -0.25 / s1, 0.75 / s1];
    for (g, w) in got.iter().zip(want) {
        close(*g as f64, w, 1e-6);
    }
}

fn weights(ddpg: &Ddpg, name: &str) -> Vec<f64> {
    let v = ddpg.critic.params.get(name).unwrap();
    v.flatten_all().unwrap().to_vec1::<f32>().unwrap().into_iter().map(f64::from).collect()
}

/// `W x + b` with `W` row-major `[outputs, inputs]`.
fn affine(w: &[f64], b: &[f64], x: &[f64]) -> Vec<f64> {
    b.iter()
        .enumerate()
        .map(|(o, bo)| bo + x.iter().enumerate().map(|(i, xi)| w[o * x.len() + i] * xi).sum::<f64>())
        .collect()
}

fn normalised(h: Vec<f64>) -> Vec<f64> {
    let n = h.len() as f64;
    let mean = h.iter().sum::<f64>() / n;
    let var = h.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    h.iter().map(|v| (v - mean) / (var + LAYER_NORM_EPS).sqrt()).collect()
}

/// Hidden layers of 4 and 3: over two units a normalised layer is ±1 whatever its input.
fn small_ln(critic: CriticKind, layer_norm: bool) -> Ddpg {
    let cfg =
        DdpgConfig { hidden: vec![4, 3], gamma: 0.9, critic_layer_norm: layer_norm, ..DdpgConfig::paper(2, 1, critic) };
    let ddpg = Ddpg::new(cfg, 0, &CPU).unwrap();
    for (phase, params) in
        [(1.0, &ddpg.actor_target.params), (2.0, &ddpg.critic.params), (3.0, &ddpg.critic_target.params)]
    {
        fill(params, phase, 0.1);
    }
    ddpg
}

/// V(z) = w₂ · relu(LN(W₁ · relu(LN(W₀ z + b₀)) + b₁)) + b₂, in f64 from the critic's own weights;
/// without the normalisation the same weights give another value.
#[test]
fn a_layer_normalised_critic_computes_its_value_as_written() {
    let (ddpg, plain) = (small_ln(CriticKind::V, true), small_ln(CriticKind::V, false));
    let z = [0.3, -0.7];
    let relu = |h: Vec<f64>| h.into_iter().map(|v| v.max(0.0)).collect::<Vec<_>>();
    let w = |n: &str| weights(&ddpg, n);
    let h0 = relu(normalised(affine(&w("critic.0.weight"), &w("critic.0.bias"), &z)));
    let h1 = relu(normalised(affine(&w("critic.1.weight"), &w("critic.1.bias"), &h0)));
    let want = affine(&w("critic.2.weight"), &w("critic.2.bias"), &h1)[0];
    let zt = Tensor::from_vec(vec![0.3f32, -0.7], (1, 2), &CPU).unwrap();
    let got = scalar(ddpg.v(&zt).unwrap().squeeze(0).unwrap().squeeze(0).unwrap());
    close(got, want, 1e-5);
    let without = scalar(plain.v(&zt).unwrap().squeeze(0).unwrap().squeeze(0).unwrap());
    assert!((without - got).abs() > 1e-2, "the option changes the value: {without} against {got}");
}

/// ∂/∂x of c · LN(x), candle's autograd against central differences of the f64 `normalised`
/// above (h = 1e-6): the gradient every layer-normalised critic's training goes through.
#[test]
fn the_gradient_through_the_normalisation_matches_central_differences() {
    let x0 = [0.3, -1.2, 0.8, 2.0, -0.4];
    let c = [1.0, -0.5, 2.0, 0.3, -1.5];
    let f = |x: &[f64]| normalised(x.to_vec()).iter().zip(c).map(|(y, c)| y * c).sum::<f64>();
    let x = candle_core::Var::from_vec(x0.iter().map(|&v| v as f32).collect(), (1, 5), &CPU).unwrap();
    let ct = Tensor::from_vec(c.iter().map(|&v| v as f32).collect(), (1, 5), &CPU).unwrap();
    let loss = (layer_norm(x.as_tensor()).unwrap() * ct).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let got = grads.get(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let h = 1e-6;
    for i in 0..5 {
        let (mut up, mut down) = (x0, x0);
        up[i] += h;
        down[i] -= h;
        let want = (f(&up) - f(&down)) / (2.0 * h);
        assert!((got[i] as f64 - want).abs() <= 1e-4 * want.abs().max(1.0), "∂/∂x[{i}]: {} against {want}", got[i]);
        assert!(want.abs() > 0.05, "a gradient worth checking: {want}");
    }
}
