//! Demonstrations: episodes recorded by `envserver serve --record DIR` (PROTOCOL.md §11), read
//! as the embedding's frames, as states and normalised actions for Ψ and the replay buffer, and
//! pushed into the buffer (the paper seeds it with 5 successful ones). Actions are stored in env
//! units; everything here hands out normalised actions ([`crate::action::ActionScale`]).

use std::path::{Path, PathBuf};

use crate::action::ActionScale;
use crate::embedding::Tcn;
use crate::env::record::{RecordError, Recording};
use crate::env::DType;
use crate::replay::Replay;

/// Frames per embedding call: bounds the memory of one forward pass over a long recording.
const EMBED_CHUNK: usize = 256;

/// Why demonstrations could not be read or used.
#[derive(Debug, thiserror::Error)]
pub enum DemosError {
    /// The directory holds no recordings.
    #[error("no .npz in {dir}: record demonstrations with `python -m py_envs.baxter.collect --out {dir}` or `envserver serve ENV --record {dir}`")]
    EmptyDir {
        /// The directory.
        dir: PathBuf,
    },
    /// No recordings were passed in.
    #[error("no recordings given: pretraining needs at least one demonstration episode (`envserver serve ENV --record DIR`)")]
    NoRecordings,
    /// A recording could not be read.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// Recordings of different envs were mixed.
    #[error("{first} was recorded from env spec {first_spec} but {other} from {other_spec}; pretrain on one env's recordings only (one directory per env)")]
    SpecMismatch {
        /// A recording.
        first: PathBuf,
        /// Its spec hash.
        first_spec: String,
        /// A recording of another spec.
        other: PathBuf,
        /// That one's spec hash.
        other_spec: String,
    },
    /// A recording does not say which env it came from.
    #[error("{path}: meta_json has no spec_sha256; re-record it with a current `envserver serve --record`")]
    NoSpec {
        /// The recording.
        path: PathBuf,
    },
    /// A recording's arrays do not fit (shapes, dtypes, image size).
    #[error("{path}: {message}")]
    Content {
        /// The recording.
        path: PathBuf,
        /// What does not fit.
        message: String,
    },
    /// The action bounds do not fit the recorded actions, or are not a proper box.
    #[error("action bounds: {0}; pass the env spec's finite Box bounds (low < high), one per action dimension")]
    Bounds(String),
    /// States of no latents were asked for.
    #[error("a state stacks at least one latent: give a stack of 1 or more")]
    Stack,
    /// Embedding the frames failed.
    #[error("embedding the demonstrations' frames: {0}")]
    Nets(#[from] candle_core::Error),
}

/// The action box the recordings carry (PROTOCOL.md §11: `meta_json.action_low`, `action_high`),
/// the same in every recording.
pub fn action_bounds(recs: &[Recording]) -> Result<(Vec<f64>, Vec<f64>), DemosError> {
    let bounds = |r: &Recording| -> Result<(Vec<f64>, Vec<f64>), DemosError> {
        let get = |name: &str| {
            serde_json::from_value::<Vec<f64>>(r.meta.get(name).cloned().unwrap_or_default()).map_err(|_| {
                DemosError::Bounds(format!(
                    "{} has no {name} in its meta_json; record with an envserver that writes the action bounds (a Box action space)",
                    r.path.display()
                ))
            })
        };
        Ok((get("action_low")?, get("action_high")?))
    };
    let first = recs.first().ok_or(DemosError::NoRecordings)?;
    let want = bounds(first)?;
    for r in &recs[1..] {
        if bounds(r)? != want {
            return Err(DemosError::Bounds(format!(
                "{} and {} were recorded with different action bounds",
                first.path.display(),
                r.path.display()
            )));
        }
    }
    Ok(want)
}

/// Opens every `.npz` in `dir` (in name order, so in episode order for one server boot).
pub fn open_recordings(dir: &Path) -> Result<Vec<Recording>, DemosError> {
    let paths = Recording::list(dir)?;
    if paths.is_empty() {
        return Err(DemosError::EmptyDir { dir: dir.into() });
    }
    Ok(paths.iter().map(Recording::open).collect::<Result<_, _>>()?)
}

/// The env spec hash all `recs` share.
pub fn spec_of(recs: &[Recording]) -> Result<String, DemosError> {
    let spec = |r: &Recording| {
        r.meta
            .get("spec_sha256")
            .and_then(serde_json::Value::as_str)
            .map(str::to_owned)
            .ok_or_else(|| DemosError::NoSpec { path: r.path.clone() })
    };
    let first = recs.first().ok_or(DemosError::NoRecordings)?;
    let want = spec(first)?;
    for r in &recs[1..] {
        let found = spec(r)?;
        if found != want {
            return Err(DemosError::SpecMismatch {
                first: first.path.clone(),
                first_spec: want,
                other: r.path.clone(),
                other_spec: found,
            });
        }
    }
    Ok(want)
}

/// The frames of `rec` under `key`, checked to be `uint8 [T+1, H, W, 3]` of the embedding's size.
fn frames<'a>(tcn: &Tcn, rec: &'a Recording, key: Option<&str>) -> Result<Vec<&'a [u8]>, DemosError> {
    let a = rec.obs(key)?;
    let [h, w] = tcn.config().image;
    let dims: Vec<usize> = a.shape.iter().map(|&d| d as usize).collect();
    if a.dtype != DType::U8 || dims.len() != 4 || dims[1..] != [h, w, 3] {
        return Err(DemosError::Content {
            path: rec.path.clone(),
            message: format!(
                "images must be uint8 [T+1, {h}, {w}, 3] for this embedding, found {} {:?}",
                a.dtype, a.shape
            ),
        });
    }
    let steps = rec.steps();
    if dims[0] != steps + 1 {
        return Err(DemosError::Content {
            path: rec.path.clone(),
            message: format!("{} frames for {steps} steps; an episode of T steps has T + 1 observations", dims[0]),
        });
    }
    Ok(a.data.chunks_exact(h * w * 3).collect())
}

/// The T + 1 states of a recording: every frame embedded by the frozen `tcn`, stacked
/// ([`crate::dynamics::stack_latents`]).
pub fn demo_states(tcn: &Tcn, rec: &Recording, key: Option<&str>, stack: usize) -> Result<Vec<Vec<f32>>, DemosError> {
    if stack == 0 {
        return Err(DemosError::Stack);
    }
    let mut latents = Vec::new();
    for chunk in frames(tcn, rec, key)?.chunks(EMBED_CHUNK) {
        latents.extend(tcn.embed(chunk)?);
    }
    Ok(crate::dynamics::stack_latents(&latents, stack))
}

/// One demonstration as the agent sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoEpisode {
    /// The T + 1 states ([`demo_states`]).
    pub states: Vec<Vec<f32>>,
    /// The T actions, normalised: `(a − c) / h`.
    pub actions: Vec<Vec<f32>>,
    /// The T rewards; `rewards[t]` was received on arriving in `states[t + 1]`.
    pub rewards: Vec<f32>,
    /// The last step ended in a terminal state.
    pub terminated: bool,
    /// The last step hit a time limit.
    pub truncated: bool,
    /// The last step reported `is_success` (the episode ended in success).
    pub success: bool,
}

impl DemoEpisode {
    /// States and actions, the form [`crate::dynamics::multistep_error`] reads.
    pub fn trajectory(&self) -> crate::dynamics::Trajectory<'_> {
        (&self.states, &self.actions)
    }
}

/// Rows of an array with a leading time axis, as `f64` (a scalar per step is a row of one).
fn rows(rec: &Recording, name: &str, want: usize) -> Result<Vec<Vec<f64>>, DemosError> {
    let a = rec.array(name)?;
    let t = a.shape.first().copied().unwrap_or(0) as usize;
    if t != want {
        return Err(DemosError::Content {
            path: rec.path.clone(),
            message: format!("{name} has {t} rows where {want} are expected (shape {:?})", a.shape),
        });
    }
    let values = a.to_f64_vec();
    let width = values.len().checked_div(t).unwrap_or(0);
    Ok(values.chunks_exact(width.max(1)).take(t).map(<[f64]>::to_vec).collect())
}

/// The last entry of a per-step flag array (`is_success` may carry T or T + 1 entries).
fn last_flag(rec: &Recording, name: &str) -> Result<bool, DemosError> {
    Ok(rec.array(name)?.to_f64_vec().last().is_some_and(|&v| v != 0.0))
}

/// Every recording as a [`DemoEpisode`] (same order, also episodes of no steps), actions
/// normalised with the box `low`, `high` (env units, the env spec's action bounds).
pub fn demo_episodes(
    tcn: &Tcn,
    recs: &[Recording],
    key: Option<&str>,
    stack: usize,
    low: &[f64],
    high: &[f64],
) -> Result<Vec<DemoEpisode>, DemosError> {
    let mut out = Vec::with_capacity(recs.len());
    for rec in recs {
        let t = rec.steps();
        let raw = rows(rec, "action", t)?;
        let m = raw.first().map_or(low.len(), Vec::len);
        let scale = ActionScale::checked(low, high, m).map_err(DemosError::Bounds)?;
        let actions = raw.iter().map(|a| scale.normalise(a)).collect();
        out.push(DemoEpisode {
            states: demo_states(tcn, rec, key, stack)?,
            actions,
            rewards: rec.rewards()?.into_iter().map(|r| r as f32).collect(),
            terminated: last_flag(rec, "terminated")?,
            truncated: last_flag(rec, "truncated")?,
            success: last_flag(rec, "is_success")?,
        });
    }
    Ok(out)
}

/// Pushes the first `successful` successful episodes into `replay` (the paper seeds with 5 of
/// its 19 successful demonstrations, since the sparse reward is rarely met by chance); returns
/// how many were pushed (fewer when fewer succeeded).
pub fn seed_replay(replay: &mut Replay, episodes: &[DemoEpisode], successful: usize) -> usize {
    let mut pushed = 0;
    for e in episodes.iter().filter(|e| e.success).take(successful) {
        replay.push_episode(&e.states, &e.actions, &e.rewards, e.terminated, e.truncated);
        pushed += 1;
    }
    pushed
}
