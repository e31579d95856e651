//! Network checkpoints: every network (online and target) in one safetensors file, with the
//! configuration and the env's spec hash beside it in `meta.json`. A checkpoint made for another
//! env spec is refused: a policy is only meaningful for the spaces it was trained on.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::nn::Params;

/// File names inside a checkpoint directory.
pub const NETS: &str = "nets.safetensors";
/// The metadata file.
pub const META: &str = "meta.json";

/// What `meta.json` holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Meta {
    /// Format version of the checkpoint layout.
    pub format: u32,
    /// The env's spec hash (`EnvSpec::hash`).
    pub spec_sha256: String,
    /// The configuration the networks were built with.
    pub config: serde_json::Value,
}

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// File trouble.
    #[error("checkpoint {path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// Made for another env.
    #[error("checkpoint {path} was made for env spec {found}, this env's spec is {want}; train a new agent for this env or point to the right checkpoint")]
    SpecMismatch {
        /// The directory.
        path: PathBuf,
        /// Its spec hash.
        found: String,
        /// Ours.
        want: String,
    },
    /// Networks of other sizes.
    #[error("checkpoint {path} does not fit these networks: {message}")]
    Shape {
        /// The directory.
        path: PathBuf,
        /// Which tensor.
        message: String,
    },
}

/// Writes `nets` (name prefix, parameters) and `meta` into `dir`, replacing what was there only
/// once everything is written.
pub fn save(dir: &Path, nets: &[(&str, &Params)], meta: &Meta) -> Result<(), CheckpointError> {
    let err =
        |path: &Path, e: &dyn std::fmt::Display| CheckpointError::File { path: path.into(), message: e.to_string() };
    std::fs::create_dir_all(dir).map_err(|e| err(dir, &e))?;
    let mut all = HashMap::new();
    for (prefix, params) in nets {
        all.extend(params.tensors(prefix));
    }
    let tmp = dir.join(format!("{NETS}.tmp"));
    candle_core::safetensors::save(&all, &tmp).map_err(|e| err(&tmp, &e))?;
    let meta_tmp = dir.join(format!("{META}.tmp"));
    let text = serde_json::to_string_pretty(meta).map_err(|e| err(&meta_tmp, &e))?;
    std::fs::write(&meta_tmp, text).map_err(|e| err(&meta_tmp, &e))?;
    std::fs::rename(&tmp, dir.join(NETS)).map_err(|e| err(&tmp, &e))?;
    std::fs::rename(&meta_tmp, dir.join(META)).map_err(|e| err(&meta_tmp, &e))
}

/// Reads `meta.json` alone.
pub fn read_meta(dir: &Path) -> Result<Meta, CheckpointError> {
    if !dir.is_dir() {
        let message = "no such directory; an embedding comes from `agent pretrain --out DIR`, a run's checkpoint from `agent train --out DIR`";
        return Err(CheckpointError::File { path: dir.into(), message: message.into() });
    }
    let path = dir.join(META);
    let text = std::fs::read_to_string(&path)
        .map_err(|e| CheckpointError::File { path: path.clone(), message: e.to_string() })?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::File { path, message: e.to_string() })
}

/// Loads every network in `nets` from `dir`, after checking the checkpoint was made for the env
/// whose spec hash is `spec_sha256`.
pub fn load(dir: &Path, nets: &[(&str, &Params)], spec_sha256: &str) -> Result<Meta, CheckpointError> {
    let meta = read_meta(dir)?;
    if meta.spec_sha256 != spec_sha256 {
        return Err(CheckpointError::SpecMismatch {
            path: dir.into(),
            found: meta.spec_sha256,
            want: spec_sha256.into(),
        });
    }
    let path = dir.join(NETS);
    let device = nets.first().map(|(_, p)| p.device().clone()).unwrap_or(candle_core::Device::Cpu);
    let tensors = candle_core::safetensors::load(&path, &device)
        .map_err(|e| CheckpointError::File { path: path.clone(), message: e.to_string() })?;
    for (prefix, params) in nets {
        params.load_from(&tensors, prefix).map_err(|message| CheckpointError::Shape { path: dir.into(), message })?;
    }
    Ok(meta)
}
