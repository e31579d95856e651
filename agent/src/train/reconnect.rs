//! Training through an env server that dies (`agent train --reconnect SECONDS`).
//!
//! When the server's liveliness token vanishes (or a request goes unanswered), the trainer waits
//! for the server to come back instead of stopping. What happens next depends on the boot id:
//! - the same boot (a network blip): the unanswered request is sent again; the protocol's
//!   exactly-once rules make a repeated reset or step safe;
//! - a new boot (a restart): the episode died with the server. The transitions already received
//!   are kept, the last one marked truncated (the episode was cut off, not ended, so it
//!   bootstraps), and the episode's row says `termination = "interrupted"`. Training and
//!   evaluation go on against the new server, so the replay buffer loses and repeats nothing.
//!   The step that was in flight when the server died is not stored: its reply, and with it the
//!   observation it led to, never arrived.
//!
//! An evaluation episode cut off by a restart is run again from its seed (it stores nothing).

use std::time::{Duration, Instant};

use super::{TrainError, Trainer};
use crate::env::{EnvError, Reset, StepReply, Value};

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
        let how = if restarted { "restarted; its episode is lost, training goes on" } else { "the same server" };
        eprintln!("agent: env server {prefix} back after {:.1} s ({how})", since.elapsed().as_secs_f64());
        Ok(if restarted { Recovery::Restarted } else { Recovery::Same })
    }

    /// Resets with `seed`, waiting through lost servers.
    pub(super) fn reset_env(&mut self, seed: u64) -> Result<Reset, TrainError> {
        loop {
            match self.env.reset(Some(seed)) {
                Ok(r) => return Ok(r),
                Err(e) if self.recover(&e)? != Recovery::Failed => continue,
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// Steps with `action`; `None` when a restarted server took the episode with it.
    pub(super) fn step_env(&mut self, action: &Value) -> Result<Option<StepReply>, TrainError> {
        loop {
            match self.env.step(action.clone()) {
                Ok(s) => return Ok(Some(s)),
                Err(e) => match self.recover(&e)? {
                    Recovery::Same => continue,
                    Recovery::Restarted => return Ok(None),
                    Recovery::Failed => return Err(e.into()),
                },
            }
        }
    }
}
