//! `agent train` and `agent eval`: build a [`Trainer`] from flags, run it with checkpoints and
//! `--resume`, and evaluate a trained run's deterministic policy.

use std::path::{Path, PathBuf};

use agent::env::ZenohEnv;
use agent::train::{EpisodeMetrics, Trainer};
use clap::{Args, Parser};

use crate::Conn;

/// `agent train`'s flags (also the keys of its `--config` file). A flag missing from a stored
/// `run.json` (one added since the run began) reads as its default.
#[derive(Args, Clone, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TrainArgs {
    #[command(flatten)]
    #[serde(skip)]
    pub conn: Conn,
    /// Exploration strategy.
    #[arg(long, value_enum, default_value = "ou")]
    pub explore: agent::explore::ExploreKind,
    /// Noise scale σ of OU or Gaussian exploration, in normalised action units (paper: 0.5, tuned on
    /// cheetah).
    #[arg(long, default_value_t = 0.5)]
    pub sigma: f64,
    /// Mean reversion θ of OU exploration (paper: 0.15).
    #[arg(long, default_value_t = 0.15)]
    pub theta: f64,
    /// Trajectory optimisation respects the env's joint and Cartesian boxes (SCP) or only the
    /// action box (the paper's L-BFGS).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub constrained: bool,
    /// Pass every executed action through the safety filter (envs with a joint box).
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub filter: bool,
    /// Critic: Q(z, a) or V(z) with the policy gradient through Ψ.
    #[arg(long, value_enum, default_value = "q")]
    pub critic: agent::ddpg::CriticKind,
    /// L2 weight decay of the critic (Lillicrap et al. used 1e-2; with Adam and small TD errors it
    /// shrinks the critic to a constant, so 0 by default).
    #[arg(long, default_value_t = 0.0)]
    #[serde(default)]
    pub critic_weight_decay: f64,
    /// V critic: also fit V(Ψ(z, a)) to the same target as V(z′), Ψ frozen (not in the paper;
    /// without it the bootstrap and the actor read V only where it is never trained, and on the
    /// Baxter twin V grew far beyond any return; see RESULTS.md).
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub anchor_v: bool,
    /// Planning objective: f_Q (Eq. 11), f_r+Q (Eq. 12) or the final Q only.
    #[arg(long, value_enum, default_value = "q")]
    pub objective: agent::explore::Objective,
    /// Planning horizon H (H+1 planned actions).
    #[arg(long, default_value_t = 3)]
    pub horizon: usize,
    /// Episodes to train in all (a resumed run stops at the same total).
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// Training iterations after each episode (paper: 1000).
    #[arg(long, default_value_t = 1000)]
    pub iterations: usize,
    /// Minibatch size.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Replay buffer capacity (transitions).
    #[arg(long, default_value_t = 1_000_000)]
    pub replay: usize,
    /// Deterministic evaluation episodes after each training episode.
    #[arg(long, default_value_t = 1)]
    pub eval_episodes: usize,
    /// The observation entry holding a float vector used directly as the state (e.g. `state`);
    /// without it and without --embedding, a box observation is used whole.
    #[arg(long, conflicts_with = "embedding")]
    pub obs_key: Option<String>,
    /// A pretrained embedding (and Ψ) from `agent pretrain --out DIR`: states are its frozen
    /// latents of the image observation, stacked as it was pretrained.
    #[arg(long)]
    pub embedding: Option<PathBuf>,
    /// Start Ψ from the pretrained one in --embedding (otherwise from scratch).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub pretrained_psi: bool,
    /// Recorded demonstrations (`envserver serve --record DIR`) to seed the replay buffer with;
    /// needs --embedding.
    #[arg(long, requires = "embedding")]
    pub demos: Option<PathBuf>,
    /// How many successful demonstrations go into the replay buffer (paper: 5).
    #[arg(long, default_value_t = 5)]
    pub demo_successes: usize,
    /// Steps of Ψ's multi-step latent error diagnostic (the CSV's psi_error).
    #[arg(long, default_value_t = 5)]
    pub psi_error_steps: usize,
    /// Seed of networks, replay, noise and resets.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The run's directory: metrics.csv, run.json, checkpoint/.
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// CPU threads for the networks (1 is fastest for these sizes; run several seeds instead).
    #[arg(long, default_value_t = 1)]
    #[serde(skip)]
    pub threads: usize,
    /// Write a checkpoint every N episodes (and always after the last).
    #[arg(long, default_value_t = 10)]
    pub checkpoint_every: u64,
    /// Continue the run in --out from its checkpoint (starts afresh when it has none).
    #[arg(long)]
    #[serde(skip)]
    pub resume: bool,
    /// A TOML file of flags (`horizon = 3`); flags on the command line win.
    #[arg(long)]
    #[serde(skip)]
    pub config: Option<PathBuf>,
    /// When the env server dies, wait up to SECONDS for it to come back and go on training (an
    /// episode a restarted server cut off is kept as far as it got, its row marked
    /// `interrupted`); without it the run stops and `--resume` continues it.
    #[arg(long, value_name = "SECONDS", value_parser = seconds)]
    #[serde(skip)]
    pub reconnect: Option<f64>,
}

/// A duration flag: finite seconds ≥ 0.
fn seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s >= 0.0 => Ok(s),
        _ => Err(format!("{text:?} is not a number of seconds ≥ 0")),
    }
}

const METRICS: &str = "metrics.csv";
const RUN: &str = "run.json";
/// Flags that may differ between a run and its resumption.
const FREE: [&str; 3] = ["episodes", "out", "checkpoint_every"];

impl Default for TrainArgs {
    fn default() -> Self {
        match crate::Cli::try_parse_from(["agent", "train"]).expect("defaults parse").command {
            crate::Command::Train(a) => *a,
            _ => unreachable!("parsed a train command"),
        }
    }
}

fn comparable(args: &TrainArgs) -> serde_json::Value {
    let mut v = serde_json::to_value(args).expect("args serialise");
    FREE.iter().for_each(|k| {
        v.as_object_mut().expect("object").remove(*k);
    });
    v
}

/// Builds the trainer these flags describe, on a connected env.
pub fn build(a: &TrainArgs, env: ZenohEnv) -> Result<Trainer, String> {
    build_with(a, env, None)
}

/// [`build`], with an encoder given instead of the one the flags name (benchmarks).
pub fn build_with(a: &TrainArgs, env: ZenohEnv, given: Option<agent::train::Encoder>) -> Result<Trainer, String> {
    use agent::explore::{ExploreConfig, TrajOptConfig};
    let spec = env.spec().clone();
    let trajopt = TrajOptConfig { objective: a.objective, ..TrajOptConfig::paper(a.horizon, a.constrained) };
    let explore = ExploreConfig {
        trajopt,
        sigma: a.sigma,
        theta: a.theta,
        ..ExploreConfig::paper(a.explore, a.horizon, a.constrained)
    };
    let explorer = agent::explore::build(&spec, &explore, a.seed + 30).map_err(|e| e.to_string())?;
    let filter = match a.filter {
        true => Some(
            agent::explore::filter::SafetyFilter::from_spec(&spec)
                .map_err(|e| e.to_string())?
                .ok_or("--filter true needs an env with a joint_box (position-delta control)")?,
        ),
        false => None,
    };
    let pretrained = match &a.embedding {
        Some(dir) => Some(agent::pretrain::Pretrained::load(dir).map_err(|e| e.to_string())?),
        None => None,
    };
    let (encoder, pretrained_psi) = match pretrained {
        Some(p) => {
            if p.spec_sha256 != spec.hash() {
                eprintln!(
                    "agent: note: the embedding in {} was pretrained on recordings of another env spec",
                    a.embedding.as_ref().expect("given").display()
                );
            }
            let enc =
                agent::train::Encoder::Image { key: p.cfg.image_key.clone(), tcn: Box::new(p.tcn), stack: p.cfg.stack };
            (enc, Some(p.psi))
        }
        None => (agent::train::Encoder::Vector { key: a.obs_key.clone() }, None),
    };
    let encoder = given.unwrap_or(encoder);
    let cfg = agent::train::TrainConfig {
        iterations: a.iterations,
        batch: a.batch,
        replay: a.replay,
        eval_episodes: a.eval_episodes,
        psi_error_steps: a.psi_error_steps,
        seed: a.seed,
    };
    let (critic, anchor_v, critic_weight_decay) = (a.critic, a.anchor_v, a.critic_weight_decay);
    let mut trainer = Trainer::new(
        env,
        encoder,
        move |s, m| agent::ddpg::DdpgConfig {
            anchor_v,
            critic_weight_decay,
            ..agent::ddpg::DdpgConfig::paper(s, m, critic)
        },
        explorer,
        filter,
        a.objective,
        cfg,
    )
    .map_err(|e| e.to_string())?;
    if let (Some(psi), true) = (&pretrained_psi, a.pretrained_psi) {
        if psi.config() != trainer.psi.config() {
            return Err(format!(
                "the pretrained Ψ in {} has sizes {:?}, this env needs {:?}; pass --pretrained-psi false",
                a.embedding.as_ref().expect("given").display(),
                psi.config(),
                trainer.psi.config()
            ));
        }
        trainer.psi.params().copy_from(psi.params()).map_err(|e| e.to_string())?;
    }
    if let (agent::train::Encoder::Image { key, tcn, stack }, Some(dir)) = (&trainer.encoder, &a.demos) {
        let (low, high) = spec.action_space.box_bounds().expect("checked by Trainer::new");
        let recs = agent::pretrain::open_recordings(dir).map_err(|e| e.to_string())?;
        let eps = agent::pretrain::demo_episodes(tcn, &recs, key.as_deref(), *stack, &low, &high)
            .map_err(|e| e.to_string())?;
        let n = agent::pretrain::seed_replay(&mut trainer.replay, &eps, a.demo_successes);
        if n < a.demo_successes {
            eprintln!("agent: note: only {n} successful demonstrations in {}", dir.display());
        }
    }
    Ok(trainer)
}

fn csv_err(path: &Path, e: impl std::fmt::Display) -> String {
    format!("{}: {e}", path.display())
}

/// Rows of a metrics file with `episode < keep`, rewritten in place; returns how many remain.
fn truncate_metrics(path: &Path, keep: u64) -> Result<usize, String> {
    let mut rows: Vec<EpisodeMetrics> = Vec::new();
    let mut reader = csv::Reader::from_path(path).map_err(|e| csv_err(path, e))?;
    for row in reader.deserialize() {
        let row: EpisodeMetrics = row.map_err(|e| csv_err(path, e))?;
        if row.episode < keep {
            rows.push(row);
        }
    }
    let tmp = path.with_extension("csv.tmp");
    let mut w = csv::Writer::from_path(&tmp).map_err(|e| csv_err(&tmp, e))?;
    for r in &rows {
        w.serialize(r).map_err(|e| csv_err(&tmp, e))?;
    }
    if rows.is_empty() {
        w.write_record(EpisodeMetrics::COLUMNS).map_err(|e| csv_err(&tmp, e))?;
    }
    w.flush().map_err(|e| csv_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| csv_err(path, e))?;
    Ok(rows.len())
}

/// candle splits work over RAYON_NUM_THREADS threads, read whenever it splits: set it before
/// any tensor op.
pub fn set_threads(n: usize) {
    std::env::set_var("RAYON_NUM_THREADS", n.max(1).to_string());
}

/// `agent train`.
pub fn train(a: TrainArgs) -> Result<(), String> {
    set_threads(a.threads);
    let out = a.out.clone();
    let csv_path = out.join(METRICS);
    let run_path = out.join(RUN);
    let checkpoint = agent::train::latest_checkpoint(&out);
    if !a.resume && (checkpoint.is_some() || csv_path.exists()) {
        return Err(format!(
            "{} already holds a run; pass --resume to continue it, or choose another --out",
            out.display()
        ));
    }
    let rows = agent::train::metrics_rows(&csv_path);
    if a.resume && checkpoint.is_none() && rows > 0 {
        // Starting over would overwrite the CSV: results must never be lost to a flag.
        return Err(format!(
            "--resume: {} holds {rows} episodes but {} has no checkpoint to continue from (checkpoints stay on the machine that wrote them); move metrics.csv away to start the run over",
            csv_path.display(),
            out.display()
        ));
    }
    if let (true, Ok(text)) = (a.resume, std::fs::read_to_string(&run_path)) {
        let stored: TrainArgs = serde_json::from_str(&text).map_err(|e| csv_err(&run_path, e))?;
        if comparable(&stored) != comparable(&a) {
            return Err(format!(
                "--resume: the flags differ from the run in {} ({}); resume with the same flags (only --episodes, --out and --checkpoint-every may change)",
                out.display(),
                run_path.display()
            ));
        }
    }
    let env = ZenohEnv::connect(&a.conn.env, a.conn.config()).map_err(|e| e.to_string())?;
    let mut trainer = build(&a, env)?;
    trainer.set_reconnect(a.reconnect.map(std::time::Duration::from_secs_f64));
    std::fs::create_dir_all(&out).map_err(|e| csv_err(&out, e))?;
    let stored = serde_json::to_value(&a).expect("args serialise");
    std::fs::write(&run_path, serde_json::to_string_pretty(&stored).expect("json"))
        .map_err(|e| csv_err(&run_path, e))?;
    let mut writer = match (&checkpoint, a.resume) {
        (Some(dir), true) => {
            trainer.load_checkpoint(dir).map_err(|e| e.to_string())?;
            let kept = match csv_path.exists() {
                true => truncate_metrics(&csv_path, trainer.episodes_done())?,
                false => 0,
            };
            if kept as u64 != trainer.episodes_done() {
                return Err(format!(
                    "{} has {kept} rows before episode {}; the metrics were edited or lost",
                    csv_path.display(),
                    trainer.episodes_done()
                ));
            }
            eprintln!("agent: resuming {} at episode {}", out.display(), trainer.episodes_done());
            let file = std::fs::OpenOptions::new().append(true).open(&csv_path).map_err(|e| csv_err(&csv_path, e))?;
            csv::WriterBuilder::new().has_headers(false).from_writer(file)
        }
        _ => {
            let file = std::fs::File::create(&csv_path).map_err(|e| csv_err(&csv_path, e))?;
            let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(file);
            w.write_record(EpisodeMetrics::COLUMNS).map_err(|e| csv_err(&csv_path, e))?;
            w
        }
    };
    let ckpt_cfg = serde_json::json!({ "args": stored });
    let bar = indicatif::ProgressBar::new(a.episodes);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes {msg} [{elapsed_precise}<{eta}]")
            .expect("template"),
    );
    bar.set_position(trainer.episodes_done());
    while trainer.episodes_done() < a.episodes {
        let m = trainer.episode().map_err(|e| e.to_string())?;
        writer.serialize(&m).map_err(|e| csv_err(&csv_path, e))?;
        writer.flush().map_err(|e| csv_err(&csv_path, e))?;
        let done = trainer.episodes_done();
        if done % a.checkpoint_every.max(1) == 0 || done == a.episodes {
            trainer.save_checkpoint(&out, &ckpt_cfg).map_err(|e| e.to_string())?;
        }
        bar.set_message(format!("explore {:.2} eval {:.2}", m.explore_return, m.eval_return));
        bar.inc(1);
        let line = format!(
            "episode {}: exploration return {:.3}, evaluation return {:.3}{}",
            m.episode,
            m.explore_return,
            m.eval_return,
            if m.termination.is_empty() { String::new() } else { format!(" ({})", m.termination) }
        );
        // A hidden bar (output to a file, as in experiments) drops println; logs still want the line.
        match bar.is_hidden() {
            true => println!("{line}"),
            false => bar.println(line),
        }
    }
    bar.finish_and_clear();
    println!("metrics: {}", csv_path.display());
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

/// The flags a run directory was trained with (its run.json).
pub fn load_run_args(run: &Path) -> Result<TrainArgs, String> {
    let run_path = run.join(RUN);
    let text = std::fs::read_to_string(&run_path).map_err(|err| {
        format!("{}: {err}; is {} a run directory of `agent train`?", run_path.display(), run.display())
    })?;
    serde_json::from_str(&text).map_err(|err| csv_err(&run_path, err))
}

/// `agent eval`: the trained actor's returns, without exploration.
pub fn eval(e: EvalArgs) -> Result<(), String> {
    let mut a = load_run_args(&e.run)?;
    a.conn = e.conn.clone();
    // The replay buffer is not used for evaluation; keep the allocation small.
    a.replay = 1;
    a.demos = None;
    set_threads(1);
    let dir = agent::train::latest_checkpoint(&e.run).ok_or_else(|| {
        format!("{} has no checkpoint yet; train longer or lower --checkpoint-every", e.run.display())
    })?;
    let env = ZenohEnv::connect(&e.conn.env, e.conn.config()).map_err(|err| err.to_string())?;
    let mut trainer = build(&a, env)?;
    trainer.load_policy(&dir).map_err(|err| err.to_string())?;
    let (mut total, mut successes) = (0.0, 0);
    for k in 0..e.episodes {
        let (ret, ok) = trainer.policy_episode(e.seed + k).map_err(|err| err.to_string())?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stored_run_without_newer_flags_compares_equal_to_their_defaults() {
        let args = TrainArgs { horizon: 5, ..TrainArgs::default() };
        let mut stored = serde_json::to_value(&args).unwrap();
        stored.as_object_mut().unwrap().remove("sigma");
        let back: TrainArgs = serde_json::from_value(stored).unwrap();
        assert_eq!((back.sigma, back.horizon), (0.5, 5));
        assert_eq!(comparable(&back), comparable(&args));
        let other = TrainArgs { sigma: 0.2, ..args.clone() };
        assert_ne!(comparable(&other), comparable(&args), "a changed flag is a different run");
        let longer = TrainArgs { episodes: 900, ..args.clone() };
        assert_eq!(comparable(&longer), comparable(&args), "--episodes may grow on resume");
    }
}
