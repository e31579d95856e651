//! [`RunConfig`]: every setting of a training run in one typed struct. It is `agent train`'s
//! flags (beside the connection and the per-invocation ones: threads, `--resume`, `--config`,
//! `--reconnect`), the keys of a `--config` file and of an experiment's `[train]` and method
//! tables, and what a run's `run.json` stores. Defaults are docs/DESIGN.md §8.
//!
//! TOML keys are the long flag names, with `-` or `_` (`anchor-v = true`, `demo_successes = 5`);
//! a list is one comma-separated value (`actor-hidden = [400, 300]`) or, for flags that repeat,
//! one flag per item. [`RunConfig::from_table`] reads a table through the same flag parser, so a
//! key means in an experiment exactly what it means to `agent train`.
//!
//! Random numbers come from named streams ([`seed_for`]) of the run's seed. Runs before named
//! streams used `seed`, `seed + 10`, `seed + 20` and `seed + 30` for the networks, Ψ, the replay
//! sampler and the explorer, so every run's random numbers differ from a run of the same flags
//! before that change (episode reset seeds are unchanged).

use std::path::PathBuf;

use clap::{CommandFactory, FromArgMatches};

use crate::ddpg::CriticKind;
use crate::explore::scp::QpSolver;
use crate::explore::trajopt::{pi_before_the_flag, PlanStart};
use crate::explore::{ExploreKind, Objective};

/// Every setting of a training run (see the module's docs). A key missing from a stored
/// `run.json` (a setting added since the run began) reads as its default, except `ou_dt`, which
/// reads as 1.0, the value runs had before the flag and its 0.01 default, `plan_curvature`,
/// which reads as false (the planner runs had before it), `plan_qp`, which reads as
/// `clarabel`, `plan_trust`, which reads as 0.5, and `plan_start`, which reads as `pi`.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RunConfig {
    /// Exploration strategy.
    #[arg(long, value_enum, default_value = "ou")]
    pub explore: ExploreKind,
    /// Noise scale σ of OU or Gaussian exploration, in normalised action units (paper: 0.5, tuned on
    /// cheetah).
    #[arg(long, default_value_t = paper::explore().sigma)]
    pub sigma: f64,
    /// Mean reversion θ of OU exploration (paper: 0.15).
    #[arg(long, default_value_t = paper::explore().theta)]
    pub theta: f64,
    /// Time step dt of OU exploration: x ← x + θ(μ − x)dt + σ√dt ε. The paper gives none;
    /// baselines/SB3 use 0.01 (std ≈ 0.22 after 20 steps), rllab 1 (std → σ/√(θ(2 − θ)) ≈ 0.95,
    /// most actions saturated). 0.01 by default: on the Baxter twin the noise alone leaves the
    /// workspace in nearly every episode at dt 1 and in 42 % at 0.01 (results/baxter/ou-dt/).
    /// The process restarts at 0 every episode.
    #[arg(long, default_value_t = paper::explore().dt)]
    #[serde(default = "ou_dt_before_its_default_changed")]
    pub ou_dt: f64,
    /// Trajectory optimisation respects the env's joint and Cartesian boxes (SCP) or only the
    /// action box (the paper's L-BFGS).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub constrained: bool,
    /// Pass every executed action through the safety filter (envs with a joint box).
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub filter: bool,
    /// Critic: Q(z, a) or V(z) with the policy gradient through Ψ.
    #[arg(long, value_enum, default_value = "q")]
    pub critic: CriticKind,
    /// L2 weight decay of the critic (Lillicrap et al. used 1e-2; with Adam and small TD errors it
    /// shrinks the critic to a constant, so 0 by default).
    #[arg(long, default_value_t = paper::ddpg().critic_weight_decay)]
    pub critic_weight_decay: f64,
    /// V critic: also fit V(Ψ(z, a)) to the same target as V(z′), Ψ frozen (not in the paper;
    /// without it the bootstrap and the actor read V only where it is never trained, and on the
    /// Baxter twin V grew far beyond any return; see RESULTS.md).
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub anchor_v: bool,
    /// Weight λ of the actor's action penalty λ · mean(π(z)²), normalised units (not in the
    /// paper; DDPG + HER uses 1.0 on sparse-reward robot tasks): keeps π off the bounds.
    #[arg(long, default_value_t = 0.0)]
    pub action_l2: f64,
    /// Standardise the networks' state input, (z − μ) / σ per entry, with μ and σ of every state
    /// of the --demos recordings (not in the paper; HER's input normaliser, fixed). Needs --demos.
    /// Ψ, the replay buffer and the planner keep raw states.
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub obs_norm: bool,
    /// TD3's clipped double Q (Fujimoto et al. 2018): two critics, each trained towards the
    /// smaller of their targets (not in the paper; against a critic that overestimates).
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub twin_critic: bool,
    /// Update the actor and the target networks every N-th training iteration only (TD3: 2).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub policy_delay: u64,
    /// Clip the critic's target to LOW,HIGH, the range of possible returns (e.g. −1,20 on the
    /// Baxter twin: one −1 at an exit, at most 1 per step for 20 steps).
    #[arg(long, value_delimiter = ',', value_name = "LOW,HIGH", allow_hyphen_values = true)]
    pub target_clip: Option<Vec<f64>>,
    /// Weight λ of behaviour cloning on the demonstrations in the buffer, with the Q-filter of
    /// Nair et al. 2018: λ · mean(1[Q(z, a_demo) > Q(z, π(z))] ‖π(z) − a_demo‖²) joins the
    /// actor's loss (not in the paper). Needs --demos.
    #[arg(long, default_value_t = 0.0)]
    pub bc_weight: f64,
    /// Demonstration transitions per behaviour-cloning batch (drawn with replacement).
    #[arg(long, default_value_t = 32)]
    pub bc_batch: usize,
    /// Weight λ of the actor's feasibility penalty λ · mean(‖π(z) − a_safe‖²) over the batch,
    /// counted where π(z) leaves the env's boxes, a_safe the safety filter's nearest action
    /// that keeps them, at the joints the buffer kept with z (not in the paper; where every
    /// executed action is made feasible, π never learns what an outward one leads to). Needs an
    /// env with a joint box.
    #[arg(long, default_value_t = 0.0)]
    pub actor_feasibility: f64,
    /// Treat an episode's end at the env's time limit (`truncated`) as terminal in the critic's
    /// target: no bootstrap past it (not in the paper, which does not say; the time limit is
    /// part of the task, and without it a V critic rates failures at the limit as high as
    /// successes when no exit's −1 tells them apart).
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub time_limit_terminal: bool,
    /// n-step returns in the critic's target: the discounted rewards of up to N transitions of
    /// the episode, then the bootstrap (not in the paper; DDPG from demonstrations on sparse
    /// insertion rewards uses 10, Vecerik et al. 2017). 1: the paper's one-step target.
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub n_step: u64,
    /// Read a terminal transition with a positive reward (a success) as entering an absorbing
    /// state that keeps paying that reward: the critic's target there is r / (1 − γ) instead of
    /// r (not in the paper; on the insertion task, which pays the inserted fraction every step
    /// and ends the episode at 0.9, a success is otherwise worth less than hovering half in).
    /// Exits (r < 0) keep their target. --target-clip still applies.
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub success_absorbing: bool,
    /// The same for a terminal transition with a negative reward (a workspace exit): its target
    /// is r / (1 − γ), so that beside an absorbing success an exit weighs what the reward makes
    /// it, −1 per step against 0.9 (not in the paper). Needs a --target-clip low enough to keep
    /// it, e.g. -20,20 at γ 0.95.
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub exit_absorbing: bool,
    /// Layer normalisation, without learned scale or shift, before every hidden ReLU of the
    /// critics (not in the paper; RLPD, Ball et al. 2023, uses it against values that run away
    /// when a critic trains many times on little data).
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub critic_layer_norm: bool,
    /// The fraction of every training batch drawn from the demonstrations in the buffer (the rest
    /// from the whole buffer, demonstrations included), while the ring has not wrapped (not in
    /// the paper, which only puts them in; DDPG from demonstrations keeps them in every batch,
    /// Vecerik et al. 2017). 0: uniform batches. Needs --demos.
    #[arg(long, default_value_t = 0.0, value_name = "F")]
    pub demo_fraction: f64,
    /// Planning objective: f_Q (Eq. 11), f_r+Q (Eq. 12) or the final Q only.
    #[arg(long, value_enum, default_value_t = paper::trajopt().objective)]
    pub objective: Objective,
    /// Planning horizon H (H+1 planned actions).
    #[arg(long, default_value_t = paper::trajopt().horizon)]
    pub horizon: usize,
    /// The constrained planner keeps every planned action within this ∞-norm distance of π's
    /// plan, in normalised action units (not in the paper; off: anywhere in the action box).
    #[arg(long, value_name = "R")]
    pub plan_radius: Option<f64>,
    /// The constrained planner models the objective's curvature along its last step, so each
    /// iteration is a QP and it stops where the predicted gain vanishes (not in the paper;
    /// false: a linear model in a trust region, always all its iterations, as runs before it).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    #[serde(default = "linear_before_curvature")]
    pub plan_curvature: bool,
    /// The constrained planner's first trust region Δ (∞-norm, normalised action units): its
    /// first step, a linear model's, goes to a corner of it, and later steps grow or shrink it
    /// on the ratio of true to predicted gain (up to 2). Runs before the flag started at 0.5,
    /// whose plans ended far from π with a critic nearly linear in the action (docs/LEARNER.md).
    #[arg(long, default_value_t = paper::trajopt().scp.trust, value_name = "D")]
    #[serde(default = "trust_before_the_flag")]
    pub plan_trust: f64,
    /// The solver of the constrained planner's QPs: `banded`, an interior point on their banded
    /// normal equations, or `clarabel`, the general solver it is tested against (same optimum,
    /// several times slower per solve).
    #[arg(long, value_enum, default_value_t = paper::trajopt().scp.solver)]
    #[serde(default = "clarabel_before_banded")]
    pub plan_qp: QpSolver,
    /// Where the constrained planner starts when π's plan leaves the boxes: `project` passes
    /// each of π's actions in turn through the safety filter, so π's first action is executed
    /// whenever it is safe and otherwise the safe action nearest to it; `hold` keeps π's plan up
    /// to its first point outside and stands still from there; `pi` starts from π's plan itself,
    /// and bringing it back in moves the first action too (runs before the flag; docs/LEARNER.md).
    #[arg(long, value_enum, default_value_t = paper::trajopt().start)]
    #[serde(default = "pi_before_the_flag")]
    pub plan_start: PlanStart,
    /// Episodes to train in all (a resumed run stops at the same total).
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// Training iterations (Ψ, critic, actor, targets) after each episode (paper: 1000). Ignored
    /// when --updates-per-step is given.
    #[arg(long, default_value_t = 1000)]
    pub iterations: usize,
    /// Train this many iterations after every env step instead of --iterations after each
    /// episode (SB3's and rl-zoo's DDPG: 1 per step); the step's transition is in the buffer first.
    #[arg(long, value_name = "N")]
    pub updates_per_step: Option<usize>,
    /// Env steps before any training: until the run has taken this many exploration steps
    /// (demonstrations not counted) actions still come from the explorer, but nothing is updated.
    #[arg(long, default_value_t = 0)]
    pub warmup_steps: u64,
    /// Minibatch size.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Replay buffer capacity (transitions).
    #[arg(long, default_value_t = 1_000_000)]
    pub replay: usize,
    /// Deterministic evaluation episodes after each training episode.
    #[arg(long, default_value_t = 1)]
    pub eval_episodes: usize,
    /// Discount γ.
    #[arg(long, default_value_t = paper::ddpg().gamma)]
    pub gamma: f64,
    /// Soft target update rate τ, applied after every training iteration.
    #[arg(long, default_value_t = paper::ddpg().tau)]
    pub tau: f64,
    /// Adam learning rate of the actor π.
    #[arg(long, default_value_t = paper::ddpg().actor_lr)]
    pub actor_lr: f64,
    /// Adam learning rate of the critic (Q or V).
    #[arg(long, default_value_t = paper::ddpg().critic_lr)]
    pub critic_lr: f64,
    /// Adam learning rate of the reward head r̂ (trained for the f_r+Q objective only).
    #[arg(long, default_value_t = paper::ddpg().reward_lr)]
    pub reward_lr: f64,
    /// Adam learning rate of Ψ during training.
    #[arg(long, default_value_t = paper::psi().lr)]
    pub psi_lr: f64,
    /// Hidden layer sizes of the actor, comma-separated (paper: 400,300).
    #[arg(long, value_delimiter = ',', default_values_t = paper::ddpg().hidden, action = clap::ArgAction::Set)]
    pub actor_hidden: Vec<usize>,
    /// Hidden layer sizes of the critic and of the reward head, comma-separated (paper: 400,300).
    #[arg(long, value_delimiter = ',', default_values_t = paper::ddpg().hidden, action = clap::ArgAction::Set)]
    pub critic_hidden: Vec<usize>,
    /// Hidden layer sizes of Ψ, comma-separated (paper: 400,400); a pretrained Ψ must have them.
    #[arg(long, value_delimiter = ',', default_values_t = paper::psi().hidden, action = clap::ArgAction::Set)]
    pub psi_hidden: Vec<usize>,
    /// Ψ̄ predicts the change of the newest latent, z^t + mlp(z, a), so an untrained Ψ predicts
    /// "no change" (not in the paper; RESULTS.md measures it); a pretrained Ψ must match.
    #[arg(long, default_value_t = paper::psi().residual, action = clap::ArgAction::Set)]
    pub psi_residual: bool,
    /// Project Ψ̄'s prediction onto the unit sphere, where the embedding's latents live; a
    /// pretrained Ψ must match.
    #[arg(long, default_value_t = paper::psi().sphere, action = clap::ArgAction::Set)]
    pub psi_sphere: bool,
    /// L2 weight decay of Ψ's Adam during training.
    #[arg(long, default_value_t = paper::psi().weight_decay)]
    pub psi_weight_decay: f64,
    /// Steps over which Ψ's training loss is unrolled through its own predictions (not in the
    /// paper; 1: Eq. 5). With K > 1 each sampled transition and the K − 1 after it in its episode
    /// train Ψ on K chained predictions, the way the planner and the psi_error column use Ψ
    /// (docs/LEARNER.md).
    #[arg(long, default_value_t = 1, value_name = "K", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub psi_unroll: usize,
    /// Observation entries used directly as the state, comma-separated and joined in that order
    /// (e.g. `state`, or `position,velocity`). Without it and without --embedding, a box
    /// observation is used whole, and a dict observation gives all its float box entries in the
    /// spec's order (gymnasium sorts them), as `FlattenObservation` would.
    #[arg(long, conflicts_with = "embedding")]
    pub obs_key: Option<String>,
    /// A pretrained embedding (and Ψ) from `agent pretrain --out DIR`: states are its frozen
    /// latents of the image observation, stacked as it was pretrained.
    #[arg(long)]
    pub embedding: Option<PathBuf>,
    /// Start Ψ from the pretrained one in --embedding (otherwise from scratch).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub pretrained_psi: bool,
    /// Recorded demonstrations (`envserver serve --record DIR`) to seed the replay buffer with:
    /// with --embedding their images are embedded; otherwise their vector observation (the
    /// --obs-key entry, or the whole observation) is the state.
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// How many successful demonstrations go into the replay buffer (paper: 5).
    #[arg(long, default_value_t = 5)]
    pub demo_successes: usize,
    /// Steps of Ψ's multi-step latent error diagnostic (the CSV's psi_error and psi_error_still).
    #[arg(long, default_value_t = 5)]
    pub psi_error_steps: usize,
    /// Seed of networks, replay, noise and resets (each drawn from its own named stream).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The run's directory: metrics.csv, run.json, checkpoint/.
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// Write a checkpoint every N episodes (and always after the last).
    #[arg(long, default_value_t = 10)]
    pub checkpoint_every: u64,
}

/// The library's own defaults, which the flags' defaults are read from (written once, in the
/// `paper()` constructors; where the paper is silent those say what was chosen and why).
mod paper {
    use crate::ddpg::{CriticKind, DdpgConfig};
    use crate::dynamics::DynamicsConfig;
    use crate::explore::{ExploreConfig, ExploreKind, TrajOptConfig};

    pub fn ddpg() -> DdpgConfig {
        DdpgConfig::paper(1, 1, CriticKind::Q)
    }
    pub fn psi() -> DynamicsConfig {
        DynamicsConfig::paper(1, 1, 1)
    }
    /// H = 3, the project's default horizon (docs/DESIGN.md §8).
    pub fn trajopt() -> TrajOptConfig {
        TrajOptConfig::paper(3, true)
    }
    pub fn explore() -> ExploreConfig {
        ExploreConfig::paper(ExploreKind::Ou, 3, true)
    }
}

/// The dt of a stored run.json without `ou_dt`: such runs are older than the flag and ran with
/// dt 1, whatever the default is now.
fn ou_dt_before_its_default_changed() -> f64 {
    1.0
}

/// The QP solver of a stored run.json without `plan_qp`: such runs solved with Clarabel.
fn clarabel_before_banded() -> QpSolver {
    QpSolver::Clarabel
}

/// The first trust region of a stored run.json without `plan_trust`.
fn trust_before_the_flag() -> f64 {
    0.5
}

/// The planner of a stored run.json without `plan_curvature`: such runs planned with the LP.
fn linear_before_curvature() -> bool {
    false
}

/// Settings that may differ between a run and its resumption.
pub const FREE: [&str; 3] = ["episodes", "out", "checkpoint_every"];

/// Settings only the constrained planner reads: a run that does not plan with it is the same
/// run whatever they say (an OU run stored before a planner flag existed stays comparable).
pub const SCP_ONLY: [&str; 5] = ["plan_radius", "plan_curvature", "plan_trust", "plan_qp", "plan_start"];

/// A [`RunConfig`] alone as a command, to parse tables with the flag parser.
#[derive(clap::Parser)]
#[command(name = "agent train", no_binary_name = true, args_override_self = true)]
struct RunFlags {
    #[command(flatten)]
    run: RunConfig,
}

impl Default for RunConfig {
    fn default() -> Self {
        let m = RunFlags::command().get_matches_from(Vec::<String>::new());
        RunConfig::from_arg_matches(&m).expect("the defaults parse")
    }
}

/// Why a table of settings is not a [`RunConfig`].
#[derive(Debug, thiserror::Error)]
pub enum RunConfigError {
    /// A key that names no setting.
    #[error("`{0}` is not a setting of `agent train`; `agent train --help` lists them")]
    Unknown(String),
    /// A nested table where a value belongs.
    #[error("`{0}` is a table; settings are plain values or lists")]
    Table(String),
    /// A value the setting does not take.
    #[error("{0}")]
    Value(String),
}

/// A TOML parse error on one line, with where it is (the error's own text draws the line and a
/// caret over several).
pub fn toml_error(text: &str, e: &toml::de::Error) -> String {
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |n| n + 1) + 1;
            format!("line {line}, column {column}: {}", e.message().trim_end())
        }
        None => e.message().trim_end().to_string(),
    }
}

/// The command-line words of a TOML table for the flags of `cmd`: `key = value` becomes
/// `--key value` (`_` read as `-`), a switch `key = true` becomes `--key`, a list is one
/// comma-separated value for a flag with a `,` delimiter and one flag per item otherwise.
/// `skip` names keys that are not flags here (`config`). Fails on the first unknown key.
pub fn toml_flags(cmd: &clap::Command, table: &toml::Table, skip: &[&str]) -> Result<Vec<String>, RunConfigError> {
    let mut out = Vec::new();
    for (key, value) in table {
        let long = key.replace('_', "-");
        let arg = cmd.get_arguments().find(|a| a.get_long() == Some(long.as_str()) && !skip.contains(&long.as_str()));
        let Some(arg) = arg else { return Err(RunConfigError::Unknown(key.clone())) };
        let text = |v: &toml::Value| match v {
            toml::Value::String(s) => Ok(s.clone()),
            toml::Value::Table(_) => Err(RunConfigError::Table(key.clone())),
            other => Ok(other.to_string()),
        };
        let values: Vec<String> = match value {
            toml::Value::Array(items) if arg.get_value_delimiter() == Some(',') => {
                vec![items.iter().map(text).collect::<Result<Vec<_>, _>>()?.join(",")]
            }
            toml::Value::Array(items) => items.iter().map(text).collect::<Result<_, _>>()?,
            v => vec![text(v)?],
        };
        for v in values {
            match arg.get_action().takes_values() {
                true => out.extend([format!("--{long}"), v]),
                // A switch: `resume = true` sets it, `false` leaves it off.
                false if v == "true" => out.push(format!("--{long}")),
                false => {}
            }
        }
    }
    Ok(out)
}

impl RunConfig {
    /// Parses a table of settings (TOML keys as in `agent train --config`) over the defaults.
    pub fn from_table(table: &toml::Table) -> Result<Self, RunConfigError> {
        let argv = toml_flags(&RunFlags::command(), table, &[])?;
        let m = RunFlags::command().try_get_matches_from(argv).map_err(|e| {
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or_default();
            RunConfigError::Value(first.trim_start_matches("error: ").to_owned())
        })?;
        RunConfig::from_arg_matches(&m).map_err(|e| RunConfigError::Value(e.to_string()))
    }

    /// The settings as stored, without those that may change on resume ([`FREE`]) and, unless
    /// the run plans with the constrained planner, without that planner's ([`SCP_ONLY`]): two
    /// runs are the same run when these are equal.
    pub fn comparable(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).expect("settings serialise");
        let map = v.as_object_mut().expect("an object");
        let scp = self.explore == ExploreKind::Trajopt && self.constrained;
        let planner: &[&str] = if scp { &[] } else { &SCP_ONLY };
        FREE.iter().chain(planner).for_each(|k| {
            map.remove(*k);
        });
        v
    }
}

/// The seed of the named random stream `stream` of a run seeded `run_seed`: SplitMix64 of the
/// seed's own SplitMix64 mixed with the name's 64-bit FNV-1a hash. Streams of one run are
/// unrelated, and adding a stream leaves the others as they were (which `seed + k` could not).
pub fn seed_for(run_seed: u64, stream: &str) -> u64 {
    splitmix64(splitmix64(run_seed) ^ fnv1a(stream.as_bytes()))
}

/// 64-bit FNV-1a (Fowler, Noll, Vo).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// The first output of SplitMix64 (Steele, Lea, Flood 2014) started at `x`.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hash_and_the_mixer_match_their_published_vectors() {
        // FNV-1a 64 test vectors (Noll's page): "" and "a".
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        // SplitMix64 from state 0: the first output of the reference implementation.
        assert_eq!(splitmix64(0), 0xe220_a839_7b1d_cdaf);
        let names = ["ddpg", "psi", "replay", "explore"];
        let seeds: Vec<u64> = names.iter().map(|n| seed_for(0, n)).collect();
        let distinct: std::collections::BTreeSet<u64> = seeds.iter().copied().collect();
        assert_eq!(distinct.len(), names.len(), "{seeds:?}");
        assert_ne!(seed_for(1, "psi"), seed_for(0, "psi"));
        assert_eq!(seed_for(7, "replay"), splitmix64(splitmix64(7) ^ fnv1a(b"replay")));
    }

    #[test]
    fn defaults_are_the_design_tables() {
        let c = RunConfig::default();
        assert_eq!((c.gamma, c.tau, c.actor_lr, c.critic_lr, c.psi_lr), (0.99, 0.001, 1e-4, 1e-3, 1e-3));
        assert_eq!((c.batch, c.replay, c.iterations, c.eval_episodes), (64, 1_000_000, 1000, 1));
        assert_eq!((c.actor_hidden, c.critic_hidden, c.psi_hidden), (vec![400, 300], vec![400, 300], vec![400, 400]));
        assert_eq!((c.sigma, c.theta, c.ou_dt, c.updates_per_step, c.warmup_steps), (0.5, 0.15, 0.01, None, 0));
    }

    #[test]
    fn a_table_parses_as_the_flags_do_and_bad_keys_or_values_are_named() {
        let t: toml::Table = toml::from_str(
            "explore = \"trajopt\"\nanchor-v = true\ndemo_successes = 3\nactor-hidden = [64, 32]\nou-dt = 0.01\nupdates-per-step = 2\nsigma = 1\n",
        )
        .unwrap();
        let c = RunConfig::from_table(&t).unwrap();
        assert_eq!((c.explore, c.anchor_v, c.demo_successes), (ExploreKind::Trajopt, true, 3));
        assert_eq!((c.actor_hidden, c.ou_dt, c.updates_per_step, c.sigma), (vec![64, 32], 0.01, Some(2), 1.0));
        assert_eq!(c.critic_hidden, [400, 300], "what the table leaves out keeps its default");
        let t: toml::Table = toml::from_str("target-clip = [-1, 20.5]\ntwin-critic = true\npolicy-delay = 2").unwrap();
        let c = RunConfig::from_table(&t).unwrap();
        assert_eq!((c.target_clip, c.twin_critic, c.policy_delay), (Some(vec![-1.0, 20.5]), true, 2));
        let bad = |text: &str| RunConfig::from_table(&toml::from_str(text).unwrap()).unwrap_err().to_string();
        assert!(bad("horizn = 3").contains("`horizn` is not a setting"));
        let e = bad("horizon = \"three\"");
        assert!(e.contains("'three'") && e.contains("--horizon"), "{e}");
        assert!(bad("policy-delay = 0").contains("--policy-delay"));
        let e = bad("filter = 1");
        assert!(e.contains("--filter"), "{e}");
    }

    #[test]
    fn a_stored_run_without_newer_settings_compares_equal_to_their_defaults() {
        let c = RunConfig { horizon: 5, ..RunConfig::default() };
        let mut stored = serde_json::to_value(&c).unwrap();
        for newer in ["sigma", "gamma", "updates_per_step", "psi_hidden", "warmup_steps"] {
            stored.as_object_mut().unwrap().remove(newer);
        }
        let back: RunConfig = serde_json::from_value(stored).unwrap();
        assert_eq!((back.sigma, back.horizon, back.ou_dt), (0.5, 5, 0.01));
        assert_eq!(back.comparable(), c.comparable());
        let other = RunConfig { sigma: 0.2, ..c.clone() };
        assert_ne!(other.comparable(), c.comparable(), "a changed setting is a different run");
        let longer = RunConfig { episodes: 900, ..c.clone() };
        assert_eq!(longer.comparable(), c.comparable(), "--episodes may grow on resume");
    }

    #[test]
    fn a_stored_run_without_ou_dt_ran_with_dt_one_not_the_new_default() {
        // Every run.json before the flag lacks `ou_dt`, and those runs used dt 1: they must resume
        // as the same run, and differ from a run of today's defaults.
        let old = RunConfig { ou_dt: 1.0, ..RunConfig::default() };
        let mut stored = serde_json::to_value(&old).unwrap();
        stored.as_object_mut().unwrap().remove("ou_dt");
        let back: RunConfig = serde_json::from_value(stored).unwrap();
        assert_eq!(back.ou_dt, 1.0);
        assert_eq!(back.comparable(), old.comparable());
        assert_ne!(back.comparable(), RunConfig::default().comparable());
        let stored_new: RunConfig =
            serde_json::from_value(serde_json::to_value(RunConfig::default()).unwrap()).unwrap();
        assert_eq!(stored_new.ou_dt, 0.01, "a run.json with the key keeps its value");
        let committed = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../results/baxter/table1/ou/seed0/run.json"),
        )
        .unwrap();
        assert!(!committed.contains("ou_dt"), "the committed OU run predates the flag");
        let c: RunConfig = serde_json::from_str(&committed).unwrap();
        assert_eq!((c.explore, c.ou_dt), (ExploreKind::Ou, 1.0));
    }

    #[test]
    fn a_stored_run_without_plan_curvature_planned_with_the_lp() {
        let mut stored = serde_json::to_value(RunConfig::default()).unwrap();
        assert!(RunConfig::default().plan_curvature, "new runs model the curvature");
        stored.as_object_mut().unwrap().remove("plan_curvature");
        let back: RunConfig = serde_json::from_value(stored).unwrap();
        assert!(!back.plan_curvature, "an older run resumes with the planner it began with");
    }

    #[test]
    fn a_stored_run_without_plan_trust_started_at_half() {
        let mut stored = serde_json::to_value(RunConfig { plan_trust: 0.05, ..RunConfig::default() }).unwrap();
        assert_eq!(stored["plan_trust"], 0.05);
        stored.as_object_mut().unwrap().remove("plan_trust");
        let back: RunConfig = serde_json::from_value(stored).unwrap();
        assert_eq!(back.plan_trust, 0.5);
        assert_eq!(RunConfig::default().plan_trust, 0.05, "new runs start small");
        // A constrained planner's run that began at 0.5 is another run; an OU run is the same.
        let trajopt = RunConfig { explore: ExploreKind::Trajopt, constrained: true, ..RunConfig::default() };
        assert_ne!(RunConfig { plan_trust: 0.5, ..trajopt.clone() }.comparable(), trajopt.comparable());
        let ou = RunConfig { explore: ExploreKind::Ou, ..RunConfig::default() };
        assert_eq!(RunConfig { plan_trust: 0.5, plan_curvature: false, ..ou.clone() }.comparable(), ou.comparable());
        let unconstrained = RunConfig { constrained: false, ..trajopt };
        assert_eq!(RunConfig { plan_trust: 0.5, ..unconstrained.clone() }.comparable(), unconstrained.comparable());
    }

    #[test]
    fn a_stored_run_without_plan_qp_solved_with_clarabel() {
        let mut stored = serde_json::to_value(RunConfig::default()).unwrap();
        assert_eq!(RunConfig::default().plan_qp, QpSolver::Banded);
        stored.as_object_mut().unwrap().remove("plan_qp");
        let back: RunConfig = serde_json::from_value(stored).unwrap();
        assert_eq!(back.plan_qp, QpSolver::Clarabel, "an older run resumes with the solver it began with");
    }

    #[test]
    fn a_stored_run_without_plan_start_started_from_pi() {
        let mut stored = serde_json::to_value(RunConfig::default()).unwrap();
        assert_eq!(RunConfig::default().plan_start, PlanStart::Project);
        stored.as_object_mut().unwrap().remove("plan_start");
        let back: RunConfig = serde_json::from_value(stored).unwrap();
        assert_eq!(back.plan_start, PlanStart::Pi);
        let trajopt = RunConfig { explore: ExploreKind::Trajopt, constrained: true, ..RunConfig::default() };
        assert_ne!(RunConfig { plan_start: PlanStart::Pi, ..trajopt.clone() }.comparable(), trajopt.comparable());
        let ou = RunConfig { plan_start: PlanStart::Pi, ..RunConfig::default() };
        assert_eq!(ou.comparable(), RunConfig::default().comparable());
    }
}
