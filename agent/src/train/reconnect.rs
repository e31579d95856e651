//! Training through an env server that dies (`agent train --reconnect SECONDS`).
//!
//! When the server's liveliness token vanishes (or a request goes unanswered), the trainer waits
//! for the server to come back instead of stopping. What happens next depends on the boot id and
//! on whether the server still holds this client's lease and episode:
//! - the same boot, lease and episode (a short network blip): the unanswered request is sent
//!   again; the protocol's exactly-once rules make a repeated step safe (the server answers a
//!   repeated `(episode, t)` from its cache). A repeated reset starts one more episode, which
//!   loses nothing. A server that stays alive but answers nothing for the whole `--reconnect`
//!   wait (a hung env) stops training with an error instead of being retried for ever;
//! - a new boot (a restart), or the same server that dropped the lease (a blip long enough for
//!   it to see this client's token vanish): the episode is gone. The transitions already received
//!   are kept, the last one marked truncated (the episode was cut off, not ended, so it
//!   bootstraps), and the episode's row says `termination = "interrupted"`. Training and
//!   evaluation go on against the new server, so the replay buffer loses and repeats nothing.
//!   The step that was in flight when the server died is not stored: its reply, and with it the
//!   observation it led to, never arrived.
//!
//! An evaluation episode cut off by a restart is run again from its seed (it stores nothing).
//!
//! A step that runs past the env's `timeouts.step_s` is answered `timeout` while the server goes
//! on stepping (PROTOCOL.md §8). The trainer asks for the same `(episode, t)` again, up to
//! [`Trainer::set_step_retries`] times; the server answers the repeat from its step cache.

use std::time::{Duration, Instant};

use super::{TrainError, Trainer};
use crate::env::{EnvError, ErrorCode, Reset, StepReply, Value};

/// What became of the server after a failed request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Recovery {
    /// Not a lost server, or no `--reconnect`: the error stands.
    Failed,
    /// The same server answers again: repeat the request.
    Same,
    /// A restarted server: the episode is gone.
    Restarted,
}

impl Trainer {
    /// How long to wait for a vanished server to come back; `None` (the default) stops training
    /// with [`EnvError::ServerGone`] instead.
    pub fn set_reconnect(&mut self, wait: Option<Duration>) {
        self.reconnect = wait;
    }

    /// How many times a step answered `timeout` is asked for again before training stops (5 by
    /// default).
    pub fn set_step_retries(&mut self, n: u32) {
        self.step_retries = n;
    }

    /// Waits for the server after `e` when `e` means it went away and `--reconnect` is on.
    pub(super) fn recover(&mut self, e: &EnvError) -> Result<Recovery, TrainError> {
        let Some(wait) = self.reconnect else { return Ok(Recovery::Failed) };
        if !matches!(e, EnvError::ServerGone { .. } | EnvError::NoReply { .. }) {
            return Ok(Recovery::Failed);
        }
        let prefix = self.env.inner().prefix().to_owned();
        eprintln!(
            "agent: env server {prefix} lost ({e}); waiting up to {:.0} s for it (--reconnect)",
            wait.as_secs_f64()
        );
        let since = Instant::now();
        let (obs, act) = (self.env.spec().observation_space.clone(), self.env.spec().action_space.clone());
        let restarted = self.env.wait_for_server(wait).map_err(|w| {
            TrainError::Config(format!(
                "env server {prefix} did not come back within {:.0} s ({w}); restart it and continue with --resume",
                wait.as_secs_f64()
            ))
        })?;
        if self.env.spec().observation_space != obs || self.env.spec().action_space != act {
            return Err(TrainError::Config(format!(
                "the env server back at {prefix} serves other spaces than before; stop it and serve the run's env"
            )));
        }
        let how = if restarted {
            "restarted or dropped this agent's lease; its episode is lost, training goes on"
        } else {
            "the same server"
        };
        eprintln!("agent: env server {prefix} back after {:.1} s ({how})", since.elapsed().as_secs_f64());
        Ok(if restarted { Recovery::Restarted } else { Recovery::Same })
    }

    /// `recover`, but a server that keeps coming back as `Same` without ever answering (alive,
    /// yet hung) fails once the `--reconnect` wait has passed since `first` failure.
    pub(super) fn recover_within(&mut self, e: &EnvError, first: &mut Option<Instant>) -> Result<Recovery, TrainError> {
        let since = *first.get_or_insert_with(Instant::now);
        let how = self.recover(e)?;
        let wait = self.reconnect.unwrap_or_default();
        if how == Recovery::Same && since.elapsed() > wait {
            return Err(TrainError::Config(format!(
                "env server {} is alive but has answered nothing for {:.0} s ({e}); check the env (a hung step or render), restart it and continue with --resume",
                self.env.inner().prefix(),
                since.elapsed().as_secs_f64()
            )));
        }
        Ok(how)
    }

    /// Resets with `seed`, waiting through lost servers.
    pub(super) fn reset_env(&mut self, seed: u64) -> Result<Reset, TrainError> {
        let mut first = None;
        loop {
            match self.env.reset(Some(seed)) {
                Ok(r) => return Ok(r),
                Err(e) if self.recover_within(&e, &mut first)? != Recovery::Failed => continue,
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// Steps with `action`; `None` when a restarted server took the episode with it.
    pub(super) fn step_env(&mut self, action: &Value) -> Result<Option<StepReply>, TrainError> {
        let mut first = None;
        loop {
            match self.step_through_timeouts(action) {
                Ok(s) => return Ok(Some(s)),
                // The lease went between the check in `recover` and the repeated step.
                Err(TrainError::Env(e))
                    if first.is_some() && matches!(e.code(), Some(ErrorCode::NoLease | ErrorCode::NotReset)) =>
                {
                    return Ok(None)
                }
                Err(TrainError::Env(e)) => match self.recover_within(&e, &mut first)? {
                    Recovery::Same => continue,
                    Recovery::Restarted => return Ok(None),
                    Recovery::Failed => return Err(e.into()),
                },
                Err(e) => return Err(e),
            }
        }
    }

    /// Steps with `action`, asking again for a step answered `timeout` (the server's step cache
    /// answers the repeat once the step is done).
    pub(super) fn step_through_timeouts(&mut self, action: &Value) -> Result<StepReply, TrainError> {
        let mut slow = 0;
        loop {
            match self.env.step(action.clone()) {
                Err(e) if e.code() == Some(ErrorCode::Timeout) => {
                    slow += 1;
                    self.slow_step(slow)?;
                }
                reply => return Ok(reply?),
            }
        }
    }

    /// The `n`-th `timeout` of one step in a row: goes on (the repeat waits on the same step) or,
    /// past the retries, stops with what to change.
    fn slow_step(&mut self, n: u32) -> Result<(), TrainError> {
        let step_s = self.env.spec().timeouts.step_s;
        let prefix = self.env.inner().prefix().to_owned();
        if n > self.step_retries {
            return Err(TrainError::Config(format!(
                "a step of {prefix} was still running after {n} × the env's step timeout ({step_s} s each); serve it with a larger --step-timeout (or pass a larger --step-retries) and continue with --resume"
            )));
        }
        eprintln!(
            "agent: a step of {prefix} ran past the env's step timeout ({step_s} s); asking for it again ({n} of {})",
            self.step_retries
        );
        Ok(())
    }
}
