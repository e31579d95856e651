//! Diagnostics of a trained run: where the learned pieces stand on the run's own data.
//!
//! Written for the question "why does the deterministic policy leave the workspace": is Ψ
//! any better than predicting "no change" on the episodes the agent itself collected, what the
//! critic thinks of the states that ended episodes (a success, a workspace exit, a time limit),
//! how much value the actor claims over the actions actually taken (a large claimed gain while the
//! policy fails is a critic or Ψ being exploited), and whether π sits at the action bounds.

use candle_core::{Device, Tensor};

use super::{TrainError, Trainer};
use crate::ddpg::CriticKind;
use crate::replay::Transition;

/// How a stored transition ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Terminal with a positive reward (the twin's success).
    TerminalPositive,
    /// Terminal with a negative reward (the twin's workspace exit).
    TerminalNegative,
    /// Terminal with reward 0.
    TerminalZero,
    /// Cut by the time limit.
    TimeLimit,
    /// Inside an episode.
    Running,
}

impl Outcome {
    /// Every outcome, in the order [`Diagnosis::values`] lists them.
    pub const ALL: [Outcome; 5] =
        [Self::TerminalPositive, Self::TerminalNegative, Self::TerminalZero, Self::TimeLimit, Self::Running];

    /// The outcome of one transition.
    pub fn of(t: &Transition) -> Self {
        match (t.terminated, t.truncated) {
            (true, _) if t.r > 0.0 => Self::TerminalPositive,
            (true, _) if t.r < 0.0 => Self::TerminalNegative,
            (true, _) => Self::TerminalZero,
            (false, true) => Self::TimeLimit,
            _ => Self::Running,
        }
    }

    /// A short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::TerminalPositive => "terminal, r > 0",
            Self::TerminalNegative => "terminal, r < 0",
            Self::TerminalZero => "terminal, r = 0",
            Self::TimeLimit => "time limit",
            Self::Running => "within episode",
        }
    }
}

/// Mean and count of one group.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Group {
    /// Mean of the values.
    pub mean: f64,
    /// Values in the group.
    pub n: usize,
}

/// What [`Trainer::diagnose`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnosis {
    /// Episodes read from the replay buffer.
    pub episodes: usize,
    /// Transitions read.
    pub transitions: usize,
    /// Ψ's k-step latent error on those episodes, k = 1..K.
    pub psi_error: Vec<f64>,
    /// The error of predicting "no change" on the same episodes.
    pub still_error: Vec<f64>,
    /// The critic's value of each transition by [`Outcome`] (order of [`Outcome::ALL`]): V of the
    /// state reached for a V critic, Q(z, a) for a Q critic.
    pub values: Vec<(Outcome, Group)>,
    /// Mean Q(z, π(z)) − Q(z, a) over the transitions (Q(z, a) = V(Ψ(z, a)) with a V critic): the
    /// value the actor claims over what was done.
    pub actor_gain: f64,
    /// V critic only: mean V(Ψ(z, a)) − V(z′) over the transitions, how far the critic's value
    /// of Ψ's prediction strays from its value of the state actually reached (0 for a Q critic).
    pub psi_value_gap: f64,
    /// Fraction of π(z)'s components within 0.05 of ±1.
    pub saturation: f64,
    /// Mean |π(z)| component.
    pub mean_abs_action: f64,
}

/// One step of a deterministic episode, as [`Trainer::policy_trace`] records it.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceStep {
    /// π(z), normalised.
    pub action: Vec<f32>,
    /// Q(z, π(z)) (V(Ψ(z, π(z))) with a V critic).
    pub value: f64,
    /// The reward received.
    pub reward: f64,
    /// `info.termination` at the episode's end.
    pub termination: Option<String>,
    /// `info.violation` at the episode's end.
    pub violation: Option<String>,
}

const CHUNK: usize = 4096;

/// An episode's states and actions, as [`crate::dynamics::Trajectory`] borrows them.
type OwnedTrajectory = (Vec<Vec<f32>>, Vec<Vec<f32>>);

impl Trainer {
    /// Reads the newest `max_episodes` whole episodes in the replay buffer and measures Ψ, the
    /// critic and the actor on them (see the module's docs). `k` is Ψ's longest unroll.
    pub fn diagnose(&self, max_episodes: usize, k: usize) -> Result<Diagnosis, TrainError> {
        // Only the newest episodes are copied out: walk back over `max_episodes` episode ends
        // (the newest transition ends the newest episode, as whole episodes are pushed).
        let ends: Vec<usize> =
            (0..self.replay.len()).rev().filter(|&i| self.replay.ends_episode(i)).take(max_episodes + 1).collect();
        let from = if ends.len() > max_episodes { ends[max_episodes] + 1 } else { 0 };
        let all: Vec<Transition> = (from..self.replay.len()).map(|i| self.replay.get(i)).collect();
        let mut episodes: Vec<&[Transition]> = Vec::new();
        let mut start = 0;
        for (i, t) in all.iter().enumerate() {
            if t.terminated || t.truncated {
                episodes.push(&all[start..=i]);
                start = i + 1;
            }
        }
        let trajectories: Vec<OwnedTrajectory> = episodes
            .iter()
            .map(|e| {
                let states = e.iter().map(|t| t.z.clone()).chain([e[e.len() - 1].z_next.clone()]).collect();
                (states, e.iter().map(|t| t.a.clone()).collect())
            })
            .collect();
        let views: Vec<crate::dynamics::Trajectory<'_>> =
            trajectories.iter().map(|(s, a)| (s.as_slice(), a.as_slice())).collect();
        let psi_error = crate::dynamics::multistep_error(&self.psi, &views, k)?;
        let still_error = crate::dynamics::still_error(&views, self.psi.config().latent, k);

        let rows: Vec<&Transition> = episodes.iter().flat_map(|e| e.iter()).collect();
        let (state, m) = (self.psi.config().state(), self.psi.config().action);
        let v_critic = self.ddpg.config().critic == CriticKind::V;
        let psi = v_critic.then_some(&self.psi);
        let mut sums = vec![Group::default(); Outcome::ALL.len()];
        let (mut gain, mut gap, mut saturated, mut abs) = (0.0, 0.0, 0usize, 0.0);
        for chunk in rows.chunks(CHUNK) {
            let n = chunk.len();
            let z = Tensor::from_vec(chunk.iter().flat_map(|t| t.z.clone()).collect(), (n, state), &Device::Cpu)?;
            let a = Tensor::from_vec(chunk.iter().flat_map(|t| t.a.clone()).collect(), (n, m), &Device::Cpu)?;
            let taken = self.ddpg.q(&z, &a, psi)?.flatten_all()?.to_vec1::<f32>()?;
            let value = if v_critic {
                let z_next =
                    Tensor::from_vec(chunk.iter().flat_map(|t| t.z_next.clone()).collect(), (n, state), &Device::Cpu)?;
                let v = self.ddpg.v(&z_next)?.flatten_all()?.to_vec1::<f32>()?;
                gap += taken.iter().zip(&v).map(|(p, v)| (p - v) as f64).sum::<f64>();
                v
            } else {
                taken.clone()
            };
            let pi = self.ddpg.act(&z)?;
            let claimed = self.ddpg.q(&z, &pi, psi)?.flatten_all()?.to_vec1::<f32>()?;
            let pi = pi.flatten_all()?.to_vec1::<f32>()?;
            for (t, v) in chunk.iter().zip(&value) {
                let g = &mut sums[Outcome::ALL.iter().position(|&o| o == Outcome::of(t)).expect("listed")];
                g.mean += *v as f64;
                g.n += 1;
            }
            gain += claimed.iter().zip(&taken).map(|(c, t)| (c - t) as f64).sum::<f64>();
            saturated += pi.iter().filter(|x| x.abs() > 0.95).count();
            abs += pi.iter().map(|x| x.abs() as f64).sum::<f64>();
        }
        for g in &mut sums {
            g.mean /= g.n.max(1) as f64;
        }
        let n = rows.len().max(1) as f64;
        Ok(Diagnosis {
            episodes: episodes.len(),
            transitions: rows.len(),
            psi_error,
            still_error,
            values: Outcome::ALL.into_iter().zip(sums).collect(),
            actor_gain: gain / n,
            psi_value_gap: gap / n,
            saturation: saturated as f64 / (n * m as f64),
            mean_abs_action: abs / (n * m as f64),
        })
    }

    /// One deterministic episode of π from a reset with `seed`, step by step.
    pub fn policy_trace(&mut self, seed: u64) -> Result<Vec<TraceStep>, TrainError> {
        let v_critic = self.ddpg.config().critic == CriticKind::V;
        let mut out = Vec::new();
        self.run_policy(seed, |t, z, a, step| {
            let psi = v_critic.then_some(&t.psi);
            let value = t.ddpg.q(z, a, psi)?.flatten_all()?.to_vec1::<f32>()?[0] as f64;
            let done = step.terminated || step.truncated;
            let text = |k: &str| step.info.get(k).and_then(crate::env::Value::as_str).map(str::to_owned);
            out.push(TraceStep {
                action: a.flatten_all()?.to_vec1::<f32>()?,
                value,
                reward: step.reward,
                termination: if done { text("termination") } else { None },
                violation: if done { text("violation") } else { None },
            });
            Ok(())
        })?;
        Ok(out)
    }
}
