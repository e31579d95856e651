//! Several env servers driven at once from one process (`agent bench fleet`): each step sends one
//! query to every server and waits for all of them together, so K servers whose envs take time
//! per step (physics, a robot) give about K times the transitions per second of one.
//!
//! Servers may be plain or instances of vectorised ones (`<prefix>/<i>`), on this host or behind a
//! router; each keeps its own lease, episode and exactly-once state.

use futures::future::join_all;
use tokio::runtime::Runtime;

use super::client::{check_names, client_id, client_runtime, open_session, AsyncZenohEnv};
use super::{ClientConfig, EnvError, EnvSpec, Reset, StepReply, Value};

/// Env servers stepped together.
pub struct Fleet {
    envs: Vec<AsyncZenohEnv>,
    rt: Runtime,
}

impl Fleet {
    /// Connects to every prefix (all reachable through `config`'s endpoints).
    pub fn connect(prefixes: &[String], config: ClientConfig) -> Result<Self, EnvError> {
        if prefixes.is_empty() {
            return Err(EnvError::Usage("a fleet needs at least one env prefix".into()));
        }
        let rt = client_runtime()?;
        // One session for all servers, joined one after another: several Zenoh sessions opened
        // at once on this small runtime could stall for good, and a fleet must fail, not hang.
        let client_id = client_id(&config);
        for prefix in prefixes {
            check_names(prefix, &client_id)?;
        }
        let per_server = config.connect_timeout.saturating_add(config.control_timeout.saturating_mul(2));
        let envs = rt.block_on(async {
            let session = tokio::time::timeout(per_server, open_session(&config))
                .await
                .map_err(|_| not_found(&prefixes[0], per_server, &config))??;
            let mut envs = Vec::with_capacity(prefixes.len());
            for prefix in prefixes {
                let join = AsyncZenohEnv::on_session(session.clone(), prefix, client_id.clone(), config.clone());
                let env = tokio::time::timeout(per_server, join)
                    .await
                    .map_err(|_| not_found(prefix, per_server, &config))??;
                envs.push(env);
            }
            Ok::<_, EnvError>(envs)
        })?;
        Ok(Self { envs, rt })
    }

    /// How many servers.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are none (never, once connected).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Server `i`'s spec.
    pub fn spec(&self, i: usize) -> &EnvSpec {
        self.envs[i].spec()
    }

    /// Resets every server at once, server `i` with `seeds[i]` (one seed per server).
    pub fn reset_all(&mut self, seeds: &[Option<u64>]) -> Result<Vec<Result<Reset, EnvError>>, EnvError> {
        if seeds.len() != self.envs.len() {
            return Err(EnvError::Usage(format!(
                "{} seeds for {} servers; give one per server",
                seeds.len(),
                self.envs.len()
            )));
        }
        let resets = self.envs.iter_mut().zip(seeds).map(|(env, &seed)| env.reset(seed, None));
        Ok(self.rt.block_on(join_all(resets)))
    }

    /// Resets server `i`.
    pub fn reset(&mut self, i: usize, seed: Option<u64>) -> Result<Reset, EnvError> {
        let env = &mut self.envs[i];
        self.rt.block_on(env.reset(seed, None))
    }

    /// One step of each named server, all in flight together; results in the order given.
    pub fn step(&mut self, actions: Vec<(usize, Value)>) -> Result<Vec<Result<StepReply, EnvError>>, EnvError> {
        let mut slots: Vec<Option<Value>> = vec![None; self.envs.len()];
        let order: Vec<usize> = actions.iter().map(|(i, _)| *i).collect();
        for (i, action) in actions {
            let slot =
                slots.get_mut(i).ok_or_else(|| EnvError::Usage(format!("no server {i} of {}", self.envs.len())))?;
            if slot.replace(action).is_some() {
                return Err(EnvError::Usage(format!("server {i} named twice in one fleet step")));
            }
        }
        let steps = self.envs.iter_mut().zip(slots).filter_map(|(env, a)| a.map(|a| env.step(a)));
        let mut by_server: Vec<Option<Result<StepReply, EnvError>>> = vec![];
        let done = self.rt.block_on(join_all(steps));
        let mut done = done.into_iter();
        let mut named: Vec<usize> = order.clone();
        named.sort_unstable();
        by_server.resize_with(self.envs.len(), || None);
        for i in named {
            by_server[i] = done.next();
        }
        Ok(order.into_iter().map(|i| by_server[i].take().expect("one result per named server")).collect())
    }
}

fn not_found(prefix: &str, waited: std::time::Duration, config: &ClientConfig) -> EnvError {
    EnvError::NotFound { prefix: prefix.to_owned(), waited_s: waited.as_secs_f64(), connect: config.connect.clone() }
}
