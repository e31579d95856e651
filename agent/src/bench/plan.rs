//! `agent bench plan`: one planning call (Algorithm 1's initial plan + up to 20 iterations) at
//! the paper's network sizes for several horizons, unconstrained (L-BFGS) and constrained (SCP,
//! with and without the curvature model), from eight contexts (or `--contexts`),
//! beside `torch.optim.LBFGS` over the same weights (`scripts/bench_plan_torch.py`, run in the
//! same process tree).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use super::BenchError;

use candle_core::{Device, Result};

use crate::ddpg::{CriticKind, Ddpg, DdpgConfig};
use crate::dynamics::{Dynamics, DynamicsConfig};
use crate::env::EnvSpec;
use crate::explore::scp::QpSolver;
use crate::explore::{Nets, StepContext, TrajOpt, TrajOptConfig};

/// The paper's mean start pose of the Baxter task, where constrained planning is timed.
pub const MEAN_POSE: [f64; 6] = [0.48, -1.23, -0.15, 1.42, 0.025, 1.35];

/// One horizon's timings (ms per planning call) and objective values, means over the contexts.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct PlanRow {
    /// Horizon H.
    pub horizon: usize,
    /// candle autograd (the reference) + projected L-BFGS.
    pub candle_ms: f64,
    /// The fast path + projected L-BFGS.
    pub unconstrained_ms: f64,
    /// The fast path + SCP with the curvature model (the default), with the env's boxes when a
    /// spec was given.
    pub constrained_ms: f64,
    /// Solves per constrained call.
    pub lp_per_call: f64,
    /// The fast path + SCP of a linear model (every iteration an LP, always all 20).
    pub linear_ms: f64,
    /// Objective values reached: unconstrained, constrained, constrained with the linear model.
    pub values: [f64; 3],
    /// Contexts whose constrained plan leaves the boxes somewhere (both models together).
    pub outside: usize,
    /// PyTorch L-BFGS, 20 iterations.
    pub torch_ms: Option<f64>,
}

/// The networks the benchmark plans with (Baxter's sizes: one 20-d latent, 6 actions, Q critic).
pub fn networks() -> Result<(Ddpg, Dynamics)> {
    let ddpg = Ddpg::new(DdpgConfig { final_bound: 0.3, ..DdpgConfig::paper(20, 6, CriticKind::Q) }, 5, &Device::Cpu)?;
    let psi = Dynamics::new(DynamicsConfig::paper(20, 1, 6), 6, &Device::Cpu)?;
    Ok((ddpg, psi))
}

/// The contexts planned from: the paper's mean start pose and `count − 1` poses around it (each
/// joint moved up to ±0.15 rad), each with its own latent. Seeded, so every run plans the same,
/// and the first eight are the same for every count.
fn contexts(count: usize) -> Vec<(Vec<f32>, Vec<f64>)> {
    use rand::Rng;
    let mut r = crate::nn::rng(11);
    (0..count)
        .map(|k| {
            let z: Vec<f32> = (0..20).map(|i| -0.5 + i as f32 / 19.0 + r.random_range(-0.3..0.3)).collect();
            let q = MEAN_POSE.iter().map(|&q| if k == 0 { q } else { q + r.random_range(-0.15..0.15) }).collect();
            (z, q)
        })
        .collect()
}

/// Mean ms per call over `calls` calls from each context, mean final objective, and how many
/// contexts' plans have a point outside the boxes.
fn time_calls(explorer: &mut TrajOpt, nets: Nets, calls: usize, contexts: usize) -> Result<(f64, f64, usize)> {
    let contexts = self::contexts(contexts);
    let (mut ms, mut value, mut outside) = (0.0, 0.0, 0);
    for (z, q) in &contexts {
        let ctx = StepContext { z, joints: Some(q) };
        let out = explorer.plan(nets, &ctx)?;
        value += out.value / contexts.len() as f64;
        let limits = explorer.limits(Some(q));
        outside += usize::from(limits.violation(&out.plan) > 0.0);
        let t0 = Instant::now();
        for _ in 0..calls {
            explorer.plan(nets, &ctx)?;
        }
        ms += t0.elapsed().as_secs_f64() * 1e3 / (calls * contexts.len()) as f64;
    }
    Ok((ms, value, outside))
}

/// Times the candle planners over `contexts` contexts (8 in the tables of BENCHMARKS.md);
/// `spec` supplies the constraints (else the action box only), `qp` the constrained planner's
/// QP solver.
pub fn candle_rows(
    spec: &EnvSpec,
    horizons: &[usize],
    (calls, contexts): (usize, usize),
    qp: QpSolver,
) -> std::result::Result<Vec<PlanRow>, BenchError> {
    let (ddpg, psi) = networks()?;
    let nets = Nets { ddpg: &ddpg, psi: &psi };
    let mut rows = Vec::new();
    for &h in horizons {
        let mut reference = TrajOpt::new(spec, TrajOptConfig { fast: false, ..TrajOptConfig::paper(h, false) })?;
        let mut free = TrajOpt::new(spec, TrajOptConfig::paper(h, false))?;
        let mut boxed_cfg = TrajOptConfig::paper(h, true);
        boxed_cfg.scp.solver = qp;
        let mut lp_cfg = boxed_cfg.clone();
        let mut boxed = TrajOpt::new(spec, boxed_cfg)?;
        lp_cfg.scp.curvature = false;
        let mut linear = TrajOpt::new(spec, lp_cfg)?;
        let (candle_ms, _, _) = time_calls(&mut reference, nets, calls, contexts)?;
        let (unconstrained_ms, free_value, _) = time_calls(&mut free, nets, calls, contexts)?;
        let (constrained_ms, boxed_value, boxed_out) = time_calls(&mut boxed, nets, calls, contexts)?;
        let lp_per_call = boxed.last_solves() as f64;
        let (linear_ms, linear_value, linear_out) = time_calls(&mut linear, nets, calls, contexts)?;
        rows.push(PlanRow {
            horizon: h,
            candle_ms,
            unconstrained_ms,
            constrained_ms,
            lp_per_call,
            linear_ms,
            values: [free_value, boxed_value, linear_value],
            outside: boxed_out + linear_out,
            torch_ms: None,
        });
    }
    Ok(rows)
}

/// Runs the PyTorch L-BFGS twin on the same weights; ms per call by horizon.
pub fn torch_ms(
    python: &str,
    script: &Path,
    horizons: &[usize],
    calls: usize,
    dir: &Path,
) -> std::result::Result<BTreeMap<usize, f64>, BenchError> {
    let (ddpg, psi) = networks()?;
    let mut tensors = ddpg.actor.params.tensors("actor.");
    tensors.extend(ddpg.critic.params.tensors("critic."));
    tensors.extend(psi.params().tensors("psi."));
    std::fs::create_dir_all(dir).map_err(|source| BenchError::Io { path: dir.to_path_buf(), source })?;
    let weights = dir.join("plan-bench.safetensors");
    candle_core::safetensors::save(&tensors, &weights)?;
    let list: Vec<String> = horizons.iter().map(usize::to_string).collect();
    let args = [
        "--weights".to_owned(),
        weights.to_str().unwrap_or_default().to_owned(),
        "--horizons".to_owned(),
        list.join(","),
        "--calls".to_owned(),
        calls.to_string(),
    ];
    let stdout = super::run_torch(python, script, &args, 1)?;
    let map: BTreeMap<String, f64> =
        serde_json::from_slice(&stdout).map_err(|e| BenchError::Baseline(format!("bad torch output: {e}")))?;
    Ok(map.into_iter().filter_map(|(k, v)| k.parse().ok().map(|h| (h, v))).collect())
}

/// A spec with a `[-1, 1]^n` action box and no constraints, for timing without an env.
pub fn box_only_spec(n: usize) -> EnvSpec {
    use crate::env::{NdArray, Space, Timeouts};
    let bound = |v: f32| NdArray::from_f32(&[n], &vec![v; n]);
    let space = Space::Box { dtype: crate::env::DType::F32, shape: vec![n as u64], low: bound(-1.0), high: bound(1.0) };
    EnvSpec {
        v: 1,
        boot: String::new(),
        name: "bench".into(),
        observation_space: space.clone(),
        action_space: space,
        reward_range: [f64::NEG_INFINITY, f64::INFINITY],
        max_episode_steps: None,
        render_fps: None,
        clip_actions: false,
        timeouts: Timeouts { reset_s: 1.0, step_s: 1.0 },
        metadata: Default::default(),
        constraints: Vec::new(),
    }
}

/// The table `agent bench plan` prints.
pub fn table(rows: &[PlanRow]) -> String {
    let mut out = format!(
        "{:>3} {:>13} {:>13} {:>11} {:>10} {:>6} {:>10} {:>9} {:>10} {:>22} {:>7}\n",
        "H",
        "pytorch",
        "candle",
        "fast",
        "SCP",
        "solves",
        "SCP LP",
        "SCP/fast",
        "torch/fast",
        "value free/SCP/SCP LP",
        "outside"
    );
    for r in rows {
        let torch = r.torch_ms.map_or("-".to_owned(), |t| format!("{t:.2} ms"));
        let ratio = r.torch_ms.map_or("-".to_owned(), |t| format!("{:.1}", t / r.unconstrained_ms));
        let [vf, vc, vl] = r.values;
        out += &format!(
            "{:>3} {:>13} {:>10.2} ms {:>8.2} ms {:>7.2} ms {:>6.1} {:>7.2} ms {:>9.2} {:>10} {:>22} {:>7}\n",
            r.horizon,
            torch,
            r.candle_ms,
            r.unconstrained_ms,
            r.constrained_ms,
            r.lp_per_call,
            r.linear_ms,
            r.constrained_ms / r.unconstrained_ms,
            ratio,
            format!("{vf:.4}/{vc:.4}/{vl:.4}"),
            r.outside
        );
    }
    out
}
