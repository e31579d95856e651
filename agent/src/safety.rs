//! The safety filter (docs/DESIGN.md §7.6): whatever an explorer proposes (OU, Gaussian or
//! trajopt), the executed action is the nearest action in the action box whose next joint target
//! stays in the joint box and whose exact forward kinematics stays in the Cartesian box, and
//! a = 0 when none is found.
//!
//! It works in env units (joint deltas, `action_integrates: true`): the next target is
//! `q + a` for the observed joints `q`, exactly as the env computes it (PROTOCOL.md §5).
//!
//! # Method
//! 1. A proposal that is feasible as sent (after rounding to the action dtype, float32 for most
//!    envs) is returned unchanged.
//! 2. Otherwise the action and joint boxes are one box of bounds on `a`; the proposal is clamped
//!    into it. Where that point's forward kinematics is inside the Cartesian box it is the exact
//!    answer (the projection onto a superset that lands in the set) and no QP runs.
//! 3. Otherwise sequential convex programming: minimise `‖a − proposal‖²` subject to the bounds
//!    and the Cartesian box linearised at the current iterate, `lower ≤ p(q + a_k) + J (a − a_k)
//!    ≤ upper`, with ℓ1-penalised slacks on those rows so every QP is feasible, re-linearising a
//!    few times. One Clarabel solver is built on the first QP and reused with updated data (fixed
//!    sparsity, presolve off, structural zeros kept: docs/DESIGN.md §7.5). An iterate counts only when the
//!    exact forward kinematics of the rounded action passes.
//! 4. If no iterate passed, the segment from 0 to the last iterate (the clamped proposal when no
//!    QP ran) is bisected for the farthest point that passes; 0 passes whenever the current pose
//!    is feasible, and the segment stays in the action and joint boxes, which are convex.
//! 5. A result farther from the proposal than a = 0 is replaced by 0, so the filter never does
//!    worse than standing still.
//!
//! The QP aims `ee_margin` inside the Cartesian box and `joint_margin` inside the joint box so that
//! the float32 rounding on the wire and the QP's own tolerance cannot carry a result outside.
//!
//! # When even a = 0 is infeasible
//! If the current joints are outside the joint box or the hand outside the Cartesian box (servo
//! error after a target on the boundary can do that), standing still is not safe either. The
//! filter still runs steps 2–3, whose slacks steer back into the boxes, and returns an action
//! that passes if it finds one; otherwise it returns 0 with [`Filtered::outside`] and
//! [`Filtered::fell_back`] set: that 0 is *not* feasible, and the env ends the episode on it (a
//! workspace exit, PROTOCOL.md §5).

use clarabel::algebra::CscMatrix;

use crate::qp::Qp;
use thiserror::Error;

use crate::env::{DType, EnvSpec, Space, Value};
use crate::kinematics::{ConstraintError, EeBox, JointBox};

/// Tuning of the filter; the defaults suit metres and radians.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterConfig {
    /// How far inside the Cartesian box the QP aims (m).
    pub ee_margin: f64,
    /// How far inside the joint box the QP's bounds lie (env units).
    pub joint_margin: f64,
    /// Slack an iterate's exact forward kinematics must keep from the Cartesian box (m); covers
    /// the last-bit differences between this and the env's floating-point products.
    pub accept_margin: f64,
    /// Most QPs per call.
    pub max_iters: usize,
    /// SCP stops when an iterate moves less than this (∞-norm, env units). SCP converges
    /// linearly where the box's curvature matters, so a tight tolerance buys QPs, not safety:
    /// every returned action passes the exact check whatever this is.
    pub step_tol: f64,
    /// Weight of the ℓ1 slacks, times `1 + ‖proposal‖∞` (the objective's gradient scale), so
    /// that the slacks stay zero whenever the linearised rows can be met.
    pub slack_weight: f64,
    /// Bisection steps of the fallback line search.
    pub bisection_steps: usize,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            ee_margin: 1e-6,
            joint_margin: 1e-6,
            accept_margin: 1e-9,
            max_iters: 8,
            step_tol: 1e-5,
            slack_weight: 1e3,
            bisection_steps: 30,
        }
    }
}

/// Why a spec's constraints cannot make a filter.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FilterError {
    /// A constraint itself is malformed.
    #[error(transparent)]
    Constraint(#[from] ConstraintError),
    /// The action space is not a float box.
    #[error("the safety filter needs a float box action space, the spec has {0}")]
    ActionSpace(String),
    /// Action and joint counts differ, so `q + a` has no meaning.
    #[error("the action box has {actions} entries but the joint box {joints}")]
    ActionLength {
        /// Entries of the action box.
        actions: usize,
        /// Joints of the joint box.
        joints: usize,
    },
    /// The fallback a = 0 must be an action.
    #[error("a = 0 is outside the action box (entry {index}: [{low}, {high}]), so there is no safe fallback")]
    ZeroNotAnAction {
        /// The entry.
        index: usize,
        /// Its lower bound.
        low: f64,
        /// Its upper bound.
        high: f64,
    },
    /// The two boxes constrain different observation entries.
    #[error("joint_box constrains obs entry {joint:?} but ee_box {ee:?}; the filter needs one joint vector")]
    ObsKeyMismatch {
        /// The joint box's `obs_key`.
        joint: String,
        /// The Cartesian box's `obs_key`.
        ee: String,
    },
}

/// What the filter did with one proposal.
#[derive(Debug, Clone, PartialEq)]
pub struct Filtered {
    /// The action to execute (env units). Feasible unless `outside && fell_back`.
    pub action: Vec<f64>,
    /// The proposal was not feasible and `action` differs from it.
    pub intervened: bool,
    /// No feasible action nearer than 0 was found: `action` is 0.
    pub fell_back: bool,
    /// The current pose is outside the joint or Cartesian box (a = 0 is not feasible).
    pub outside: bool,
}

/// Counters over a filter's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FilterStats {
    /// Proposals filtered.
    pub calls: u64,
    /// Proposals changed.
    pub interventions: u64,
    /// Proposals replaced by 0.
    pub fallbacks: u64,
    /// Calls from a pose outside the boxes.
    pub outside: u64,
    /// QPs solved.
    pub qp_solves: u64,
}

/// The safety filter (module docs).
pub struct SafetyFilter {
    low: Vec<f64>,
    high: Vec<f64>,
    joints: JointBox,
    ee: Option<EeBox>,
    f32_actions: bool,
    config: FilterConfig,
    qp: Qp,
    stats: FilterStats,
    columns: Vec<[f64; 3]>,
}

impl std::fmt::Debug for SafetyFilter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SafetyFilter")
            .field("low", &self.low)
            .field("high", &self.high)
            .field("joints", &self.joints)
            .field("ee", &self.ee)
            .field("f32_actions", &self.f32_actions)
            .field("config", &self.config)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl SafetyFilter {
    /// The filter a spec asks for: `None` when the spec has no `joint_box` with
    /// `action_integrates: true` (without it nothing says where an action leads, so an `ee_box`
    /// alone cannot be filtered). Float32 action spaces round every candidate to float32 before
    /// checking it, so what is checked is what the env receives.
    pub fn from_spec(spec: &EnvSpec) -> Result<Option<Self>, FilterError> {
        let Some(joints) = JointBox::from_spec(spec)?.filter(|j| j.action_integrates) else {
            return Ok(None);
        };
        let ee = EeBox::from_spec(spec)?;
        let (dtype, low, high) = match &spec.action_space {
            Space::Box { dtype, low, high, .. } if dtype.is_float() => (*dtype, low.to_f64_vec(), high.to_f64_vec()),
            other => return Err(FilterError::ActionSpace(other.kind().into())),
        };
        Ok(Some(Self::new(low, high, joints, ee)?.with_f32_actions(dtype == DType::F32)))
    }

    /// A filter for the action box `[low, high]`, a joint box and an optional Cartesian box.
    pub fn new(low: Vec<f64>, high: Vec<f64>, joints: JointBox, ee: Option<EeBox>) -> Result<Self, FilterError> {
        if low.len() != joints.len() || high.len() != joints.len() {
            return Err(FilterError::ActionLength { actions: low.len().max(high.len()), joints: joints.len() });
        }
        if let Some(index) = (0..low.len()).find(|&i| !(low[i] <= 0.0 && 0.0 <= high[i])) {
            return Err(FilterError::ZeroNotAnAction { index, low: low[index], high: high[index] });
        }
        if let Some(ee) = &ee {
            if ee.obs_key != joints.obs_key {
                return Err(FilterError::ObsKeyMismatch { joint: joints.obs_key.clone(), ee: ee.obs_key.clone() });
            }
        }
        let columns = vec![[0.0; 3]; joints.len()];
        let config = FilterConfig::default();
        Ok(Self {
            low,
            high,
            joints,
            ee,
            f32_actions: false,
            config,
            qp: Qp::new(None),
            stats: FilterStats::default(),
            columns,
        })
    }

    /// Replaces the tuning.
    pub fn with_config(mut self, config: FilterConfig) -> Self {
        self.config = config;
        self
    }

    /// Whether candidates are rounded to float32 (the action dtype on the wire) before checking.
    pub fn with_f32_actions(mut self, on: bool) -> Self {
        self.f32_actions = on;
        self
    }

    /// The observation entry holding the joints the filter needs.
    pub fn obs_key(&self) -> &str {
        &self.joints.obs_key
    }

    /// The joints of an observation (its `obs_key` entry), if it holds them.
    pub fn joints_of(&self, obs: &Value) -> Option<Vec<f64>> {
        self.joints.read(obs)
    }

    /// The counters so far.
    pub fn stats(&self) -> FilterStats {
        self.stats
    }

    /// How many proposals the filter changed.
    pub fn interventions(&self) -> u64 {
        self.stats.interventions
    }

    /// Whether action `a` at joints `q` is feasible as the env will receive it (rounded to
    /// float32 where the action space is float32): in the action box, `q + a` in the joint box,
    /// the hand at `q + a` in the Cartesian box, all inclusive and without margin, as the env
    /// checks.
    pub fn is_feasible(&self, q: &[f64], a: &[f64]) -> bool {
        self.passes(q, &self.round(a.to_vec()), 0.0)
    }

    /// The executed action for `proposed` at observed joints `joints` (module docs).
    ///
    /// # Panics
    /// If either slice's length differs from the number of joints.
    pub fn filter(&mut self, joints: &[f64], proposed: &[f64]) -> Filtered {
        let n = self.joints.len();
        assert_eq!(joints.len(), n, "the filter takes {n} joints");
        assert_eq!(proposed.len(), n, "the filter takes {n} action entries");
        self.stats.calls += 1;
        if self.is_feasible(joints, proposed) {
            return Filtered { action: proposed.to_vec(), intervened: false, fell_back: false, outside: false };
        }
        self.stats.interventions += 1;
        let zero = vec![0.0; n];
        let outside = !self.passes(joints, &zero, 0.0);
        self.stats.outside += outside as u64;
        let found = match proposed.iter().all(|v| v.is_finite()) && joints.iter().all(|v| v.is_finite()) {
            true => self.search(joints, proposed, outside),
            // Nothing is "nearest" to NaN.
            false => None,
        };
        match found {
            Some(action) => Filtered { action, intervened: true, fell_back: false, outside },
            None => {
                self.stats.fallbacks += 1;
                Filtered { action: zero, intervened: true, fell_back: true, outside }
            }
        }
    }

    /// Steps 2–5 of the method; `None` means "fall back to 0".
    fn search(&mut self, q: &[f64], proposed: &[f64], outside: bool) -> Option<Vec<f64>> {
        let (lo, hi) = self.bounds(q)?;
        let clamped: Vec<f64> = (0..q.len()).map(|j| proposed[j].clamp(lo[j], hi[j])).collect();
        let accept = self.config.accept_margin;
        let candidate = self.round(clamped.clone());
        let found = match self.passes(q, &candidate, accept) {
            true => Some(candidate),
            false => self.scp(q, proposed, &lo, &hi, clamped, outside),
        };
        // Never worse than standing still (when standing still is safe).
        let zero_distance: f64 = proposed.iter().map(|v| v * v).sum();
        found.filter(|a| outside || distance2(a, proposed) <= zero_distance)
    }

    /// Bounds on `a` from the action box and the joint box (shrunk by the joint margin); `None`
    /// when they are empty (the joints are too far outside their box to return in one step).
    fn bounds(&self, q: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
        let m = self.config.joint_margin;
        let lo: Vec<f64> = (0..q.len()).map(|j| self.low[j].max(self.joints.lower[j] + m - q[j])).collect();
        let hi: Vec<f64> = (0..q.len()).map(|j| self.high[j].min(self.joints.upper[j] - m - q[j])).collect();
        lo.iter().zip(&hi).all(|(l, h)| l <= h).then_some((lo, hi))
    }

    /// Step 3 and 4: SCP, then bisection towards its last iterate.
    fn scp(
        &mut self,
        q: &[f64],
        proposed: &[f64],
        lo: &[f64],
        hi: &[f64],
        start: Vec<f64>,
        outside: bool,
    ) -> Option<Vec<f64>> {
        let accept = self.config.accept_margin;
        let mut iterate = start;
        let mut best: Option<(f64, Vec<f64>)> = None;
        for _ in 0..self.config.max_iters {
            let Some(next) = self.solve_linearised(q, proposed, lo, hi, &iterate) else { break };
            let candidate = self.round(next.clone());
            if self.passes(q, &candidate, accept) {
                let d = distance2(&candidate, proposed);
                if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                    best = Some((d, candidate));
                }
            }
            let step = next.iter().zip(&iterate).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            iterate = next;
            if step < self.config.step_tol {
                break;
            }
        }
        match best {
            Some((_, a)) => Some(a),
            None if !outside => self.bisect(q, &iterate),
            None => None,
        }
    }

    /// The farthest point of the segment from 0 to `towards` that passes; 0 passes at the start.
    fn bisect(&self, q: &[f64], towards: &[f64]) -> Option<Vec<f64>> {
        let at = |t: f64| self.round(towards.iter().map(|v| v * t).collect());
        let (mut ok, mut bad) = (0.0, 1.0);
        for _ in 0..self.config.bisection_steps {
            let mid = 0.5 * (ok + bad);
            match self.passes(q, &at(mid), self.config.accept_margin) {
                true => ok = mid,
                false => bad = mid,
            }
        }
        (ok > 0.0).then(|| at(ok))
    }

    /// One QP of the linearisation at `iterate`; `None` when Clarabel does not solve it.
    fn solve_linearised(
        &mut self,
        q: &[f64],
        proposed: &[f64],
        lo: &[f64],
        hi: &[f64],
        iterate: &[f64],
    ) -> Option<Vec<f64>> {
        let ee = self.ee.as_ref()?;
        let target: Vec<f64> = q.iter().zip(iterate).map(|(q, a)| q + a).collect();
        let p = ee.chain.jacobian_into(&target, &mut self.columns);
        let scale = 1.0 + proposed.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let data = QpData::new(
            &self.columns,
            p,
            iterate,
            proposed,
            (lo, hi),
            (ee.lower, ee.upper),
            self.config.ee_margin,
            self.config.slack_weight * scale,
        );
        self.stats.qp_solves += 1;
        // P = diag(1, …, 1, 0, 0, 0) never changes; A, c and b do.
        let ones = vec![1.0; data.n];
        let x = self.qp.solve(&ones, &data.c, &data.a_values, &data.b, || (data.p_matrix(), data.a_matrix()))?;
        // Interior-point solutions meet bounds to within their tolerance only: clamp, so the
        // action and joint boxes hold exactly.
        Some((0..q.len()).map(|j| x[j].clamp(lo[j], hi[j])).collect())
    }

    /// Action box, joint box of `q + a`, Cartesian box (shrunk by `ee_margin`) of its forward
    /// kinematics; NaN fails.
    fn passes(&self, q: &[f64], a: &[f64], ee_margin: f64) -> bool {
        let in_action_box = (0..a.len()).all(|j| a[j] >= self.low[j] && a[j] <= self.high[j]);
        if !in_action_box {
            return false;
        }
        let target: Vec<f64> = q.iter().zip(a).map(|(q, a)| q + a).collect();
        self.joints.contains(&target, 0.0)
            && self.ee.as_ref().is_none_or(|ee| ee.contains(ee.position(&target), ee_margin))
    }

    /// `a` as the env will receive it.
    fn round(&self, mut a: Vec<f64>) -> Vec<f64> {
        if self.f32_actions {
            a.iter_mut().for_each(|v| *v = *v as f32 as f64);
        }
        a
    }
}

fn distance2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| (a - b) * (a - b)).sum()
}

/// One linearised QP in Clarabel's form `min ½ xᵀPx + cᵀx, Ax + s = b, s ≥ 0` over
/// `x = (a, σ)`, `σ` the three slacks of the Cartesian rows. Row layout of `A x ≤ b`:
/// - `0..3`: `−J a − σ ≤ −(lower + m − p + J a_k)` (the hand above the lower corner)
/// - `3..6`: `J a − σ ≤ upper − m − p + J a_k`
/// - `6..6+n`: `a ≤ hi`; `6+n..6+2n`: `−a ≤ −lo`
/// - `6+2n..9+2n`: `−σ ≤ 0`
///
/// `A`'s values are listed column by column in exactly this pattern every time, zeros included,
/// so Clarabel's data can be overwritten in place.
struct QpData {
    n: usize,
    a_values: Vec<f64>,
    c: Vec<f64>,
    b: Vec<f64>,
}

impl QpData {
    #[allow(clippy::too_many_arguments)]
    fn new(
        columns: &[[f64; 3]],
        p: [f64; 3],
        iterate: &[f64],
        proposed: &[f64],
        (lo, hi): (&[f64], &[f64]),
        (lower, upper): ([f64; 3], [f64; 3]),
        margin: f64,
        slack_weight: f64,
    ) -> Self {
        let n = columns.len();
        let mut a_values = Vec::with_capacity(8 * n + 9);
        for column in columns {
            a_values.extend(column.iter().map(|v| -v));
            a_values.extend(column);
            a_values.extend([1.0, -1.0]);
        }
        a_values.extend([-1.0; 9]);
        // J a_k, the linear prediction's offset.
        let ja: Vec<f64> = (0..3).map(|r| columns.iter().zip(iterate).map(|(c, a)| c[r] * a).sum()).collect();
        let mut b = Vec::with_capacity(9 + 2 * n);
        b.extend((0..3).map(|r| -(lower[r] + margin - p[r] + ja[r])));
        b.extend((0..3).map(|r| upper[r] - margin - p[r] + ja[r]));
        b.extend(hi);
        b.extend(lo.iter().map(|v| -v));
        b.extend([0.0; 3]);
        let c = proposed.iter().map(|v| -v).chain([slack_weight; 3]).collect();
        Self { n, a_values, c, b }
    }

    fn a_matrix(&self) -> CscMatrix<f64> {
        let n = self.n;
        let mut colptr = vec![0];
        let mut rowval = Vec::with_capacity(8 * n + 9);
        for j in 0..n {
            rowval.extend([0, 1, 2, 3, 4, 5, 6 + j, 6 + n + j]);
            colptr.push(rowval.len());
        }
        for i in 0..3 {
            rowval.extend([i, 3 + i, 6 + 2 * n + i]);
            colptr.push(rowval.len());
        }
        CscMatrix::new(9 + 2 * n, n + 3, colptr, rowval, self.a_values.clone())
    }

    /// `P = diag(1, …, 1, 0, 0, 0)`: the slacks have no quadratic term and no stored entry.
    fn p_matrix(&self) -> CscMatrix<f64> {
        let n = self.n;
        let colptr = (0..=n).chain([n; 3]).collect();
        CscMatrix::new(n + 3, n + 3, colptr, (0..n).collect(), vec![1.0; n])
    }
}
