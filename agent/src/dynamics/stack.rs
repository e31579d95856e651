//! States as stacks of latents (Eq. 4): a state holds the newest `k` latents, oldest first,
//! `[z^{t−k+1}, …, z^t]`, and a step rotates the newest in. At a reset the first latent fills the
//! stack (`[z0, z0, z0]`, then `[z0, z0, z1]`, …). The trainer, pretraining's demonstrations and
//! the fast planner all stack through here; [`super::rotate`] is the same rotation on a batch of
//! tensors.

/// Eq. 4's rotation `[z^{t−k+1}, …, z^t] ↦ [z^{t−k+2}, …, z^t, newest]` into `next` (stack 1: `newest`).
#[inline(always)]
pub fn rotate_into<T: Copy>(z: &[T], newest: &[T], next: &mut [T]) {
    let kept = z.len() - newest.len();
    next[..kept].copy_from_slice(&z[newest.len()..]);
    next[kept..].copy_from_slice(newest);
}

/// The state of an episode in progress.
#[derive(Debug, Clone, PartialEq)]
pub struct Stack {
    state: Vec<f32>,
    latent: usize,
}

impl Stack {
    /// The state after a reset whose latent is `first`: `k` copies of it.
    pub fn start(first: &[f32], k: usize) -> Self {
        Self { state: first.repeat(k.max(1)), latent: first.len() }
    }

    /// Rotates the newest latent in.
    pub fn push(&mut self, newest: &[f32]) {
        assert_eq!(newest.len(), self.latent, "a latent of another size");
        let old = std::mem::take(&mut self.state);
        self.state = vec![0.0; old.len()];
        rotate_into(&old, newest, &mut self.state);
    }

    /// The state: the stacked latents, oldest first.
    pub fn state(&self) -> &[f32] {
        &self.state
    }
}

/// The states of an episode whose per-step latents are `latents`, stacking `k`.
pub fn stack_latents(latents: &[Vec<f32>], k: usize) -> Vec<Vec<f32>> {
    let Some(first) = latents.first() else { return Vec::new() };
    let mut stack = Stack::start(first, k);
    let mut out = vec![stack.state().to_vec()];
    for z in &latents[1..] {
        stack.push(z);
        out.push(stack.state().to_vec());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stack_starts_full_of_the_first_latent_and_rotates_the_newest_in() {
        let mut s = Stack::start(&[1.0, 1.5], 3);
        assert_eq!(s.state(), [1.0, 1.5, 1.0, 1.5, 1.0, 1.5]);
        s.push(&[2.0, 2.5]);
        assert_eq!(s.state(), [1.0, 1.5, 1.0, 1.5, 2.0, 2.5]);
        s.push(&[3.0, 3.5]);
        s.push(&[4.0, 4.5]);
        assert_eq!(s.state(), [2.0, 2.5, 3.0, 3.5, 4.0, 4.5]);
        let mut one = Stack::start(&[7.0], 1);
        one.push(&[8.0]);
        assert_eq!(one.state(), [8.0]);
    }

    #[test]
    fn the_tensor_rotation_of_a_batch_is_the_same_rule() {
        use candle_core::{Device, Tensor};
        let cfg = super::super::DynamicsConfig::paper(2, 3, 1);
        let z = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, -1.0, -2.0, -3.0, -4.0, -5.0, -6.0];
        let newest = [7.0f32, 8.0, -7.0, -8.0];
        let zt = Tensor::from_slice(&z, (2, 6), &Device::Cpu).unwrap();
        let nt = Tensor::from_slice(&newest, (2, 2), &Device::Cpu).unwrap();
        let got: Vec<f32> = super::super::rotate(&zt, &nt, &cfg).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let mut want = vec![0.0; 12];
        for b in 0..2 {
            rotate_into(&z[b * 6..(b + 1) * 6], &newest[b * 2..(b + 1) * 2], &mut want[b * 6..(b + 1) * 6]);
        }
        assert_eq!(got, want);
    }

    #[test]
    fn an_episodes_states_are_the_running_stack() {
        let states = stack_latents(&[vec![1.0], vec![2.0], vec![3.0]], 2);
        assert_eq!(states, vec![vec![1.0, 1.0], vec![1.0, 2.0], vec![2.0, 3.0]]);
        assert!(stack_latents(&[], 2).is_empty());
    }
}
