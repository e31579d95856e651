//! `agent bench fleet`: transitions collected per second from 1, 2, 4 … env servers at once
//! ([`crate::env::Fleet`]), beside the same servers stepped one after another (the baseline, in
//! the same run, interleaved in rounds).

use std::time::Instant;

use serde::Serialize;

use crate::env::{ClientConfig, EnvError, Fleet, StepReply, Value};

/// What to measure.
#[derive(Debug, Clone)]
pub struct FleetBenchConfig {
    /// The servers' prefixes.
    pub envs: Vec<String>,
    /// How to reach them.
    pub client: ClientConfig,
    /// Fleet sizes to measure (each at most `envs.len()`), e.g. 1, 2, 4.
    pub counts: Vec<usize>,
    /// Timed steps per server per measurement.
    pub steps: usize,
}

/// One fleet size's rates.
#[derive(Debug, Clone, Serialize)]
pub struct FleetRow {
    /// Servers stepped.
    pub servers: usize,
    /// Transitions per second, all servers stepped together.
    pub together: f64,
    /// Transitions per second, the same servers stepped one after another.
    pub in_turn: f64,
}

/// Runs the measurements.
pub fn run(cfg: &FleetBenchConfig) -> Result<Vec<FleetRow>, EnvError> {
    if let Some(&k) = cfg.counts.iter().find(|&&k| k == 0 || k > cfg.envs.len()) {
        return Err(EnvError::Usage(format!("fleet size {k}: give 1 … {} (the --envs given)", cfg.envs.len())));
    }
    let mut fleet = Fleet::connect(&cfg.envs, cfg.client.clone())?;
    let actions: Vec<Value> = (0..fleet.len()).map(|i| fleet.spec(i).action_space.sample(&mut rand::rng())).collect();
    for (i, r) in fleet.reset_all(&vec![Some(0); fleet.len()])?.into_iter().enumerate() {
        r.map_err(|e| EnvError::Usage(format!("server {i}: {e}")))?;
    }
    let mut rows = Vec::new();
    for &k in &cfg.counts {
        let (mut together, mut in_turn) = (0.0, 0.0);
        let rounds = 5;
        for _ in 0..rounds {
            let t0 = Instant::now();
            for _ in 0..cfg.steps.div_ceil(rounds) {
                let results = fleet.step((0..k).map(|i| (i, actions[i].clone())).collect())?;
                renew(&mut fleet, (0..k).zip(results))?;
            }
            together += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            for _ in 0..cfg.steps.div_ceil(rounds) {
                for (i, action) in actions.iter().enumerate().take(k) {
                    let results = fleet.step(vec![(i, action.clone())])?;
                    renew(&mut fleet, [i].into_iter().zip(results))?;
                }
            }
            in_turn += t0.elapsed().as_secs_f64();
        }
        let n = (cfg.steps.div_ceil(rounds) * rounds * k) as f64;
        rows.push(FleetRow { servers: k, together: n / together, in_turn: n / in_turn });
    }
    Ok(rows)
}

fn renew(
    fleet: &mut Fleet,
    results: impl Iterator<Item = (usize, Result<StepReply, EnvError>)>,
) -> Result<(), EnvError> {
    for (i, r) in results {
        let r = r.map_err(|e| EnvError::Usage(format!("server {i} refused a benchmark step: {e}")))?;
        if r.terminated || r.truncated {
            fleet.reset(i, None)?;
        }
    }
    Ok(())
}

/// The rows as the table `agent bench fleet` prints.
pub fn table(rows: &[FleetRow]) -> String {
    let base = rows.first().map_or(1.0, |r| r.together);
    let mut out =
        format!("{:>8} {:>16} {:>16} {:>14}\n", "servers", "together steps/s", "in turn steps/s", "vs 1st row");
    for r in rows {
        out += &format!("{:>8} {:>16.0} {:>16.0} {:>14.2}\n", r.servers, r.together, r.in_turn, r.together / base);
    }
    out
}
