//! The `agent` command line. Every subcommand's flags are documented in `agent <cmd> --help`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

mod config;
mod diagnose_cmd;
mod pretrain_cmd;
mod train_cmd;

use agent::bench;

// Tensor ops allocate and free large temporaries every step; glibc returns them to the kernel and
// page-faults them back in (a tenth of a training iteration). mimalloc keeps them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use agent::env::{ClientConfig, EnvError, ZenohEnv, DEFAULT_ENDPOINT};
use clap::{Args, Parser, Subcommand};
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
        which: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Step round trip (median, p99) beside a bare Zenoh echo and a Unix-socket echo.
    Step {
        #[command(flatten)]
        conn: Conn,
        /// Key of a bare echo queryable (`python -m envserver echo --key ...`) to compare with.
        #[arg(long)]
        echo_key: Option<String>,
        /// Endpoint(s) of the echo's process.
        #[arg(long)]
        echo_connect: Vec<String>,
        /// Unix socket of a length-prefixed echo server to compare with.
        #[arg(long)]
        unix: Option<PathBuf>,
        /// Timed round trips per measurement.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Untimed round trips before timing.
        #[arg(long, default_value_t = 200)]
        warmup: usize,
        /// Print one JSON line instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// One env step in a `step_batch` of a vectorised server (`envserver serve --num-envs N`)
    /// beside the same steps one query each and a bare Zenoh echo of the batch; per env step.
    Batch {
        #[command(flatten)]
        conn: Conn,
        /// Key of a bare echo queryable replying a batch reply's size, to compare with.
        #[arg(long)]
        echo_key: Option<String>,
        /// Endpoint(s) of the echo's process.
        #[arg(long)]
        echo_connect: Vec<String>,
        /// Timed batches per measurement.
        #[arg(long, default_value_t = 500)]
        batches: usize,
        /// Untimed batches before timing.
        #[arg(long, default_value_t = 50)]
        warmup: usize,
        /// Print one JSON line instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Transitions per second collected from several env servers at once (1, 2, 4 …), beside
    /// the same servers stepped one after another.
    Fleet {
        #[command(flatten)]
        conn: Conn,
        /// The servers' key prefixes (comma-separated); --env is ignored.
        #[arg(long, value_delimiter = ',', required = true)]
        envs: Vec<String>,
        /// Fleet sizes to measure, each at most the number of --envs.
        #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
        counts: Vec<usize>,
        /// Timed steps per server per measurement.
        #[arg(long, default_value_t = 500)]
        steps: usize,
        /// Print one JSON line instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Training-update throughput (DDPG iteration with Q and V critic, TCN update) in candle,
    /// beside the identical PyTorch loop (scripts/bench_learn_torch.py) run in the same process tree.
    Learn {
        /// CPU threads for both candle (RAYON_NUM_THREADS) and PyTorch (set_num_threads).
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Timed DDPG iterations.
        #[arg(long, default_value_t = 300)]
        iters: usize,
        /// Timed TCN updates.
        #[arg(long, default_value_t = 20)]
        tcn_iters: usize,
        /// A Python with PyTorch for the baseline (Debian's python3-torch is CPU-only).
        #[arg(long, default_value = "/usr/bin/python3")]
        torch_python: String,
        /// The PyTorch twin of the loops.
        #[arg(long, default_value = "scripts/bench_learn_torch.py")]
        torch_script: PathBuf,
        /// Skip the PyTorch baseline.
        #[arg(long)]
        no_torch: bool,
    },
    /// Env steps collected per second by each explorer (learning excluded) beside the env's own
    /// rate with random actions, and the time per step split into env, embedding and planning.
    Collect(CollectArgs),
    /// Planning time per call (initial plan + 20 iterations) for several horizons, unconstrained
    /// (L-BFGS) and constrained (SCP), beside torch.optim.LBFGS on the same weights.
    Plan {
        /// An env whose constraints the constrained planner respects (e.g. the Baxter twin); without
        /// it only the action box is used.
        #[arg(long)]
        env: Option<String>,
        /// Zenoh endpoint(s) of that env.
        #[arg(long)]
        connect: Vec<String>,
        /// Horizons to time.
        #[arg(long, value_delimiter = ',', default_value = "1,3,10,20")]
        horizons: Vec<usize>,
        /// Timed planning calls per horizon.
        #[arg(long, default_value_t = 20)]
        calls: usize,
        /// A Python with PyTorch for the baseline.
        #[arg(long, default_value = "/usr/bin/python3")]
        torch_python: String,
        /// The PyTorch twin of the planner.
        #[arg(long, default_value = "scripts/bench_plan_torch.py")]
        torch_script: PathBuf,
        /// Skip the PyTorch baseline.
        #[arg(long)]
        no_torch: bool,
    },
}

/// `agent bench collect`'s flags.
#[derive(Args)]
struct CollectArgs {
    #[command(flatten)]
    conn: Conn,
    /// A pretrained embedding; without it, states are a freshly initialised embedding of
    /// --image-key (same cost), or the --obs-key vector.
    #[arg(long)]
    embedding: Option<PathBuf>,
    /// The image entry to embed when no --embedding is given; `none` uses --obs-key instead.
    #[arg(long, default_value = "image")]
    image_key: String,
    /// Latents per state for the fresh embedding (Baxter 1, cheetah 3).
    #[arg(long, default_value_t = 1)]
    stack: usize,
    /// Vector observation entry, with --image-key none.
    #[arg(long)]
    obs_key: Option<String>,
    /// Planning horizon of the trajopt explorers.
    #[arg(long, default_value_t = 3)]
    horizon: usize,
    /// Episodes per explorer.
    #[arg(long, default_value_t = 5)]
    episodes: u64,
    /// Explorers to time.
    #[arg(long, value_delimiter = ',', default_value = "ou,gaussian,trajopt-unconstrained,trajopt-constrained")]
    explorers: Vec<String>,
    /// Print a Markdown table.
    #[arg(long)]
    markdown: bool,
}

/// `agent plot`'s flags.
#[derive(Args)]
struct PlotArgs {
    /// A run directory (with metrics.csv) or an experiment directory (METHOD/seedK/metrics.csv).
    dir: PathBuf,
    /// Episodes per success window (Table I: 50).
    #[arg(long, default_value_t = 50)]
    window: usize,
    /// Equal blocks of episodes for returns.md's mean returns (3: episodes 1–10, 11–20, 21–30 of 30).
    #[arg(long, default_value_t = 3)]
    blocks: usize,
    /// Savitzky–Golay smoothing (window 21, order 1) of the mean curves.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    smooth: bool,
    /// Success of the exploration episodes (the paper's executions) or of the evaluation episodes.
    #[arg(long, default_value = "explore", value_parser = ["explore", "eval"])]
    success: String,
    /// A TOML file of flags; flags on the command line win.
    #[arg(long)]
    config: Option<PathBuf>,
}

/// How to reach an env.
#[derive(Args, Clone)]
pub struct Conn {
    /// The env's key prefix, as given to `envserver serve --key`.
    #[arg(long, default_value = "rlenv/mock")]
    env: String,
    /// Zenoh endpoint(s) to connect to (default tcp/127.0.0.1:7447 unless --zenoh-config is given).
    #[arg(long)]
    connect: Vec<String>,
    /// A Zenoh configuration file (JSON5) replacing the default peer-on-loopback one.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Client id (liveliness key chunk); random when absent.
    #[arg(long)]
    client_id: Option<String>,
    /// Seconds to wait for the env server to appear.
    #[arg(long, default_value_t = 10.0)]
    connect_timeout: f64,
}

impl Default for Conn {
    fn default() -> Self {
        Self {
            env: "rlenv/mock".into(),
            connect: Vec::new(),
            zenoh_config: None,
            client_id: None,
            connect_timeout: 10.0,
        }
    }
}

impl Conn {
    fn config(&self) -> ClientConfig {
        let connect = match (self.connect.is_empty(), &self.zenoh_config) {
            (true, None) => vec![DEFAULT_ENDPOINT.to_owned()],
            _ => self.connect.clone(),
        };
        ClientConfig {
            connect,
            zenoh_config: self.zenoh_config.clone(),
            client_id: self.client_id.clone(),
            connect_timeout: Duration::from_secs_f64(self.connect_timeout),
            ..ClientConfig::default()
        }
    }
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

/// What `main` prints: an env's typed error, or a command's own message (which already says what
/// to do; wrapping it as an env misuse would mislabel a typo in a config file).
#[derive(Debug, thiserror::Error)]
enum CliError {
    #[error(transparent)]
    Env(#[from] EnvError),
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
        Command::Pretrain(args) => pretrain_cmd::pretrain(args).map_err(CliError::Command)?,
        Command::Train(args) => train_cmd::train(*args).map_err(CliError::Command)?,
        Command::Eval(args) => train_cmd::eval(args).map_err(CliError::Command)?,
        Command::Diagnose(args) => diagnose_cmd::diagnose(args).map_err(CliError::Command)?,
        Command::Experiment { file, resume } => experiment(&file, resume).map_err(CliError::Command)?,
        Command::Plot(args) => plot(&args).map_err(CliError::Command)?,
        Command::Bench { which: BenchCommand::Step { conn, echo_key, echo_connect, unix, steps, warmup, json } } => {
            let cfg = bench::StepBenchConfig {
                env: conn.env.clone(),
                client: conn.config(),
                echo_key,
                echo_connect: if echo_connect.is_empty() { conn.config().connect } else { echo_connect },
                unix,
                steps,
                warmup,
            };
            let result = bench::run(&cfg)?;
            match json {
                true => println!("{}", serde_json::to_string(&result).expect("json")),
                false => print!("{}", bench::table(&result)),
            }
        }
        Command::Bench { which: BenchCommand::Fleet { conn, envs, counts, steps, json } } => {
            let cfg = bench::fleet::FleetBenchConfig { envs, client: conn.config(), counts, steps };
            let rows = bench::fleet::run(&cfg)?;
            match json {
                true => println!("{}", serde_json::to_string(&rows).expect("json")),
                false => print!("{}", bench::fleet::table(&rows)),
            }
        }
        Command::Bench { which: BenchCommand::Batch { conn, echo_key, echo_connect, batches, warmup, json } } => {
            let cfg = bench::batch::BatchBenchConfig {
                env: conn.env.clone(),
                client: conn.config(),
                echo_key,
                echo_connect: if echo_connect.is_empty() { conn.config().connect } else { echo_connect },
                batches,
                warmup,
            };
            let result = bench::batch::run(&cfg)?;
            match json {
                true => println!("{}", serde_json::to_string(&result).expect("json")),
                false => print!("{}", bench::batch::table(&result)),
            }
        }
        Command::Bench {
            which: BenchCommand::Learn { threads, iters, tcn_iters, torch_python, torch_script, no_torch },
        } => {
            // candle reads RAYON_NUM_THREADS whenever it splits work; set it before any tensor op.
            std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
            let cfg = bench::learn::LearnBenchConfig { iters, tcn_iters, ..Default::default() };
            let candle = bench::learn::candle_rates(&cfg).map_err(|e| CliError::Command(format!("candle: {e}")))?;
            let torch = match no_torch {
                true => None,
                false => Some(
                    bench::learn::torch_rates(&torch_python, &torch_script, &cfg, threads)
                        .map_err(CliError::Command)?,
                ),
            };
            print!("{}", bench::learn::table(threads, &candle, torch.as_ref()));
        }
        Command::Bench { which: BenchCommand::Collect(c) } => {
            train_cmd::set_threads(1);
            let cfg = bench::collect::CollectBenchConfig {
                env: c.conn.env.clone(),
                client: c.conn.config(),
                embedding: c.embedding,
                image_key: c.image_key,
                stack: c.stack,
                obs_key: c.obs_key,
                horizon: c.horizon,
                episodes: c.episodes,
                explorers: c.explorers,
            };
            let rows = bench::collect::run(&cfg).map_err(CliError::Command)?;
            print!("{}", bench::collect::table(&cfg, &rows, c.markdown));
        }
        Command::Bench {
            which: BenchCommand::Plan { env, connect, horizons, calls, torch_python, torch_script, no_torch },
        } => {
            std::env::set_var("RAYON_NUM_THREADS", "1");
            let spec = match env {
                Some(key) => {
                    let conn = Conn { env: key, connect, zenoh_config: None, client_id: None, connect_timeout: 10.0 };
                    ZenohEnv::connect(&conn.env, conn.config())?.spec().clone()
                }
                None => bench::plan::box_only_spec(6),
            };
            let mut rows =
                bench::plan::candle_rows(&spec, &horizons, calls).map_err(|e| CliError::Command(e.to_string()))?;
            if !no_torch {
                let dir = std::env::temp_dir().join(format!("agent-bench-{}", std::process::id()));
                let torch = bench::plan::torch_ms(&torch_python, &torch_script, &horizons, calls, &dir)
                    .map_err(CliError::Command)?;
                rows.iter_mut().for_each(|r| r.torch_ms = torch.get(&r.horizon).copied());
                let _ = std::fs::remove_dir_all(dir);
            }
            print!("{}", bench::plan::table(&rows));
        }
    }
    Ok(())
}

fn experiment(file: &std::path::Path, resume: bool) -> Result<(), String> {
    let cfg = agent::experiment::ExperimentConfig::load(file).map_err(|e| e.to_string())?;
    let bin = std::env::current_exe().map_err(|e| format!("cannot find the agent binary: {e}"))?;
    let outcomes = agent::experiment::run(&cfg, &bin, resume, file).map_err(|e| e.to_string())?;
    for o in &outcomes {
        println!("{} seed {}: {} ({:.0} s)", o.method, o.seed, o.status, o.seconds);
    }
    let opts = agent::report::ReportOptions::default();
    let report = agent::report::report_dir(&cfg.out, &opts).map_err(|e| e.to_string())?;
    print!("{}", report.to_text());
    println!("plot: {}", cfg.out.join("curves.png").display());
    Ok(())
}

fn plot(a: &PlotArgs) -> Result<(), String> {
    let column = match a.success.as_str() {
        "eval" => agent::report::SuccessColumn::Eval,
        _ => agent::report::SuccessColumn::Explore,
    };
    let mut opts = agent::report::ReportOptions::default();
    opts.success.window = a.window;
    opts.success.column = column;
    opts.returns.blocks = a.blocks;
    opts.plot.smooth = a.smooth;
    let report = agent::report::report_dir(&a.dir, &opts).map_err(|e| e.to_string())?;
    print!("{}", report.to_text());
    println!("plot: {}", a.dir.join("curves.png").display());
    println!("returns: {}", a.dir.join("returns.md").display());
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
