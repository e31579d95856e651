//! Exploration (paper Sec. III-D): noise baselines and latent trajectory optimisation.

pub mod ascent;
pub mod noise;
pub mod objective;
mod qp;
pub mod scp;
mod scp_model;
pub mod trajopt;

pub use noise::{Gaussian, Noise, OrnsteinUhlenbeck, OU_DT};
pub use objective::{Objective, Problem, Weights};
pub use trajopt::{
    build, ExploreConfig, ExploreKind, Explorer, Nets, NoiseExplorer, Proposal, StepContext, TrajOpt, TrajOptConfig,
};
pub mod fast;
pub mod filter;
