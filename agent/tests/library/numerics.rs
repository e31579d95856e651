//! Pinned numerics: every loss against an independent numpy computation, gradients against
//! finite differences, and which parameters each update moves.
//!
//! The reference values come from the numpy scripts quoted in the comments below. Both sides fill
//! each network's parameters, taken in name order (p = 0, 1, …) and flattened C-order (j), with
//! `0.5 sin(1.7 j + 0.3 p + phase)` (+ 0.1 for the embedding, so its ReLUs are not all dead).

use agent::ddpg::{Batch, CriticKind, Ddpg, DdpgConfig};
use agent::dynamics::Dynamics;
use agent::embedding::{EmbeddingConfig, Tcn};
use agent::nn::Params;
use candle_core::Tensor;

use crate::common::*;

// The reference (numpy), for the DDPG and Ψ losses:
//
// def fill(names_shapes, phase):  # names sorted; p = index, j = flat index
//     return {n: (0.5*np.sin(1.7*np.arange(np.prod(s)) + 0.3*p + phase)).reshape(s)
//             for p, (n, s) in enumerate(sorted(names_shapes))}
// mlp(P, prefix, sizes, x): h = h @ W.T + b per layer, ReLU between, linear out
// S, A, H = 2, 1, [3, 2]; gamma = 0.9; batch as in `batch()`
// actor, actor_t, critic, critic_t, reward, psi = fill(..., 0..5)   (psi: [S+A, 3, S])
// pi = tanh(mlp(actor)); Q(P, x, u) = mlp(P, [x, u]); Psi(x, u) = mlp(psi, [x, u])
// q_critic_loss = mean((Q(critic, z, a) - (r + gamma*(1-term)*Q(critic_t, zn, pi(actor_t, zn))))**2)
// q_actor_loss  = -mean(Q(critic, z, pi(actor, z)))
// v_critic_loss = mean((V(critic, zn) - (r + gamma*(1-term)*V(critic_t, Psi(zn, pi(actor_t, zn)))))**2)
// v_actor_loss  = -mean(V(critic, Psi(z, pi(actor, z))))
// v_anchored    = v_critic_loss + mean((V(critic, Psi(z, a)) - y)**2), y the V target above
// reward_loss   = mean((mlp(reward, zn) - r)**2)
// psi_loss      = mean(sqrt(sum((Psi(z, a) - zn)**2, 1) + 1e-8))
#[test]
fn ddpg_and_dynamics_losses_match_the_numpy_reference() {
    let b = batch();
    let (q, psi) = small(CriticKind::Q);
    close(scalar(q.critic_loss(&b, None).unwrap()), 0.33272800623116233, 1e-5);
    close(scalar(q.actor_loss(&b.z, None).unwrap()), 0.08136778464375355, 1e-5);
    close(scalar(q.reward_loss(&b).unwrap()), 0.9722716596266713, 1e-5);
    close(scalar(psi.loss(&b.z, &b.a, &b.z_next).unwrap()), 0.3819970485027953, 1e-5);
    let (v, psi) = small(CriticKind::V);
    close(scalar(v.critic_loss(&b, Some(&psi)).unwrap()), 0.33256221188358187, 1e-5);
    close(scalar(v.actor_loss(&b.z, Some(&psi)).unwrap()), 0.07291544493584715, 1e-5);
}

// The action penalty (numpy, as above): q_actor_loss + 0.5 * mean(pi(actor, z)**2), π(z) =
// (0.57320504, 0.58182157) for the two rows.
#[test]
fn the_action_penalty_adds_lambda_times_the_mean_squared_action_and_its_gradient() {
    let b = batch();
    let (q, _) = small(CriticKind::Q);
    let cfg = DdpgConfig { action_l2: 0.5, ..q.config().clone() };
    let mut pen = Ddpg::new(cfg, 0, &CPU).unwrap();
    for (phase, params) in [(0.0, &pen.actor.params), (2.0, &pen.critic.params)] {
        fill(params, phase, 0.0);
    }
    close(scalar(pen.actor_loss(&b.z, None).unwrap()), 0.248137873119472, 1e-5);
    check_actor_gradient(&pen, &|| pen.actor_loss(&b.z, None).unwrap());
    let critic0 = snapshot(&[&pen.critic.params]);
    pen.update_actor(&b.z, None).unwrap();
    assert_eq!(snapshot(&[&pen.critic.params]), critic0, "the penalty moves the actor only");
}

#[test]
fn the_anchored_v_critic_adds_v_of_psis_prediction_against_the_same_target() {
    let b = batch();
    let (mut v, psi) = small_with(CriticKind::V, true);
    close(scalar(v.critic_loss(&b, Some(&psi)).unwrap()), 0.6533628869909338, 1e-5);
    let (psi0, actor0, critic0) =
        (snapshot(&[psi.params()]), snapshot(&[&v.actor.params]), snapshot(&[&v.critic.params]));
    v.update_critic(&b, Some(&psi)).unwrap();
    assert_eq!(snapshot(&[psi.params()]), psi0, "Ψ is frozen in the critic's loss");
    assert_eq!(snapshot(&[&v.actor.params]), actor0, "the actor is not the critic's to move");
    assert_ne!(snapshot(&[&v.critic.params]), critic0);
    let (q, _) = small_with(CriticKind::Q, true);
    close(scalar(q.critic_loss(&b, None).unwrap()), 0.33272800623116233, 1e-5);
}

// The reference (numpy) for the embedding, 8×8 images, 2 channels, latent 3, α 0.5, ε 1e-8:
// conv: stride 2, pad 1, out[b,o,y,x] = b[o] + Σ w[o,c,i,j] in_pad[b,c,2y+i,2x+j]
// deconv (weight [in, out, 3, 3]): full[b,o,2y+i,2x+j] += in[b,c,y,x] w[c,o,i,j]; crop [1, 1+size)
//   with size = 2(H−1) − 2 + 3 + 1 (output padding 1)
// enc: 3× relu(conv) → flatten → fc → z/sqrt(Σz² + ε); dec: relu(fc) → reshape → deconv, relu,
//   deconv, relu, deconv, sigmoid
// it[b,c,y,x] = ((3y + 5x + 7c + 11b) % 13)/12; it1: same + 1 inside the %; ir = ((2y + 3x + 5c + 7b + 4) % 13)/12
// ae = mean(‖it − dec(enc(it))‖_ε); contr = mean(‖zt − zt1‖_ε + max(0.5 − ‖zt − zr‖_ε, 0))
// → ae 4.673915658392151, contr 0.70904747439777, zt[0] = [-0.76993137, 0.46191498, 0.44027289]
#[test]
fn the_embedding_loss_matches_the_numpy_reference() {
    let cfg = EmbeddingConfig { image: [8, 8], channels: 2, latent: 3, ..EmbeddingConfig::default() };
    let tcn = Tcn::new(cfg, 0, &CPU).unwrap();
    fill(tcn.params(), 0.0, 0.1);
    let img = |f: &dyn Fn(usize, usize, usize, usize) -> usize| {
        let mut v = Vec::new();
        for b in 0..2 {
            for c in 0..3 {
                for y in 0..8 {
                    for x in 0..8 {
                        v.push((f(b, c, y, x) % 13) as f32 / 12.0);
                    }
                }
            }
        }
        Tensor::from_vec(v, (2, 3, 8, 8), &CPU).unwrap()
    };
    let it = img(&|b, c, y, x| 3 * y + 5 * x + 7 * c + 11 * b);
    let it1 = img(&|b, c, y, x| 3 * y + 5 * x + 7 * c + 11 * b + 1);
    let ir = img(&|b, c, y, x| 2 * y + 3 * x + 5 * c + 7 * b + 4);
    let loss = tcn.loss(&it, &it1, &ir).unwrap();
    close(loss.ae as f64, 4.673915658392151, 1e-5);
    close(loss.contr as f64, 0.70904747439777, 1e-5);
    let z0 = tcn.encode(&it).unwrap().to_vec2::<f32>().unwrap()[0].clone();
    for (got, want) in z0.iter().zip([-0.7699313708674024, 0.46191498216381865, 0.44027289042703216]) {
        close(*got as f64, want, 1e-5);
    }
}

/// The prediction term on the reference's images, computed again here from E's latents and P's
/// weights in f64: h = relu(W0 [z_t; a_t] + b0), g = z_t + W1 h + b1, ĝ = g / ‖g‖_ε,
/// pred = mean ‖ĝ − z_{t+1}‖_ε; the total adds λ · pred to the reference's two terms, which stay
/// what they were.
#[test]
fn the_prediction_term_adds_its_weighted_error_to_the_embedding_loss() {
    let cfg = EmbeddingConfig {
        image: [8, 8],
        channels: 2,
        latent: 3,
        predict: 0.5,
        actions: 2,
        ..EmbeddingConfig::default()
    };
    let tcn = Tcn::new(cfg, 0, &CPU).unwrap();
    fill(tcn.params(), 0.0, 0.1);
    let img = |k: usize| {
        let v: Vec<f32> = (0..2 * 3 * 64).map(|j| ((j * 7 + k * 3) % 13) as f32 / 12.0).collect();
        Tensor::from_vec(v, (2, 3, 8, 8), &CPU).unwrap()
    };
    let (it, it1, ir) = (img(0), img(1), img(5));
    let a = Tensor::from_vec(vec![0.3f32, -0.8, -0.1, 0.6], (2, 2), &CPU).unwrap();
    let plain = tcn.loss(&it, &it1, &ir).unwrap();
    let with = tcn.loss_with(&it, &it1, &ir, Some(&a)).unwrap();
    assert_eq!((plain.ae, plain.contr, plain.pred), (with.ae, with.contr, 0.0));
    let get = |n: &str| tcn.params().get(n).unwrap().as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let (w0, b0, w1, b1) = (get("pred.fc0.weight"), get("pred.fc0.bias"), get("pred.fc1.weight"), get("pred.fc1.bias"));
    let zt = tcn.encode(&it).unwrap().to_vec2::<f32>().unwrap();
    let zt1 = tcn.encode(&it1).unwrap().to_vec2::<f32>().unwrap();
    let acts = [[0.3, -0.8], [-0.1, 0.6]];
    let mut want = 0.0;
    for b in 0..2 {
        let x: Vec<f64> = zt[b].iter().map(|&v| v as f64).chain(acts[b]).collect();
        let h: Vec<f64> = (0..64)
            .map(|o| (b0[o] as f64 + (0..5).map(|i| w0[o * 5 + i] as f64 * x[i]).sum::<f64>()).max(0.0))
            .collect();
        let g: Vec<f64> =
            (0..3).map(|o| x[o] + b1[o] as f64 + (0..64).map(|i| w1[o * 64 + i] as f64 * h[i]).sum::<f64>()).collect();
        let norm = (g.iter().map(|v| v * v).sum::<f64>() + 1e-8).sqrt();
        let d2: f64 = (0..3).map(|o| (g[o] / norm - zt1[b][o] as f64).powi(2)).sum();
        want += (d2 + 1e-8).sqrt() / 2.0;
    }
    close(with.pred as f64, want, 1e-5);
    assert!(want > 0.05, "the check needs a prediction that misses: {want}");
    let total = scalar(with.total.clone());
    close(total, (plain.ae + plain.contr) as f64 + 0.5 * want, 1e-4);
    // P's error reaches E: the encoder's first weights get a different gradient with it.
    let first = tcn.params().get("enc.conv0.weight").unwrap().clone();
    let g0 = plain.total.backward().unwrap().get(first.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>();
    let g1 = with.total.backward().unwrap().get(first.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>();
    let moved = g0.unwrap().iter().zip(g1.unwrap()).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(moved > 1e-6, "the prediction term must train E: largest change {moved}");
}

/// Central finite differences of `f` w.r.t. a few elements of every actor parameter, against
/// candle's backward pass.
fn check_actor_gradient(ddpg: &Ddpg, loss: &dyn Fn() -> Tensor) {
    let grads = loss().backward().unwrap();
    let h = 1e-2f32;
    let mut checked = 0;
    for name in ddpg.actor.params.names().map(str::to_owned).collect::<Vec<_>>() {
        let var = ddpg.actor.params.get(&name).unwrap();
        let g = grads.get(var.as_tensor()).expect("every actor parameter gets a gradient");
        let g = g.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let base = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for j in (0..base.len()).step_by(2) {
            let at = |d: f32| {
                let mut v = base.clone();
                v[j] += d;
                var.set(&Tensor::from_vec(v, var.dims(), &CPU).unwrap()).unwrap();
                scalar(loss())
            };
            let fd = (at(h) - at(-h)) / (2.0 * h as f64);
            var.set(&Tensor::from_vec(base.clone(), var.dims(), &CPU).unwrap()).unwrap();
            assert!((fd - g[j] as f64).abs() < 2e-4 + 1e-2 * fd.abs(), "{name}[{j}]: fd {fd}, backward {}", g[j]);
            checked += 1;
        }
    }
    assert!(checked >= 8, "checked {checked} elements");
}

#[test]
fn the_actor_gradient_through_psi_and_v_matches_finite_differences() {
    let b = batch();
    let (v, psi) = small(CriticKind::V);
    check_actor_gradient(&v, &|| v.actor_loss(&b.z, Some(&psi)).unwrap());
    let (q, _) = small(CriticKind::Q);
    check_actor_gradient(&q, &|| q.actor_loss(&b.z, None).unwrap());
}

#[test]
fn identical_frames_give_unit_latents_and_finite_gradients() {
    let cfg = EmbeddingConfig { image: [16, 16], channels: 4, latent: 5, ..EmbeddingConfig::default() };
    let tcn = Tcn::new(cfg, 1, &CPU).unwrap();
    let frame = Tensor::full(0.5f32, (3, 3, 16, 16), &CPU).unwrap();
    let z = tcn.encode(&frame).unwrap().to_vec2::<f32>().unwrap();
    for row in &z {
        let norm: f32 = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "norm {norm}");
    }
    let loss = tcn.loss(&frame, &frame, &frame).unwrap();
    assert!(loss.ae.is_finite());
    assert!((loss.contr - 0.5).abs() < 1e-3, "identical frames: 0 apart, so the margin term is α");
    let grads = loss.total.backward().unwrap();
    for var in tcn.params().vars() {
        let g = grads.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(g.iter().all(|x| x.is_finite()), "a NaN gradient on identical frames");
    }
}

fn snapshot(nets: &[&Params]) -> Vec<Vec<f32>> {
    nets.iter().flat_map(|p| p.vars()).map(|v| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()).collect()
}

fn moved(before: &[Vec<f32>], after: &[Vec<f32>]) -> bool {
    before != after
}

#[test]
fn each_update_moves_only_its_own_parameters() {
    for kind in [CriticKind::Q, CriticKind::V] {
        let (mut ddpg, mut psi) = small(kind);
        let b = batch();
        let psi_arg = (kind == CriticKind::V).then_some(&psi);
        let all = |d: &Ddpg, psi: &Dynamics| {
            [
                snapshot(&[&d.actor.params]),
                snapshot(&[&d.actor_target.params]),
                snapshot(&[&d.critic.params]),
                snapshot(&[&d.critic_target.params]),
                snapshot(&[&d.reward.params]),
                snapshot(&[psi.params()]),
            ]
        };
        let expect = |before: &[Vec<Vec<f32>>; 6], after: &[Vec<Vec<f32>>; 6], which: &[usize], what: &str| {
            for k in 0..6 {
                assert_eq!(moved(&before[k], &after[k]), which.contains(&k), "{what} ({kind:?}): network {k}");
            }
        };
        let s0 = all(&ddpg, &psi);
        ddpg.update_critic(&b, psi_arg).unwrap();
        let s1 = all(&ddpg, &psi);
        expect(&s0, &s1, &[2], "critic update");
        ddpg.update_actor(&b.z, psi_arg).unwrap();
        let s2 = all(&ddpg, &psi);
        expect(&s1, &s2, &[0], "actor update");
        ddpg.update_reward(&b).unwrap();
        let s3 = all(&ddpg, &psi);
        expect(&s2, &s3, &[4], "reward update");
        ddpg.update_targets().unwrap();
        let s4 = all(&ddpg, &psi);
        expect(&s3, &s4, &[1, 3], "target update");
        psi.update(&b.z, &b.a, &b.z_next).unwrap();
        let s5 = all(&ddpg, &psi);
        expect(&s4, &s5, &[5], "dynamics update");
    }
}

#[test]
fn soft_updates_mix_with_tau() {
    let (ddpg, _) = small(CriticKind::Q);
    let (a, t) = (snapshot(&[&ddpg.actor.params]), snapshot(&[&ddpg.actor_target.params]));
    ddpg.update_targets().unwrap();
    let after = snapshot(&[&ddpg.actor_target.params]);
    for ((a, t), n) in a.iter().flatten().zip(t.iter().flatten()).zip(after.iter().flatten()) {
        assert!((n - (0.001 * a + 0.999 * t)).abs() < 1e-6);
    }
}

#[test]
fn planning_objective_gradients_match_finite_differences() {
    use agent::explore::{Objective, Problem, Weights};
    for kind in [CriticKind::Q, CriticKind::V] {
        let (ddpg, psi) = small(kind);
        for objective in [Objective::Q, Objective::Rq, Objective::Final] {
            for weights in [Weights::Uniform, Weights::Linear, Weights::Exponential { rate: 0.8 }] {
                let problem = Problem { ddpg: &ddpg, psi: &psi, objective, weights: weights.values(3) };
                let z0 = [0.3f32, -0.4];
                let plan: Vec<f32> = (0..4).map(|k| 0.6 * (k as f32 * 1.3).sin()).collect();
                let (value, grad) = problem.value_and_grad(&z0, &plan).unwrap();
                assert!((value - problem.value_of(&z0, &plan).unwrap()).abs() < 1e-9);
                for j in 0..plan.len() {
                    let at = |d: f32| {
                        let mut p = plan.clone();
                        p[j] += d;
                        problem.value_of(&z0, &p).unwrap()
                    };
                    let fd = (at(1e-2) - at(-1e-2)) / 2e-2;
                    assert!(
                        (fd - grad[j] as f64).abs() < 2e-4 + 1e-2 * fd.abs(),
                        "{kind:?} {objective:?} {weights:?} a[{j}]: fd {fd}, autograd {}",
                        grad[j]
                    );
                }
            }
        }
    }
}

#[test]
fn weights_follow_their_definitions() {
    use agent::explore::Weights;
    assert_eq!(Weights::Uniform.values(4), vec![0.25; 5]);
    let lin = Weights::Linear.values(3);
    assert!((lin.iter().sum::<f64>() - 1.0).abs() < 1e-12 && (lin[3] / lin[0] - 4.0).abs() < 1e-12);
    let exp = Weights::Exponential { rate: 0.5 }.values(2);
    assert!((exp[0] - 4.0 / 7.0).abs() < 1e-12 && (exp[2] - 1.0 / 7.0).abs() < 1e-12);
}

/// `small`'s networks under another configuration (the same fills; the second critic, when
/// built, phases 6 and 10).
fn small_as(edit: impl FnOnce(DdpgConfig) -> DdpgConfig) -> Ddpg {
    let (q, _) = small(CriticKind::Q);
    let ddpg = Ddpg::new(edit(q.config().clone()), 0, &CPU).unwrap();
    let mut nets = vec![
        (0.0, &ddpg.actor.params),
        (1.0, &ddpg.actor_target.params),
        (2.0, &ddpg.critic.params),
        (3.0, &ddpg.critic_target.params),
    ];
    if let Some((c2, t2)) = &ddpg.critic2 {
        nets.extend([(6.0, &c2.params), (10.0, &t2.params)]);
    }
    for (phase, params) in nets {
        fill(params, phase, 0.0);
    }
    ddpg
}

// The reference (numpy, with fill, mlp, pi and Q of the reference above):
// critic2, critic2_t = fill(critic shapes, 6.0), fill(critic shapes, 10.0)
// an = pi(actor_t, zn); y = r + gamma*(1-term)*min(Q(critic_t, zn, an), Q(critic2_t, zn, an))
//   -> y = (0.55937002, -0.5): row 0 takes the second target (-0.4896 < -0.4358)
// twin loss1 = mean((Q(critic, z, a) - y)**2) = 0.3003557365492893
// twin loss2 = mean((Q(critic2, z, a) - y)**2) = 0.603136688967635
// clipped    = mean((Q(critic, z, a) - clip(r + gamma*(1-term)*Q(critic_t, zn, an), -0.3, 0.5))**2)
//            = 0.1977178639258611
#[test]
fn the_twin_critic_takes_the_smaller_target_and_the_clip_bounds_it() {
    let b = batch();
    let twin = small_as(|c| DdpgConfig { twin_critic: true, ..c });
    let y = twin.bellman_target(&b, None).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    close(y[0] as f64, 0.55937002, 1e-5);
    close(y[1] as f64, -0.5, 1e-6);
    close(scalar(twin.critic_loss(&b, None).unwrap()), 0.3003557365492893, 1e-5);
    let single = small_as(|c| c);
    close(scalar(single.critic_loss(&b, None).unwrap()), 0.33272800623116233, 1e-5);
    let clipped = small_as(|c| DdpgConfig { target_clip: Some((-0.3, 0.5)), ..c });
    close(scalar(clipped.critic_loss(&b, None).unwrap()), 0.1977178639258611, 1e-5);

    // One update moves both critics, each towards the shared target: the second's loss is the
    // numpy value before its step and smaller after it.
    let mut twin = twin;
    let (c2_before, t2_before) = {
        let (c2, t2) = twin.critic2.as_ref().unwrap();
        (snapshot(&[&c2.params]), snapshot(&[&t2.params]))
    };
    twin.update_critic(&b, None).unwrap();
    let (c2, t2) = twin.critic2.as_ref().unwrap();
    assert_ne!(snapshot(&[&c2.params]), c2_before);
    assert_eq!(snapshot(&[&t2.params]), t2_before, "targets move only in update_targets");
    twin.update_targets().unwrap();
    assert_ne!(snapshot(&[&twin.critic2.as_ref().unwrap().1.params]), t2_before);
    let names: Vec<&str> = twin.networks().iter().map(|(p, _)| *p).collect();
    assert!(names.contains(&"critic2.") && names.contains(&"critic2_target."), "{names:?}");
}

// Behaviour cloning with the Q-filter (numpy, as above): demonstrations zd, ad below;
// mask = Q(critic, zd, ad) > Q(critic, zd, pi(actor, zd)) = (1, 0, 0)
//   (Q at ad: -0.08109, -0.07958, -0.08330; at π: -0.08299, -0.07506, -0.08065)
// loss = q_actor_loss + 0.7 * mean(mask * sum((pi(actor, zd) - ad)**2, 1)) = 0.10642887217855251
#[test]
fn behaviour_cloning_counts_only_the_demonstrations_the_critic_prefers() {
    let b = batch();
    let bc = small_as(|c| DdpgConfig { bc_weight: 0.7, ..c });
    let demos = agent::ddpg::DemoBatch {
        z: Tensor::from_vec(vec![0.2f32, -0.1, -0.4, 0.3, 0.5, 0.5], (3, 2), &CPU).unwrap(),
        a: t1(&[0.9, -0.2, 0.1]),
    };
    close(scalar(bc.actor_loss_with(&b.z, None, Some(&demos), None).unwrap()), 0.10642887217855251, 1e-5);
    close(scalar(bc.actor_loss_with(&b.z, None, None, None).unwrap()), 0.08136778464375355, 1e-5);
    check_actor_gradient(&bc, &|| bc.actor_loss_with(&b.z, None, Some(&demos), None).unwrap());
}

// The feasibility penalty adds λ · mean(m · ‖π(z) − t‖²) to the actor's loss, with t held
// fixed: worked out here from π(z) for a target 0.5 below π in the first row, the second row
// unmasked (its target far off): 0.4 · 0.25 / 2.
#[test]
fn the_feasibility_penalty_counts_only_the_masked_rows_and_holds_its_targets() {
    let b = batch();
    let on = small_as(|c| DdpgConfig { feasibility_weight: 0.4, ..c });
    let pi = on.act(&b.z).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(pi.len(), 2, "two states, one action entry");
    let feasible = agent::ddpg::Feasible { target: t1(&[pi[0] - 0.5, pi[1] + 7.0]), mask: t1(&[1.0, 0.0]) };
    let without = scalar(on.actor_loss_with(&b.z, None, None, None).unwrap());
    let with = scalar(on.actor_loss_with(&b.z, None, None, Some(&feasible)).unwrap());
    close(with - without, 0.4 * 0.25 / 2.0, 1e-6);
    check_actor_gradient(&on, &|| on.actor_loss_with(&b.z, None, None, Some(&feasible)).unwrap());
    let off = small_as(|c| c);
    close(scalar(off.actor_loss_with(&b.z, None, None, Some(&feasible)).unwrap()), without, 1e-9);
}

// A standardised state (numpy, as above, with mu = (0.1, -0.3), sd = (0.5, 2.0)):
// zs, zns = (z - mu)/sd, (zn - mu)/sd; the critic loss and the actor loss on zs, zns:
// critic 0.33008448298702964, actor 0.08057706431989194
#[test]
fn a_standardised_state_is_what_the_networks_see() {
    let b = batch();
    let norm = small_as(|c| DdpgConfig { state_norm: true, ..c });
    norm.set_state_norm(&[0.1, -0.3], &[0.5, 2.0]).unwrap();
    close(scalar(norm.critic_loss(&b, None).unwrap()), 0.33008448298702964, 1e-5);
    close(scalar(norm.actor_loss(&b.z, None).unwrap()), 0.08057706431989194, 1e-5);
    assert!(norm.networks().iter().any(|(p, _)| *p == "state_norm."), "the statistics are checkpointed");
    assert!(norm.set_state_norm(&[0.1], &[0.5]).is_err(), "statistics of the wrong size are refused");
    let off = small_as(|c| c);
    off.set_state_norm(&[0.1, -0.3], &[0.5, 2.0]).unwrap();
    close(scalar(off.actor_loss(&b.z, None).unwrap()), 0.08136778464375355, 1e-5);
}

/// The n-step target `ret + γ^m (1 − terminated) · next value(z_boot)`, checked against the
/// one-step target at z_boot with r = 0 and no termination, which is γ · next value(z_boot); for
/// Q and for V (through Ψ), whose prediction stays at z_next.
#[test]
fn the_n_step_target_sums_the_returns_and_discounts_the_bootstrap_by_gamma_to_the_m() {
    let z_boot = t2(&[[-0.1, 0.5], [0.4, 0.2]]);
    for critic in [CriticKind::Q, CriticKind::V] {
        let (ddpg, psi) = small(critic);
        let psi = (critic == CriticKind::V).then_some(&psi);
        let one = Batch { r: t1(&[0.0, 0.0]), z_next: z_boot.clone(), terminated: t1(&[0.0, 0.0]), ..batch() };
        let next: Vec<f64> = ddpg
            .bellman_target(&one, psi)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|&y| y as f64 / 0.9)
            .collect();
        let n_step = agent::ddpg::NStep {
            ret: t1(&[0.7, -0.2]),
            z_boot: z_boot.clone(),
            discount: t1(&[0.81, 0.729]),
            terminated: t1(&[0.0, 1.0]),
            r_last: t1(&[0.3, -0.4]),
        };
        let b = Batch { n_step: Some(n_step), ..batch() };
        let y = ddpg.bellman_target(&b, psi).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        close(y[0] as f64, 0.7 + 0.81 * next[0], 1e-6);
        close(y[1] as f64, -0.2, 1e-7);
        assert!(next[0].abs() > 1e-3, "{critic:?}: a bootstrap that matters");
        // The prediction is the one-step batch's: only the target changed.
        let loss = scalar(ddpg.critic_loss(&b, psi).unwrap());
        let pred = match critic {
            CriticKind::Q => ddpg.q(&b.z, &b.a, None).unwrap(),
            CriticKind::V => ddpg.v(&b.z_next).unwrap(),
        };
        let p = pred.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let want = ((p[0] - y[0]).powi(2) + (p[1] - y[1]).powi(2)) as f64 / 2.0;
        close(loss, want, 1e-6);
    }
}
