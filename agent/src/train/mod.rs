//! Algorithm 1: per step encode, propose (training only), filter, act, store; per episode train
//! Ψ, the critic and the actor, update the targets; then evaluate the deterministic actor.
//!
//! The state is either a vector observation used as it is (`--obs-key state`, or the whole
//! observation when it is a float box), or the frozen embedding of an image observation, with
//! `stack` latents stacked (`[z_{t−k+1} … z_t]`; at a reset the first latent fills the stack).
//!
//! With `updates_per_step` (SB3's and rl-zoo's DDPG) training runs after every env step
//! instead of after the episode, each transition in the buffer as soon as it is made; Ψ's
//! `psi_error` of an episode is then measured after Ψ has trained on part of it. Before
//! `warmup_steps` exploration steps nothing is trained.
//!
//! Every episode's reset seed is a function of the run's seed and the episode index, so a run
//! resumed from a checkpoint ([`Trainer::save_checkpoint`]) meets the same env episodes. Built
//! from a [`RunConfig`] ([`Trainer::from_config`]) and run in a [`RunDir`].

mod build;
pub mod config;
mod diagnose;
mod encoder;
mod feasible;
mod reconnect;
mod resume;
mod rundir;

use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};

use crate::dynamics::Stack;
pub use config::{seed_for, RunConfig, RunConfigError};
pub use diagnose::{Diagnosis, Group, Outcome, TraceStep};
pub use encoder::Encoder;
pub use resume::{latest_checkpoint, metrics_rows};
pub use rundir::{RunDir, RunDirError, CHECKPOINT, FLAGS, LOG, METRICS, RUN};

use crate::ddpg::Ddpg;
use crate::dynamics::Dynamics;
use crate::env::{encode_f64, EnvError, Space, StepReply, Value, ZenohEnv};
use crate::explore::{Explorer, Nets, Objective, StepContext};
use crate::kinematics::JointBox;
use crate::replay::{Replay, Transition};
use crate::safety::SafetyFilter;

/// The `termination` of an exploration episode cut off by a restarted env server.
pub const INTERRUPTED: &str = "interrupted";

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The env failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A network failed.
    #[error("networks: {0}")]
    Nets(#[from] candle_core::Error),
    /// The env does not fit the configuration.
    #[error("{0}")]
    Config(String),
    /// A checkpoint could not be written or read.
    #[error("{0}")]
    Checkpoint(String),
    /// The run's directory cannot be used as asked.
    #[error(transparent)]
    RunDir(#[from] RunDirError),
}

/// One episode's row of metrics (the CSV's columns, in order).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeMetrics {
    /// Episode index (0-based).
    pub episode: u64,
    /// Env steps so far (exploration only).
    pub env_steps: u64,
    /// Return of the exploration episode.
    pub explore_return: f64,
    /// Mean return of the deterministic evaluation episodes.
    pub eval_return: f64,
    /// Whether the exploration episode succeeded (`info.is_success`).
    pub explore_success: bool,
    /// Whether the last evaluation episode succeeded.
    pub eval_success: bool,
    /// How the exploration episode ended (`info.termination`, or [`INTERRUPTED`]).
    pub termination: String,
    /// Exploration episodes that ended at the workspace boundary, so far.
    pub workspace_exits: u64,
    /// Safety-filter interventions in this episode.
    pub filter_interventions: u64,
    /// Mean ‖a_plan − π(z)‖ over the episode's steps.
    pub mean_plan_deviation: f64,
    /// Mean Eq. 5 loss of Ψ over the episode's training iterations.
    pub psi_loss: f64,
    /// Ψ's multi-step latent error on this episode before training on it: the mean
    /// ‖Ψ^k(z_t, a_t…) − z_{t+k}‖ of the newest latent, k = `psi_error_steps` (or the episode's length).
    /// With `updates_per_step` Ψ has already trained on the episode's earlier steps.
    pub psi_error: f64,
    /// Seconds in env round trips (exploration).
    pub time_env: f64,
    /// Seconds encoding observations (exploration).
    pub time_embed: f64,
    /// Seconds proposing and filtering actions.
    pub time_plan: f64,
    /// Seconds training.
    pub time_learn: f64,
    /// Seconds in evaluation episodes.
    pub time_eval: f64,
    /// Seconds since the run began (summed over resumed sessions).
    pub wall_time: f64,
    /// The env's `info.violation` when the exploration episode ended at the workspace boundary
    /// (which rule, and where); empty otherwise.
    #[serde(default)]
    pub violation: String,
    /// The same k-step error as `psi_error` for predicting "no change" (ẑ_{t+k} = z_t, newest
    /// latent) on the same episode: the baseline a useful Ψ beats. NaN in files that predate it.
    #[serde(default = "not_recorded")]
    pub psi_error_still: f64,
    /// The share of the episode's steps at which the constrained planner's start plan (π
    /// unrolled through Ψ) left the boxes; NaN for explorers that do not check, and in files
    /// that predate it.
    #[serde(default = "not_recorded")]
    pub plan_start_outside: f64,
    /// `mean_plan_deviation` over only the steps whose start plan was inside the boxes: how far
    /// exploring, not correcting, moved the action. NaN where no step qualifies.
    #[serde(default = "not_recorded")]
    pub plan_deviation_inside: f64,
    /// Over the steps whose start plan left the boxes, how far repairing it moved the first
    /// action from π(z), before any planning: the correcting part of their deviation. NaN where
    /// no step qualifies.
    #[serde(default = "not_recorded")]
    pub plan_start_shift: f64,
}

fn not_recorded() -> f64 {
    f64::NAN
}

/// One step's deviation from π, whether its start plan left the boxes (`None`: not checked),
/// and how far repairing that start moved the first action (`None`: not repaired).
type StepDeviation = (f64, Option<bool>, Option<f64>);

/// An episode's mean deviation from π, the share of steps whose start plan left the boxes
/// (NaN when the explorer does not check), the mean deviation over the steps that started
/// inside (NaN when none did), and the mean first-action shift of the repaired starts (NaN when
/// none was).
fn deviation_stats(steps: &[StepDeviation]) -> (f64, f64, f64, f64) {
    let mean = |d: &[f64]| if d.is_empty() { f64::NAN } else { d.iter().sum::<f64>() / d.len() as f64 };
    let all: Vec<f64> = steps.iter().map(|s| s.0).collect();
    let checked: Vec<bool> = steps.iter().filter_map(|s| s.1).collect();
    let inside: Vec<f64> = steps.iter().filter(|s| s.1 == Some(false)).map(|s| s.0).collect();
    let shifts: Vec<f64> = steps.iter().filter_map(|s| s.2).collect();
    let share = match checked.is_empty() {
        true => f64::NAN,
        false => checked.iter().filter(|&&o| o).count() as f64 / checked.len() as f64,
    };
    (if all.is_empty() { 0.0 } else { mean(&all) }, share, mean(&inside), mean(&shifts))
}

impl EpisodeMetrics {
    /// The CSV's columns, in order (a test holds them to the fields).
    pub const COLUMNS: [&'static str; 23] = [
        "episode",
        "env_steps",
        "explore_return",
        "eval_return",
        "explore_success",
        "eval_success",
        "termination",
        "workspace_exits",
        "filter_interventions",
        "mean_plan_deviation",
        "psi_loss",
        "psi_error",
        "time_env",
        "time_embed",
        "time_plan",
        "time_learn",
        "time_eval",
        "wall_time",
        "violation",
        "psi_error_still",
        "plan_start_outside",
        "plan_deviation_inside",
        "plan_start_shift",
    ];
    /// Columns a file written before they existed may lack; they read as their defaults.
    pub const OPTIONAL: [&'static str; 5] =
        ["violation", "psi_error_still", "plan_start_outside", "plan_deviation_inside", "plan_start_shift"];
}

/// Counters that continue across checkpoints.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
struct Progress {
    episode: u64,
    /// Training iterations so far (the actor's and targets' delay counts them).
    #[serde(default)]
    updates: u64,
    env_steps: u64,
    workspace_exits: u64,
    wall_time: f64,
}

/// The learner: networks, replay, explorer and filter, driving one env.
pub struct Trainer {
    /// The env.
    pub env: ZenohEnv,
    /// Observation → state.
    pub encoder: Encoder,
    /// π, critic, r̂.
    pub ddpg: Ddpg,
    /// Ψ.
    pub psi: Dynamics,
    /// Transitions.
    pub replay: Replay,
    /// The exploration strategy.
    pub explorer: Box<dyn Explorer>,
    /// The safety filter, when configured.
    pub filter: Option<SafetyFilter>,
    /// Which planning objective (the reward head is trained only for f_r+Q).
    pub objective: Objective,
    cfg: RunConfig,
    /// Where the joints are, for the planner's and the filter's constraints.
    joint_box: Option<JointBox>,
    scale: crate::action::ActionScale,
    progress: Progress,
    session_start: Instant,
    wall_at_start: f64,
    /// How long to wait for a lost env server ([`Trainer::set_reconnect`]).
    reconnect: Option<Duration>,
    /// Repeats of a step answered `timeout` ([`Trainer::set_step_retries`]).
    step_retries: u32,
    /// Demonstration transitions at the start of the buffer (behaviour cloning draws from them).
    demo_transitions: usize,
    /// The safety filter of the actor's feasibility penalty, when it is on.
    feasibility: Option<SafetyFilter>,
}

impl Trainer {
    /// The run's settings.
    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }

    fn normalised(&self, x: &[f64]) -> Vec<f32> {
        self.scale.normalise(x)
    }

    fn wire(&self, a: &[f32]) -> Value {
        let x = self.scale.to_env(a);
        let Space::Box { dtype, shape, .. } = &self.env.spec().action_space else { unreachable!("checked in new") };
        let dims: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
        Value::NdArray(encode_f64(*dtype, &dims, &x))
    }

    fn joints(&self, obs: &Value) -> Option<Vec<f64>> {
        self.joint_box.as_ref().and_then(|j| j.read(obs))
    }

    /// Runs one exploration episode, the training iterations, and the evaluation.
    pub fn episode(&mut self) -> Result<EpisodeMetrics, TrainError> {
        let mut m = EpisodeMetrics { episode: self.progress.episode, ..Default::default() };
        let seed = self.cfg.seed.wrapping_mul(1_000_003).wrapping_add(self.progress.episode);
        let first = timed(&mut m.time_env, || self.reset_env(seed))?;
        let mut stack = timed(&mut m.time_embed, || {
            self.encoder.latent(&first.obs).map(|z| Stack::start(&z, self.encoder.stack()))
        })?;
        let mut obs = first.obs;
        self.explorer.reset();
        let mut deviations = Vec::new();
        let mut episode: Vec<Transition> = Vec::new();
        let mut joints: Vec<Option<Vec<f64>>> = Vec::new();
        // With updates per step, each transition enters the buffer as it is made and training
        // runs between steps; otherwise the episode enters whole and training follows it.
        let per_step = self.cfg.updates_per_step.filter(|&n| n > 0);
        let (mut psi_total, mut updates) = (0.0, 0usize);
        // `None`: a restarted server took the episode with it (see `reconnect`).
        let last: Option<StepReply> = loop {
            let z = stack.state().to_vec();
            let q = self.joints(&obs);
            let (action, step_deviation) =
                timed(&mut m.time_plan, || self.act(&z, q.as_deref(), &mut m.filter_interventions))?;
            deviations.push(step_deviation);
            let Some(step) = timed(&mut m.time_env, || self.step_env(&self.wire(&action)))? else {
                if let Some(cut) = episode.last_mut() {
                    cut.truncated = true;
                    if per_step.is_some() {
                        self.replay.mark_last_truncated();
                    }
                }
                break None;
            };
            timed(&mut m.time_embed, || self.encoder.latent(&step.obs).map(|z| stack.push(&z)))?;
            let (r, terminated, truncated) = (step.reward as f32, step.terminated, step.truncated);
            episode.push(Transition { z, a: action, r, z_next: stack.state().to_vec(), terminated, truncated });
            m.explore_return += step.reward;
            joints.push(q);
            if let Some(n) = per_step {
                self.replay.push_with_joints(episode.last().expect("pushed"), joints[episode.len() - 1].as_deref());
                let now = self.progress.env_steps + episode.len() as u64;
                if let Some(loss) = timed(&mut m.time_learn, || self.train_iterations(n, now))? {
                    (psi_total, updates) = (psi_total + loss, updates + n);
                }
            }
            if terminated || truncated {
                break Some(step);
            }
            obs = step.obs;
        };
        (m.mean_plan_deviation, m.plan_start_outside, m.plan_deviation_inside, m.plan_start_shift) =
            deviation_stats(&deviations);
        m.psi_loss = match per_step {
            Some(_) => psi_total / updates.max(1) as f64,
            None => f64::NAN, // set by `finish` after the episode's training
        };
        self.finish(m, (&episode, &joints), last.as_ref(), per_step.is_none())
    }

    /// The explorer's action at state `z` (normalised units), through the safety filter when
    /// there is one, with its distance from π(z), whether the planner's start plan left the
    /// boxes, and how far repairing that start moved the first action.
    fn act(
        &mut self,
        z: &[f32],
        joints: Option<&[f64]>,
        interventions: &mut u64,
    ) -> Result<(Vec<f32>, StepDeviation), TrainError> {
        let ctx = StepContext { z, joints };
        let prop = self.explorer.propose(Nets { ddpg: &self.ddpg, psi: &self.psi }, &ctx)?;
        let deviation = crate::explore::action_distance(&prop.action, &prop.policy);
        let mut action = prop.action;
        if let (Some(filter), Some(q)) = (self.filter.as_mut(), joints) {
            let out = filter.filter(q, &self.scale.to_env(&action));
            *interventions += out.intervened as u64;
            action = self.normalised(&out.action);
        }
        Ok((action, (deviation, prop.start_outside, prop.start_shift)))
    }

    /// After an episode's last step: its Ψ error, the buffer (whole episodes only, so a run
    /// killed mid-episode leaves no partial one behind the checkpoint; each transition with the
    /// joints it started at), how it ended, the training iterations (`learn_after`) and the
    /// evaluation.
    fn finish(
        &mut self,
        mut m: EpisodeMetrics,
        (episode, joints): (&[Transition], &[Option<Vec<f64>>]),
        last: Option<&StepReply>,
        learn_after: bool,
    ) -> Result<EpisodeMetrics, TrainError> {
        (m.psi_error, m.psi_error_still) = (self.psi_error(episode)?, self.psi_error_still(episode));
        if learn_after {
            episode.iter().zip(joints).for_each(|(t, q)| self.replay.push_with_joints(t, q.as_deref()));
        }
        self.progress.env_steps += episode.len() as u64;
        match last {
            Some(last) => {
                m.explore_success = last.is_success();
                m.termination = last.termination().unwrap_or("").to_owned();
                m.violation = last.info.get("violation").and_then(Value::as_str).unwrap_or("").to_owned();
            }
            None => m.termination = INTERRUPTED.to_owned(),
        }
        self.progress.workspace_exits += (m.termination == "workspace") as u64;
        if learn_after {
            m.psi_loss = timed(&mut m.time_learn, || self.learn())?;
        }
        (m.eval_return, m.eval_success) = timed(&mut m.time_eval, || self.evaluate())?;
        m.env_steps = self.progress.env_steps;
        m.workspace_exits = self.progress.workspace_exits;
        self.progress.episode += 1;
        self.progress.wall_time = self.wall_at_start + self.session_start.elapsed().as_secs_f64();
        m.wall_time = self.progress.wall_time;
        Ok(m)
    }

    /// Ψ's `k`-step latent error along one episode ([`crate::dynamics::multistep_error`] at
    /// k = `psi_error_steps`, or the episode's length if shorter).
    pub fn psi_error(&self, episode: &[Transition]) -> Result<f64, TrainError> {
        let Some(last) = episode.last() else { return Ok(0.0) };
        let states: Vec<Vec<f32>> = episode.iter().map(|t| t.z.clone()).chain([last.z_next.clone()]).collect();
        let actions: Vec<Vec<f32>> = episode.iter().map(|t| t.a.clone()).collect();
        let k = self.cfg.psi_error_steps.min(episode.len());
        let errors = crate::dynamics::multistep_error(&self.psi, &[(&states, &actions)], k)?;
        Ok(errors.last().copied().unwrap_or(0.0))
    }

    /// The "no change" error beside [`Trainer::psi_error`]: ẑ_{t+k} = z_t, same k, same episode.
    pub fn psi_error_still(&self, episode: &[Transition]) -> f64 {
        let Some(last) = episode.last() else { return 0.0 };
        let states: Vec<Vec<f32>> = episode.iter().map(|t| t.z.clone()).chain([last.z_next.clone()]).collect();
        let actions: Vec<Vec<f32>> = episode.iter().map(|t| t.a.clone()).collect();
        let k = self.cfg.psi_error_steps.min(episode.len());
        let errors = crate::dynamics::still_error(&[(&states, &actions)], self.psi.config().latent, k);
        errors.last().copied().unwrap_or(0.0)
    }

    /// The per-episode training iterations (none before `warmup_steps` env steps, or with
    /// `updates_per_step`, which trains in [`Trainer::episode`]); returns Ψ's mean loss.
    pub fn learn(&mut self) -> Result<f64, TrainError> {
        if self.cfg.updates_per_step.is_some_and(|n| n > 0) {
            return Ok(0.0);
        }
        Ok(self.train_iterations(self.cfg.iterations, self.progress.env_steps)?.unwrap_or(0.0))
    }

    /// `n` training iterations (Ψ, critic, actor, r̂ for f_r+Q, targets) once `env_steps` have
    /// reached the warm-up and the buffer holds a batch; Ψ's mean loss, `None` when none ran.
    fn train_iterations(&mut self, n: usize, env_steps: u64) -> Result<Option<f64>, TrainError> {
        if self.replay.len() < self.cfg.batch || n == 0 || env_steps < self.cfg.warmup_steps {
            return Ok(None);
        }
        let latent = self.psi.config().latent;
        let state = self.psi.config().state();
        let v_critic = self.ddpg.config().critic == crate::ddpg::CriticKind::V;
        // Behaviour cloning and --demo-fraction read the demonstrations in the buffer's first
        // slots, which stay there until the ring wraps.
        let unwrapped = self.demo_transitions > 0 && self.replay.pushed() <= self.replay.len() as u64;
        let bc = self.cfg.bc_weight != 0.0 && unwrapped;
        let from_demos = match unwrapped {
            true => (self.cfg.demo_fraction * self.cfg.batch as f64).round() as usize,
            false => 0,
        };
        let mut total = 0.0;
        let unroll = self.cfg.psi_unroll;
        for _ in 0..n {
            let idx = self.replay.draw_batch(self.cfg.batch, from_demos, self.demo_transitions);
            let b = self.replay.batch_at(&idx, &Device::Cpu)?;
            let newest = b.z_next.narrow(1, state - latent, latent)?;
            total += match unroll {
                1 => self.psi.update(&b.z, &b.a, &newest)?,
                k => {
                    let later = self.replay.unroll_at(&idx, k, latent, &Device::Cpu)?;
                    self.psi.update_unrolled(&b.z, &b.a, &newest, &later)?
                }
            } as f64;
            let actor_turn = self.progress.updates % self.cfg.policy_delay == 0;
            let feasible = match actor_turn {
                true => self.feasible_targets(&b.z, &idx)?,
                false => None,
            };
            let psi = v_critic.then_some(&self.psi);
            self.ddpg.update_critic(&b, psi)?;
            if actor_turn {
                let demos = match bc {
                    true => {
                        let d = self.replay.sample_first(self.cfg.bc_batch, self.demo_transitions, &Device::Cpu)?;
                        Some(crate::ddpg::DemoBatch { z: d.z, a: d.a })
                    }
                    false => None,
                };
                self.ddpg.update_actor_with(&b.z, psi, demos.as_ref(), feasible.as_ref())?;
                self.ddpg.update_targets()?;
            }
            if self.objective == Objective::Rq {
                self.ddpg.update_reward(&b)?;
            }
            self.progress.updates += 1;
        }
        Ok(Some(total / n as f64))
    }

    /// Deterministic episodes with π; mean return and whether the last one succeeded.
    pub fn evaluate(&mut self) -> Result<(f64, bool), TrainError> {
        let (mut total, mut success) = (0.0, false);
        for k in 0..self.cfg.eval_episodes {
            let seed = 1_000_000_007u64.wrapping_add(self.progress.episode * 97 + k as u64);
            let (ret, ok) = self.policy_episode(seed)?;
            total += ret;
            success = ok;
        }
        Ok((total / self.cfg.eval_episodes.max(1) as f64, success))
    }

    /// One episode of the deterministic actor from a reset with `seed`: its return and success.
    /// With [`Trainer::set_reconnect`], an episode cut off by a restarted server is run again.
    pub fn policy_episode(&mut self, seed: u64) -> Result<(f64, bool), TrainError> {
        let mut first = None;
        loop {
            let mut total = 0.0;
            match self.run_policy(seed, |_, _, _, step| {
                total += step.reward;
                Ok(())
            }) {
                Ok(last) => return Ok((total, last.is_success())),
                Err(TrainError::Env(e)) if self.recover_within(&e, &mut first)? != reconnect::Recovery::Failed => {
                    continue
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Runs π deterministically from a reset with `seed`, showing `each` every step's state,
    /// π(z) as a tensor and as the action sent, and the reply; returns the last reply.
    fn run_policy(
        &mut self,
        seed: u64,
        mut each: impl FnMut(&Self, &Tensor, &Tensor, &StepReply) -> Result<(), TrainError>,
    ) -> Result<StepReply, TrainError> {
        let first = self.env.reset(Some(seed))?;
        let mut stack = Stack::start(&self.encoder.latent(&first.obs)?, self.encoder.stack());
        loop {
            let z = Tensor::from_vec(stack.state().to_vec(), (1, self.psi.config().state()), &Device::Cpu)?;
            let a = self.ddpg.act(&z)?;
            let step = self.step_through_timeouts(&self.wire(&a.flatten_all()?.to_vec1::<f32>()?))?;
            each(self, &z, &a, &step)?;
            stack.push(&self.encoder.latent(&step.obs)?);
            if step.terminated || step.truncated {
                return Ok(step);
            }
        }
    }

    /// Episodes run so far (also those of the sessions before a resume).
    pub fn episodes_done(&self) -> u64 {
        self.progress.episode
    }

    /// The normalised actions of a recorded episode's env-unit ones.
    pub fn normalise_actions(&self, actions: &[Vec<f64>]) -> Vec<Vec<f32>> {
        actions.iter().map(|a| self.normalised(a)).collect()
    }
}

/// Runs `f` and adds its wall time (seconds) to `slot`.
fn timed<T>(slot: &mut f64, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let out = f();
    *slot += t.elapsed().as_secs_f64();
    out
}

#[cfg(test)]
mod tests {
    use super::{deviation_stats, EpisodeMetrics};

    #[test]
    fn deviation_stats_split_the_steps_that_started_outside() {
        let steps = [
            (1.0, Some(true), Some(0.25)),
            (0.8, Some(true), Some(0.75)),
            (0.5, Some(false), None),
            (0.3, Some(false), None),
        ];
        let (mean, share, inside, shift) = deviation_stats(&steps);
        assert!((mean - 0.65).abs() < 1e-12 && share == 0.5 && (inside - 0.4).abs() < 1e-12 && shift == 0.5);
        let (mean, share, inside, shift) = deviation_stats(&[(0.2, None, None), (0.4, None, None)]);
        assert!((mean - 0.3).abs() < 1e-12 && share.is_nan() && inside.is_nan() && shift.is_nan());
        let (mean, share, inside, shift) = deviation_stats(&[(0.7, Some(true), Some(0.1))]);
        assert!((mean - 0.7).abs() < 1e-12 && share == 1.0 && inside.is_nan() && shift == 0.1);
        assert_eq!(deviation_stats(&[]).0, 0.0);
    }

    #[test]
    fn the_column_list_is_the_fields_in_order() {
        let v = serde_json::to_value(EpisodeMetrics::default()).unwrap();
        let fields: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(fields, EpisodeMetrics::COLUMNS);
    }
}
