//! Experiments: every method of a config × every seed, each run an `agent train` process in
//! `OUT/<method>/seed<k>/`, as many at once as there are env keys (one run per env server at a
//! time). With `--resume` finished runs (every episode in the CSV) are skipped and unfinished
//! ones continue from their checkpoints, so a long experiment goes in chunks. Checkpoints stay
//! on the machine that wrote them; an unfinished run without one starts over, its partial CSV
//! and log kept beside it as `*.abandoned-<unix>`.
//!
//! ```toml
//! out = "results/baxter/table1"
//! seeds = [0, 1, 2, 3, 4]
//! envs = ["rlenv/twin-0", "rlenv/twin-1"]      # one run at a time on each
//! [server]                                      # optional: start one server per key
//! command = [".venv/bin/python", "-m", "envserver", "serve", "py_envs/baxter/twin"]
//! base_port = 7600                              # key i listens on tcp/127.0.0.1:(base_port + i)
//! # ports = [7600, 7611]                        # or these, one per key
//! [train]                                       # flags of `agent train` shared by every method
//! episodes = 300                                # (connection flags too: zenoh-config, connect-timeout)
//! critic = "v"
//! [methods.ou]
//! explore = "ou"
//! [methods.trajopt-h3]
//! explore = "trajopt"
//! horizon = 3
//! ```

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use indexmap::IndexMap;

use crate::train::{RunConfig, RunDir};

mod pool;
mod procs;
use procs::{start_servers, DieWithParent};

/// Why an experiment could not run.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The config file is unreadable or wrong.
    #[error("experiment config {path}: {message}")]
    Config {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// An env server did not come up.
    #[error("env server for {key}: {message}")]
    Server {
        /// Its key.
        key: String,
        /// What happened.
        message: String,
    },
    /// Files or processes.
    #[error("{0}")]
    Io(String),
    /// Some runs failed; the others are complete.
    #[error("{failed} of {total} runs failed; see their log.txt: {logs}")]
    Runs {
        /// Failed runs.
        failed: usize,
        /// All runs.
        total: usize,
        /// Their logs.
        logs: String,
    },
}

/// Env servers the experiment starts itself.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    /// The serve command without `--key` and `--listen`.
    pub command: Vec<String>,
    /// Key i listens on `tcp/127.0.0.1:(base_port + i)`...
    #[serde(default = "default_port")]
    pub base_port: u16,
    /// ...unless ports are listed, one per key.
    #[serde(default)]
    pub ports: Vec<u16>,
}

fn default_port() -> u16 {
    7600
}

/// An experiment file.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Where the runs go (relative to the working directory).
    pub out: PathBuf,
    /// Seeds; every method runs once per seed.
    pub seeds: Vec<u64>,
    /// Env keys; one run at a time on each.
    #[serde(default = "default_envs")]
    pub envs: Vec<String>,
    /// Zenoh endpoints when the servers are not started by the experiment.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Servers to start, one per key.
    #[serde(default)]
    pub server: Option<ServerConfig>,
    /// `agent train` flags shared by every method (checked as [`RunConfig`] when loaded).
    #[serde(default)]
    pub train: toml::Table,
    /// Methods by name: their own `agent train` flags (over `train`'s).
    pub methods: IndexMap<String, toml::Table>,
}

fn default_envs() -> Vec<String> {
    vec!["rlenv/mock".into()]
}

/// Flags an experiment sets itself per run.
const OWN: [&str; 5] = ["env", "connect", "seed", "out", "resume"];
/// `agent train`'s connection flags: not settings of a run, but each run's `agent train` takes them.
const CONNECTION: [&str; 3] = ["connect_timeout", "zenoh_config", "client_id"];

impl ExperimentConfig {
    /// Reads and checks a config file.
    pub fn load(path: &Path) -> Result<Self, ExperimentError> {
        let err = |message: String| ExperimentError::Config { path: path.display().to_string(), message };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let cfg: Self = toml::from_str(&text).map_err(|e| err(crate::train::config::toml_error(&text, &e)))?;
        if cfg.seeds.is_empty() || cfg.methods.is_empty() || cfg.envs.is_empty() {
            return Err(err("needs at least one seed, one method and one env key".into()));
        }
        if let Some(s) = cfg.server.as_ref().filter(|s| !s.ports.is_empty() && s.ports.len() != cfg.envs.len()) {
            return Err(err(format!("[server] lists {} ports for {} env keys", s.ports.len(), cfg.envs.len())));
        }
        for (name, table) in
            std::iter::once(("train", &cfg.train)).chain(cfg.methods.iter().map(|(k, v)| (k.as_str(), v)))
        {
            if let Some(k) = table.keys().find(|k| OWN.contains(&k.replace('-', "_").as_str())) {
                return Err(err(format!(
                    "[{name}] sets `{k}`, which the experiment sets per run (use seeds/envs/out)"
                )));
            }
        }
        for (name, table) in
            std::iter::once(("train", &cfg.train)).chain(cfg.methods.iter().map(|(k, v)| (k.as_str(), v)))
        {
            if let Some((k, _)) = table.iter().find(|(_, v)| v.is_table()) {
                return Err(err(format!(
                    "[{name}] holds a table `{k}`: flags are plain values (a dot in a method name makes a nested table; quote the name)"
                )));
            }
        }
        if let Some(bad) = cfg.methods.keys().find(|m| m.is_empty() || m.contains(['/', '\\', ' '])) {
            return Err(err(format!("method name {bad:?} must be a plain directory name")));
        }
        for name in cfg.methods.keys() {
            // Every method's settings are parsed here, so a typo or a wrong type fails before any run.
            cfg.method_config(name).map_err(|e| err(format!("[train] + [methods.{name}]: {e}")))?;
        }
        Ok(cfg)
    }

    /// A method's flags: the shared `[train]` table with the method's own over it.
    fn method_flags(&self, method: &str) -> toml::Table {
        let mut flags = self.train.clone();
        flags.extend(self.methods.get(method).cloned().unwrap_or_default());
        flags
    }

    /// A method's settings ([`RunConfig`]), parsed as `agent train` parses its `--config`.
    pub fn method_config(&self, method: &str) -> Result<RunConfig, crate::train::RunConfigError> {
        let mut flags = self.method_flags(method);
        flags.retain(|k, _| !CONNECTION.contains(&k.replace('-', "_").as_str()));
        RunConfig::from_table(&flags)
    }

    /// Every run: seed by seed, each seed's methods in file order, so an experiment stopped
    /// part way has every method at the seeds it reached.
    pub fn runs(&self) -> Vec<RunSpec> {
        let mut out = Vec::new();
        for &seed in &self.seeds {
            for method in self.methods.keys() {
                let flags = self.method_flags(method);
                let dir = self.out.join(method).join(format!("seed{seed}"));
                let config = RunConfig {
                    seed,
                    out: dir.clone(),
                    ..self.method_config(method).expect("checked when the file was loaded")
                };
                out.push(RunSpec { method: method.clone(), seed, dir, flags, episodes: config.episodes, config });
            }
        }
        out
    }
}

/// One run of an experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// Method name.
    pub method: String,
    /// Seed.
    pub seed: u64,
    /// Its directory.
    pub dir: PathBuf,
    /// Its `agent train` flags as the file gives them (written to its train.toml).
    pub flags: toml::Table,
    /// Its settings, with its seed and directory.
    pub config: RunConfig,
    /// Episodes it trains.
    pub episodes: u64,
}

impl RunSpec {
    /// Rows in its metrics CSV so far (episodes finished).
    pub fn episodes_done(&self) -> u64 {
        RunDir::new(&self.dir).rows()
    }

    /// Finished: every episode in the CSV. The CSV is the committed evidence; checkpoints
    /// (networks, replay buffer) are not committed, so a finished run in a fresh clone has none.
    pub fn finished(&self) -> bool {
        self.episodes_done() >= self.episodes
    }

    /// Started but cut off with no checkpoint to continue from (it ran on another machine, or
    /// before its first checkpoint): `--resume` must start it over.
    pub fn orphaned(&self) -> bool {
        let done = self.episodes_done();
        done > 0 && done < self.episodes && RunDir::new(&self.dir).checkpoint().is_none()
    }

    /// Moves an orphaned run's CSV and log aside as `metrics.csv.abandoned-<unix>` and
    /// `log.txt.abandoned-<unix>` (kept as evidence, never overwritten) so the run starts over.
    pub fn set_aside(&self) -> std::io::Result<Vec<PathBuf>> {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let mut moved = Vec::new();
        for name in [crate::train::METRICS, crate::train::LOG] {
            let from = self.dir.join(name);
            if from.exists() {
                let to = self.dir.join(format!("{name}.abandoned-{now}"));
                std::fs::rename(&from, &to)?;
                moved.push(to);
            }
        }
        Ok(moved)
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunOutcome {
    /// Method name.
    pub method: String,
    /// Seed.
    pub seed: u64,
    /// `done`, `skipped` (already finished), or `failed (exit status)`.
    pub status: String,
    /// Seconds this session spent on it.
    pub seconds: f64,
}

/// Runs every unfinished run with `agent_bin train`, one per env key at a time; shows progress
/// and returns each run's outcome (an error lists the failed runs' logs).
/// `file` (the config) is copied into `OUT/experiment.toml`, and `OUT/sessions.jsonl` gains a
/// `start` line (command, commit, start time) when a session begins, so a session that is killed
/// is still on record, and an `end` line (wall time, each run's outcome) when it finishes.
pub fn run(
    cfg: &ExperimentConfig,
    agent_bin: &Path,
    resume: bool,
    file: &Path,
) -> Result<Vec<RunOutcome>, ExperimentError> {
    let io = |e: std::io::Error, p: &Path| ExperimentError::Io(format!("{}: {e}", p.display()));
    let runs = cfg.runs();
    if !resume {
        if let Some(r) = runs.iter().find(|r| r.dir.exists()) {
            return Err(ExperimentError::Io(format!(
                "{} already exists; pass --resume to continue the experiment, or change `out`",
                r.dir.display()
            )));
        }
    }
    std::fs::create_dir_all(&cfg.out).map_err(|e| io(e, &cfg.out))?;
    let commit = commit(); // before the copy below touches a tracked file
    let copy = cfg.out.join(CONFIG_COPY);
    std::fs::copy(file, &copy).map_err(|e| io(e, &copy))?;
    let session = Session::start(&cfg.out, &commit)?;
    let (_servers, endpoints) = start_servers(cfg, &cfg.out)?;
    let outcomes = pool::run_all(cfg, &runs, &endpoints, agent_bin, resume, session.began)?;
    session.end(&outcomes)?;
    let failed: Vec<String> = outcomes
        .iter()
        .filter(|o| o.status.starts_with("failed"))
        .map(|o| cfg.out.join(&o.method).join(format!("seed{}", o.seed)).join(crate::train::LOG).display().to_string())
        .collect();
    match failed.is_empty() {
        true => Ok(outcomes),
        false => Err(ExperimentError::Runs { failed: failed.len(), total: outcomes.len(), logs: failed.join(", ") }),
    }
}

/// The experiment file's copy in its output directory.
pub const CONFIG_COPY: &str = "experiment.toml";
/// One line per session in the output directory.
pub const SESSIONS: &str = "sessions.jsonl";

/// A session's lines in `OUT/sessions.jsonl`: `start` as it begins, `end` when it finishes.
struct Session {
    log: PathBuf,
    began: Instant,
    started_unix: u64,
}

impl Session {
    fn start(out: &Path, commit: &str) -> Result<Self, ExperimentError> {
        let started_unix =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let session = Self { log: out.join(SESSIONS), began: Instant::now(), started_unix };
        session.record(serde_json::json!({
            "event": "start",
            "command": std::env::args().collect::<Vec<_>>().join(" "),
            "commit": commit,
            "started_unix": started_unix,
        }))?;
        Ok(session)
    }

    fn end(&self, outcomes: &[RunOutcome]) -> Result<(), ExperimentError> {
        self.record(serde_json::json!({
            "event": "end",
            "started_unix": self.started_unix,
            "wall_time_s": self.began.elapsed().as_secs_f64(),
            "runs": outcomes,
        }))
    }

    fn record(&self, line: serde_json::Value) -> Result<(), ExperimentError> {
        let io = |e: std::io::Error| ExperimentError::Io(format!("{}: {e}", self.log.display()));
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&self.log).map_err(io)?;
        std::io::Write::write_all(&mut f, format!("{line}\n").as_bytes()).map_err(io)
    }
}

/// The checked-out commit, with `-dirty` when the tree has changes; `unknown` outside git.
fn commit() -> String {
    let git = |args: &[&str]| Command::new("git").args(args).output().ok().filter(|o| o.status.success());
    match git(&["rev-parse", "HEAD"]) {
        Some(o) => {
            let head = String::from_utf8_lossy(&o.stdout).trim().to_owned();
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|o| !o.stdout.is_empty());
            if dirty {
                format!("{head}-dirty")
            } else {
                head
            }
        }
        None => "unknown".into(),
    }
}

fn run_one(r: &RunSpec, bin: &Path, key: &str, connect: &[String], resume: bool) -> RunOutcome {
    let start = Instant::now();
    let outcome = |status: String| RunOutcome {
        method: r.method.clone(),
        seed: r.seed,
        status,
        seconds: start.elapsed().as_secs_f64(),
    };
    if resume && r.finished() {
        return outcome("skipped".into());
    }
    let result = (|| -> std::io::Result<std::process::ExitStatus> {
        if resume && r.orphaned() {
            let done = r.episodes_done();
            let moved = r.set_aside()?;
            eprintln!(
                "{} seed {}: {done} episodes but no checkpoint to continue from; starting it over ({} kept)",
                r.method,
                r.seed,
                moved.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
            );
        }
        std::fs::create_dir_all(&r.dir)?;
        let flags = r.dir.join(crate::train::FLAGS);
        std::fs::write(&flags, toml::to_string(&r.flags).map_err(std::io::Error::other)?)?;
        let log = std::fs::OpenOptions::new().create(true).append(true).open(r.dir.join(crate::train::LOG))?;
        let mut cmd = Command::new(bin);
        cmd.die_with_parent();
        cmd.arg("train").arg("--config").arg(&flags).args(["--env", key, "--seed", &r.seed.to_string()]);
        cmd.arg("--out").arg(&r.dir);
        connect.iter().for_each(|c| {
            cmd.args(["--connect", c]);
        });
        if resume {
            cmd.arg("--resume");
        }
        cmd.stdin(Stdio::null()).stdout(log.try_clone()?).stderr(log).status()
    })();
    match result {
        Ok(s) if s.success() => outcome("done".into()),
        Ok(s) => outcome(format!("failed ({s}): {}", last_error(&r.dir.join(crate::train::LOG)))),
        Err(e) => outcome(format!("failed ({e})")),
    }
}

/// The line a failed `agent train` ended its log with (its error), for the experiment's summary.
fn last_error(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let line = text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("(empty log)");
    line.strip_prefix("agent: ").unwrap_or(line).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> Result<ExperimentConfig, ExperimentError> {
        let p = std::env::temp_dir().join(format!("exp-{}.toml", crate::env::random_hex(6)));
        std::fs::write(&p, text).unwrap();
        let c = ExperimentConfig::load(&p);
        std::fs::remove_file(p).unwrap();
        c
    }

    #[test]
    fn runs_go_seed_by_seed_with_method_flags_over_shared_ones() {
        let c = config(
            "out = \"o\"\nseeds = [3, 1]\n[train]\nepisodes = 7\nhorizon = 1\n[methods.b]\nhorizon = 5\n[methods.a]\nexplore = \"ou\"\n",
        )
        .unwrap();
        let runs = c.runs();
        let order: Vec<(String, u64)> = runs.iter().map(|r| (r.method.clone(), r.seed)).collect();
        assert_eq!(order, [("b".into(), 3), ("a".into(), 3), ("b".into(), 1), ("a".into(), 1)]);
        assert_eq!(runs[0].flags["horizon"].as_integer(), Some(5), "a method's flag wins");
        assert_eq!(runs[1].flags["horizon"].as_integer(), Some(1));
        assert_eq!((runs[0].episodes, runs[0].dir.clone()), (7, PathBuf::from("o/b/seed3")));
        assert_eq!((runs[0].config.horizon, runs[1].config.horizon, runs[1].config.seed), (5, 1, 3));
        assert_eq!((runs[0].config.out.clone(), runs[0].config.episodes), (PathBuf::from("o/b/seed3"), 7));
        let defaults = config("out = \"o\"\nseeds = [0]\n[methods.a]\n").unwrap().runs();
        assert_eq!(defaults[0].episodes, RunConfig::default().episodes, "episodes default as agent train's do");
        assert_eq!(c.envs, ["rlenv/mock"]);
    }

    #[test]
    fn connection_flags_go_to_each_run_and_not_into_its_settings() {
        let c = config(
            "out = \"o\"\nseeds = [0]\n[train]\nconnect-timeout = 30\nzenoh_config = \"tls.json5\"\n[methods.a]\n",
        )
        .unwrap();
        let run = &c.runs()[0];
        assert_eq!(run.flags["connect-timeout"].as_integer(), Some(30));
        assert_eq!(run.flags["zenoh_config"].as_str(), Some("tls.json5"));
        assert_eq!(
            run.config.comparable(),
            RunConfig { out: run.config.out.clone(), ..RunConfig::default() }.comparable()
        );
    }

    #[test]
    fn the_committed_runs_compare_equal_to_their_experiment_files_settings() {
        // run.json files written by `agent train` before RunConfig existed: resuming them with the
        // experiment file's settings must find the same run.
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut compared = 0;
        let files = [
            "cheetah-pixels",
            "baxter-table1",
            "baxter-table1-paper",
            "baxter-table1-paper-lp",
            "baxter-table1-paper-pi",
            "pilot-trust",
            "pilot-hold",
            "baxter-table1-paper-project",
            "pilot-feasible",
            "cheetah-paper",
            "cheetah-paper-constrained",
            "pilot-cheetah-planner",
            "baxter-table1-paper-rerun",
            "cheetah-paper-embedding-b",
            "cheetah-paper-horizon",
            "cheetah-paper-objective",
            "cheetah-paper-fig5",
        ];
        for file in files.map(|f| format!("configs/{f}.toml")) {
            let cfg = ExperimentConfig::load(&repo.join(file)).unwrap();
            for r in cfg.runs() {
                let dir = RunDir::new(repo.join(&r.dir));
                if dir.run_json().exists() {
                    assert_eq!(dir.load_config().unwrap().comparable(), r.config.comparable(), "{}", r.dir.display());
                    compared += 1;
                }
            }
        }
        assert!(compared >= 10, "only {compared} committed runs found");
    }

    #[test]
    fn every_committed_experiment_file_parses_with_every_method() {
        // A key `agent train` does not know, or a value it does not take, fails here rather than
        // minutes into `make demo` or a long experiment.
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut files = 0;
        for entry in std::fs::read_dir(&configs).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let cfg = ExperimentConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                assert!(!cfg.runs().is_empty(), "{}", path.display());
                files += 1;
            }
        }
        assert!(files >= 10, "only {files} experiment files in {}", configs.display());
    }

    #[test]
    fn flags_the_experiment_sets_itself_and_bad_names_are_refused() {
        let e = config("out = \"o\"\nseeds = [0]\n[methods.a]\nseed = 3\n").unwrap_err().to_string();
        assert!(e.contains("[a] sets `seed`"), "{e}");
        let e = config("out = \"o\"\nseeds = [0]\n[methods.\"a/b\"]\n").unwrap_err().to_string();
        assert!(e.contains("plain directory name"), "{e}");
        let e = config("out = \"o\"\nseeds = [0]\n[methods.a0.2]\nhorizon = 1\n").unwrap_err().to_string();
        assert!(e.contains("[a0] holds a table `2`"), "{e}");
        let e = config("out = \"o\"\nseeds = []\n[methods.a]\n").unwrap_err().to_string();
        assert!(e.contains("at least one seed"), "{e}");
        let e = config("out = \"o\"\nseed = [0]\n[methods.a]\n").unwrap_err().to_string();
        assert!(e.contains("unknown field `seed`"), "{e}");
        let e = config("out = \"o\"\nseeds = [0]\n[train]\nepisodes = 3\n[methods.a]\nhorizn = 3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("[methods.a]") && e.contains("`horizn` is not a setting"), "{e}");
        let e = config("out = \"o\"\nseeds = [0]\n[train]\nhorizon = \"x\"\n[methods.a]\n").unwrap_err().to_string();
        assert!(e.starts_with("experiment config ") && e.contains("--horizon"), "{e}");
    }
}
