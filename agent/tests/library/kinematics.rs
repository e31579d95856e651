//! Forward kinematics, Jacobians and the spec's boxes (`agent::kinematics`), and the safety filter
//! (`agent::safety`) on Baxter's right arm built from the URDF numbers in docs/BAXTER.md.

use std::f64::consts::FRAC_PI_2;

use agent::env::{encode_f64, Constraint, DType, EnvSpec, Link, LinkKind, Map, Space, Timeouts, Tool};
use agent::kinematics::{Chain, ConstraintError, EeBox, JointBox};
use agent::safety::{FilterConfig, FilterError, SafetyFilter};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};

// ---- Baxter's right arm, the URDF table of docs/BAXTER.md ------------------------------------------

const MEAN_POSE: [f64; 6] = [0.48, -1.23, -0.15, 1.42, 0.025, 1.35];
const POSE_STD: [f64; 6] = [0.05, 0.05, 0.05, 0.05, 0.05, 0.1];
// The URDF's literal numbers (−1.5708 is not quite −π/2, and the env uses the literal).
#[allow(clippy::approx_constant)]
const LOWER: [f64; 6] = [-1.70167993878, -2.147, -3.05417993878, -0.05, -3.059, -1.5708];
const UPPER: [f64; 6] = [1.70167993878, 1.047, 3.05417993878, 2.618, 3.059, 2.094];
// The twin's workspace box (py_envs/baxter/geometry.py), torso frame.
const BOX_LOWER: [f64; 3] = [0.49, -0.67, 0.29];
const BOX_UPPER: [f64; 3] = [0.79, -0.37, 0.49];

fn link(kind: LinkKind, xyz: [f64; 3], rpy: [f64; 3]) -> Link {
    let axis = (kind == LinkKind::Revolute).then_some([0.0, 0.0, 1.0]);
    Link { kind, origin_xyz: xyz, origin_rpy: rpy, axis }
}

/// Torso → mount (fixed), s0 … w1 (revolute about z), w2 held at 0 (so fixed), hand as the tool.
/// The mount's yaw is the URDF's literal −0.7854, not −π/4.
#[allow(clippy::approx_constant)]
fn baxter_links() -> (Vec<Link>, Tool) {
    use LinkKind::{Fixed, Revolute};
    let links = vec![
        link(Fixed, [0.024645, -0.219645, 0.118588], [0.0, 0.0, -0.7854]),
        link(Revolute, [0.055695, 0.0, 0.011038], [0.0, 0.0, 0.0]),
        link(Revolute, [0.069, 0.0, 0.27035], [-FRAC_PI_2, 0.0, 0.0]),
        link(Revolute, [0.102, 0.0, 0.0], [FRAC_PI_2, 0.0, FRAC_PI_2]),
        link(Revolute, [0.069, 0.0, 0.26242], [-FRAC_PI_2, -FRAC_PI_2, 0.0]),
        link(Revolute, [0.10359, 0.0, 0.0], [FRAC_PI_2, 0.0, FRAC_PI_2]),
        link(Revolute, [0.01, 0.0, 0.2707], [-FRAC_PI_2, -FRAC_PI_2, 0.0]),
        // right_w2 at 0 rad: its origin only (Rot(z, 0) = I).
        link(Fixed, [0.115975, 0.0, 0.0], [FRAC_PI_2, 0.0, FRAC_PI_2]),
    ];
    (links, Tool { origin_xyz: [0.0, 0.0, 0.11355], origin_rpy: [0.0; 3] })
}

fn baxter_chain() -> Chain {
    let (links, tool) = baxter_links();
    Chain::new(&links, &tool).unwrap()
}

fn float_box(dtype: DType, low: &[f64], high: &[f64]) -> Space {
    let n = low.len();
    Space::Box { dtype, shape: vec![n as u64], low: encode_f64(dtype, &[n], low), high: encode_f64(dtype, &[n], high) }
}

/// A spec shaped like the twin's: `joints` observation, float32 joint-delta actions.
fn spec_with(constraints: Vec<Constraint>) -> EnvSpec {
    let joints = float_box(DType::F64, &[-std::f64::consts::PI; 6], &[std::f64::consts::PI; 6]);
    EnvSpec {
        v: 1,
        boot: "test".into(),
        name: "test/Baxter".into(),
        observation_space: Space::Dict { spaces: [("joints".to_string(), joints)].into_iter().collect() },
        action_space: float_box(DType::F32, &[-0.05; 6], &[0.05; 6]),
        reward_range: [-1.0, 1.0],
        max_episode_steps: Some(20),
        render_fps: None,
        clip_actions: false,
        timeouts: Timeouts { reset_s: 10.0, step_s: 10.0 },
        metadata: Map::new(),
        constraints,
    }
}

fn joint_box() -> Constraint {
    Constraint::JointBox {
        obs_key: "joints".into(),
        lower: LOWER.to_vec(),
        upper: UPPER.to_vec(),
        action_integrates: true,
    }
}

fn ee_box_of(links: Vec<Link>, tool: Tool) -> Constraint {
    Constraint::EeBox {
        obs_key: "joints".into(),
        chain: links,
        tool,
        lower: BOX_LOWER,
        upper: BOX_UPPER,
        hard_lower: None,
        hard_upper: None,
    }
}

fn baxter_spec() -> EnvSpec {
    let (links, tool) = baxter_links();
    spec_with(vec![joint_box(), ee_box_of(links, tool)])
}

fn baxter_filter() -> SafetyFilter {
    SafetyFilter::from_spec(&baxter_spec()).unwrap().expect("joint_box with action_integrates makes a filter")
}

fn central_differences(chain: &Chain, q: &[f64], h: f64) -> Vec<[f64; 3]> {
    (0..q.len())
        .map(|k| {
            let (mut plus, mut minus) = (q.to_vec(), q.to_vec());
            plus[k] += h;
            minus[k] -= h;
            let (p, m) = (chain.position(&plus), chain.position(&minus));
            [0, 1, 2].map(|r| (p[r] - m[r]) / (2.0 * h))
        })
        .collect()
}

fn assert_close(a: [f64; 3], b: [f64; 3], tol: f64, what: &str) {
    let err = (0..3).fold(0.0f64, |m, i| m.max((a[i] - b[i]).abs()));
    assert!(err <= tol, "{what}: {a:?} vs {b:?} (max error {err:.3e} > {tol:.1e})");
}

// ---- kinematics ------------------------------------------------------------------------------

#[test]
fn a_two_link_planar_chain_matches_its_closed_form() {
    // Joint 1 at the origin, joint 2 one metre along x, the tool half a metre further.
    let links = vec![link(LinkKind::Revolute, [0.0; 3], [0.0; 3]), link(LinkKind::Revolute, [1.0, 0.0, 0.0], [0.0; 3])];
    let chain = Chain::new(&links, &Tool { origin_xyz: [0.5, 0.0, 0.0], origin_rpy: [0.0; 3] }).unwrap();
    assert_eq!(chain.dof(), 2);
    assert_close(chain.position(&[0.0, 0.0]), [1.5, 0.0, 0.0], 1e-15, "stretched out");
    assert_close(chain.position(&[FRAC_PI_2, 0.0]), [0.0, 1.5, 0.0], 1e-15, "turned a quarter");
    assert_close(chain.position(&[0.0, FRAC_PI_2]), [1.0, 0.5, 0.0], 1e-15, "elbow bent");
    let (q1, q2) = (0.3, -0.7);
    let (p, rows) = chain.jacobian(&[q1, q2]);
    let expected_p = [q1.cos() + 0.5 * (q1 + q2).cos(), q1.sin() + 0.5 * (q1 + q2).sin(), 0.0];
    assert_close(p, expected_p, 1e-15, "position");
    // ∂x/∂q1 = −y, ∂x/∂q2 = −0.5 sin(q1+q2), and so on.
    let expected = [
        [-(q1.sin() + 0.5 * (q1 + q2).sin()), -0.5 * (q1 + q2).sin()],
        [q1.cos() + 0.5 * (q1 + q2).cos(), 0.5 * (q1 + q2).cos()],
        [0.0, 0.0],
    ];
    for r in 0..3 {
        for k in 0..2 {
            assert!((rows[r][k] - expected[r][k]).abs() < 1e-15, "J[{r}][{k}] = {} vs {}", rows[r][k], expected[r][k]);
        }
    }
}

#[test]
fn rpy_is_urdf_rz_ry_rx_and_axes_are_normalised() {
    let fixed = |rpy: [f64; 3], tool: [f64; 3]| {
        let chain =
            Chain::new(&[link(LinkKind::Fixed, [0.0; 3], rpy)], &Tool { origin_xyz: tool, origin_rpy: [0.0; 3] });
        chain.unwrap().position(&[])
    };
    assert_close(fixed([0.0, 0.0, FRAC_PI_2], [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], 1e-15, "yaw turns x into y");
    assert_close(fixed([0.0, FRAC_PI_2, 0.0], [1.0, 0.0, 0.0]), [0.0, 0.0, -1.0], 1e-15, "pitch turns x into -z");
    assert_close(fixed([FRAC_PI_2, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0], 1e-15, "roll turns y into z");
    // Rz · Rx (roll first) sends y to z; Rx · Rz would send it to −x.
    assert_close(fixed([FRAC_PI_2, 0.0, FRAC_PI_2], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0], 1e-15, "roll before yaw");
    // The tool's own rpy moves nothing: the constrained point is its origin.
    let tool = Tool { origin_xyz: [0.2, 0.0, 0.0], origin_rpy: [0.3, 0.2, 0.1] };
    assert_close(Chain::new(&[], &tool).unwrap().position(&[]), [0.2, 0.0, 0.0], 0.0, "tool origin");
    // An axis of any length turns like its unit vector; a negative one turns the other way.
    let about = |axis: [f64; 3], q: f64| {
        let l = Link { kind: LinkKind::Revolute, origin_xyz: [0.0; 3], origin_rpy: [0.0; 3], axis: Some(axis) };
        Chain::new(&[l], &Tool { origin_xyz: [1.0, 0.0, 0.0], origin_rpy: [0.0; 3] }).unwrap().position(&[q])
    };
    assert_close(about([0.0, 0.0, 2.5], 0.4), about([0.0, 0.0, 1.0], 0.4), 1e-15, "scaled axis");
    assert_close(about([0.0, 0.0, -1.0], 0.4), about([0.0, 0.0, 1.0], -0.4), 1e-15, "flipped axis");
    assert_close(about([0.0, 1.0, 0.0], FRAC_PI_2), [0.0, 0.0, -1.0], 1e-15, "about y");
}

#[test]
fn baxter_hand_at_the_papers_mean_pose_is_where_the_urdf_puts_it() {
    let chain = baxter_chain();
    assert_eq!(chain.dof(), 6);
    assert_close(chain.position(&MEAN_POSE), [0.637, -0.516, 0.412], 1e-3, "hand at the mean pose");
    // The hand's z axis points almost straight down there (docs/BAXTER.md: 0.02, −0.038, −0.999).
    let r = chain.pose(&MEAN_POSE).rotation;
    assert_close([r[0][2], r[1][2], r[2][2]], [0.02, -0.038, -0.999], 2e-3, "hand z axis");
    assert_close(chain.jacobian(&MEAN_POSE).0, chain.position(&MEAN_POSE), 0.0, "jacobian's position");
}

/// Random chains: 1–7 links, each fixed or revolute about a random axis, random origins.
fn random_chain() -> impl Strategy<Value = (Vec<Link>, Tool)> {
    let coord = || -0.5f64..0.5;
    let angle = || -3.2f64..3.2;
    let one = (any::<bool>(), [coord(), coord(), coord()], [angle(), angle(), angle()], [coord(), coord(), coord()]);
    let links = prop::collection::vec(one, 1..8).prop_map(|ls| {
        ls.into_iter()
            .map(|(revolute, xyz, rpy, axis)| {
                let axis = [axis[0], axis[1], axis[2] + 0.6]; // keep it away from zero length
                match revolute {
                    true => Link { kind: LinkKind::Revolute, origin_xyz: xyz, origin_rpy: rpy, axis: Some(axis) },
                    false => Link { kind: LinkKind::Fixed, origin_xyz: xyz, origin_rpy: rpy, axis: None },
                }
            })
            .collect::<Vec<_>>()
    });
    (links, [coord(), coord(), coord()], [angle(), angle(), angle()])
        .prop_map(|(links, xyz, rpy)| (links, Tool { origin_xyz: xyz, origin_rpy: rpy }))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn baxter_jacobian_matches_central_differences(offsets in prop::array::uniform6(-1.0f64..1.0)) {
        let chain = baxter_chain();
        let q: Vec<f64> = (0..6).map(|k| LOWER[k] + (UPPER[k] - LOWER[k]) * 0.5 * (offsets[k] + 1.0)).collect();
        let fd = central_differences(&chain, &q, 1e-6);
        let mut columns = vec![[0.0; 3]; 6];
        let p = chain.jacobian_into(&q, &mut columns);
        prop_assert_eq!(p, chain.position(&q));
        for k in 0..6 {
            for r in 0..3 {
                prop_assert!((columns[k][r] - fd[k][r]).abs() < 1e-8, "J[{}][{}] {} vs FD {}", r, k, columns[k][r], fd[k][r]);
            }
        }
    }

    #[test]
    fn random_chain_jacobians_match_central_differences((links, tool) in random_chain(), seed in any::<u64>()) {
        let chain = Chain::new(&links, &tool).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let q: Vec<f64> = (0..chain.dof()).map(|_| rng.random_range(-3.2..3.2)).collect();
        let (p, rows) = chain.jacobian(&q);
        prop_assert_eq!(p, chain.position(&q));
        let fd = central_differences(&chain, &q, 1e-6);
        for (k, column) in fd.iter().enumerate() {
            for r in 0..3 {
                prop_assert!((rows[r][k] - column[r]).abs() < 1e-8, "J[{}][{}] {} vs FD {}", r, k, rows[r][k], column[r]);
            }
        }
    }
}

// ---- the spec's boxes ------------------------------------------------------------------------

#[test]
fn boxes_parse_from_a_spec() {
    let spec = baxter_spec();
    let joints = JointBox::from_spec(&spec).unwrap().unwrap();
    assert_eq!((joints.obs_key.as_str(), joints.len(), joints.action_integrates), ("joints", 6, true));
    assert!(joints.contains(&MEAN_POSE, 0.0));
    assert!(joints.contains(&UPPER, 0.0), "bounds are inclusive, as the env checks them");
    assert!(!joints.contains(&UPPER, 1e-9));
    assert!(!joints.contains(&[f64::NAN; 6], 0.0));
    let ee = EeBox::from_spec(&spec).unwrap().unwrap();
    assert_eq!(ee.chain, baxter_chain());
    assert!(ee.contains(ee.position(&MEAN_POSE), 0.07));
    assert!(!ee.contains(ee.position(&MEAN_POSE), 0.08), "the mean hand is 7.8 cm below the box's top");
    let none = spec_with(vec![]);
    assert_eq!(JointBox::from_spec(&none).unwrap(), None);
    assert_eq!(EeBox::from_spec(&none).unwrap(), None);
}

#[test]
fn the_hard_envelope_parses_beside_the_workspace_box_and_is_checked() {
    let (links, tool) = baxter_links();
    let with_hard = |hard_lower: Option<[f64; 3]>, hard_upper: Option<[f64; 3]>| {
        let Constraint::EeBox { obs_key, chain, tool, lower, upper, .. } = ee_box_of(links.clone(), tool.clone())
        else {
            unreachable!()
        };
        let c = Constraint::EeBox { obs_key, chain, tool, lower, upper, hard_lower, hard_upper };
        EeBox::from_spec(&spec_with(vec![joint_box(), c]))
    };
    let (lo, hi) = ([0.39, -0.79, 0.19], [0.89, -0.25, 0.59]);
    let ee = with_hard(Some(lo), Some(hi)).unwrap().unwrap();
    assert_eq!((ee.lower, ee.upper, ee.hard), (BOX_LOWER, BOX_UPPER, Some((lo, hi))));
    // 5 cm above the workspace box's top: outside the box a planner keeps to, inside the envelope.
    let above = [0.64, -0.52, BOX_UPPER[2] + 0.05];
    assert!(!ee.contains(above, 0.0) && ee.in_hard_envelope(above));
    assert!(!ee.in_hard_envelope([0.64, -0.52, hi[2] + 1e-9]) && !ee.in_hard_envelope([f64::NAN; 3]));
    let plain = with_hard(None, None).unwrap().unwrap();
    assert_eq!(plain.hard, None);
    assert!(!plain.in_hard_envelope(above), "without an envelope the workspace box is the hard limit");

    let e = with_hard(Some(lo), None).unwrap_err();
    assert!(matches!(e, ConstraintError::HardEnvelope { .. }) && e.to_string().contains("only one"), "{e}");
    let e = with_hard(Some(lo), Some([0.89, -0.25, 0.45])).unwrap_err();
    assert!(e.to_string().contains("coordinate 2") && e.to_string().contains("does not contain"), "{e}");
    let e = with_hard(Some([f64::NAN, -0.79, 0.19]), Some(hi)).unwrap_err();
    assert_eq!(e, ConstraintError::NonFinite { what: "ee_box hard_lower".into() });
}

fn ee_error(links: Vec<Link>) -> ConstraintError {
    let tool = Tool { origin_xyz: [0.0; 3], origin_rpy: [0.0; 3] };
    EeBox::from_spec(&spec_with(vec![ee_box_of(links, tool)])).unwrap_err()
}

#[test]
fn malformed_constraints_say_what_is_wrong() {
    let (links, _) = baxter_links();
    let five = links[..6].to_vec();
    let e = ee_error(five);
    assert_eq!(e, ConstraintError::JointCount { obs_key: "joints".into(), revolute: 5, joints: 6 });
    assert!(e.to_string().contains("5 revolute link(s)") && e.to_string().contains("holds 6 joint(s)"), "{e}");

    let mut no_axis = links.clone();
    no_axis[3].axis = None;
    let e = ee_error(no_axis);
    assert_eq!(e, ConstraintError::MissingAxis { link: 3 });
    assert_eq!(e.to_string(), "chain link 3 is revolute but has no axis");

    let mut axis_on_fixed = links.clone();
    axis_on_fixed[0].axis = Some([0.0, 0.0, 1.0]);
    assert!(matches!(ee_error(axis_on_fixed), ConstraintError::FixedWithAxis { link: 0, .. }));

    let mut zero_axis = links.clone();
    zero_axis[2].axis = Some([0.0; 3]);
    assert!(matches!(ee_error(zero_axis), ConstraintError::DegenerateAxis { link: 2, .. }));

    let mut nan = links.clone();
    nan[4].origin_xyz[1] = f64::NAN;
    assert_eq!(ee_error(nan).to_string(), "chain link 4 origin_xyz holds a non-finite number");

    let short = Constraint::JointBox {
        obs_key: "joints".into(),
        lower: vec![0.0; 5],
        upper: vec![1.0; 5],
        action_integrates: true,
    };
    let e = JointBox::from_spec(&spec_with(vec![short])).unwrap_err();
    assert_eq!(e, ConstraintError::BoundsLength { constraint: "joint_box", lower: 5, upper: 5, expected: 6 });

    let mut upper = UPPER.to_vec();
    upper[1] = -3.0;
    let empty =
        Constraint::JointBox { obs_key: "joints".into(), lower: LOWER.to_vec(), upper, action_integrates: true };
    let e = JointBox::from_spec(&spec_with(vec![empty])).unwrap_err();
    assert!(matches!(e, ConstraintError::EmptyBox { constraint: "joint_box", index: 1, .. }), "{e}");

    let elsewhere = Constraint::JointBox {
        obs_key: "qpos".into(),
        lower: LOWER.to_vec(),
        upper: UPPER.to_vec(),
        action_integrates: true,
    };
    let e = JointBox::from_spec(&spec_with(vec![elsewhere])).unwrap_err();
    assert_eq!(e.to_string(), "joint_box obs_key \"qpos\" is not a box entry of the observation space");

    let e = JointBox::from_spec(&spec_with(vec![joint_box(), joint_box()])).unwrap_err();
    assert_eq!(e, ConstraintError::Duplicate { constraint: "joint_box" });
}

// ---- the safety filter -----------------------------------------------------------------------

#[test]
fn the_filter_comes_from_a_joint_box_with_action_integrates_only() {
    let (links, tool) = baxter_links();
    assert!(SafetyFilter::from_spec(&spec_with(vec![])).unwrap().is_none());
    assert!(SafetyFilter::from_spec(&spec_with(vec![ee_box_of(links.clone(), tool.clone())])).unwrap().is_none());
    let absolute = Constraint::JointBox {
        obs_key: "joints".into(),
        lower: LOWER.to_vec(),
        upper: UPPER.to_vec(),
        action_integrates: false,
    };
    assert!(SafetyFilter::from_spec(&spec_with(vec![absolute])).unwrap().is_none());
    assert!(SafetyFilter::from_spec(&spec_with(vec![joint_box()])).unwrap().is_some(), "a joint box alone is enough");

    let mut spec = baxter_spec();
    spec.action_space = float_box(DType::F32, &[0.01; 6], &[0.05; 6]);
    assert!(matches!(SafetyFilter::from_spec(&spec).unwrap_err(), FilterError::ZeroNotAnAction { index: 0, .. }));
    spec.action_space = float_box(DType::F32, &[-0.05; 5], &[0.05; 5]);
    assert_eq!(SafetyFilter::from_spec(&spec).unwrap_err(), FilterError::ActionLength { actions: 5, joints: 6 });
    spec.action_space = Space::Discrete { n: 3, start: 0 };
    assert_eq!(SafetyFilter::from_spec(&spec).unwrap_err(), FilterError::ActionSpace("discrete".into()));
}

/// Checks every promise of one filter call (and that the answer is locally nearest when
/// `nearest`); returns (intervened, fell back).
fn check_filter_call(filter: &mut SafetyFilter, q: &[f64; 6], proposed: &[f64; 6], nearest: bool) -> (bool, bool) {
    let chain = baxter_chain();
    let feasible = |a: &[f64]| {
        let target: Vec<f64> = (0..6).map(|k| q[k] + a[k]).collect();
        let p = chain.position(&target);
        a.iter().all(|v| (-0.05f32 as f64..=0.05f32 as f64).contains(v))
            && (0..6).all(|k| (LOWER[k]..=UPPER[k]).contains(&target[k]))
            && (0..3).all(|i| (BOX_LOWER[i]..=BOX_UPPER[i]).contains(&p[i]))
    };
    let out = filter.filter(q, proposed);
    let a = &out.action;
    assert!(feasible(a), "q {q:?}, proposal {proposed:?} → infeasible {a:?}");
    if out.intervened {
        assert!(a.iter().all(|v| *v == *v as f32 as f64), "a changed action is what float32 carries: {a:?}");
    }
    let proposal_sent: Vec<f64> = proposed.iter().map(|v| *v as f32 as f64).collect();
    if feasible(&proposal_sent) {
        assert_eq!(a, proposed, "a feasible proposal passes unchanged");
        assert!(!out.intervened);
    } else {
        assert!(out.intervened);
    }
    let d2 = |x: &[f64]| x.iter().zip(proposed).map(|(a, p)| (a - p) * (a - p)).sum::<f64>();
    assert!(d2(a) <= d2(&[0.0; 6]), "no farther than standing still: {} > {}", d2(a), d2(&[0.0; 6]));
    assert_eq!(out.fell_back, a.iter().all(|v| *v == 0.0) && out.intervened);
    assert!(!out.outside);
    if nearest && out.intervened && !out.fell_back {
        // Locally nearest: a small step from the answer towards the proposal leaves the set.
        let dir: Vec<f64> = (0..6).map(|k| proposed[k] - a[k]).collect();
        let norm = dir.iter().map(|v| v * v).sum::<f64>().sqrt();
        let nudged: Vec<f64> = (0..6).map(|k| a[k] + 1e-4 * dir[k] / norm).collect();
        assert!(!feasible(&nudged), "q {q:?}, proposal {proposed:?}: {a:?} is not the nearest");
    }
    (out.intervened, out.fell_back)
}

/// A start pose near the twin's: mean + offsets scaled by `spread` standard deviations, kept
/// when the hand is inside the box (the twin also wants 2 cm margin; this wants the walls near).
fn start_pose(offsets: &[f64; 6], spread: f64) -> Option<[f64; 6]> {
    let q: [f64; 6] = std::array::from_fn(|k| MEAN_POSE[k] + spread * POSE_STD[k] * offsets[k]);
    let ee = EeBox::from_spec(&baxter_spec()).unwrap().unwrap();
    ee.contains(ee.position(&q), 0.0).then_some(q)
}

proptest! {
    // About 60 % of random start poses put the hand outside the box and are rejected; the default
    // limit of 1024 rejects made the test fail now and then for that alone.
    #![proptest_config(ProptestConfig {
        cases: 500, max_global_rejects: 100_000, failure_persistence: None, ..ProptestConfig::default()
    })]

    #[test]
    fn filtered_actions_are_feasible_nearest_and_unchanged_when_feasible(
        offsets in prop::array::uniform6(-1.0f64..1.0),
        direction in prop::array::uniform6(-1.0f64..1.0),
        scale in prop_oneof![Just(0.05), Just(0.2), Just(2.0)],
    ) {
        // Up to 6 standard deviations from the mean puts many start poses near the box's walls.
        let q = start_pose(&offsets, 6.0);
        prop_assume!(q.is_some());
        let proposal = direction.map(|d| d * scale);
        let mut filter = baxter_filter();
        check_filter_call(&mut filter, &q.unwrap(), &proposal, true);
    }
}

#[test]
fn across_many_random_cases_the_cartesian_box_binds_often_and_the_counters_add_up() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let mut filter = baxter_filter();
    let (mut calls, mut intervened, mut fell_back, mut ee_bound) = (0u64, 0u64, 0u64, 0u64);
    let ee = EeBox::from_spec(&baxter_spec()).unwrap().unwrap();
    while calls < 400 {
        let offsets: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let Some(q) = start_pose(&offsets, 6.0) else { continue };
        let scale = [0.05, 0.2, 2.0][rng.random_range(0..3)];
        let proposal: [f64; 6] = std::array::from_fn(|_| scale * rng.random_range(-1.0..1.0));
        let (i, f) = check_filter_call(&mut filter, &q, &proposal, true);
        // Where the plain clamp into the action and joint boxes leaves the Cartesian box.
        let clamped: Vec<f64> = (0..6).map(|k| q[k] + proposal[k].clamp(-0.05, 0.05)).collect();
        ee_bound += !ee.contains(ee.position(&clamped), 0.0) as u64;
        calls += 1;
        intervened += i as u64;
        fell_back += f as u64;
    }
    let stats = filter.stats();
    assert_eq!((stats.calls, stats.interventions, stats.fallbacks), (calls, intervened, fell_back));
    assert_eq!(filter.interventions(), intervened);
    assert!(ee_bound >= 60, "the Cartesian box binds in only {ee_bound} of {calls} cases: the test is too easy");
    assert!(fell_back * 20 <= ee_bound, "{fell_back} fallbacks in {ee_bound} Cartesian cases");
    assert!(stats.qp_solves >= ee_bound, "every Cartesian case needs a QP");
    println!("{stats:?}, Cartesian box binding in {ee_bound}");
}

#[test]
fn when_scp_runs_out_of_iterations_the_bisection_still_returns_a_feasible_action() {
    let ee = EeBox::from_spec(&baxter_spec()).unwrap().unwrap();
    // 0 QPs: bisect towards the clamped proposal; 1 QP: towards its iterate, which the exact
    // check usually refuses.
    for max_iters in [0, 1] {
        let config = FilterConfig { max_iters, ..FilterConfig::default() };
        let mut filter = baxter_filter().with_config(config);
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let (mut ee_cases, mut moved) = (0u64, 0u64);
        while ee_cases < 60 {
            let offsets: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let Some(q) = start_pose(&offsets, 6.0) else { continue };
            let proposal: [f64; 6] = std::array::from_fn(|_| 0.2 * rng.random_range(-1.0..1.0));
            let clamped: Vec<f64> = (0..6).map(|k| q[k] + proposal[k].clamp(-0.05, 0.05)).collect();
            let (_, fell_back) = check_filter_call(&mut filter, &q, &proposal, false);
            if !ee.contains(ee.position(&clamped), 0.0) {
                ee_cases += 1;
                moved += !fell_back as u64;
            }
        }
        let stats = filter.stats();
        assert!(stats.qp_solves <= max_iters as u64 * ee_cases, "{stats:?}");
        assert!(moved * 10 >= ee_cases * 9, "max_iters {max_iters}: {moved} of {ee_cases} moved, the rest stood still");
        println!("max_iters {max_iters}: {moved} of {ee_cases} Cartesian cases moved; {stats:?}");
    }
}

#[test]
fn with_only_the_joint_box_binding_the_filter_returns_the_projection() {
    // e1's upper limit 2 cm above the mean pose; a push of 0.3 on it and a small move of s0.
    let mut upper = UPPER;
    upper[3] = MEAN_POSE[3] + 0.02;
    let tight = Constraint::JointBox {
        obs_key: "joints".into(),
        lower: LOWER.to_vec(),
        upper: upper.to_vec(),
        action_integrates: true,
    };
    let (links, tool) = baxter_links();
    let mut filter = SafetyFilter::from_spec(&spec_with(vec![tight, ee_box_of(links, tool)])).unwrap().unwrap();
    let proposal = [0.01, 0.0, 0.0, 0.3, 0.0, 0.0];
    let out = filter.filter(&MEAN_POSE, &proposal);
    assert!(out.intervened && !out.fell_back && !out.outside, "{out:?}");
    let expected = [0.01, 0.0, 0.0, 0.02, 0.0, 0.0];
    for k in 0..6 {
        // Within the joint margin (1e-6) and float32's rounding.
        assert!((out.action[k] - expected[k]).abs() < 2e-6, "{:?} vs {expected:?}", out.action);
    }
    assert!(MEAN_POSE[3] + out.action[3] <= upper[3]);
    assert_eq!(filter.stats().qp_solves, 0, "a clamp that lands inside the Cartesian box needs no QP");
}

#[test]
fn with_one_joint_and_a_cartesian_wall_the_filter_stops_at_the_wall() {
    // One revolute joint about z, the tool a metre out: the hand moves on the unit circle.
    let links = vec![link(LinkKind::Revolute, [0.0; 3], [0.0; 3])];
    let tool = Tool { origin_xyz: [1.0, 0.0, 0.0], origin_rpy: [0.0; 3] };
    let wall = 0.3f64.sin();
    let ee = EeBox {
        obs_key: "q".into(),
        chain: Chain::new(&links, &tool).unwrap(),
        lower: [-2.0; 3],
        upper: [2.0, wall, 2.0],
        hard: None,
    };
    let joints = JointBox { obs_key: "q".into(), lower: vec![-3.0], upper: vec![3.0], action_integrates: true };
    let mut filter = SafetyFilter::new(vec![-1.0], vec![1.0], joints, Some(ee)).unwrap();
    let out = filter.filter(&[0.25], &[0.2]);
    assert!(out.intervened && !out.fell_back && !out.outside);
    // q + a = asin(wall − ee_margin): the nearest angle whose hand is 1 µm inside the wall.
    let expected = (wall - 1e-6).asin() - 0.25;
    assert!((out.action[0] - expected).abs() < 1e-8, "{} vs {expected}", out.action[0]);
    assert!((0.25 + out.action[0]).sin() <= wall);
    assert!(filter.stats().qp_solves >= 2, "the wall is curved: SCP re-linearises");
    // Without margins the answer is the wall itself, to Clarabel's tolerance.
    let config = FilterConfig { ee_margin: 0.0, accept_margin: 0.0, ..FilterConfig::default() };
    let mut exact = filter.with_config(config);
    let out = exact.filter(&[0.25], &[0.2]);
    assert!((0.25 + out.action[0]).sin() <= wall && out.action[0] > 0.05 - 1e-7, "{}", out.action[0]);
}

#[test]
fn nan_proposals_fall_back_to_zero() {
    let mut filter = baxter_filter();
    let out = filter.filter(&MEAN_POSE, &[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(out.action, vec![0.0; 6]);
    assert!(out.intervened && out.fell_back && !out.outside);
}

#[test]
fn from_outside_the_box_the_filter_steers_back_in_or_flags_it() {
    let mut filter = baxter_filter();
    let ee = EeBox::from_spec(&baxter_spec()).unwrap().unwrap();
    // Raise the hand until it is 3 mm above the box's top (servo error after a target on the
    // wall can leave it there).
    let mut q = MEAN_POSE;
    while ee.position(&q)[2] <= BOX_UPPER[2] + 0.003 {
        let (_, rows) = ee.chain.jacobian(&q);
        (0..6).for_each(|k| q[k] += 0.001 * rows[2][k].signum());
    }
    assert!(!filter.is_feasible(&q, &[0.0; 6]), "standing still is not safe here");
    let out = filter.filter(&q, &[0.0; 6]);
    assert!(out.outside && out.intervened && !out.fell_back, "{out:?}");
    assert!(filter.is_feasible(&q, &out.action), "{:?} brings the hand back in", out.action);
    // Joints beyond their limit by more than one step: nothing gets back in, and it says so.
    let mut far = MEAN_POSE;
    far[3] = LOWER[3] - 0.1;
    let out = filter.filter(&far, &[0.0; 6]);
    assert!(out.outside && out.fell_back && out.action == vec![0.0; 6], "{out:?}");
    assert_eq!(filter.stats().outside, 2);
}
