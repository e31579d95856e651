//! Noise baselines, in normalised action units: the executed action is
//! `clip(π(z) + noise, −1, 1)`.
//!
//! Ornstein-Uhlenbeck (Uhlenbeck & Ornstein 1930, as used by DDPG):
//! `x ← x + θ (μ − x) dt + σ √dt ε`, ε ~ N(0, I); the paper found σ 0.5, θ 0.15 best on cheetah.
//!
//! The paper gives no dt; [`OU_DT`] is 0.01, the value of OpenAI baselines, SB3, keras-rl and
//! garage, not rllab's 1. Restarted at 0 each episode, the process's std after n steps is
//! `σ √(dt Σ_{k<n} (1 − θ dt)^{2k})`: after a 20-step Baxter episode 0.22 at dt 0.01 and 0.95 at
//! dt 1, where most actions are clipped to the bounds. Measured on the Baxter twin from pixels
//! (`results/baxter/ou-dt/`, configs/ou-dt.toml: the Table I protocol, 2 seeds × 150 episodes,
//! a step leaving the workspace executed and the episode ended with −1), exits per run:
//!
//! | | dt 1 | dt 0.01 |
//! |---|---:|---:|
//! | noise around the untrained actor (no training; its own episodes never leave) | 149, 148 | 64, 63 |
//! | trained (anchored V critic, 50 iterations per episode) | 150, 150 | 148, 149 |
//! | successes per run, trained | 0, 0 | 1, 1 |
//!
//! The noise alone leaves the box in nearly every episode at dt 1 and in 42 % at dt 0.01, so
//! 0.01 is the default. Once trained, neither value keeps the hand inside: the actor itself
//! leaves within a few steps (its deterministic episodes end with −1, half its components at a
//! bound: `results/baxter/ou-dt/diagnose-seed0.txt`), and dt cannot change that. Runs stored
//! before the flag keep dt 1 ([`crate::train::RunConfig`]).

use std::time::Duration;

use rand::SeedableRng;

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::{policy, Explorer, Nets, Proposal, StepContext};

/// The default OU time step (module docs: why 0.01 and not rllab's 1).
pub const OU_DT: f64 = 0.01;

/// A noise process added to the actor's action.
pub trait Noise {
    /// The next noise vector.
    fn sample(&mut self) -> Vec<f32>;
    /// Starts a new episode.
    fn reset(&mut self);
    /// The process's state (RNG included), for checkpoints.
    fn state(&self) -> serde_json::Value;
    /// Restores a [`Noise::state`].
    fn restore(&mut self, state: &serde_json::Value) -> Result<(), String>;
    /// `clip(action + sample(), −1, 1)`.
    fn perturb(&mut self, action: &[f32]) -> Vec<f32> {
        self.sample().iter().zip(action).map(|(n, a)| (a + n).clamp(-1.0, 1.0)).collect()
    }
}

/// Temporally correlated noise.
#[derive(Debug, Clone)]
pub struct OrnsteinUhlenbeck {
    /// Mean reversion rate θ.
    pub theta: f64,
    /// Scale σ.
    pub sigma: f64,
    /// Time step dt.
    pub dt: f64,
    /// Mean μ.
    pub mu: f64,
    x: Vec<f64>,
    rng: ChaCha8Rng,
}

impl OrnsteinUhlenbeck {
    /// A process of `dim` dimensions starting at μ = 0.
    pub fn new(dim: usize, theta: f64, sigma: f64, dt: f64, seed: u64) -> Self {
        Self { theta, sigma, dt, mu: 0.0, x: vec![0.0; dim], rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    /// The paper's σ 0.5 and θ 0.15 with our dt, [`OU_DT`] (the paper gives none).
    pub fn paper(dim: usize, seed: u64) -> Self {
        Self::new(dim, 0.15, 0.5, OU_DT, seed)
    }
}

impl Noise for OrnsteinUhlenbeck {
    fn sample(&mut self) -> Vec<f32> {
        let (theta, sigma, dt, mu) = (self.theta, self.sigma, self.dt, self.mu);
        for x in &mut self.x {
            let eps: f64 = StandardNormal.sample(&mut self.rng);
            *x += theta * (mu - *x) * dt + sigma * dt.sqrt() * eps;
        }
        self.x.iter().map(|&v| v as f32).collect()
    }

    fn reset(&mut self) {
        self.x.iter_mut().for_each(|x| *x = self.mu);
    }

    fn state(&self) -> serde_json::Value {
        serde_json::json!({ "x": self.x, "rng": self.rng })
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<(), String> {
        let x: Vec<f64> = serde_json::from_value(state["x"].clone()).map_err(|e| format!("OU state: {e}"))?;
        if x.len() != self.x.len() {
            return Err(format!("OU state has {} dimensions, this process {}", x.len(), self.x.len()));
        }
        self.rng = serde_json::from_value(state["rng"].clone()).map_err(|e| format!("OU rng: {e}"))?;
        self.x = x;
        Ok(())
    }
}

/// Independent Gaussian noise N(0, σ²).
#[derive(Debug, Clone)]
pub struct Gaussian {
    /// Standard deviation σ.
    pub sigma: f64,
    dim: usize,
    rng: ChaCha8Rng,
}

impl Gaussian {
    /// `dim`-dimensional noise of scale σ.
    pub fn new(dim: usize, sigma: f64, seed: u64) -> Self {
        Self { sigma, dim, rng: ChaCha8Rng::seed_from_u64(seed) }
    }
}

impl Noise for Gaussian {
    fn sample(&mut self) -> Vec<f32> {
        (0..self.dim)
            .map(|_| {
                let eps: f64 = StandardNormal.sample(&mut self.rng);
                (self.sigma * eps) as f32
            })
            .collect()
    }

    fn reset(&mut self) {}

    fn state(&self) -> serde_json::Value {
        serde_json::json!({ "rng": self.rng })
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<(), String> {
        self.rng = serde_json::from_value(state["rng"].clone()).map_err(|e| format!("Gaussian rng: {e}"))?;
        Ok(())
    }
}

/// An explorer executing `clip(π(z) + noise, −1, 1)` with any [`Noise`].
pub struct NoiseExplorer<N: Noise> {
    name: String,
    noise: N,
}

impl<N: Noise> NoiseExplorer<N> {
    /// Wraps a noise process.
    pub fn new(name: &str, noise: N) -> Self {
        Self { name: name.into(), noise }
    }
}

impl<N: Noise> Explorer for NoiseExplorer<N> {
    fn name(&self) -> &str {
        &self.name
    }
    fn reset(&mut self) {
        self.noise.reset();
    }
    fn propose(&mut self, nets: Nets, ctx: &StepContext) -> candle_core::Result<Proposal> {
        let pi = policy(nets, ctx.z)?;
        Ok(Proposal {
            action: self.noise.perturb(&pi),
            policy: pi,
            gain: None,
            planning: Duration::ZERO,
            start_outside: None,
            start_shift: None,
        })
    }
    fn state(&self) -> serde_json::Value {
        self.noise.state()
    }
    fn restore(&mut self, state: &serde_json::Value) -> std::result::Result<(), String> {
        self.noise.restore(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ou_matches_its_recursion_and_its_stationary_variance() {
        // Stationary variance of the discretised process: σ² dt / (1 − (1 − θ dt)²); at dt 1 the
        // process relaxes in a few steps, so 200 000 samples pin it to a few per cent.
        let mut ou = OrnsteinUhlenbeck::new(1, 0.15, 0.5, 1.0, 3);
        let xs: Vec<f64> = (0..200_000).map(|_| ou.sample()[0] as f64).collect();
        let var = xs[1000..].iter().map(|x| x * x).sum::<f64>() / (xs.len() - 1000) as f64;
        let expected = 0.25 / (1.0 - 0.85f64.powi(2));
        assert!((var - expected).abs() / expected < 0.05, "variance {var} vs {expected}");
        // Lag-1 autocorrelation is 1 − θ dt.
        let cov = xs[1000..].windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (xs.len() - 1001) as f64;
        assert!((cov / var - 0.85).abs() < 0.02, "autocorrelation {}", cov / var);
        ou.reset();
        assert_eq!(ou.x, vec![0.0]);
    }

    /// Population std of the values.
    fn std(xs: &[f64]) -> f64 {
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt()
    }

    #[test]
    fn after_a_reset_the_first_sample_has_std_sigma_sqrt_dt() {
        // x_0 = μ = 0, so x_1 = σ √dt ε whatever came before the reset.
        for (sigma, dt) in [(0.5, 1.0), (0.5, 0.01), (0.2, 0.05)] {
            let first: Vec<f64> = (0..4000u64)
                .flat_map(|seed| {
                    let mut ou = OrnsteinUhlenbeck::new(2, 0.15, sigma, dt, seed);
                    (0..50).for_each(|_| drop(ou.sample()));
                    ou.reset();
                    ou.sample().into_iter().map(f64::from)
                })
                .collect();
            let want = sigma * dt.sqrt();
            assert!((std(&first) - want).abs() / want < 0.03, "σ {sigma} dt {dt}: {} vs {want}", std(&first));
        }
    }

    #[test]
    fn for_a_small_dt_the_stationary_std_is_sigma_over_sqrt_two_theta() {
        // Var_∞ = σ² dt / (1 − (1 − θ dt)²) → σ² / (2θ) as dt → 0; at dt 0.01 the two differ by
        // 0.08 %, far inside the tolerance. 6000 steps are 9 relaxation times 1/(θ dt) ≈ 667, so the
        // last sample of each process is (e^{-18} close to) a stationary draw, independent of the others.
        let (theta, sigma, dt) = (0.15, 0.5, 0.01);
        let last: Vec<f64> = (0..1000u64)
            .flat_map(|seed| {
                let mut ou = OrnsteinUhlenbeck::new(4, theta, sigma, dt, seed);
                (0..5999).for_each(|_| drop(ou.sample()));
                ou.sample().into_iter().map(f64::from)
            })
            .collect();
        let discrete = (sigma * sigma * dt / (1.0 - (1.0 - theta * dt).powi(2))).sqrt();
        let continuous = sigma / (2.0 * theta).sqrt();
        assert!((discrete - continuous).abs() / continuous < 1e-3);
        assert!((std(&last) - continuous).abs() / continuous < 0.04, "{} vs {continuous}", std(&last));
    }

    #[test]
    fn the_papers_process_has_std_0_22_after_an_episode_of_20_steps_and_dt_one_0_95() {
        // Var(x_n) = σ² dt Σ_{k<n} (1 − θ dt)^{2k}; by hand for n = 20, σ 0.5, θ 0.15:
        // dt 0.01: 0.0025 · (1 − 0.9985^40) / (1 − 0.9985²) = 0.0486, std 0.2205;
        // dt 1:    0.25 · (1 − 0.85^40) / (1 − 0.85²) = 0.8996, std 0.9485.
        assert_eq!(OrnsteinUhlenbeck::paper(1, 0).dt, 0.01);
        for (dt, want) in [(OU_DT, 0.2205), (1.0, 0.9485)] {
            let x20: Vec<f64> = (0..3000u64)
                .flat_map(|seed| {
                    let mut ou = OrnsteinUhlenbeck { dt, ..OrnsteinUhlenbeck::paper(2, seed) };
                    (0..19).for_each(|_| drop(ou.sample()));
                    ou.sample().into_iter().map(f64::from)
                })
                .collect();
            assert!((std(&x20) - want).abs() / want < 0.03, "dt {dt}: {} vs {want}", std(&x20));
        }
    }

    #[test]
    fn gaussian_has_its_sigma_and_perturbed_actions_stay_in_the_box() {
        let mut g = Gaussian::new(2, 0.3, 1);
        let xs: Vec<f32> = (0..50_000).flat_map(|_| g.sample()).collect();
        let sd = (xs.iter().map(|x| (x * x) as f64).sum::<f64>() / xs.len() as f64).sqrt();
        assert!((sd - 0.3).abs() < 0.01, "sd {sd}");
        let mut big = Gaussian::new(3, 5.0, 2);
        for _ in 0..1000 {
            assert!(big.perturb(&[0.9, -0.9, 0.0]).iter().all(|a| (-1.0..=1.0).contains(a)));
        }
    }
}
