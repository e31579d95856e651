//! The later steps of an unrolled Ψ loss ([`crate::dynamics::Dynamics::unrolled_loss`]): from
//! each sampled slot, the transitions that follow it in its episode.

use candle_core::{Device, Tensor};

use super::{gather_rows, Replay};
use crate::dynamics::{unroll_walk, UnrollStep};

impl Replay {
    /// Steps 1 to `steps − 1` after the starts at `idx` ([`Replay::draw_batch`]'s slots): each
    /// step's action, the newest `latent` values of the state it reached, and a mask that is 0
    /// once the walk has left the start's episode (after a terminated or truncated transition, a
    /// recording that stops, or the newest transition). A masked row repeats its last step.
    pub fn unroll_at(
        &self,
        idx: &[usize],
        steps: usize,
        latent: usize,
        device: &Device,
    ) -> candle_core::Result<Vec<UnrollStep>> {
        let (s, m) = (self.state, self.action);
        assert!(latent <= s, "a latent of {latent} in states of {s}");
        let newest = (self.head + self.capacity - 1) % self.capacity;
        let next = |j: usize| (!self.ends_at(j) && j != newest && self.continues(j)).then(|| (j + 1) % self.capacity);
        let gather = |slots: &[usize]| {
            let target: Vec<f32> =
                slots.iter().flat_map(|&j| self.z_next[(j + 1) * s - latent..(j + 1) * s].iter().copied()).collect();
            Ok((
                Tensor::from_vec(gather_rows(&self.a, m, slots), (slots.len(), m), device)?,
                Tensor::from_vec(target, (slots.len(), latent), device)?,
            ))
        };
        unroll_walk(idx, steps, next, gather, device)
    }

    /// Whether slot `j` ends its episode, terminated or truncated.
    fn ends_at(&self, j: usize) -> bool {
        self.terminated[j] != 0 || self.truncated[j] != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Transition;

    /// Step `k` of an episode whose states are `[k, 10 k]` and whose actions are `−k`; `last`
    /// ends it (terminated).
    fn step(k: usize, last: bool) -> Transition {
        let k = k as f32;
        Transition {
            z: vec![k, 10.0 * k],
            a: vec![-k],
            r: 0.0,
            z_next: vec![k + 1.0, 10.0 * (k + 1.0)],
            terminated: last,
            truncated: false,
        }
    }

    fn rows(t: &Tensor) -> Vec<Vec<f32>> {
        t.to_vec2().unwrap()
    }

    #[test]
    fn a_walk_follows_its_episode_and_masks_what_lies_past_its_end() {
        let mut r = Replay::new(16, 2, 1, 0);
        // Episode A: steps 0, 1, 2 (slots 0-2); episode B: steps 5, 6, 7 (slots 3-5), the newest.
        (0..3).for_each(|k| r.push(&step(k, k == 2)));
        (5..8).for_each(|k| r.push(&Transition { terminated: false, ..step(k, false) }));
        let later = r.unroll_at(&[0, 1, 2, 3, 5], 3, 1, &Device::Cpu).unwrap();
        assert_eq!(later.len(), 2);
        // Step 1: from slot 0 to slot 1 (action −1, reaching 20); slot 1 to 2; slot 2 ended A;
        // slot 3 to 4; slot 5 is the newest transition.
        assert_eq!(rows(&later[0].a), [[-1.0], [-2.0], [-2.0], [-6.0], [-7.0]]);
        assert_eq!(rows(&later[0].target), [[20.0], [30.0], [30.0], [70.0], [80.0]]);
        assert_eq!(rows(&later[0].mask), [[1.0], [1.0], [0.0], [1.0], [0.0]]);
        // Step 2: only the walks from slots 0 and 3 are still inside their episodes.
        assert_eq!(rows(&later[1].a), [[-2.0], [-2.0], [-2.0], [-7.0], [-7.0]]);
        assert_eq!(rows(&later[1].mask), [[1.0], [0.0], [0.0], [1.0], [0.0]]);
        assert!(r.unroll_at(&[0], 1, 1, &Device::Cpu).unwrap().is_empty());
    }

    #[test]
    fn a_walk_stops_where_a_recording_breaks_off_and_crosses_the_ring_seam() {
        let mut r = Replay::new(4, 2, 1, 0);
        // Six transitions in a ring of four: slots hold steps 4, 5 (slots 0, 1), 2, 3 (slots
        // 2, 3); the oldest, step 2, continues through step 3 across the seam into step 4.
        (0..6).for_each(|k| r.push(&step(k, false)));
        let later = r.unroll_at(&[2], 3, 2, &Device::Cpu).unwrap();
        assert_eq!(rows(&later[0].target), [[4.0, 40.0]]);
        assert_eq!(rows(&later[1].target), [[5.0, 50.0]]);
        assert_eq!(rows(&later[1].mask), [[1.0]]);
        // A transition whose successor does not start where it ended (a recording that stopped
        // with neither flag) is the end of its walk.
        let mut r = Replay::new(8, 2, 1, 0);
        r.push(&step(0, false));
        r.push(&step(4, false));
        let later = r.unroll_at(&[0], 2, 1, &Device::Cpu).unwrap();
        assert_eq!(rows(&later[0].mask), [[0.0]]);
    }
}
