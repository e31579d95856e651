//! The experiment's child processes: env servers started per key, and `agent train` runs, all of
//! which end with the experiment.

use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use super::{ExperimentConfig, ExperimentError};

/// Children that end with the experiment, however it ends: a killed experiment must not leave
/// servers holding its ports or runs writing into its directory (`--resume` continues them).
pub(super) trait DieWithParent {
    fn die_with_parent(&mut self) -> &mut Self;
}

impl DieWithParent for Command {
    #[cfg(target_os = "linux")]
    fn die_with_parent(&mut self) -> &mut Self {
        use std::os::unix::process::CommandExt;
        // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
        unsafe {
            self.pre_exec(|| match libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) {
                0 => Ok(()),
                _ => Err(std::io::Error::last_os_error()),
            })
        }
    }
    #[cfg(not(target_os = "linux"))]
    fn die_with_parent(&mut self) -> &mut Self {
        self
    }
}

pub(super) struct Servers(Vec<Child>);

impl Drop for Servers {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub(super) fn start_servers(
    cfg: &ExperimentConfig,
    logs: &Path,
) -> Result<(Servers, Vec<Vec<String>>), ExperimentError> {
    let Some(server) = &cfg.server else { return Ok((Servers(Vec::new()), vec![cfg.connect.clone(); cfg.envs.len()])) };
    let mut children = Servers(Vec::new());
    let mut endpoints = Vec::new();
    for (i, key) in cfg.envs.iter().enumerate() {
        let port = server.ports.get(i).map_or(server.base_port as usize + i, |&p| p as usize);
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let (prog, args) = server
            .command
            .split_first()
            .ok_or_else(|| ExperimentError::Server { key: key.clone(), message: "[server] command is empty".into() })?;
        let log = logs.join(format!("server-{i}.log"));
        let file = std::fs::File::create(&log).map_err(|e| ExperimentError::Io(format!("{}: {e}", log.display())))?;
        let err_file = file.try_clone().map_err(|e| ExperimentError::Io(e.to_string()))?;
        let child = Command::new(prog)
            .die_with_parent()
            .args(args)
            .args(["--key", key, "--listen", &endpoint])
            .stdout(file)
            .stderr(err_file)
            .spawn()
            .map_err(|e| ExperimentError::Server { key: key.clone(), message: format!("cannot start {prog}: {e}") })?;
        children.0.push(child);
        wait_serving(&log, children.0.last_mut().expect("pushed"), key)?;
        endpoints.push(vec![endpoint]);
    }
    Ok((children, endpoints))
}

fn wait_serving(log: &Path, child: &mut Child, key: &str) -> Result<(), ExperimentError> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(120) {
        if std::fs::read_to_string(log).is_ok_and(|t| t.contains("envserver: serving")) {
            return Ok(());
        }
        if let Ok(Some(status)) = child.try_wait() {
            return Err(ExperimentError::Server {
                key: key.into(),
                message: format!("exited with {status} before serving; see {}", log.display()),
            });
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Err(ExperimentError::Server { key: key.into(), message: format!("not serving after 120 s; see {}", log.display()) })
}
