//! Latent trajectory optimisation as an explorer (paper Sec. III-D, Eqs. 11–12): plan H+1
//! actions from the current latent through Ψ and execute the first. Unconstrained is the paper's
//! planner (L-BFGS, action box by projection); constrained is SCP with Clarabel inside the
//! spec's joint and Cartesian boxes.

use std::time::Instant;

use candle_core::Result;

use super::ascent::{self, AscentConfig};
use super::objective::{Objective, Problem, Weights};
use super::scp::{self, EeLimit, Limits, Scp, ScpConfig};
use super::{action_distance, policy, Explorer, Nets, Proposal, StepContext};
use crate::action::ActionScale;
use crate::env::EnvSpec;
use crate::kinematics::{ConstraintError, EeBox, JointBox};
use crate::safety::{FilterError, SafetyFilter};

/// Why a trajectory optimiser could not be set up for an env.
#[derive(Debug, thiserror::Error)]
pub enum TrajOptError {
    /// The spec's constraints are malformed.
    #[error(transparent)]
    Constraint(#[from] ConstraintError),
    /// The env does not fit the method.
    #[error("trajectory optimisation: {0}")]
    Spec(String),
    /// The safety filter that projects π's plan into the boxes cannot be built for this env.
    #[error(transparent)]
    Filter(#[from] FilterError),
}

/// Where the constrained planner starts when π's plan leaves the boxes (not in the paper, whose
/// planner has no boxes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PlanStart {
    /// From π's plan itself: the first iterations bring the whole plan back in, the executed
    /// first action included, even where only a late point was outside.
    Pi,
    /// From π's plan up to its first point outside, standing still from there (where even the
    /// first point is outside, that first action backed off toward standing still).
    Hold,
    /// Each of π's actions in turn through the safety filter (the nearest action whose target
    /// stays in the boxes, from where the ones before it lead): π's first action whenever it is
    /// safe, and otherwise the safe action nearest to it, as the filter gives OU.
    Project,
}

/// The start of a stored config without one: such planners started from π's plan.
pub fn pi_before_the_flag() -> PlanStart {
    PlanStart::Pi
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
    /// Where the constrained planner starts when π's plan leaves the boxes.
    #[serde(default = "pi_before_the_flag")]
    pub start: PlanStart,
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
            // From π's plan itself (until 2026-12-24), a late point outside moved the executed
            // first action too; π's 4-action plans at H = 3 left the twin's box at 88-94 % of
            // steps (results/baxter/pilot-hold/).
            start: PlanStart::Project,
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
    /// Projects π's plan into the boxes (`PlanStart::Project` with a joint box only).
    filter: Option<SafetyFilter>,
    /// Whether the last constrained plan's start left the boxes.
    start_outside: Option<bool>,
    /// How far the last repair moved the start's first action (where it left the boxes).
    start_shift: Option<f64>,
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
        let filter = match joints.is_some() && cfg.start == PlanStart::Project {
            true => SafetyFilter::from_spec(spec)?,
            false => None,
        };
        Ok(Self {
            cfg,
            name,
            joints,
            ee,
            scale,
            scp: None,
            fast: None,
            last_plan: None,
            filter,
            start_outside: None,
            start_shift: None,
        })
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
            let start = self.repaired(start, &limits);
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

    /// The start plan (clipped to the action box), repaired as `cfg.start` says where it leaves
    /// the boxes; records whether it did, and how far that moved the first action.
    fn repaired(&mut self, start: Vec<f32>, limits: &Limits) -> Vec<f32> {
        let clipped: Vec<f32> = start.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
        let outside = limits.violation(&clipped) > 0.0;
        self.start_outside = Some(outside);
        let repaired = match (outside, self.cfg.start, self.filter.as_mut()) {
            (true, PlanStart::Hold, _) => scp::hold(&clipped, limits),
            (true, PlanStart::Project, Some(filter)) => Some(project(&clipped, limits, filter)),
            _ => None,
        };
        let m = limits.q0.len();
        let Some(out) = repaired else {
            self.start_shift = outside.then_some(0.0);
            return clipped;
        };
        self.start_shift = outside.then(|| action_distance(&out[..m], &clipped[..m]));
        out
    }
}

/// Each action of `plan` in turn replaced by the safety filter's (the nearest whose target stays
/// in the boxes, from the point the ones before it reach).
fn project(plan: &[f32], limits: &Limits, filter: &mut SafetyFilter) -> Vec<f32> {
    let n = limits.q0.len();
    let mut q = limits.q0.clone();
    let mut out = Vec::with_capacity(plan.len());
    for a in plan.chunks_exact(n) {
        let safe = filter.filter(&q, &limits.scale.to_env(a)).action;
        q.iter_mut().zip(&safe).for_each(|(q, d)| *q += d);
        out.extend(limits.scale.normalise(&safe).into_iter().map(|v| v.clamp(-1.0, 1.0)));
    }
    out
}

impl Explorer for TrajOpt {
    fn name(&self) -> &str {
        &self.name
    }
    fn reset(&mut self) {
        self.last_plan = None;
        self.start_outside = None;
        self.start_shift = None;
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
            start_outside: self.start_outside.take(),
            start_shift: self.start_shift.take(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projecting_keeps_each_action_nearest_to_pis_that_stays_in_the_box() {
        // Two joints, deltas up to 0.1 per step, joint 0 at 0.95 of its limit 1.0. π's plan
        // pushes joint 0 up twice, then both down. The filter clips joint 0 at its limit (0.05,
        // then nothing left) and keeps joint 1 as π asked, and the last action, now safe, whole.
        let limits = Limits {
            q0: vec![0.95, 0.0],
            scale: ActionScale { centre: vec![0.0, 0.0], half: vec![0.1, 0.1] },
            joint_lower: vec![-1.0; 2],
            joint_upper: vec![1.0; 2],
            ee: None,
        };
        let joints =
            JointBox { obs_key: "q".into(), lower: vec![-1.0; 2], upper: vec![1.0; 2], action_integrates: true };
        let mut filter = SafetyFilter::new(vec![-0.1; 2], vec![0.1; 2], joints, None).unwrap();
        let plan = [1.0, 0.8, 0.2, 0.8, -0.5, -0.5];
        let out = project(&plan, &limits, &mut filter);
        for (x, want) in out.iter().zip([0.5, 0.8, 0.0, 0.8, -0.5, -0.5]) {
            assert!((x - want).abs() < 1e-4, "projected {out:?}");
        }
        assert!(limits.violation(&out) <= 0.0, "projected {out:?}");
        // The first action's shift, as `plan_start_shift` records it: (1.0 − 0.5, 0.8 − 0.8).
        assert!((action_distance(&out[..2], &plan[..2]) - 0.5).abs() < 1e-4);
        // Holding the same plan backs the first action off along itself, joint 1 included.
        let held = scp::hold(&plan, &limits).unwrap();
        assert!(held[1] < 0.5 && held[2..].iter().all(|&a| a == 0.0), "held {held:?}");
    }
}
