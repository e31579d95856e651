//! The paper's Table I: best windowed success rate per run, averaged over runs; and the
//! final-return summary printed beside it.

use super::{summarize, welch, Column, Experiment, Method, ReportError, SuccessColumn, Summary, Welch};

/// How Table I is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SuccessOptions {
    /// Consecutive episodes per window (the paper: 50).
    pub window: usize,
    /// Which success is counted (the paper: the executions, [`SuccessColumn::Explore`]).
    pub column: SuccessColumn,
}

impl Default for SuccessOptions {
    fn default() -> Self {
        SuccessOptions { window: 50, column: SuccessColumn::Explore }
    }
}

/// A run's best window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BestWindow {
    /// Its success rate, a fraction in [0, 1].
    pub rate: f64,
    /// Successes in it.
    pub successes: usize,
    /// Its first episode (the earliest such window on ties).
    pub start: usize,
    /// Its length: the window, or the whole run when the run is shorter.
    pub len: usize,
    /// Whether the run was shorter than the window.
    pub short: bool,
}

/// The highest success rate over every `window` consecutive entries of `successes`; a series
/// shorter than the window is one window of its own length. `None` when `successes` is empty or
/// `window` is 0.
pub fn best_window(successes: &[bool], window: usize) -> Option<BestWindow> {
    if successes.is_empty() || window == 0 {
        return None;
    }
    let len = window.min(successes.len());
    let mut count = successes[..len].iter().filter(|&&s| s).count();
    let (mut best, mut start) = (count, 0);
    for end in len..successes.len() {
        count = count + usize::from(successes[end]) - usize::from(successes[end - len]);
        if count > best {
            (best, start) = (count, end + 1 - len);
        }
    }
    Some(BestWindow { rate: best as f64 / len as f64, successes: best, start, len, short: successes.len() < window })
}

/// The success rate over the last `window` entries up to and including each one (over all the
/// entries so far while fewer have passed): the curve whose peak is [`best_window`]'s rate.
pub fn rolling_rate(successes: &[bool], window: usize) -> Vec<f64> {
    let window = window.max(1);
    let mut count = 0usize;
    (0..successes.len())
        .map(|k| {
            count += usize::from(successes[k]);
            if k >= window {
                count -= usize::from(successes[k - window]);
            }
            count as f64 / (k + 1).min(window) as f64
        })
        .collect()
}

/// One method's Table I row.
#[derive(Debug, Clone, PartialEq)]
pub struct SuccessRow {
    /// The method.
    pub method: String,
    /// Each run's best window, in run order.
    pub best: Vec<BestWindow>,
    /// Mean of the runs' best rates, in percent.
    pub mean_pct: f64,
    /// Their population standard deviation (ddof = 0, numpy's `np.std` default, which the paper's
    /// numbers most likely used), in percent; the sample std is √(n/(n−1)) times larger
    /// (√(5/4) ≈ 1.118 for the paper's five runs).
    pub std_pct: f64,
    /// Fewest episodes of any run.
    pub episodes_min: usize,
    /// Most episodes of any run.
    pub episodes_max: usize,
    /// Mean over runs of each run's total workspace exits.
    pub workspace_exits_mean: f64,
    /// Per run, the deterministic policy's successes over its last `window` evaluations
    /// (`eval_success`), in percent, in run order.
    pub policy_last_pct: Vec<f64>,
    /// Welch's t-test of the runs' best rates against the baseline row's
    /// ([`SuccessTable::baseline`]); `None` for the baseline itself, or where it is undefined.
    pub vs_baseline: Option<Welch>,
}

impl SuccessRow {
    /// Table I's row for one method.
    pub fn compute(method: &Method, opts: &SuccessOptions) -> SuccessRow {
        let best: Vec<BestWindow> =
            method.runs.iter().filter_map(|r| best_window(&r.successes(opts.column), opts.window)).collect();
        let lens = method.runs.iter().map(|r| r.episodes.len());
        let exits: Vec<f64> = method.runs.iter().map(|r| r.workspace_exits() as f64).collect();
        let policy_last_pct = method
            .runs
            .iter()
            .map(|r| {
                let s = r.successes(SuccessColumn::Eval);
                let last = &s[s.len().saturating_sub(opts.window)..];
                100.0 * last.iter().filter(|&&x| x).count() as f64 / last.len().max(1) as f64
            })
            .collect();
        let mut row = SuccessRow {
            method: method.name.clone(),
            mean_pct: 0.0,
            std_pct: 0.0,
            episodes_min: lens.clone().min().unwrap_or(0),
            episodes_max: lens.max().unwrap_or(0),
            workspace_exits_mean: mean(&exits),
            policy_last_pct,
            vs_baseline: None,
            best,
        };
        let rates = row.rates_pct();
        (row.mean_pct, row.std_pct) = (mean(&rates), population_std(&rates));
        row
    }

    /// Number of runs.
    pub fn runs(&self) -> usize {
        self.best.len()
    }

    /// Runs shorter than the window (their rate is over all their episodes).
    pub fn short_runs(&self) -> usize {
        self.best.iter().filter(|b| b.short).count()
    }

    /// The runs' best rates, in percent.
    pub fn rates_pct(&self) -> Vec<f64> {
        self.best.iter().map(|b| 100.0 * b.rate).collect()
    }

    fn cells(&self) -> [String; 7] {
        let mark = if self.short_runs() > 0 { " †" } else { "" };
        let episodes = if self.episodes_min == self.episodes_max {
            self.episodes_max.to_string()
        } else {
            format!("{}–{}", self.episodes_min, self.episodes_max)
        };
        [
            self.method.clone(),
            format!("{:.1} ± {:.1} %{mark}", self.mean_pct, self.std_pct),
            self.runs().to_string(),
            episodes,
            format!("{:.1}", self.workspace_exits_mean),
            format!("{:.1} ± {:.1} %", mean(&self.policy_last_pct), population_std(&self.policy_last_pct)),
            self.vs_baseline.map_or("—".into(), |w| format!("t = {:.2}, p = {:.3}", w.t, w.p)),
        ]
    }
}

/// Table I: one row per method.
#[derive(Debug, Clone, PartialEq)]
pub struct SuccessTable {
    /// The options it was computed with.
    pub options: SuccessOptions,
    /// One row per method, in the experiment's order.
    pub rows: Vec<SuccessRow>,
    /// The row the others are tested against: the method named `ou`, else the first whose name
    /// starts with `ou`, else the first row (`None` for an empty table).
    pub baseline: Option<String>,
}

const HEADER: [&str; 7] = [
    "Method",
    "Success rate (± std)",
    "Runs",
    "Episodes",
    "Workspace exits",
    "Policy, last window (± std)",
    "Welch vs baseline",
];

/// The baseline of [`SuccessTable::baseline`] among `names`.
fn baseline_of<'a>(names: impl Iterator<Item = &'a str> + Clone) -> Option<&'a str> {
    names.clone().find(|&n| n == "ou").or_else(|| names.clone().find(|n| n.starts_with("ou"))).or(names.clone().next())
}

impl SuccessTable {
    /// Table I of `experiment`.
    pub fn compute(experiment: &Experiment, opts: &SuccessOptions) -> Result<SuccessTable, ReportError> {
        if opts.window == 0 {
            return Err(ReportError::InvalidWindow(0));
        }
        let mut rows: Vec<SuccessRow> = experiment.methods.iter().map(|m| SuccessRow::compute(m, opts)).collect();
        let baseline = baseline_of(rows.iter().map(|r| r.method.as_str())).map(String::from);
        if let Some(base) = rows.iter().find(|r| Some(&r.method) == baseline.as_ref()).map(SuccessRow::rates_pct) {
            for r in rows.iter_mut().filter(|r| Some(&r.method) != baseline.as_ref()) {
                r.vs_baseline = welch(&r.rates_pct(), &base);
            }
        }
        Ok(SuccessTable { options: *opts, rows, baseline })
    }

    /// How the rates were computed, one line.
    pub fn note(&self) -> String {
        let w = self.options.window;
        format!(
            "Success rate: per run, the highest rate of `{}` over any {w} consecutive episodes; mean ± std over runs \
             (population std, ddof = 0). Policy: per run, `eval_success` over its last {w} episodes. Welch: \
             Welch's t-test of the runs' success rates against `{}`'s (two-sided p; sample variances).",
            self.options.column,
            self.baseline.as_deref().unwrap_or("—")
        )
    }

    /// One footnote line per method with runs shorter than the window.
    pub fn footnotes(&self) -> Vec<String> {
        let w = self.options.window;
        self.rows
            .iter()
            .filter(|r| r.short_runs() > 0)
            .map(|r| {
                format!(
                    "† {}: {} of {} runs have fewer than {w} episodes; their rate is over all their episodes.",
                    r.method,
                    r.short_runs(),
                    r.runs()
                )
            })
            .collect()
    }

    /// The table in Markdown, followed by [`SuccessTable::note`] and the footnotes.
    pub fn to_markdown(&self) -> String {
        let line = |cells: &[String]| format!("| {} |\n", cells.join(" | "));
        let mut s = line(&HEADER.map(String::from));
        s.push_str("|---|---:|---:|---:|---:|---:|---:|\n");
        for r in &self.rows {
            s.push_str(&line(&r.cells()));
        }
        s.push('\n');
        s.push_str(&self.note());
        s.push('\n');
        for f in self.footnotes() {
            s.push('\n');
            s.push_str(&f);
            s.push('\n');
        }
        s
    }

    /// The table as aligned plain text for a terminal, followed by the note and footnotes.
    pub fn to_text(&self) -> String {
        let mut rows = vec![HEADER.map(String::from)];
        rows.extend(self.rows.iter().map(SuccessRow::cells));
        let widths: Vec<usize> =
            (0..HEADER.len()).map(|c| rows.iter().map(|r| r[c].chars().count()).max().unwrap_or(0)).collect();
        let mut s = String::new();
        for r in &rows {
            let cells: Vec<String> = r.iter().zip(&widths).map(|(c, &w)| pad(c, w)).collect();
            s.push_str(cells.join("  ").trim_end());
            s.push('\n');
        }
        s.push_str(&self.note());
        s.push('\n');
        for f in self.footnotes() {
            s.push_str(&f);
            s.push('\n');
        }
        s
    }
}

/// Pads by characters, not bytes, so `±` and `–` keep columns aligned.
fn pad(s: &str, width: usize) -> String {
    format!("{s}{}", " ".repeat(width.saturating_sub(s.chars().count())))
}

pub(super) fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Standard deviation with ddof = 0 (see [`SuccessRow::std_pct`] for why).
pub(super) fn population_std(v: &[f64]) -> f64 {
    let m = mean(v);
    mean(&v.iter().map(|x| (x - m).powi(2)).collect::<Vec<_>>()).sqrt()
}

/// One method's return over its final episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct FinalReturn {
    /// The method.
    pub method: String,
    /// The column summarised.
    pub column: Column,
    /// How many final episodes each run averages (fewer for shorter runs).
    pub last: usize,
    /// Over runs, of each run's mean over its final episodes (sample std, ddof = 1, and 95 % CI).
    pub summary: Summary,
}

/// Per method, `column` averaged over each run's final `last` episodes (at least one), then
/// summarised over runs.
pub fn final_returns(experiment: &Experiment, column: Column, last: usize) -> Vec<FinalReturn> {
    let last = last.max(1);
    experiment
        .methods
        .iter()
        .map(|m| {
            let per_run: Vec<f64> = m
                .runs
                .iter()
                .map(|r| {
                    let s = r.series(column);
                    summarize(&s[s.len().saturating_sub(last)..]).mean
                })
                .collect();
            FinalReturn { method: m.name.clone(), column, last, summary: summarize(&per_run) }
        })
        .collect()
}

/// Final returns as plain text lines.
pub(super) fn final_returns_text(finals: &[FinalReturn]) -> String {
    let width = finals.iter().map(|f| f.method.chars().count()).max().unwrap_or(0);
    let mut s = String::new();
    for f in finals {
        let spread = if f.summary.std.is_nan() { String::new() } else { format!(" ± {:.3}", f.summary.std) };
        s.push_str(&format!(
            "{}  final {} (last {} episodes): {:.3}{spread} over {} runs\n",
            pad(&f.method, width),
            f.column,
            f.last,
            f.summary.mean,
            f.summary.n
        ));
    }
    s
}
