//! Reports on finished (or running) experiments: the metrics CSVs that `agent train` writes, read
//! back, aggregated over seeds, summarised as the paper's Table I and drawn as its learning-curve
//! figures.
//!
//! An experiment is a directory laid out in one of three ways ([`load`]):
//!
//! ```text
//! DIR/metrics.csv                      one method (named after DIR), one run
//! DIR/<method>/metrics.csv             one run per method
//! DIR/<method>/<run>/metrics.csv       several runs (seeds) per method
//! ```
//!
//! [`report_dir`] does everything at once: it loads `DIR`, writes `DIR/curves.png` (Figs. 3–6
//! style: mean, std band, 95 % CI band and the Savitzky–Golay smoothed mean, exploration on the
//! left and the deterministic policy on the right), `DIR/success.md` (Table I) and
//! `DIR/returns.md` (mean return per block of episodes, [`ReturnTable`]), and hands back the
//! tables for printing.

mod load;
mod plot;
mod returns;
mod stats;
mod success;

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

pub use load::{load, read_metrics};
pub use plot::{plot, render_rgb, PlotOptions};
pub use returns::{blocks, Block, Diagnostics, ReturnCell, ReturnOptions, ReturnRow, ReturnTable};
pub use stats::{aggregate, summarize, t_975, welch, SavGol, Summary, Welch};
pub use success::{
    best_window, final_returns, rolling_rate, BestWindow, FinalReturn, SuccessOptions, SuccessRow, SuccessTable,
};

/// Everything that can go wrong while reading an experiment or writing its report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file or directory could not be read or written.
    #[error("cannot access {path}: {source}; check that it exists and is readable/writable")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A metrics file is not valid CSV or a cell does not parse as its column's type.
    #[error("{path} is not a valid metrics CSV ({source}); regenerate it with `agent train` or fix that row")]
    Csv {
        /// The file.
        path: PathBuf,
        /// The cause, with the record and line.
        source: csv::Error,
    },
    /// A metrics file lacks a column the report needs.
    #[error("{path} has no column `{column}`; write it with a current `agent train`, or add the column")]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The missing column's name.
        column: &'static str,
    },
    /// Nothing to report on.
    #[error(
        "no runs with episodes under {dir}; expected DIR/metrics.csv, DIR/<method>/metrics.csv or \
         DIR/<method>/<run>/metrics.csv with at least one episode"
    )]
    NoRuns {
        /// The experiment directory.
        dir: PathBuf,
    },
    /// A column name that is not a numeric metrics column.
    #[error("unknown column `{0}`; use one of: {names}", names = Column::NAMES.join(", "))]
    UnknownColumn(String),
    /// A success column name that is not one of the two bool columns.
    #[error("unknown success column `{0}`; use `explore_success` or `eval_success`")]
    UnknownSuccessColumn(String),
    /// A success window of zero episodes.
    #[error("the success window must be at least 1 episode, got {0}")]
    InvalidWindow(usize),
    /// A return table of zero blocks.
    #[error("the return table needs at least 1 block of episodes, got 0")]
    InvalidBlocks,
    /// Savitzky–Golay parameters that define no filter.
    #[error("Savitzky–Golay needs an odd window larger than the polynomial order, got window {window}, order {order}")]
    InvalidSmoothing {
        /// The window length.
        window: usize,
        /// The polynomial order.
        order: usize,
    },
    /// No TrueType font for the plot's labels.
    #[error(
        "no font for the plot labels ({reason}); run `apt-get install fonts-dejavu-core` or set AGENT_FONT to a .ttf file"
    )]
    Font {
        /// What was tried.
        reason: String,
    },
    /// A plot too small to hold two panels with labels.
    #[error("plot size {width}x{height} px is too small; use at least {min_width}x{min_height}")]
    PlotSize {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
        /// Smallest width accepted.
        min_width: u32,
        /// Smallest height accepted.
        min_height: u32,
    },
    /// The plotting library failed.
    #[error("drawing {path} failed: {message}")]
    Plot {
        /// The output (or `<memory>`).
        path: PathBuf,
        /// The plotting library's message.
        message: String,
    },
}

/// One row of a metrics CSV: the trainer's own row type, so the two cannot drift apart.
pub use crate::train::EpisodeMetrics as Episode;

/// One training run (one seed): its episodes in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// The name of the directory holding its `metrics.csv`.
    pub name: String,
    /// Its `metrics.csv`.
    pub path: PathBuf,
    /// Its episodes, in file order (row k is episode k).
    pub episodes: Vec<Episode>,
}

impl Run {
    /// A numeric column as a series over episodes.
    pub fn series(&self, column: Column) -> Vec<f64> {
        self.episodes.iter().map(|e| column.get(e)).collect()
    }

    /// A success column as a series over episodes.
    pub fn successes(&self, column: SuccessColumn) -> Vec<bool> {
        self.episodes.iter().map(|e| column.get(e)).collect()
    }

    /// Workspace exits over the whole run (the last row's cumulative count).
    pub fn workspace_exits(&self) -> u64 {
        self.episodes.last().map_or(0, |e| e.workspace_exits)
    }
}

/// One method (one curve, one Table I row): its runs, naturally sorted by name.
#[derive(Debug, Clone, PartialEq)]
pub struct Method {
    /// The method's directory name.
    pub name: String,
    /// Its runs.
    pub runs: Vec<Run>,
}

impl Method {
    /// Per-episode mean, std and CI of `column` across runs ([`aggregate`]).
    pub fn curve(&self, column: Column) -> Vec<Summary> {
        let series: Vec<Vec<f64>> = self.runs.iter().map(|r| r.series(column)).collect();
        aggregate(&series)
    }

    /// The longest run's episode count.
    pub fn max_episodes(&self) -> usize {
        self.runs.iter().map(|r| r.episodes.len()).max().unwrap_or(0)
    }
}

/// A loaded experiment directory.
#[derive(Debug, Clone, PartialEq)]
pub struct Experiment {
    /// The directory it was loaded from.
    pub dir: PathBuf,
    /// Its methods, naturally sorted by name; each has at least one run with episodes.
    pub methods: Vec<Method>,
    /// Metrics files with no episode yet (a run still in its first episode); left out.
    pub skipped: Vec<PathBuf>,
}

/// A numeric metrics column that can be aggregated and plotted (counts are read as `f64`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Column {
    /// `env_steps`.
    EnvSteps,
    /// `explore_return`.
    ExploreReturn,
    /// `eval_return`.
    EvalReturn,
    /// `workspace_exits` (cumulative).
    WorkspaceExits,
    /// `filter_interventions`.
    FilterInterventions,
    /// `mean_plan_deviation`.
    MeanPlanDeviation,
    /// `psi_loss`.
    PsiLoss,
    /// `psi_error`.
    PsiError,
    /// `psi_error_still` (NaN where a file predates it).
    PsiErrorStill,
    /// `time_env`.
    TimeEnv,
    /// `time_embed`.
    TimeEmbed,
    /// `time_plan`.
    TimePlan,
    /// `time_learn`.
    TimeLearn,
    /// `time_eval`.
    TimeEval,
    /// `wall_time`.
    WallTime,
}

impl Column {
    /// Every numeric column, in CSV order.
    pub const ALL: [Column; 15] = [
        Column::EnvSteps,
        Column::ExploreReturn,
        Column::EvalReturn,
        Column::WorkspaceExits,
        Column::FilterInterventions,
        Column::MeanPlanDeviation,
        Column::PsiLoss,
        Column::PsiError,
        Column::PsiErrorStill,
        Column::TimeEnv,
        Column::TimeEmbed,
        Column::TimePlan,
        Column::TimeLearn,
        Column::TimeEval,
        Column::WallTime,
    ];

    /// The CSV names of [`Column::ALL`].
    pub const NAMES: [&'static str; 15] = [
        "env_steps",
        "explore_return",
        "eval_return",
        "workspace_exits",
        "filter_interventions",
        "mean_plan_deviation",
        "psi_loss",
        "psi_error",
        "psi_error_still",
        "time_env",
        "time_embed",
        "time_plan",
        "time_learn",
        "time_eval",
        "wall_time",
    ];

    /// The CSV column name.
    pub fn name(self) -> &'static str {
        let i = Column::ALL.iter().position(|&c| c == self).expect("ALL lists every column");
        Column::NAMES[i]
    }

    /// This column's value in one episode.
    pub fn get(self, e: &Episode) -> f64 {
        match self {
            Column::EnvSteps => e.env_steps as f64,
            Column::ExploreReturn => e.explore_return,
            Column::EvalReturn => e.eval_return,
            Column::WorkspaceExits => e.workspace_exits as f64,
            Column::FilterInterventions => e.filter_interventions as f64,
            Column::MeanPlanDeviation => e.mean_plan_deviation,
            Column::PsiLoss => e.psi_loss,
            Column::PsiError => e.psi_error,
            Column::PsiErrorStill => e.psi_error_still,
            Column::TimeEnv => e.time_env,
            Column::TimeEmbed => e.time_embed,
            Column::TimePlan => e.time_plan,
            Column::TimeLearn => e.time_learn,
            Column::TimeEval => e.time_eval,
            Column::WallTime => e.wall_time,
        }
    }
}

impl FromStr for Column {
    type Err = ReportError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let i = Column::NAMES.iter().position(|&n| n == s).ok_or_else(|| ReportError::UnknownColumn(s.into()))?;
        Ok(Column::ALL[i])
    }
}

impl fmt::Display for Column {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Which episodes' success Table I counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum SuccessColumn {
    /// `explore_success`: the executions during training (what the paper counts).
    #[default]
    Explore,
    /// `eval_success`: the deterministic policy's evaluations.
    Eval,
}

impl SuccessColumn {
    /// The CSV column name.
    pub fn name(self) -> &'static str {
        match self {
            SuccessColumn::Explore => "explore_success",
            SuccessColumn::Eval => "eval_success",
        }
    }

    /// What its episodes are called in a caption: the paper's executions, or evaluations.
    pub fn episodes(self) -> &'static str {
        match self {
            SuccessColumn::Explore => "executions",
            SuccessColumn::Eval => "evaluations",
        }
    }

    /// This column's value in one episode.
    pub fn get(self, e: &Episode) -> bool {
        match self {
            SuccessColumn::Explore => e.explore_success,
            SuccessColumn::Eval => e.eval_success,
        }
    }
}

impl FromStr for SuccessColumn {
    type Err = ReportError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "explore_success" | "explore" => Ok(SuccessColumn::Explore),
            "eval_success" | "eval" => Ok(SuccessColumn::Eval),
            _ => Err(ReportError::UnknownSuccessColumn(s.into())),
        }
    }
}

impl fmt::Display for SuccessColumn {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What [`report_dir`] computes and draws.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOptions {
    /// Table I's window and column.
    pub success: SuccessOptions,
    /// The return table's blocks.
    pub returns: ReturnOptions,
    /// The learning-curve figure.
    pub plot: PlotOptions,
    /// How many final episodes the final-return summary averages (10).
    pub final_episodes: usize,
}

impl Default for ReportOptions {
    fn default() -> Self {
        ReportOptions {
            success: SuccessOptions::default(),
            returns: ReturnOptions::default(),
            plot: PlotOptions::default(),
            final_episodes: 10,
        }
    }
}

/// What [`report_dir`] wrote and computed.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// The loaded experiment.
    pub experiment: Experiment,
    /// Table I.
    pub success: SuccessTable,
    /// Mean return per block of episodes.
    pub returns: ReturnTable,
    /// Per method, the mean deterministic-policy return over the final episodes.
    pub final_eval: Vec<FinalReturn>,
    /// The figure written (`DIR/curves.png`).
    pub curves: PathBuf,
    /// The Markdown table written (`DIR/success.md`).
    pub markdown: PathBuf,
    /// The return table written (`DIR/returns.md`).
    pub returns_markdown: PathBuf,
}

impl Report {
    /// Table I and the final-return summary as plain text for a terminal.
    pub fn to_text(&self) -> String {
        let mut s = self.success.to_text();
        s.push('\n');
        s.push_str(&success::final_returns_text(&self.final_eval));
        s.push('\n');
        s.push_str(&self.returns.to_markdown());
        for p in &self.experiment.skipped {
            s.push_str(&format!("skipped (no episode yet): {}\n", p.display()));
        }
        s
    }
}

/// Loads `dir` ([`load`]), writes `dir/curves.png` ([`plot`]) and `dir/success.md` (Table I in
/// Markdown with a note on how it was computed) and `dir/returns.md` ([`ReturnTable`]) and returns
/// the tables.
pub fn report_dir(dir: &Path, opts: &ReportOptions) -> Result<Report, ReportError> {
    let experiment = load(dir)?;
    let success = SuccessTable::compute(&experiment, &opts.success)?;
    let returns = ReturnTable::compute(&experiment, &opts.returns)?;
    let final_eval = final_returns(&experiment, Column::EvalReturn, opts.final_episodes);
    let curves = dir.join("curves.png");
    plot(&experiment, &curves, &PlotOptions { success: opts.success, ..opts.plot.clone() })?;
    let markdown = dir.join("success.md");
    std::fs::write(&markdown, success.to_markdown())
        .map_err(|source| ReportError::Io { path: markdown.clone(), source })?;
    let returns_markdown = dir.join("returns.md");
    std::fs::write(&returns_markdown, returns.to_markdown())
        .map_err(|source| ReportError::Io { path: returns_markdown.clone(), source })?;
    Ok(Report { experiment, success, returns, final_eval, curves, markdown, returns_markdown })
}
