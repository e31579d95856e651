//! `agent::report` against synthetic experiments with answers worked out independently.
//!
//! Savitzky–Golay references come from this numpy script (scipy's `savgol_filter(y, w, p,
//! mode="interp")` agrees with it to 1e-14 on the same inputs):
//!
//! ```python
//! import numpy as np
//! def sg(y, w, order):
//!     n = len(y); w = min(w, n if n % 2 else n - 1)
//!     if w <= order: return y.copy()
//!     h = w // 2; x = np.arange(w); out = np.empty(n)
//!     for i in range(h, n - h):
//!         out[i] = np.polyval(np.polyfit(x, y[i-h:i+h+1], order), h)
//!     out[:h] = np.polyval(np.polyfit(x, y[:w], order), x[:h])
//!     out[n-h:] = np.polyval(np.polyfit(x, y[n-w:], order), x[w-h:])
//!     return out
//! k = np.arange(30.0); y = (k * k) % 7 + 0.5 * k
//! sg(y, 21, 1)[[0, 5, 10, 15, 20, 25, 29]]; sg(y[:8], 21, 1); sg(y[:7], 21, 1); sg(y[:12], 5, 2)
//! ```
//!
//! Table I references are counted by hand in each test's comments; the std there is
//! `np.std(rates)` (ddof = 0).

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use agent::report::{
    aggregate, best_window, blocks, final_returns, load, plot, render_rgb, report_dir, rolling_rate, summarize, t_975,
    Column, PlotOptions, ReportError, ReportOptions, ReturnOptions, ReturnTable, SavGol, SuccessColumn, SuccessOptions,
    SuccessTable,
};

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> TempDir {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock").subsec_nanos();
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("agent-report-{tag}-{}-{nanos}-{n}", std::process::id()));
        fs::create_dir_all(&dir).expect("create temp dir");
        TempDir(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// The columns the test files carry: shuffled against `agent train`'s order and with an unknown
/// extra one, so reading by name is exercised.
const HEADER: &str = "eval_success,episode,explore_return,eval_return,explore_success,env_steps,termination,\
                      workspace_exits,future_column,filter_interventions,mean_plan_deviation,psi_loss,psi_error,\
                      time_env,time_embed,time_plan,time_learn,time_eval,wall_time";

#[derive(Clone, Copy, Default)]
struct Row {
    explore_return: f64,
    eval_return: f64,
    explore_success: bool,
    eval_success: bool,
    workspace_exits: u64,
}

fn csv_text(rows: &[Row]) -> String {
    let mut s = format!("{HEADER}\n");
    for (k, r) in rows.iter().enumerate() {
        let term = if r.explore_success { "success" } else { "time_limit" };
        s.push_str(&format!(
            "{},{k},{},{},{},{},{term},{},x,0,0.5,0.1,0.2,0.01,0.02,0.03,0.04,0.05,{}\n",
            r.eval_success,
            r.explore_return,
            r.eval_return,
            r.explore_success,
            20 * (k + 1),
            r.workspace_exits,
            k + 1
        ));
    }
    s
}

fn write_run(dir: &Path, rows: &[Row]) {
    fs::create_dir_all(dir).expect("mkdir");
    fs::write(dir.join("metrics.csv"), csv_text(rows)).expect("write csv");
}

fn returns(explore: &[f64]) -> Vec<Row> {
    explore.iter().map(|&x| Row { explore_return: x, eval_return: 10.0 * x, ..Row::default() }).collect()
}

fn successes(len: usize, success: impl Fn(usize) -> bool, exits: u64) -> Vec<Row> {
    (0..len).map(|k| Row { explore_success: success(k), workspace_exits: exits, ..Row::default() }).collect()
}

fn names<T>(items: &[T], name: impl Fn(&T) -> &str) -> Vec<String> {
    items.iter().map(|i| name(i).to_string()).collect()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn single_run_layout_is_named_after_the_directory() {
    let tmp = TempDir::new("single");
    let dir = tmp.0.join("cheetah_ou");
    write_run(&dir, &returns(&[1.0, 2.0]));
    let exp = load(&dir).expect("load");
    assert_eq!(names(&exp.methods, |m| &m.name), ["cheetah_ou"]);
    assert_eq!(exp.methods[0].runs.len(), 1);
    let run = &exp.methods[0].runs[0];
    assert_eq!(run.episodes.len(), 2);
    assert_eq!(run.episodes[1].episode, 1);
    assert_eq!(run.episodes[1].env_steps, 40);
    assert_eq!(run.episodes[1].eval_return, 20.0);
    assert_eq!(run.episodes[1].termination, "time_limit");
    assert_eq!(run.episodes[1].wall_time, 2.0);
}

#[test]
fn method_layout_gives_one_run_per_method_sorted() {
    let tmp = TempDir::new("methods");
    write_run(&tmp.0.join("trajopt"), &returns(&[1.0]));
    write_run(&tmp.0.join("ou"), &returns(&[2.0]));
    fs::create_dir_all(tmp.0.join("notes")).expect("mkdir");
    let exp = load(&tmp.0).expect("load");
    assert_eq!(names(&exp.methods, |m| &m.name), ["ou", "trajopt"]);
    assert!(exp.methods.iter().all(|m| m.runs.len() == 1));
    assert_eq!(exp.methods[0].runs[0].episodes[0].explore_return, 2.0);
}

#[test]
fn seed_layout_sorts_methods_and_runs_naturally_and_skips_empty_files() {
    let tmp = TempDir::new("seeds");
    for seed in ["seed10", "seed2", "seed1"] {
        write_run(&tmp.0.join("h15").join(seed), &returns(&[1.0]));
    }
    write_run(&tmp.0.join("h3").join("seed0"), &returns(&[1.0]));
    write_run(&tmp.0.join(".cache").join("seed0"), &returns(&[1.0]));
    let empty = tmp.0.join("h3").join("seed1").join("metrics.csv");
    fs::create_dir_all(empty.parent().expect("parent")).expect("mkdir");
    fs::write(&empty, "").expect("write");
    write_run(&tmp.0.join("h3").join("seed2"), &[]);
    let exp = load(&tmp.0).expect("load");
    assert_eq!(names(&exp.methods, |m| &m.name), ["h3", "h15"]);
    assert_eq!(names(&exp.methods[1].runs, |r| &r.name), ["seed1", "seed2", "seed10"]);
    assert_eq!(names(&exp.methods[0].runs, |r| &r.name), ["seed0"]);
    assert_eq!(exp.skipped.len(), 2, "{:?}", exp.skipped);
    assert!(exp.skipped.contains(&empty));
}

#[test]
fn empty_directory_is_an_error() {
    let tmp = TempDir::new("empty");
    let err = load(&tmp.0).expect_err("no runs");
    assert!(matches!(err, ReportError::NoRuns { .. }), "{err}");
    assert!(err.to_string().contains("metrics.csv"), "{err}");
}

#[test]
fn missing_column_names_file_and_column() {
    let tmp = TempDir::new("missing");
    let text = csv_text(&returns(&[1.0])).replacen("eval_success,", "", 1).replace("\nfalse,", "\n");
    fs::write(tmp.0.join("metrics.csv"), text).expect("write");
    match load(&tmp.0) {
        Err(ReportError::MissingColumn { path, column }) => {
            assert_eq!(column, "eval_success");
            assert_eq!(path, tmp.0.join("metrics.csv"));
        }
        other => panic!("expected MissingColumn, got {other:?}"),
    }
}

#[test]
fn bad_cell_is_a_csv_error() {
    let tmp = TempDir::new("badcell");
    let text = csv_text(&returns(&[1.0])).replace(",1,10,", ",oops,10,");
    fs::write(tmp.0.join("metrics.csv"), text).expect("write");
    let err = load(&tmp.0).expect_err("bad float");
    assert!(matches!(err, ReportError::Csv { .. }), "{err}");
}

#[test]
fn aggregation_mean_std_ci_over_three_runs() {
    let s = summarize(&[1.0, 2.0, 3.0]);
    assert_eq!(s.n, 3);
    assert!(close(s.mean, 2.0, 1e-12));
    assert!(close(s.std, 1.0, 1e-12), "ddof = 1: sqrt(((1-2)^2 + 0 + (3-2)^2) / 2) = 1");
    assert!(close(s.ci95, 4.303 / 3f64.sqrt(), 1e-12), "{}", s.ci95);
    assert_eq!(t_975(1), 12.706);
    assert_eq!(t_975(30), 2.042);
    assert_eq!(t_975(31), 1.96);
    assert!(t_975(0).is_nan());
}

#[test]
fn aggregation_over_runs_of_unequal_length() {
    let tmp = TempDir::new("unequal");
    write_run(&tmp.0.join("m").join("seed0"), &returns(&[1.0, 4.0, 7.0]));
    write_run(&tmp.0.join("m").join("seed1"), &returns(&[2.0, 6.0]));
    write_run(&tmp.0.join("m").join("seed2"), &returns(&[3.0]));
    let exp = load(&tmp.0).expect("load");
    let curve = exp.methods[0].curve(Column::ExploreReturn);
    assert_eq!(curve.iter().map(|s| s.n).collect::<Vec<_>>(), [3, 2, 1]);
    assert!(close(curve[0].mean, 2.0, 1e-12) && close(curve[0].std, 1.0, 1e-12));
    // Episode 1 over {4, 6}: mean 5, std sqrt(2), CI 12.706 * sqrt(2) / sqrt(2) = 12.706.
    assert!(close(curve[1].mean, 5.0, 1e-12));
    assert!(close(curve[1].std, 2f64.sqrt(), 1e-12));
    assert!(close(curve[1].ci95, 12.706, 1e-9));
    assert!(close(curve[2].mean, 7.0, 1e-12) && curve[2].std.is_nan() && curve[2].ci95.is_nan());
    let eval = exp.methods[0].curve(Column::EvalReturn);
    assert!(close(eval[1].mean, 50.0, 1e-12));
    assert_eq!(aggregate(&[]).len(), 0);
}

#[test]
fn savgol_matches_numpy_interior_and_edges() {
    let y: Vec<f64> = (0..30).map(|k| ((k * k) % 7) as f64 + 0.5 * k as f64).collect();
    let s = SavGol::PAPER.apply(&y);
    assert_eq!(s.len(), 30);
    let expected = [
        (0, 1.7272727272727277),
        (5, 4.363636363636364),
        (10, 7.0),
        (15, 9.500000000000004),
        (20, 11.945454545454547),
        (25, 14.172727272727276),
        (29, 15.954545454545457),
    ];
    for (i, e) in expected {
        assert!(close(s[i], e, 1e-9), "index {i}: {} vs {e}", s[i]);
    }
}

#[test]
fn savgol_shrinks_its_window_for_short_series() {
    let y: Vec<f64> = (0..12).map(|k| ((k * k) % 7) as f64 + 0.5 * k as f64).collect();
    let even = SavGol::PAPER.apply(&y[..8]);
    let e8 = [1.25, 2.0, 2.75, 3.5, 4.0, 4.25, 4.5, 4.75];
    let odd = SavGol::PAPER.apply(&y[..7]);
    let e7 = [1.25, 2.0, 2.75, 3.5, 4.25, 5.0, 5.75];
    for (got, want) in [(&even[..], &e8[..]), (&odd[..], &e7[..])] {
        assert_eq!(got.len(), want.len());
        assert!(got.iter().zip(want).all(|(a, b)| close(*a, *b, 1e-9)), "{got:?} vs {want:?}");
    }
    assert_eq!(SavGol::PAPER.apply(&[3.0, 5.0]), [3.0, 5.0]);
    assert!(SavGol::PAPER.apply(&[]).is_empty());
}

#[test]
fn savgol_general_order_matches_numpy() {
    let y: Vec<f64> = (0..12).map(|k| ((k * k) % 7) as f64 + 0.5 * k as f64).collect();
    let s = SavGol::new(5, 2).expect("valid").apply(&y);
    let e = [-0.2, 2.3, 3.8, 4.1, 4.6, 5.3, 4.6, 3.5, 5.6, 7.3, 7.8, 7.3];
    assert!(s.iter().zip(&e).all(|(a, b)| close(*a, *b, 1e-9)), "{s:?}");
    assert!(matches!(SavGol::new(20, 1), Err(ReportError::InvalidSmoothing { .. })));
    assert!(matches!(SavGol::new(3, 3), Err(ReportError::InvalidSmoothing { .. })));
}

#[test]
fn best_window_finds_the_densest_fifty_episodes() {
    // Successes in 5, 30..60 and 95: [10, 60) holds all 30 of the block, no window holds more.
    let s: Vec<bool> = (0..100).map(|k| k == 5 || (30..60).contains(&k) || k == 95).collect();
    let b = best_window(&s, 50).expect("non-empty");
    assert_eq!((b.successes, b.start, b.len, b.short), (30, 10, 50, false));
    assert!(close(b.rate, 0.6, 1e-12));
    let short = best_window(&s[..20], 50).expect("non-empty");
    assert_eq!((short.successes, short.len, short.short), (1, 20, true));
    assert!(best_window(&[], 50).is_none());
}

fn table_experiment(root: &Path) {
    // ou: 60 % (above), 50 % (every other episode), 40 % ([50, 100) has 80..100 = 20);
    // mean 50, np.std([60, 50, 40]) = sqrt(200 / 3) = 8.165; exits 7, 3, 5 -> 5.0.
    write_run(&root.join("ou").join("seed0"), &successes(100, |k| k == 5 || (30..60).contains(&k) || k == 95, 7));
    write_run(&root.join("ou").join("seed1"), &successes(100, |k| k % 2 == 0, 3));
    write_run(&root.join("ou").join("seed2"), &successes(100, |k| !(10..80).contains(&k), 5));
    // h3: a full run at 100 % and a 30-episode run with 12 successes (40 %, short): mean 70,
    // np.std([100, 40]) = 30; episodes 30–60; exits 0 and 2 -> 1.0.
    write_run(&root.join("h3").join("seed0"), &successes(60, |_| true, 0));
    write_run(&root.join("h3").join("seed1"), &successes(30, |k| k < 12, 2));
}

#[test]
fn success_table_matches_hand_counts() {
    let tmp = TempDir::new("table");
    table_experiment(&tmp.0);
    let exp = load(&tmp.0).expect("load");
    let t = SuccessTable::compute(&exp, &SuccessOptions::default()).expect("table");
    let (h3, ou) = (&t.rows[0], &t.rows[1]);
    assert_eq!((h3.method.as_str(), ou.method.as_str()), ("h3", "ou"));
    assert!(close(ou.mean_pct, 50.0, 1e-9) && close(ou.std_pct, (200.0f64 / 3.0).sqrt(), 1e-9), "{ou:?}");
    assert_eq!((ou.runs(), ou.episodes_min, ou.episodes_max, ou.short_runs()), (3, 100, 100, 0));
    assert!(close(ou.workspace_exits_mean, 5.0, 1e-12));
    assert!(close(h3.mean_pct, 70.0, 1e-9) && close(h3.std_pct, 30.0, 1e-9), "{h3:?}");
    assert_eq!((h3.runs(), h3.episodes_min, h3.episodes_max, h3.short_runs()), (2, 30, 60, 1));
    let md = t.to_markdown();
    assert!(
        md.starts_with(
            "| Method | Success rate (± std) | Runs | Episodes | Workspace exits | Policy, last window (± std) | \
             Welch vs baseline |\n"
        ),
        "{md}"
    );
    // No evaluation succeeds in these runs; h3 against ou by scipy:
    // ttest_ind([100, 40], [60, 50, 40], equal_var=False) -> t 0.6547, p 0.6247.
    assert_eq!(t.baseline.as_deref(), Some("ou"));
    assert!(md.contains("| ou | 50.0 ± 8.2 % | 3 | 100 | 5.0 | 0.0 ± 0.0 % | — |"), "{md}");
    assert!(md.contains("| h3 | 70.0 ± 30.0 % † | 2 | 30–60 | 1.0 | 0.0 ± 0.0 % | t = 0.65, p = 0.625 |"), "{md}");
    assert!(md.contains("† h3: 1 of 2 runs have fewer than 50 episodes"), "{md}");
    assert!(md.contains("`explore_success` over any 50 consecutive episodes"), "{md}");
    let text = t.to_text();
    assert!(text.lines().nth(2).is_some_and(|l| l.starts_with("ou ") && l.contains("50.0 ± 8.2 %")), "{text}");
}

#[test]
fn the_success_table_tests_each_method_against_ou_and_counts_the_policys_last_window() {
    let tmp = TempDir::new("welch");
    // Best-50 rates 72, 66, 66 % for ou and 52, 84, 30 % for h1 (the first n of 50 episodes
    // succeed); h1's policy succeeds in the last 10, 20 and 30 of its 50 evaluations.
    let run = |n: usize, policy: usize| -> Vec<Row> {
        (0..50).map(|k| Row { explore_success: k < n, eval_success: k >= 50 - policy, ..Row::default() }).collect()
    };
    for (seed, (ou, h1)) in [(36, 26), (33, 42), (33, 15)].into_iter().enumerate() {
        write_run(&tmp.0.join("ou").join(format!("seed{seed}")), &run(ou, 0));
        write_run(&tmp.0.join("trajopt-h1").join(format!("seed{seed}")), &run(h1, 10 * (seed + 1)));
    }
    let t = SuccessTable::compute(&load(&tmp.0).expect("load"), &SuccessOptions::default()).expect("table");
    let h1 = t.rows.iter().find(|r| r.method == "trajopt-h1").expect("row");
    assert_eq!(h1.policy_last_pct, [20.0, 40.0, 60.0]);
    // scipy: ttest_ind([52, 84, 30], [72, 66, 66], equal_var=False)
    //   -> t -0.8014666271582357, p 0.5046476819105024, df 2.0650822190983686
    let w = h1.vs_baseline.expect("defined");
    assert!(close(w.t, -0.8014666271582357, 1e-12), "{w:?}");
    assert!(close(w.p, 0.5046476819105024, 1e-9), "{w:?}");
    assert!(close(w.dof, 2.0650822190983686, 1e-9), "{w:?}");
    assert!(t.rows.iter().find(|r| r.method == "ou").expect("row").vs_baseline.is_none());
    let md = t.to_markdown();
    assert!(
        md.contains("| trajopt-h1 | 55.3 ± 22.2 % | 3 | 50 | 0.0 | 40.0 ± 16.3 % | t = -0.80, p = 0.505 |"),
        "{md}"
    );
    // A second pair, by scipy: ttest_ind([50, 54, 22, 84, 58], [40, 80, 38, 50, 52],
    // equal_var=False) -> t 0.1288647488960562, p 0.9008693866581277; and no spread on either
    // side leaves t undefined.
    let w = agent::report::welch(&[50.0, 54.0, 22.0, 84.0, 58.0], &[40.0, 80.0, 38.0, 50.0, 52.0]).expect("defined");
    assert!(close(w.t, 0.1288647488960562, 1e-12) && close(w.p, 0.9008693866581277, 1e-9), "{w:?}");
    assert!(agent::report::welch(&[1.0, 1.0], &[2.0, 2.0]).is_none());
    assert!(agent::report::welch(&[1.0], &[2.0, 3.0]).is_none());
}

#[test]
fn success_table_can_count_evaluations() {
    let tmp = TempDir::new("evalsucc");
    let rows: Vec<Row> = (0..10).map(|k| Row { eval_success: k < 3, ..Row::default() }).collect();
    write_run(&tmp.0, &rows);
    let exp = load(&tmp.0).expect("load");
    let opts = SuccessOptions { window: 5, column: SuccessColumn::Eval };
    let t = SuccessTable::compute(&exp, &opts).expect("table");
    assert!(close(t.rows[0].mean_pct, 60.0, 1e-9), "{:?}", t.rows[0]);
    let explore = SuccessTable::compute(&exp, &SuccessOptions { window: 5, column: SuccessColumn::Explore });
    assert!(close(explore.expect("table").rows[0].mean_pct, 0.0, 1e-12));
    assert!(matches!(
        SuccessTable::compute(&exp, &SuccessOptions { window: 0, ..opts }),
        Err(ReportError::InvalidWindow(0))
    ));
    assert_eq!("eval_success".parse::<SuccessColumn>().expect("known"), SuccessColumn::Eval);
    assert_eq!("psi_loss".parse::<Column>().expect("known"), Column::PsiLoss);
    assert!("nope".parse::<Column>().is_err());
}

#[test]
fn final_returns_average_the_last_episodes_of_each_run() {
    let tmp = TempDir::new("final");
    write_run(&tmp.0.join("m").join("seed0"), &returns(&[0.0, 1.0, 2.0, 3.0]));
    write_run(&tmp.0.join("m").join("seed1"), &returns(&[5.0]));
    let exp = load(&tmp.0).expect("load");
    // Last 2 eval returns: seed0 mean(20, 30) = 25, seed1 mean(50) = 50 -> 37.5.
    let f = final_returns(&exp, Column::EvalReturn, 2);
    assert_eq!(f[0].summary.n, 2);
    assert!(close(f[0].summary.mean, 37.5, 1e-12), "{f:?}");
}

/// Width and height from a PNG's IHDR chunk.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

fn curves_experiment(root: &Path) {
    for seed in 0..3 {
        let x: Vec<f64> = (0..60).map(|k| k as f64 * (1.0 + seed as f64 * 0.1) + ((k * 7) % 5) as f64).collect();
        write_run(&root.join("ou").join(format!("seed{seed}")), &returns(&x));
        write_run(
            &root.join("trajopt").join(format!("seed{seed}")),
            &returns(&x.iter().map(|v| v * 1.5).collect::<Vec<_>>()),
        );
    }
}

#[test]
fn plot_writes_png_of_requested_size() {
    let tmp = TempDir::new("plot");
    curves_experiment(&tmp.0);
    let exp = load(&tmp.0).expect("load");
    let path = tmp.0.join("out.png");
    let opts = PlotOptions { width: 900, height: 500, title: Some("Cheetah".into()), ..PlotOptions::default() };
    plot(&exp, &path, &opts).expect("plot");
    let bytes = fs::read(&path).expect("read png");
    assert_eq!(png_size(&bytes), (900, 500));
    assert!(bytes.len() > 10_000, "a blank figure compresses to a few KB, got {}", bytes.len());
    let small = PlotOptions { width: 10, height: 10, ..PlotOptions::default() };
    assert!(matches!(plot(&exp, &path, &small), Err(ReportError::PlotSize { .. })));
}

#[test]
fn rendered_figure_shows_each_method_colour() {
    let tmp = TempDir::new("render");
    curves_experiment(&tmp.0);
    let exp = load(&tmp.0).expect("load");
    for smooth in [true, false] {
        let opts = PlotOptions { width: 800, height: 400, smooth, ..PlotOptions::default() };
        let rgb = render_rgb(&exp, &opts).expect("render");
        assert_eq!(rgb.len(), 800 * 400 * 3);
        let pixels: std::collections::HashSet<[u8; 3]> = rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        assert!(pixels.len() > 20, "only {} colours", pixels.len());
        assert!(pixels.contains(&[31, 119, 180]), "no blue (first method) pixel");
        assert!(pixels.contains(&[214, 39, 40]), "no red (second method) pixel");
    }
}

/// Over the last 3 of F T T F T T: 0/1, 1/2, 2/3, then 2/3, 2/3, 2/3; a window of 1 is the
/// series itself. Its peak is Table I's best window.
#[test]
fn the_rolling_success_rate_counts_the_last_window() {
    let s = [false, true, true, false, true, true];
    let want = [0.0, 0.5, 2.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0];
    rolling_rate(&s, 3).iter().zip(want).for_each(|(g, w)| assert!(close(*g, w, 1e-12), "{g} vs {w}"));
    assert_eq!(rolling_rate(&s, 1), [0.0, 1.0, 1.0, 0.0, 1.0, 1.0]);
    let peak = rolling_rate(&s, 3).into_iter().fold(0.0, f64::max);
    assert_eq!(peak, best_window(&s, 3).unwrap().rate);
}

/// A third panel, the rolling success rate, appears once a run has succeeded.
#[test]
fn a_run_that_succeeded_adds_the_success_panel() {
    let (plain, succeeded) = (TempDir::new("nosuccess"), TempDir::new("success"));
    for (root, success) in [(&plain.0, false), (&succeeded.0, true)] {
        for seed in 0..2 {
            let rows: Vec<Row> = (0..40)
                .map(|k| Row { explore_return: k as f64, explore_success: success && k % 3 == seed, ..Row::default() })
                .collect();
            write_run(&root.join("ou").join(format!("seed{seed}")), &rows);
        }
    }
    let opts = PlotOptions { width: 900, height: 300, ..PlotOptions::default() };
    let render = |root: &Path| render_rgb(&load(root).expect("load"), &opts).expect("render");
    let (two, three) = (render(&plain.0), render(&succeeded.0));
    // Each panel's y axis is a dark vertical line over most of the figure's height.
    let axes = |rgb: &[u8]| {
        let dark = |x: usize, y: usize| rgb[(y * 900 + x) * 3..][..3].iter().all(|&c| c < 80);
        let line: Vec<bool> = (0..900).map(|x| (0..300).filter(|&y| dark(x, y)).count() > 150).collect();
        (1..900).filter(|&x| line[x] && !line[x - 1]).count() + usize::from(line[0])
    };
    assert_eq!((axes(&two), axes(&three)), (2, 3));
}

#[test]
fn report_dir_writes_figure_and_table() {
    let tmp = TempDir::new("reportdir");
    table_experiment(&tmp.0);
    let report = report_dir(&tmp.0, &ReportOptions::default()).expect("report");
    assert_eq!(report.curves, tmp.0.join("curves.png"));
    assert_eq!(png_size(&fs::read(&report.curves).expect("png")), (1600, 600));
    let md = fs::read_to_string(&report.markdown).expect("md");
    assert_eq!(md, report.success.to_markdown());
    assert!(md.contains("| ou | 50.0 ± 8.2 % | 3 | 100 | 5.0 |"), "{md}");
    assert_eq!(names(&report.final_eval, |f| &f.method), ["h3", "ou"]);
    let text = report.to_text();
    assert!(text.contains("final eval_return (last 10 episodes)"), "{text}");
    let returns = fs::read_to_string(&report.returns_markdown).expect("returns.md");
    assert_eq!(
        (report.returns_markdown.clone(), returns.clone()),
        (tmp.0.join("returns.md"), report.returns.to_markdown())
    );
    assert!(text.contains(&returns), "{text}");
    // The report's own outputs are not mistaken for runs when the directory is loaded again.
    assert_eq!(load(&tmp.0).expect("reload").methods.len(), 2);
}

fn rows(n: usize, explore: impl Fn(usize) -> f64, eval: f64) -> Vec<Row> {
    (0..n).map(|k| Row { explore_return: explore(k), eval_return: eval, ..Row::default() }).collect()
}

#[test]
fn return_blocks_split_the_longest_run_evenly() {
    let spans = |n, k| blocks(n, k).iter().map(|b| (b.start, b.end)).collect::<Vec<_>>();
    assert_eq!(spans(30, 3), [(0, 10), (10, 20), (20, 30)]);
    assert_eq!(spans(10, 3), [(0, 3), (3, 6), (6, 10)]);
    assert_eq!(spans(2, 3), [(0, 1), (1, 2)]);
    assert_eq!(blocks(30, 3)[1].label(), "11–20");
}

#[test]
fn return_table_matches_hand_means() {
    let tmp = TempDir::new("returns");
    // a: explore_return k and 2k over 30 episodes (k from 0): block means 4.5 | 9, 14.5 | 29,
    // 24.5 | 49 -> 6.75 ± 2.25, 21.75 ± 7.25, 36.75 ± 12.25 (np.std); eval 100 and 50 -> 75 ± 25.
    write_run(&tmp.0.join("a").join("seed0"), &rows(30, |k| k as f64, 100.0));
    write_run(&tmp.0.join("a").join("seed1"), &rows(30, |k| 2.0 * k as f64, 50.0));
    // b: 1 over 30 episodes and 3 over 15: 2 ± 1, 2 ± 1 (seed1 has 10..15), then seed0 alone 1 ± 0.
    write_run(&tmp.0.join("b").join("seed0"), &rows(30, |_| 1.0, 0.0));
    write_run(&tmp.0.join("b").join("seed1"), &rows(15, |_| 3.0, 0.0));
    let exp = load(&tmp.0).expect("load");
    let t = ReturnTable::compute(&exp, &ReturnOptions::default()).expect("table");
    let (a, b) = (&t.rows[0], &t.rows[1]);
    let got = |cells: &[agent::report::ReturnCell]| cells.iter().map(|c| (c.mean, c.std, c.runs)).collect::<Vec<_>>();
    assert_eq!(got(&a.explore), [(6.75, 2.25, 2), (21.75, 7.25, 2), (36.75, 12.25, 2)]);
    assert_eq!(got(&a.eval), [(75.0, 25.0, 2); 3]);
    assert_eq!(got(&b.explore), [(2.0, 1.0, 2), (2.0, 1.0, 2), (1.0, 0.0, 1)]);
    let md = t.to_markdown();
    assert!(
        md.starts_with("| Method | Runs | exploration 1–10 | exploration 11–20 | exploration 21–30 | policy 1–10 |"),
        "{md}"
    );
    assert!(md.contains("| a | 2 | 6.8 ± 2.2 | 21.8 ± 7.2 | 36.8 ± 12.2 | 75.0 ± 25.0 |"), "{md}");
    assert!(md.contains("| b | 2 | 2.0 ± 1.0 | 2.0 ± 1.0 | 1.0 ± 0.0 ‡ n = 1 |"), "{md}");
    assert!(md.contains("‡ n = k"), "{md}");
    // Diagnostics: the CSVs carry plan deviation 0.5, Ψ error 0.2 and no interventions in every
    // row, wall_time k + 1 s: a's runs end at 30 s (0.5 min each), b's at 30 and 15 s -> 0.375 ± 0.125.
    let d = &t.diagnostics[1];
    assert_eq!(d.method, "b");
    let cells = [&d.plan_deviation, &d.psi_error, &d.filter_interventions, &d.wall_minutes];
    for (c, (mean, std)) in cells.iter().zip([(0.5, 0.0), (0.2, 0.0), (0.0, 0.0), (0.375, 0.125)]) {
        assert!(close(c.mean, mean, 1e-12) && close(c.std, std, 1e-12) && c.runs == 2, "{c:?} vs {mean} ± {std}");
    }
    // These CSVs predate psi_error_still: it reads NaN, and no run has a value to show.
    assert_eq!(d.psi_error_still.runs, 0, "{:?}", d.psi_error_still);
    assert!(
        md.contains(
            "| Method | ‖a_plan − π(z)‖ | Ψ error | Ψ error of \"no change\" | filter interventions | wall (min) |"
        ),
        "{md}"
    );
    assert!(md.contains("| a | 0.50 ± 0.00 | 0.20 ± 0.00 | — | 0.00 ± 0.00 | 0.50 ± 0.00 |"), "{md}");
    let e = ReturnTable::compute(&exp, &ReturnOptions { blocks: 0 }).unwrap_err();
    assert!(matches!(e, ReportError::InvalidBlocks), "{e}");
}

#[test]
fn the_no_change_error_sits_beside_psi_error_and_old_files_are_left_out() {
    let tmp = TempDir::new("still");
    // seed0 carries psi_error_still 0.4, 0.6, 0.4, … (mean 0.5 over 10 rows); seed1 predates the column.
    let mut text = csv_text(&rows(10, |_| 1.0, 0.0)).replacen('\n', ",psi_error_still\n", 1);
    text = text
        .lines()
        .enumerate()
        .map(|(i, l)| match i {
            0 => format!("{l}\n"),
            i => format!("{l},{}\n", if i % 2 == 1 { 0.4 } else { 0.6 }),
        })
        .collect();
    fs::create_dir_all(tmp.0.join("m").join("seed0")).unwrap();
    fs::write(tmp.0.join("m").join("seed0").join("metrics.csv"), text).unwrap();
    write_run(&tmp.0.join("m").join("seed1"), &rows(10, |_| 1.0, 0.0));
    let t = ReturnTable::compute(&load(&tmp.0).expect("load"), &ReturnOptions::default()).expect("table");
    let d = &t.diagnostics[0];
    assert!(close(d.psi_error_still.mean, 0.5, 1e-12) && d.psi_error_still.runs == 1, "{:?}", d.psi_error_still);
    assert!(close(d.psi_error.mean, 0.2, 1e-12) && d.psi_error.runs == 2, "{:?}", d.psi_error);
    let md = t.to_markdown();
    assert!(md.contains("| m | 0.50 ± 0.00 | 0.20 ± 0.00 | 0.50 ± 0.00 ‡ n = 1 | 0.00 ± 0.00 |"), "{md}");
}
