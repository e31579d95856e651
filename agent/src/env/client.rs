//! The Zenoh client of an env server, with a Gymnasium-shaped API.
//!
//! [`AsyncZenohEnv`] is the async core; [`ZenohEnv`] wraps it with its own multi-thread tokio
//! runtime for blocking use (zenoh panics on a current-thread runtime). Both hold a liveliness
//! token `<prefix>/clients/<id>` so a crashed agent frees the env at once, renew their lease in
//! the background, retry a request that got no reply with the same `rid` / `(episode, t)` (the
//! server's exactly-once rules make that safe), and watch the server's `<prefix>/alive` token so
//! a vanished server is [`EnvError::ServerGone`] within seconds instead of a hang.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use rand::Rng;
use serde::de::DeserializeOwned;
use serde::Serialize;
use tokio::sync::watch;
use zenoh::bytes::Encoding;
use zenoh::liveliness::LivelinessToken;
use zenoh::query::ConsolidationMode;
use zenoh::sample::SampleKind;
use zenoh::Session;

use super::config::ClientConfig;
use super::error::{EnvError, ErrorCode, ErrorReply};
use super::protocol::*;
use super::value::{Map, Value};

/// The first observation of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Reset {
    /// The observation.
    pub obs: Value,
    /// The env's info.
    pub info: Map,
}

/// The payload encoding of every message.
pub const MSGPACK: &str = "application/msgpack";

/// A random id of `n` hex digits.
pub fn random_hex(n: usize) -> String {
    let mut rng = rand::rng();
    (0..n).map(|_| char::from_digit(rng.random_range(0..16), 16).unwrap()).collect()
}

/// The multi-thread runtime a blocking client drives its Zenoh session on (Zenoh needs one).
pub(crate) fn client_runtime() -> Result<tokio::runtime::Runtime, EnvError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| EnvError::Zenoh(format!("cannot start a tokio runtime: {e}")))
}

/// `config`'s client id, or a fresh random one.
pub(crate) fn client_id(config: &ClientConfig) -> String {
    config.client_id.clone().unwrap_or_else(|| format!("agent-{}", random_hex(12)))
}

/// Whether `id` can be a client id (it names a liveliness key chunk).
pub fn valid_client_id(id: &str) -> bool {
    (1..=64).contains(&id.len()) && id.bytes().all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b))
}

/// Sends requests to one env prefix and turns replies into typed results.
#[derive(Clone)]
pub(crate) struct Requester {
    session: Session,
    prefix: String,
    alive: watch::Receiver<bool>,
    retries: u32,
}

impl Requester {
    /// A requester at `prefix` that follows the server's `<prefix>/alive` token.
    pub(crate) async fn watching(
        session: Session,
        prefix: &str,
        retries: u32,
    ) -> Result<(Self, zenoh::pubsub::Subscriber<()>), EnvError> {
        let (tx, alive) = watch::channel(false);
        let sub = session
            .liveliness()
            .declare_subscriber(format!("{prefix}/alive"))
            .history(true)
            .callback(move |s| {
                let _ = tx.send(s.kind() == SampleKind::Put);
            })
            .await?;
        Ok((Self { session, prefix: prefix.to_owned(), alive, retries }, sub))
    }

    pub(crate) async fn request<Req: Serialize, Rep: DeserializeOwned>(
        &self,
        verb: &str,
        req: &Req,
        deadline: Duration,
    ) -> Result<Rep, EnvError> {
        let key = format!("{}/{verb}", self.prefix);
        let payload = encode(req);
        let mut attempts = 0;
        loop {
            attempts += 1;
            match self.raw(&key, &payload, deadline).await {
                Ok(bytes) => return decode(&bytes),
                // A lost reply (or no queryable yet): the same request again is safe.
                Err(EnvError::NoReply { .. }) if attempts <= self.retries => continue,
                Err(EnvError::NoReply { waited_s, .. }) => return Err(EnvError::NoReply { key, waited_s, attempts }),
                Err(e) => return Err(e),
            }
        }
    }

    /// One query: the reply's payload, a typed protocol error, `ServerGone` or `NoReply`.
    async fn raw(&self, key: &str, payload: &[u8], deadline: Duration) -> Result<Vec<u8>, EnvError> {
        let mut alive = self.alive.clone();
        if !*alive.borrow_and_update() {
            return Err(self.gone());
        }
        let started = tokio::time::Instant::now();
        let replies = self
            .session
            .get(key)
            .payload(payload.to_vec())
            .encoding(Encoding::from(MSGPACK))
            .consolidation(ConsolidationMode::None)
            .timeout(deadline)
            .await?;
        let reply = tokio::select! {
            reply = replies.recv_async() => reply.ok(),
            gone = alive.wait_for(|a| !*a) => {
                drop(gone);
                return Err(self.gone());
            }
        };
        match reply {
            Some(reply) => match reply.into_result() {
                Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
                Err(err) => Err(EnvError::from_reply(decode::<ErrorReply>(&err.payload().to_bytes())?)),
            },
            None => {
                // No reply before the deadline can mean no queryable answered: the server may
                // have just died, and its token's withdrawal may still be on its way.
                let left = deadline.saturating_sub(started.elapsed()).min(Duration::from_secs(2));
                let gone = tokio::time::timeout(left, alive.wait_for(|a| !*a)).await.is_ok();
                match gone {
                    true => Err(self.gone()),
                    false => {
                        Err(EnvError::NoReply { key: key.to_owned(), waited_s: deadline.as_secs_f64(), attempts: 1 })
                    }
                }
            }
        }
    }

    fn gone(&self) -> EnvError {
        EnvError::ServerGone { prefix: self.prefix.clone() }
    }
}

/// Lease state shared with the renewal task.
#[derive(Debug, Default)]
struct Held {
    lease: Option<String>,
}

/// Async client of one env (see the module docs).
pub struct AsyncZenohEnv {
    req: Requester,
    client_id: String,
    config: ClientConfig,
    spec: EnvSpec,
    held: Arc<Mutex<Held>>,
    episode: Option<u64>,
    t: u64,
    ended: bool,
    renew: Option<tokio::task::JoinHandle<()>>,
    _token: LivelinessToken,
    _alive_sub: zenoh::pubsub::Subscriber<()>,
}

impl AsyncZenohEnv {
    /// Opens a Zenoh session, waits for the server's liveliness token and fetches the spec.
    pub async fn connect(prefix: &str, config: ClientConfig) -> Result<Self, EnvError> {
        let client_id = client_id(&config);
        check_names(prefix, &client_id)?;
        let session = open_session(&config).await?;
        Self::on_session(session, prefix, client_id, config).await
    }

    /// Like [`AsyncZenohEnv::connect`] on an open session (the instances of a vectorised server
    /// share one), as client `client_id`.
    pub(crate) async fn on_session(
        session: Session,
        prefix: &str,
        client_id: String,
        config: ClientConfig,
    ) -> Result<Self, EnvError> {
        let prefix = prefix.trim_end_matches('/').to_owned();
        let (req, alive_sub) = Requester::watching(session, &prefix, config.retries).await?;
        let token = req.session.liveliness().declare_token(format!("{prefix}/clients/{client_id}")).await?;
        wait_alive(&req, &config).await?;
        let spec = fetch_spec(&req, &config).await?;
        Ok(Self {
            req,
            client_id,
            config,
            spec,
            held: Arc::default(),
            episode: None,
            t: 0,
            ended: false,
            renew: None,
            _token: token,
            _alive_sub: alive_sub,
        })
    }

    /// The env's spec.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// This client's id (its liveliness token is `<prefix>/clients/<id>`).
    pub fn client_id(&self) -> &str {
        &self.client_id
    }

    /// The env's key prefix.
    pub fn prefix(&self) -> &str {
        &self.req.prefix
    }

    /// The current episode id and observation index, after a reset.
    pub fn position(&self) -> Option<(u64, u64)> {
        self.episode.map(|e| (e, self.t))
    }

    /// Whether the server's liveliness token is present.
    pub fn server_alive(&self) -> bool {
        *self.req.alive.borrow()
    }

    /// Takes control of the env (or renews the lease), and keeps renewing it in the background.
    pub async fn acquire(&mut self) -> Result<AcquireReply, EnvError> {
        let msg = AcquireRequest { v: PROTOCOL_VERSION, client: self.client_id.clone() };
        let reply: AcquireReply = self.req.request("acquire", &msg, self.config.control_timeout).await?;
        self.held.lock().unwrap().lease = Some(reply.lease.clone());
        if self.renew.as_ref().is_none_or(|h| h.is_finished()) {
            self.renew = Some(tokio::spawn(renew_loop(
                self.req.clone(),
                msg,
                reply.ttl_s,
                self.held.clone(),
                self.config.control_timeout,
            )));
        }
        Ok(reply)
    }

    fn lease(&self) -> Option<String> {
        self.held.lock().unwrap().lease.clone()
    }

    async fn ensure_lease(&mut self) -> Result<String, EnvError> {
        match self.lease() {
            Some(lease) => Ok(lease),
            None => Ok(self.acquire().await?.lease),
        }
    }

    /// Starts an episode (acquiring the env first if needed). `seed: None` does not reseed.
    pub async fn reset(&mut self, seed: Option<u64>, options: Option<Map>) -> Result<Reset, EnvError> {
        let deadline = secs(self.spec.timeouts.reset_s).saturating_add(self.config.grace);
        for attempt in 0..2 {
            let lease = self.ensure_lease().await?;
            let msg = ResetRequest { v: PROTOCOL_VERSION, lease, rid: random_hex(16), seed, options: options.clone() };
            match self.req.request::<_, ResetReply>("reset", &msg, deadline).await {
                Ok(reply) => {
                    (self.episode, self.t, self.ended) = (Some(reply.episode), reply.t, false);
                    return Ok(Reset { obs: reply.obs, info: reply.info });
                }
                // The lease expired while we were away: nothing was reset, so take it again.
                Err(e) if e.code() == Some(ErrorCode::NoLease) && attempt == 0 => self.forget_lease(),
                Err(e) => return Err(self.note(e)),
            }
        }
        unreachable!("the loop returns on its second attempt")
    }

    /// Takes one step. After a `timeout` error the env may still be stepping: calling `step`
    /// again sends the same `(episode, t)` and gets that step's reply, not a second step.
    pub async fn step(&mut self, action: Value) -> Result<StepReply, EnvError> {
        let (episode, t, lease) = self.next_step()?;
        let msg = StepRequest { v: PROTOCOL_VERSION, lease, episode, t, action };
        let deadline = secs(self.spec.timeouts.step_s).saturating_add(self.config.grace);
        let result = self.req.request("step", &msg, deadline).await;
        self.took_step(result)
    }

    /// The `(episode, t, lease)` a step must carry now (what [`AsyncZenohEnv::step`] checks).
    pub(crate) fn next_step(&self) -> Result<(u64, u64, String), EnvError> {
        let Some(episode) = self.episode else {
            return Err(EnvError::Usage("step before reset: call reset first".into()));
        };
        if self.ended {
            return Err(EnvError::Usage(format!("episode {episode} has ended: call reset")));
        }
        let lease = self.lease().ok_or_else(|| EnvError::Usage("the lease was lost: call reset".into()))?;
        Ok((episode, self.t, lease))
    }

    /// Keeps local state in line with one step's outcome, also one taken in a batch.
    pub(crate) fn took_step(&mut self, result: Result<StepReply, EnvError>) -> Result<StepReply, EnvError> {
        let reply = result.map_err(|e| self.note(e))?;
        self.t = reply.t;
        self.ended = reply.terminated || reply.truncated;
        Ok(reply)
    }

    /// The env's last frame (needs no lease).
    pub async fn render(&self) -> Result<RenderReply, EnvError> {
        let msg = RenderRequest { v: PROTOCOL_VERSION };
        self.req.request("render", &msg, self.config.control_timeout).await
    }

    /// Who holds the env and where it is.
    pub async fn status(&self) -> Result<Status, EnvError> {
        let msg = StatusRequest { v: PROTOCOL_VERSION };
        self.req.request("status", &msg, self.config.control_timeout).await
    }

    /// Gives the env back (its episode ends).
    pub async fn release(&mut self) -> Result<(), EnvError> {
        if let Some(renew) = self.renew.take() {
            renew.abort();
        }
        let lease = self.held.lock().unwrap().lease.take();
        self.episode = None;
        if let Some(lease) = lease {
            let msg = ReleaseRequest { v: PROTOCOL_VERSION, lease };
            let _: ReleaseReply = self.req.request("release", &msg, self.config.control_timeout).await?;
        }
        Ok(())
    }

    /// Waits until the server is up again (after [`EnvError::ServerGone`]) and refetches the spec.
    /// Returns whether the episode was lost: the server restarted (new boot id), or it is the same
    /// server but it dropped this client's lease meanwhile (a network blip long enough for the
    /// server to see this client's liveliness token vanish ends its lease and episode). Then the
    /// lease and the episode are forgotten here too. Otherwise the lease renewal, which stops when
    /// the server goes away, is started again.
    pub async fn wait_for_server(&mut self, timeout: Duration) -> Result<bool, EnvError> {
        let config = ClientConfig { connect_timeout: timeout, ..self.config.clone() };
        wait_alive(&self.req, &config).await?;
        let spec = fetch_spec(&self.req, &self.config).await?;
        let restarted = spec.boot != self.spec.boot;
        self.spec = spec;
        // Between episodes nothing can be lost; within one, it is gone when the server no longer
        // holds it for us (or our renewal already gave the lease up).
        let lost = restarted || {
            let status = self.status().await?;
            let ours = status.holder.as_deref() == Some(self.client_id.as_str());
            self.episode.is_some() && (self.lease().is_none() || !ours || status.episode != self.episode)
        };
        if lost {
            self.forget_lease();
            self.episode = None;
        } else if self.lease().is_some() && self.renew.as_ref().is_none_or(|h| h.is_finished()) {
            self.acquire().await?;
        }
        Ok(lost)
    }

    /// Sends raw bytes to `<prefix>/<verb>` and returns the reply's raw bytes: for protocol
    /// tests and tools that must send what the typed API never would.
    pub async fn request_raw(&self, verb: &str, payload: &[u8], deadline: Duration) -> Result<Vec<u8>, EnvError> {
        self.req.raw(&format!("{}/{verb}", self.req.prefix), payload, deadline).await
    }

    /// Keeps local state in line with what an error says about the server's.
    fn note(&mut self, e: EnvError) -> EnvError {
        match e.code() {
            Some(ErrorCode::NoLease) => self.forget_lease(),
            Some(ErrorCode::EpisodeOver) => self.ended = true,
            _ => {}
        }
        e
    }

    fn forget_lease(&mut self) {
        if let Some(renew) = self.renew.take() {
            renew.abort();
        }
        self.held.lock().unwrap().lease = None;
    }
}

impl Drop for AsyncZenohEnv {
    fn drop(&mut self) {
        // The liveliness token goes with the session, which frees the env on the server at once.
        if let Some(renew) = self.renew.take() {
            renew.abort();
        }
    }
}

/// Refuses a client id or env key the protocol does not allow, saying what to write instead.
pub(crate) fn check_names(prefix: &str, client_id: &str) -> Result<(), EnvError> {
    if !valid_client_id(client_id) {
        return Err(EnvError::Config(format!("client id {client_id:?} must match [A-Za-z0-9_.-]{{1,64}}")));
    }
    if prefix.is_empty() || prefix.split('/').any(|c| c.is_empty() || c.contains(['*', '$', '?', '#'])) {
        return Err(EnvError::Config(format!(
            "env key {prefix:?} must be non-empty key chunks without wildcards, like rlenv/pendulum (the server's --key)"
        )));
    }
    Ok(())
}

/// A Zenoh session as `config` says, with a hint when nothing answers at its endpoints.
pub(crate) async fn open_session(config: &ClientConfig) -> Result<Session, EnvError> {
    zenoh::open(config.zenoh()?).await.map_err(|e| {
        EnvError::Zenoh(format!(
            "cannot open a Zenoh session connecting to {:?} ({e}); is the env server (peer mode) or \
             the Zenoh router (client mode) running and reachable there?",
            config.connect
        ))
    })
}

pub(crate) async fn wait_alive(req: &Requester, config: &ClientConfig) -> Result<(), EnvError> {
    let mut alive = req.alive.clone();
    let up = tokio::time::timeout(config.connect_timeout, alive.wait_for(|a| *a)).await.is_ok_and(|r| r.is_ok());
    match up {
        true => Ok(()),
        false => Err(EnvError::NotFound {
            prefix: req.prefix.clone(),
            waited_s: config.connect_timeout.as_secs_f64(),
            connect: config.connect.clone(),
        }),
    }
}

pub(crate) async fn fetch_spec(req: &Requester, config: &ClientConfig) -> Result<EnvSpec, EnvError> {
    let spec: EnvSpec = req.request("spec", &SpecRequest { v: PROTOCOL_VERSION }, config.control_timeout).await?;
    if spec.v != PROTOCOL_VERSION {
        return Err(EnvError::Version { server: spec.v, client: PROTOCOL_VERSION });
    }
    Ok(spec)
}

/// `s` seconds as a `Duration`, never panicking: decoding refuses negative and non-finite
/// seconds, but a finite one can still exceed `Duration::MAX` (and a spec built in code is not
/// decoded). NaN and negatives become zero, too-large values `Duration::MAX`.
pub(crate) fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s.max(0.0)).unwrap_or(Duration::MAX)
}

/// Renews the lease every third of its TTL while it is held; stops when the server refuses.
async fn renew_loop(req: Requester, msg: AcquireRequest, ttl_s: f64, held: Arc<Mutex<Held>>, deadline: Duration) {
    let period = secs((ttl_s / 3.0).max(0.05));
    loop {
        tokio::time::sleep(period).await;
        match req.request::<_, AcquireReply>("acquire", &msg, deadline).await {
            Ok(reply) => held.lock().unwrap().lease = Some(reply.lease),
            Err(EnvError::Protocol { code: ErrorCode::LeaseHeld | ErrorCode::NoLease, .. }) => {
                held.lock().unwrap().lease = None;
                return;
            }
            Err(EnvError::ServerGone { .. }) => return,
            Err(e) => tracing::warn!("lease renewal failed, will retry: {e}"),
        }
    }
}

/// Blocking client of one env: [`AsyncZenohEnv`] on a runtime of its own.
pub struct ZenohEnv {
    inner: AsyncZenohEnv,
    rt: tokio::runtime::Runtime,
}

impl ZenohEnv {
    /// Connects to the env at `prefix` (e.g. `rlenv/pendulum`).
    pub fn connect(prefix: &str, config: ClientConfig) -> Result<Self, EnvError> {
        let rt = client_runtime()?;
        let inner = rt.block_on(AsyncZenohEnv::connect(prefix, config))?;
        Ok(Self { inner, rt })
    }

    /// The env's spec.
    pub fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }

    /// The async client inside.
    pub fn inner(&self) -> &AsyncZenohEnv {
        &self.inner
    }

    /// See [`AsyncZenohEnv::position`].
    pub fn position(&self) -> Option<(u64, u64)> {
        self.inner.position()
    }

    /// See [`AsyncZenohEnv::client_id`].
    pub fn client_id(&self) -> &str {
        self.inner.client_id()
    }

    /// See [`AsyncZenohEnv::acquire`].
    pub fn acquire(&mut self) -> Result<AcquireReply, EnvError> {
        self.rt.block_on(self.inner.acquire())
    }

    /// See [`AsyncZenohEnv::reset`].
    pub fn reset(&mut self, seed: Option<u64>) -> Result<Reset, EnvError> {
        self.rt.block_on(self.inner.reset(seed, None))
    }

    /// See [`AsyncZenohEnv::reset`].
    pub fn reset_with(&mut self, seed: Option<u64>, options: Map) -> Result<Reset, EnvError> {
        self.rt.block_on(self.inner.reset(seed, Some(options)))
    }

    /// See [`AsyncZenohEnv::step`].
    pub fn step(&mut self, action: Value) -> Result<StepReply, EnvError> {
        self.rt.block_on(self.inner.step(action))
    }

    /// See [`AsyncZenohEnv::render`].
    pub fn render(&self) -> Result<RenderReply, EnvError> {
        self.rt.block_on(self.inner.render())
    }

    /// See [`AsyncZenohEnv::status`].
    pub fn status(&self) -> Result<Status, EnvError> {
        self.rt.block_on(self.inner.status())
    }

    /// See [`AsyncZenohEnv::release`].
    pub fn release(&mut self) -> Result<(), EnvError> {
        self.rt.block_on(self.inner.release())
    }

    /// See [`AsyncZenohEnv::wait_for_server`].
    pub fn wait_for_server(&mut self, timeout: Duration) -> Result<bool, EnvError> {
        self.rt.block_on(self.inner.wait_for_server(timeout))
    }

    /// See [`AsyncZenohEnv::request_raw`].
    pub fn request_raw(&self, verb: &str, payload: &[u8], deadline: Duration) -> Result<Vec<u8>, EnvError> {
        self.rt.block_on(self.inner.request_raw(verb, payload, deadline))
    }

    /// Runs a future on this client's runtime (for concurrent raw requests in tests and tools).
    pub fn block_on<F: std::future::Future>(&self, f: F) -> F::Output {
        self.rt.block_on(f)
    }
}

impl Drop for ZenohEnv {
    fn drop(&mut self) {
        if self.inner.lease().is_some() && self.inner.server_alive() {
            let _ = self
                .rt
                .block_on(async { tokio::time::timeout(Duration::from_millis(500), self.inner.release()).await });
        }
    }
}
