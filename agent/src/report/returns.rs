//! Mean return per block of episodes, per method over runs: the table the cheetah comparison is
//! read from (paper Figs. 3–4 say "trajopt is ahead during episodes 1–20" of 30, a claim about
//! blocks of the curve, which Table I's success rate cannot show for a task without success).
//!
//! The blocks split the longest run into equal parts (3 by default: episodes 1–10, 11–20, 21–30
//! of 30). Each run contributes the mean of its episodes inside a block; a cell is the mean ± std
//! of those over the runs that reached the block (population std, ddof = 0, as in Table I).
//!
//! Beside it, [`Diagnostics`]: the per-episode numbers that explain a method's returns (the
//! paper's Sec. V discussion: how far the plan strays from π, how well Ψ predicts, how often the
//! safety filter steps in), averaged over each run's episodes and then over runs.

use super::success::{mean, population_std};
use super::{Column, Experiment, ReportError};

/// How the return table is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReturnOptions {
    /// Equal blocks the longest run is split into (3).
    pub blocks: usize,
}

impl Default for ReturnOptions {
    fn default() -> Self {
        ReturnOptions { blocks: 3 }
    }
}

/// Episodes `start..end` (0-based, end exclusive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Block {
    /// First episode, 0-based.
    pub start: usize,
    /// One past the last episode.
    pub end: usize,
}

impl Block {
    /// `1–10` style label, 1-based and inclusive as episodes are counted in the paper.
    pub fn label(self) -> String {
        format!("{}–{}", self.start + 1, self.end)
    }
}

/// One method's mean return in one block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReturnCell {
    /// Mean over runs of each run's mean in the block (NaN when no run reached it).
    pub mean: f64,
    /// Their population std (ddof = 0).
    pub std: f64,
    /// Runs with at least one episode in the block.
    pub runs: usize,
}

/// One method's row: exploration and deterministic-policy returns per block.
#[derive(Debug, Clone, PartialEq)]
pub struct ReturnRow {
    /// The method.
    pub method: String,
    /// Its runs.
    pub runs: usize,
    /// `explore_return` per block.
    pub explore: Vec<ReturnCell>,
    /// `eval_return` per block.
    pub eval: Vec<ReturnCell>,
}

/// One method's diagnostics: each a per-run mean over episodes (wall: the run's total), then
/// mean ± std over runs like a [`ReturnCell`].
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostics {
    /// The method.
    pub method: String,
    /// `mean_plan_deviation`: ‖a_plan − π(z)‖ per step (exploration noise for OU).
    pub plan_deviation: ReturnCell,
    /// `psi_error`: Ψ's multi-step latent error on each new episode before training on it.
    pub psi_error: ReturnCell,
    /// `psi_error_still`: the same error for predicting "no change", the baseline Ψ must beat
    /// (runs whose files predate the column are left out).
    pub psi_error_still: ReturnCell,
    /// `filter_interventions` per episode.
    pub filter_interventions: ReturnCell,
    /// `wall_time` of the last row, in minutes.
    pub wall_minutes: ReturnCell,
}

/// Mean return per block, one row per method in the experiment's order, and each method's
/// [`Diagnostics`].
#[derive(Debug, Clone, PartialEq)]
pub struct ReturnTable {
    /// The blocks, in episode order.
    pub blocks: Vec<Block>,
    /// One row per method.
    pub rows: Vec<ReturnRow>,
    /// One row per method, in the same order.
    pub diagnostics: Vec<Diagnostics>,
}

/// `n` episodes in `k` nearly equal blocks (`⌊b·n/k⌋` edges), empty ones dropped.
pub fn blocks(n: usize, k: usize) -> Vec<Block> {
    (0..k).map(|b| Block { start: b * n / k, end: (b + 1) * n / k }).filter(|b| b.end > b.start).collect()
}

impl ReturnTable {
    /// The table of `experiment`; `opts.blocks` must be at least 1.
    pub fn compute(experiment: &Experiment, opts: &ReturnOptions) -> Result<ReturnTable, ReportError> {
        if opts.blocks == 0 {
            return Err(ReportError::InvalidBlocks);
        }
        let longest = experiment.methods.iter().map(|m| m.max_episodes()).max().unwrap_or(0);
        let blocks = blocks(longest, opts.blocks);
        let rows = experiment
            .methods
            .iter()
            .map(|m| {
                let cells = |column: Column| -> Vec<ReturnCell> {
                    let series: Vec<Vec<f64>> = m.runs.iter().map(|r| r.series(column)).collect();
                    blocks.iter().map(|b| cell(&series, *b)).collect()
                };
                ReturnRow {
                    method: m.name.clone(),
                    runs: m.runs.len(),
                    explore: cells(Column::ExploreReturn),
                    eval: cells(Column::EvalReturn),
                }
            })
            .collect();
        let diagnostics = experiment
            .methods
            .iter()
            .map(|m| {
                let whole = |column: Column| {
                    let series: Vec<Vec<f64>> = m.runs.iter().map(|r| r.series(column)).collect();
                    cell(&series, Block { start: 0, end: usize::MAX })
                };
                let walls: Vec<f64> =
                    m.runs.iter().filter_map(|r| r.episodes.last()).map(|e| e.wall_time / 60.0).collect();
                Diagnostics {
                    method: m.name.clone(),
                    plan_deviation: whole(Column::MeanPlanDeviation),
                    psi_error: whole(Column::PsiError),
                    psi_error_still: {
                        // Files written before the column read NaN: drop those rows, then runs left empty.
                        let series: Vec<Vec<f64>> = m
                            .runs
                            .iter()
                            .map(|r| r.series(Column::PsiErrorStill).into_iter().filter(|v| v.is_finite()).collect())
                            .collect();
                        cell(&series, Block { start: 0, end: usize::MAX })
                    },
                    filter_interventions: whole(Column::FilterInterventions),
                    wall_minutes: over_runs(&walls),
                }
            })
            .collect();
        Ok(ReturnTable { blocks, rows, diagnostics })
    }

    /// The table in Markdown, with a note on how it was computed.
    pub fn to_markdown(&self) -> String {
        let mut header = vec!["Method".to_string(), "Runs".to_string()];
        for kind in ["exploration", "policy"] {
            header.extend(self.blocks.iter().map(|b| format!("{kind} {}", b.label())));
        }
        let line = |cells: &[String]| format!("| {} |\n", cells.join(" | "));
        let mut s = line(&header);
        s.push_str(&format!("|---|{}\n", "---:|".repeat(header.len() - 1)));
        let mut partial = false;
        for r in &self.rows {
            let mut cells = vec![r.method.clone(), r.runs.to_string()];
            for c in r.explore.iter().chain(&r.eval) {
                partial |= c.runs < r.runs;
                cells.push(cell_text(c, r.runs, 1));
            }
            s.push_str(&line(&cells));
        }
        s.push_str(
            "\nReturn: per run, the mean of `explore_return` (exploration, the executed actions) and of \
             `eval_return` (the deterministic policy) over the episodes of each block; mean ± std over runs \
             (population std, ddof = 0).\n",
        );
        if partial {
            s.push_str("\n‡ n = k: only k of the method's runs have reached this block; the cell is over those k.\n");
        }
        s.push_str(
            "\n| Method | ‖a_plan − π(z)‖ | Ψ error | Ψ error of \"no change\" | filter interventions | wall (min) |\n|---|---:|---:|---:|---:|---:|\n",
        );
        for (d, r) in self.diagnostics.iter().zip(&self.rows) {
            let cells = [&d.plan_deviation, &d.psi_error, &d.psi_error_still, &d.filter_interventions, &d.wall_minutes]
                .map(|c| cell_text(c, r.runs, 2));
            s.push_str(&line(&[vec![d.method.clone()], cells.to_vec()].concat()));
        }
        s.push_str(
            "\nDiagnostics: per run, the mean over its episodes of `mean_plan_deviation` (‖a_plan − π(z)‖ per \
             step; for OU the noise), `psi_error` (Ψ's multi-step latent error on each new episode before \
             training on it) beside `psi_error_still` (the same error of predicting no change, z_{t+k} = z_t) and `filter_interventions` (per episode), and its total `wall_time`; mean ± std \
             over runs (ddof = 0).\n",
        );
        s
    }
}

fn cell(series: &[Vec<f64>], b: Block) -> ReturnCell {
    let per_run: Vec<f64> =
        series.iter().filter(|s| s.len() > b.start).map(|s| mean(&s[b.start..b.end.min(s.len())])).collect();
    over_runs(&per_run)
}

/// One value per run, summarised as Table I does (NaN for no runs).
fn over_runs(per_run: &[f64]) -> ReturnCell {
    ReturnCell { mean: mean(per_run), std: population_std(per_run), runs: per_run.len() }
}

fn cell_text(c: &ReturnCell, runs: usize, decimals: usize) -> String {
    if c.runs == 0 {
        return "—".to_string();
    }
    let mark = if c.runs < runs { format!(" ‡ n = {}", c.runs) } else { String::new() };
    format!("{:.decimals$} ± {:.decimals$}{mark}", c.mean, c.std)
}
