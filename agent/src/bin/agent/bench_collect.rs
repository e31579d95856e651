//! `agent bench collect`: env steps collected per second by each explorer, learning excluded,
//! beside the env's own rate with random actions (the baseline, same run), with the time per
//! step split into env round trip, embedding and planning.

use std::path::PathBuf;
use std::time::Instant;

use agent::env::ZenohEnv;
use clap::{Args, Parser};

use rand::SeedableRng;

use crate::train_cmd::{build_with, set_threads};
use crate::Conn;

/// `agent bench collect`'s flags.
#[derive(Args)]
pub struct CollectArgs {
    #[command(flatten)]
    pub conn: Conn,
    /// A pretrained embedding; without it, states are a freshly initialised embedding of
    /// --image-key (same cost), or the --obs-key vector.
    #[arg(long)]
    pub embedding: Option<PathBuf>,
    /// The image entry to embed when no --embedding is given; `none` uses --obs-key instead.
    #[arg(long, default_value = "image")]
    pub image_key: String,
    /// Latents per state for the fresh embedding (Baxter 1, cheetah 3).
    #[arg(long, default_value_t = 1)]
    pub stack: usize,
    /// Vector observation entry, with --image-key none.
    #[arg(long)]
    pub obs_key: Option<String>,
    /// Planning horizon of the trajopt explorers.
    #[arg(long, default_value_t = 3)]
    pub horizon: usize,
    /// Episodes per explorer.
    #[arg(long, default_value_t = 5)]
    pub episodes: u64,
    /// Explorers to time.
    #[arg(long, value_delimiter = ',', default_value = "ou,gaussian,trajopt-unconstrained,trajopt-constrained")]
    pub explorers: Vec<String>,
    /// Print a Markdown table.
    #[arg(long)]
    pub markdown: bool,
}

struct Row {
    name: String,
    steps: u64,
    env: f64,
    embed: f64,
    plan: f64,
}

impl Row {
    fn rate(&self) -> f64 {
        self.steps as f64 / (self.env + self.embed + self.plan)
    }
    fn ms(&self, t: f64) -> f64 {
        1e3 * t / self.steps.max(1) as f64
    }
}

fn random_row(conn: &Conn, episodes: u64) -> Result<Row, String> {
    let mut env = ZenohEnv::connect(&conn.env, conn.config()).map_err(|e| e.to_string())?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let mut row = Row { name: "env only (random actions)".into(), steps: 0, env: 0.0, embed: 0.0, plan: 0.0 };
    for k in 0..episodes {
        env.reset(Some(k)).map_err(|e| e.to_string())?;
        loop {
            let a = env.spec().action_space.sample(&mut rng);
            let t = Instant::now();
            let step = env.step(a).map_err(|e| e.to_string())?;
            row.env += t.elapsed().as_secs_f64();
            row.steps += 1;
            if step.terminated || step.truncated {
                break;
            }
        }
    }
    env.release().map_err(|e| e.to_string())?;
    Ok(row)
}

fn explorer_row(c: &CollectArgs, name: &str) -> Result<Row, String> {
    let (explore, constrained) = match name {
        "ou" => ("ou", true),
        "gaussian" => ("gaussian", true),
        "trajopt-unconstrained" => ("trajopt", false),
        "trajopt-constrained" => ("trajopt", true),
        other => {
            return Err(format!(
                "unknown explorer {other:?}: choose from ou, gaussian, trajopt-unconstrained, trajopt-constrained"
            ))
        }
    };
    let mut argv = vec!["train".to_owned(), "--explore".into(), explore.into()];
    argv.extend(["--constrained".into(), constrained.to_string(), "--horizon".into(), c.horizon.to_string()]);
    argv.extend([
        "--iterations".into(),
        "0".into(),
        "--eval-episodes".into(),
        "0".into(),
        "--replay".into(),
        "100000".into(),
    ]);
    let crate::Command::Train(mut a) =
        crate::Cli::try_parse_from(std::iter::once("agent".to_owned()).chain(argv)).map_err(|e| e.to_string())?.command
    else {
        unreachable!("parsed a train command")
    };
    a.conn = c.conn.clone();
    a.embedding = c.embedding.clone();
    a.obs_key = c.obs_key.clone();
    let env = ZenohEnv::connect(&c.conn.env, c.conn.config()).map_err(|e| e.to_string())?;
    let encoder = match (&c.embedding, c.image_key.as_str()) {
        (None, "none") => None,
        (None, key) => Some(fresh_embedding(&env, key, c.stack)?),
        (Some(_), _) => None,
    };
    let mut trainer = build_with(&a, env, encoder)?;
    let mut row = Row { name: name.into(), steps: 0, env: 0.0, embed: 0.0, plan: 0.0 };
    let mut steps = 0;
    for _ in 0..c.episodes {
        let m = trainer.episode().map_err(|e| e.to_string())?;
        (row.env, row.embed, row.plan) = (row.env + m.time_env, row.embed + m.time_embed, row.plan + m.time_plan);
        row.steps = m.env_steps;
        steps = m.env_steps;
    }
    row.steps = steps;
    trainer.env.release().map_err(|e| e.to_string())?;
    Ok(row)
}

fn fresh_embedding(env: &ZenohEnv, key: &str, stack: usize) -> Result<agent::train::Encoder, String> {
    let space = env.spec().observation_space.get(key).ok_or_else(|| format!("the observation has no entry {key:?}"))?;
    let shape = space.box_shape().ok_or("the image entry is not a box")?;
    let [h, w, 3] = shape[..] else { return Err(format!("{key} is not an H×W×3 image: {shape:?}")) };
    let cfg = agent::embedding::EmbeddingConfig { image: [h, w], ..Default::default() };
    let tcn = agent::embedding::Tcn::new(cfg, 0, &candle_core::Device::Cpu).map_err(|e| e.to_string())?;
    Ok(agent::train::Encoder::Image { key: Some(key.into()), tcn: Box::new(tcn), stack })
}

/// Runs the benchmark and prints its table.
pub fn run(c: CollectArgs) -> Result<(), String> {
    set_threads(1);
    let mut rows = vec![random_row(&c.conn, c.episodes)?];
    for name in &c.explorers {
        rows.push(explorer_row(&c, name)?);
    }
    let base = rows[0].rate();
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
    println!("env {}, H = {}, {} episodes per collector; learning excluded", c.conn.env, c.horizon, c.episodes);
    match c.markdown {
        true => {
            println!("| {} |", header.join(" | "));
            println!("|{}", "---|".repeat(header.len()));
            lines.iter().for_each(|l| println!("| {} |", l.join(" | ")));
        }
        false => {
            println!(
                "{:<28}{:>8}{:>10}{:>12}{:>13}{:>15}{:>14}",
                header[0], header[1], header[2], header[3], header[4], header[5], header[6]
            );
            for l in &lines {
                println!("{:<28}{:>8}{:>10}{:>12}{:>13}{:>15}{:>14}", l[0], l[1], l[2], l[3], l[4], l[5], l[6]);
            }
        }
    }
    Ok(())
}
