//! The constrained planner (our step past the paper's unconstrained L-BFGS): sequential convex
//! programming with Clarabel (docs/DESIGN.md §7.5).
//!
//! Each iteration solves a QP (an LP with `curvature` off): the objective linearised at the
//! current plan with a scalar curvature σ measured along the last step (the networks' ReLUs give
//! no useful Hessian), an ∞-norm trust region Δ on the actions (adapted on the ratio of true to
//! predicted gain), the action box, and, where the env integrates actions into joints,
//! the joint box and the Cartesian box of every planned point. The variables are the joint targets
//! q_{t+1} … q_{t+H+1} (as offsets from the current plan's), so joint limits are bounds, action
//! limits are differences of neighbours, and each Cartesian row touches one q_k only (a
//! block-diagonal Jacobian). Cartesian rows carry ℓ1-penalised slacks, so every LP is feasible.
//! An iterate is accepted only if exact forward kinematics keeps every planned point in the box
//! (while the plan is infeasible, one that lowers the violation is accepted). Clarabel has no warm
//! start: the sparsity pattern is fixed and presolve is off, so one solver is built per problem
//! size and only its data (`q`, `A`'s values, `b`) change between iterations.
//!
//! Envs whose actions do not integrate into joints are planned the same way with a virtual joint
//! per action dimension (q0 = 0, no limits), which leaves the action box and the trust region.

use clarabel::algebra::CscMatrix;

use super::ascent::{Outcome, ValueGrad};
use super::scp_model::{curvature, curvature_pattern, curvature_values, fill_jacobians, model_gain, pattern};
use crate::action::ActionScale;
use crate::qp::Qp;
use crate::qp_banded::BandedQp;

/// Forward kinematics of the constrained point and its Jacobian (3 rows of n, row-major).
pub type Kinematics = dyn Fn(&[f64]) -> ([f64; 3], Vec<f64>) + Send + Sync;

/// A Cartesian box for the point given by forward kinematics of the joints.
pub struct EeLimit {
    /// Lower corner.
    pub lower: [f64; 3],
    /// Upper corner.
    pub upper: [f64; 3],
    /// Position and Jacobian at a joint vector.
    pub fk: Box<Kinematics>,
}

/// Everything the planner must respect, in env units.
pub struct Limits {
    /// The joints now (zeros for envs without a joint box).
    pub q0: Vec<f64>,
    /// The action box: env action = `centre + half ∘ a` for a normalised action a ∈ [−1, 1].
    pub scale: ActionScale,
    /// Joint limits (±inf where none).
    pub joint_lower: Vec<f64>,
    /// Joint limits (±inf where none).
    pub joint_upper: Vec<f64>,
    /// The Cartesian box, if any.
    pub ee: Option<EeLimit>,
}

impl Limits {
    /// No joints, no workspace: only the action box (n action dimensions).
    pub fn actions_only(n: usize) -> Self {
        Self {
            q0: vec![0.0; n],
            scale: ActionScale::unit(n),
            joint_lower: vec![f64::NEG_INFINITY; n],
            joint_upper: vec![f64::INFINITY; n],
            ee: None,
        }
    }

    /// The joint targets `q_1 … q_{H+1}` a plan reaches (row-major, `n` per target).
    pub fn targets(&self, plan: &[f32]) -> Vec<f64> {
        let n = self.q0.len();
        let mut q = self.q0.clone();
        let mut out = Vec::with_capacity(plan.len());
        for a in plan.chunks_exact(n) {
            for (i, &ai) in a.iter().enumerate() {
                q[i] += self.scale.env_at(i, ai as f64);
            }
            out.extend_from_slice(&q);
        }
        out
    }

    /// ℓ1 violation of the joint box and the Cartesian box by a plan, by exact kinematics.
    pub fn violation(&self, plan: &[f32]) -> f64 {
        let n = self.q0.len();
        let mut v = 0.0;
        let outside = |x: f64, lo: f64, hi: f64| (lo - x).max(0.0) + (x - hi).max(0.0);
        for q in self.targets(plan).chunks_exact(n) {
            v += q
                .iter()
                .zip(self.joint_lower.iter().zip(&self.joint_upper))
                .map(|(&x, (&l, &h))| outside(x, l, h))
                .sum::<f64>();
            if let Some(ee) = &self.ee {
                let (p, _) = (ee.fk)(q);
                v += p.iter().zip(ee.lower.iter().zip(&ee.upper)).map(|(&x, (&l, &h))| outside(x, l, h)).sum::<f64>();
            }
        }
        v
    }
}

/// Settings of the constrained planner.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScpConfig {
    /// Iterations (LP solves), paper's budget: 20.
    pub iterations: usize,
    /// Initial trust region Δ (normalised action units, ∞-norm).
    pub trust: f64,
    /// Smallest Δ before giving up.
    pub trust_min: f64,
    /// Largest Δ.
    pub trust_max: f64,
    /// Cost per unit of Cartesian slack (metres), in units of the objective's largest gain per
    /// unit of joint motion in this iteration (at least 1).
    pub slack_penalty: f64,
    /// Accept a step when true gain / predicted gain exceeds this.
    pub accept_ratio: f64,
    /// Stop when the predicted gain falls below this fraction of |f| (at least 1e-3). Only
    /// with `curvature` does the prediction shrink near an optimum: a linear model inside a
    /// trust region nearly always predicts a gain.
    pub tolerance: f64,
    /// The LP aims this far inside the joint box (rad) and the Cartesian box (m), so that a plan
    /// on a boundary stays inside after the actions are rounded to float32 on the wire.
    pub margin: f64,
    /// Keep every planned action within this ∞-norm distance (normalised units) of the start
    /// plan, π unrolled through Ψ (not in the paper; off: the action box only). Exploration then
    /// stays near the data the critic was trained on, as OU's does.
    pub radius: Option<f64>,
    /// Model the objective's curvature (not in the paper; off: the paper-era LP). Each iteration
    /// is then a QP, maximising `g·Δa − σ/2 ‖Δa‖²` with σ the objective's curvature along the
    /// last accepted step (Barzilai–Borwein), so a step's length follows the objective rather
    /// than the trust region alone, and the predicted gain vanishes at a constrained optimum.
    pub curvature: bool,
    /// The solver of each iteration's QP (both reach the same optimum; BENCHMARKS.md, planning
    /// calls, compares their speed).
    #[serde(default = "clarabel_before_banded")]
    pub solver: QpSolver,
}

/// Which solver the constrained planner's QPs go to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum QpSolver {
    /// Clarabel's general interior point, data updated in place.
    Clarabel,
    /// An interior point on the banded normal equations of the planner's QPs
    /// (`crate::qp_banded`): the same optimum, several times cheaper per solve.
    Banded,
}

/// The solver of a stored config without one: such planners used Clarabel.
fn clarabel_before_banded() -> QpSolver {
    QpSolver::Clarabel
}

/// One of the two solvers, kept across iterations.
enum Solver {
    Clarabel(Box<Qp>),
    Banded(BandedQp),
}

impl Default for ScpConfig {
    fn default() -> Self {
        Self {
            iterations: 20,
            // From 0.5 (until 2026-12-24) a V∘Ψ nearly linear in the action took the plan to the
            // region's corners and kept it there: results/baxter/pilot-trust/.
            trust: 0.05,
            trust_min: 1e-4,
            trust_max: 2.0,
            slack_penalty: 1e3,
            accept_ratio: 0.1,
            tolerance: 2e-3,
            margin: 1e-6,
            radius: None,
            curvature: true,
            solver: QpSolver::Banded,
        }
    }
}

/// The LP of one iteration, kept between iterations (same sparsity, new data).
pub struct Scp {
    n: usize,
    steps: usize,
    has_ee: bool,
    a_pattern: CscMatrix<f64>,
    /// The QP's curvature term (upper triangle): ‖Δa‖² in the joint-offset variables.
    p_pattern: CscMatrix<f64>,
    qp: Solver,
    cfg: ScpConfig,
    /// LP solves of the last call.
    pub solves: usize,
}

const BIG: f64 = 1e6;

/// The largest inset (m): a step that overshoots by more is backed off, not aimed inside.
const MAX_INSET: f64 = 0.002;

/// One iteration's model: trust region Δ, curvature σ, Cartesian inset (m).
#[derive(Clone, Copy)]
struct Model {
    trust: f64,
    sigma: f64,
    inset: f64,
}

impl Scp {
    /// A planner for `steps = H + 1` actions of `n` dimensions, with or without a Cartesian box.
    pub fn new(n: usize, steps: usize, has_ee: bool, cfg: ScpConfig) -> Self {
        let a_pattern = pattern(n, steps, has_ee);
        let p_pattern = curvature_pattern(n, steps, has_ee);
        let qp = match cfg.solver {
            QpSolver::Clarabel => Solver::Clarabel(Box::new(Qp::new(Some(1e-6)))),
            QpSolver::Banded => Solver::Banded(BandedQp::new(1e-8)),
        };
        Self { n, steps, has_ee, a_pattern, p_pattern, qp, cfg, solves: 0 }
    }

    fn vars(&self) -> usize {
        self.n * self.steps + if self.has_ee { 3 * self.steps } else { 0 }
    }

    /// Maximises `f` from `start` (normalised actions, `steps × n`) within `limits`.
    pub fn maximise(&mut self, f: &mut ValueGrad, start: &[f32], limits: &Limits) -> candle_core::Result<Outcome> {
        assert_eq!(start.len(), self.n * self.steps, "plan size");
        assert_eq!(limits.ee.is_some(), self.has_ee, "this planner was built for another constraint set");
        let mut plan: Vec<f32> = start.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
        let (mut value, mut grad) = f(&plan)?;
        let start_value = value;
        let mut violation = limits.violation(&plan);
        let (mut evaluations, mut iterations) = (1, 0);
        // The box each planned action may move in: [−1, 1], narrowed around the start plan, or,
        // where that plan leaves the boxes, around the first feasible one on its way to standing
        // still (a radius around an infeasible plan could leave no feasible plan at all).
        // Where no feasible plan is found (a pose already outside), the radius stays around π's
        // plan and the fallback below may leave it: getting back in comes first.
        let r = self.cfg.radius.unwrap_or(f64::INFINITY);
        let mut unrecoverable = false;
        if r.is_finite() && violation > 0.0 {
            match back_off(&plan, limits).or_else(|| self.recover(limits)) {
                Some(safe) => {
                    plan = safe;
                    (value, grad) = f(&plan)?;
                    (violation, evaluations) = (0.0, evaluations + 1);
                }
                None => unrecoverable = true,
            }
        }
        let lower: Vec<f64> = plan.iter().map(|&a| (a as f64 - r).max(-1.0)).collect();
        let upper: Vec<f64> = plan.iter().map(|&a| (a as f64 + r).min(1.0)).collect();
        let mut trust = self.cfg.trust;
        // Curvature σ of −f per unit of normalised action (0: the LP until a step measures it).
        let mut sigma = 0.0;
        // How far inside the Cartesian box the linearised rows aim, beyond `margin`: grown from
        // the overshoot of steps that ended outside, so that steps along a boundary stop
        // needing their back-off, and halved after each step that did not.
        let mut inset = 0.0;
        self.solves = 0;
        while iterations < self.cfg.iterations && trust >= self.cfg.trust_min {
            iterations += 1;
            let model = Model { trust, sigma, inset };
            let Some((step, predicted)) = self.solve(&plan, &grad, limits, model, (&lower, &upper)) else {
                break;
            };
            // Converged: the model promises less than `tolerance` relative to |f|.
            if predicted <= self.cfg.tolerance * value.abs().max(1e-3) && violation <= 0.0 {
                break;
            }
            let (candidate, cand_violation, t, overshoot) =
                feasible_part(&plan, &step, (&lower, &upper), limits, violation);
            inset = match overshoot > 0.0 {
                true => (2.0 * overshoot).max(inset).min(MAX_INSET),
                false => inset / 2.0,
            };
            let predicted = if t < 1.0 { model_gain(&grad, &step, sigma, t) } else { predicted };
            let (v, g) = f(&candidate)?;
            evaluations += 1;
            let feasible_ok = if violation > 0.0 { cand_violation < violation } else { cand_violation <= 0.0 };
            let ratio = if predicted > 0.0 { (v - value) / predicted } else { 0.0 };
            let improves = if violation > 0.0 { true } else { ratio >= self.cfg.accept_ratio };
            if feasible_ok && improves {
                let was_outside = violation > 0.0;
                if self.cfg.curvature {
                    sigma = curvature(&plan, &candidate, &grad, &g, sigma);
                }
                let gained = v - value;
                (plan, value, grad, violation) = (candidate, v, g, cand_violation);
                // Converged without another solve: a feasible step that the model predicted well
                // gained less than the tolerance (the next prediction would be smaller still).
                let small = self.cfg.tolerance * value.abs().max(1e-3);
                if self.cfg.curvature && violation <= 0.0 && gained < small && ratio > 0.5 {
                    break;
                }
                // Outside, the region grows with every whole step that lowers the violation, so
                // that a small first region still gets back in within the iterations.
                if (ratio > 0.75 || was_outside) && t == 1.0 {
                    trust = (trust * 2.0).min(self.cfg.trust_max);
                }
            } else {
                // A curvature-limited step can be shorter than the region: shrink from the step,
                // or the next iteration would solve for the same step again.
                let longest = step.iter().fold(0.0f64, |m, d| m.max(d.abs()));
                trust = trust.min(longest) / 4.0;
            }
        }
        if violation > 0.0 {
            // Out of iterations before the plan became feasible (π's plan started outside):
            // back off toward standing still, the one plan known to be safe from a safe pose;
            // from a pose already outside (servo error after a target on the boundary), head
            // back in, whatever the objective says.
            // (`recover` depends on the limits only: no second try once it has failed.)
            let safe = back_off(&plan, limits).or_else(|| if unrecoverable { None } else { self.recover(limits) });
            if let Some(safe) = safe {
                plan = safe;
                (value, _) = f(&plan)?;
                evaluations += 1;
            }
        }
        Ok(Outcome { plan, start_value, value, iterations, evaluations })
    }

    /// A feasible plan from standing still by the LPs alone with no objective (only the slacks
    /// cost), or `None` if the boxes cannot be reached within the iterations.
    fn recover(&mut self, limits: &Limits) -> Option<Vec<f32>> {
        let mut plan = standing_still(limits, self.n * self.steps);
        let mut violation = limits.violation(&plan);
        let flat = vec![0.0f32; plan.len()];
        let (lower, upper) = (vec![-1.0; plan.len()], vec![1.0; plan.len()]);
        let mut trust = self.cfg.trust_max;
        for _ in 0..self.cfg.iterations.max(20) {
            if violation <= 0.0 || trust < self.cfg.trust_min {
                break;
            }
            let model = Model { trust, sigma: 0.0, inset: 0.0 };
            let Some((step, _)) = self.solve(&plan, &flat, limits, model, (&lower, &upper)) else { break };
            let candidate = shifted(&plan, &step, &lower, &upper);
            let v = limits.violation(&candidate);
            if v < violation {
                (plan, violation) = (candidate, v);
            } else {
                trust /= 4.0;
            }
        }
        (violation <= 0.0).then_some(plan)
    }

    /// One LP (a QP where `sigma` > 0): the step in normalised actions and the predicted gain,
    /// or `None` if it failed. `bounds`: the lower and upper limit of every planned action
    /// (normalised, within [−1, 1]).
    fn solve(
        &mut self,
        plan: &[f32],
        grad: &[f32],
        limits: &Limits,
        model: Model,
        bounds: (&[f64], &[f64]),
    ) -> Option<(Vec<f64>, f64)> {
        let Model { trust, sigma, inset } = model;
        let (q, scale) = self.linear_term(grad, limits);
        let p_values = curvature_values(&self.p_pattern, sigma / scale, &limits.scale.half, self.n);
        let mut values = self.a_pattern.nzval.clone();
        let b = self.rows(plan, limits, trust, inset, bounds, &mut values);
        let (a_pattern, p_pattern) = (&self.a_pattern, &self.p_pattern);
        let patterns = || (p_pattern.clone(), a_pattern.clone());
        let x = match &mut self.qp {
            Solver::Clarabel(qp) => qp.solve(&p_values, &q, &values, &b, patterns),
            Solver::Banded(qp) => qp.solve(&p_values, &q, &values, &b, patterns),
        };
        self.solves += 1;
        Some(step_of(self.n, self.steps, x?, grad, limits, sigma))
    }

    /// The QP's linear term (minimised, so the gain's negative) over `δq`, and the factor it was
    /// divided by where slacks are penalised.
    fn linear_term(&self, grad: &[f32], limits: &Limits) -> (Vec<f64>, f64) {
        let (n, s) = (self.n, self.steps);
        // Objective: maximise g·Δa with Δa_k = (δq_{k+1} − δq_k) / half.
        let mut q = vec![0.0; self.vars()];
        for k in 0..s {
            for i in 0..n {
                let gk = grad[k * n + i] as f64 / limits.scale.half[i];
                q[k * n + i] -= gk;
                if k > 0 {
                    q[(k - 1) * n + i] += gk;
                }
            }
        }
        let mut scale = 1.0;
        if self.has_ee {
            // An ℓ1 penalty keeps the box only while it outweighs what leaving pays: scale it with
            // the objective's steepest gain per unit of joint motion (a trained critic's gradients
            // are large), so slack is used only where the box cannot be reached at all.
            // Dividing the gains instead of multiplying the penalty keeps the LP well scaled.
            scale = q[..n * s].iter().fold(1.0f64, |m, c| m.max(c.abs()));
            q[..n * s].iter_mut().for_each(|c| *c /= scale);
            q[n * s..].iter_mut().for_each(|c| *c = self.cfg.slack_penalty);
        }
        (q, scale)
    }

    /// The constraint rows' right-hand sides, in the pattern's order; writes the Jacobians of
    /// the Cartesian rows into `values`.
    fn rows(
        &self,
        plan: &[f32],
        limits: &Limits,
        trust: f64,
        inset: f64,
        bounds: (&[f64], &[f64]),
        values: &mut [f64],
    ) -> Vec<f64> {
        let (n, s) = (self.n, self.steps);
        let targets = limits.targets(plan);
        let mut b = Vec::with_capacity(self.a_pattern.m);
        // (1) Action box ∩ trust region on Δa_k, as bounds on δq_{k+1} − δq_k scaled by half.
        for k in 0..s {
            for i in 0..n {
                let (j, a) = (k * n + i, plan[k * n + i] as f64);
                let h = limits.scale.half[i];
                b.push(h * (bounds.1[j] - a).max(0.0).min(trust));
                b.push(h * (a - bounds.0[j]).max(0.0).min(trust));
            }
        }
        // (2) Joint box on q_k = target_k + δq_k.
        for k in 0..s {
            for i in 0..n {
                let t = targets[k * n + i];
                b.push((limits.joint_upper[i] - self.cfg.margin - t).clamp(-BIG, BIG));
                b.push((t - limits.joint_lower[i] - self.cfg.margin).clamp(-BIG, BIG));
            }
        }
        // (3) Cartesian box, linearised at each target: lower ≤ p + J δq + ξ, p + J δq − ξ ≤ upper.
        if let Some(ee) = &limits.ee {
            let mut jac_values = Vec::with_capacity(6 * n * s);
            for k in 0..s {
                let (p, j) = (ee.fk)(&targets[k * n..(k + 1) * n]);
                for ((&pc, &lo), &hi) in p.iter().zip(&ee.lower).zip(&ee.upper) {
                    b.push(hi - self.cfg.margin - inset - pc);
                    b.push(pc - lo - self.cfg.margin - inset);
                }
                jac_values.push(j);
            }
            fill_jacobians(&self.a_pattern, values, &jac_values, n, s);
            b.extend(std::iter::repeat_n(0.0, 3 * s)); // (4) ξ ≥ 0
        }
        b
    }
}

/// The plan of `len` normalised actions whose env deltas are all 0.
/// `plan + step`, kept in `[lower, upper]` against the LP's rounding.
fn shifted(plan: &[f32], step: &[f64], lower: &[f64], upper: &[f64]) -> Vec<f32> {
    plan.iter().zip(step).enumerate().map(|(j, (&a, &d))| (a as f64 + d).clamp(lower[j], upper[j]) as f32).collect()
}

fn standing_still(limits: &Limits, len: usize) -> Vec<f32> {
    let n = limits.q0.len();
    (0..len).map(|j| ((-limits.scale.centre[j % n] / limits.scale.half[j % n]).clamp(-1.0, 1.0)) as f32).collect()
}

/// `plan`'s longest prefix whose points stay in the boxes, standing still after it (a point in
/// the boxes stays there); where even the first point is outside, that first action backed off
/// toward standing still. `None` if standing still is infeasible too (a pose already outside).
pub(crate) fn hold(plan: &[f32], limits: &Limits) -> Option<Vec<f32>> {
    let n = limits.q0.len();
    let still = standing_still(limits, plan.len());
    let held = |k: usize| -> Vec<f32> { plan[..k * n].iter().chain(&still[k * n..]).copied().collect() };
    (1..plan.len() / n).rev().map(held).find(|p| limits.violation(p) == 0.0).or_else(|| back_off(&held(1), limits))
}

/// The first feasible plan on the way from `plan` to standing still (every env delta 0),
/// halving the distance each time; `None` if even standing still is infeasible.
fn back_off(plan: &[f32], limits: &Limits) -> Option<Vec<f32>> {
    let still = standing_still(limits, plan.len());
    let mut t = 1.0f32;
    for _ in 0..30 {
        t *= 0.5;
        let p: Vec<f32> = plan.iter().zip(&still).map(|(a, s)| s + t * (a - s)).collect();
        if limits.violation(&p) == 0.0 {
            return Some(p);
        }
    }
    (limits.violation(&still) == 0.0).then_some(still)
}

/// The plan's step Δa (normalised units, `s` steps of `n`) from the QP's solution over `δq`, and
/// the gain the model predicts for it.
fn step_of(n: usize, s: usize, x: &[f64], grad: &[f32], limits: &Limits, sigma: f64) -> (Vec<f64>, f64) {
    let mut step = vec![0.0; n * s];
    let mut predicted = 0.0;
    for k in 0..s {
        for i in 0..n {
            let prev = if k > 0 { x[(k - 1) * n + i] } else { 0.0 };
            let d = (x[k * n + i] - prev) / limits.scale.half[i];
            step[k * n + i] = d;
            predicted += grad[k * n + i] as f64 * d - 0.5 * sigma * d * d;
        }
    }
    (step, predicted)
}

/// The step from `plan` (clipped to `bounds`), or, where it ends outside the boxes from a
/// feasible plan, the longest of its halvings (down to a tenth) that stays inside: a step to a
/// boundary can end just outside it by the kinematics' curvature that the linearised rows miss,
/// and taking the feasible part (kinematics only, no objective evaluation) is cheaper than
/// shrinking the region for it. Returns the candidate, its violation, the fraction taken and
/// the whole step's violation.
fn feasible_part(
    plan: &[f32],
    step: &[f64],
    bounds: (&[f64], &[f64]),
    limits: &Limits,
    violation: f64,
) -> (Vec<f32>, f64, f64, f64) {
    let mut candidate = shifted(plan, step, bounds.0, bounds.1);
    let mut cand_violation = limits.violation(&candidate);
    let whole = cand_violation;
    let mut t = 1.0;
    while violation <= 0.0 && cand_violation > 0.0 && t > 0.1 {
        t *= 0.5;
        let part: Vec<f64> = step.iter().map(|d| d * t).collect();
        candidate = shifted(plan, &part, bounds.0, bounds.1);
        cand_violation = limits.violation(&candidate);
    }
    (candidate, cand_violation, t, whole)
}

#[cfg(test)]
#[path = "scp_tests.rs"]
mod tests;
