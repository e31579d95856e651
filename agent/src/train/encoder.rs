//! Observations to states: vectors used as they are, or the frozen embedding of an image, stacked.
//!
//! A vector state is one box observation, or entries of a dict observation (`--obs-key a,b,c`)
//! flattened and joined in the order given. Without `--obs-key`, a dict observation gives every
//! float box entry in the spec's order, as gymnasium's `FlattenObservation` would (gymnasium
//! sorts a Dict space's keys): dm_control's state envs served through shimmy train as they are.

use crate::embedding::Tcn;
use crate::env::{NdArray, Space, Value};

use super::TrainError;

/// How observations become states.
pub enum Encoder {
    /// Float vectors: entries of a dict observation joined, or the whole observation.
    Vector {
        /// The dict entries in order, or none for a box observation.
        keys: Vec<String>,
    },
    /// The frozen embedding of an image.
    Image {
        /// The dict entry, or `None` for an image observation.
        key: Option<String>,
        /// E (and D), boxed: it is large beside the other variant.
        tcn: Box<Tcn>,
        /// Latents per state.
        stack: usize,
    },
}

impl Encoder {
    fn entry<'a>(key: Option<&str>, obs: &'a Value) -> Result<&'a NdArray, TrainError> {
        let v = match key {
            Some(k) => obs.get(k).ok_or_else(|| TrainError::Config(format!("the observation has no entry {k:?}")))?,
            None => obs,
        };
        v.as_ndarray().ok_or_else(|| TrainError::Config("the observation entry is not an array".into()))
    }

    /// The vector encoder of `obs_key` (comma-separated entries; `None`: the whole box, or every
    /// float box entry of a dict) for observations of `space`.
    pub fn vector(obs_key: Option<&str>, space: &Space) -> Result<Self, TrainError> {
        let keys: Vec<String> = match (obs_key, space) {
            (Some(k), _) => k.split(',').map(|k| k.trim().to_string()).collect(),
            (None, Space::Dict { spaces }) => {
                let floats: Vec<String> = spaces
                    .iter()
                    .filter(|(_, s)| matches!(s, Space::Box { dtype, .. } if dtype.is_float()))
                    .map(|(k, _)| k.clone())
                    .collect();
                if floats.is_empty() {
                    return Err(TrainError::Config(format!(
                        "the dict observation has no float box entry ({}); pass --embedding DIR for an image, or --obs-key",
                        spaces.keys().cloned().collect::<Vec<_>>().join(", ")
                    )));
                }
                floats
            }
            (None, _) => Vec::new(),
        };
        let encoder = Self::Vector { keys };
        probe_latent(&encoder, space)?;
        Ok(encoder)
    }

    /// The newest latent (or the vector) of one observation.
    pub fn latent(&self, obs: &Value) -> Result<Vec<f32>, TrainError> {
        match self {
            Self::Vector { keys } if keys.is_empty() => Ok(Self::entry(None, obs)?.to_f32_vec()),
            Self::Vector { keys } => {
                let mut v = Vec::new();
                for k in keys {
                    v.extend(Self::entry(Some(k), obs)?.to_f32_vec());
                }
                Ok(v)
            }
            Self::Image { key, tcn, .. } => Ok(tcn.embed(&[&Self::entry(key.as_deref(), obs)?.data])?.remove(0)),
        }
    }

    /// What a state is made of, for a log line (`latent`: its size per observation).
    pub fn describe(&self, latent: usize) -> String {
        match self {
            Self::Vector { keys } if keys.is_empty() => format!("the observation ({latent} values)"),
            Self::Vector { keys } => format!("observation entries {} ({latent} values)", keys.join(", ")),
            Self::Image { key, stack, .. } => {
                let key = key.as_deref().unwrap_or("image");
                format!("the embedding of {key:?}, {stack} latents of {latent}")
            }
        }
    }

    /// Latents per state.
    pub fn stack(&self) -> usize {
        match self {
            Self::Vector { .. } => 1,
            Self::Image { stack, .. } => *stack,
        }
    }
}

/// Size of one latent (or of the vector) for an observation space.
pub(crate) fn probe_latent(encoder: &Encoder, space: &Space) -> Result<usize, TrainError> {
    match encoder {
        Encoder::Image { tcn, .. } => Ok(tcn.config().latent),
        Encoder::Vector { keys } => {
            let size = |s: &Space, what: &str| {
                s.box_shape().map(|shape| shape.iter().product::<usize>()).ok_or_else(|| {
                    TrainError::Config(format!("{what} is a {} space; a vector state takes boxes", s.kind()))
                })
            };
            if keys.is_empty() {
                return size(space, "the observation");
            }
            let mut total = 0;
            for k in keys {
                let s = space.get(k).ok_or_else(|| {
                    let have = match space {
                        Space::Dict { spaces } => spaces.keys().cloned().collect::<Vec<_>>().join(", "),
                        _ => format!("none: it is a {} space", space.kind()),
                    };
                    TrainError::Config(format!("the observation has no entry {k:?} (its entries: {have})"))
                })?;
                total += size(s, &format!("observation entry {k:?}"))?;
            }
            Ok(total)
        }
    }
}
