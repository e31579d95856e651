//! The fast planning path: the objectives of [`super::objective`] (Eqs. 11–12) with a
//! hand-written forward pass and a hand-written reverse pass, batch 1, on the CPU.
//!
//! candle stays the training path and the reference ([`Problem`]). Planning evaluates the same
//! small MLPs hundreds of times per step, where candle's per-op overhead and its weight
//! gradients (planning needs none) dominate. A [`FastProblem`] copies the weights of π, the
//! critic, r̂ and Ψ into plain row-major buffers once per planning call (the weights change
//! between episodes; [`FastProblem::load`] refreshes them in place) and then evaluates the
//! objective and its gradient with respect to the decision actions without allocating.
//!
//! - Every layer is `y = W x + b`, ReLU between layers, linear last layer (as [`Mlp`]). Hidden
//!   layers store W transposed (input-major: row `i` holds the weights leaving input `i`), so
//!   the forward pass reads only the rows of inputs the ReLU left nonzero, and the reverse pass
//!   forms only the input gradients the ReLU lets through, one contiguous dot product each
//!   (roughly half the rows either way). The last layer (few outputs) keeps candle's
//!   output-major layout: one dot product per output forward, one row update per output back.
//! - The forward pass keeps every layer's pre-activations (the tape); the reverse pass reads the
//!   ReLU masks from them (`x ≥ 0` passes gradient, as candle's ReLU). No weight gradients.
//! - The critic and r̂ terms of all time steps are independent once the states are unrolled, so
//!   each network runs once on a batch of rows; only Ψ is sequential.
//! - With a V critic `Q(z_j, a_j) := V(Ψ(z_j, a_j)) = V(z_{j+1})`: the unrolled state is reused
//!   rather than evaluating Ψ twice (the reference does; it is the same function).
//!
//! Vectorisation: the row updates `y += v·w` are plain slice loops the compiler vectorises,
//! with the partial sums of one block of outputs held in registers. The dot products use
//! [`pulp`]'s safe SIMD vectors: LLVM does not reassociate a float sum, and its vectorisation of
//! hand-split partial sums proved unreliable (two lanes wide, or shuffles across rows). One
//! [`pulp::Arch::dispatch`] per call compiles the whole pass for the CPU at hand (AVX2 + FMA
//! where present, portable code elsewhere), with no `unsafe` here and no `-C target-cpu`.
//!
//! The core is generic over [`Real`]: `f32` for planning, `f64` for finite-difference checks.

use candle_core::Result;
use pulp::{Arch, Simd, WithSimd};

mod head;
mod kernels;
mod net;

use kernels::axpy;
pub use kernels::Real;
use net::*;

use super::objective::{Objective, Problem};
use crate::ddpg::CriticKind;

// ---------------------------------------------------------------------------------------------
// The planning problem.

/// One term of the objective scored by the critic or r̂: its time step `j` and weight.
#[derive(Debug, Clone, Copy)]
struct Term<T> {
    j: usize,
    weight: T,
}

/// A [`Problem`] compiled for fast evaluation: the same objective and the same numbers (within
/// f32 rounding), no allocation per evaluation. Build one per planning call with
/// [`FastProblem::new`], or refresh one with [`FastProblem::load`], which reuses every buffer
/// while the sizes stay the same.
pub struct FastProblem<T: Real = f32> {
    arch: Arch,
    critic_kind: CriticKind,
    horizon: usize,
    action: usize,
    state: usize,
    latent: usize,
    actor: Net<T>,
    critic: Net<T>,
    /// Loaded for f_r+Q only.
    reward: Net<T>,
    psi: Net<T>,
    /// Ψ̄'s residual and sphere projection.
    head: head::Head<T>,
    /// Ψ steps unrolled: H, or H + 1 with a V critic (`Q(z_H, a_H) = V(Ψ(z_H, a_H))`).
    steps: usize,
    critic_terms: Vec<Term<T>>,
    reward_terms: Vec<Term<T>>,
    actor_tape: Tape<T>,
    psi_tape: Tape<T>,
    critic_tape: Tape<T>,
    reward_tape: Tape<T>,
    /// `z_0 … z_steps`, one state per row.
    states: Vec<T>,
    /// `∂f/∂z_j`, one row per state.
    g_states: Vec<T>,
}

impl<T: Real> FastProblem<T> {
    /// Copies the networks and the objective of `problem` (CPU tensors only).
    pub fn new(problem: &Problem) -> Result<Self> {
        let mut fast = Self {
            arch: Arch::new(),
            critic_kind: CriticKind::Q,
            horizon: 0,
            action: 0,
            state: 0,
            latent: 0,
            actor: Net::default(),
            critic: Net::default(),
            reward: Net::default(),
            psi: Net::default(),
            head: head::Head::default(),
            steps: 0,
            critic_terms: Vec::new(),
            reward_terms: Vec::new(),
            actor_tape: Tape::default(),
            psi_tape: Tape::default(),
            critic_tape: Tape::default(),
            reward_tape: Tape::default(),
            states: Vec::new(),
            g_states: Vec::new(),
        };
        fast.load(problem)?;
        Ok(fast)
    }

    /// Replaces the networks and the objective with those of `problem` (new weights after
    /// training, or another horizon or objective); allocates only where a buffer must grow.
    pub fn load(&mut self, problem: &Problem) -> Result<()> {
        let ddpg = problem.ddpg;
        let cfg = problem.psi.config();
        (self.horizon, self.action, self.state, self.latent) =
            (problem.horizon(), problem.action_dim(), cfg.state(), cfg.latent);
        self.critic_kind = ddpg.config().critic;
        self.actor.load(ddpg.actor.mlp())?;
        self.critic.load(ddpg.critic.mlp())?;
        let stats = ddpg.state_stats()?;
        if let Some((mean, std)) = &stats {
            self.actor.layers[0].fold_input(mean, std);
            self.critic.layers[0].fold_input(mean, std);
        }
        self.psi.load(problem.psi.mlp())?;
        let (s, m) = (self.state, self.action);
        let critic_in = if self.critic_kind == CriticKind::Q { s + m } else { s };
        let sizes = [
            (self.psi.inputs(), s + m, "Ψ's input"),
            (self.psi.outputs(), self.latent, "Ψ's output"),
            (self.actor.inputs(), s, "π's input"),
            (self.actor.outputs(), m, "π's output"),
            (self.critic.inputs(), critic_in, "the critic's input"),
            (self.critic.outputs(), 1, "the critic's output"),
        ];
        if let Some((got, want, what)) = sizes.into_iter().find(|(got, want, _)| got != want) {
            candle_core::bail!("{what} has {got} values, the problem needs {want}");
        }

        // Which network scores which time step (Eqs. 11–12).
        let h = self.horizon;
        let w = |j: usize| T::from_f64(problem.weights[j]);
        self.critic_terms.clear();
        self.reward_terms.clear();
        match problem.objective {
            // f_Q, Eq. 11: Σ_{j=0..H} w_j Q(z_j, a_j).
            Objective::Q => self.critic_terms.extend((0..=h).map(|j| Term { j, weight: w(j) })),
            // f_r+Q, Eq. 12: Σ_{j=1..H−1} w_j r̂(z_j) + w_H Q(z_H, a_H).
            Objective::Rq => {
                self.reward_terms.extend((1..h).map(|j| Term { j, weight: w(j) }));
                self.critic_terms.push(Term { j: h, weight: w(h) });
                self.reward.load(ddpg.reward.mlp())?;
                if let Some((mean, std)) = &stats {
                    self.reward.layers[0].fold_input(mean, std);
                }
                if (self.reward.inputs(), self.reward.outputs()) != (s, 1) {
                    candle_core::bail!("r̂ must map a state to one value");
                }
                self.reward.fit(&mut self.reward_tape, self.reward_terms.len());
            }
            // final-Q: Q(z_H, a_H).
            Objective::Final => self.critic_terms.push(Term { j: h, weight: T::ONE }),
        }
        self.steps = match self.critic_kind {
            CriticKind::Q => h,
            CriticKind::V => h + 1,
        };
        self.actor.fit(&mut self.actor_tape, 1);
        self.psi.fit(&mut self.psi_tape, self.steps.max(1));
        self.head.load(cfg, self.steps.max(1));
        self.critic.fit(&mut self.critic_tape, self.critic_terms.len());
        self.states.resize((self.steps + 1) * s, T::ZERO);
        self.g_states.resize((self.steps + 1) * s, T::ZERO);
        Ok(())
    }

    /// The horizon H.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The action size m.
    pub fn action_dim(&self) -> usize {
        self.action
    }

    /// The state size (stack × latent).
    pub fn state_dim(&self) -> usize {
        self.state
    }

    /// The number of decision variables, `(H + 1) × m`.
    pub fn plan_len(&self) -> usize {
        (self.horizon + 1) * self.action
    }

    /// Algorithm 1's initial plan, as [`Problem::initial_plan`]: `a_0 = π(z_0)`, then
    /// `z_k = Ψ(z_{k−1}, a_{k−1})`, `a_k = π(z_k)`; `(H+1) × m` values, row by row.
    ///
    /// # Panics
    /// If `z0` is not one state.
    pub fn initial_plan(&mut self, z0: &[T]) -> Vec<T> {
        let mut plan = vec![T::ZERO; self.plan_len()];
        self.initial_plan_into(z0, &mut plan);
        plan
    }

    /// [`FastProblem::initial_plan`] into a caller's buffer of [`FastProblem::plan_len`] values.
    ///
    /// # Panics
    /// If `z0` is not one state or `plan` has the wrong length.
    pub fn initial_plan_into(&mut self, z0: &[T], plan: &mut [T]) {
        self.check(z0, plan);
        self.arch.dispatch(InitialPlan { problem: self, z0, plan });
    }

    /// The objective at `plan` (`(H+1) × m` normalised actions, row by row) from state `z0`.
    ///
    /// # Panics
    /// If `z0` is not one state or `plan` has the wrong length.
    pub fn value_of(&mut self, z0: &[T], plan: &[T]) -> f64 {
        self.check(z0, plan);
        self.arch.dispatch(Evaluate { problem: self, z0, plan, grad: None })
    }

    /// The objective at `plan` and, in `grad_out` ([`FastProblem::plan_len`] values), its
    /// gradient with respect to every decision action; as [`Problem::value_and_grad`].
    ///
    /// # Panics
    /// If `z0` is not one state, or `plan` or `grad_out` has the wrong length.
    pub fn value_and_grad(&mut self, z0: &[T], plan: &[T], grad_out: &mut [T]) -> f64 {
        self.check(z0, plan);
        assert_eq!(grad_out.len(), self.plan_len(), "the gradient holds one value per decision variable");
        self.arch.dispatch(Evaluate { problem: self, z0, plan, grad: Some(grad_out) })
    }

    fn check(&self, z0: &[T], plan: &[T]) {
        assert_eq!(z0.len(), self.state, "z0 is one state");
        assert_eq!(plan.len(), self.plan_len(), "a plan holds (H + 1) × m actions");
    }

    /// `z_{j+1} = Ψ(z_j, a_j)` (Eq. 4) into `states`, keeping Ψ's tape in row `j`.
    #[inline(always)]
    fn psi_step<S: Simd>(&mut self, simd: S, j: usize, plan: &[T]) {
        let (s, m) = (self.state, self.action);
        let input = &mut self.psi_tape.input[j * (s + m)..(j + 1) * (s + m)];
        input[..s].copy_from_slice(&self.states[j * s..(j + 1) * s]);
        input[s..].copy_from_slice(&plan[j * m..(j + 1) * m]);
        self.psi.forward(simd, &mut self.psi_tape, &(j..j + 1));
        let newest = self.head.forward(j, &self.states[j * s..(j + 1) * s], self.psi.output(&self.psi_tape, j));
        let (done, next) = self.states.split_at_mut((j + 1) * s);
        crate::dynamics::stack::rotate_into(&done[j * s..], newest, &mut next[..s]);
    }

    /// Algorithm 1's initialisation: `a_k = tanh(π(z_k))`, `z_{k+1} = Ψ(z_k, a_k)`.
    #[inline(always)]
    fn fill_initial_plan<S: Simd>(&mut self, simd: S, z0: &[T], plan: &mut [T]) {
        let (s, m) = (self.state, self.action);
        self.states[..s].copy_from_slice(z0);
        for k in 0..=self.horizon {
            self.actor_tape.input.copy_from_slice(&self.states[k * s..(k + 1) * s]);
            self.actor.forward(simd, &mut self.actor_tape, &(0..1));
            for (a, &u) in plan[k * m..(k + 1) * m].iter_mut().zip(self.actor.output(&self.actor_tape, 0)) {
                *a = u.tanh();
            }
            if k < self.horizon {
                self.psi_step(simd, k, plan);
            }
        }
    }

    /// The forward pass: unroll Ψ, then score every term, one batch per network.
    #[inline(always)]
    fn forward<S: Simd>(&mut self, simd: S, z0: &[T], plan: &[T]) -> f64 {
        let (s, m) = (self.state, self.action);
        self.states[..s].copy_from_slice(z0);
        for j in 0..self.steps {
            self.psi_step(simd, j, plan);
        }
        // Critic rows: Q(z_j, a_j) reads [z_j, a_j]; a V critic reads z_{j+1} = Ψ(z_j, a_j).
        let width = self.critic.inputs();
        for (t, row) in self.critic_terms.iter().zip(self.critic_tape.input.chunks_exact_mut(width)) {
            match self.critic_kind {
                CriticKind::Q => {
                    row[..s].copy_from_slice(&self.states[t.j * s..(t.j + 1) * s]);
                    row[s..].copy_from_slice(&plan[t.j * m..(t.j + 1) * m]);
                }
                CriticKind::V => row.copy_from_slice(&self.states[(t.j + 1) * s..(t.j + 2) * s]),
            }
        }
        self.critic.forward(simd, &mut self.critic_tape, &(0..self.critic_terms.len()));
        // r̂ rows (f_r+Q): r̂(z_j).
        if !self.reward_terms.is_empty() {
            for (t, row) in self.reward_terms.iter().zip(self.reward_tape.input.chunks_exact_mut(s)) {
                row.copy_from_slice(&self.states[t.j * s..(t.j + 1) * s]);
            }
            self.reward.forward(simd, &mut self.reward_tape, &(0..self.reward_terms.len()));
        }
        // Eqs. 11–12: the weighted sum of the terms.
        let critic = self.critic_terms.iter().enumerate().map(|(k, t)| (t, self.critic.output(&self.critic_tape, k)));
        let reward = self.reward_terms.iter().enumerate().map(|(k, t)| (t, self.reward.output(&self.reward_tape, k)));
        critic.chain(reward).map(|(t, out)| (t.weight * out[0]).to_f64()).sum()
    }

    /// The reverse pass after [`FastProblem::forward`]: each term's gradient flows into the
    /// state and action it read, then back through the unrolled Ψ, last step first.
    #[inline(always)]
    fn backward<S: Simd>(&mut self, simd: S, grad: &mut [T]) {
        let (s, m, latent) = (self.state, self.action, self.latent);
        grad.fill(T::ZERO);
        self.g_states.fill(T::ZERO);
        // Critic terms: ∂f/∂Q_j = w_j, into z_j and a_j (Q critic) or z_{j+1} (V critic).
        for (k, t) in self.critic_terms.iter().enumerate() {
            self.critic.g_output(&mut self.critic_tape, k)[0] = t.weight;
        }
        self.critic.backward(simd, &mut self.critic_tape, &(0..self.critic_terms.len()));
        let width = self.critic.inputs();
        for (t, g) in self.critic_terms.iter().zip(self.critic_tape.g_input.chunks_exact(width)) {
            match self.critic_kind {
                CriticKind::Q => {
                    axpy(&mut self.g_states[t.j * s..(t.j + 1) * s], T::ONE, &g[..s]);
                    axpy(&mut grad[t.j * m..(t.j + 1) * m], T::ONE, &g[s..]);
                }
                CriticKind::V => axpy(&mut self.g_states[(t.j + 1) * s..(t.j + 2) * s], T::ONE, g),
            }
        }
        // r̂ terms: ∂f/∂r̂_j = w_j, into z_j.
        if !self.reward_terms.is_empty() {
            for (k, t) in self.reward_terms.iter().enumerate() {
                self.reward.g_output(&mut self.reward_tape, k)[0] = t.weight;
            }
            self.reward.backward(simd, &mut self.reward_tape, &(0..self.reward_terms.len()));
            for (t, g) in self.reward_terms.iter().zip(self.reward_tape.g_input.chunks_exact(s)) {
                axpy(&mut self.g_states[t.j * s..(t.j + 1) * s], T::ONE, g);
            }
        }
        // Through Ψ, last step first: z_{j+1} = [z_j[latent..], Ψ̄(z_j, a_j)] (Eq. 4).
        for j in (0..self.steps).rev() {
            let (g_done, g_later) = self.g_states.split_at_mut((j + 1) * s);
            let (g_z, g_next) = (&mut g_done[j * s..], &g_later[..s]);
            // The latents the rotation keeps pass straight back; the newest came from Ψ̄.
            axpy(&mut g_z[latent..], T::ONE, &g_next[..s - latent]);
            self.head.backward(
                j,
                &g_next[s - latent..],
                self.psi.g_output(&mut self.psi_tape, j),
                &mut g_z[s - latent..],
            );
            self.psi.backward(simd, &mut self.psi_tape, &(j..j + 1));
            let g_in = &self.psi_tape.g_input[j * (s + m)..(j + 1) * (s + m)];
            axpy(g_z, T::ONE, &g_in[..s]);
            axpy(&mut grad[j * m..(j + 1) * m], T::ONE, &g_in[s..]);
        }
    }
}

/// One evaluation (the value, and the gradient when asked), run inside [`Arch::dispatch`] so
/// that it is compiled for the CPU's SIMD.
struct Evaluate<'p, 'a, T: Real> {
    problem: &'p mut FastProblem<T>,
    z0: &'a [T],
    plan: &'a [T],
    grad: Option<&'a mut [T]>,
}

impl<T: Real> WithSimd for Evaluate<'_, '_, T> {
    type Output = f64;

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> f64 {
        let value = self.problem.forward(simd, self.z0, self.plan);
        if let Some(grad) = self.grad {
            self.problem.backward(simd, grad);
        }
        value
    }
}

/// Algorithm 1's initial plan, run inside [`Arch::dispatch`].
struct InitialPlan<'p, 'a, T: Real> {
    problem: &'p mut FastProblem<T>,
    z0: &'a [T],
    plan: &'a mut [T],
}

impl<T: Real> WithSimd for InitialPlan<'_, '_, T> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        self.problem.fill_initial_plan(simd, self.z0, self.plan);
    }
}
