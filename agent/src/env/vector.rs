//! The instances of a vectorised server (`envserver serve --num-envs N`, PROTOCOL.md §9) driven
//! together: one Zenoh session, one client id (so one lease token for every instance), a reset
//! per instance and one `step_batch` query for the steps of many.
//!
//! A Zenoh query costs ~60–70 µs on loopback whatever it carries; a batch of N steps pays it
//! once. Each item of a batch is the step its instance would have taken alone: its result is
//! that step's reply or error, and retrying a batch is as safe as retrying its steps.

use std::time::Duration;

use tokio::runtime::Runtime;

use super::client::{client_id, client_runtime, fetch_spec, open_session, secs, wait_alive, AsyncZenohEnv, Requester};
use super::{
    AcquireReply, BatchStep, ClientConfig, EnvError, EnvSpec, Reset, StepBatchReply, StepBatchRequest, StepReply,
    Value, PROTOCOL_VERSION,
};

/// A vectorised server's N instances.
pub struct VecEnv {
    envs: Vec<AsyncZenohEnv>,
    batch: Requester,
    spec: EnvSpec,
    deadline: Duration,
    _alive_sub: zenoh::pubsub::Subscriber<()>,
    rt: Runtime,
}

impl VecEnv {
    /// Connects to the vectorised server at `prefix` (its instances are `<prefix>/<i>`).
    pub fn connect(prefix: &str, config: ClientConfig) -> Result<Self, EnvError> {
        let rt = client_runtime()?;
        let prefix = prefix.trim_end_matches('/').to_owned();
        let client_id = client_id(&config);
        let (envs, batch, spec, sub) = rt.block_on(async {
            let session = open_session(&config).await?;
            let (batch, sub) = Requester::watching(session.clone(), &prefix, config.retries).await?;
            wait_alive(&batch, &config).await?;
            let spec = fetch_spec(&batch, &config).await?;
            let n = spec.metadata.get("num_envs").and_then(Value::as_i64).filter(|&n| n > 0).ok_or_else(|| {
                EnvError::Usage(format!(
                    "{prefix} is not a vectorised server (its spec has no metadata.num_envs); \
                     serve it with --num-envs N or connect with ZenohEnv"
                ))
            })?;
            let mut envs = Vec::with_capacity(n as usize);
            for i in 0..n {
                let env = AsyncZenohEnv::on_session(
                    session.clone(),
                    &format!("{prefix}/{i}"),
                    client_id.clone(),
                    config.clone(),
                )
                .await?;
                envs.push(env);
            }
            Ok::<_, EnvError>((envs, batch, spec, sub))
        })?;
        let deadline = secs(spec.timeouts.step_s).saturating_add(config.grace);
        Ok(Self { envs, batch, spec, deadline, _alive_sub: sub, rt })
    }

    /// How many instances the server has.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are none (never, for a connected server).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The common spec (`metadata.num_envs` = [`VecEnv::len`]).
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Instance `i`'s `(episode, t)`, once reset.
    pub fn position(&self, i: usize) -> Option<(u64, u64)> {
        self.envs[i].position()
    }

    /// Takes control of every instance (one lease token for all).
    pub fn acquire_all(&mut self) -> Result<Vec<AcquireReply>, EnvError> {
        let envs = &mut self.envs;
        self.rt.block_on(async {
            let mut replies = Vec::with_capacity(envs.len());
            for env in envs.iter_mut() {
                replies.push(env.acquire().await?);
            }
            Ok(replies)
        })
    }

    /// Starts an episode of instance `i` (acquiring it first if needed).
    pub fn reset(&mut self, i: usize, seed: Option<u64>) -> Result<Reset, EnvError> {
        let env = &mut self.envs[i];
        self.rt.block_on(env.reset(seed, None))
    }

    /// One step of instance `i` by its own `step` query (no batch): the baseline a batch beats.
    pub fn step_one(&mut self, i: usize, action: Value) -> Result<StepReply, EnvError> {
        let env = &mut self.envs[i];
        self.rt.block_on(env.step(action))
    }

    /// One step of each named instance in one query; results in the order given. A batch the
    /// server refuses as a whole (or that gets no reply) is the outer error.
    pub fn step(&mut self, actions: Vec<(usize, Value)>) -> Result<Vec<Result<StepReply, EnvError>>, EnvError> {
        let mut steps = Vec::with_capacity(actions.len());
        let mut lease = None;
        for (i, action) in actions {
            let env = self.envs.get(i).ok_or_else(|| EnvError::Usage(format!("no instance {i} of {}", self.len())))?;
            let (episode, t, l) = env.next_step()?;
            if lease.as_ref().is_some_and(|held| *held != l) {
                return Err(EnvError::Usage(format!("instance {i} is held under another lease; acquire_all first")));
            }
            lease = Some(l);
            steps.push(BatchStep { i: i as u64, episode, t, action });
        }
        let Some(lease) = lease else { return Ok(Vec::new()) };
        let order: Vec<usize> = steps.iter().map(|s| s.i as usize).collect();
        let msg = StepBatchRequest { v: PROTOCOL_VERSION, lease, steps };
        let reply: StepBatchReply = self.rt.block_on(self.batch.request("step_batch", &msg, self.deadline))?;
        if reply.results.len() != order.len() || reply.results.iter().zip(&order).any(|(r, &i)| r.i as usize != i) {
            return Err(EnvError::Decode("step_batch results do not match the steps sent".into()));
        }
        Ok(reply
            .results
            .into_iter()
            .zip(order)
            .map(|(r, i)| {
                let result = match (r.reply, r.error) {
                    (Some(reply), None) => Ok(reply),
                    (None, Some(error)) => Err(EnvError::from_reply(error)),
                    _ => Err(EnvError::Decode(format!("step_batch result {i}: exactly one of reply and error"))),
                };
                self.envs[i].took_step(result)
            })
            .collect())
    }
}
