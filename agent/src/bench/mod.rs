//! Benchmarks behind `agent bench …`: each measures against a baseline in the same run and
//! reports a ratio, since these machines are shared and noisy.

pub mod batch;
pub mod collect;
pub mod fleet;
pub mod learn;
pub mod plan;
pub mod step;

pub use step::{run, table, Latency, StepBench, StepBenchConfig};

/// Runs a PyTorch baseline script with `threads` CPU threads and returns its stdout.
pub fn run_torch(python: &str, script: &std::path::Path, args: &[String], threads: usize) -> Result<Vec<u8>, String> {
    let out = std::process::Command::new(python)
        .arg(script)
        .args(args)
        // Debian's torch calls OpenBLAS, whose own thread pool ignores torch.set_num_threads.
        .env("OPENBLAS_NUM_THREADS", threads.to_string())
        .env("OMP_NUM_THREADS", threads.to_string())
        .output()
        .map_err(|e| format!("cannot run {python} {}: {e}", script.display()))?;
    if !out.status.success() {
        return Err(format!(
            "{} failed (is PyTorch installed for {python}? Debian: apt install python3-torch libopenblas0-pthread): {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    Ok(out.stdout)
}
