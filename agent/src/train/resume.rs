//! Training checkpoints: everything a killed run needs to continue at the next episode as if it
//! had not stopped — every network and its optimiser, the replay buffer with its sampler state,
//! the explorer's RNG, the counters, the configuration and the env's spec hash.
//!
//! A checkpoint is a directory `OUT/checkpoint`. It is replaced by writing `checkpoint.new`
//! completely, moving the old one to `checkpoint.old`, and renaming; a crash between the two
//! renames leaves `checkpoint.old`, which [`latest_checkpoint`] then returns.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::rundir::CHECKPOINT as CHECKPOINT_DIR;
use super::{Progress, TrainError, Trainer};
use crate::checkpoint::{self, Meta};
use crate::replay::Replay;

const OPTIM: &str = "optim.safetensors";
const REPLAY: &str = "replay.safetensors";
const STATE: &str = "trainer.json";

/// The checkpoint to resume from in a run's output directory, if any.
pub fn latest_checkpoint(out: &Path) -> Option<PathBuf> {
    let done = |d: PathBuf| d.join(STATE).is_file().then_some(d);
    done(out.join(CHECKPOINT_DIR)).or_else(|| done(out.join(format!("{CHECKPOINT_DIR}.old"))))
}

/// Data rows of a metrics CSV (episodes recorded); 0 when it does not exist.
pub fn metrics_rows(csv: &Path) -> u64 {
    let Ok(f) = std::fs::File::open(csv) else { return 0 };
    (std::io::BufRead::lines(std::io::BufReader::new(f)).count() as u64).saturating_sub(1)
}

#[derive(serde::Serialize, serde::Deserialize)]
struct State {
    progress: Progress,
    explorer: String,
    explorer_state: serde_json::Value,
}

fn file_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Checkpoint(format!("checkpoint {}: {e}", path.display()))
}

/// A checkpoint file that cannot be read back, with what to do about it.
fn read_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Checkpoint(format!(
        "checkpoint file {} cannot be read ({e}); it is damaged or incomplete: restore it, or move its directory away to start the run over",
        path.display()
    ))
}

fn nets_err(e: checkpoint::CheckpointError) -> TrainError {
    match e {
        checkpoint::CheckpointError::File { path, message } => read_err(&path, message),
        e => TrainError::Checkpoint(e.to_string()),
    }
}

impl Trainer {
    /// Writes the run's checkpoint into `out/checkpoint`, replacing the previous one atomically.
    /// `config` (the run's settings as the caller knows them) is stored in the metadata.
    pub fn save_checkpoint(&mut self, out: &Path, config: &serde_json::Value) -> Result<PathBuf, TrainError> {
        let new = out.join(format!("{CHECKPOINT_DIR}.new"));
        let old = out.join(format!("{CHECKPOINT_DIR}.old"));
        let dir = out.join(CHECKPOINT_DIR);
        if new.exists() {
            std::fs::remove_dir_all(&new).map_err(|e| file_err(&new, e))?;
        }
        let meta = Meta { format: 1, spec_sha256: self.env.spec().hash(), config: config.clone() };
        let mut nets: Vec<(&str, &crate::nn::Params)> = self.ddpg.networks().to_vec();
        nets.push(("psi.", self.psi.params()));
        checkpoint::save(&new, &nets, &meta).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
        let mut optim = HashMap::new();
        for (prefix, opt) in self.ddpg.optimisers_mut() {
            optim.extend(opt.export(prefix)?);
        }
        optim.extend(self.psi.optimiser_mut().export("adam.psi.")?);
        candle_core::safetensors::save(&optim, new.join(OPTIM)).map_err(|e| file_err(&new, e))?;
        self.replay.save(&new.join(REPLAY)).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
        let state = State {
            progress: self.progress.clone(),
            explorer: self.explorer.name().to_owned(),
            explorer_state: self.explorer.state(),
        };
        let text = serde_json::to_string_pretty(&state).map_err(|e| file_err(&new, e))?;
        // trainer.json last: its presence marks a complete checkpoint.
        std::fs::write(new.join(STATE), text).map_err(|e| file_err(&new, e))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| file_err(&old, e))?;
        }
        if dir.exists() {
            std::fs::rename(&dir, &old).map_err(|e| file_err(&dir, e))?;
        }
        std::fs::rename(&new, &dir).map_err(|e| file_err(&new, e))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| file_err(&old, e))?;
        }
        Ok(dir)
    }

    /// Continues from a checkpoint written by [`Trainer::save_checkpoint`] for this env and
    /// these network sizes; returns the stored configuration.
    pub fn load_checkpoint(&mut self, dir: &Path) -> Result<serde_json::Value, TrainError> {
        let mut nets: Vec<(&str, &crate::nn::Params)> = self.ddpg.networks().to_vec();
        nets.push(("psi.", self.psi.params()));
        let meta = checkpoint::load(dir, &nets, &self.env.spec().hash()).map_err(nets_err)?;
        let path = dir.join(OPTIM);
        let optim = candle_core::safetensors::load(&path, &candle_core::Device::Cpu).map_err(|e| read_err(&path, e))?;
        for (prefix, opt) in self.ddpg.optimisers_mut() {
            opt.import(&optim, prefix).map_err(|e| read_err(&path, e))?;
        }
        self.psi.optimiser_mut().import(&optim, "adam.psi.").map_err(|e| read_err(&path, e))?;
        let (state, action) = (self.psi.config().state(), self.psi.config().action);
        self.replay = Replay::load(&dir.join(REPLAY), state, action).map_err(|e| read_err(&dir.join(REPLAY), e))?;
        self.replay.set_truncation_terminal(self.cfg.time_limit_terminal);
        self.replay.set_n_step(self.cfg.n_step as usize, self.cfg.gamma);
        if self.feasibility.is_some() {
            // A checkpoint from before the penalty has no joints; its transitions get none.
            self.replay.track_joints(self.scale.len());
        }
        let path = dir.join(STATE);
        let text = std::fs::read_to_string(&path).map_err(|e| read_err(&path, e))?;
        let st: State = serde_json::from_str(&text).map_err(|e| read_err(&path, e))?;
        if st.explorer != self.explorer.name() {
            return Err(TrainError::Checkpoint(format!(
                "checkpoint {} was made with explorer {}, this run uses {}; resume with the same flags",
                dir.display(),
                st.explorer,
                self.explorer.name()
            )));
        }
        self.explorer.restore(&st.explorer_state).map_err(|e| file_err(&path, e))?;
        self.wall_at_start = st.progress.wall_time;
        self.session_start = std::time::Instant::now();
        self.progress = st.progress;
        Ok(meta.config)
    }

    /// Loads only the networks and the counters of a checkpoint (for evaluation).
    pub fn load_policy(&mut self, dir: &Path) -> Result<(), TrainError> {
        let mut nets: Vec<(&str, &crate::nn::Params)> = self.ddpg.networks().to_vec();
        nets.push(("psi.", self.psi.params()));
        checkpoint::load(dir, &nets, &self.env.spec().hash()).map_err(nets_err)?;
        let path = dir.join(STATE);
        let text = std::fs::read_to_string(&path).map_err(|e| read_err(&path, e))?;
        let st: State = serde_json::from_str(&text).map_err(|e| read_err(&path, e))?;
        self.progress = st.progress;
        Ok(())
    }
}
