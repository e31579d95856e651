//! The agent: DDPG from pixels with latent trajectory-optimised exploration (Luck et al.,
//! "Improved Exploration through Latent Trajectory Optimization in DDPG"), over any env served
//! by `envserver` on Zenoh.
//!
//! One module per idea of the paper: [`embedding`] (E, D; Eqs. 1–2), [`dynamics`] (Ψ;
//! Eqs. 3–5), [`ddpg`] (π, Q or V; Eqs. 6–10), [`explore`] (noise and trajectory optimisation;
//! Eqs. 11–12), [`safety`] (the filter that keeps executed actions inside the boxes), [`replay`];
//! [`train`] is Algorithm 1 and [`experiment`] runs methods × seeds.
//! [`env`] is the protocol client every other part acts through.
#![warn(missing_docs)]

pub mod action;
pub mod bench;
pub mod checkpoint;
pub mod ddpg;
pub mod demos;
pub mod dynamics;
pub mod embedding;
pub mod env;
pub mod experiment;
pub mod explore;
pub mod kinematics;
pub mod nn;
pub mod optim;
pub mod pretrain;
pub mod progress;
mod qp;
mod qp_banded;
pub mod replay;
pub mod report;
pub mod safety;
pub mod tfevents;
pub mod train;
