//! `agent bench collect`: env steps collected per second by each explorer, learning excluded,
//! beside the env's own rate with random actions (the baseline, same run), with the time per
//! step split into env round trip, embedding and planning.

use std::path::PathBuf;
use std::time::Instant;

use rand::SeedableRng;

use super::BenchError;
use crate::env::{ClientConfig, ZenohEnv};
use crate::explore::ExploreKind;
use crate::train::{Encoder, RunConfig, Trainer};

/// What to measure.
#[derive(Debug, Clone)]
pub struct CollectBenchConfig {
    /// The env's key prefix.
    pub env: String,
    /// How to reach it.
    pub client: ClientConfig,
    /// A pretrained embedding; without it, a freshly initialised embedding of `image_key` (same
    /// cost), or the `obs_key` vector.
    pub embedding: Option<PathBuf>,
    /// The image entry to embed without `embedding`; `none` uses `obs_key` instead.
    pub image_key: String,
    /// Latents per state of the fresh embedding.
    pub stack: usize,
    /// Vector observation entry, with `image_key` `none`.
    pub obs_key: Option<String>,
    /// Planning horizon of the trajopt explorers.
    pub horizon: usize,
    /// Episodes per explorer.
    pub episodes: u64,
    /// Explorers to time: `ou`, `gaussian`, `trajopt-unconstrained`, `trajopt-constrained`.
    pub explorers: Vec<String>,
}

/// One collector's totals.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectRow {
    /// The collector.
    pub name: String,
    /// Env steps taken.
    pub steps: u64,
    /// Seconds in env round trips.
    pub env: f64,
    /// Seconds embedding.
    pub embed: f64,
    /// Seconds proposing and filtering.
    pub plan: f64,
}

impl CollectRow {
    /// Steps per second.
    pub fn rate(&self) -> f64 {
        self.steps as f64 / (self.env + self.embed + self.plan)
    }
    fn ms(&self, t: f64) -> f64 {
        1e3 * t / self.steps.max(1) as f64
    }
}

fn random_row(c: &CollectBenchConfig) -> Result<CollectRow, BenchError> {
    let mut env = ZenohEnv::connect(&c.env, c.client.clone())?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let mut row = CollectRow { name: "env only (random actions)".into(), steps: 0, env: 0.0, embed: 0.0, plan: 0.0 };
    for k in 0..c.episodes {
        env.reset(Some(k))?;
        loop {
            let a = env.spec().action_space.sample(&mut rng);
            let t = Instant::now();
            let step = env.step(a)?;
            row.env += t.elapsed().as_secs_f64();
            row.steps += 1;
            if step.terminated || step.truncated {
                break;
            }
        }
    }
    env.release()?;
    Ok(row)
}

fn explorer_row(c: &CollectBenchConfig, name: &str) -> Result<CollectRow, BenchError> {
    let (explore, constrained) = match name {
        "ou" => (ExploreKind::Ou, true),
        "gaussian" => (ExploreKind::Gaussian, true),
        "trajopt-unconstrained" => (ExploreKind::Trajopt, false),
        "trajopt-constrained" => (ExploreKind::Trajopt, true),
        other => {
            return Err(BenchError::Settings(format!(
                "unknown explorer {other:?}: choose from ou, gaussian, trajopt-unconstrained, trajopt-constrained"
            )))
        }
    };
    let run = RunConfig {
        explore,
        constrained,
        horizon: c.horizon,
        iterations: 0,
        eval_episodes: 0,
        replay: 100_000,
        embedding: c.embedding.clone(),
        obs_key: c.obs_key.clone(),
        ..RunConfig::default()
    };
    let env = ZenohEnv::connect(&c.env, c.client.clone())?;
    let encoder = match (&c.embedding, c.image_key.as_str()) {
        (None, "none") => None,
        (None, key) => Some(fresh_embedding(&env, key, c.stack)?),
        (Some(_), _) => None,
    };
    let mut trainer = Trainer::from_config_with(&run, env, encoder)?;
    let mut row = CollectRow { name: name.into(), steps: 0, env: 0.0, embed: 0.0, plan: 0.0 };
    for _ in 0..c.episodes {
        let m = trainer.episode()?;
        (row.env, row.embed, row.plan) = (row.env + m.time_env, row.embed + m.time_embed, row.plan + m.time_plan);
        row.steps = m.env_steps;
    }
    trainer.env.release()?;
    Ok(row)
}

fn fresh_embedding(env: &ZenohEnv, key: &str, stack: usize) -> Result<Encoder, BenchError> {
    let space = env.spec().observation_space.get(key);
    let space = space.ok_or_else(|| BenchError::Settings(format!("the observation has no entry {key:?}")))?;
    let shape = space.box_shape().ok_or_else(|| BenchError::Settings("the image entry is not a box".into()))?;
    let [h, w, 3] = shape[..] else {
        return Err(BenchError::Settings(format!("{key} is not an H×W×3 image: {shape:?}")));
    };
    let cfg = crate::embedding::EmbeddingConfig { image: [h, w], ..Default::default() };
    let tcn = crate::embedding::Tcn::new(cfg, 0, &candle_core::Device::Cpu)?;
    Ok(Encoder::Image { key: Some(key.into()), tcn: Box::new(tcn), stack })
}

/// The baseline row, then one row per explorer.
pub fn run(c: &CollectBenchConfig) -> Result<Vec<CollectRow>, BenchError> {
    let mut rows = vec![random_row(c)?];
    for name in &c.explorers {
        rows.push(explorer_row(c, name)?);
    }
    Ok(rows)
}

/// The rows as a table (Markdown or aligned text), with a title line.
pub fn table(c: &CollectBenchConfig, rows: &[CollectRow], markdown: bool) -> String {
    let base = rows.first().map_or(1.0, CollectRow::rate);
    let header = ["collector", "steps", "steps/s", "× env only", "env ms/step", "embed ms/step", "plan ms/step"];
    let lines: Vec<[String; 7]> = rows
        .iter()
        .map(|r| {
            [
                r.name.clone(),
                r.steps.to_string(),
                format!("{:.1}", r.rate()),
                format!("{:.2}", r.rate() / base),
                format!("{:.2}", r.ms(r.env)),
                format!("{:.2}", r.ms(r.embed)),
                format!("{:.2}", r.ms(r.plan)),
            ]
        })
        .collect();
    let mut s = format!("env {}, H = {}, {} episodes per collector; learning excluded\n", c.env, c.horizon, c.episodes);
    match markdown {
        true => {
            s += &format!("| {} |\n|{}\n", header.join(" | "), "---|".repeat(header.len()));
            lines.iter().for_each(|l| s += &format!("| {} |\n", l.join(" | ")));
        }
        false => {
            for l in std::iter::once(header.map(String::from)).chain(lines) {
                s += &format!("{:<28}{:>8}{:>10}{:>12}{:>13}{:>15}{:>14}\n", l[0], l[1], l[2], l[3], l[4], l[5], l[6]);
            }
        }
    }
    s
}
