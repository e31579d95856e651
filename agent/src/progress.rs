//! Progress bars that also report to a log. Where stderr is not a terminal (`make demo > log 2>&1`,
//! nohup, an experiment's log file) indicatif hides its bars, and long work would be silent for
//! minutes. A hidden [`Progress`] prints one plain line every [`LOG_EVERY`] instead.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

/// How often a hidden bar prints a line.
pub const LOG_EVERY: Duration = Duration::from_secs(10);

/// A bar, or a line every [`LOG_EVERY`] where bars are hidden.
pub struct Progress {
    bar: ProgressBar,
    name: String,
    started: Instant,
    last: Mutex<Instant>,
}

impl Progress {
    /// A bar of `len` steps named `name` (its prefix), added to `bars`.
    pub fn new(bars: &MultiProgress, len: u64, style: ProgressStyle, name: &str) -> Self {
        let bar = bars.add(ProgressBar::new(len).with_style(style));
        bar.set_prefix(name.to_string());
        let now = Instant::now();
        Self { bar, name: name.into(), started: now, last: Mutex::new(now) }
    }

    /// Moves to `pos`; `msg` (computed only when shown) goes after the count.
    pub fn update(&self, pos: u64, msg: impl FnOnce() -> String) {
        self.bar.set_position(pos);
        if !self.bar.is_hidden() {
            if pos % 10 == 0 {
                self.bar.set_message(msg());
            }
            return;
        }
        let mut last = self.last.lock().expect("progress clock");
        let len = self.bar.length().unwrap_or(0);
        if last.elapsed() >= LOG_EVERY || pos == len {
            *last = Instant::now();
            eprintln!("{} {pos}/{len} {} ({:.0} s)", self.name, msg(), self.started.elapsed().as_secs_f64());
        }
    }

    /// Leaves the bar drawn at its end.
    pub fn finish(&self) {
        self.bar.finish();
    }
}
