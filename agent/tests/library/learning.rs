//! The learning parts learn: the TCN orders frames in time, Ψ fits a known linear system, DDPG
//! with either critic drives a point mass to its goal, and checkpoints reproduce actions exactly.

use agent::checkpoint::{self, CheckpointError, Meta};
use agent::ddpg::{CriticKind, Ddpg, DdpgConfig};
use agent::dynamics::{Dynamics, DynamicsConfig};
use agent::embedding::{preprocess, EmbeddingConfig, Tcn};
use agent::env::{decode, EnvSpec};
use agent::explore::{Gaussian, Noise};
use agent::nn::rng;
use agent::replay::{Replay, Transition};
use candle_core::{Device, Tensor};
use rand::Rng;

const CPU: Device = Device::Cpu;

/// 16×16 frames of a 4×4 bright square sliding right one pixel per step, one row per sequence.
fn square_sequences() -> Vec<Vec<Vec<u8>>> {
    (0..6)
        .map(|s| {
            (0..13)
                .map(|x0| {
                    let mut f = vec![20u8; 16 * 16 * 3];
                    for y in 2 * s..2 * s + 4 {
                        for x in x0..x0 + 4 {
                            for c in 0..3 {
                                f[(y * 16 + x) * 3 + c] = 230;
                            }
                        }
                    }
                    f
                })
                .collect()
        })
        .collect()
}

fn adjacent_to_random_ratio(tcn: &Tcn, seqs: &[Vec<Vec<u8>>]) -> f64 {
    let all: Vec<&[u8]> = seqs.iter().flatten().map(Vec::as_slice).collect();
    let z = tcn.embed(&all).unwrap();
    let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt() as f64;
    let n = seqs[0].len();
    let (mut near, mut far) = (0.0, 0.0);
    for (i, zi) in z.iter().enumerate() {
        if i % n + 1 < n {
            near += dist(zi, &z[i + 1]);
            far += dist(zi, &z[(i * 37 + 11) % z.len()]);
        }
    }
    near / far
}

#[test]
fn the_tcn_places_temporally_adjacent_frames_closer_than_random_ones() {
    let seqs = square_sequences();
    let cfg = EmbeddingConfig { image: [16, 16], channels: 8, latent: 20, ..EmbeddingConfig::default() };
    let mut tcn = Tcn::new(cfg, 3, &CPU).unwrap();
    let before = adjacent_to_random_ratio(&tcn, &seqs);
    let mut r = rng(5);
    for _ in 0..300 {
        let (mut it, mut it1, mut ir) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..16 {
            let s = r.random_range(0..seqs.len());
            let t = r.random_range(0..seqs[s].len() - 1);
            it.push(seqs[s][t].as_slice());
            it1.push(seqs[s][t + 1].as_slice());
            ir.push(seqs[r.random_range(0..seqs.len())][r.random_range(0..13)].as_slice());
        }
        let x = |f: &[&[u8]]| preprocess(f, 16, 16, &CPU).unwrap();
        tcn.update(&x(&it), &x(&it1), &x(&ir)).unwrap();
    }
    let after = adjacent_to_random_ratio(&tcn, &seqs);
    eprintln!("TCN adjacent/random distance ratio: {before:.3} untrained, {after:.3} after 300 updates");
    assert!(after < 0.4 && after < before, "adjacent/random distance ratio {before:.3} → {after:.3}");
}

#[test]
fn psi_fits_a_known_linear_latent_system() {
    // z' = A z + B a: a damped rotation in two planes, and an action map.
    let a_mat = [[0.8, -0.3, 0.0, 0.0], [0.3, 0.8, 0.0, 0.0], [0.0, 0.0, 0.9, 0.1], [0.0, 0.0, -0.1, 0.9]];
    let b_mat = [[0.2, 0.0], [0.0, 0.2], [0.1, 0.1], [-0.1, 0.1]];
    let cfg = DynamicsConfig { hidden: vec![64, 64], ..DynamicsConfig::paper(4, 1, 2) };
    let mut psi = Dynamics::new(cfg, 1, &CPU).unwrap();
    let mut r = rng(2);
    let sample = |r: &mut rand_chacha::ChaCha8Rng, n: usize| {
        let (mut z, mut a, mut zn) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..n {
            let zi: Vec<f32> = (0..4).map(|_| r.random_range(-1.0..1.0)).collect();
            let ai: Vec<f32> = (0..2).map(|_| r.random_range(-1.0..1.0)).collect();
            for k in 0..4 {
                zn.push(
                    (0..4).map(|j| a_mat[k][j] * zi[j]).sum::<f32>() + (0..2).map(|j| b_mat[k][j] * ai[j]).sum::<f32>(),
                );
            }
            z.extend(zi);
            a.extend(ai);
        }
        let t = |v: Vec<f32>, w: usize| Tensor::from_vec(v, (n, w), &CPU).unwrap();
        (t(z, 4), t(a, 2), t(zn, 4))
    };
    for _ in 0..2000 {
        let (z, a, zn) = sample(&mut r, 64);
        psi.update(&z, &a, &zn).unwrap();
    }
    let (z, a, zn) = sample(&mut r, 500);
    let err = psi.loss(&z, &a, &zn).unwrap().to_scalar::<f32>().unwrap();
    let scale = zn.sqr().unwrap().sum(1).unwrap().sqrt().unwrap().mean_all().unwrap().to_scalar::<f32>().unwrap();
    eprintln!("Ψ on a linear system: mean error {err:.4}, mean ‖z′‖ {scale:.4}");
    assert!(err / scale < 0.05, "mean error {err} against mean ‖z′‖ {scale}");
    // With a stack of 3 the state rotates and the prediction lands last (Eq. 4).
    let stacked = Dynamics::new(DynamicsConfig::paper(4, 3, 2), 0, &CPU).unwrap();
    let z3 = Tensor::arange(0f32, 12.0, &CPU).unwrap().reshape((1, 12)).unwrap();
    let a1 = Tensor::zeros((1, 2), candle_core::DType::F32, &CPU).unwrap();
    let next = stacked.next_state(&z3, &a1).unwrap().to_vec2::<f32>().unwrap()[0].clone();
    let newest = stacked.predict_latent(&z3, &a1).unwrap().to_vec2::<f32>().unwrap()[0].clone();
    assert_eq!(next[..8], [4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0]);
    assert_eq!(next[8..], newest[..]);
}

/// A point mass in the plane: `p′ = clip(p + 0.2 a, −1.5, 1.5)`, reward `−‖p′ − g‖` (a function
/// of the reached state only), 15 steps from a uniform start in [−1, 1]².
struct PointMass {
    p: [f32; 2],
}

const GOAL: [f32; 2] = [0.5, -0.3];

impl PointMass {
    fn reset(r: &mut impl Rng) -> Self {
        Self { p: [r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)] }
    }
    fn step(&mut self, a: &[f32]) -> f32 {
        for (p, a) in self.p.iter_mut().zip(a) {
            *p = (*p + 0.2 * a.clamp(-1.0, 1.0)).clamp(-1.5, 1.5);
        }
        -((self.p[0] - GOAL[0]).powi(2) + (self.p[1] - GOAL[1]).powi(2)).sqrt()
    }
}

fn act(ddpg: &Ddpg, p: [f32; 2]) -> Vec<f32> {
    ddpg.act(&Tensor::from_vec(p.to_vec(), (1, 2), &CPU).unwrap()).unwrap().to_vec2::<f32>().unwrap()[0].clone()
}

fn evaluate(ddpg: &Ddpg, episodes: usize) -> f32 {
    let mut r = rng(999);
    let mut total = 0.0;
    for _ in 0..episodes {
        let mut env = PointMass::reset(&mut r);
        for _ in 0..15 {
            total += env.step(&act(ddpg, env.p));
        }
    }
    total / episodes as f32
}

/// Trains DDPG on the point mass for `episodes` episodes of 15 steps with 100 updates each.
fn train_point_mass(critic: CriticKind, episodes: usize) -> (f32, f32) {
    let cfg = DdpgConfig {
        hidden: vec![64, 64],
        gamma: 0.9,
        tau: 0.01,
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        ..DdpgConfig::paper(2, 2, critic)
    };
    let mut ddpg = Ddpg::new(cfg, 11, &CPU).unwrap();
    let mut psi =
        Dynamics::new(DynamicsConfig { hidden: vec![64, 64], ..DynamicsConfig::paper(2, 1, 2) }, 12, &CPU).unwrap();
    let mut replay = Replay::new(20_000, 2, 2, 13);
    let mut noise = Gaussian::new(2, 0.3, 14);
    let mut r = rng(15);
    let untrained = evaluate(&ddpg, 20);
    for _ in 0..episodes {
        let mut env = PointMass::reset(&mut r);
        for t in 0..15 {
            let z = env.p.to_vec();
            let a = noise.perturb(&act(&ddpg, env.p));
            let reward = env.step(&a);
            replay.push(&Transition { z, a, r: reward, z_next: env.p.to_vec(), terminated: false, truncated: t == 14 });
        }
        for _ in 0..100 {
            let b = replay.sample(64, &CPU).unwrap();
            let psi_arg = match critic {
                CriticKind::Q => None,
                CriticKind::V => {
                    psi.update(&b.z, &b.a, &b.z_next).unwrap();
                    Some(&psi)
                }
            };
            ddpg.update_critic(&b, psi_arg).unwrap();
            ddpg.update_actor(&b.z, psi_arg).unwrap();
            ddpg.update_targets().unwrap();
        }
    }
    let trained = evaluate(&ddpg, 20);
    eprintln!("point mass, {critic:?} critic: return {untrained:.2} untrained → {trained:.2}");
    (untrained, trained)
}

// A policy that heads straight for the goal at full speed scores about −2.5 here; standing still
// about −13, and the untrained actor (≈ 0 output) the same.
#[test]
fn ddpg_with_a_q_critic_drives_the_point_mass_to_its_goal() {
    let (before, after) = train_point_mass(CriticKind::Q, 40);
    assert!(before < -9.0, "untrained return {before}");
    assert!(after > -4.0, "return {before:.2} → {after:.2} after 4000 updates");
}

#[test]
fn ddpg_with_a_v_critic_drives_the_point_mass_to_its_goal() {
    let (before, after) = train_point_mass(CriticKind::V, 40);
    assert!(before < -9.0, "untrained return {before}");
    assert!(after > -4.0, "return {before:.2} → {after:.2} after 4000 updates");
}

fn spec() -> EnvSpec {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../schemas/golden/spec_dict_box_constraints.msgpack");
    decode(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn a_checkpoint_reproduces_actions_bit_for_bit_and_refuses_another_spec() {
    let cfg = DdpgConfig::paper(20, 6, CriticKind::V);
    let a = Ddpg::new(cfg.clone(), 1, &CPU).unwrap();
    let psi_a = Dynamics::new(DynamicsConfig::paper(20, 1, 6), 2, &CPU).unwrap();
    let dir = std::env::temp_dir().join(format!("ckpt-{}", agent::env::random_hex(8)));
    let spec = spec();
    let mut nets: Vec<(&str, &agent::nn::Params)> = a.networks().to_vec();
    nets.push(("psi.", psi_a.params()));
    let meta = Meta { format: 1, spec_sha256: spec.hash(), config: serde_json::to_value(&cfg).unwrap() };
    checkpoint::save(&dir, &nets, &meta).unwrap();

    let b = Ddpg::new(cfg.clone(), 77, &CPU).unwrap();
    let psi_b = Dynamics::new(DynamicsConfig::paper(20, 1, 6), 78, &CPU).unwrap();
    let z = Tensor::from_vec((0..200).map(|i| (i as f32 * 0.37).sin()).collect::<Vec<_>>(), (10, 20), &CPU).unwrap();
    let out = |d: &Ddpg, p: &Dynamics| {
        let act = d.act(&z).unwrap();
        (act.to_vec2::<f32>().unwrap(), d.q(&z, &act, Some(p)).unwrap().to_vec2::<f32>().unwrap())
    };
    assert_ne!(out(&a, &psi_a), out(&b, &psi_b));
    let mut nets_b: Vec<(&str, &agent::nn::Params)> = b.networks().to_vec();
    nets_b.push(("psi.", psi_b.params()));
    assert_eq!(checkpoint::load(&dir, &nets_b, &spec.hash()).unwrap(), meta);
    assert_eq!(out(&a, &psi_a), out(&b, &psi_b), "bit for bit");

    let mut other = spec.clone();
    other.action_space = spec.observation_space.get("vec").unwrap().clone();
    match checkpoint::load(&dir, &nets_b, &other.hash()) {
        Err(e @ CheckpointError::SpecMismatch { .. }) => assert!(e.to_string().contains("train a new agent")),
        other => panic!("expected a spec mismatch, got {other:?}"),
    }
    let small = Ddpg::new(DdpgConfig::paper(10, 6, CriticKind::V), 1, &CPU).unwrap();
    assert!(matches!(checkpoint::load(&dir, &small.networks(), &spec.hash()), Err(CheckpointError::Shape { .. })));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_spec_hash_ignores_the_boot_id_only() {
    let a = spec();
    let mut b = a.clone();
    b.boot = "another boot".into();
    assert_eq!(a.hash(), b.hash());
    assert_eq!(a.hash().len(), 64);
    b.timeouts.step_s += 1.0;
    assert_ne!(a.hash(), b.hash());
}
