//! Latent trajectory optimisation as an explorer (paper Sec. III-D, Eqs. 11–12): plan H+1
//! actions from the current latent through Ψ and execute the first. Unconstrained is the paper's
//! planner (L-BFGS, action box by projection); constrained is SCP with Clarabel inside the
//! spec's joint and Cartesian boxes.

use std::time::Instant;

use candle_core::Result;

use super::ascent::{self, AscentConfig};
use super::objective::{Objective, Problem, Weights};
use super::scp::{EeLimit, Limits, Scp, ScpConfig};
use super::{policy, Explorer, Nets, Proposal, StepContext};
use crate::action::ActionScale;
use crate::env::EnvSpec;
use crate::kinematics::{ConstraintError, EeBox, JointBox};

/// Why a trajectory optimiser could not be set up for an env.
#[derive(Debug, thiserror::Error)]
pub enum TrajOptError {
    /// The spec's constraints are malformed.
    #[error(transparent)]
    Constraint(#[from] ConstraintError),
    /// The env does not fit the method.
    #[error("trajectory optimisation: {0}")]
    Spec(String),
}

/// Settings of trajectory-optimised exploration.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrajOptConfig {
    /// Horizon H (H+1 decision actions).
    pub horizon: usize,
    /// The objective (Eqs. 11–12, or final-Q).
    pub objective: Objective,
    /// Time weights.
    pub weights: Weights,
    /// Respect the spec's joint and Cartesian boxes (SCP) or not (paper: L-BFGS, box by
    /// projection).
    pub constrained: bool,
    /// Unconstrained planner settings.
    pub ascent: AscentConfig,
    /// Constrained planner settings.
    pub scp: ScpConfig,
    /// Start from the previous plan shifted by one instead of unrolling π (off: the paper
    /// initialises from π).
    pub warm_start: bool,
    /// Evaluate the objective with the allocation-free hand-written path (`fast`) instead of
    /// candle's autograd (the reference it is tested against); same numbers, several times faster.
    pub fast: bool,
}

impl TrajOptConfig {
    /// The paper's settings for a horizon: f_Q with w = 1/H, 20 iterations.
    pub fn paper(horizon: usize, constrained: bool) -> Self {
        Self {
            horizon,
            objective: Objective::Q,
            weights: Weights::Uniform,
            constrained,
            ascent: AscentConfig::default(),
            scp: ScpConfig::default(),
            warm_start: false,
            fast: true,
        }
    }
}

/// Latent trajectory optimisation as an explorer.
pub struct TrajOpt {
    cfg: TrajOptConfig,
    name: String,
    joints: Option<JointBox>,
    ee: Option<EeBox>,
    scale: ActionScale,
    scp: Option<Scp>,
    fast: Option<super::fast::FastProblem<f32>>,
    last_plan: Option<Vec<f32>>,
}

impl TrajOpt {
    /// An explorer for the env `spec`; constrained planning reads its joint and Cartesian boxes
    /// (when actions integrate into joints).
    pub fn new(spec: &EnvSpec, cfg: TrajOptConfig) -> std::result::Result<Self, TrajOptError> {
        let (low, high) =
            spec.action_space.box_bounds().ok_or_else(|| TrajOptError::Spec("it needs a box action space".into()))?;
        let scale = ActionScale::new(&low, &high);
        let joints = JointBox::from_spec(spec)?.filter(|j| j.action_integrates && cfg.constrained);
        if let Some(j) = &joints {
            if j.len() != scale.len() {
                return Err(TrajOptError::Spec(format!(
                    "joint_box has {} joints but actions have {} dimensions; position-delta control needs one per joint",
                    j.len(),
                    scale.len()
                )));
            }
        }
        let ee = if joints.is_some() { EeBox::from_spec(spec)? } else { None };
        let name = if cfg.constrained { "trajopt-constrained" } else { "trajopt" }.to_owned();
        Ok(Self { cfg, name, joints, ee, scale, scp: None, fast: None, last_plan: None })
    }

    /// The limits of a plan starting at `joints` (normalised-action box only without a joint box).
    pub fn limits(&self, joints: Option<&[f64]>) -> Limits {
        let n = self.scale.len();
        match (&self.joints, joints) {
            (Some(jb), Some(q)) => Limits {
                q0: q.to_vec(),
                scale: self.scale.clone(),
                joint_lower: jb.lower.clone(),
                joint_upper: jb.upper.clone(),
                ee: self.ee.clone().map(|ee| EeLimit {
                    lower: ee.lower,
                    upper: ee.upper,
                    fk: Box::new(move |q: &[f64]| {
                        let (p, rows) = ee.chain.jacobian(q);
                        (p, rows.concat())
                    }),
                }),
            },
            _ => Limits::actions_only(n),
        }
    }

    /// LP solves of the last constrained planning call (0 for the unconstrained planner).
    pub fn last_solves(&self) -> usize {
        self.scp.as_ref().map_or(0, |s| s.solves)
    }

    /// The objective this explorer maximises, over `nets`.
    fn problem<'a>(&self, nets: Nets<'a>) -> Problem<'a> {
        Problem {
            ddpg: nets.ddpg,
            psi: nets.psi,
            objective: self.cfg.objective,
            weights: self.cfg.weights.values(self.cfg.horizon),
        }
    }

    /// Algorithm 1's initial plan from `z` (π unrolled through Ψ), before any optimisation.
    pub fn initial_plan(&self, nets: Nets, ctx: &StepContext) -> Result<Vec<f32>> {
        self.problem(nets).initial_plan(ctx.z)
    }

    /// Plans from `z` and returns the whole plan (normalised actions, `(H+1) × m`) with the
    /// planner's outcome.
    pub fn plan(&mut self, nets: Nets, ctx: &StepContext) -> Result<ascent::Outcome> {
        let problem = self.problem(nets);
        let m = problem.action_dim();
        // The fast path's buffers live across calls; only the weights are reloaded.
        let mut fast = match (self.cfg.fast, self.fast.take()) {
            (true, Some(mut f)) => {
                f.load(&problem)?;
                Some(f)
            }
            (true, None) => Some(super::fast::FastProblem::<f32>::new(&problem)?),
            (false, _) => None,
        };
        let start = match (&self.last_plan, self.cfg.warm_start, fast.as_mut()) {
            (Some(prev), true, _) => {
                let mut s = prev[m..].to_vec();
                s.extend_from_slice(&prev[prev.len() - m..]);
                s
            }
            (_, _, Some(fast)) => fast.initial_plan(ctx.z),
            _ => problem.initial_plan(ctx.z)?,
        };
        let mut grad = vec![0.0f32; start.len()];
        let mut f = |plan: &[f32]| match fast.as_mut() {
            Some(fast) => {
                let v = fast.value_and_grad(ctx.z, plan, &mut grad);
                Ok((v, grad.clone()))
            }
            None => problem.value_and_grad(ctx.z, plan),
        };
        let out = if self.cfg.constrained {
            let limits = self.limits(ctx.joints);
            let steps = self.cfg.horizon + 1;
            let scp = self.scp.get_or_insert_with(|| Scp::new(m, steps, limits.ee.is_some(), self.cfg.scp));
            scp.maximise(&mut f, &start, &limits)?
        } else {
            ascent::maximise(&mut f, &start, &self.cfg.ascent)?
        };
        self.fast = fast;
        self.last_plan = Some(out.plan.clone());
        Ok(out)
    }
}

impl Explorer for TrajOpt {
    fn name(&self) -> &str {
        &self.name
    }
    fn reset(&mut self) {
        self.last_plan = None;
    }
    fn propose(&mut self, nets: Nets, ctx: &StepContext) -> Result<Proposal> {
        let t0 = Instant::now();
        let pi = policy(nets, ctx.z)?;
        let out = self.plan(nets, ctx)?;
        let m = pi.len();
        Ok(Proposal {
            action: out.plan[..m].to_vec(),
            policy: pi,
            gain: Some((out.start_value, out.value)),
            planning: t0.elapsed(),
        })
    }
}
