//! A run's directory: `metrics.csv` (one row per episode), `run.json` (its [`RunConfig`]) and
//! `checkpoint/`. [`RunDir::check`] decides whether a run may start or resume there, and
//! [`RunDir::train`] runs the episodes, appending rows and writing checkpoints, so a killed run
//! resumed with `--resume` ends as an uninterrupted one. Every numeric column of each row also goes
//! to a TensorBoard event file beside the CSV ([`crate::tfevents`]), which stays the source of truth.

use std::fs::File;
use std::path::{Path, PathBuf};

use super::config::RunConfig;
use super::{latest_checkpoint, metrics_rows, EpisodeMetrics, TrainError, Trainer};

/// The metrics file's name inside a run's directory.
pub const METRICS: &str = "metrics.csv";
/// The stored settings' file name inside a run's directory.
pub const RUN: &str = "run.json";
/// The checkpoint directory's name inside a run's directory (`.new` and `.old` beside it while
/// one is replaced).
pub const CHECKPOINT: &str = "checkpoint";
/// The run's output (stdout and stderr) when an experiment runs it.
pub const LOG: &str = "log.txt";
/// The `agent train` flags an experiment wrote for the run.
pub const FLAGS: &str = "train.toml";

/// Why a run directory cannot be used as asked.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// It holds a run and `--resume` was not given.
    #[error("{0} already holds a run; pass --resume to continue it, or choose another --out")]
    Exists(PathBuf),
    /// Rows but no checkpoint: starting over would overwrite results.
    #[error("--resume: {csv} holds {rows} episodes but {dir} has no checkpoint to continue from (checkpoints stay on the machine that wrote them); move metrics.csv away to start the run over")]
    Orphaned {
        /// The metrics file.
        csv: PathBuf,
        /// Its rows.
        rows: u64,
        /// The directory.
        dir: PathBuf,
    },
    /// The stored settings are another run's.
    #[error("--resume: the flags differ from the run in {dir} ({json}); resume with the same flags (only --episodes, --out and --checkpoint-every may change)")]
    Differs {
        /// The directory.
        dir: PathBuf,
        /// Its run.json.
        json: PathBuf,
    },
    /// The metrics do not reach the checkpoint.
    #[error("{csv} has {kept} rows before episode {episode}; the metrics were edited or lost")]
    Edited {
        /// The metrics file.
        csv: PathBuf,
        /// Rows before the checkpoint's episode.
        kept: usize,
        /// The checkpoint's episode.
        episode: u64,
    },
    /// No run.json.
    #[error("{json}: {message}; is {dir} a run directory of `agent train`?")]
    NotARun {
        /// The missing file.
        json: PathBuf,
        /// Why it could not be read.
        message: String,
        /// The directory.
        dir: PathBuf,
    },
    /// The env serves another spec than the run's checkpoint was made for.
    #[error("the run in {dir} was trained on env spec {found:.12}, but this env serves spec {want:.12}; point --env at the env the run was trained on")]
    OtherEnv {
        /// The directory.
        dir: PathBuf,
        /// The checkpoint's spec hash.
        found: String,
        /// The env's.
        want: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

fn file_err(path: &Path, e: impl std::fmt::Display) -> RunDirError {
    RunDirError::File { path: path.to_path_buf(), message: e.to_string() }
}

/// A run's directory.
#[derive(Debug, Clone, PartialEq)]
pub struct RunDir {
    /// The directory.
    pub path: PathBuf,
}

impl RunDir {
    /// The run directory at `path` (it need not exist yet).
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    /// Its metrics CSV.
    pub fn metrics(&self) -> PathBuf {
        self.path.join(METRICS)
    }

    /// Its stored settings.
    pub fn run_json(&self) -> PathBuf {
        self.path.join(RUN)
    }

    /// The checkpoint to continue from, if any.
    pub fn checkpoint(&self) -> Option<PathBuf> {
        latest_checkpoint(&self.path)
    }

    /// Episodes recorded in its metrics (0 without a file).
    pub fn rows(&self) -> u64 {
        metrics_rows(&self.metrics())
    }

    /// The settings the run was trained with.
    pub fn load_config(&self) -> Result<RunConfig, RunDirError> {
        let json = self.run_json();
        let text = std::fs::read_to_string(&json).map_err(|e| RunDirError::NotARun {
            json: json.clone(),
            message: e.to_string(),
            dir: self.path.clone(),
        })?;
        serde_json::from_str(&text).map_err(|e| file_err(&json, e))
    }

    /// Whether a run of `cfg` may start here (`resume` false: nothing is here yet) or continue
    /// (`resume`: the stored settings equal `cfg`'s but for [`super::config::FREE`], and rows
    /// without a checkpoint are refused rather than overwritten).
    pub fn check(&self, cfg: &RunConfig, resume: bool) -> Result<(), RunDirError> {
        let checkpoint = self.checkpoint();
        if !resume && (checkpoint.is_some() || self.metrics().exists()) {
            return Err(RunDirError::Exists(self.path.clone()));
        }
        let rows = self.rows();
        if resume && checkpoint.is_none() && rows > 0 {
            return Err(RunDirError::Orphaned { csv: self.metrics(), rows, dir: self.path.clone() });
        }
        if resume && self.run_json().exists() && self.load_config()?.comparable() != cfg.comparable() {
            return Err(RunDirError::Differs { dir: self.path.clone(), json: self.run_json() });
        }
        Ok(())
    }

    /// Refuses an env whose spec is not the one the run's checkpoint was made for. Call it before
    /// building the trainer from the run's settings, which would fail on the first entry that
    /// differs, without saying why.
    pub fn check_spec(&self, spec_sha256: &str) -> Result<(), RunDirError> {
        let Some(meta) = self.checkpoint().and_then(|dir| crate::checkpoint::read_meta(&dir).ok()) else {
            return Ok(()); // none yet, or damaged: loading it says so
        };
        match meta.spec_sha256 == spec_sha256 {
            true => Ok(()),
            false => {
                Err(RunDirError::OtherEnv { dir: self.path.clone(), found: meta.spec_sha256, want: spec_sha256.into() })
            }
        }
    }

    /// Stores `cfg` as run.json (creating the directory).
    pub fn write_config(&self, cfg: &RunConfig) -> Result<(), RunDirError> {
        std::fs::create_dir_all(&self.path).map_err(|e| file_err(&self.path, e))?;
        let text = serde_json::to_string_pretty(cfg).expect("settings serialise");
        std::fs::write(self.run_json(), text).map_err(|e| file_err(&self.run_json(), e))
    }

    /// Keeps the rows with `episode < keep`, rewriting the file in place; returns how many remain.
    pub fn truncate_metrics(&self, keep: u64) -> Result<usize, RunDirError> {
        let path = self.metrics();
        let mut rows: Vec<EpisodeMetrics> = Vec::new();
        let mut reader = csv::Reader::from_path(&path).map_err(|e| file_err(&path, e))?;
        for row in reader.deserialize() {
            let row: EpisodeMetrics = row.map_err(|e| file_err(&path, e))?;
            if row.episode < keep {
                rows.push(row);
            }
        }
        let tmp = path.with_extension("csv.tmp");
        let mut w = csv::Writer::from_path(&tmp).map_err(|e| file_err(&tmp, e))?;
        for r in &rows {
            w.serialize(r).map_err(|e| file_err(&tmp, e))?;
        }
        if rows.is_empty() {
            w.write_record(EpisodeMetrics::COLUMNS).map_err(|e| file_err(&tmp, e))?;
        }
        w.flush().map_err(|e| file_err(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| file_err(&path, e))?;
        Ok(rows.len())
    }

    /// The metrics writer: a new file with its header, or, continuing at episode `at`, the
    /// existing rows before `at` (later ones were written after the checkpoint) appended to.
    pub fn metrics_writer(&self, at: Option<u64>) -> Result<csv::Writer<File>, RunDirError> {
        let path = self.metrics();
        let Some(at) = at else {
            let file = File::create(&path).map_err(|e| file_err(&path, e))?;
            let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(file);
            w.write_record(EpisodeMetrics::COLUMNS).map_err(|e| file_err(&path, e))?;
            return Ok(w);
        };
        let kept = match path.exists() {
            true => self.truncate_metrics(at)?,
            false => 0,
        };
        if kept as u64 != at {
            return Err(RunDirError::Edited { csv: path, kept, episode: at });
        }
        if kept == 0 && !path.exists() {
            return self.metrics_writer(None);
        }
        let file = std::fs::OpenOptions::new().append(true).open(&path).map_err(|e| file_err(&path, e))?;
        Ok(csv::WriterBuilder::new().has_headers(false).from_writer(file))
    }

    /// Trains `trainer` (built from its settings) here until its episodes are done: stores
    /// run.json, continues from the checkpoint when `resume` finds one, appends a row per
    /// episode and writes a checkpoint every `checkpoint_every` episodes and after the last.
    /// Call [`RunDir::check`] before connecting to the env.
    pub fn train(&self, trainer: &mut Trainer, resume: bool) -> Result<(), TrainError> {
        let cfg = trainer.config().clone();
        self.write_config(&cfg)?;
        let (mut writer, resumed_at) = match (self.checkpoint(), resume) {
            (Some(dir), true) => {
                trainer.load_checkpoint(&dir)?;
                let w = self.metrics_writer(Some(trainer.episodes_done()))?;
                eprintln!("agent: resuming {} at episode {}", self.path.display(), trainer.episodes_done());
                (w, Some(trainer.episodes_done()))
            }
            _ => (self.metrics_writer(None)?, None),
        };
        let event_err = |e: crate::tfevents::EventError| file_err(&e.path, e.source);
        let mut events = crate::tfevents::EventWriter::create(&self.path, resumed_at).map_err(event_err)?;
        let csv_path = self.metrics();
        let stored = serde_json::to_value(&cfg).expect("settings serialise");
        let ckpt_cfg = serde_json::json!({ "args": stored });
        let bar = indicatif::ProgressBar::new(cfg.episodes);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes {msg} [{elapsed_precise}<{eta}]")
                .expect("template"),
        );
        bar.set_position(trainer.episodes_done());
        while trainer.episodes_done() < cfg.episodes {
            let m = trainer.episode()?;
            writer.serialize(&m).map_err(|e| file_err(&csv_path, e))?;
            writer.flush().map_err(|e| file_err(&csv_path, e))?;
            let scalars = crate::tfevents::numeric_fields(&m);
            let scalars: Vec<(&str, f32)> =
                scalars.iter().filter(|(k, _)| k != "episode").map(|(k, v)| (k.as_str(), *v)).collect();
            events.scalars(m.episode, &scalars).map_err(event_err)?;
            let done = trainer.episodes_done();
            if done % cfg.checkpoint_every.max(1) == 0 || done == cfg.episodes {
                trainer.save_checkpoint(&self.path, &ckpt_cfg)?;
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
            // A hidden bar (output to a file, as in experiments) drops println; logs still want it.
            match bar.is_hidden() {
                true => println!("{line}"),
                false => bar.println(line),
            }
        }
        bar.finish_and_clear();
        Ok(())
    }
}
