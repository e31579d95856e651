//! The replay buffer: a ring of transitions `(z_t, a_t, r_t, z_{t+1}, terminated, truncated)`
//! with seedable uniform sampling, seeded with demonstrations (the paper puts 5 successful ones
//! in), saved and loaded without loss (safetensors, the sampler's state in the metadata;
//! `replay/store.rs`). A buffer may also keep each transition's joints (for the actor's
//! feasibility penalty, docs/LEARNER.md).

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::ddpg::{Batch, NStep};

mod store;
mod unroll;

/// One transition; `r` is the reward received on arriving in `z_next`.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// State.
    pub z: Vec<f32>,
    /// Action taken (normalised units).
    pub a: Vec<f32>,
    /// Reward.
    pub r: f32,
    /// Reached state.
    pub z_next: Vec<f32>,
    /// The episode ended in a terminal state.
    pub terminated: bool,
    /// The episode was cut short (time limit).
    pub truncated: bool,
}

/// Why a buffer could not be saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// File trouble.
    #[error("replay buffer file {path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// The file holds a buffer of other sizes.
    #[error("replay buffer {path} holds states of {found:?} (state, action), this run needs {want:?}")]
    Mismatch {
        /// The file.
        path: String,
        /// Its sizes.
        found: (usize, usize),
        /// Ours.
        want: (usize, usize),
    },
}

/// A fixed-capacity ring buffer of transitions.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    capacity: usize,
    state: usize,
    action: usize,
    z: Vec<f32>,
    a: Vec<f32>,
    r: Vec<f32>,
    z_next: Vec<f32>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    len: usize,
    head: usize,
    pushed: u64,
    rng: ChaCha8Rng,
    truncation_terminal: bool,
    n_step: Option<(usize, f64)>,
    /// Joints per transition (0: none kept) and their rows, NaN where they are unknown.
    joints: usize,
    q: Vec<f32>,
}

impl Replay {
    /// An empty buffer for `state`- and `action`-sized vectors.
    pub fn new(capacity: usize, state: usize, action: usize, seed: u64) -> Self {
        assert!(capacity > 0, "a replay buffer needs room for one transition");
        Self {
            capacity,
            state,
            action,
            z: vec![0.0; capacity * state],
            a: vec![0.0; capacity * action],
            r: vec![0.0; capacity],
            z_next: vec![0.0; capacity * state],
            terminated: vec![0; capacity],
            truncated: vec![0; capacity],
            len: 0,
            head: 0,
            pushed: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            truncation_terminal: false,
            n_step: None,
            joints: 0,
            q: Vec::new(),
        }
    }

    /// Keeps `n` joints beside every transition from now on ([`Replay::push_with_joints`]); the
    /// transitions held so far, and any pushed without joints, have none. A buffer that already
    /// keeps `n` joints is left as it is.
    pub fn track_joints(&mut self, n: usize) {
        if self.joints != n {
            self.joints = n;
            self.q = vec![f32::NAN; self.capacity * n];
        }
    }

    /// Joints kept per transition (0: none).
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// The joints at slots `idx` ([`Replay::draw_batch`]'s), `None` where they are unknown.
    pub fn joints_at(&self, idx: &[usize]) -> Vec<Option<Vec<f64>>> {
        let n = self.joints;
        idx.iter()
            .map(|&i| {
                let row = &self.q[i * n..(i + 1) * n];
                (n > 0 && row.iter().all(|v| v.is_finite())).then(|| row.iter().map(|&v| v as f64).collect())
            })
            .collect()
    }

    /// Whether sampled batches count a truncated transition (the env's time limit) as terminal,
    /// as the critic's `--time-limit-terminal` asks. A setting of the run, not of the stored
    /// buffer: off after [`Replay::new`] and [`Replay::load`].
    pub fn set_truncation_terminal(&mut self, on: bool) {
        self.truncation_terminal = on;
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Transitions ever pushed (also those overwritten since).
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Adds a transition, overwriting the oldest when full.
    pub fn push(&mut self, t: &Transition) {
        self.push_with_joints(t, None);
    }

    /// [`Replay::push`], with the joints where the transition started when the buffer keeps
    /// them ([`Replay::track_joints`]); without, or when it keeps none, they are unknown.
    pub fn push_with_joints(&mut self, t: &Transition, q: Option<&[f64]>) {
        assert_eq!((t.z.len(), t.a.len(), t.z_next.len()), (self.state, self.action, self.state), "transition sizes");
        let i = self.head;
        self.z[i * self.state..(i + 1) * self.state].copy_from_slice(&t.z);
        self.a[i * self.action..(i + 1) * self.action].copy_from_slice(&t.a);
        self.z_next[i * self.state..(i + 1) * self.state].copy_from_slice(&t.z_next);
        self.r[i] = t.r;
        self.terminated[i] = t.terminated as u8;
        self.truncated[i] = t.truncated as u8;
        if self.joints > 0 {
            let n = self.joints;
            let row = &mut self.q[i * n..(i + 1) * n];
            match q {
                Some(q) => {
                    assert_eq!(q.len(), n, "the buffer keeps {n} joints");
                    row.iter_mut().zip(q).for_each(|(r, &v)| *r = v as f32);
                }
                None => row.fill(f32::NAN),
            }
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.pushed += 1;
    }

    /// Marks the newest transition as the end of a cut-off episode (a restarted env server took
    /// the rest), as if it had been pushed truncated.
    pub fn mark_last_truncated(&mut self) {
        if self.len > 0 {
            let j = (self.head + self.capacity - 1) % self.capacity;
            self.truncated[j] = 1;
        }
    }

    /// Adds an episode given as its `T + 1` states, `T` actions and rewards, and how it ended.
    pub fn push_episode(
        &mut self,
        states: &[Vec<f32>],
        actions: &[Vec<f32>],
        rewards: &[f32],
        terminated: bool,
        truncated: bool,
    ) {
        assert_eq!(states.len(), actions.len() + 1, "an episode of T steps has T + 1 states");
        let n = actions.len();
        for k in 0..n {
            let last = k + 1 == n;
            self.push(&Transition {
                z: states[k].clone(),
                a: actions[k].clone(),
                r: rewards[k],
                z_next: states[k + 1].clone(),
                terminated: last && terminated,
                truncated: last && truncated,
            });
        }
    }

    /// The `i`-th held transition, oldest first.
    pub fn get(&self, i: usize) -> Transition {
        let j = self.slot(i);
        Transition {
            z: self.z[j * self.state..(j + 1) * self.state].to_vec(),
            a: self.a[j * self.action..(j + 1) * self.action].to_vec(),
            r: self.r[j],
            z_next: self.z_next[j * self.state..(j + 1) * self.state].to_vec(),
            terminated: self.terminated[j] != 0,
            truncated: self.truncated[j] != 0,
        }
    }

    /// Whether the `i`-th held transition, oldest first, ends its episode (terminated or
    /// truncated), without copying it.
    pub fn ends_episode(&self, i: usize) -> bool {
        let j = self.slot(i);
        self.terminated[j] != 0 || self.truncated[j] != 0
    }

    /// The ring slot of the `i`-th held transition, oldest first.
    fn slot(&self, i: usize) -> usize {
        assert!(i < self.len, "index {i} beyond {} transitions", self.len);
        (self.head + self.capacity - self.len + i) % self.capacity
    }

    /// `n` slot indices drawn uniformly with replacement.
    pub fn sample_indices(&mut self, n: usize) -> Vec<usize> {
        assert!(self.len > 0, "sampling an empty replay buffer");
        self.draw(n, self.len)
    }

    /// `n` indices in `0..count`, uniformly with replacement, from the buffer's random stream.
    fn draw(&mut self, n: usize, count: usize) -> Vec<usize> {
        (0..n).map(|_| self.rng.random_range(0..count)).collect()
    }

    /// A uniformly sampled batch as tensors.
    pub fn sample(&mut self, n: usize, device: &Device) -> candle_core::Result<Batch> {
        let idx = self.sample_indices(n);
        self.gather(&idx, device)
    }

    /// A batch drawn uniformly from the first `count` slots (the demonstrations a run was seeded
    /// with, while the ring has not wrapped), with the buffer's own random stream.
    pub fn sample_first(&mut self, n: usize, count: usize, device: &Device) -> candle_core::Result<Batch> {
        self.sample_with_first(n, n, count, device)
    }

    /// A batch of `n` with `k` of its rows drawn from the first `count` slots (the
    /// demonstrations, while the ring has not wrapped) and the rest from the whole buffer,
    /// demonstrations first; both uniformly with replacement, from the buffer's random stream.
    pub fn sample_with_first(
        &mut self,
        n: usize,
        k: usize,
        count: usize,
        device: &Device,
    ) -> candle_core::Result<Batch> {
        let idx = self.draw_batch(n, k, count);
        self.gather(&idx, device)
    }

    /// The slots [`Replay::sample_with_first`] would gather (the same draws from the same
    /// stream), for a caller that needs more from them than one batch ([`Replay::batch_at`],
    /// [`Replay::unroll_at`]). With `k` = 0, [`Replay::sample`]'s.
    pub fn draw_batch(&mut self, n: usize, k: usize, count: usize) -> Vec<usize> {
        assert!(
            k <= n && (k == 0 || count > 0 && count <= self.len),
            "{k} of {n} from {count} first slots of {}",
            self.len
        );
        assert!(self.len > 0, "sampling an empty replay buffer");
        let mut idx = self.draw(k, count);
        idx.extend(self.draw(n - k, self.len));
        idx
    }

    /// The batch at slots drawn by [`Replay::draw_batch`].
    pub fn batch_at(&self, idx: &[usize], device: &Device) -> candle_core::Result<Batch> {
        self.gather(idx, device)
    }

    /// Whether sampled batches carry n-step returns with discount γ ([`crate::ddpg::NStep`]);
    /// `n` ≤ 1 turns them off. Like [`Replay::set_truncation_terminal`], a setting of the run.
    pub fn set_n_step(&mut self, n: usize, gamma: f64) {
        self.n_step = (n > 1).then_some((n, gamma));
    }

    /// The n-step return from slot `i`: Σ_{k<m} γ^k r, γ^m and the slot of the m-th transition,
    /// walking forward through the ring until `n` transitions, the episode's end or the newest
    /// transition.
    fn walk(&self, i: usize, n: usize, gamma: f64) -> (f64, f64, usize) {
        let newest = (self.head + self.capacity - 1) % self.capacity;
        let (mut ret, mut discount, mut j) = (0.0, 1.0, i);
        for k in 0..n {
            if k > 0 {
                j = (j + 1) % self.capacity;
            }
            ret += discount * self.r[j] as f64;
            discount *= gamma;
            if self.terminated[j] != 0 || self.truncated[j] != 0 || j == newest || !self.continues(j) {
                break;
            }
        }
        (ret, discount, j)
    }

    /// Whether the transition after slot `j` starts where `j` ended: a recording that ends with
    /// neither flag must not run into the next episode.
    fn continues(&self, j: usize) -> bool {
        let k = (j + 1) % self.capacity;
        let w = self.state;
        self.z_next[j * w..(j + 1) * w] == self.z[k * w..(k + 1) * w]
    }

    /// 1 where the critic does not bootstrap past slot `i`.
    fn ends(&self, i: usize) -> u8 {
        self.terminated[i] | (self.truncated[i] & self.truncation_terminal as u8)
    }

    fn gather(&self, idx: &[usize], device: &Device) -> candle_core::Result<Batch> {
        let n = idx.len();
        let (s, m) = (self.state, self.action);
        let gather = |src: &[f32], w: usize| gather_rows(src, w, idx);
        Ok(Batch {
            z: Tensor::from_vec(gather(&self.z, s), (n, s), device)?,
            a: Tensor::from_vec(gather(&self.a, m), (n, m), device)?,
            r: Tensor::from_vec(gather(&self.r, 1), (n, 1), device)?,
            z_next: Tensor::from_vec(gather(&self.z_next, s), (n, s), device)?,
            terminated: Tensor::from_vec(idx.iter().map(|&i| self.ends(i) as f32).collect(), (n, 1), device)?,
            n_step: match self.n_step {
                None => None,
                Some((steps, gamma)) => {
                    let walks: Vec<(f64, f64, usize)> = idx.iter().map(|&i| self.walk(i, steps, gamma)).collect();
                    let col = |f: &dyn Fn(&(f64, f64, usize)) -> f32| {
                        Tensor::from_vec(walks.iter().map(f).collect(), (n, 1), device)
                    };
                    let last: Vec<usize> = walks.iter().map(|w| w.2).collect();
                    Some(NStep {
                        ret: col(&|w| w.0 as f32)?,
                        z_boot: Tensor::from_vec(gather_rows(&self.z_next, s, &last), (n, s), device)?,
                        discount: col(&|w| w.1 as f32)?,
                        terminated: col(&|w| self.ends(w.2) as f32)?,
                        r_last: col(&|w| self.r[w.2])?,
                    })
                }
            },
        })
    }
}

/// Rows `idx` of a row-major matrix of width `w`, in that order.
fn gather_rows(src: &[f32], w: usize, idx: &[usize]) -> Vec<f32> {
    idx.iter().flat_map(|&i| src[i * w..(i + 1) * w].iter().copied()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(k: usize) -> Transition {
        Transition {
            z: vec![k as f32, 0.5],
            a: vec![-(k as f32)],
            r: k as f32 * 0.1,
            z_next: vec![k as f32 + 1.0, 0.25],
            terminated: k % 3 == 0,
            truncated: k % 5 == 0,
        }
    }

    #[test]
    fn n_step_returns_stop_at_episode_ends_and_at_the_newest_transition_across_the_wrap() {
        // Rewards 1, 2, 4, … for k = 0..7; an episode terminates at k = 2, one is truncated at
        // k = 4, and one is still running at k = 6, the newest. A ring of 5 holds k = 2..6 in
        // slots 2, 3, 4, 0, 1.
        let mut r = Replay::new(5, 2, 1, 0);
        for k in 0..7 {
            let z_next = vec![k as f32 + 1.0, 0.5];
            r.push(&Transition { r: (1 << k) as f32, z_next, terminated: k == 2, truncated: k == 4, ..t(k) });
        }
        r.set_n_step(3, 0.5);
        let b = r.gather(&[2, 3, 4, 0, 1], &Device::Cpu).unwrap();
        let n = b.n_step.expect("n-step on");
        let col = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // k = 3: 8 + 0.5 · 16, two steps, bootstrapping from k = 4's z_next; k = 5: 32 + 0.5 · 64.
        assert_eq!(col(&n.ret), [4.0, 16.0, 16.0, 64.0, 64.0]);
        assert_eq!(col(&n.discount), [0.5, 0.25, 0.5, 0.25, 0.5]);
        assert_eq!(col(&n.terminated), [1.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(col(&n.r_last), [4.0, 16.0, 16.0, 64.0, 64.0], "the reward of k = 2, 4, 4, 6, 6");
        let boot: Vec<f32> = col(&n.z_boot).chunks(2).map(|z| z[0]).collect();
        assert_eq!(boot, [3.0, 5.0, 5.0, 7.0, 7.0], "z_next of k = 2, 4, 4, 6, 6");
        assert_eq!(col(&b.r), [4.0, 8.0, 16.0, 32.0, 64.0], "the one-step reward stays");
        r.set_truncation_terminal(true);
        let n = r.gather(&[3], &Device::Cpu).unwrap().n_step.unwrap();
        assert_eq!(col(&n.terminated), [1.0]);
        r.set_n_step(1, 0.5);
        assert!(r.gather(&[3], &Device::Cpu).unwrap().n_step.is_none());
        // An episode that ends with neither flag (a recording cut short) ends where the next
        // transition does not start from its last state: t(k)'s z_next is not t(k + 1)'s z.
        let mut cut = Replay::new(4, 2, 1, 0);
        (1..3).for_each(|k| cut.push(&Transition { terminated: false, truncated: false, ..t(k) }));
        cut.set_n_step(3, 0.5);
        let n = cut.gather(&[0], &Device::Cpu).unwrap().n_step.unwrap();
        assert_eq!((col(&n.ret), col(&n.discount)), (vec![0.1], vec![0.5]));
    }

    #[test]
    fn a_batch_with_first_slots_puts_k_of_them_first_and_draws_the_rest_from_all() {
        // 100 transitions, r = k; the first 4 stand for the demonstrations.
        let mut r = Replay::new(200, 2, 1, 3);
        (0..100).for_each(|k| r.push(&Transition { r: k as f32, ..t(k) }));
        let mut seen_late = false;
        for _ in 0..50 {
            let b = r.sample_with_first(8, 3, 4, &Device::Cpu).unwrap();
            let rs = b.r.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert!(rs[..3].iter().all(|&x| x < 4.0), "{rs:?}");
            seen_late |= rs[3..].iter().any(|&x| x >= 4.0);
        }
        assert!(seen_late, "the rest comes from the whole buffer");
        let all = r.sample_with_first(8, 0, 4, &Device::Cpu).unwrap();
        assert_eq!(all.r.dims(), [8, 1]);
    }

    #[test]
    fn truncations_end_the_bootstrap_only_when_asked() {
        // k = 0..10: terminated at 0, 3, 6, 9; truncated at 0, 5.
        let mut r = Replay::new(10, 2, 1, 0);
        (0..10).for_each(|k| r.push(&t(k)));
        let idx: Vec<usize> = (0..10).collect();
        let ends = |r: &Replay| {
            r.gather(&idx, &Device::Cpu).unwrap().terminated.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        };
        let bootstrapped = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        assert_eq!(ends(&r), bootstrapped);
        r.set_truncation_terminal(true);
        let mut cut = bootstrapped;
        cut[5] = 1.0;
        assert_eq!(ends(&r), cut);
    }

    #[test]
    fn the_ring_keeps_the_newest_transitions_in_order() {
        let mut r = Replay::new(4, 2, 1, 0);
        for k in 0..6 {
            r.push(&t(k));
        }
        assert_eq!((r.len(), r.pushed()), (4, 6));
        assert_eq!((0..4).map(|i| r.get(i)).collect::<Vec<_>>(), (2..6).map(t).collect::<Vec<_>>());
    }

    #[test]
    fn sampling_is_uniform_and_seeded() {
        let mut r = Replay::new(10, 2, 1, 7);
        (0..10).for_each(|k| r.push(&t(k)));
        let mut counts = [0usize; 10];
        for i in r.sample_indices(100_000) {
            counts[i] += 1;
        }
        assert!(counts.iter().all(|&c| (9_500..10_500).contains(&c)), "{counts:?}");
        let (mut a, mut b) = (r.clone(), r.clone());
        assert_eq!(a.sample_indices(50), b.sample_indices(50));
    }

    #[test]
    fn episodes_mark_only_their_last_transition() {
        let mut r = Replay::new(10, 1, 1, 0);
        let states: Vec<Vec<f32>> = (0..4).map(|k| vec![k as f32]).collect();
        r.push_episode(&states, &[vec![0.1], vec![0.2], vec![0.3]], &[0.0, 0.0, 1.0], true, false);
        let flags: Vec<(bool, bool)> = (0..3).map(|i| (r.get(i).terminated, r.get(i).truncated)).collect();
        assert_eq!(flags, vec![(false, false), (false, false), (true, false)]);
        assert_eq!(r.get(2).z_next, vec![3.0]);
        // A cut-off episode pushed step by step: only its newest transition, also across the ring's wrap.
        let mut ring = Replay::new(3, 1, 1, 0);
        (0..4).for_each(|k| {
            ring.push(&Transition {
                z: vec![k as f32],
                a: vec![0.0],
                r: 0.0,
                z_next: vec![0.0],
                terminated: false,
                truncated: false,
            })
        });
        ring.mark_last_truncated();
        assert_eq!(
            (0..3).map(|i| (ring.get(i).z[0], ring.get(i).truncated)).collect::<Vec<_>>(),
            [(1.0, false), (2.0, false), (3.0, true)]
        );
    }

    #[test]
    fn save_and_load_lose_nothing_including_the_sampler_state() {
        let mut r = Replay::new(5, 2, 1, 3);
        (0..7).for_each(|k| r.push(&t(k)));
        r.sample_indices(13);
        let path = std::env::temp_dir().join(format!("replay-{}.safetensors", std::process::id()));
        r.save(&path).unwrap();
        let mut back = Replay::load(&path, 2, 1).unwrap();
        assert_eq!(back, r);
        assert_eq!(back.sample_indices(20), r.sample_indices(20));
        let err = Replay::load(&path, 3, 1).unwrap_err().to_string();
        assert!(err.contains("this run needs (3, 1)"), "{err}");
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn joints_are_kept_across_the_wrap_and_a_save_and_unknown_ones_read_as_none() {
        let mut r = Replay::new(3, 2, 1, 3);
        r.push(&t(0)); // before the buffer keeps joints
        r.track_joints(2);
        assert_eq!(r.joints_at(&[0]), [None], "tracking starts with no joints known");
        r.push_with_joints(&t(1), Some(&[0.5, -1.25]));
        r.push(&t(2));
        r.push_with_joints(&t(3), Some(&[2.0, 3.0])); // overwrites slot 0
        let want = vec![Some(vec![2.0, 3.0]), Some(vec![0.5, -1.25]), None];
        assert_eq!(r.joints_at(&[0, 1, 2]), want);
        let path = std::env::temp_dir().join(format!("replay-q-{}.safetensors", std::process::id()));
        r.save(&path).unwrap();
        let back = Replay::load(&path, 2, 1).unwrap();
        assert_eq!((back.joints(), back.joints_at(&[0, 1, 2])), (2, want));
        assert_eq!((0..3).map(|i| back.get(i)).collect::<Vec<_>>(), (0..3).map(|i| r.get(i)).collect::<Vec<_>>());
        let mut plain = Replay::new(3, 2, 1, 3);
        plain.push(&t(1));
        plain.save(&path).unwrap();
        let back = Replay::load(&path, 2, 1).unwrap();
        assert_eq!((back.joints(), back.joints_at(&[0])), (0, vec![None]), "a buffer saved without joints keeps none");
        std::fs::remove_file(path).unwrap();
    }
}
