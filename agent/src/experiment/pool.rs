//! The worker pool of an experiment: one thread per env key takes the next run from a shared
//! queue and runs it as an `agent train` process, while the main thread shows progress.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::{run_one, ExperimentConfig, ExperimentError, RunOutcome, RunSpec};

/// Runs every run of `runs`, one at a time per env key of `cfg` (reached at `endpoints`), with
/// bars (or a line every 30 s where stderr is no terminal); each run's outcome, in finishing order.
pub(super) fn run_all(
    cfg: &ExperimentConfig,
    runs: &[RunSpec],
    endpoints: &[Vec<String>],
    agent_bin: &Path,
    resume: bool,
    session_start: Instant,
) -> Result<Vec<RunOutcome>, ExperimentError> {
    let queue = Arc::new(Mutex::new(runs.iter().cloned().collect::<VecDeque<_>>()));
    let outcomes = Arc::new(Mutex::new(Vec::new()));
    let total: u64 = runs.iter().map(|r| r.episodes).sum();
    let bars = indicatif::MultiProgress::new();
    let all = bars.add(indicatif::ProgressBar::new(total));
    all.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes, all runs [{elapsed_precise}<{eta}]")
            .expect("template"),
    );
    let active: Arc<Mutex<Vec<Option<RunSpec>>>> = Arc::new(Mutex::new(vec![None; cfg.envs.len()]));
    let style = indicatif::ProgressStyle::with_template("  {prefix:32} {bar:20} {pos}/{len}").expect("template");
    let worker_bars: Vec<_> =
        cfg.envs.iter().map(|_| bars.add(indicatif::ProgressBar::new(0).with_style(style.clone()))).collect();
    let workers: Vec<_> = cfg
        .envs
        .iter()
        .enumerate()
        .map(|(i, key)| {
            let (queue, outcomes, active) = (queue.clone(), outcomes.clone(), active.clone());
            let (key, connect, bin) = (key.clone(), endpoints[i].clone(), agent_bin.to_path_buf());
            let bar = worker_bars[i].clone();
            std::thread::spawn(move || loop {
                let Some(r) = queue.lock().expect("queue").pop_front() else {
                    bar.finish_and_clear();
                    return;
                };
                bar.set_prefix(format!("{} seed {} ({key})", r.method, r.seed));
                bar.set_length(r.episodes);
                active.lock().expect("active")[i] = Some(r.clone());
                let outcome = run_one(&r, &bin, &key, &connect, resume);
                // A line per finished run, also where the bars are hidden (a log file, nohup).
                let line =
                    format!("{} seed {}: {} ({:.0} s)", outcome.method, outcome.seed, outcome.status, outcome.seconds);
                match bar.is_hidden() {
                    true => eprintln!("{line}"),
                    false => bar.println(line),
                }
                active.lock().expect("active")[i] = None;
                outcomes.lock().expect("outcomes").push(outcome);
            })
        })
        .collect();
    let mut logged = Instant::now();
    while workers.iter().any(|w| !w.is_finished()) {
        let done: u64 = runs.iter().map(|r| r.episodes_done().min(r.episodes)).sum();
        all.set_position(done);
        if all.is_hidden() && logged.elapsed() >= crate::progress::LOG_EVERY * 3 {
            logged = Instant::now();
            eprintln!("{done}/{total} episodes, all runs ({:.0} s)", session_start.elapsed().as_secs_f64());
        }
        for (bar, r) in worker_bars.iter().zip(active.lock().expect("active").iter()) {
            if let Some(r) = r {
                bar.set_position(r.episodes_done());
            }
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    for w in workers {
        w.join().map_err(|_| ExperimentError::Io("a worker thread panicked".into()))?;
    }
    all.set_position(runs.iter().map(|r| r.episodes_done().min(r.episodes)).sum());
    all.finish();
    let outcomes = Arc::try_unwrap(outcomes).expect("workers joined").into_inner().expect("outcomes");
    Ok(outcomes)
}
