//! Exploration (paper Sec. III-D): what an explorer is, which ones there are, and how the run
//! builds one. Noise baselines live in [`noise`], latent trajectory optimisation in [`trajopt`]
//! with its planners ([`ascent`]: L-BFGS, [`scp`]: constrained) and its objective
//! ([`objective`], Eqs. 11–12; [`fast`]: the same numbers without autograd). Keeping actions
//! safe at execution time is not exploration: that is [`crate::safety`].

use std::time::Duration;

use candle_core::{Result, Tensor};

use crate::ddpg::Ddpg;
use crate::dynamics::Dynamics;
use crate::env::EnvSpec;

pub mod ascent;
pub mod fast;
pub mod noise;
pub mod objective;
pub mod scp;
mod scp_model;
pub mod trajopt;

pub use noise::{Gaussian, Noise, NoiseExplorer, OrnsteinUhlenbeck, OU_DT};
pub use objective::{Objective, Problem, Weights};
pub use trajopt::{TrajOpt, TrajOptConfig, TrajOptError};

/// The learned networks an explorer may use.
#[derive(Clone, Copy)]
pub struct Nets<'a> {
    /// Actor and critic.
    pub ddpg: &'a Ddpg,
    /// Ψ.
    pub psi: &'a Dynamics,
}

/// What the explorer sees at a step.
pub struct StepContext<'a> {
    /// The latent state.
    pub z: &'a [f32],
    /// The joints now, for envs with a joint box (env units).
    pub joints: Option<&'a [f64]>,
}

/// What an explorer proposes.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    /// The action to execute (before the safety filter), normalised units.
    pub action: Vec<f32>,
    /// π(z), for the ‖a_plan − π(z)‖ diagnostic.
    pub policy: Vec<f32>,
    /// Objective before and after planning, when the explorer plans.
    pub gain: Option<(f64, f64)>,
    /// Time spent planning.
    pub planning: Duration,
    /// Whether the plan the planner started from (π unrolled through Ψ) left the constraint
    /// boxes, so that planning had to correct it and not only explore; `None` for explorers
    /// that do not check constraints.
    pub start_outside: Option<bool>,
    /// Where the start plan left the boxes, how far repairing it moved its first action: the
    /// part of ‖a_plan − π(z)‖ that correcting π made before planning; `None` elsewhere.
    pub start_shift: Option<f64>,
}

/// An exploration strategy.
pub trait Explorer {
    /// A short name for logs (`ou`, `trajopt-constrained`, …).
    fn name(&self) -> &str;
    /// Starts an episode.
    fn reset(&mut self);
    /// The action to try at this step.
    fn propose(&mut self, nets: Nets, ctx: &StepContext) -> Result<Proposal>;
    /// What must survive a checkpoint between episodes (RNG states); `null` when nothing.
    fn state(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
    /// Restores an [`Explorer::state`].
    fn restore(&mut self, _state: &serde_json::Value) -> std::result::Result<(), String> {
        Ok(())
    }
}

/// The Euclidean distance of two actions (the CSV's plan deviations and shifts).
pub(crate) fn action_distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>().sqrt()
}

fn policy(nets: Nets, z: &[f32]) -> Result<Vec<f32>> {
    let t = Tensor::from_slice(z, (1, z.len()), nets.psi.params().device())?;
    nets.ddpg.act(&t)?.flatten_all()?.to_vec1()
}

/// Which explorer to build (the CLI's `--explore`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ExploreKind {
    /// Ornstein-Uhlenbeck noise (paper σ 0.5, θ 0.15).
    Ou,
    /// Gaussian noise.
    Gaussian,
    /// Latent trajectory optimisation.
    Trajopt,
}

/// Everything that picks and sets up an explorer.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExploreConfig {
    /// Which explorer.
    pub kind: ExploreKind,
    /// OU σ or Gaussian σ (normalised units).
    pub sigma: f64,
    /// OU θ.
    pub theta: f64,
    /// OU time step dt (the paper gives none; docs/DESIGN.md §7.8).
    #[serde(default = "one")]
    pub dt: f64,
    /// Trajectory optimisation settings (`constrained` chooses SCP or L-BFGS).
    pub trajopt: TrajOptConfig,
}

impl ExploreConfig {
    /// The paper's settings for `kind`, with our OU dt ([`OU_DT`]; the paper gives none).
    pub fn paper(kind: ExploreKind, horizon: usize, constrained: bool) -> Self {
        Self { kind, sigma: 0.5, theta: 0.15, dt: OU_DT, trajopt: TrajOptConfig::paper(horizon, constrained) }
    }
}

/// A stored config without `dt` predates it and ran with dt 1.
fn one() -> f64 {
    1.0
}

/// Why an explorer could not be built for an env.
#[derive(Debug, thiserror::Error)]
pub enum ExploreError {
    /// Every explorer acts in a box.
    #[error("exploration needs a box action space; this env's is {0}")]
    NotBox(String),
    /// The trajectory optimiser does not fit the env.
    #[error(transparent)]
    TrajOpt(#[from] TrajOptError),
}

/// Builds the configured explorer for an env.
pub fn build(spec: &EnvSpec, cfg: &ExploreConfig, seed: u64) -> std::result::Result<Box<dyn Explorer>, ExploreError> {
    let dim = spec
        .action_space
        .box_shape()
        .map(|s| s.iter().product())
        .ok_or_else(|| ExploreError::NotBox(format!("{:?}", spec.action_space)))?;
    Ok(match cfg.kind {
        ExploreKind::Ou => {
            Box::new(NoiseExplorer::new("ou", noise::OrnsteinUhlenbeck::new(dim, cfg.theta, cfg.sigma, cfg.dt, seed)))
        }
        ExploreKind::Gaussian => Box::new(NoiseExplorer::new("gaussian", noise::Gaussian::new(dim, cfg.sigma, seed))),
        ExploreKind::Trajopt => Box::new(TrajOpt::new(spec, cfg.trajopt.clone())?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Space;

    #[test]
    fn build_names_each_explorer_and_refuses_a_non_box_action_space() {
        let spec = crate::bench::plan::box_only_spec(2);
        for (kind, name) in
            [(ExploreKind::Ou, "ou"), (ExploreKind::Gaussian, "gaussian"), (ExploreKind::Trajopt, "trajopt")]
        {
            let e = build(&spec, &ExploreConfig::paper(kind, 3, false), 0).expect("a box spec builds");
            assert_eq!(e.name(), name);
        }
        let discrete = EnvSpec { action_space: Space::Discrete { n: 3, start: 0 }, ..spec };
        let err = build(&discrete, &ExploreConfig::paper(ExploreKind::Ou, 3, false), 0).err().expect("refused");
        assert!(matches!(err, ExploreError::NotBox(_)), "{err}");
        assert!(err.to_string().contains("box action space"), "{err}");
    }
}
