//! `agent bench step`: the step round trip of a served env beside two baselines measured in the
//! same run, a bare Zenoh query to an echo queryable and a raw Unix-socket request/reply, so the
//! cost of our layers shows as a ratio rather than as a noisy absolute time.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::bytes::Encoding;
use zenoh::query::ConsolidationMode;

use crate::env::{encode, ClientConfig, EnvError, StepRequest, ZenohEnv, MSGPACK, PROTOCOL_VERSION};

/// Median and 99th percentile of a set of round trips.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    /// Median, µs.
    pub median_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Samples.
    pub n: usize,
}

impl Latency {
    /// Summarises round-trip times.
    pub fn of(mut samples: Vec<Duration>) -> Self {
        assert!(!samples.is_empty(), "no samples to summarise");
        samples.sort();
        let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize].as_secs_f64() * 1e6;
        Self { median_us: at(0.5), p99_us: at(0.99), n: samples.len() }
    }
}

/// The results of one `bench step` run.
#[derive(Debug, Clone, Serialize)]
pub struct StepBench {
    /// `ZenohEnv::step` round trips.
    pub step: Latency,
    /// Bare Zenoh queries to the echo queryable, when one was given.
    pub zenoh_echo: Option<Latency>,
    /// Unix-socket request/replies, when a socket was given.
    pub unix_echo: Option<Latency>,
    /// Bytes of one step request.
    pub request_bytes: usize,
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct StepBenchConfig {
    /// The env to step.
    pub env: String,
    /// How to reach it.
    pub client: ClientConfig,
    /// Key of a bare echo queryable (`python -m envserver echo`).
    pub echo_key: Option<String>,
    /// Endpoints of the echo's process.
    pub echo_connect: Vec<String>,
    /// Path of a Unix-socket echo server.
    pub unix: Option<PathBuf>,
    /// Timed round trips per measurement.
    pub steps: usize,
    /// Untimed round trips first.
    pub warmup: usize,
}

/// Runs the three measurements, interleaved in rounds so that machine noise hits them alike.
pub fn run(cfg: &StepBenchConfig) -> Result<StepBench, EnvError> {
    let mut env = ZenohEnv::connect(&cfg.env, cfg.client.clone())?;
    let action = env.spec().action_space.sample(&mut rand::rng());
    env.reset(Some(0))?;
    let (episode, t) = env.position().expect("reset sets the position");
    let request =
        encode(&StepRequest { v: PROTOCOL_VERSION, lease: "x".repeat(16), episode, t, action: action.clone() });
    let echo = match &cfg.echo_key {
        Some(key) => Some(EchoClient::open(key, &cfg.echo_connect)?),
        None => None,
    };
    let mut unix = match &cfg.unix {
        Some(path) => Some(
            UnixStream::connect(path)
                .map_err(|e| EnvError::Usage(format!("cannot connect to unix socket {}: {e}", path.display())))?,
        ),
        None => None,
    };
    let (mut steps, mut echoes, mut unixes) = (Vec::new(), Vec::new(), Vec::new());
    let rounds = 10;
    let per_round = cfg.steps.div_ceil(rounds);
    for round in 0..=rounds {
        let (n, keep) = if round == 0 { (cfg.warmup, false) } else { (per_round, true) };
        for _ in 0..n {
            let t0 = Instant::now();
            let reply = env.step(action.clone())?;
            let dt = t0.elapsed();
            if keep {
                steps.push(dt);
            }
            if reply.terminated || reply.truncated {
                env.reset(None)?;
            }
        }
        if let Some(echo) = &echo {
            for _ in 0..n {
                let dt = echo.round_trip(&request)?;
                if keep {
                    echoes.push(dt);
                }
            }
        }
        if let Some(sock) = unix.as_mut() {
            for _ in 0..n {
                let dt = unix_round_trip(sock, &request)?;
                if keep {
                    unixes.push(dt);
                }
            }
        }
    }
    Ok(StepBench {
        step: Latency::of(steps),
        zenoh_echo: echo.map(|_| Latency::of(echoes)),
        unix_echo: unix.map(|_| Latency::of(unixes)),
        request_bytes: request.len(),
    })
}

/// A bare Zenoh session querying the echo queryable, on its own runtime.
pub(crate) struct EchoClient {
    rt: tokio::runtime::Runtime,
    session: zenoh::Session,
    key: String,
}

impl EchoClient {
    pub(crate) fn open(key: &str, connect: &[String]) -> Result<Self, EnvError> {
        let rt = crate::env::client_runtime()?;
        let cfg = ClientConfig { connect: connect.to_vec(), ..ClientConfig::default() };
        let session = rt.block_on(async { zenoh::open(cfg.zenoh()?).await.map_err(EnvError::from) })?;
        let echo = Self { rt, session, key: key.to_owned() };
        // The echo may need a moment to be reachable through the new session.
        let start = Instant::now();
        while echo.round_trip(b"ping").is_err() {
            if start.elapsed() > Duration::from_secs(10) {
                return Err(EnvError::Usage(format!("no echo queryable answers at {key} via {connect:?}")));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(echo)
    }

    pub(crate) fn round_trip(&self, payload: &[u8]) -> Result<Duration, EnvError> {
        self.rt.block_on(async {
            let t0 = Instant::now();
            let replies = self
                .session
                .get(&self.key)
                .payload(payload.to_vec())
                .encoding(Encoding::from(MSGPACK))
                .consolidation(ConsolidationMode::None)
                .timeout(Duration::from_secs(2))
                .await?;
            let reply = replies.recv_async().await.map_err(|_| EnvError::Usage("echo did not answer".into()))?;
            let bytes = reply.result().map_err(|_| EnvError::Usage("echo answered an error".into()))?.payload().len();
            let dt = t0.elapsed();
            std::hint::black_box(bytes);
            Ok(dt)
        })
    }
}

/// One length-prefixed (u32 little-endian) request and reply.
fn unix_round_trip(sock: &mut UnixStream, payload: &[u8]) -> Result<Duration, EnvError> {
    let io = |e: std::io::Error| EnvError::Usage(format!("unix echo failed: {e}"));
    let t0 = Instant::now();
    sock.write_all(&(payload.len() as u32).to_le_bytes()).map_err(io)?;
    sock.write_all(payload).map_err(io)?;
    let mut len = [0u8; 4];
    sock.read_exact(&mut len).map_err(io)?;
    let mut reply = vec![0u8; u32::from_le_bytes(len) as usize];
    sock.read_exact(&mut reply).map_err(io)?;
    Ok(t0.elapsed())
}

/// The result as the table `agent bench step` prints.
pub fn table(b: &StepBench) -> String {
    let row = |name: &str, l: &Option<Latency>| match l {
        Some(l) => {
            format!("{name:<22} {:>10.1} {:>10.1} {:>8.2}\n", l.median_us, l.p99_us, b.step.median_us / l.median_us)
        }
        None => format!("{name:<22} {:>10} {:>10} {:>8}\n", "-", "-", "-"),
    };
    let mut out = format!("{:<22} {:>10} {:>10} {:>8}\n", "round trip", "median µs", "p99 µs", "step/x");
    out += &row("ZenohEnv::step", &Some(b.step));
    out += &row("bare zenoh echo", &b.zenoh_echo);
    out += &row("unix socket echo", &b.unix_echo);
    out
}
