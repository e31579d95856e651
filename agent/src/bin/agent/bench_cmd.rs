//! `agent bench …`: each benchmark's flags, and the call that measures and prints it.

use std::path::PathBuf;

use agent::bench;
use agent::env::ZenohEnv;
use agent::explore::scp::QpSolver;
use clap::{Args, Subcommand};

use crate::conn::Conn;
use crate::{train_cmd, CliError};

#[derive(Subcommand)]
pub enum BenchCommand {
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
        /// Contexts (start pose and latent) planned from: the first eight are the tables' own;
        /// more give a mean value less sensitive to where one context's SCP path ends.
        #[arg(long, default_value_t = 8)]
        contexts: usize,
        /// The solver of the constrained planner's QPs (both SCP columns).
        #[arg(long, value_enum, default_value_t = agent::explore::scp::ScpConfig::default().solver)]
        plan_qp: QpSolver,
    },
}

/// `agent bench collect`'s flags.
#[derive(Args)]
pub struct CollectArgs {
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

/// Runs one benchmark and prints its table (or JSON line).
pub fn bench_cmd(which: BenchCommand) -> Result<(), CliError> {
    match which {
        BenchCommand::Step { conn, echo_key, echo_connect, unix, steps, warmup, json } => {
            let echo_connect = if echo_connect.is_empty() { conn.config().connect } else { echo_connect };
            let cfg = bench::StepBenchConfig {
                env: conn.env.clone(),
                client: conn.config(),
                echo_key,
                echo_connect,
                unix,
                steps,
                warmup,
            };
            show(json, &bench::run(&cfg)?, bench::table);
        }
        BenchCommand::Fleet { conn, envs, counts, steps, json } => {
            let cfg = bench::fleet::FleetBenchConfig { envs, client: conn.config(), counts, steps };
            show(json, &bench::fleet::run(&cfg)?, |rows| bench::fleet::table(rows));
        }
        BenchCommand::Batch { conn, echo_key, echo_connect, batches, warmup, json } => {
            let echo_connect = if echo_connect.is_empty() { conn.config().connect } else { echo_connect };
            let cfg = bench::batch::BatchBenchConfig {
                env: conn.env.clone(),
                client: conn.config(),
                echo_key,
                echo_connect,
                batches,
                warmup,
            };
            show(json, &bench::batch::run(&cfg)?, bench::batch::table);
        }
        BenchCommand::Learn { threads, iters, tcn_iters, torch_python, torch_script, no_torch } => {
            train_cmd::set_threads(threads);
            let cfg = bench::learn::LearnBenchConfig { iters, tcn_iters, ..Default::default() };
            let candle = bench::learn::candle_rates(&cfg).map_err(bench::BenchError::from)?;
            let torch = match no_torch {
                true => None,
                false => Some(bench::learn::torch_rates(&torch_python, &torch_script, &cfg, threads)?),
            };
            print!("{}", bench::learn::table(threads, &candle, torch.as_ref()));
        }
        BenchCommand::Collect(c) => {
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
            let rows = bench::collect::run(&cfg)?;
            print!("{}", bench::collect::table(&cfg, &rows, c.markdown));
        }
        BenchCommand::Plan {
            env,
            connect,
            horizons,
            calls,
            contexts,
            torch_python,
            torch_script,
            no_torch,
            plan_qp,
        } => {
            let torch = (!no_torch).then_some((torch_python.as_str(), torch_script.as_path()));
            plan(
                env.map(|key| Conn { env: key, connect, ..Conn::default() }),
                &horizons,
                (calls, contexts),
                torch,
                plan_qp,
            )?;
        }
    }
    Ok(())
}

/// Prints `value` as one JSON line, or as its table.
fn show<T: serde::Serialize>(json: bool, value: &T, table: impl FnOnce(&T) -> String) {
    match json {
        true => println!("{}", serde_json::to_string(value).expect("a benchmark's result serialises")),
        false => print!("{}", table(value)),
    }
}

/// `agent bench plan`: the planners on `conn`'s spec (else the action box only), beside the
/// PyTorch twin run by `torch` (python, script) unless it is `None`.
fn plan(
    conn: Option<Conn>,
    horizons: &[usize],
    (calls, contexts): (usize, usize),
    torch: Option<(&str, &std::path::Path)>,
    qp: QpSolver,
) -> Result<(), CliError> {
    train_cmd::set_threads(1);
    let spec = match conn {
        Some(conn) => ZenohEnv::connect(&conn.env, conn.config())?.spec().clone(),
        None => bench::plan::box_only_spec(6),
    };
    let mut rows = bench::plan::candle_rows(&spec, horizons, (calls, contexts), qp)?;
    if let Some((python, script)) = torch {
        let dir = std::env::temp_dir().join(format!("agent-bench-{}", std::process::id()));
        let torch = bench::plan::torch_ms(python, script, horizons, calls, &dir)?;
        rows.iter_mut().for_each(|r| r.torch_ms = torch.get(&r.horizon).copied());
        let _ = std::fs::remove_dir_all(dir);
    }
    print!("{}", bench::plan::table(&rows));
    Ok(())
}
