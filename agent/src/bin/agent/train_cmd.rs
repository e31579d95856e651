//! `agent train` and `agent eval`: build a [`Trainer`] from flags, run it with checkpoints and
//! `--resume`, and evaluate a trained run's deterministic policy.

use std::path::PathBuf;

use agent::env::ZenohEnv;
use agent::train::{RunConfig, RunDir, Trainer};
use clap::Args;

use crate::{CliError, Conn};

/// `agent train`'s flags (also the keys of its `--config` file): the run's settings
/// ([`RunConfig`], what run.json stores) and how this invocation connects and runs.
#[derive(Args, Clone)]
pub struct TrainArgs {
    #[command(flatten)]
    pub conn: Conn,
    #[command(flatten)]
    pub run: RunConfig,
    /// CPU threads for the networks (1 is fastest for these sizes; run several seeds instead).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Continue the run in --out from its checkpoint (starts afresh when it has none).
    #[arg(long)]
    pub resume: bool,
    /// A TOML file of flags (`horizon = 3`); flags on the command line win.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// When the env server dies, wait up to SECONDS for it to come back and go on training (an
    /// episode a restarted server cut off is kept as far as it got, its row marked
    /// `interrupted`); without it the run stops and `--resume` continues it.
    #[arg(long, value_name = "SECONDS", value_parser = seconds)]
    pub reconnect: Option<f64>,
    /// When a step runs past the env's step timeout, ask for it again up to N times: the server
    /// keeps stepping and answers the repeat from its step cache, so nothing is stepped twice.
    /// After N the run stops with a hint (raise the server's --step-timeout).
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub step_retries: u32,
}

/// A duration flag: finite seconds ≥ 0.
fn seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s >= 0.0 => Ok(s),
        _ => Err(format!("{text:?} is not a number of seconds ≥ 0")),
    }
}

/// candle splits work over RAYON_NUM_THREADS threads, read whenever it splits: set it before
/// any tensor op.
pub fn set_threads(n: usize) {
    std::env::set_var("RAYON_NUM_THREADS", n.max(1).to_string());
}

/// `agent train`: checks --out before connecting, then trains there.
pub fn train(a: TrainArgs) -> Result<(), CliError> {
    set_threads(a.threads);
    let dir = RunDir::new(&a.run.out);
    dir.check(&a.run, a.resume)?;
    if a.resume && dir.checkpoint().is_none() && dir.rows() == 0 {
        eprintln!("agent: --resume: {} holds no run yet; starting a new one", dir.path.display());
    }
    let env = ZenohEnv::connect(&a.conn.env, a.conn.config())?;
    if a.resume {
        dir.check_spec(&env.spec().hash())?;
    }
    let mut trainer = Trainer::from_config(&a.run, env)?;
    trainer.set_reconnect(a.reconnect.map(std::time::Duration::from_secs_f64));
    trainer.set_step_retries(a.step_retries);
    dir.train(&mut trainer, a.resume)?;
    println!("metrics: {}", dir.metrics().display());
    Ok(())
}

/// `agent eval`'s flags.
#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub conn: Conn,
    /// A run directory written by `agent train --out DIR` (its run.json and checkpoint/).
    #[arg(long)]
    pub run: PathBuf,
    /// Deterministic episodes to run.
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// Seed of the first reset; episode k resets with seed + k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A TOML file of flags; flags on the command line win.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// `agent eval`: the trained actor's returns, without exploration.
pub fn eval(e: EvalArgs) -> Result<(), CliError> {
    let run = RunDir::new(&e.run);
    let mut a = run.load_config()?;
    // The replay buffer is not used for evaluation; keep the allocation small.
    a.replay = 1;
    set_threads(1);
    let dir = run.checkpoint().ok_or_else(|| {
        CliError::Command(format!(
            "{} has no checkpoint yet; train longer or lower --checkpoint-every",
            e.run.display()
        ))
    })?;
    let env = ZenohEnv::connect(&e.conn.env, e.conn.config())?;
    run.check_spec(&env.spec().hash())?;
    let mut trainer = Trainer::for_checkpoint(&a, env)?;
    trainer.load_policy(&dir)?;
    let (mut total, mut successes) = (0.0, 0);
    for k in 0..e.episodes {
        let (ret, ok) = trainer.policy_episode(e.seed + k)?;
        println!("episode {k}: return {ret:.4}{}", if ok { " (success)" } else { "" });
        total += ret;
        successes += ok as u64;
    }
    let n = e.episodes.max(1) as f64;
    println!(
        "{} after {} training episodes: mean return {:.4}, success {}/{}",
        e.run.display(),
        trainer.episodes_done(),
        total / n,
        successes,
        e.episodes
    );
    Ok(())
}
