//! `agent bench batch`: what one env step costs when N of them share a query (`step_batch` of a
//! vectorised server), beside the same N steps sent one query each, and beside a bare Zenoh
//! echo of the batch's request and reply sizes (the transport alone), all measured in the same
//! run, interleaved in rounds so that machine noise hits each alike.

use std::time::{Duration, Instant};

use serde::Serialize;

use super::step::EchoClient;
use super::Latency;
use crate::env::{encode, BatchStep, ClientConfig, EnvError, StepBatchRequest, Value, VecEnv, PROTOCOL_VERSION};

/// What to measure.
#[derive(Debug, Clone)]
pub struct BatchBenchConfig {
    /// The vectorised server's prefix.
    pub env: String,
    /// How to reach it.
    pub client: ClientConfig,
    /// Key of a bare echo queryable replying as many bytes as a batch reply.
    pub echo_key: Option<String>,
    /// Endpoints of the echo's process.
    pub echo_connect: Vec<String>,
    /// Timed batches per measurement.
    pub batches: usize,
    /// Untimed batches first.
    pub warmup: usize,
}

/// The results, per query.
#[derive(Debug, Clone, Serialize)]
pub struct BatchBench {
    /// Instances stepped per batch.
    pub n: usize,
    /// One `step_batch` round trip (N steps).
    pub batch: Latency,
    /// N steps, one `step` query each, one after another.
    pub single: Latency,
    /// A bare echo of the batch request, replying the batch reply's size.
    pub zenoh_echo: Option<Latency>,
    /// Bytes of one batch request.
    pub request_bytes: usize,
}

/// Runs the measurements.
pub fn run(cfg: &BatchBenchConfig) -> Result<BatchBench, EnvError> {
    let mut envs = VecEnv::connect(&cfg.env, cfg.client.clone())?;
    let n = envs.len();
    envs.acquire_all()?;
    let action = envs.spec().action_space.sample(&mut rand::rng());
    for i in 0..n {
        envs.reset(i, Some(i as u64))?;
    }
    let steps = |envs: &VecEnv| -> Vec<BatchStep> {
        (0..n)
            .map(|i| {
                let (episode, t) = envs.position(i).expect("reset");
                BatchStep { i: i as u64, episode, t, action: action.clone() }
            })
            .collect()
    };
    let request = encode(&StepBatchRequest { v: PROTOCOL_VERSION, lease: "x".repeat(16), steps: steps(&envs) });
    let echo = match &cfg.echo_key {
        Some(key) => Some(EchoClient::open(key, &cfg.echo_connect)?),
        None => None,
    };
    let (mut batches, mut singles, mut echoes) = (Vec::new(), Vec::new(), Vec::new());
    let rounds = 10;
    let per_round = cfg.batches.div_ceil(rounds);
    for round in 0..=rounds {
        let (k, keep) = if round == 0 { (cfg.warmup, false) } else { (per_round, true) };
        for _ in 0..k {
            let items: Vec<(usize, Value)> = (0..n).map(|i| (i, action.clone())).collect();
            let t0 = Instant::now();
            let results = envs.step(items)?;
            let dt = t0.elapsed();
            renew_ended(&mut envs, results.iter().map(|r| r.as_ref().map(|s| s.terminated || s.truncated)))?;
            keep.then(|| batches.push(dt));
        }
        for _ in 0..k {
            let mut dt = Duration::ZERO;
            let mut ended = Vec::with_capacity(n);
            for i in 0..n {
                let t0 = Instant::now();
                let reply = envs.step_one(i, action.clone());
                dt += t0.elapsed();
                ended.push(reply.map(|s| s.terminated || s.truncated));
            }
            renew_ended(&mut envs, ended.iter().map(|r| r.as_ref().copied()))?;
            keep.then(|| singles.push(dt));
        }
        if let Some(echo) = &echo {
            for _ in 0..k {
                let dt = echo.round_trip(&request)?;
                keep.then(|| echoes.push(dt));
            }
        }
    }
    Ok(BatchBench {
        n,
        batch: Latency::of(batches),
        single: Latency::of(singles),
        zenoh_echo: echo.map(|_| Latency::of(echoes)),
        request_bytes: request.len(),
    })
}

/// Resets the instances whose episode ended (the server does not auto-reset).
fn renew_ended<'a>(envs: &mut VecEnv, ended: impl Iterator<Item = Result<bool, &'a EnvError>>) -> Result<(), EnvError> {
    let ended: Vec<Result<bool, String>> = ended.map(|r| r.map_err(|e| e.to_string())).collect();
    for (i, e) in ended.into_iter().enumerate() {
        match e {
            Ok(true) => drop(envs.reset(i, None)?),
            Ok(false) => {}
            Err(e) => return Err(EnvError::Usage(format!("instance {i} refused a benchmark step: {e}"))),
        }
    }
    Ok(())
}

/// The result as the table `agent bench batch` prints: µs per env step.
pub fn table(b: &BatchBench) -> String {
    let per = |l: &Latency| l.median_us / b.n as f64;
    let mut out = format!("N = {} instances, {} B per batch request\n", b.n, b.request_bytes);
    out += &format!("{:<34} {:>12} {:>12}\n", "per env step", "median µs", "vs batch");
    out += &format!("{:<34} {:>12.1} {:>12.2}\n", "step_batch (N per query)", per(&b.batch), 1.0);
    out +=
        &format!("{:<34} {:>12.1} {:>12.2}\n", "step (one query each)", per(&b.single), per(&b.single) / per(&b.batch));
    if let Some(e) = &b.zenoh_echo {
        out +=
            &format!("{:<34} {:>12.1} {:>12.2}\n", "bare zenoh echo of a batch, / N", per(e), per(e) / per(&b.batch));
    }
    out
}
