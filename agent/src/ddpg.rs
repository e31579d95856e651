//! DDPG (paper Sec. III-C): the actor π, a Q or V critic with target networks, and a learned
//! reward head r̂ for the f_r+Q objective.
//!
//! - Actor π: state → 400 → 300 → action, ReLU hidden, tanh out, in normalised action units
//!   [−1, 1] (scaled to the env's bounds only at the wire). Loss −Q(z, π(z)) (Eq. 6), or with a
//!   V critic −V(Ψ(z, π(z))) (Eq. 10); only the actor's parameters move.
//! - Q critic (Eq. 7): `Q(z, a) ← r + γ (1 − terminated) Q′(z′, π′(z′))`. A terminal transition
//!   does not bootstrap; a time-limit truncation does. The paper writes the loss as a norm; for a
//!   scalar we take the mean squared Bellman error of DDPG (Lillicrap et al.), which it cites.
//! - V critic (Eq. 9, as docs/DESIGN.md §7.2 reads it): the reward is a function of the state, so V is
//!   trained on the state that was reached, with the reward received on arriving there:
//!   `V(z′) ← r + γ (1 − terminated) V′(Ψ(z′, π′(z′)))`. Where a Q is needed (planning),
//!   `Q(z, a) := V(Ψ(z, a))`.
//!   With `anchor_v` (not in the paper) the loss also fits V(Ψ(z, a)) to the same target, Ψ
//!   frozen: the bootstrap and the actor read V only at Ψ's predictions, where plain Eq. 9 never
//!   trains it, and on the Baxter twin that gap grew without bound (V of 50 … 2000 with rewards in
//!   [−1, 0.9], RESULTS.md). Anchoring makes V∘Ψ a Q trained on the taken actions, as DDPG's.
//! - Reward head r̂(z′) ≈ r, trained on the same transitions (state-only reward, as above).
//!
//! Options not in the paper, each off by default, each the field's usual answer to a failure
//! we measured on the Baxter twin (docs/LEARNER.md):
//! - `state_norm`: the networks see `(z − μ) / σ`, μ and σ fixed per state entry
//!   ([`Ddpg::set_state_norm`], from the demonstrations), as HER's normaliser (Andrychowicz et
//!   al. 2017) without its clipping, so that the transform stays affine and the fast planner can
//!   fold it into first layers; Ψ, the replay and the planner keep raw states.
//! - `twin_critic`: TD3's clipped double Q (Fujimoto et al. 2018): two critics, each trained on
//!   `r + γ (1 − terminated) min(Q′₁, Q′₂)`; the actor and the planner read the first.
//! - `target_clip`: the target is clipped to the range of possible returns.
//! - `success_absorbing`: a terminal transition with a positive reward (a success: the task
//!   ended because it was done) is read as entering an absorbing state that keeps paying that
//!   reward, `y = r / (1 − γ)`, instead of `y = r`. With a reward that pays while the task is
//!   partly done and ends the episode when it is done, as the insertion task's, a terminal
//!   success is otherwise worth less than hovering partly done; exits (r < 0) are unchanged.
//! - `exit_absorbing`: the same for a terminal transition with a negative reward (an exit),
//!   `y = r / (1 − γ)`, so that next to an absorbing success an exit keeps the weight the
//!   reward gives it (−1 against 0.9 per step, rather than −1 against 0.9 / (1 − γ)).
//! - `bc_weight`: behaviour cloning on demonstration transitions with the Q-filter of Nair et
//!   al. 2018, `λ · mean(1[Q(z, a_demo) > Q(z, π(z))] · ‖π(z) − a_demo‖²)`.
//! - `feasibility_weight`: the feasibility penalty `λ · mean(m · ‖π(z) − sg(a_safe)‖²)`, with
//!   `a_safe` the safety filter's nearest feasible action to π(z) and `m` 1 where the filter
//!   moved it ([`Feasible`], computed by the trainer). Where every executed action is made
//!   feasible, π never sees what an outward action leads to, and the critic's gradient keeps
//!   pointing it out of the box; this term pulls it back to the edge (docs/LEARNER.md).
//!
//! Output layers start in `U(−3e-3, 3e-3)` as in Lillicrap et al. Their L2 weight decay of the
//! critic (1e-2) is available (`critic_weight_decay`, as PyTorch's Adam `weight_decay`) but off by
//! default: with Adam the decay is normalised like the loss gradient, and where TD errors are small
//! (sparse or small rewards) it shrank every critic we tried to a constant within a few hundred
//! episodes — on the Baxter twin and on cheetah alike (RESULTS.md).

use candle_core::{Device, Module, Result, Tensor};

use crate::dynamics::Dynamics;
use crate::nn::{rng, Mlp, Params};
use crate::optim::{Adam, AdamConfig};

/// Which critic DDPG learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum CriticKind {
    /// Q(z, a), classical DDPG.
    Q,
    /// V(z) with the policy gradient through Ψ (Eqs. 9–10).
    V,
}

/// DDPG's sizes and hyperparameters (defaults: docs/DESIGN.md §8, from Lillicrap et al.).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DdpgConfig {
    /// State size (stacked latents, or a vector observation).
    pub state: usize,
    /// Action size.
    pub action: usize,
    /// Hidden sizes of the actor, and of the critic and reward head unless `critic_hidden` is
    /// given (paper: 400, 300).
    pub hidden: Vec<usize>,
    /// Hidden sizes of the critic and the reward head; `None`: `hidden`.
    #[serde(default)]
    pub critic_hidden: Option<Vec<usize>>,
    /// Q or V.
    pub critic: CriticKind,
    /// Discount γ.
    pub gamma: f64,
    /// Soft target update rate τ.
    pub tau: f64,
    /// Adam learning rate of the actor.
    pub actor_lr: f64,
    /// Adam learning rate of the critic.
    pub critic_lr: f64,
    /// Adam learning rate of the reward head.
    pub reward_lr: f64,
    /// L2 weight decay of the critic, on every critic parameter (Lillicrap et al. used 1e-2; off by
    /// default, see the module's docs).
    #[serde(default)]
    pub critic_weight_decay: f64,
    /// Bound of the output layers' initial weights.
    pub final_bound: f64,
    /// V critic: also fit V(Ψ(z, a)) to the target (see the module's docs).
    #[serde(default)]
    pub anchor_v: bool,
    /// Weight λ of a penalty on the actor's actions, λ · mean(π(z)²) in normalised units, added
    /// to its loss (not in the paper; OpenAI's DDPG + HER uses 1.0 on sparse-reward robot tasks,
    /// Andrychowicz et al. 2017): it keeps π off the tanh's saturated ends, where a critic
    /// without data there says the most and its gradient reaches π the least.
    #[serde(default)]
    pub action_l2: f64,
    /// Standardise the networks' state input with fixed statistics ([`Ddpg::set_state_norm`]).
    #[serde(default)]
    pub state_norm: bool,
    /// Two critics and the smaller target (TD3's clipped double Q).
    #[serde(default)]
    pub twin_critic: bool,
    /// Clip the critic's target to `[low, high]` (the range of possible returns).
    #[serde(default)]
    pub target_clip: Option<(f64, f64)>,
    /// Weight λ of the Q-filtered behaviour-cloning term on demonstration transitions.
    #[serde(default)]
    pub bc_weight: f64,
    /// Weight λ of the feasibility penalty ([`Feasible`]).
    #[serde(default)]
    pub feasibility_weight: f64,
    /// A terminal transition with r > 0 bootstraps from an absorbing state that keeps paying r
    /// (see the module's docs).
    #[serde(default)]
    pub success_absorbing: bool,
    /// A terminal transition with r < 0 bootstraps from an absorbing state that keeps paying r.
    #[serde(default)]
    pub exit_absorbing: bool,
    /// Layer normalisation of the critics' hidden layers ([`crate::nn::layer_norm`]).
    #[serde(default)]
    pub critic_layer_norm: bool,
}

/// The smallest standard deviation a state entry is divided by.
pub const NORM_MIN_STD: f32 = 1e-3;

impl DdpgConfig {
    /// The defaults of docs/DESIGN.md §8 for a state and action size.
    pub fn paper(state: usize, action: usize, critic: CriticKind) -> Self {
        Self {
            state,
            action,
            hidden: vec![400, 300],
            critic_hidden: None,
            critic,
            gamma: 0.99,
            tau: 0.001,
            actor_lr: 1e-4,
            critic_lr: 1e-3,
            reward_lr: 1e-3,
            critic_weight_decay: 0.0,
            final_bound: 3e-3,
            anchor_v: false,
            action_l2: 0.0,
            state_norm: false,
            twin_critic: false,
            target_clip: None,
            bc_weight: 0.0,
            feasibility_weight: 0.0,
            success_absorbing: false,
            exit_absorbing: false,
            critic_layer_norm: false,
        }
    }
}

/// A batch of transitions `(z, a, r, z′, terminated)` as tensors; `r` and `terminated` are `[B, 1]`.
#[derive(Debug, Clone)]
pub struct Batch {
    /// States.
    pub z: Tensor,
    /// Actions taken (normalised units).
    pub a: Tensor,
    /// Rewards received on arriving in `z_next`.
    pub r: Tensor,
    /// Reached states.
    pub z_next: Tensor,
    /// 1 where the episode terminated in `z_next` (no bootstrap), else 0 (truncations bootstrap).
    pub terminated: Tensor,
    /// With n-step returns, what the critic's target is made of instead of `r`, `z_next` and
    /// `terminated`; `None`: one step.
    pub n_step: Option<NStep>,
}

/// The n-step part of a batch: for transition t, the m ≤ n transitions t … t+m−1 of its episode
/// (m < n where the episode or the buffer ends first).
#[derive(Debug, Clone)]
pub struct NStep {
    /// Σ_{k<m} γ^k r_{t+k} `[B, 1]`.
    pub ret: Tensor,
    /// z_{t+m}, the state the target bootstraps from.
    pub z_boot: Tensor,
    /// γ^m `[B, 1]`.
    pub discount: Tensor,
    /// 1 where the episode terminated in z_{t+m} `[B, 1]`.
    pub terminated: Tensor,
    /// r_{t+m−1}, the reward on arriving in z_{t+m} `[B, 1]` (what an absorbing success repeats).
    pub r_last: Tensor,
}

/// A network with its own parameters.
pub struct Net {
    /// Its parameters.
    pub params: Params,
    mlp: Mlp,
}

impl Net {
    fn new(name: &str, sizes: &[usize], final_bound: f64, seed: u64, device: &Device) -> Result<Self> {
        let mut params = Params::new(device);
        let mlp = Mlp::new(&mut params, name, sizes, Some(final_bound), &mut rng(seed))?;
        Ok(Self { params, mlp })
    }

    fn with_layer_norm(self, on: bool) -> Self {
        Self { mlp: self.mlp.with_layer_norm(on), ..self }
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.mlp.forward(x)
    }

    fn forward_frozen(&self, x: &Tensor) -> Result<Tensor> {
        self.mlp.forward_frozen(x)
    }

    /// The layers (for exporting weights to other implementations).
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }
}

/// Demonstration transitions for the behaviour-cloning term: states and the actions taken.
#[derive(Debug, Clone)]
pub struct DemoBatch {
    /// States `[B, state]`.
    pub z: Tensor,
    /// The demonstrator's actions `[B, action]`, normalised units.
    pub a: Tensor,
}

/// The feasibility penalty's targets for a batch of states: the safety filter's action for π(z)
/// (held fixed) and 1 in the rows where it differs from π(z).
#[derive(Debug, Clone)]
pub struct Feasible {
    /// Feasible actions `[B, action]`, normalised units.
    pub target: Tensor,
    /// `[B, 1]`: 1 where π(z) was infeasible, else 0.
    pub mask: Tensor,
}

/// Actor, critic, their targets, the reward head and their optimisers.
pub struct Ddpg {
    cfg: DdpgConfig,
    /// μ (`mean`) and σ (`std`) of the state standardisation, `[1, state]` each; 0 and 1 until
    /// [`Ddpg::set_state_norm`]. Checkpointed with the networks when `state_norm` is on.
    pub state_norm: Params,
    /// The second critic and its target (`twin_critic`).
    pub critic2: Option<(Net, Net)>,
    /// π.
    pub actor: Net,
    /// π′.
    pub actor_target: Net,
    /// Q or V.
    pub critic: Net,
    /// Q′ or V′.
    pub critic_target: Net,
    /// r̂.
    pub reward: Net,
    opt_actor: Adam,
    opt_critic: Adam,
    opt_reward: Adam,
    opt_critic2: Option<Adam>,
}

fn adam(params: &Params, lr: f64, weight_decay: f64) -> Adam {
    Adam::new(params.vars(), AdamConfig { weight_decay, ..AdamConfig::lr(lr) })
}

impl Ddpg {
    /// Fresh networks (seeded); targets start equal to their online networks.
    pub fn new(cfg: DdpgConfig, seed: u64, device: &Device) -> Result<Self> {
        let h = &cfg.hidden;
        let actor_sizes: Vec<usize> = [cfg.state].iter().chain(h).chain(&[cfg.action]).copied().collect();
        let critic_in = match cfg.critic {
            CriticKind::Q => cfg.state + cfg.action,
            CriticKind::V => cfg.state,
        };
        let hc = cfg.critic_hidden.as_ref().unwrap_or(h);
        let critic_sizes: Vec<usize> = [critic_in].iter().chain(hc).chain(&[1]).copied().collect();
        let reward_sizes: Vec<usize> = [cfg.state].iter().chain(hc).chain(&[1]).copied().collect();
        let fb = cfg.final_bound;
        let actor = Net::new("actor", &actor_sizes, fb, seed, device)?;
        let actor_target = Net::new("actor", &actor_sizes, fb, seed, device)?;
        let ln = cfg.critic_layer_norm;
        let critic_net = |seed| {
            Ok::<_, candle_core::Error>(Net::new("critic", &critic_sizes, fb, seed, device)?.with_layer_norm(ln))
        };
        let critic = critic_net(seed + 1)?;
        let critic_target = critic_net(seed + 1)?;
        let reward = Net::new("reward", &reward_sizes, fb, seed + 2, device)?;
        let critic2 = match cfg.twin_critic {
            true => Some((critic_net(seed + 3)?, critic_net(seed + 3)?)),
            false => None,
        };
        let mut state_norm = Params::new(device);
        state_norm.insert("mean", Tensor::zeros((1, cfg.state), candle_core::DType::F32, device)?)?;
        state_norm.insert("std", Tensor::ones((1, cfg.state), candle_core::DType::F32, device)?)?;
        Ok(Self {
            opt_critic2: critic2.as_ref().map(|(c, _)| adam(&c.params, cfg.critic_lr, cfg.critic_weight_decay)),
            critic2,
            state_norm,
            opt_actor: adam(&actor.params, cfg.actor_lr, 0.0),
            opt_critic: adam(&critic.params, cfg.critic_lr, cfg.critic_weight_decay),
            opt_reward: adam(&reward.params, cfg.reward_lr, 0.0),
            cfg,
            actor,
            actor_target,
            critic,
            critic_target,
            reward,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DdpgConfig {
        &self.cfg
    }

    /// Sets the state standardisation's μ and σ (σ floored at [`NORM_MIN_STD`]); used only
    /// when the configuration's `state_norm` is on.
    pub fn set_state_norm(&self, mean: &[f32], std: &[f32]) -> Result<()> {
        let n = self.cfg.state;
        if mean.len() != n || std.len() != n {
            candle_core::bail!("state statistics of {} and {} entries for a state of {n}", mean.len(), std.len());
        }
        let std: Vec<f32> = std.iter().map(|s| s.max(NORM_MIN_STD)).collect();
        let dev = self.state_norm.device();
        self.norm("mean").set(&Tensor::from_slice(mean, (1, n), dev)?)?;
        self.norm("std").set(&Tensor::from_vec(std, (1, n), dev)?)
    }

    /// `mean` or `std` of the state standardisation (both declared in [`Ddpg::new`]).
    fn norm(&self, key: &str) -> &candle_core::Var {
        self.state_norm.get(key).expect("declared in Ddpg::new")
    }

    /// The networks' view of a state: standardised with `state_norm`, else itself.
    fn input(&self, z: &Tensor) -> Result<Tensor> {
        if !self.cfg.state_norm {
            return Ok(z.clone());
        }
        z.broadcast_sub(&self.norm("mean").as_tensor().detach())?.broadcast_div(&self.norm("std").as_tensor().detach())
    }

    /// μ and σ of the state standardisation when `state_norm` is on.
    pub fn state_stats(&self) -> Result<Option<(Vec<f32>, Vec<f32>)>> {
        if !self.cfg.state_norm {
            return Ok(None);
        }
        let stat = |k: &str| self.norm(k).as_tensor().flatten_all()?.to_vec1::<f32>();
        Ok(Some((stat("mean")?, stat("std")?)))
    }

    /// π(z) in normalised action units, `[B, action]`.
    pub fn act(&self, z: &Tensor) -> Result<Tensor> {
        self.actor.forward(&self.input(z)?)?.tanh()
    }

    /// The critic's input for a state and (Q critic) an action.
    fn critic_input(&self, z: &Tensor, a: Option<&Tensor>) -> Result<Tensor> {
        let x = self.input(z)?;
        match a {
            Some(a) => Tensor::cat(&[&x, a], 1),
            None => Ok(x),
        }
    }

    /// Q(z, a) `[B, 1]`; with a V critic `V(Ψ(z, a))`, which needs Ψ. The critic's and Ψ's
    /// weights are held constant: gradients reach z and a only (the actor's loss, the planner).
    pub fn q(&self, z: &Tensor, a: &Tensor, psi: Option<&Dynamics>) -> Result<Tensor> {
        match self.cfg.critic {
            CriticKind::Q => self.critic.forward_frozen(&self.critic_input(z, Some(a))?),
            CriticKind::V => {
                self.critic.forward_frozen(&self.critic_input(&need(psi)?.next_state_frozen(z, a)?, None)?)
            }
        }
    }

    /// V(z) `[B, 1]` (V critic only).
    pub fn v(&self, z: &Tensor) -> Result<Tensor> {
        assert_eq!(self.cfg.critic, CriticKind::V, "v() needs a V critic");
        self.critic.forward(&self.input(z)?)
    }

    /// r̂(z) `[B, 1]`, weights held constant.
    pub fn reward_of(&self, z: &Tensor) -> Result<Tensor> {
        self.reward.forward_frozen(&self.input(z)?)
    }

    /// The critic's target `r + γ (1 − terminated) · next value`, detached: Q′(z′, π′(z′)), or
    /// V′(Ψ(z′, π′(z′))); with `twin_critic` the smaller of the two targets; with
    /// `success_absorbing`, `r / (1 − γ)` at a terminal success, with `exit_absorbing` at a
    /// terminal exit; clipped with `target_clip`.
    /// With n-step returns (`b.n_step`), `Σ γ^k r_{t+k} + γ^m (1 − terminated) · next value`
    /// at z_{t+m} instead; for the V critic it is still V(z_{t+1}) that regresses on it.
    pub fn bellman_target(&self, b: &Batch, psi: Option<&Dynamics>) -> Result<Tensor> {
        let z_boot = b.n_step.as_ref().map_or(&b.z_next, |n| &n.z_boot);
        let a_next = self.actor_target.forward_frozen(&self.input(z_boot)?)?.tanh()?.detach();
        let x_next = match self.cfg.critic {
            CriticKind::Q => self.critic_input(z_boot, Some(&a_next))?,
            CriticKind::V => self.critic_input(&need(psi)?.next_state_frozen(z_boot, &a_next)?, None)?,
        };
        let mut next_value = self.critic_target.forward_frozen(&x_next)?;
        if let Some((_, target2)) = &self.critic2 {
            next_value = next_value.minimum(&target2.forward_frozen(&x_next)?)?;
        }
        let (ret, terminated, r_last, discount) = match &b.n_step {
            None => (&b.r, &b.terminated, &b.r, None),
            Some(n) => (&n.ret, &n.terminated, &n.r_last, Some(&n.discount)),
        };
        // What follows z_{t+m}: the bootstrap, or in an absorbing state Σ_{k≥0} γ^k r_last.
        let mut beyond = ((1.0 - terminated)? * next_value)?;
        for (on, sign) in [(self.cfg.success_absorbing, 1.0), (self.cfg.exit_absorbing, -1.0)] {
            if on {
                let kept = (terminated * r_last.affine(sign, 0.0)?.gt(0.0)?.to_dtype(r_last.dtype())?)?;
                beyond = (beyond + (kept * r_last)?.affine(1.0 / (1.0 - self.cfg.gamma), 0.0)?)?;
            }
        }
        let mut target = match discount {
            None => (ret + (beyond * self.cfg.gamma)?)?,
            Some(d) => (ret + beyond.mul(d)?)?,
        };
        if let Some((low, high)) = self.cfg.target_clip {
            target = target.clamp(low, high)?;
        }
        Ok(target.detach())
    }

    /// The critic's loss on a batch (Eq. 7 for Q, Eq. 9 as docs/DESIGN.md §7.2 reads it for V), against
    /// [`Ddpg::bellman_target`]; the loss of `critic` given, the first critic or the second.
    fn critic_loss_of(&self, critic: &Net, b: &Batch, target: &Tensor, psi: Option<&Dynamics>) -> Result<Tensor> {
        let pred = match self.cfg.critic {
            CriticKind::Q => critic.forward(&self.critic_input(&b.z, Some(&b.a))?)?,
            CriticKind::V => critic.forward(&self.critic_input(&b.z_next, None)?)?,
        };
        let loss = (pred - target)?.sqr()?.mean_all()?;
        if self.cfg.critic == CriticKind::V && self.cfg.anchor_v {
            let predicted = need(psi)?.next_state_frozen(&b.z, &b.a)?.detach();
            return loss + (critic.forward(&self.critic_input(&predicted, None)?)? - target)?.sqr()?.mean_all()?;
        }
        Ok(loss)
    }

    /// The (first) critic's loss on a batch (Eq. 7 for Q, Eq. 9 as docs/DESIGN.md §7.2 reads it for V).
    pub fn critic_loss(&self, b: &Batch, psi: Option<&Dynamics>) -> Result<Tensor> {
        self.critic_loss_of(&self.critic, b, &self.bellman_target(b, psi)?, psi)
    }

    /// The actor's loss: −Q(z, π(z)) (Eq. 6) or −V(Ψ(z, π(z))) (Eq. 10), batch mean.
    pub fn actor_loss(&self, z: &Tensor, psi: Option<&Dynamics>) -> Result<Tensor> {
        self.actor_loss_with(z, psi, None, None)
    }

    /// [`Ddpg::actor_loss`] plus, with `bc_weight` and demonstration transitions, the
    /// Q-filtered behaviour-cloning term (Nair et al. 2018): the squared distance of π(z) to the
    /// demonstrator's action, counted where the critic rates that action above π's; with
    /// `feasibility_weight` and targets for the rows of `z`, the feasibility penalty.
    pub fn actor_loss_with(
        &self,
        z: &Tensor,
        psi: Option<&Dynamics>,
        demos: Option<&DemoBatch>,
        feasible: Option<&Feasible>,
    ) -> Result<Tensor> {
        let a = self.act(z)?;
        let mut loss = self.q(z, &a, psi)?.mean_all()?.neg()?;
        if self.cfg.action_l2 != 0.0 {
            loss = (loss + (a.sqr()?.mean_all()? * self.cfg.action_l2)?)?;
        }
        if let (Some(d), true) = (demos, self.cfg.bc_weight != 0.0) {
            let pi = self.act(&d.z)?;
            let better = self.q(&d.z, &d.a, psi)?.gt(&self.q(&d.z, &pi.detach(), psi)?)?.to_dtype(pi.dtype())?;
            let dist = (pi - &d.a)?.sqr()?.sum_keepdim(1)?;
            loss = (loss + (dist.mul(&better)?.mean_all()? * self.cfg.bc_weight)?)?;
        }
        if let (Some(f), true) = (feasible, self.cfg.feasibility_weight != 0.0) {
            let dist = (&a - f.target.detach())?.sqr()?.sum_keepdim(1)?;
            loss = (loss + (dist.mul(&f.mask)?.mean_all()? * self.cfg.feasibility_weight)?)?;
        }
        Ok(loss)
    }

    /// The reward head's loss: mean squared error of r̂(z′) against the reward received there.
    pub fn reward_loss(&self, b: &Batch) -> Result<Tensor> {
        (self.reward.forward(&self.input(&b.z_next)?)? - &b.r)?.sqr()?.mean_all()
    }

    /// One Adam step on the critic; returns its loss.
    /// With `twin_critic` the second critic takes a step on the same target too.
    pub fn update_critic(&mut self, b: &Batch, psi: Option<&Dynamics>) -> Result<f32> {
        let target = self.bellman_target(b, psi)?;
        let loss = self.critic_loss_of(&self.critic, b, &target, psi)?;
        self.opt_critic.backward_step(&loss)?;
        if let Some((c2, _)) = &self.critic2 {
            let loss2 = self.critic_loss_of(c2, b, &target, psi)?;
            self.opt_critic2.as_mut().expect("built with the second critic").backward_step(&loss2)?;
        }
        loss.to_scalar()
    }

    /// One Adam step on the actor; returns its loss.
    pub fn update_actor(&mut self, z: &Tensor, psi: Option<&Dynamics>) -> Result<f32> {
        self.update_actor_with(z, psi, None, None)
    }

    /// One Adam step on [`Ddpg::actor_loss_with`]; returns its loss.
    pub fn update_actor_with(
        &mut self,
        z: &Tensor,
        psi: Option<&Dynamics>,
        demos: Option<&DemoBatch>,
        feasible: Option<&Feasible>,
    ) -> Result<f32> {
        let loss = self.actor_loss_with(z, psi, demos, feasible)?;
        self.opt_actor.backward_step(&loss)?;
        loss.to_scalar()
    }

    /// One Adam step on the reward head; returns its loss.
    pub fn update_reward(&mut self, b: &Batch) -> Result<f32> {
        let loss = self.reward_loss(b)?;
        self.opt_reward.backward_step(&loss)?;
        loss.to_scalar()
    }

    /// Soft target updates with τ.
    pub fn update_targets(&self) -> Result<()> {
        self.actor_target.params.soft_update(&self.actor.params, self.cfg.tau)?;
        if let Some((c2, t2)) = &self.critic2 {
            t2.params.soft_update(&c2.params, self.cfg.tau)?;
        }
        self.critic_target.params.soft_update(&self.critic.params, self.cfg.tau)
    }

    /// The optimisers by checkpoint prefix (actor, critic, reward head, second critic).
    pub fn optimisers_mut(&mut self) -> Vec<(&'static str, &mut Adam)> {
        let mut all = vec![
            ("adam.actor.", &mut self.opt_actor),
            ("adam.critic.", &mut self.opt_critic),
            ("adam.reward.", &mut self.opt_reward),
        ];
        if let Some(opt) = self.opt_critic2.as_mut() {
            all.push(("adam.critic2.", opt));
        }
        all
    }

    /// Every network by checkpoint prefix, and the state statistics when `state_norm` is on.
    pub fn networks(&self) -> Vec<(&'static str, &Params)> {
        let mut all = vec![
            ("actor.", &self.actor.params),
            ("actor_target.", &self.actor_target.params),
            ("critic.", &self.critic.params),
            ("critic_target.", &self.critic_target.params),
            ("reward.", &self.reward.params),
        ];
        if let Some((c2, t2)) = &self.critic2 {
            all.extend([("critic2.", &c2.params), ("critic2_target.", &t2.params)]);
        }
        if self.cfg.state_norm {
            all.push(("state_norm.", &self.state_norm));
        }
        all
    }
}

fn need(psi: Option<&Dynamics>) -> Result<&Dynamics> {
    psi.ok_or_else(|| candle_core::Error::Msg("a V critic needs the dynamics Ψ".into()))
}
