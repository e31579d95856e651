//! Observations to states: a vector used as it is, or the frozen embedding of an image, stacked.

use crate::embedding::Tcn;
use crate::env::{NdArray, Space, Value};

use super::TrainError;

/// How observations become states.
pub enum Encoder {
    /// A float vector, at `key` of a dict observation or the whole observation.
    Vector {
        /// The dict entry, or `None` for a box observation.
        key: Option<String>,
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
    fn entry<'a>(key: &Option<String>, obs: &'a Value) -> Result<&'a NdArray, TrainError> {
        let v = match key {
            Some(k) => obs.get(k).ok_or_else(|| TrainError::Config(format!("the observation has no entry {k:?}")))?,
            None => obs,
        };
        v.as_ndarray().ok_or_else(|| TrainError::Config("the observation entry is not an array".into()))
    }

    /// The newest latent (or the vector) of one observation.
    pub fn latent(&self, obs: &Value) -> Result<Vec<f32>, TrainError> {
        match self {
            Self::Vector { key } => Ok(Self::entry(key, obs)?.to_f32_vec()),
            Self::Image { key, tcn, .. } => Ok(tcn.embed(&[&Self::entry(key, obs)?.data])?.remove(0)),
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

/// The state of an episode in progress: the stack of latents.
pub(crate) struct Stacked {
    latents: Vec<Vec<f32>>,
}

impl Stacked {
    pub(crate) fn start(first: Vec<f32>, k: usize) -> Self {
        Self { latents: vec![first; k] }
    }
    pub(crate) fn push(&mut self, z: Vec<f32>) {
        self.latents.remove(0);
        self.latents.push(z);
    }
    pub(crate) fn state(&self) -> Vec<f32> {
        self.latents.concat()
    }
}

/// Size of one latent (or of the vector) for an observation space.
pub(crate) fn probe_latent(encoder: &Encoder, space: &Space) -> Result<usize, TrainError> {
    match encoder {
        Encoder::Image { tcn, .. } => Ok(tcn.config().latent),
        Encoder::Vector { key } => {
            let s = match key {
                Some(k) => {
                    space.get(k).ok_or_else(|| TrainError::Config(format!("the observation has no entry {k:?}")))?
                }
                None => space,
            };
            let shape = s.box_shape().ok_or_else(|| TrainError::Config("a vector observation must be a box".into()))?;
            Ok(shape.iter().product())
        }
    }
}
