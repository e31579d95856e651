//! The fast planning path (`explore::fast`) against the candle reference (`explore::Problem`):
//! the same values, gradients and initial plans on random networks at the paper's sizes, its
//! gradient against finite differences in f64.
//!
//! The timing table (candle vs fast, H = 1, 3, 10, 20) is a benchmark, not a test: `cargo test
//! --release --test library fast_plan -- --ignored --nocapture` prints it; `agent bench plan` times the
//! whole planner.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use agent::ddpg::{CriticKind, Ddpg, DdpgConfig};
use agent::dynamics::{Dynamics, DynamicsConfig};
use agent::explore::fast::FastProblem;
use agent::explore::{Objective, Problem, Weights};
use agent::nn::{rng, Params};
use candle_core::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

const CPU: Device = Device::Cpu;
const LATENT: usize = 20;
const ACTIONS: usize = 6;
const OBJECTIVES: [Objective; 3] = [Objective::Q, Objective::Rq, Objective::Final];
const HORIZONS: [usize; 3] = [1, 3, 10];
/// Values below this are compared as if they were this large: f32 terms of order 1 that cancel
/// to a small sum (a residual Ψ carries the latent through) leave rounding of about 1e-7.
const VALUE_FLOOR: f64 = 0.1;

/// Multiplies the last layer of a network (weight and bias) by `factor`, so outputs are far from
/// flat (DDPG starts them in ±3e-3) and the gradient check means something.
fn scale_last_layer(params: &Params, factor: f64) {
    let last = params.names().filter_map(|n| n.split('.').nth(1)?.parse::<usize>().ok()).max().unwrap();
    let tensors: HashMap<String, Tensor> = params
        .tensors("")
        .into_iter()
        .map(|(name, t)| {
            // Always a new tensor: a variable cannot be set from its own storage.
            let f = if name.split('.').nth(1) == Some(&last.to_string()) { factor } else { 1.0 };
            (name, (t * f).unwrap())
        })
        .collect();
    params.load_from(&tensors, "").unwrap();
}

/// Random networks: actor and critic 400-300, Ψ 400-400, latent 20, 6 actions.
/// `head`: Ψ̄'s residual and sphere settings.
fn paper_networks(kind: CriticKind, stack: usize, seed: u64, head: (bool, bool)) -> (Ddpg, Dynamics) {
    paper_networks_with(kind, stack, seed, head, (false, false))
}

/// [`paper_networks`], with `(norm, layer_norm)`: a state standardisation of μ, σ drawn per
/// entry, and layer-normalised critics.
fn paper_networks_with(
    kind: CriticKind,
    stack: usize,
    seed: u64,
    head: (bool, bool),
    (norm, layer_norm): (bool, bool),
) -> (Ddpg, Dynamics) {
    let cfg = DdpgConfig {
        state_norm: norm,
        critic_layer_norm: layer_norm,
        ..DdpgConfig::paper(LATENT * stack, ACTIONS, kind)
    };
    let ddpg = Ddpg::new(cfg, seed, &CPU).unwrap();
    if norm {
        let mut r = rng(seed + 50);
        let mean = uniform(LATENT * stack, 0.5, &mut r);
        let std: Vec<f32> = uniform(LATENT * stack, 1.0, &mut r).iter().map(|u| 0.05 + 0.5 * (u + 1.0)).collect();
        ddpg.set_state_norm(&mean, &std).unwrap();
    }
    let (residual, sphere) = head;
    let psi_cfg = DynamicsConfig { residual, sphere, ..DynamicsConfig::paper(LATENT, stack, ACTIONS) };
    let psi = Dynamics::new(psi_cfg, seed + 10, &CPU).unwrap();
    for params in [&ddpg.actor.params, &ddpg.critic.params, &ddpg.reward.params] {
        scale_last_layer(params, 100.0);
    }
    (ddpg, psi)
}

fn uniform(n: usize, bound: f32, r: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| r.random_range(-bound..=bound)).collect()
}

fn weights(case: usize) -> Weights {
    match case % 3 {
        0 => Weights::Uniform,
        1 => Weights::Linear,
        _ => Weights::Exponential { rate: 0.8 },
    }
}

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// Fast against candle for every objective and horizon on one pair of networks.
fn check_against_candle(kind: CriticKind, stack: usize, seed: u64, head: (bool, bool)) {
    check_against_candle_with(kind, stack, seed, head, (false, false))
}

/// [`check_against_candle`], with a state standardisation and layer-normalised critics
/// ([`paper_networks_with`]).
fn check_against_candle_with(kind: CriticKind, stack: usize, seed: u64, head: (bool, bool), norms: (bool, bool)) {
    let (ddpg, psi) = paper_networks_with(kind, stack, seed, head, norms);
    let norm = norms;
    let mut r = rng(seed + 100);
    let mut case = 0;
    let (mut worst_value, mut worst_grad, mut worst_plan) = (0.0f64, 0.0f32, 0.0f32);
    for objective in OBJECTIVES {
        for h in HORIZONS {
            let problem = Problem { ddpg: &ddpg, psi: &psi, objective, weights: weights(case).values(h) };
            case += 1;
            let label = format!("{kind:?} critic, stack {stack}, Ψ head {head:?}, (state norm, layer norm) {norm:?}, {objective:?}, H = {h}");
            let mut fast = FastProblem::<f32>::new(&problem).unwrap();
            let z0 = uniform(LATENT * stack, 1.0, &mut r);

            let plan_ref = problem.initial_plan(&z0).unwrap();
            let plan = fast.initial_plan(&z0);
            let plan_err = plan.iter().zip(&plan_ref).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
            assert!(plan_err <= 1e-5, "{label}: initial plan differs by {plan_err}");
            worst_plan = worst_plan.max(plan_err);

            let random_plan = uniform(plan.len(), 1.0, &mut r);
            for plan in [plan_ref, random_plan] {
                let (v_ref, g_ref) = problem.value_and_grad(&z0, &plan).unwrap();
                let mut g = vec![f32::NAN; plan.len()];
                let v = fast.value_and_grad(&z0, &plan, &mut g);
                assert!(
                    (v - v_ref).abs() <= 1e-5 * v_ref.abs().max(VALUE_FLOOR),
                    "{label}: value {v} vs candle {v_ref}"
                );
                worst_value = worst_value.max((v - v_ref).abs() / v_ref.abs());
                assert_eq!(v, fast.value_of(&z0, &plan), "{label}: value_of differs from value_and_grad");
                let scale = max_abs(&g_ref);
                assert!(scale > 1e-3, "{label}: the reference gradient is flat ({scale})");
                let err = g.iter().zip(&g_ref).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
                assert!(err <= 1e-5 * scale, "{label}: gradient differs by {err} (max-abs {scale})");
                worst_grad = worst_grad.max(err / scale);
                let v_candle = problem.value_of(&z0, &plan).unwrap();
                assert!(
                    (v - v_candle).abs() <= 1e-5 * v_candle.abs().max(VALUE_FLOOR),
                    "{label}: value {v} vs value_of {v_candle}"
                );
            }
        }
    }
    eprintln!(
        "{kind:?} critic, stack {stack}: worst value {worst_value:.1e} (relative), gradient {worst_grad:.1e} \
         (of max-abs), initial plan {worst_plan:.1e}"
    );
}

#[test]
fn q_critic_matches_candle() {
    check_against_candle(CriticKind::Q, 1, 1, (false, false));
    check_against_candle(CriticKind::Q, 3, 2, (false, false));
}

#[test]
fn v_critic_matches_candle() {
    check_against_candle(CriticKind::V, 1, 3, (false, false));
    check_against_candle(CriticKind::V, 3, 4, (false, false));
}

/// Ψ̄ predicting a change of the newest latent, projected onto the sphere or not.
#[test]
fn residual_and_sphere_heads_match_candle() {
    for (i, head) in [(true, false), (true, true), (false, true)].into_iter().enumerate() {
        check_against_candle(CriticKind::Q, 1, 20 + i as u64, head);
        check_against_candle(CriticKind::V, 3, 30 + i as u64, head);
    }
}

/// A standardised state input, which the fast path folds into the first layers.
#[test]
fn a_standardised_state_input_matches_candle() {
    check_against_candle_with(CriticKind::Q, 1, 40, (false, false), (true, false));
    check_against_candle_with(CriticKind::V, 3, 41, (true, false), (true, false));
}

/// Layer-normalised critics, whose normalisation the fast path computes and reverses itself.
#[test]
fn layer_normalised_critics_match_candle() {
    check_against_candle_with(CriticKind::Q, 1, 42, (false, false), (false, true));
    check_against_candle_with(CriticKind::V, 3, 43, (false, false), (true, true));
}

/// Calls share buffers, not state: a call in between changes nothing.
#[test]
fn repeated_calls_are_independent() {
    let (ddpg, psi) = paper_networks(CriticKind::V, 3, 5, (false, false));
    let problem = Problem { ddpg: &ddpg, psi: &psi, objective: Objective::Rq, weights: Weights::Uniform.values(4) };
    let mut fast = FastProblem::<f32>::new(&problem).unwrap();
    let mut r = rng(6);
    let z0 = uniform(fast.state_dim(), 1.0, &mut r);
    let (p1, p2) = (uniform(fast.plan_len(), 1.0, &mut r), uniform(fast.plan_len(), 1.0, &mut r));
    let (mut g1, mut g2, mut g3) = (vec![0.0; p1.len()], vec![0.0; p1.len()], vec![0.0; p1.len()]);
    let v1 = fast.value_and_grad(&z0, &p1, &mut g1);
    fast.value_and_grad(&z0, &p2, &mut g2);
    fast.initial_plan(&uniform(fast.state_dim(), 1.0, &mut r));
    let v3 = fast.value_and_grad(&z0, &p1, &mut g3);
    assert_eq!(v1, v3);
    assert_eq!(g1, g3);
}

/// Central differences of the f64 fast path on small networks (two stacked latents).
#[test]
fn gradient_matches_finite_differences_in_f64() {
    let (latent, stack, actions) = (3, 2, 2);
    let heads = [(false, false), (true, false), (true, true)];
    let kinds = [(CriticKind::Q, false), (CriticKind::V, false), (CriticKind::Q, true), (CriticKind::V, true)];
    for ((kind, layer_norm), (residual, sphere)) in kinds.into_iter().flat_map(|k| heads.map(|h| (k, h))) {
        let cfg = DdpgConfig {
            hidden: vec![12, 9],
            final_bound: 0.5,
            critic_layer_norm: layer_norm,
            ..DdpgConfig::paper(latent * stack, actions, kind)
        };
        let ddpg = Ddpg::new(cfg, 7, &CPU).unwrap();
        let psi_cfg =
            DynamicsConfig { hidden: vec![12, 10], residual, sphere, ..DynamicsConfig::paper(latent, stack, actions) };
        let psi = Dynamics::new(psi_cfg, 8, &CPU).unwrap();
        let mut r = rng(9);
        for (case, objective) in OBJECTIVES.into_iter().enumerate() {
            for h in [1, 2, 5] {
                let problem = Problem { ddpg: &ddpg, psi: &psi, objective, weights: weights(case + h).values(h) };
                let mut fast = FastProblem::<f64>::new(&problem).unwrap();
                let z0: Vec<f64> = (0..latent * stack).map(|_| r.random_range(-1.0..=1.0)).collect();
                let plan: Vec<f64> = (0..fast.plan_len()).map(|_| r.random_range(-1.0..=1.0)).collect();
                let mut g = vec![0.0; plan.len()];
                fast.value_and_grad(&z0, &plan, &mut g);
                let step = 1e-6;
                let mut worst: f64 = 0.0;
                for i in 0..plan.len() {
                    let (mut up, mut down) = (plan.clone(), plan.clone());
                    up[i] += step;
                    down[i] -= step;
                    let fd = (fast.value_of(&z0, &up) - fast.value_of(&z0, &down)) / (2.0 * step);
                    worst = worst.max((fd - g[i]).abs());
                }
                let scale = g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                assert!(scale > 1e-4, "{kind:?} {objective:?} H = {h}: flat gradient ({scale})");
                assert!(
                    worst <= 1e-6 * scale,
                    "{kind:?} {objective:?} H = {h}: finite differences off by {worst} ({scale})"
                );
            }
        }
    }
}

/// Time per call of `f`: the best mean over batches of calls filling `budget` (the best batch
/// is the least disturbed by other work on a shared machine).
fn time_per_call(budget: Duration, mut f: impl FnMut()) -> Duration {
    f();
    let one = Instant::now();
    f();
    let batch = (budget.as_secs_f64() / 10.0 / one.elapsed().as_secs_f64().max(1e-9)).clamp(1.0, 1000.0) as u32;
    let (start, mut best) = (Instant::now(), Duration::MAX);
    while start.elapsed() < budget || best == Duration::MAX {
        let t = Instant::now();
        for _ in 0..batch {
            f();
        }
        best = best.min(t.elapsed() / batch);
    }
    best
}

/// One line: candle vs fast per value_and_grad call, and the cost of building the fast problem.
fn timing_line(kind: CriticKind, objective: Objective, h: usize, budget: Duration) -> String {
    let (ddpg, psi) = paper_networks(kind, 1, 11, (false, false));
    let problem = Problem { ddpg: &ddpg, psi: &psi, objective, weights: Weights::Uniform.values(h) };
    let mut r = rng(12);
    let z0 = uniform(LATENT, 1.0, &mut r);
    let plan = uniform((h + 1) * ACTIONS, 1.0, &mut r);
    let candle = time_per_call(budget, || {
        problem.value_and_grad(&z0, &plan).unwrap();
    });
    let build = time_per_call(budget / 4, || {
        FastProblem::<f32>::new(&problem).unwrap();
    });
    let mut fast = FastProblem::<f32>::new(&problem).unwrap();
    let mut g = vec![0.0; plan.len()];
    let fast_time = time_per_call(budget, || {
        fast.value_and_grad(&z0, &plan, &mut g);
    });
    format!(
        "{kind:?} critic, {objective:?}, H = {h:2}: candle {:8.3} ms, fast {:7.3} ms ({:5.1}×), build {:.3} ms",
        candle.as_secs_f64() * 1e3,
        fast_time.as_secs_f64() * 1e3,
        candle.as_secs_f64() / fast_time.as_secs_f64(),
        build.as_secs_f64() * 1e3,
    )
}

#[test]
#[ignore = "timing table for the benchmark notes"]
fn timing_table() {
    for kind in [CriticKind::Q, CriticKind::V] {
        for objective in OBJECTIVES {
            for h in [1, 3, 10, 20] {
                eprintln!("{}", timing_line(kind, objective, h, Duration::from_millis(500)));
            }
        }
    }
}
