//! Benchmarks behind `agent bench …`: each measures against a baseline in the same run and
//! reports a ratio, since these machines are shared and noisy.

pub mod batch;
pub mod collect;
pub mod fleet;
pub mod learn;
pub mod plan;
pub mod step;

pub use step::{run, table, Latency, StepBench, StepBenchConfig};

/// Why a benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// Reaching or stepping the env failed.
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
    /// Setting up or running the trainer failed.
    #[error(transparent)]
    Train(#[from] crate::train::TrainError),
    /// A tensor operation failed.
    #[error(transparent)]
    Tensor(#[from] candle_core::Error),
    /// The planner does not fit the env.
    #[error(transparent)]
    TrajOpt(#[from] crate::explore::TrajOptError),
    /// A file the benchmark writes.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The PyTorch baseline did not run or gave output this cannot read.
    #[error("{0}")]
    Baseline(String),
    /// The benchmark's settings do not fit the env.
    #[error("{0}")]
    Settings(String),
}

/// Runs a PyTorch baseline script with `threads` CPU threads and returns its stdout.
pub fn run_torch(
    python: &str,
    script: &std::path::Path,
    args: &[String],
    threads: usize,
) -> Result<Vec<u8>, BenchError> {
    let out = std::process::Command::new(python)
        .arg(script)
        .args(args)
        // Debian's torch calls OpenBLAS, whose own thread pool ignores torch.set_num_threads.
        .env("OPENBLAS_NUM_THREADS", threads.to_string())
        .env("OMP_NUM_THREADS", threads.to_string())
        .output()
        .map_err(|e| BenchError::Baseline(format!("cannot run {python} {}: {e}", script.display())))?;
    if !out.status.success() {
        return Err(BenchError::Baseline(format!(
            "{} failed (is PyTorch installed for {python}? Debian: apt install python3-torch libopenblas0-pthread): {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    Ok(out.stdout)
}
