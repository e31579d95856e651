//! [`Trainer::from_config`]: the encoder, the explorer, the safety filter, DDPG, Ψ (fresh or
//! pretrained) and the replay buffer (seeded with demonstrations) that a [`RunConfig`] describes,
//! each random part from its own named stream of the run's seed ([`seed_for`]).

use std::path::Path;
use std::time::Instant;

use candle_core::Device;

use super::config::{seed_for, RunConfig};
use super::encoder::probe_latent;
use super::{Encoder, Progress, TrainError, Trainer};
use crate::ddpg::{Ddpg, DdpgConfig};
use crate::demos::DemoEpisode;
use crate::dynamics::{Dynamics, DynamicsConfig};
use crate::env::record::Recording;
use crate::env::{EnvSpec, ZenohEnv};
use crate::explore::{ExploreConfig, ExploreKind, TrajOptConfig};
use crate::kinematics::JointBox;
use crate::replay::Replay;
use crate::safety::SafetyFilter;

fn config_err(e: impl std::fmt::Display) -> TrainError {
    TrainError::Config(e.to_string())
}

impl Trainer {
    /// The trainer `cfg` describes, on a connected env.
    pub fn from_config(cfg: &RunConfig, env: ZenohEnv) -> Result<Self, TrainError> {
        Self::from_config_with(cfg, env, None)
    }

    /// [`Trainer::from_config`] with `encoder` instead of the one `cfg` names (benchmarks time
    /// a fresh embedding where no pretrained one exists).
    pub fn from_config_with(cfg: &RunConfig, env: ZenohEnv, encoder: Option<Encoder>) -> Result<Self, TrainError> {
        Self::build(cfg, env, encoder, false)
    }

    /// The trainer of a stored run whose checkpoint will be loaded next ([`Trainer::load_checkpoint`]
    /// or [`Trainer::load_policy`]): the demonstrations are not read, since the checkpoint holds
    /// the replay buffer and the state statistics (`agent eval`, `agent diagnose`).
    pub fn for_checkpoint(cfg: &RunConfig, env: ZenohEnv) -> Result<Self, TrainError> {
        let cfg = RunConfig { demos: None, ..cfg.clone() };
        Self::build(&cfg, env, None, true)
    }

    fn build(cfg: &RunConfig, env: ZenohEnv, encoder: Option<Encoder>, restoring: bool) -> Result<Self, TrainError> {
        let spec = env.spec().clone();
        let (low, high) = spec.action_space.box_bounds().ok_or_else(|| config_err("DDPG needs a box action space"))?;
        let m = low.len();
        let (explorer, filter) = explorer_of(cfg, &spec)?;
        let (encoder, pretrained_psi) = encoder_of(cfg, &spec, encoder)?;
        let latent = probe_latent(&encoder, &spec.observation_space)?;
        if !restoring {
            eprintln!("agent: states: {}", encoder.describe(latent));
        }
        let state = latent * encoder.stack();
        let ddpg_cfg = DdpgConfig { target_clip: target_clip(cfg)?, ..ddpg_config(cfg, state, m) };
        if cfg.demos.is_none() && (cfg.obs_norm || cfg.bc_weight != 0.0 || cfg.demo_fraction != 0.0) && !restoring {
            return Err(config_err(
                "--obs-norm, --bc-weight and --demo-fraction learn from the demonstrations: pass --demos DIR",
            ));
        }
        if !(0.0..=1.0).contains(&cfg.demo_fraction) {
            return Err(config_err(format!("--demo-fraction is a fraction in [0, 1], not {}", cfg.demo_fraction)));
        }
        let ddpg = Ddpg::new(ddpg_cfg, seed_for(cfg.seed, "ddpg"), &Device::Cpu)?;
        let psi = psi_of(cfg, latent, encoder.stack(), m, pretrained_psi.as_ref())?;
        let mut replay = Replay::new(cfg.replay, state, m, seed_for(cfg.seed, "replay"));
        replay.set_truncation_terminal(cfg.time_limit_terminal);
        replay.set_n_step(cfg.n_step as usize, cfg.gamma);
        let joint_box = JointBox::from_spec(&spec).map_err(config_err)?;
        let feasibility = feasibility_filter(cfg, &spec, &mut replay, m)?;
        let scale = crate::action::ActionScale::new(&low, &high);
        let mut trainer = Self {
            env,
            encoder,
            ddpg,
            psi,
            replay,
            explorer,
            filter,
            objective: cfg.objective,
            cfg: cfg.clone(),
            joint_box,
            scale,
            progress: Progress::default(),
            session_start: Instant::now(),
            wall_at_start: 0.0,
            reconnect: None,
            step_retries: 5,
            demo_transitions: 0,
            feasibility,
        };
        if let Some(dir) = &cfg.demos {
            let episodes = trainer.demo_episodes(dir, &low, &high)?;
            let n = crate::demos::seed_replay(&mut trainer.replay, &episodes, cfg.demo_successes);
            trainer.demo_transitions = trainer.replay.len();
            if n < cfg.demo_successes {
                eprintln!("agent: note: only {n} successful demonstrations in {}", dir.display());
            }
            if cfg.obs_norm {
                let (mean, std) = state_stats(&episodes, state);
                trainer.ddpg.set_state_norm(&mean, &std)?;
            }
        }
        Ok(trainer)
    }

    /// The recordings in `dir` as this trainer's states: embedded images, or the vector
    /// observation itself.
    fn demo_episodes(&self, dir: &Path, low: &[f64], high: &[f64]) -> Result<Vec<DemoEpisode>, TrainError> {
        let recs = crate::demos::open_recordings(dir).map_err(config_err)?;
        match &self.encoder {
            Encoder::Image { key, tcn, stack } => {
                crate::demos::demo_episodes(tcn, &recs, key.as_deref(), *stack, low, high).map_err(config_err)
            }
            Encoder::Vector { keys } => {
                recs.iter().map(|rec| self.vector_demo(rec, keys).map_err(|e| demo_err(rec, e))).collect()
            }
        }
    }

    /// One recording with a vector observation: its `[T+1, d]` observations are the states.
    fn vector_demo(&self, rec: &Recording, keys: &[String]) -> Result<DemoEpisode, String> {
        let (state, m) = (self.psi.config().state(), self.psi.config().action);
        let t = rec.steps();
        let entries: Vec<Option<&str>> = match keys.is_empty() {
            true => vec![None],
            false => keys.iter().map(|k| Some(k.as_str())).collect(),
        };
        // Each entry is [T+1, ...]; a state joins the entries' rows of one step.
        let mut rows: Vec<Vec<f32>> = vec![Vec::with_capacity(state); t + 1];
        for key in entries {
            let obs = rec.obs(key).map_err(|e| e.to_string())?;
            let values = obs.to_f32_vec();
            if values.len() % (t + 1) != 0 {
                return Err(format!("its observations {:?} are not {} rows for {t} steps", obs.shape, t + 1));
            }
            for (row, chunk) in rows.iter_mut().zip(values.chunks_exact((values.len() / (t + 1)).max(1))) {
                row.extend_from_slice(chunk);
            }
        }
        if rows.iter().any(|r| r.len() != state) {
            return Err(format!("its observations are not {} states of {state} for {t} steps", t + 1));
        }
        let raw = rec.array("action").map_err(|e| e.to_string())?.to_f64_vec();
        if raw.len() != t * m {
            return Err(format!("{} action values for {t} steps of {m}-dimensional actions", raw.len()));
        }
        let actions: Vec<Vec<f64>> = raw.chunks_exact(m.max(1)).map(<[f64]>::to_vec).collect();
        let last = |name: &str| -> Result<bool, String> {
            Ok(rec.array(name).map_err(|e| e.to_string())?.to_f64_vec().last().is_some_and(|&v| v != 0.0))
        };
        Ok(DemoEpisode {
            states: rows,
            actions: self.normalise_actions(&actions),
            rewards: rec.rewards().map_err(|e| e.to_string())?.into_iter().map(|r| r as f32).collect(),
            terminated: last("terminated")?,
            truncated: last("truncated")?,
            success: last("is_success")?,
        })
    }
}

/// The explorer `cfg` names for `spec`, and the safety filter when `--filter` asks for one.
fn explorer_of(
    cfg: &RunConfig,
    spec: &crate::env::EnvSpec,
) -> Result<(Box<dyn crate::explore::Explorer>, Option<crate::safety::SafetyFilter>), TrainError> {
    match cfg.plan_radius {
        Some(r) if r.is_nan() || r <= 0.0 => return Err(config_err(format!("--plan-radius must be above 0, not {r}"))),
        Some(_) if cfg.explore != ExploreKind::Trajopt || !cfg.constrained => {
            return Err(config_err(
                "--plan-radius bounds the constrained planner: pass --explore trajopt --constrained true",
            ))
        }
        _ => {}
    }
    let scp = crate::explore::scp::ScpConfig::default();
    if !(cfg.plan_trust > scp.trust_min && cfg.plan_trust <= scp.trust_max) {
        return Err(config_err(format!(
            "--plan-trust must be above {} and at most {}, not {}",
            scp.trust_min, scp.trust_max, cfg.plan_trust
        )));
    }
    let mut trajopt = TrajOptConfig { objective: cfg.objective, ..TrajOptConfig::paper(cfg.horizon, cfg.constrained) };
    trajopt.scp.radius = cfg.plan_radius;
    trajopt.scp.curvature = cfg.plan_curvature;
    trajopt.scp.trust = cfg.plan_trust;
    trajopt.scp.solver = cfg.plan_qp;
    trajopt.start = cfg.plan_start;
    let explore = ExploreConfig {
        trajopt,
        sigma: cfg.sigma,
        theta: cfg.theta,
        dt: cfg.ou_dt,
        ..ExploreConfig::paper(cfg.explore, cfg.horizon, cfg.constrained)
    };
    let explorer = crate::explore::build(spec, &explore, seed_for(cfg.seed, "explore")).map_err(config_err)?;
    let filter = match cfg.filter {
        true => Some(
            SafetyFilter::from_spec(spec)
                .map_err(config_err)?
                .ok_or_else(|| config_err("--filter true needs an env with a joint_box (position-delta control)"))?,
        ),
        false => None,
    };
    Ok((explorer, filter))
}

/// The actor's feasibility penalty's filter, with the buffer keeping the `m` joints (one per
/// action entry, as the filter takes them) for it; `None` with the penalty off.
fn feasibility_filter(
    cfg: &RunConfig,
    spec: &EnvSpec,
    replay: &mut Replay,
    m: usize,
) -> Result<Option<SafetyFilter>, TrainError> {
    if cfg.actor_feasibility == 0.0 {
        return Ok(None);
    }
    if !(cfg.actor_feasibility > 0.0 && cfg.actor_feasibility.is_finite()) {
        return Err(config_err(format!("--actor-feasibility is a weight ≥ 0, not {}", cfg.actor_feasibility)));
    }
    let filter = SafetyFilter::from_spec(spec).map_err(config_err)?.ok_or_else(|| {
        config_err("--actor-feasibility needs an env with a joint_box (position-delta control); leave it at 0")
    })?;
    replay.track_joints(m);
    Ok(Some(filter))
}

/// The encoder (`given`, else the pretrained embedding `cfg` names, else the vector
/// observation) and the pretrained Ψ that came with the embedding.
fn encoder_of(
    cfg: &RunConfig,
    spec: &crate::env::EnvSpec,
    given: Option<Encoder>,
) -> Result<(Encoder, Option<Dynamics>), TrainError> {
    let pretrained = match &cfg.embedding {
        Some(dir) => Some(crate::pretrain::Pretrained::load(dir).map_err(config_err)?),
        None => None,
    };
    let (named, pretrained_psi) = match pretrained {
        Some(p) => {
            if p.spec_sha256 != spec.hash() {
                eprintln!(
                    "agent: note: the embedding in {} was pretrained on recordings of another env spec",
                    cfg.embedding.as_ref().expect("given").display()
                );
            }
            let enc = Encoder::Image { key: p.cfg.image_key.clone(), tcn: Box::new(p.tcn), stack: p.cfg.stack };
            (enc, Some(p.psi))
        }
        None => (Encoder::vector(cfg.obs_key.as_deref(), &spec.observation_space)?, None),
    };
    Ok((given.unwrap_or(named), pretrained_psi))
}

/// DDPG's settings from `cfg` for states of `state` values and `m`-dimensional actions
/// (the target clip is checked by [`target_clip`]).
fn ddpg_config(cfg: &RunConfig, state: usize, m: usize) -> DdpgConfig {
    DdpgConfig {
        hidden: cfg.actor_hidden.clone(),
        critic_hidden: Some(cfg.critic_hidden.clone()),
        gamma: cfg.gamma,
        tau: cfg.tau,
        actor_lr: cfg.actor_lr,
        critic_lr: cfg.critic_lr,
        reward_lr: cfg.reward_lr,
        anchor_v: cfg.anchor_v,
        action_l2: cfg.action_l2,
        critic_weight_decay: cfg.critic_weight_decay,
        state_norm: cfg.obs_norm,
        twin_critic: cfg.twin_critic,
        bc_weight: cfg.bc_weight,
        feasibility_weight: cfg.actor_feasibility,
        success_absorbing: cfg.success_absorbing,
        exit_absorbing: cfg.exit_absorbing,
        critic_layer_norm: cfg.critic_layer_norm,
        ..DdpgConfig::paper(state, m, cfg.critic)
    }
}

/// Ψ as `cfg` sets it up, starting from the pretrained one when there is one and
/// `--pretrained-psi` holds.
fn psi_of(
    cfg: &RunConfig,
    latent: usize,
    stack: usize,
    m: usize,
    pretrained: Option<&Dynamics>,
) -> Result<Dynamics, TrainError> {
    let psi_cfg = DynamicsConfig {
        hidden: cfg.psi_hidden.clone(),
        lr: cfg.psi_lr,
        residual: cfg.psi_residual,
        sphere: cfg.psi_sphere,
        weight_decay: cfg.psi_weight_decay,
        ..DynamicsConfig::paper(latent, stack, m)
    };
    let psi = Dynamics::new(psi_cfg, seed_for(cfg.seed, "psi"), &Device::Cpu)?;
    if let (Some(pre), true) = (pretrained, cfg.pretrained_psi) {
        let sizes = |c: &DynamicsConfig| (c.latent, c.stack, c.action, c.hidden.clone(), c.residual, c.sphere);
        if sizes(pre.config()) != sizes(psi.config()) {
            return Err(config_err(format!(
                "the pretrained Ψ in {} has (latent, stack, action, hidden, residual, sphere) {:?}, this run needs {:?}; pass --pretrained-psi false or matching --psi-hidden, --psi-residual and --psi-sphere",
                cfg.embedding.as_ref().expect("given").display(),
                sizes(pre.config()),
                sizes(psi.config())
            )));
        }
        psi.params().copy_from(pre.params())?;
    }
    Ok(psi)
}

/// `--target-clip` as a range.
fn target_clip(cfg: &RunConfig) -> Result<Option<(f64, f64)>, TrainError> {
    match cfg.target_clip.as_deref() {
        None => Ok(None),
        Some(&[low, high]) if low < high => Ok(Some((low, high))),
        Some(v) => Err(config_err(format!("--target-clip takes LOW,HIGH with LOW < HIGH, not {v:?}"))),
    }
}

/// Per-entry mean and standard deviation (population) of every state of every episode.
pub(crate) fn state_stats(episodes: &[DemoEpisode], state: usize) -> (Vec<f32>, Vec<f32>) {
    let all = || episodes.iter().flat_map(|e| e.states.iter());
    let n = all().count().max(1) as f64;
    let mut mean = vec![0.0f64; state];
    all().for_each(|z| z.iter().zip(&mut mean).for_each(|(&x, m)| *m += x as f64 / n));
    let mut var = vec![0.0f64; state];
    all().for_each(|z| z.iter().zip(&mean).zip(&mut var).for_each(|((&x, m), v)| *v += (x as f64 - m).powi(2) / n));
    (mean.iter().map(|&m| m as f32).collect(), var.iter().map(|v| v.sqrt() as f32).collect())
}

fn demo_err(rec: &Recording, message: String) -> TrainError {
    TrainError::Config(format!("demonstration {}: {message}", rec.path.display()))
}
