//! What the numerics tests share: small networks filled as the numpy references fill them
//! (`agent/tests/library/numerics.rs` gives the references), tensors from rows, and tolerances.
#![allow(dead_code)] // each module uses some of these

use std::collections::HashMap;

use agent::ddpg::{Batch, CriticKind, Ddpg, DdpgConfig};
use agent::dynamics::{Dynamics, DynamicsConfig};
use agent::nn::Params;
use candle_core::{Device, Tensor};

pub const CPU: Device = Device::Cpu;

pub fn fill(params: &Params, phase: f64, offset: f64) {
    let tensors: HashMap<String, Tensor> = params
        .names()
        .enumerate()
        .map(|(p, name)| {
            let dims = params.get(name).unwrap().dims().to_vec();
            let n: usize = dims.iter().product();
            let v: Vec<f32> =
                (0..n).map(|j| (0.5 * (1.7 * j as f64 + 0.3 * p as f64 + phase).sin() + offset) as f32).collect();
            (name.to_owned(), Tensor::from_vec(v, dims, &CPU).unwrap())
        })
        .collect();
    params.load_from(&tensors, "").unwrap();
}

pub fn t2(rows: &[[f32; 2]]) -> Tensor {
    Tensor::from_vec(rows.concat(), (rows.len(), 2), &CPU).unwrap()
}

pub fn t1(rows: &[f32]) -> Tensor {
    Tensor::from_vec(rows.to_vec(), (rows.len(), 1), &CPU).unwrap()
}

pub fn batch() -> Batch {
    Batch {
        z: t2(&[[0.3, -0.2], [0.1, 0.4]]),
        a: t1(&[0.5, -0.7]),
        r: t1(&[1.0, -0.5]),
        z_next: t2(&[[0.2, 0.1], [-0.3, 0.6]]),
        terminated: t1(&[0.0, 1.0]),
        n_step: None,
    }
}

pub fn small(critic: CriticKind) -> (Ddpg, Dynamics) {
    small_with(critic, false)
}

pub fn small_with(critic: CriticKind, anchor_v: bool) -> (Ddpg, Dynamics) {
    small_of(DdpgConfig { anchor_v, ..DdpgConfig::paper(2, 1, critic) })
}

/// The small nets with `cfg`'s options, the sizes and γ 0.9 of [`small`], filled as it fills them.
pub fn small_of(cfg: DdpgConfig) -> (Ddpg, Dynamics) {
    let cfg = DdpgConfig { hidden: vec![3, 2], gamma: 0.9, ..cfg };
    let ddpg = Ddpg::new(cfg, 0, &CPU).unwrap();
    let psi = Dynamics::new(DynamicsConfig { hidden: vec![3], ..DynamicsConfig::paper(2, 1, 1) }, 0, &CPU).unwrap();
    for (phase, params) in [
        (0.0, &ddpg.actor.params),
        (1.0, &ddpg.actor_target.params),
        (2.0, &ddpg.critic.params),
        (3.0, &ddpg.critic_target.params),
        (4.0, &ddpg.reward.params),
        (5.0, psi.params()),
    ] {
        fill(params, phase, 0.0);
    }
    (ddpg, psi)
}

pub fn scalar(t: Tensor) -> f64 {
    t.to_scalar::<f32>().unwrap() as f64
}

pub fn close(got: f64, want: f64, tol: f64) {
    assert!((got - want).abs() <= tol * want.abs().max(1.0), "got {got}, want {want}");
}
