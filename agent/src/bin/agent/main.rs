//! The `agent` command line. Every subcommand's flags are documented in `agent <cmd> --help`.

use std::path::PathBuf;
use std::process::ExitCode;

mod bench_cmd;
mod config;
mod conn;
mod diagnose_cmd;
mod pretrain_cmd;
mod train_cmd;

// Tensor ops allocate and free large temporaries every step; glibc returns them to the kernel and
// page-faults them back in (a tenth of a training iteration). mimalloc keeps them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use agent::env::{EnvError, ZenohEnv};
use clap::{Args, Parser, Subcommand};
pub use conn::Conn;
use rand::SeedableRng;

/// DDPG from pixels with latent trajectory-optimised exploration, over Zenoh envs.
///
/// Every subcommand takes `--config FILE.toml` whose keys are its flags; the command line wins.
#[derive(Parser)]
#[command(version, about, args_override_self = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print an env's spec (spaces, timeouts, constraints) as JSON.
    Spec {
        #[command(flatten)]
        conn: Conn,
    },
    /// Run episodes with uniformly random actions and print each episode's return.
    Random {
        #[command(flatten)]
        conn: Conn,
        /// Episodes to run.
        #[arg(long, default_value_t = 3)]
        episodes: u64,
        /// Seed of the first reset (later resets continue the env's RNG) and of the actions.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Train the embedding (E, D) and Ψ from recorded demonstrations.
    Pretrain(pretrain_cmd::PretrainArgs),
    /// Train DDPG on an env with the chosen explorer (Algorithm 1); one CSV row per episode,
    /// checkpoints, `--resume`.
    Train(Box<train_cmd::TrainArgs>),
    /// Run a trained policy deterministically and print its returns and success rate.
    Eval(train_cmd::EvalArgs),
    /// Measure a trained run's Ψ, critic and actor on its own replay buffer (Ψ against "no
    /// change", the critic's value of successes and exits, the actor's claimed gain and
    /// saturation), then print deterministic episodes step by step.
    Diagnose(diagnose_cmd::DiagnoseArgs),
    /// Every method × seed of an experiment file, in parallel over its env keys; then the plot
    /// and the success table.
    ///
    /// Each run is an `agent train` process in OUT/<method>/seed<k>/ (its log in log.txt), one
    /// run per env key at a time. The file (TOML):
    ///
    ///   out = "results/baxter/table1"
    ///   seeds = [0, 1, 2, 3, 4]
    ///   envs = ["rlenv/twin-0", "rlenv/twin-1"]     # one run at a time on each
    ///   [server]                                     # optional: start one server per key,
    ///   command = [".venv/bin/python", "-m", "envserver", "serve", "py_envs/BaxterInsertionTwin-v0"]
    ///   base_port = 7600                             # key i on tcp/127.0.0.1:(base_port + i)
    ///   [train]                                      # `agent train` flags for every method
    ///   episodes = 300
    ///   critic = "v"
    ///   [methods.ou]                                 # each method's own flags
    ///   explore = "ou"
    ///   [methods.trajopt-h3]
    ///   explore = "trajopt"
    ///   horizon = 3
    ///
    /// Without [server], give `connect = ["tcp/..."]` for servers you started. OUT gets a copy
    /// of the file (experiment.toml), one line per session in sessions.jsonl (command, commit,
    /// wall time), curves.png and success.md.
    #[command(verbatim_doc_comment)]
    Experiment {
        /// The experiment file (TOML).
        file: PathBuf,
        /// Skip finished runs and continue unfinished ones from their checkpoints.
        #[arg(long)]
        resume: bool,
    },
    /// Learning curves (PNG), the Table-I success table and the block-mean returns of a run or experiment directory.
    Plot(PlotArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        which: bench_cmd::BenchCommand,
    },
}

/// `agent plot`'s flags.
#[derive(Args)]
struct PlotArgs {
    /// A run directory (with metrics.csv) or an experiment directory (METHOD/seedK/metrics.csv).
    dir: PathBuf,
    /// Episodes per success window (Table I: 50).
    #[arg(long, default_value_t = agent::report::ReportOptions::default().success.window)]
    window: usize,
    /// Equal blocks of episodes for returns.md's mean returns (3: episodes 1–10, 11–20, 21–30 of 30).
    #[arg(long, default_value_t = agent::report::ReportOptions::default().returns.blocks)]
    blocks: usize,
    /// Savitzky–Golay smoothing (window 21, order 1) of the mean curves.
    #[arg(long, default_value_t = agent::report::ReportOptions::default().plot.smooth, action = clap::ArgAction::Set)]
    smooth: bool,
    /// Success of the exploration episodes (the paper's executions) or of the evaluation episodes.
    #[arg(long, default_value = "explore", value_parser = ["explore", "eval"])]
    success: String,
    /// A TOML file of flags; flags on the command line win.
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let argv = match config::expand(std::env::args().collect()) {
        Ok(argv) => argv,
        Err(e) => {
            eprintln!("agent: {e}");
            return ExitCode::FAILURE;
        }
    };
    match run(Cli::parse_from(argv)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("agent: {e}");
            ExitCode::FAILURE
        }
    }
}

/// What `main` prints: the library's typed error, each of which says what to do, or a
/// command's own message.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Train(#[from] agent::train::TrainError),
    #[error(transparent)]
    RunDir(#[from] agent::train::RunDirError),
    #[error(transparent)]
    Experiment(#[from] agent::experiment::ExperimentError),
    #[error(transparent)]
    Report(#[from] agent::report::ReportError),
    #[error(transparent)]
    Pretrain(#[from] agent::pretrain::PretrainError),
    #[error(transparent)]
    Demos(#[from] agent::demos::DemosError),
    #[error(transparent)]
    Bench(#[from] agent::bench::BenchError),
    /// A command's own message (a run with no checkpoint yet, an output that exists).
    #[error("{0}")]
    Command(String),
}

fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Spec { conn } => {
            let env = ZenohEnv::connect(&conn.env, conn.config())?;
            let value: agent::env::Value = agent::env::decode(&agent::env::encode(env.spec()))?;
            println!("{}", serde_json::to_string_pretty(&value.to_json()).expect("json"));
        }
        Command::Random { conn, episodes, seed } => random_episodes(&conn, episodes, seed)?,
        Command::Pretrain(args) => pretrain_cmd::pretrain(args)?,
        Command::Train(args) => train_cmd::train(*args)?,
        Command::Eval(args) => train_cmd::eval(args)?,
        Command::Diagnose(args) => diagnose_cmd::diagnose(args)?,
        Command::Experiment { file, resume } => experiment(&file, resume)?,
        Command::Plot(args) => plot(&args)?,
        Command::Bench { which } => bench_cmd::bench_cmd(which)?,
    }
    Ok(())
}

fn experiment(file: &std::path::Path, resume: bool) -> Result<(), CliError> {
    let cfg = agent::experiment::ExperimentConfig::load(file)?;
    let bin = std::env::current_exe().map_err(|e| CliError::Command(format!("cannot find the agent binary: {e}")))?;
    let outcomes = agent::experiment::run(&cfg, &bin, resume, file)?;
    for o in &outcomes {
        println!("{} seed {}: {} ({:.0} s)", o.method, o.seed, o.status, o.seconds);
    }
    let opts = agent::report::ReportOptions::default();
    let report = agent::report::report_dir(&cfg.out, &opts)?;
    print!("{}", report.to_text());
    println!("plot: {}", report.curves.display());
    Ok(())
}

fn plot(a: &PlotArgs) -> Result<(), CliError> {
    let column = match a.success.as_str() {
        "eval" => agent::report::SuccessColumn::Eval,
        _ => agent::report::SuccessColumn::Explore,
    };
    let mut opts = agent::report::ReportOptions::default();
    opts.success.window = a.window;
    opts.success.column = column;
    opts.returns.blocks = a.blocks;
    opts.plot.smooth = a.smooth;
    let report = agent::report::report_dir(&a.dir, &opts)?;
    print!("{}", report.to_text());
    println!("plot: {}", report.curves.display());
    println!("returns: {}", report.returns_markdown.display());
    Ok(())
}

fn random_episodes(conn: &Conn, episodes: u64, seed: u64) -> Result<(), EnvError> {
    let mut env = ZenohEnv::connect(&conn.env, conn.config())?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    println!("env {} ({}), random actions", conn.env, env.spec().name);
    for k in 0..episodes {
        env.reset(if k == 0 { Some(seed) } else { None })?;
        let (mut ret, mut steps) = (0.0, 0u64);
        let end = loop {
            let step = env.step(env.spec().action_space.sample(&mut rng))?;
            ret += step.reward;
            steps += 1;
            if step.terminated || step.truncated {
                break step.termination().unwrap_or("ended").to_owned();
            }
        };
        println!("episode {k}: return {ret:.4} over {steps} steps ({end})");
    }
    env.release()
}
