//! `agent bench learn`: one training iteration (Ψ + critic + actor updates and the target update,
//! batch 64, the paper's sizes) and one TCN update, timed in candle beside the identical loop in
//! PyTorch (CPU) run by `scripts/bench_learn_torch.py` in the same run.

use std::time::{Duration, Instant};

use candle_core::{Device, Result, Tensor};
use serde::{Deserialize, Serialize};

use crate::ddpg::{CriticKind, Ddpg, DdpgConfig};
use crate::dynamics::{Dynamics, DynamicsConfig};
use crate::embedding::{EmbeddingConfig, Tcn};
use crate::nn::rng;
use crate::replay::{Replay, Transition};

/// Sizes of the benchmark (defaults: cheetah's, three stacked 20-d latents and 6 actions).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LearnBenchConfig {
    /// State size (stack × latent).
    pub state: usize,
    /// Latent size.
    pub latent: usize,
    /// Action size.
    pub action: usize,
    /// Batch of DDPG and Ψ updates.
    pub batch: usize,
    /// Triples per TCN update.
    pub tcn_batch: usize,
    /// Timed iterations.
    pub iters: usize,
    /// Timed TCN updates.
    pub tcn_iters: usize,
}

impl Default for LearnBenchConfig {
    fn default() -> Self {
        Self { state: 60, latent: 20, action: 6, batch: 64, tcn_batch: 16, iters: 300, tcn_iters: 20 }
    }
}

/// Updates per second of each loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Rates {
    /// DDPG iterations (Ψ, critic, actor, targets) per second with a Q critic.
    pub q_iter_per_s: f64,
    /// The same with a V critic (the actor's gradient goes through Ψ and V).
    pub v_iter_per_s: f64,
    /// TCN updates per second.
    pub tcn_per_s: f64,
}

fn per_second(n: usize, d: Duration) -> f64 {
    n as f64 / d.as_secs_f64()
}

/// Times the candle loops.
pub fn candle_rates(cfg: &LearnBenchConfig) -> Result<Rates> {
    let dev = Device::Cpu;
    let mut replay = Replay::new(10_000, cfg.state, cfg.action, 0);
    let mut r = rng(1);
    for _ in 0..10_000 {
        use rand::Rng;
        let v = |n: usize, r: &mut rand_chacha::ChaCha8Rng| (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect();
        replay.push(&Transition {
            z: v(cfg.state, &mut r),
            a: v(cfg.action, &mut r),
            r: r.random_range(-1.0..1.0),
            z_next: v(cfg.state, &mut r),
            terminated: r.random_bool(0.05),
            truncated: false,
        });
    }
    let stack = cfg.state / cfg.latent;
    let mut rates = Rates::default();
    for kind in [CriticKind::Q, CriticKind::V] {
        let mut ddpg = Ddpg::new(DdpgConfig::paper(cfg.state, cfg.action, kind), 2, &dev)?;
        let mut psi = Dynamics::new(DynamicsConfig::paper(cfg.latent, stack, cfg.action), 3, &dev)?;
        let mut iteration = |replay: &mut Replay| -> Result<()> {
            let b = replay.sample(cfg.batch, &dev)?;
            let newest = b.z_next.narrow(1, cfg.state - cfg.latent, cfg.latent)?;
            psi.update(&b.z, &b.a, &newest)?;
            let psi_arg = (kind == CriticKind::V).then_some(&psi);
            ddpg.update_critic(&b, psi_arg)?;
            ddpg.update_actor(&b.z, psi_arg)?;
            ddpg.update_targets()
        };
        for _ in 0..cfg.iters / 10 {
            iteration(&mut replay)?;
        }
        let t0 = Instant::now();
        for _ in 0..cfg.iters {
            iteration(&mut replay)?;
        }
        let rate = per_second(cfg.iters, t0.elapsed());
        match kind {
            CriticKind::Q => rates.q_iter_per_s = rate,
            CriticKind::V => rates.v_iter_per_s = rate,
        }
    }
    let mut tcn = Tcn::new(EmbeddingConfig::default(), 4, &dev)?;
    let img = || Tensor::rand(0f32, 1.0, (cfg.tcn_batch, 3, 64, 64), &dev);
    let (it, it1, ir) = (img()?, img()?, img()?);
    tcn.update(&it, &it1, &ir)?;
    let t0 = Instant::now();
    for _ in 0..cfg.tcn_iters {
        tcn.update(&it, &it1, &ir)?;
    }
    rates.tcn_per_s = per_second(cfg.tcn_iters, t0.elapsed());
    Ok(rates)
}

/// Runs the PyTorch twin of the loops (`scripts/bench_learn_torch.py`) with `python` and reads
/// its rates.
pub fn torch_rates(
    python: &str,
    script: &std::path::Path,
    cfg: &LearnBenchConfig,
    threads: usize,
) -> std::result::Result<Rates, super::BenchError> {
    let args = [
        "--config".to_owned(),
        serde_json::to_string(cfg).expect("config serialises"),
        "--threads".to_owned(),
        threads.to_string(),
    ];
    let stdout = super::run_torch(python, script, &args, threads)?;
    let line = String::from_utf8_lossy(&stdout);
    serde_json::from_str(line.trim())
        .map_err(|e| super::BenchError::Baseline(format!("bad output from the torch script: {e}: {line}")))
}

/// The table `agent bench learn` prints.
pub fn table(threads: usize, candle: &Rates, torch: Option<&Rates>) -> String {
    let mut out = format!(
        "{:<34} {:>12} {:>12} {:>8}\n",
        format!("updates/s ({threads} thread(s))"),
        "candle",
        "pytorch",
        "ratio"
    );
    let rows = [
        ("DDPG iteration, Q critic (Ψ+Q+π)", candle.q_iter_per_s, torch.map(|t| t.q_iter_per_s)),
        ("DDPG iteration, V critic (Ψ+V+π)", candle.v_iter_per_s, torch.map(|t| t.v_iter_per_s)),
        ("TCN update (16 triples, 64×64)", candle.tcn_per_s, torch.map(|t| t.tcn_per_s)),
    ];
    for (name, c, t) in rows {
        match t {
            Some(t) => out += &format!("{name:<34} {c:>12.1} {t:>12.1} {:>8.2}\n", c / t),
            None => out += &format!("{name:<34} {c:>12.1} {:>12} {:>8}\n", "-", "-"),
        }
    }
    out
}
