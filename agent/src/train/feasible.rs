//! The actor's feasibility penalty (`--actor-feasibility`, [`crate::ddpg::Feasible`],
//! docs/LEARNER.md): at a batch of states from the buffer, π's action passed through the safety
//! filter at the joints the buffer kept with each state. A row without joints (a demonstration,
//! or a buffer from before the penalty) or whose π(z) is feasible gets no penalty.

use candle_core::{Device, Tensor};

use super::{TrainError, Trainer};
use crate::ddpg::Feasible;

impl Trainer {
    /// The penalty's targets for states `z` at buffer slots `idx`; `None` with the penalty off.
    pub(super) fn feasible_targets(&mut self, z: &Tensor, idx: &[usize]) -> Result<Option<Feasible>, TrainError> {
        let Some(filter) = self.feasibility.as_mut() else { return Ok(None) };
        let joints = self.replay.joints_at(idx);
        let pi = self.ddpg.act(z)?.to_vec2::<f32>()?;
        let m = self.scale.len();
        let (mut target, mut mask) = (Vec::with_capacity(idx.len() * m), Vec::with_capacity(idx.len()));
        for (a, q) in pi.iter().zip(&joints) {
            match q.as_deref().map(|q| filter.filter(q, &self.scale.to_env(a))) {
                Some(out) if out.intervened && !out.fell_back => {
                    target.extend(self.scale.normalise(&out.action));
                    mask.push(1.0f32);
                }
                _ => {
                    target.extend_from_slice(a);
                    mask.push(0.0);
                }
            }
        }
        Ok(Some(Feasible {
            target: Tensor::from_vec(target, (idx.len(), m), &Device::Cpu)?,
            mask: Tensor::from_vec(mask, (idx.len(), 1), &Device::Cpu)?,
        }))
    }
}
