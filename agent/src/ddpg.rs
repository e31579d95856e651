//! DDPG (paper Sec. III-C): the actor π, a Q or V critic with target networks, and a learned
//! reward head r̂ for the f_r+Q objective.
//!
//! - Actor π: state → 400 → 300 → action, ReLU hidden, tanh out, in normalised action units
//!   [−1, 1] (scaled to the env's bounds only at the wire). Loss −Q(z, π(z)) (Eq. 6), or with a
//!   V critic −V(Ψ(z, π(z))) (Eq. 10); only the actor's parameters move.
//! - Q critic (Eq. 7): `Q(z, a) ← r + γ (1 − terminated) Q′(z′, π′(z′))`. A terminal transition
//!   does not bootstrap; a time-limit truncation does. The paper writes the loss as a norm; for a
//!   scalar we take the mean squared Bellman error of DDPG (Lillicrap et al.), which it cites.
//! - V critic (Eq. 9, as DESIGN.md reads it): the reward is a function of the state, so V is
//!   trained on the state that was reached, with the reward received on arriving there:
//!   `V(z′) ← r + γ (1 − terminated) V′(Ψ(z′, π′(z′)))`. Where a Q is needed (planning),
//!   `Q(z, a) := V(Ψ(z, a))`.
//!   With `anchor_v` (not in the paper) the loss also fits V(Ψ(z, a)) to the same target, Ψ
//!   frozen: the bootstrap and the actor read V only at Ψ's predictions, where plain Eq. 9 never
//!   trains it, and on the Baxter twin that gap grew without bound (V of 50 … 2000 with rewards in
//!   [−1, 0.9], RESULTS.md). Anchoring makes V∘Ψ a Q trained on the taken actions, as DDPG's.
//! - Reward head r̂(z′) ≈ r, trained on the same transitions (state-only reward, as above).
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

/// DDPG's sizes and hyperparameters (defaults: DESIGN.md's table, from Lillicrap et al.).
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
}

impl DdpgConfig {
    /// DESIGN.md's defaults for a state and action size.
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

/// Actor, critic, their targets, the reward head and their optimisers.
pub struct Ddpg {
    cfg: DdpgConfig,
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
        let critic = Net::new("critic", &critic_sizes, fb, seed + 1, device)?;
        let critic_target = Net::new("critic", &critic_sizes, fb, seed + 1, device)?;
        let reward = Net::new("reward", &reward_sizes, fb, seed + 2, device)?;
        Ok(Self {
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

    /// π(z) in normalised action units, `[B, action]`.
    pub fn act(&self, z: &Tensor) -> Result<Tensor> {
        self.actor.forward(z)?.tanh()
    }

    /// Q(z, a) `[B, 1]`; with a V critic `V(Ψ(z, a))`, which needs Ψ. The critic's and Ψ's
    /// weights are held constant: gradients reach z and a only (the actor's loss, the planner).
    pub fn q(&self, z: &Tensor, a: &Tensor, psi: Option<&Dynamics>) -> Result<Tensor> {
        match self.cfg.critic {
            CriticKind::Q => self.critic.forward_frozen(&Tensor::cat(&[z, a], 1)?),
            CriticKind::V => self.critic.forward_frozen(&need(psi)?.next_state_frozen(z, a)?),
        }
    }

    /// V(z) `[B, 1]` (V critic only).
    pub fn v(&self, z: &Tensor) -> Result<Tensor> {
        assert_eq!(self.cfg.critic, CriticKind::V, "v() needs a V critic");
        self.critic.forward(z)
    }

    /// r̂(z) `[B, 1]`, weights held constant.
    pub fn reward_of(&self, z: &Tensor) -> Result<Tensor> {
        self.reward.forward_frozen(z)
    }

    /// The critic's loss on a batch (Eq. 7 for Q, Eq. 9 as DESIGN.md reads it for V).
    pub fn critic_loss(&self, b: &Batch, psi: Option<&Dynamics>) -> Result<Tensor> {
        let not_done = (1.0 - &b.terminated)?;
        let a_next = self.actor_target.forward_frozen(&b.z_next)?.tanh()?;
        let (pred, next_value) = match self.cfg.critic {
            CriticKind::Q => {
                let q_next = self.critic_target.forward_frozen(&Tensor::cat(&[&b.z_next, &a_next], 1)?)?;
                (self.critic.forward(&Tensor::cat(&[&b.z, &b.a], 1)?)?, q_next)
            }
            CriticKind::V => {
                let v_next = self.critic_target.forward_frozen(&need(psi)?.next_state_frozen(&b.z_next, &a_next)?)?;
                (self.critic.forward(&b.z_next)?, v_next)
            }
        };
        let target = (&b.r + (not_done * next_value)? * self.cfg.gamma)?.detach();
        let loss = (pred - &target)?.sqr()?.mean_all()?;
        if self.cfg.critic == CriticKind::V && self.cfg.anchor_v {
            let predicted = need(psi)?.next_state_frozen(&b.z, &b.a)?.detach();
            return loss + (self.critic.forward(&predicted)? - &target)?.sqr()?.mean_all()?;
        }
        Ok(loss)
    }

    /// The actor's loss: −Q(z, π(z)) (Eq. 6) or −V(Ψ(z, π(z))) (Eq. 10), batch mean.
    pub fn actor_loss(&self, z: &Tensor, psi: Option<&Dynamics>) -> Result<Tensor> {
        let a = self.act(z)?;
        let loss = self.q(z, &a, psi)?.mean_all()?.neg()?;
        match self.cfg.action_l2 {
            0.0 => Ok(loss),
            l2 => loss + (a.sqr()?.mean_all()? * l2)?,
        }
    }

    /// The reward head's loss: mean squared error of r̂(z′) against the reward received there.
    pub fn reward_loss(&self, b: &Batch) -> Result<Tensor> {
        (self.reward.forward(&b.z_next)? - &b.r)?.sqr()?.mean_all()
    }

    /// One Adam step on the critic; returns its loss.
    pub fn update_critic(&mut self, b: &Batch, psi: Option<&Dynamics>) -> Result<f32> {
        let loss = self.critic_loss(b, psi)?;
        self.opt_critic.backward_step(&loss)?;
        loss.to_scalar()
    }

    /// One Adam step on the actor; returns its loss.
    pub fn update_actor(&mut self, z: &Tensor, psi: Option<&Dynamics>) -> Result<f32> {
        let loss = self.actor_loss(z, psi)?;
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
        self.critic_target.params.soft_update(&self.critic.params, self.cfg.tau)
    }

    /// The optimisers by checkpoint prefix (actor, critic, reward head).
    pub fn optimisers_mut(&mut self) -> [(&'static str, &mut Adam); 3] {
        [
            ("adam.actor.", &mut self.opt_actor),
            ("adam.critic.", &mut self.opt_critic),
            ("adam.reward.", &mut self.opt_reward),
        ]
    }

    /// Every network by checkpoint prefix.
    pub fn networks(&self) -> [(&'static str, &Params); 5] {
        [
            ("actor.", &self.actor.params),
            ("actor_target.", &self.actor_target.params),
            ("critic.", &self.critic.params),
            ("critic_target.", &self.critic_target.params),
            ("reward.", &self.reward.params),
        ]
    }
}

fn need(psi: Option<&Dynamics>) -> Result<&Dynamics> {
    psi.ok_or_else(|| candle_core::Error::Msg("a V critic needs the dynamics Ψ".into()))
}
