//! Forward kinematics and position Jacobians of the spec's `ee_box` chains, and the spec's joint
//! and Cartesian boxes (PROTOCOL.md §5).
//!
//! # Convention
//! A chain is a list of links applied from the base frame. Link `i` contributes
//! `Trans(origin_xyz) · Rot(origin_rpy) · Rot(axis, q)`, with URDF's
//! `Rot(rpy) = Rz(yaw) · Ry(pitch) · Rx(roll)` and `Rot(axis, q)` the rotation by `q` about the
//! (normalised) `axis` of the link's own frame. Fixed links have no axis and no `q`; the k-th
//! revolute link takes the k-th joint of the constraint's `obs_key`. The `tool` is one more fixed
//! transform after the last link, and the constrained point is the tool frame's origin, in the
//! base frame. Everything is f64: the env checks in float64, and a planner that disagrees with the
//! env in the last millimetre would plan steps the env refuses.
//!
//! # Why the agent does this itself
//! A planner needs positions and Jacobians at every candidate joint target, many per control step.
//! Asking the env would cost a round trip each and tie the env to one planner's needs; the spec
//! carries the chain instead, so the env only checks the targets it is sent and the agent computes
//! the same products locally. The Jacobian is analytic: revolute joint k contributes
//! `axis_k × (p − origin_k)` (both in the base frame), which is exact and needs one forward pass.

use thiserror::Error;

use crate::env::{Constraint, EnvSpec, Link, LinkKind, Space, Tool};

/// A 3×3 rotation, row-major.
pub type Matrix3 = [[f64; 3]; 3];

/// What is wrong with a constraint of a spec.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConstraintError {
    /// A revolute link came without the axis it turns about.
    #[error("chain link {link} is revolute but has no axis")]
    MissingAxis {
        /// Index of the link in the chain.
        link: usize,
    },
    /// A fixed link came with an axis: it was probably meant to be revolute.
    #[error("chain link {link} is fixed but has an axis {axis:?} (fixed links have axis nil)")]
    FixedWithAxis {
        /// Index of the link in the chain.
        link: usize,
        /// The axis it carries.
        axis: [f64; 3],
    },
    /// An axis of zero (or non-finite) length cannot be normalised.
    #[error("chain link {link} has axis {axis:?}, which has no direction")]
    DegenerateAxis {
        /// Index of the link in the chain.
        link: usize,
        /// The axis it carries.
        axis: [f64; 3],
    },
    /// A number of the chain or of a box is NaN or infinite.
    #[error("{what} holds a non-finite number")]
    NonFinite {
        /// Which part of the constraint.
        what: String,
    },
    /// The chain's revolute links do not match the joints of its `obs_key`.
    #[error("ee_box chain has {revolute} revolute link(s) but obs entry {obs_key:?} holds {joints} joint(s)")]
    JointCount {
        /// The observation entry.
        obs_key: String,
        /// Revolute links in the chain.
        revolute: usize,
        /// Joints in the observation entry.
        joints: usize,
    },
    /// A box's bounds do not have one entry per joint (or per coordinate).
    #[error("{constraint} has {lower} lower and {upper} upper bound(s), expected {expected} each")]
    BoundsLength {
        /// `joint_box` or `ee_box`.
        constraint: &'static str,
        /// Length of `lower`.
        lower: usize,
        /// Length of `upper`.
        upper: usize,
        /// Joints (joint_box) or 3 (ee_box).
        expected: usize,
    },
    /// A box is empty along one coordinate.
    #[error("{constraint} is empty: lower[{index}] = {lower} > upper[{index}] = {upper}")]
    EmptyBox {
        /// `joint_box` or `ee_box`.
        constraint: &'static str,
        /// The coordinate.
        index: usize,
        /// Its lower bound.
        lower: f64,
        /// Its upper bound.
        upper: f64,
    },
    /// The constraint's `obs_key` does not name a float box of the observation space.
    #[error("{constraint} obs_key {obs_key:?} is not a box entry of the observation space")]
    ObsKey {
        /// `joint_box` or `ee_box`.
        constraint: &'static str,
        /// The key.
        obs_key: String,
    },
    /// The `ee_box`'s hard envelope is half given or does not contain the workspace box (§5).
    #[error("ee_box hard envelope: {reason}; give hard_lower and hard_upper together, around lower..upper")]
    HardEnvelope {
        /// What is wrong with it.
        reason: String,
    },
    /// The spec lists a kind of constraint twice; which one binds would be a guess.
    #[error("the spec lists {constraint} more than once")]
    Duplicate {
        /// `joint_box` or `ee_box`.
        constraint: &'static str,
    },
}

/// A rigid transform `x ↦ rotation · x + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Rotation, row-major.
    pub rotation: Matrix3,
    /// Translation (m).
    pub translation: [f64; 3],
}

impl Transform {
    /// The identity.
    pub const IDENTITY: Self =
        Self { rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], translation: [0.0; 3] };

    /// `Trans(xyz) · Rot(rpy)`, URDF's origin of a joint.
    pub fn from_origin(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        Self { rotation: rpy_matrix(rpy), translation: xyz }
    }

    /// `self · other`.
    pub fn then(&self, other: &Self) -> Self {
        let t = add(self.translation, mat_vec(&self.rotation, other.translation));
        Self { rotation: mat_mul(&self.rotation, &other.rotation), translation: t }
    }

    /// Maps a point of the child frame into the parent frame.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        add(self.translation, mat_vec(&self.rotation, p))
    }
}

/// URDF's `Rot(rpy) = Rz(yaw) · Ry(pitch) · Rx(roll)`.
pub fn rpy_matrix([roll, pitch, yaw]: [f64; 3]) -> Matrix3 {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// The rotation by `q` about the unit vector `k` (Rodrigues: `I + sin q K + (1 − cos q) K²`).
pub fn axis_rotation(k: [f64; 3], q: f64) -> Matrix3 {
    let (s, c) = q.sin_cos();
    let v = 1.0 - c;
    let [x, y, z] = k;
    [
        [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
        [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
        [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
    ]
}

/// One revolute joint with everything fixed before it folded in.
#[derive(Debug, Clone, PartialEq)]
struct Joint {
    /// Product of the fixed links since the previous joint and this link's own origin.
    before: Transform,
    /// Unit axis in this link's frame.
    axis: [f64; 3],
}

/// A kinematic chain of fixed and revolute links ending in a tool point (module docs).
///
/// Consecutive fixed transforms are multiplied once at construction, so a forward pass costs one
/// transform product and one axis rotation per joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    joints: Vec<Joint>,
    /// Fixed links after the last joint, then the tool.
    tail: Transform,
}

impl Chain {
    /// Builds a chain from the links of an `ee_box` and its tool; axes are normalised.
    pub fn new(links: &[Link], tool: &Tool) -> Result<Self, ConstraintError> {
        let mut joints = Vec::new();
        let mut pending = Transform::IDENTITY;
        for (i, link) in links.iter().enumerate() {
            finite(&link.origin_xyz, || format!("chain link {i} origin_xyz"))?;
            finite(&link.origin_rpy, || format!("chain link {i} origin_rpy"))?;
            pending = pending.then(&Transform::from_origin(link.origin_xyz, link.origin_rpy));
            match (link.kind, link.axis) {
                (LinkKind::Fixed, None) => {}
                (LinkKind::Fixed, Some(axis)) => return Err(ConstraintError::FixedWithAxis { link: i, axis }),
                (LinkKind::Revolute, None) => return Err(ConstraintError::MissingAxis { link: i }),
                (LinkKind::Revolute, Some(axis)) => {
                    let norm = dot(axis, axis).sqrt();
                    if !(norm.is_finite() && norm > 1e-12) {
                        return Err(ConstraintError::DegenerateAxis { link: i, axis });
                    }
                    joints.push(Joint { before: pending, axis: axis.map(|v| v / norm) });
                    pending = Transform::IDENTITY;
                }
            }
        }
        finite(&tool.origin_xyz, || "tool origin_xyz".into())?;
        finite(&tool.origin_rpy, || "tool origin_rpy".into())?;
        let tail = pending.then(&Transform::from_origin(tool.origin_xyz, tool.origin_rpy));
        Ok(Self { joints, tail })
    }

    /// Number of revolute joints, the length `q` must have.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The tool frame in the base frame at joints `q`.
    ///
    /// # Panics
    /// If `q.len() != self.dof()`.
    pub fn pose(&self, q: &[f64]) -> Transform {
        self.check_len(q);
        let mut frame = Transform::IDENTITY;
        for (joint, &qk) in self.joints.iter().zip(q) {
            frame = frame.then(&joint.before);
            frame.rotation = mat_mul(&frame.rotation, &axis_rotation(joint.axis, qk));
        }
        frame.then(&self.tail)
    }

    /// The tool point in the base frame at joints `q` (m).
    ///
    /// # Panics
    /// If `q.len() != self.dof()`.
    pub fn position(&self, q: &[f64]) -> [f64; 3] {
        self.pose(q).translation
    }

    /// The tool point and `∂p/∂q` as 3 rows of `dof()` entries.
    ///
    /// # Panics
    /// If `q.len() != self.dof()`.
    pub fn jacobian(&self, q: &[f64]) -> ([f64; 3], [Vec<f64>; 3]) {
        let mut columns = vec![[0.0; 3]; self.dof()];
        let p = self.jacobian_into(q, &mut columns);
        let row = |r: usize| columns.iter().map(|c| c[r]).collect();
        (p, [row(0), row(1), row(2)])
    }

    /// Like [`Chain::jacobian`] without allocating: writes column k (`∂p/∂q_k`) into
    /// `columns[k]` and returns the tool point.
    ///
    /// # Panics
    /// If `q.len()` or `columns.len()` differs from `dof()`.
    pub fn jacobian_into(&self, q: &[f64], columns: &mut [[f64; 3]]) -> [f64; 3] {
        assert_eq!(columns.len(), self.dof(), "one Jacobian column per joint");
        // Two forward passes instead of storing every joint's origin and axis: the second needs
        // the tool point, and recomputing a few 3×3 products is cheaper than allocating.
        let p = self.position(q);
        let mut frame = Transform::IDENTITY;
        for ((joint, &qk), column) in self.joints.iter().zip(q).zip(columns.iter_mut()) {
            frame = frame.then(&joint.before);
            // Rotating about an axis leaves it fixed: the frame before the rotation gives it.
            let axis = mat_vec(&frame.rotation, joint.axis);
            *column = cross(axis, sub(p, frame.translation));
            frame.rotation = mat_mul(&frame.rotation, &axis_rotation(joint.axis, qk));
        }
        p
    }

    fn check_len(&self, q: &[f64]) {
        assert_eq!(q.len(), self.dof(), "the chain has {} revolute joints, got {} angles", self.dof(), q.len());
    }
}

/// The spec's `joint_box`: joint limits, and whether actions are joint deltas.
#[derive(Debug, Clone, PartialEq)]
pub struct JointBox {
    /// Observation entry holding the joints.
    pub obs_key: String,
    /// Lower limit per joint (env units, rad for Baxter).
    pub lower: Vec<f64>,
    /// Upper limit per joint.
    pub upper: Vec<f64>,
    /// `joints_{t+1} = joints_t + a_t`: the action is a joint delta.
    pub action_integrates: bool,
}

impl JointBox {
    /// The spec's `joint_box`, or `None` when it has none.
    pub fn from_spec(spec: &EnvSpec) -> Result<Option<Self>, ConstraintError> {
        let Some(c) = only_one(spec, "joint_box", |c| matches!(c, Constraint::JointBox { .. }))? else {
            return Ok(None);
        };
        let Constraint::JointBox { obs_key, lower, upper, action_integrates } = c else { unreachable!() };
        let joints = obs_len(spec, "joint_box", obs_key)?;
        check_box("joint_box", lower, upper, joints)?;
        Ok(Some(Self {
            obs_key: obs_key.clone(),
            lower: lower.clone(),
            upper: upper.clone(),
            action_integrates: *action_integrates,
        }))
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.lower.len()
    }

    /// The joints an observation holds (its `obs_key` entry), if it holds them.
    pub fn read(&self, obs: &crate::env::Value) -> Option<Vec<f64>> {
        obs.get(&self.obs_key).and_then(crate::env::Value::as_ndarray).map(|a| a.to_f64_vec())
    }

    /// Whether the box has no joints.
    pub fn is_empty(&self) -> bool {
        self.lower.is_empty()
    }

    /// Whether `q` lies in the box shrunk by `margin` on every side (bounds inclusive, as the
    /// env checks them). NaN is outside.
    pub fn contains(&self, q: &[f64], margin: f64) -> bool {
        q.len() == self.len()
            && q.iter().zip(self.lower.iter().zip(&self.upper)).all(|(v, (l, u))| *v >= l + margin && *v <= u - margin)
    }
}

/// The spec's `ee_box`: a Cartesian box for the tool point of a chain.
///
/// `lower`..`upper` is the workspace box: what the filter and the planner keep the point in (a
/// target outside it is executed and ends the episode, PROTOCOL.md §5). `hard` is the larger
/// envelope beyond which the env does not execute a target; nothing here plans against it.
#[derive(Debug, Clone, PartialEq)]
pub struct EeBox {
    /// Observation entry holding the joints the chain takes.
    pub obs_key: String,
    /// The chain, one revolute link per joint.
    pub chain: Chain,
    /// Lower corner of the workspace box (m, base frame).
    pub lower: [f64; 3],
    /// Upper corner of the workspace box (m, base frame).
    pub upper: [f64; 3],
    /// The hard envelope's (lower, upper) corners, containing the workspace box; `None`: the
    /// spec gives none, and the workspace box is also the hard limit.
    pub hard: Option<Corners>,
}

/// A Cartesian box's (lower, upper) corners (m, base frame).
pub type Corners = ([f64; 3], [f64; 3]);

impl EeBox {
    /// The spec's `ee_box`, or `None` when it has none.
    pub fn from_spec(spec: &EnvSpec) -> Result<Option<Self>, ConstraintError> {
        let Some(c) = only_one(spec, "ee_box", |c| matches!(c, Constraint::EeBox { .. }))? else {
            return Ok(None);
        };
        let Constraint::EeBox { obs_key, chain, tool, lower, upper, hard_lower, hard_upper } = c else {
            unreachable!()
        };
        let joints = obs_len(spec, "ee_box", obs_key)?;
        check_box("ee_box", lower, upper, 3)?;
        let hard = hard_envelope(lower, upper, hard_lower, hard_upper)?;
        let chain = Chain::new(chain, tool)?;
        if chain.dof() != joints {
            return Err(ConstraintError::JointCount { obs_key: obs_key.clone(), revolute: chain.dof(), joints });
        }
        Ok(Some(Self { obs_key: obs_key.clone(), chain, lower: *lower, upper: *upper, hard }))
    }

    /// Whether point `p` lies in the hard envelope (inclusive; the workspace box when the spec
    /// gives none). NaN is outside.
    pub fn in_hard_envelope(&self, p: [f64; 3]) -> bool {
        match self.hard {
            Some((lo, hi)) => (0..3).all(|i| p[i] >= lo[i] && p[i] <= hi[i]),
            None => self.contains(p, 0.0),
        }
    }

    /// The tool point at joints `q`.
    pub fn position(&self, q: &[f64]) -> [f64; 3] {
        self.chain.position(q)
    }

    /// Whether point `p` lies in the box shrunk by `margin` on every side (inclusive). NaN is
    /// outside.
    pub fn contains(&self, p: [f64; 3], margin: f64) -> bool {
        (0..3).all(|i| p[i] >= self.lower[i] + margin && p[i] <= self.upper[i] - margin)
    }
}

/// The single constraint of one kind, if any.
fn only_one<'a>(
    spec: &'a EnvSpec,
    constraint: &'static str,
    is: impl Fn(&Constraint) -> bool,
) -> Result<Option<&'a Constraint>, ConstraintError> {
    let mut found = spec.constraints.iter().filter(|c| is(c));
    let first = found.next();
    match found.next() {
        Some(_) => Err(ConstraintError::Duplicate { constraint }),
        None => Ok(first),
    }
}

/// Number of values in the float box observation entry `obs_key`.
fn obs_len(spec: &EnvSpec, constraint: &'static str, obs_key: &str) -> Result<usize, ConstraintError> {
    let err = || ConstraintError::ObsKey { constraint, obs_key: obs_key.to_owned() };
    match spec.observation_space.get(obs_key) {
        Some(Space::Box { dtype, shape, .. }) if dtype.is_float() => Ok(shape.iter().product::<u64>() as usize),
        _ => Err(err()),
    }
}

/// The hard envelope of an `ee_box`: both corners or neither, finite, around the workspace box.
fn hard_envelope(
    lower: &[f64; 3],
    upper: &[f64; 3],
    hard_lower: &Option<[f64; 3]>,
    hard_upper: &Option<[f64; 3]>,
) -> Result<Option<Corners>, ConstraintError> {
    let reason = |reason: String| ConstraintError::HardEnvelope { reason };
    let (lo, hi) = match (hard_lower, hard_upper) {
        (None, None) => return Ok(None),
        (Some(lo), Some(hi)) => (lo, hi),
        _ => return Err(reason("only one of hard_lower, hard_upper is given".into())),
    };
    finite(lo, || "ee_box hard_lower".into())?;
    finite(hi, || "ee_box hard_upper".into())?;
    match (0..3).find(|&i| lo[i] > lower[i] || hi[i] < upper[i]) {
        Some(i) => Err(reason(format!(
            "coordinate {i}: [{}, {}] does not contain the workspace box's [{}, {}]",
            lo[i], hi[i], lower[i], upper[i]
        ))),
        None => Ok(Some((*lo, *hi))),
    }
}

fn check_box(constraint: &'static str, lower: &[f64], upper: &[f64], expected: usize) -> Result<(), ConstraintError> {
    if lower.len() != expected || upper.len() != expected {
        return Err(ConstraintError::BoundsLength { constraint, lower: lower.len(), upper: upper.len(), expected });
    }
    finite(lower, || format!("{constraint} lower"))?;
    finite(upper, || format!("{constraint} upper"))?;
    match (0..expected).find(|&i| lower[i] > upper[i]) {
        Some(index) => Err(ConstraintError::EmptyBox { constraint, index, lower: lower[index], upper: upper[index] }),
        None => Ok(()),
    }
}

fn finite(values: &[f64], what: impl FnOnce() -> String) -> Result<(), ConstraintError> {
    match values.iter().all(|v| v.is_finite()) {
        true => Ok(()),
        false => Err(ConstraintError::NonFinite { what: what() }),
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn mat_vec(m: &Matrix3, v: [f64; 3]) -> [f64; 3] {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

fn mat_mul(a: &Matrix3, b: &Matrix3) -> Matrix3 {
    let mut out = [[0.0; 3]; 3];
    for (row, a_row) in out.iter_mut().zip(a) {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a_row[0] * b[0][j] + a_row[1] * b[1][j] + a_row[2] * b[2][j];
        }
    }
    out
}
